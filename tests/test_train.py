"""make_train: the compiled collection + update loop, and learning on a small CPU problem.

One trainer is compiled once for the module (a few minutes on 2 cores) and trained for 3,000
agent steps; the tests read its history. (At 2,000 steps the same agent was only 2.6x a
random policy; at 3,000 it reached an eval return of 1.01 against ~0.08 for random.)

Learning configuration (stated here as the issue asks): TactileReach with camera (16 x 16)
and proprio, 25-step episodes, 4 parallel envs, MP-DrQv2 with a smaller network (feature 32,
hidden 128), lr 3e-4, batch 64, 400 seed frames, std linear(1.0 -> 0.2) over the run.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vtjax.agents import make_config
from vtjax.train import TrainConfig, chunks_needed, make_train

STEPS = 3000


@pytest.fixture(scope="module")
def trained():
    agent = make_config("mp_drqv2", num_train_steps=STEPS, num_seed_frames=400, batch_size=64,
                        replay_capacity=20_000, hidden_dim=128, feature_dim=32, lr=3e-4,
                        stddev_schedule=(1.0, 0.2, STEPS))
    cfg = TrainConfig(task="tactile_reach", sensors=("camera", "proprio"), agent=agent, num_envs=4, horizon=25,
                      image_size=16, chunk_steps=50, eval_episodes=8)
    trainer = make_train(cfg)
    ts = trainer.init(jax.random.key(0))
    before = trainer.evaluate(ts.agent, jax.random.key(1))
    history = []
    for _ in range(chunks_needed(cfg)):
        ts, summary = trainer.train_chunk(ts)
        history.append({k: float(v) for k, v in summary.items()})
    after = trainer.evaluate(ts.agent, jax.random.key(1))
    return trainer, ts, history, jax.tree.map(np.asarray, before), jax.tree.map(np.asarray, after)


def _random_policy_return(trainer, key, episodes=8):
    env = trainer.env
    horizon = trainer.config.horizon

    def run(key):
        k_reset, k_act = jax.random.split(key)
        s = jax.vmap(env.reset)(jax.random.split(k_reset, episodes))

        def body(s, k):
            a = jax.random.uniform(k, (episodes, env.action_size), minval=-1, maxval=1)
            return jax.vmap(env.advance)(s, a), None
        s, _ = jax.lax.scan(body, s, jax.random.split(k_act, horizon))
        return s.metrics["return"]

    return np.asarray(jax.jit(run)(key))


def test_steps_and_update_to_data_ratio(trained):
    trainer, ts, history, _, _ = trained
    assert int(ts.step) == STEPS
    # DrQ-v2: one update per 2 agent steps from the step the 400 seed frames are in: with 4
    # envs, 2 updates on each iteration that ends at step 400, 404, ..., 3000.
    updates = sum(h["updates"] for h in history)
    assert updates == 2 * ((STEPS - 400) // 4 + 1)
    assert all(np.isfinite(h["critic_loss"]) and np.isfinite(h["actor_loss"]) for h in history)


def test_replay_holds_every_frame(trained):
    _, ts, _, _, _ = trained
    # Per env: the first reset frame, 750 step frames, and each of the 30 episode ends writes
    # one more slot (the final frame, then the next episode's first).
    np.testing.assert_array_equal(np.asarray(ts.buffer.written), [781] * 4)


def test_learns_to_beat_a_random_policy(trained):
    trainer, _, history, before, after = trained
    random = _random_policy_return(trainer, jax.random.key(2))
    assert after["return"].mean() > 3 * random.mean(), (after["return"].mean(), random.mean())
    assert after["return"].mean() > 2 * before["return"].mean()
    assert history[-1]["train_episode_return"] > history[0]["train_episode_return"]
