"""The "object" sensor (robosuite's object-state) against C MuJoCo, computed here by hand.

States come from the shared env programs (`compiled`: reset, then random actions); C MuJoCo
gets each state's positions and episode fields and runs mj_forward, and every entry is
rebuilt from C's own body, site and joint values with robosuite's formulas.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

import vtjax
import vtjax.gym
from test_base import _c_data, _c_model

SIZES = {"tactile_reach": 6, "door": 14, "tactile_lift": 10}


def _expected(task, env, d) -> dict[str, np.ndarray]:
    """robosuite's object-state of C MuJoCo data `d`, entry by entry."""
    if task == "tactile_reach":
        target, pad = d.site(f"target_{env.target}").xpos, d.site("palm_pad").xpos
        return {"target_pos": target, "target_to_eef_pos": target - pad}
    if task == "door":
        door, handle, eef = d.body("door").xpos, d.site("handle").xpos, d.site("palm_pad").xpos
        return {"door_pos": door, "handle_pos": handle, "door_to_eef_pos": door - eef,
                "handle_to_eef_pos": handle - eef, "hinge_qpos": d.joint("hinge").qpos,
                "handle_qpos": d.joint("latch").qpos}
    w, x, y, z = d.body("cube").xquat
    cube = d.body("cube").xpos
    return {"cube_pos": cube, "cube_quat": np.array([x, y, z, w]), "gripper_to_cube_pos": d.site("eef").xpos - cube}


def _states(compiled):
    """A reset batch and the batch after 6 random steps (unbatched states of each)."""
    keys = compiled.keys(seed=11)
    state = compiled.reset(keys)
    out = [state]
    rng = np.random.default_rng(0)
    for _ in range(6):
        action = rng.uniform(-1, 1, (keys.shape[0], compiled.env.action_size))
        state = compiled.step(state, jnp.asarray(action, jnp.float32))
    out.append(state)
    return [jax.tree.map(lambda x, i=i: x[i], s) for s in out for i in range(keys.shape[0])]


def test_object_state_matches_c_mujoco(compiled):
    env = compiled.env.unwrapped
    # mjx.kinematics first: a stepped state's poses are those before its last substep, as in C.
    fn = jax.jit(lambda sys, d: env.object_state(mjx.kinematics(env.model_with(sys), d)))
    for state in _states(compiled):
        got = fn(state.info["sys"], state.data)
        d = _c_data(_c_model(env, state.info["sys"]), state.data)
        want = _expected(env.name, env, d)
        assert set(got) == set(want)
        for name, value in want.items():
            np.testing.assert_allclose(np.asarray(got[name]), value, atol=2e-5, err_msg=f"{env.name} {name}")


def test_object_observation_concatenates_the_entries(compiled):
    """make(task, sensors=("proprio", "object")).observe on the shared programs' states: the
    entries in `object_state`'s order, float32, and proprio as the proprio-only env's."""
    task = compiled.env.unwrapped.name
    env = vtjax.make(task, sensors=("proprio", "object"), horizon=compiled.env.horizon).unwrapped
    states = _states(compiled)[compiled.keys().shape[0]:]  # the stepped ones
    observe = jax.jit(env.observe)
    entries = jax.jit(lambda d: env.object_state(d))  # a jitted dict comes back in key order
    order = list(_expected(task, env, _c_data(env.mj_model, states[0].data)))  # robosuite's order
    for state in states:
        obs = observe(state).obs
        assert set(obs) == {"proprio", "object"} and obs["object"].dtype == jnp.float32
        assert obs["object"].shape == (SIZES[task],)
        got = entries(state.data)
        np.testing.assert_array_equal(obs["object"], np.concatenate([np.ravel(got[k]) for k in order]))
        np.testing.assert_array_equal(obs["proprio"], state.obs["proprio"])
    assert env.observation_spec["object"].shape == (SIZES[task],)
    space = vtjax.gym.observation_space(env)["object"]
    assert space.shape == (SIZES[task],) and space.dtype == np.float32 and np.isinf(space.low).all()


@pytest.mark.slow
@pytest.mark.parametrize("task", ["door", "tactile_lift"])
def test_object_state_under_dr_dynamics_matches_c_mujoco(task):
    """Episode model fields (TactileLift's cube size and mass, Door's frame pose, DR's physics)
    written into C MuJoCo: the reset's object state is C's. Slow tier: the quick tier's C test
    already writes each episode's fields into C; DR's physics fields move no pose at a reset."""
    env = vtjax.make(task, sensors=("proprio", "object"), dr="dynamics")
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(4), 3))
    u = env.unwrapped
    for i in range(3):
        state = jax.tree.map(lambda x: x[i], states)
        d = _c_data(_c_model(u, state.info["sys"]), state.data)
        want = np.concatenate([np.ravel(v) for v in _expected(task, u, d).values()])
        np.testing.assert_allclose(np.asarray(state.obs["object"]), want, atol=2e-5)
