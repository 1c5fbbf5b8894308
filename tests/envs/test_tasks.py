"""Rewards and success of the three tasks on constructed states, against hand computation.

States are built in C MuJoCo (positions set by hand, mj_forward), then handed to MJX; the
expected rewards are computed here in NumPy from C MuJoCo's own site positions.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import vtjax
from vtjax.envs import panda, scenes


def _reach_tanh(d):
    return 1.0 - np.tanh(10.0 * d)


def _forward(env, m, d):
    mujoco.mj_forward(m, d)
    return jax.jit(mjx.forward)(env.mjx_model, mjx.put_data(m, d))


def _c_state(env):
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:7] = panda.INIT_QPOS
    mujoco.mj_forward(m, d)
    return m, d


@pytest.fixture(scope="module")
def reach():
    return vtjax.make("tactile_reach")


@pytest.fixture(scope="module")
def door():
    return vtjax.make("door")


@pytest.fixture(scope="module")
def lift():
    return vtjax.make("tactile_lift")


def site_geom(env, feature):
    return mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_GEOM, f"feature_{feature}")


def _place_target_under_pad(env, m, d, press):
    """Moves the (mocap) cylinder so the target feature's top presses `press` m into the pad."""
    pad = d.site_xpos[env.pad_site].copy()
    normal = d.site_xmat[env.pad_site].reshape(3, 3)[:, 2]
    offset = d.site_xpos[env.target_site] - d.mocap_pos[env.mocap_id]
    d.mocap_pos[env.mocap_id] = pad - offset - normal * press  # the pad's +z points out of it


def test_reach_success_when_pad_presses_target(reach):
    m, d = _c_state(reach)
    _place_target_under_pad(reach, m, d, press=0.002)
    reward, success = reach.reward(_forward(reach, m, d))
    assert bool(success) and float(reward) == 1.0


@pytest.mark.parametrize("feature", ["square", "sphere"])
def test_reach_other_feature_is_no_success(reach, feature):
    """Pressing a non-target feature gives the shaped reward only."""
    m, d = _c_state(reach)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"target_{feature}")
    pad = d.site_xpos[reach.pad_site].copy()
    normal = d.site_xmat[reach.pad_site].reshape(3, 3)[:, 2]
    d.mocap_pos[reach.mocap_id] = pad - (d.site_xpos[site] - d.mocap_pos[reach.mocap_id]) - normal * 0.002
    mujoco.mj_forward(m, d)
    dist = np.linalg.norm(d.site_xpos[reach.pad_site] - d.site_xpos[reach.target_site])
    dx = _forward(reach, m, d)
    reward, success = reach.reward(dx)
    assert not bool(success)
    # The pad really presses that feature (so only the target's identity denies success).
    assert bool(reach.geom_contact(dx, reach.pad_geoms, (site_geom(reach, feature),), 1e-4))
    assert float(reward) == pytest.approx(_reach_tanh(dist) / 2.25, rel=1e-4)


def test_reach_shaped_reward_far_away(reach):
    m, d = _c_state(reach)
    d.mocap_pos[reach.mocap_id] = [0.05, 0.1, scenes.TABLE_TOP + scenes.REACH_CYLINDER_HALF_HEIGHT]
    mujoco.mj_forward(m, d)
    dist = np.linalg.norm(d.site_xpos[reach.pad_site] - d.site_xpos[reach.target_site])
    reward, success = reach.reward(_forward(reach, m, d))
    assert not bool(success)
    assert float(reward) == pytest.approx(_reach_tanh(dist) / 2.25, rel=1e-4)


def test_door_success_past_03_rad(door):
    m, d = _c_state(door)
    d.qpos[door.hinge_qpos] = 0.31
    reward, success = door.reward(_forward(door, m, d))
    assert bool(success) and float(reward) == 1.0


def test_door_shaped_reward(door):
    m, d = _c_state(door)
    d.qpos[door.hinge_qpos] = 0.29
    d.qpos[door.latch_qpos] = 0.5
    mujoco.mj_forward(m, d)
    dist = np.linalg.norm(d.site_xpos[door.handle_site] - d.site_xpos[door.eef_site])
    reach, turn = 0.25 * _reach_tanh(dist), np.clip(0.25 * abs(0.5 / (np.pi / 2)), -0.25, 0.25)
    dx = _forward(door, m, d)
    reward, success = door.reward(dx)
    assert not bool(success)
    assert float(reward) == pytest.approx(reach + turn, rel=1e-4)
    terms = door.reward_terms(dx)  # what state.metrics reports as reward/reach, reward/turn
    assert set(terms) == {"reach", "turn"}
    assert float(terms["reach"]) == pytest.approx(reach, rel=1e-4) and float(terms["turn"]) == pytest.approx(turn)


def test_door_latch_holds_until_handle_turns(door, compiled_by_task):
    """A steady push on the panel: the shut door stays shut; with the handle turned it opens."""
    c = compiled_by_task("door")  # test_base's reset and physics_step programs
    state = jax.tree.map(lambda x: x[0], c.reset(c.keys()))
    hinge_dof = int(door.mj_model.jnt_dofadr[mujoco.mj_name2id(door.mj_model, mujoco.mjtObj.mjOBJ_JOINT, "hinge")])
    latch_dof = int(door.mj_model.jnt_dofadr[mujoco.mj_name2id(door.mj_model, mujoco.mjtObj.mjOBJ_JOINT, "latch")])
    step = c.physics_step

    def push(turn_handle):
        data = state.data
        qfrc = data.qfrc_applied.at[hinge_dof].set(2.0)
        qfrc = qfrc.at[latch_dof].set(1.5 if turn_handle else 0.0)
        data = data.replace(qfrc_applied=qfrc)
        for _ in range(20):
            data, _ = step(state.info["sys"], data, jnp.zeros(6), state.info["q_home"])
        return float(data.qpos[door.hinge_qpos]), float(data.qpos[door.latch_qpos])

    hinge, latch = push(turn_handle=False)
    assert latch < scenes.DOOR_LATCH_RELEASE and abs(hinge) < 0.01
    hinge, latch = push(turn_handle=True)
    assert latch > scenes.DOOR_LATCH_RELEASE and hinge > 0.3


def test_lift_success_at_4cm(lift):
    m, d = _c_state(lift)
    q = lift.cube_qpos
    d.qpos[q:q + 7] = [0.0, 0.0, scenes.TABLE_TOP + 0.041, 1, 0, 0, 0]
    reward, success = lift.reward(_forward(lift, m, d))
    assert bool(success) and float(reward) == 1.0
    d.qpos[q + 2] = scenes.TABLE_TOP + 0.039
    mujoco.mj_forward(m, d)
    dist = np.linalg.norm(d.site_xpos[lift.eef_site] - d.xpos[lift.cube_body])
    reward, success = lift.reward(_forward(lift, m, d))
    assert not bool(success)
    assert float(reward) == pytest.approx(_reach_tanh(dist) / 2.25, rel=1e-4)


def test_lift_grasp_term(lift):
    """The cube between the closed fingers: reach term + 0.25 grasp bonus."""
    m, d = _c_state(lift)
    s = scenes.LIFT_CUBE_HALF_RANGE[0]
    eef = d.site_xpos[lift.eef_site].copy()
    hand = d.xmat[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand")].reshape(3, 3)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, hand.ravel())
    q = lift.cube_qpos
    d.qpos[q:q + 7] = np.concatenate([eef, quat])
    for fq in lift.finger_qpos:
        d.qpos[fq] = s - 0.001  # each pad 1 mm into the cube
    mujoco.mj_forward(m, d)
    dist = np.linalg.norm(d.site_xpos[lift.eef_site] - d.xpos[lift.cube_body])
    dx = _forward(lift, m, d)
    assert bool(lift.grasped(dx))
    # The hand is high above the table, so this state also counts as lifted: the shaped
    # term is what the reward pays below the success height.
    terms = lift.reward_terms(dx)
    assert float(terms["reach"]) == pytest.approx(_reach_tanh(dist) / 2.25, rel=1e-4)
    assert float(terms["grasp"]) == pytest.approx(0.25 / 2.25, rel=1e-6)
