"""The train section: the whole compiled training chunk's env steps/s and updates/s, and replay
bytes per transition."""

from __future__ import annotations

import time

import jax
import numpy as np

from bench.agent import frame_spec
from bench.common import FULL_SENSORS, _call, _compile, repeat

REPLAY_TARGET_BYTES = 30_000  # target: camera + palm tactile at most 30 KB per transition


def train_config(num_envs: int, size: int, batch_size: int, chunk_steps: int, capacity: int):
    """The train section's config: TactileReach, camera + tactile + proprio, mp_drqv2.

    Agent defaults except: `batch_size`, a `capacity`-transition replay (the paper's 600,000
    would not fit a CPU's memory at 84 x 84) and seed frames cut to 4 steps per env, the
    fewest after which the replay holds a full n-step transition, so timed chunks all update.
    """
    from vtjax.config import TrainConfig, make_config

    agent = make_config("mp_drqv2", batch_size=batch_size, replay_capacity=max(capacity, 64 * num_envs),
                        num_seed_frames=4 * num_envs)
    return TrainConfig(task="tactile_reach", sensors=FULL_SENSORS, agent=agent, num_envs=num_envs, image_size=size,
                       chunk_steps=chunk_steps)


def bench_train(num_envs: int, size: int, batch_size: int, chunk_steps: int, capacity: int, seconds: float) -> dict:
    from vtjax.train import make_train

    cfg = train_config(num_envs, size, batch_size, chunk_steps, capacity)
    trainer = make_train(cfg)
    t0 = time.perf_counter()
    ts = _call(trainer.init, jax.random.key(0))
    init_s = time.perf_counter() - t0
    compiled, compile_s = _compile(trainer.train_chunk, ts)
    # Warm-up chunks until past the seed frames (at least one), so every timed chunk updates.
    while True:
        ts, summary = jax.block_until_ready(compiled(ts))
        if int(ts.step) >= cfg.agent.num_seed_frames + num_envs:
            break
    state = {"ts": ts, "updates": 0.0}

    def chunk():
        state["ts"], summary = jax.block_until_ready(compiled(state["ts"]))
        state["updates"] += float(summary["updates"])

    chunks, elapsed = repeat(chunk, seconds)
    updates = state["updates"]
    return {"rate": chunks * chunk_steps * num_envs / elapsed, "unit": "env steps/s", "compile_s": compile_s,
            "note": f"{updates / elapsed:.2f} updates/s; compile: train_chunk ({chunk_steps} iterations); "
                    f"init {init_s:.1f} s with its compile"}


def replay_bytes(task: str, size: int) -> dict:
    from vtjax.agents import replay

    spec, action_size = frame_spec(task, FULL_SENSORS, size)
    total = replay.bytes_per_transition(spec, action_size)
    parts = ", ".join(f"{k} {int(np.prod(s.shape)) * np.dtype(s.dtype).itemsize:,} B" for k, s in spec.items())
    pads = spec["tactile"].shape[-1]
    note = f"{parts}; single uint8 frames"
    if pads == 1 and size == 84:
        note += f"; target <= {REPLAY_TARGET_BYTES:,} B: {'met' if total <= REPLAY_TARGET_BYTES else 'NOT met'}"
    return {"rate": total, "unit": "bytes/transition", "compile_s": None, "note": note,
            "host_mb": None, "device_mb": None}


def run(runner, args) -> None:
    size = args.image_size
    for n in args.train_envs:
        label = (f"train tactile_reach mp_drqv2 camera+tactile+proprio {size}px, update batch "
                 f"{args.train_batch}, replay {args.train_capacity:,}")
        runner.run("train", label, n, bench_train, n, size, args.train_batch, args.train_chunk,
                   args.train_capacity, args.seconds)
    runner.run("train", f"replay camera + palm tactile {size}px (tactile_reach)", 1, replay_bytes,
               "tactile_reach", size)
    runner.run("train", f"replay camera + 2 finger pads {size}px (tactile_lift)", 1, replay_bytes,
               "tactile_lift", size)


def describe(args) -> str:
    """The train config the section's rows ran, as a line under the table."""
    cfg = train_config(args.train_envs[0], args.image_size, args.train_batch, args.train_chunk, args.train_capacity)
    return (f"Train config: task {cfg.task}, sensors {'+'.join(cfg.sensors)}, agent {cfg.agent.variant} "
            f"(update batch {cfg.agent.batch_size}, replay {cfg.agent.replay_capacity:,} transitions, "
            f"1 update per {cfg.agent.update_every_steps} agent steps, seed frames 4 per env), "
            f"chunk {cfg.chunk_steps} iterations, image {args.image_size} px; rate = agent steps (all envs) per second")
