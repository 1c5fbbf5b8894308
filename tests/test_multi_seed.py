"""make_multi_seed's layouts: S seeds in one program equal S runs alone.

The quick tests drive the interleaved layouts with toy loop parts (pure arithmetic, compiled
in a second); the slow test trains a tiny real trainer with every layout.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from vtjax.config import TrainConfig, make_config
from vtjax.train import MULTI_SEED_LAYOUTS, LoopParts, Trainer, make_multi_seed, make_train, round_record


@struct.dataclass
class ToyState:
    agent: jax.Array
    buffer: jax.Array
    step: jax.Array
    key: jax.Array


def _toy_trainer(iterations=5, seed_frames=2):
    """A Trainer whose 'env' is a counter and whose 'update' is a keyed affine map of the agent."""

    def collect(ts):
        key, k_upd = jax.random.split(ts.key)
        buffer = ts.buffer + ts.step * 0.5 + jax.random.uniform(key)
        step = ts.step + 1
        return ts.replace(buffer=buffer, step=step, key=key), k_upd, step > seed_frames, {"obs": buffer}

    def update_round(agent, buffer, key, step):
        noise = jax.random.normal(key, agent.shape)
        return 0.9 * agent + 0.1 * buffer + noise * step, {"loss": jnp.stack([jnp.sum(agent), jnp.sum(noise)])}

    def skipped_round():
        return {"loss": jnp.zeros(2)}

    def summarize(out):
        return {"updates": jnp.sum(out["updated"]), "loss": jnp.sum(out["update/loss"]), "obs": jnp.sum(out["obs"])}

    def iteration(ts, _):
        ts, k_upd, due, out = collect(ts)
        agent, upd = jax.lax.cond(due, lambda: update_round(ts.agent, ts.buffer, k_upd, ts.step),
                                  lambda: (ts.agent, skipped_round()))
        return ts.replace(agent=agent), round_record(out, due, upd)

    def train_chunk(ts):
        ts, out = jax.lax.scan(iteration, ts, None, length=iterations)
        return ts, summarize(out)

    def init(key):
        return ToyState(agent=jax.random.normal(key, (3,)), buffer=jnp.zeros(()), step=jnp.zeros((), jnp.int32),
                        key=jax.random.fold_in(key, 1))

    parts = LoopParts(collect=collect, update_round=update_round, skipped_round=skipped_round, summarize=summarize)
    return Trainer(config=None, env=None, init=jax.jit(init), train_chunk=jax.jit(train_chunk), evaluate=None,
                   iterations_per_chunk=iterations, eval_env=None, parts=parts)


@pytest.mark.parametrize("layout", MULTI_SEED_LAYOUTS)
def test_every_layout_equals_each_seed_alone_on_toy_parts(layout):
    trainer = _toy_trainer()
    keys = jax.random.split(jax.random.key(4), 3)
    alone = []
    for k in keys:
        ts = trainer.init(k)
        for _ in range(2):
            ts, summary = trainer.train_chunk(ts)
        alone.append((ts, summary))
    multi = make_multi_seed(trainer, seeds=3, layout=layout)
    state = multi.init(keys)
    for _ in range(2):
        state, summary = multi.train_chunk(state)
    for i, (ts, want) in enumerate(alone):
        np.testing.assert_allclose(np.asarray(state.agent[i]), np.asarray(ts.agent), rtol=1e-5)
        for name in want:
            np.testing.assert_allclose(float(summary[name][i]), float(want[name]), rtol=1e-5)
    assert float(summary["updates"][0]) == 5  # every iteration of the second chunk updated
    assert not np.allclose(np.asarray(state.agent[0]), np.asarray(state.agent[1]))


def test_unknown_layout_is_refused_naming_the_valid_ones():
    with pytest.raises(ValueError, match="unknown multi-seed layout 'pmap'; valid: chunks, interleaved, vmap"):
        make_multi_seed(_toy_trainer(), seeds=2, layout="pmap")


@pytest.mark.slow  # three compiled chunks of a real env: minutes on 2 cores
@pytest.mark.parametrize("layout", ["interleaved", "vmap"])
def test_interleaved_layouts_train_like_each_seed_alone(layout):
    agent = make_config("mp_drqv2", num_train_steps=64, num_seed_frames=16, batch_size=8, replay_capacity=256,
                        hidden_dim=32, feature_dim=16)
    cfg = TrainConfig(task="tactile_reach", sensors=("camera", "proprio"), agent=agent, num_envs=2, horizon=10,
                      image_size=16, chunk_steps=16, eval_episodes=2)
    trainer = make_train(cfg)
    keys = jax.random.split(jax.random.key(2), 2)
    alone = []
    for k in keys:
        ts = trainer.init(k)
        start = [np.asarray(x) for x in jax.tree.leaves(ts.agent.params)]  # the chunk donates ts
        for _ in range(2):
            ts, summary = trainer.train_chunk(ts)
        alone.append((start, ts, summary))
    multi = make_multi_seed(trainer, seeds=2, layout=layout)
    state = multi.init(keys)
    for _ in range(2):
        state, summary = multi.train_chunk(state)
    for i, (start, ts, want) in enumerate(alone):
        assert int(state.step[i]) == int(ts.step) == 64 and float(summary["updates"][i]) == float(want["updates"])
        np.testing.assert_array_equal(np.asarray(state.buffer.written[i]), np.asarray(ts.buffer.written))
        got = jax.tree.leaves(jax.tree.map(lambda x: x[i], state.agent.params))
        moved = np.sqrt(sum(np.sum((np.asarray(p) - np.asarray(p0)) ** 2) for p, p0 in zip(jax.tree.leaves(ts.agent.params), start)))
        apart = np.sqrt(sum(np.sum((np.asarray(g) - np.asarray(p)) ** 2) for g, p in zip(got, jax.tree.leaves(ts.agent.params))))
        assert apart < 0.1 * moved, (layout, i, apart, moved)
        np.testing.assert_allclose(float(summary["critic_loss"][i]), float(want["critic_loss"]), rtol=0.05)
