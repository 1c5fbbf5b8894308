"""Accelerator throughput probe: large-batch rendering and env steps, and seed layouts of the update.

    python experiments/gpu_probe.py --out results.jsonl [--batch 1024,4096]

Rows (one JSON object per line, written as they come, so a run cut short keeps its rows):
physics-only, camera, tactile and full env (camera + tactile + proprio) control steps/s of
TactileReach at the given batch sizes, and DrQ-v2 updates/s (batch 256, 84 x 84, frame
stack 3, multipath camera + tactile) for one seed, for 2 seeds under `vmap`, for 2 seeds
under `lax.map` (one after another in one program) and for 2 seeds under
`vtjax.train.seed_map` (one after another, in place: the layout `make_multi_seed` trains with). A measurement that runs out of
memory is recorded as such. `experiments/benchmark.py` is the full (CPU-first) benchmark;
this is the short list that is worth device time.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

import vtjax  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from vtjax.agents import drqv2, frame_stack, make_config  # noqa: E402
from vtjax.train import seed_map  # noqa: E402

STEPS_PER_CALL = 10


def timed(fn, *args, seconds=2.0):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(fn(*args))
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds or n < 3:
        jax.block_until_ready(fn(*args))
        n += 1
    return compile_s, (time.perf_counter() - t0) / n


def env_rows(batch: int):
    env = vtjax.make("tactile_reach", sensors=("camera", "tactile", "proprio"))
    phys = vtjax.make("tactile_reach", sensors=("proprio",))
    keys = jax.random.split(jax.random.key(0), batch)
    states = jax.jit(jax.vmap(env.reset))(keys)
    actions = jax.random.uniform(jax.random.key(1), (STEPS_PER_CALL, batch, env.action_size), minval=-1, maxval=1)

    def rollout(e, step):
        return jax.jit(lambda s, a: jax.lax.scan(lambda s, a_t: (step(e, s, a_t), None), s, a)[0])

    cases = {
        "physics": (rollout(phys, lambda e, s, a: jax.vmap(e.step)(s, a)), (jax.jit(jax.vmap(phys.reset))(keys),
                                                                             actions), batch * STEPS_PER_CALL),
        "camera": (jax.jit(jax.vmap(lambda s: env.render(s)["rgb"])), (states,), batch),
        "tactile": (jax.jit(jax.vmap(lambda s: env.imprints(s.data, s.info["sys"]))), (states,), batch),
        "env camera+tactile+proprio": (rollout(env, lambda e, s, a: e.batch_step(s, a)), (states, actions),
                                       batch * STEPS_PER_CALL),
    }
    for name, (fn, args, per_call) in cases.items():
        try:
            compile_s, dt = timed(fn, *args)
            yield {"what": name, "batch": batch, "per_s": per_call / dt, "compile_s": compile_s}
        except Exception as e:  # noqa: BLE001  (out of memory is a result here)
            yield {"what": name, "batch": batch, "error": f"{type(e).__name__}: {str(e)[:200]}"}


LAYOUTS = ("one", "vmap", "lax.map", "seed_map")


def update_rows(seeds: int = 2, batch: int = 256, layouts=LAYOUTS):
    cfg = make_config("mp_drqv2")
    env = vtjax.make("tactile_reach", sensors=("camera", "tactile", "proprio"))
    spec = {**env.observation_spec, "contact": jax.ShapeDtypeStruct((), bool)}
    k = jax.random.key(0)

    def rand(key, s):
        if s.dtype == jnp.uint8:
            return jax.random.randint(key, s.shape, 0, 255).astype(jnp.uint8)
        if s.dtype == bool:
            return jnp.ones(s.shape, bool)
        return jax.random.normal(key, s.shape, s.dtype)

    stacked = jax.eval_shape(lambda: frame_stack.stack_frames(
        {n: jnp.zeros((batch, cfg.frame_stack) + v.shape, v.dtype) for n, v in spec.items()}))
    obs = {n: rand(jax.random.fold_in(k, i), v) for i, (n, v) in enumerate(stacked.items())}
    a = env.action_size
    b = {"obs": obs, "next_obs": obs, "action": jax.random.uniform(k, (batch, a), minval=-1, maxval=1),
         "reward": jnp.ones((batch,)), "discount": jnp.full((batch,), 0.99**3)}
    one = drqv2.init(k, cfg, spec, a)

    def upd(agent, key):
        return drqv2.update(agent, b, key, 100_000)[0]

    agents = jax.vmap(lambda kk: drqv2.init(kk, cfg, spec, a))(jax.random.split(k, seeds))
    keys = jax.random.split(jax.random.key(1), seeds)
    cases = {
        "update 1 seed": (jax.jit(upd), lambda: (one, jax.random.key(1)), 1),
        f"update {seeds} seeds vmap": (jax.jit(jax.vmap(upd)), lambda: (agents, keys), seeds),
        f"update {seeds} seeds lax.map": (jax.jit(lambda a, kk: jax.lax.map(lambda x: upd(*x), (a, kk))),
                                          lambda: (agents, keys), seeds),
        # The layout make_multi_seed trains with: a fori_loop over seeds, each slice updated in place.
        f"update {seeds} seeds seed_map": (jax.jit(lambda a, kk: _seed_map_update(upd, a, kk)),
                                           lambda: (agents, keys), seeds),
    }
    for layout in layouts:  # in the order asked for: a run cut short keeps the first rows
        name = "update 1 seed" if layout == "one" else f"update {seeds} seeds {layout}"
        fn, args, n = cases[name]
        state = args()
        t0 = time.perf_counter()
        state = jax.block_until_ready(fn(*state))
        compile_s = time.perf_counter() - t0
        calls, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < 3.0 or calls < 5:
            state = fn(state, args()[1])
            calls += 1
        jax.block_until_ready(state)
        dt = (time.perf_counter() - t0) / calls
        yield {"what": name, "batch": batch, "per_s": n / dt, "compile_s": compile_s,
               "note": "updates/s summed over seeds"}


def _seed_map_update(upd, agents, keys):
    """`upd` of every seed through vtjax.train.seed_map (keys ride along as raw key data)."""
    def one(state):
        agent, data = state
        return (upd(agent, jax.random.wrap_key_data(data)), data), jnp.zeros(())
    (agents, _), _ = seed_map(one, (agents, jax.random.key_data(keys)))
    return agents


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=pathlib.Path, required=True, help="JSON-lines file of results")
    p.add_argument("--batch", default="1024,4096", help="env batch sizes (default: 1024,4096)")
    p.add_argument("--update-batch", type=int, default=256, help="DrQ-v2 update batch (default: 256)")
    p.add_argument("--layouts", default=",".join(LAYOUTS),
                   help=f"comma list of update seed layouts, measured in this order (default: {','.join(LAYOUTS)})")
    p.add_argument("--skip", default="", help="comma list of parts to skip: env, update")
    args = p.parse_args(argv)
    skip = set(args.skip.split(","))
    layouts = tuple(args.layouts.split(","))
    if not set(layouts) <= set(LAYOUTS):
        p.error(f"unknown --layouts {args.layouts!r}; valid: {', '.join(LAYOUTS)}")
    header = {"what": "machine", "device": str(jax.devices()[0].device_kind), "jax": jax.__version__,
              "backend": jax.default_backend()}
    rows = [header]
    parts = []
    if "update" not in skip:
        parts.append(update_rows(batch=args.update_batch, layouts=layouts))
    if "env" not in skip:
        parts.extend(env_rows(int(b)) for b in args.batch.split(","))
    with open(args.out, "a") as f:
        f.write(json.dumps(header) + "\n")
        for part in parts:
            for row in part:
                print(row, flush=True)
                f.write(json.dumps(row) + "\n")
                f.flush()
                rows.append(row)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
