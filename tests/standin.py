"""A stand-in trainer with fault hooks: make_train's and make_multi_seed's interfaces over a few
numbers, so the run loop runs in milliseconds. Imported by tests/runs/test_loop.py and, through
tests/experiments/_reliability_support.py, by the experiments tests (pytest puts tests/ on
sys.path; not collected: no test_ prefix)."""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp

from vtjax.runs.loop import Builders


@dataclasses.dataclass(frozen=True)
class FakeTrainer:
    config: object
    init: object
    train_chunk: object
    evaluate: object
    iterations_per_chunk: int


# The stand-in's parameter count differs per task, so a checkpoint of another task's run does
# not fit (as a real TrainState of another task does not).
TASK_SIZES = {"tactile_reach": 2, "door": 3, "tactile_lift": 4}

# Fault hooks, read by the stand-in's train_chunk after each chunk (host side): agent step ->
# what to do. Tests set them and clear them (FAULTS.clear()).
FAULTS: dict = {}


def fake_make_train(cfg):
    """make_train's interface (its config validation included) over a few numbers, so the host
    loop runs in milliseconds. Deterministic: a resume continues the same trajectory."""
    from flax import struct

    from vtjax.config import validate

    validate(cfg)

    @struct.dataclass
    class TS:
        agent: dict
        key: jax.Array
        step: jax.Array

    n = cfg.chunk_steps * cfg.num_envs
    size = TASK_SIZES[cfg.task]

    def init(key):
        return TS(agent={"w": jnp.zeros(size), "b": jnp.ones(())}, key=key, step=jnp.zeros((), jnp.int32))

    @jax.jit
    def core(ts):
        key, sub = jax.random.split(ts.key)
        w = ts.agent["w"] + jax.random.uniform(sub, (size,))
        ts = ts.replace(agent={"w": w, "b": ts.agent["b"]}, key=key, step=ts.step + n)
        return ts, {"updates": jnp.float32(n / 2), "critic_loss": w[0], "actor_loss": -w[1],
                    "train_episodes": jnp.float32(1.0), "train_episode_return": w[1],
                    "nonfinite_obs": jnp.float32(0.0)}

    def train_chunk(ts):
        ts, summary = core(ts)
        fault = FAULTS.get(int(ts.step))
        if fault is not None:
            kind, arg = fault
            if kind == "nan_loss":
                summary = {**summary, arg: jnp.float32(jnp.nan)}
            elif kind == "nonfinite_obs":
                summary = {**summary, "nonfinite_obs": jnp.float32(arg)}
            elif kind == "nan_param":
                ts = ts.replace(agent={**ts.agent, arg: ts.agent[arg] * jnp.nan})
            elif kind == "signal":  # delivered while the chunk "runs"
                for signum in arg:
                    os.kill(os.getpid(), signum)
        return ts, summary

    def evaluate(agent, key):
        ret = agent["w"][0] + jax.random.uniform(key, (cfg.eval_episodes,))
        return {"return": ret, "success": ret > 1.0, "contacts": jnp.zeros(cfg.eval_episodes)}

    return FakeTrainer(cfg, jax.jit(init), train_chunk, jax.jit(evaluate), cfg.chunk_steps)


def fake_make_multi_seed(trainer, seeds: int, layout: str = "chunks"):
    """make_multi_seed's interface over the stand-in: its host-side chunk (with the fault hooks)
    for each seed in turn, the states and summaries stacked."""
    from vtjax.train import MultiSeedTrainer, seed_slice, stack_seeds

    def train_chunk(stacked):
        return stack_seeds([trainer.train_chunk(seed_slice(stacked, i)) for i in range(seeds)])

    return MultiSeedTrainer(trainer=trainer, seeds=seeds, init=None, train_chunk=train_chunk, evaluate=None)


# What loop.run(..., builders=FAKE) and run.py's main(..., builders=FAKE) train.
FAKE = Builders(make_train=fake_make_train, make_multi_seed=fake_make_multi_seed)
