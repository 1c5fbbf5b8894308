"""The operational-space controller against MuJoCo's own kinematics and closed-loop behaviour."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import vtjax
from vtjax.envs import osc, panda


@pytest.fixture(scope="module")
def reach_env():
    return vtjax.make("tactile_reach", horizon=500)


def test_axis_angle_matches_mujoco():
    rng = np.random.default_rng(0)
    for _ in range(10):
        v = rng.normal(size=3) * 0.4
        quat = np.zeros(4)
        angle = np.linalg.norm(v)
        mujoco.mju_axisAngle2Quat(quat, v / angle, angle)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, quat)
        np.testing.assert_allclose(np.asarray(osc.axis_angle_to_mat(jnp.asarray(v))), mat.reshape(3, 3), atol=1e-6)
    np.testing.assert_allclose(np.asarray(osc.axis_angle_to_mat(jnp.zeros(3))), np.eye(3))


def test_orientation_error_is_the_small_rotation_vector():
    v = jnp.array([0.02, -0.01, 0.03])
    current = jnp.eye(3)
    err = osc.orientation_error(osc.axis_angle_to_mat(v) @ current, current)
    np.testing.assert_allclose(np.asarray(err), np.asarray(v), atol=1e-5)


def test_site_jacobian_matches_mj_jac_site(reach_env):
    env = reach_env
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:7] = panda.INIT_QPOS + np.random.default_rng(1).normal(0, 0.3, 7)
    mujoco.mj_forward(m, d)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jacp, jacr, env.arm.site)
    jac = np.asarray(osc.site_jacobian(mjx.put_data(m, d), env.arm))
    np.testing.assert_allclose(jac[:3], jacp[:, list(env.arm.dof)], atol=1e-5)
    np.testing.assert_allclose(jac[3:], jacr[:, list(env.arm.dof)], atol=1e-5)


def _reset(compiled_by_task, seed):
    """One reset TactileReach state from test_base's batched reset program (the horizon does not enter reset)."""
    c = compiled_by_task("tactile_reach")
    return jax.tree.map(lambda x: x[0], c.reset(c.keys(seed=seed)))


def test_goal_respects_per_step_limits(reach_env, compiled_by_task):
    state = _reset(compiled_by_task, 0)
    pos, mat = osc.ee_pose(state.data, reach_env.arm)
    for action in ([1, 1, 1, 1, 1, 1], [-7, 3, 0.2, -9, 0, 4], [0.5, 0, 0, 0, 0, 0]):
        goal = osc.set_goal(state.data, reach_env.arm, jnp.asarray(action, jnp.float32))
        delta = np.asarray(goal.pos - pos)
        assert np.all(np.abs(delta) <= osc.OUTPUT_MAX_POS + 1e-7)
        rot = np.asarray(goal.mat @ mat.T)
        angle = np.arccos(np.clip((np.trace(rot) - 1) / 2, -1, 1))
        assert angle <= osc.OUTPUT_MAX_ROT * np.sqrt(3) + 1e-5
    goal = osc.set_goal(state.data, reach_env.arm, jnp.asarray([0.5, 0, 0, 0, 0, 0], jnp.float32))
    np.testing.assert_allclose(np.asarray(goal.pos - pos), [0.025, 0, 0], atol=1e-6)


def test_osc_drives_end_effector_to_commanded_pose(reach_env, compiled_by_task):
    """Closed loop toward a pose 8 cm and 0.3 rad away: both errors shrink to near zero."""
    env = reach_env
    state = _reset(compiled_by_task, 1)
    p0, r0 = osc.ee_pose(state.data, env.arm)
    target_pos = p0 + jnp.array([0.06, -0.04, -0.03])
    target_mat = osc.axis_angle_to_mat(jnp.array([0.0, 0.0, 0.3])) @ r0

    def run(state):
        def body(s, _):
            pos, mat = osc.ee_pose(s.data, env.arm)
            dpos = jnp.clip((target_pos - pos) / osc.OUTPUT_MAX_POS, -1, 1)
            drot = jnp.clip(osc.orientation_error(target_mat, mat) / osc.OUTPUT_MAX_ROT, -1, 1)
            s = env.step(s, jnp.concatenate([dpos, drot]))
            pos, mat = osc.ee_pose(s.data, env.arm)
            return s, (jnp.linalg.norm(target_pos - pos), jnp.linalg.norm(osc.orientation_error(target_mat, mat)))
        return jax.lax.scan(body, state, None, length=30)[1]

    pos_err, ori_err = map(np.asarray, jax.jit(run)(state))
    assert pos_err[-1] < 0.005 and ori_err[-1] < 0.02
    assert pos_err[10] < pos_err[0] / 2 and ori_err[10] < ori_err[0] / 2
    # Errors shrink step over step until the arm has settled.
    settled = np.argmax(pos_err < 0.01)
    assert np.all(np.diff(pos_err[:settled]) < 1e-4)
