"""The state-based agent (`state_drqv2`): DrQ-v2's actor-critic on the vector sensors alone."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vtjax.agents import drqv2, frame_stack, replay
from vtjax.config import make_config
from vtjax.runs import policy

SPEC = {"proprio": jax.ShapeDtypeStruct((14,), jnp.float32), "object": jax.ShapeDtypeStruct((6,), jnp.float32),
        "contact": jax.ShapeDtypeStruct((), jnp.bool_)}
ACTIONS = 6


@pytest.fixture(scope="module")
def config():
    return make_config("state_drqv2", batch_size=32)


@pytest.fixture(scope="module")
def agent(config):
    return drqv2.init(jax.random.key(0), config, SPEC, ACTIONS)


def _buffer(config, steps=40, envs=2):
    """A replay of `steps` random transitions per env, one-frame stacks."""
    rng = np.random.default_rng(0)
    frame = lambda: {"proprio": jnp.asarray(rng.normal(size=(envs, 14)), jnp.float32),  # noqa: E731
                     "object": jnp.asarray(rng.normal(size=(envs, 6)), jnp.float32), "contact": jnp.zeros(envs, bool)}
    buf = replay.init(SPEC, ACTIONS, envs, capacity=envs * 64, frame_stack=config.frame_stack, nstep=config.nstep,
                      discount=config.discount)
    buf = replay.add_first(buf, frame())
    for _ in range(steps):
        action = jnp.asarray(rng.uniform(-1, 1, (envs, ACTIONS)), jnp.float32)
        reward = jnp.asarray(rng.uniform(0, 1, envs), jnp.float32)
        buf = replay.add(buf, frame(), action, reward, jnp.zeros(envs, bool), frame())
    return buf


def test_no_encoder_parameters_and_the_features_are_the_vectors(agent, config):
    assert jax.tree.leaves(agent.params["encoder"]) == []
    frames = {"proprio": jnp.arange(14.0)[None, None], "object": 100 + jnp.arange(6.0)[None, None],
              "contact": jnp.zeros((1, 1), bool)}
    obs = frame_stack.stack_frames(frames)
    assert obs["proprio"].shape == (1, 14) and obs["object"].shape == (1, 6)  # one frame: nothing stacked
    encoder, _, _ = drqv2._networks(config, ACTIONS)
    features = encoder.apply(agent.params["encoder"], obs)
    np.testing.assert_array_equal(features, np.concatenate([np.arange(14.0), 100 + np.arange(6.0)])[None])
    assert drqv2.augment(jax.random.key(1), obs, config) == obs  # nothing to shift
    # Hidden width 256, DrQ-v2's 50-unit trunk on the 20 state values.
    assert agent.params["actor"]["params"]["trunk"]["linear"]["kernel"].shape == (20, 50)
    assert agent.params["actor"]["params"]["policy0"]["kernel"].shape == (50, 256)
    assert agent.params["critic"]["params"]["q1_0"]["kernel"].shape == (50 + ACTIONS, 256)


def test_updates_on_replay_batches_fit_the_critic_and_move_the_actor(agent, config):
    buf = _buffer(config)
    batch = replay.sample(buf, jax.random.key(2), config.batch_size)
    assert batch["obs"]["object"].shape == (32, 6) and batch["next_obs"]["proprio"].shape == (32, 14)
    update = jax.jit(drqv2.update)
    state, first = update(agent, batch, jax.random.key(3), 0)
    for i in range(30):
        state, metrics = update(state, batch, jax.random.key(4 + i), 0)
    assert float(metrics["critic_loss"]) < 0.5 * float(first["critic_loss"])
    moved = jax.tree.map(lambda a, b: float(jnp.abs(a - b).max()), state.params["actor"], agent.params["actor"])
    assert max(jax.tree.leaves(moved)) > 0


def test_policy_file_round_trips_without_encoder_arrays(agent, tmp_path):
    path = tmp_path / "policy.npz"
    policy.save_policy(path, agent, step=7)
    assert not [n for n in np.load(path).files if n.startswith("encoder")]
    loaded, step = policy.load_policy(path, agent)
    assert step == 7
    obs = {"proprio": jnp.ones((3, 14)), "object": jnp.ones((3, 6)), "contact": jnp.zeros(3, bool)}
    np.testing.assert_array_equal(drqv2.act(loaded, obs, 0, jax.random.key(0), True),
                                  drqv2.act(agent, obs, 0, jax.random.key(0), True))
