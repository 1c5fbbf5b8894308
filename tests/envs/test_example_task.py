"""The worked example of docs/adding-a-task.md (examples/touch_block.py): a task built on the
public API alone resets, steps, renders touch and pays its reward, checked against C MuJoCo."""

import importlib.util
import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from vtjax.envs import Episodes

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _example():
    spec = importlib.util.spec_from_file_location("touch_block", ROOT / "examples" / "touch_block.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


tb = _example()
HORIZON = 3


@pytest.fixture(scope="module")
def env():
    return Episodes(tb.TouchBlock(sensors=("tactile", "proprio", "object"), image_size=16, horizon=HORIZON))


@pytest.fixture(scope="module")
def episodes(env):
    """A batch of 3 resets and the states of HORIZON + 1 steps of small random actions."""
    states = [jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), 3))]
    step = jax.jit(env.batch_step)
    rng = np.random.default_rng(0)
    for _ in range(HORIZON + 1):
        states.append(step(states[-1], jnp.asarray(rng.uniform(-0.3, 0.3, (3, env.action_size)), jnp.float32)))
    return states


def _c_forward(env, data, i):
    m = env.unwrapped.mj_model
    d = mujoco.MjData(m)
    for field in ("qpos", "qvel", "mocap_pos", "mocap_quat"):
        getattr(d, field)[:] = np.asarray(getattr(data, field))[i]
    mujoco.mj_forward(m, d)
    return m, d


def test_the_reset_places_the_block_and_the_object_state_and_reward_are_c_mujocos(env, episodes):
    reset = episodes[0]
    obs = np.asarray(reset.obs["object"])
    assert obs.shape == (3, 6) and reset.obs["tactile"].shape == (3, 16, 16, 1)
    for i in range(3):
        _, d = _c_forward(env, reset.data, i)
        top, pad = d.site("block_top").xpos, d.site("palm_pad").xpos
        np.testing.assert_allclose(obs[i], np.concatenate([top, top - pad]), atol=2e-5)
        assert tb.TouchBlock.x_range[0] <= top[0] <= tb.TouchBlock.x_range[1]
        assert tb.TouchBlock.y_range[0] <= top[1] <= tb.TouchBlock.y_range[1]
        assert np.isclose(top[2], 0.8 + 2 * tb.BLOCK_HALF)  # on the table top
        want = (1 - np.tanh(10 * np.linalg.norm(pad - top))) / 2.25  # far from the block: no success
        assert float(reset.reward[i]) == 0.0  # a reset pays nothing; its terms are reported
        assert float(reset.metrics["reward/reach"][i]) == pytest.approx(want, abs=1e-5)
    assert len({tuple(np.round(o[:2], 4)) for o in obs}) == 3  # each key its own placement


def test_a_step_pays_its_reward_term_short_of_success(episodes):
    for state in episodes[1:]:
        assert not np.any(np.asarray(state.metrics["success"]))
        np.testing.assert_allclose(np.asarray(state.reward), np.asarray(state.metrics["reward/reach"]), rtol=1e-6)
        assert np.all(np.asarray(state.reward) > 0)


def test_the_episodes_auto_reset_at_the_horizon(env, episodes):
    assert [int(s.metrics["episodes"][0]) for s in episodes] == [0] * HORIZON + [1, 1]
    assert bool(episodes[HORIZON].done[0]) and not bool(episodes[HORIZON + 1].done[0])
    assert np.all(np.isfinite(np.asarray(episodes[-1].obs["proprio"])))


def test_pressing_the_pad_into_the_block_succeeds_and_shows_in_the_tactile_image(env, episodes):
    task = env.unwrapped
    data = jax.tree.map(lambda x: x[0], episodes[0].data)
    # The block's top 2 mm above the pad's face: the pad presses 2 mm into it.
    pad = np.asarray(jax.jit(lambda d: mjx.kinematics(task.mjx_model, d).site_xpos[task.pad_site])(data))
    pos = pad - np.array([0.0, 0.0, tb.BLOCK_HALF - 0.002])
    data = data.replace(mocap_pos=data.mocap_pos.at[task.mocap_id].set(pos))
    pressed = jax.jit(lambda d: mjx.forward(task.mjx_model, d))(data)
    reward, success = jax.jit(task.reward)(pressed)
    assert bool(success) and float(reward) == 1.0
    imprint = np.asarray(jax.jit(task.imprints)(pressed))
    assert imprint.shape == (1, 16, 16) and imprint.max() > 1e-3  # metres of membrane pressed in
    m, d = _c_forward(env, jax.tree.map(lambda x: x[None], pressed), 0)
    depths = [-d.contact[k].dist for k in range(d.ncon)
              if {d.contact[k].geom1, d.contact[k].geom2} == {task.pad_geoms[0], task.block_geom}]
    assert depths and max(depths) > 1e-4  # C MuJoCo sees the pad in the block as well
