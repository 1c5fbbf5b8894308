"""vtjax.playground: the MjxEnv interface (quick, shapes only) and a short Brax PPO run (slow tier).

The interface test traces reset and step with `jax.eval_shape` (nothing compiles); it runs
with or without mujoco_playground. The PPO run needs the `playground` extra and is skipped
only where it is absent.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vtjax.playground as vpg


def test_interface_proprio():
    env = vpg.make("door")
    assert env.action_size == 6 and env.observation_size == 14
    assert env.dt == pytest.approx(0.05) and env.sim_dt == pytest.approx(0.005) and env.n_substeps == 10
    assert env.mj_model is env.env.mj_model and env.mjx_model is env.env.mjx_model
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    assert isinstance(state, vpg.State)
    assert state.obs.shape == (14,) and state.obs.dtype == jnp.float32
    assert set(state.metrics) == {"success", "contact", "reward/reach", "reward/turn"}  # Door's reward terms
    nxt = jax.eval_shape(env.step, state, jax.ShapeDtypeStruct((6,), jnp.float32))
    assert jax.tree.structure(nxt) == jax.tree.structure(state)  # a loop carry for the trainer's scan
    assert nxt.done.dtype == jnp.float32 and nxt.reward.shape == ()
    # A metric a wrapper added (Brax's EvalWrapper adds "reward") survives a step, so the carry
    # of the wrapper's scan keeps its structure.
    state.metrics["reward"] = state.reward
    nxt = jax.eval_shape(env.step, state, jax.ShapeDtypeStruct((6,), jnp.float32))
    assert set(nxt.metrics) == {"success", "contact", "reward/reach", "reward/turn", "reward"}
    if vpg.HAVE_PLAYGROUND:
        from mujoco_playground._src import mjx_env

        assert isinstance(env, mjx_env.MjxEnv)


def test_interface_pixels_layout():
    env = vpg.make("tactile_lift", sensors=("camera", "tactile", "proprio"), image_size=16)
    size = env.observation_size
    assert size == {"state": (18,), "pixels/camera": (16, 16, 3), "pixels/tactile": (16, 16, 2)}


def test_vector_sensors_are_one_flat_state():
    """proprio and object state concatenated, proprio first, flat without images and under
    "state" with them (TactileLift: 18 proprio + 10 object)."""
    env = vpg.make("tactile_lift", sensors=("proprio", "object"))
    assert env.observation_size == 28
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    assert state.obs.shape == (28,) and state.obs.dtype == jnp.float32
    assert vpg.make("door", sensors=("object",)).observation_size == 14
    pixels = vpg.make("tactile_lift", sensors=("camera", "proprio", "object"), image_size=16).observation_size
    assert pixels == {"state": (28,), "pixels/camera": (16, 16, 3)}
    obs = {"proprio": jnp.arange(3.0), "object": jnp.arange(3.0, 5.0)}
    np.testing.assert_array_equal(env._obs(obs), np.arange(5.0))


def test_unknown_task_is_refused():
    with pytest.raises(ValueError, match="valid tasks"):
        vpg.make("drawer")


def _device_put_replicated(x, devices):
    """jax.device_put_replicated's documented drop-in: a leading axis of one copy per device."""
    return jax.tree.map(lambda a: jax.device_put(jnp.stack([jnp.asarray(a)] * len(devices))), x)


@pytest.mark.slow
def test_brax_ppo_trains_a_few_thousand_steps(monkeypatch):
    pytest.importorskip("mujoco_playground")
    # Brax 0.14.2's ppo.train still calls jax.device_put_replicated, which jax 0.10 removed.
    if not hasattr(jax, "device_put_replicated") or "device_put_replicated" in getattr(jax, "_deprecations", {}):
        monkeypatch.setattr(jax, "device_put_replicated", _device_put_replicated, raising=False)
    ppo = pytest.importorskip("brax.training.agents.ppo.train")
    from brax.training.agents.ppo import networks as ppo_networks
    from mujoco_playground import wrapper

    env = vpg.make("tactile_reach")
    seen = []
    _, params, metrics = ppo.train(
        env, num_timesteps=2_000, episode_length=20, num_envs=8, batch_size=8, num_minibatches=2,
        unroll_length=5, num_updates_per_batch=1, num_evals=2, num_eval_envs=8,
        network_factory=functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=(16,),
                                          value_hidden_layer_sizes=(16,)),
        wrap_env_fn=functools.partial(wrapper.wrap_for_brax_training, full_reset=True),
        progress_fn=lambda step, m: seen.append((step, m)), seed=0)
    assert seen and seen[-1][0] >= 2_000
    assert np.isfinite(float(metrics["eval/episode_reward"]))
    assert "eval/episode_success" in metrics
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(params))
