"""The distill section: a student's behaviour-cloning update beside the RL update of the same
variant and batch (updates/s, ms per update), and the distillation loop's env steps/s."""

from __future__ import annotations

import jax

from bench.agent import bench_agent_update, describe_agent_input, update_inputs
from bench.common import _call, _compile, repeat, timed

TEACHER_TASK = "door"  # the loop row's teacher: experiments/results/door/state, its best seed


def bench_bc_update(config_name: str, batch: int, size: int, updates_per_call: int, seconds: float) -> dict:
    """`drqv2.update_bc` updates/s: `updates_per_call` in one compiled lax.scan, state donated."""
    from vtjax.agents import drqv2

    spec, config, state, data = update_inputs(config_name, batch, size)

    def run(state, data, key):
        def one(s, k):
            s, metrics = drqv2.update_bc(s, data, k)
            return s, metrics["bc_loss"]
        return jax.lax.scan(one, state, jax.random.split(key, updates_per_call))[0]

    compile_s, per_call = timed(jax.jit(run, donate_argnums=0), state, data, jax.random.key(1),
                                seconds=seconds, carry=True)
    rate = updates_per_call / per_call
    return {"rate": rate, "unit": "updates/s", "compile_s": compile_s,
            "note": f"{1000 / rate:.0f} ms/update; {describe_agent_input(spec, config.frame_stack, config.fusion)}; "
                    f"encoder + actor, no critic; compile: scan of {updates_per_call} update(s)"}


def bench_distill_loop(num_envs: int, size: int, batch: int, every: int, chunk_steps: int, seconds: float) -> dict:
    """The compiled distillation chunk (make_distill: teacher labels, the mixture at beta 0.5, so
    both policies act, and the cloning updates) in env steps/s, timed from the second chunk."""
    import pathlib

    from vtjax import config as C
    from vtjax.distill import make_distill
    from vtjax.runs.policy import load_teacher

    root = pathlib.Path(__file__).resolve().parents[2] / "results" / TEACHER_TASK / "state"
    teacher, record = load_teacher(root)
    agent = C.make_config("mp_drqv2", batch_size=batch, update_every_steps=every, num_seed_frames=0,
                          replay_capacity=max(64 * num_envs, 20_000))
    cfg = C.TrainConfig(task=TEACHER_TASK, agent=agent, num_envs=num_envs, image_size=size, chunk_steps=chunk_steps)
    trainer = make_distill(cfg, teacher, C.DistillConfig(handover=(0.5, 0.5, 1)))
    ts = _call(trainer.init, jax.random.key(0))
    compiled, compile_s = _compile(trainer.train_chunk, ts)
    ts, _ = jax.block_until_ready(compiled(ts))  # the first chunk fills the replay a little first
    state = {"ts": ts, "updates": 0.0}

    def chunk():
        state["ts"], summary = jax.block_until_ready(compiled(state["ts"]))
        state["updates"] += float(summary["updates"])

    chunks, elapsed = repeat(chunk, seconds)
    return {"rate": chunks * chunk_steps * num_envs / elapsed, "unit": "env steps/s", "compile_s": compile_s,
            "note": f"{state['updates'] / elapsed:.2f} updates/s (batch {batch}, 1 per {every} agent steps); "
                    f"{TEACHER_TASK}, teacher seed {record['seed']}, beta 0.5; compile: chunk of {chunk_steps}"}


def run(runner, args) -> None:
    size, secs = args.image_size, args.seconds
    for b in args.distill_batches:
        runner.run("distill", f"distill bc multipath {size}px", b, bench_bc_update, "multipath", b, size,
                   args.updates_per_call, secs)
        runner.run("distill", f"distill rl multipath {size}px", b, bench_agent_update, "multipath", b, size,
                   args.updates_per_call, secs)
    for n in args.train_envs:
        runner.run("distill", f"distill loop {TEACHER_TASK} mp_drqv2 camera+tactile+proprio {size}px", n,
                   bench_distill_loop, n, size, args.distill_batches[0], 32, args.train_chunk, secs)
