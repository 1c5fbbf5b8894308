"""Overhead of the Gymnasium adapter (vtjax.gym) over the raw jitted batched step.

    python experiments/tools/gym_overhead.py --task door --sensors proprio --num-envs 64 --steps 200

Times one control step of every env three ways on the same compiled program: `raw`, the
adapter's `env.batch_step` called from Python with the state kept on the device (the result
blocked on each step, as any host loop must); `numpy`, `VectorEnv.step` with NumPy actions
and NumPy observations, rewards, flags and info out; `torch`, the same with torch tensors in
and out through DLPack. With `--playground`, two more rows on programs of their own:
`advance`, the vmapped task-env step (`env.unwrapped.step`: no auto-reset, what Playground's
interface asks for), and `playground`, the vmapped step of `vtjax.playground`'s MjxEnv
adapter; their difference is the adapter's (overhead_ms against `advance`).

Timing is `bench/common.py`'s, the benchmarks' own: after 3 untimed calls of each mode, the
modes are timed in turn within each of `--steps` rounds (`alternate`, each call timed by
`once`), so a drift in the machine's speed falls on all of them alike; each mode steps on
from the states its last step left. Prints one JSON line per mode: median ms per step over
the steps.
"""

from __future__ import annotations

import argparse
import functools
import json
import platform

import vtjax  # noqa: F401  (sets CPU XLA flags before jax starts)
import jax
import numpy as np

import vtjax.gym as vgym

from bench.common import alternate, once  # a sibling in experiments/tools/: the benchmarks' timing

WARMUP_CALLS = 3  # untimed calls of each mode before the rounds


def _interleaved_medians(fns: dict, steps: int) -> dict:
    """{mode: median ms per call}: each round calls every mode once, so a drift in the machine's
    speed (a shared CPU, frequency changes) falls on all modes alike."""
    for fn in fns.values():
        for _ in range(WARMUP_CALLS):
            fn()
    times = alternate({mode: functools.partial(once, fn) for mode, fn in fns.items()}, steps, log=None)
    return {mode: 1e3 * float(np.median(ts)) for mode, ts in times.items()}


def _playground_fns(a, actions) -> dict:
    """`advance` and `playground`: the vmapped single-env steps, the state kept on the device."""
    import vtjax.playground as vpg

    pg = vpg.make(a.task, sensors=tuple(a.sensors.split(",")), image_size=a.image_size)
    keys = jax.random.split(jax.random.key(0), a.num_envs)
    states = {"advance": jax.jit(jax.vmap(pg.env.reset))(keys), "playground": jax.jit(jax.vmap(pg.reset))(keys)}
    steps = {"advance": jax.jit(jax.vmap(pg.env.step)), "playground": jax.jit(jax.vmap(pg.step))}

    def one(mode):
        def call():
            states[mode] = jax.block_until_ready(steps[mode](states[mode], actions))
        return call

    return {mode: one(mode) for mode in steps}


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="door", help="one of vtjax.TASKS (default door)")
    p.add_argument("--sensors", default="proprio", help="comma-separated sensors (default proprio)")
    p.add_argument("--num-envs", type=int, default=64, help="envs per batch (default 64)")
    p.add_argument("--image-size", type=int, default=84, help="camera/tactile side in pixels (default 84)")
    p.add_argument("--horizon", type=int, default=500, help="episode length (default 500)")
    p.add_argument("--steps", type=int, default=100, help="timed steps per mode (default 100)")
    p.add_argument("--playground", action="store_true",
                   help="also time vtjax.playground's adapter against the vmapped env.advance")
    a = p.parse_args(argv)
    vec = vgym.make_vec(a.task, num_envs=a.num_envs, sensors=a.sensors, image_size=a.image_size, horizon=a.horizon)
    n, k = a.num_envs, vec.env.action_size
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (n, k)).astype(np.float32)
    vec.reset(seed=0)
    compile_s = once(lambda: vec.step(actions))  # compiles (or loads) the step
    device_actions = jax.numpy.asarray(actions)
    state = {"s": vec.state}

    def raw():
        state["s"] = jax.block_until_ready(vec._step_fn(state["s"], device_actions))

    fns = {"raw": raw, "numpy": lambda: vec.step(actions)}
    try:
        import torch

        tv = vgym.make_vec(a.task, num_envs=n, sensors=a.sensors, image_size=a.image_size, horizon=a.horizon,
                           output="torch")
        tv.reset(seed=0)
        torch_actions = torch.from_numpy(actions)
        fns["torch"] = lambda: tv.step(torch_actions)
    except ImportError:
        pass
    if a.playground:
        fns.update(_playground_fns(a, device_actions))
    against = {"playground": "advance"}  # the adapter's cost over the step it wraps; the rest against raw
    rows = [{"mode": mode, "ms": ms, "against": against.get(mode, "raw")}
            for mode, ms in _interleaved_medians(fns, a.steps).items()]
    common = {"task": a.task, "sensors": a.sensors, "num_envs": n, "image_size": a.image_size, "steps": a.steps,
              "first_step_s": round(compile_s, 1), "jax": jax.__version__, "python": platform.python_version()}
    for r in rows:
        ref = next(x["ms"] for x in rows if x["mode"] == r["against"])
        r.update(common, overhead_ms=r["ms"] - ref, overhead_pct=100.0 * (r["ms"] - ref) / ref)
        print(json.dumps(r))
    return rows


if __name__ == "__main__":
    main()
