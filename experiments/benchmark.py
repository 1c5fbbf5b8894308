"""Throughput benchmarks: prints a table and appends a dated section to BENCHMARKS.md.

    python experiments/benchmark.py                      # everything, default batch sizes
    python experiments/benchmark.py --only physics --batch 1,16,128
    python experiments/benchmark.py --no-write           # print only

Each measurement: compile (first call, timed separately), one warm-up call, then repeated
calls for at least --seconds; rates are control steps (20 Hz env steps) per second summed
over the batch. Baselines run in the same process, side by side, so ratios hold on a noisy
machine.
"""

from __future__ import annotations

import argparse
import datetime
import os
import pathlib
import platform
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

import vtjax  # noqa: E402  (sets CPU XLA flags before jax starts)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
STEPS_PER_CALL = 10  # control steps per jitted call (a lax.scan), as a training loop does


def _timed(fn, *args, seconds: float):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(fn(*args))
    n, t0 = 0, time.perf_counter()
    while True:
        out = jax.block_until_ready(fn(*args))
        n += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return compile_s, elapsed / n


def bench_physics(task: str, batch: int, seconds: float) -> dict:
    """MJX env control steps/s (OSC + 10 physics substeps + reward + auto-reset)."""
    env = vtjax.make(task, sensors=("proprio",))
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), batch))
    actions = jax.random.uniform(jax.random.key(1), (STEPS_PER_CALL, batch, env.action_size), minval=-1, maxval=1)

    @jax.jit
    def run(s, a):
        return jax.lax.scan(lambda s, a_t: (jax.vmap(env.step)(s, a_t), None), s, a)[0]

    compile_s, per_call = _timed(run, states, actions, seconds=seconds)
    return {"what": f"physics {task}", "batch": batch, "steps_per_s": batch * STEPS_PER_CALL / per_call,
            "compile_s": compile_s}


def bench_render(task: str, batch: int, seconds: float, what: str, size: int = 84) -> dict:
    """Camera images/s or tactile imprints/s (all pads of one env = one imprint each) at 84 x 84."""
    env = vtjax.make(task, sensors=("camera", "tactile", "proprio"), image_size=size)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), batch))
    if what == "camera":
        fn = jax.jit(jax.vmap(lambda s: env.render(s)["rgb"]))
        per_call = batch
    else:
        fn = jax.jit(jax.vmap(lambda s: env.imprints(s.data, s.info["sys"])))
        per_call = batch * len(env.pad_geoms)
    compile_s, dt = _timed(fn, states, seconds=seconds)
    unit = "images/s" if what == "camera" else "imprints/s"
    return {"what": f"{what} {task} {size}px", "batch": batch, "steps_per_s": per_call / dt, "compile_s": compile_s,
            "note": unit}


def bench_full_env(task: str, batch: int, seconds: float) -> dict:
    """Env control steps/s with camera + tactile + proprio at 84 x 84 (physics + both renderers)."""
    env = vtjax.make(task, sensors=("camera", "tactile", "proprio"))
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), batch))
    actions = jax.random.uniform(jax.random.key(1), (STEPS_PER_CALL, batch, env.action_size), minval=-1, maxval=1)

    @jax.jit
    def run(s, a):
        return jax.lax.scan(lambda s, a_t: (env.batch_step(s, a_t), None), s, a)[0]

    compile_s, per_call = _timed(run, states, actions, seconds=seconds)
    return {"what": f"env camera+tactile+proprio {task}", "batch": batch,
            "steps_per_s": batch * STEPS_PER_CALL / per_call, "compile_s": compile_s}


def bench_c_mujoco(task: str, seconds: float) -> dict:
    """C MuJoCo mj_step on the same model (no controller), as control steps/s (10 substeps each)."""
    env = vtjax.make(task, sensors=("proprio",))
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:7] = vtjax.envs.panda.INIT_QPOS
    mujoco.mj_forward(m, d)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(100):
            mujoco.mj_step(m, d)
        n += 100
    rate = n / (time.perf_counter() - t0)
    return {"what": f"C MuJoCo {task}", "batch": 1, "steps_per_s": rate / env.n_substeps, "compile_s": 0.0,
            "note": f"{rate:.0f} physics steps/s"}


def versions() -> str:
    import flax
    import optax
    from mujoco import mjx  # noqa: F401

    return (f"python {platform.python_version()}, jax {jax.__version__} ({jax.default_backend()}), "
            f"mujoco {mujoco.__version__}, flax {flax.__version__}, optax {optax.__version__}")


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    devices = ", ".join(sorted({d.device_kind for d in jax.devices()}))
    return f"{cpu}, {os.cpu_count()} cores, devices: {devices}"


def table(rows: list[dict]) -> str:
    out = ["| what | batch | rate (control steps/s unless noted) | compile s | note |", "|---|---:|---:|---:|---|"]
    for r in rows:
        out.append(f"| {r['what']} | {r['batch']} | {r['steps_per_s']:,.0f} | {r['compile_s']:.1f} | {r.get('note', '')} |")
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", default="physics,render,env",
                   help="comma list of sections: physics, render, env (default: all three)")
    p.add_argument("--tasks", default=",".join(vtjax.TASKS), help="comma list of tasks (default: all)")
    p.add_argument("--batch", default="1,16,128", help="comma list of batch sizes (default: 1,16,128)")
    p.add_argument("--seconds", type=float, default=3.0, help="minimum timed seconds per measurement (default: 3)")
    p.add_argument("--no-write", action="store_true", help="print the table but do not append to BENCHMARKS.md")
    args = p.parse_args(argv)
    sections = [s for s in args.only.split(",") if s]
    valid = {"physics", "render", "env"}
    bad = [s for s in sections if s not in valid]
    if bad:
        p.error(f"unknown section(s) {', '.join(bad)}; valid: {', '.join(sorted(valid))}")
    tasks = [t for t in args.tasks.split(",") if t]
    for t in tasks:
        if t not in vtjax.TASKS:
            p.error(f"unknown task {t!r}; valid: {', '.join(vtjax.TASKS)}")
    try:
        batches = [int(b) for b in args.batch.split(",")]
    except ValueError:
        p.error(f"--batch must be a comma list of integers, got {args.batch!r}")
    if any(b <= 0 for b in batches):
        p.error("--batch sizes must be positive")

    rows = []
    if "physics" in sections:
        for task in tasks:
            rows.append(bench_c_mujoco(task, args.seconds))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
            for b in batches:
                rows.append(bench_physics(task, b, args.seconds))
                print(table(rows[-1:]).splitlines()[-1], flush=True)
    if "render" in sections:
        for task in tasks:
            for what in ("camera", "tactile"):
                for b in batches:
                    rows.append(bench_render(task, b, args.seconds, what))
                    print(table(rows[-1:]).splitlines()[-1], flush=True)
    if "env" in sections:
        for task in tasks:
            for b in batches:
                rows.append(bench_full_env(task, b, args.seconds))
                print(table(rows[-1:]).splitlines()[-1], flush=True)
    text = table(rows)
    header = (f"## {datetime.date.today().isoformat()}: {', '.join(sections)}\n\n"
              f"Machine: {machine()}  \nVersions: {versions()}  \n"
              f"Command: `python experiments/benchmark.py {' '.join(argv if argv is not None else sys.argv[1:])}`\n\n")
    print()
    print(header + text)
    if not args.no_write:
        path = ROOT / "BENCHMARKS.md"
        existing = path.read_text() if path.exists() else "# Benchmarks\n\nProduced by `experiments/benchmark.py`.\n"
        path.write_text(existing.rstrip() + "\n\n" + header + text + "\n")
        print(f"\nappended to {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
