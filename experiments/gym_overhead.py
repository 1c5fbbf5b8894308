"""Overhead of the Gymnasium adapter (vtjax.gym) over the raw jitted batched step.

    python experiments/gym_overhead.py --task door --sensors proprio --num-envs 64 --steps 200

Times one control step of every env three ways on the same compiled program: `raw`, the
adapter's `env.batch_step` called from Python with the state kept on the device (the result
blocked on each step, as any host loop must); `numpy`, `VectorEnv.step` with NumPy actions
and NumPy observations, rewards, flags and info out; `torch`, the same with torch tensors in
and out through DLPack. Prints one JSON line per mode: median ms per step over the steps.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import vtjax  # noqa: F401  (sets CPU XLA flags before jax starts)
import jax
import numpy as np

import vtjax.gym as vgym


def _median_ms(fn, steps: int) -> float:
    times = []
    for _ in range(steps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="door", help="one of vtjax.TASKS (default door)")
    p.add_argument("--sensors", default="proprio", help="comma-separated sensors (default proprio)")
    p.add_argument("--num-envs", type=int, default=64, help="envs per batch (default 64)")
    p.add_argument("--image-size", type=int, default=84, help="camera/tactile side in pixels (default 84)")
    p.add_argument("--horizon", type=int, default=500, help="episode length (default 500)")
    p.add_argument("--steps", type=int, default=100, help="timed steps per mode (default 100)")
    a = p.parse_args(argv)
    vec = vgym.make_vec(a.task, num_envs=a.num_envs, sensors=a.sensors, image_size=a.image_size, horizon=a.horizon)
    n, k = a.num_envs, vec.env.action_size
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (n, k)).astype(np.float32)
    vec.reset(seed=0)
    t = time.perf_counter()
    vec.step(actions)  # compiles (or loads) the step
    compile_s = time.perf_counter() - t
    device_actions = jax.numpy.asarray(actions)
    state = {"s": vec.state}

    def raw():
        state["s"] = jax.block_until_ready(vec._step_fn(state["s"], device_actions))

    for _ in range(3):
        raw()
    rows = [{"mode": "raw", "ms": _median_ms(raw, a.steps)}]
    for _ in range(3):
        vec.step(actions)
    rows.append({"mode": "numpy", "ms": _median_ms(lambda: vec.step(actions), a.steps)})
    try:
        import torch

        tv = vgym.make_vec(a.task, num_envs=n, sensors=a.sensors, image_size=a.image_size, horizon=a.horizon,
                           output="torch")
        tv.reset(seed=0)
        torch_actions = torch.from_numpy(actions)
        for _ in range(3):
            tv.step(torch_actions)
        rows.append({"mode": "torch", "ms": _median_ms(lambda: tv.step(torch_actions), a.steps)})
    except ImportError:
        pass
    base = rows[0]["ms"]
    common = {"task": a.task, "sensors": a.sensors, "num_envs": n, "image_size": a.image_size, "steps": a.steps,
              "first_step_s": round(compile_s, 1), "jax": jax.__version__, "python": platform.python_version()}
    for r in rows:
        r.update(common, overhead_ms=r["ms"] - base, overhead_pct=100.0 * (r["ms"] - base) / base)
        print(json.dumps(r))
    return rows


if __name__ == "__main__":
    main()
