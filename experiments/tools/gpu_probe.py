"""Accelerator throughput probe: rendering, env steps, the DrQ-v2 update and the training loop.

    python experiments/tools/gpu_probe.py --out results.jsonl [--batch 1024,4096] [--profile DIR]

Rows (one JSON object per line, written as they come, so a run cut short keeps its rows):

* ``update``: DrQ-v2 updates/s (batch 256, 84 x 84, frame stack 3, multipath camera + tactile)
  for each ``--dtypes`` compute dtype, for one seed and for 2 seeds under `vmap`, `lax.map`
  and `vtjax.train.seed_map` (one after another, in place: the layout `make_multi_seed`
  trains with);
* ``train``: the env step alone at ``--train-envs`` envs (the part of an iteration that is not
  updates), then the compiled training chunk (TactileReach, camera + tactile + proprio, VTP MP,
  DrQ-v2's update ratio) in env steps/s and updates/s: per dtype with one seed, and with
  ``--train-seeds`` seeds in each ``--train-layouts`` layout of `vtjax.train.make_multi_seed`;
* ``env``: physics-only control steps/s, camera images/s, tactile imprints/s (one per pad) and
  full env control steps/s (TactileReach, 84 x 84, random actions) at the ``--batch`` sizes:
  `benchmark.py`'s CPU rows (`bench/envs.py`) as they are, with their states carried
  (``"states": "carried"``): a reset, untimed warm-up calls past the episode's start, then
  timed calls that each start where the last ended; the render rows render the states that
  follow the warm-up.

Timing is `bench/common.py`'s, as in `benchmark.py`: each program compiled ahead of time
(``compile_s``, with the memory check, not the first call's time), untimed warm-up calls, then
timed calls, each blocked on its output (``per_s`` and the other rates from their mean); the
update, env-step and chunk rows also carry their state from call to call.

With ``--profile DIR`` each update and chunk row is also traced (`jax.profiler`) and DIR gets
a per-kernel table (``kernels_<row>.md``: device time by kernel, share, count). A measurement
that runs out of memory is recorded as such. `experiments/tools/benchmark.py` is the full
(CPU-first) benchmark; this is the short list that is worth device time.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import pathlib

import vtjax
import jax
import jax.numpy as jnp

from vtjax.agents import drqv2, frame_stack
from vtjax.config import COMPUTE_DTYPES, TrainConfig, make_config
from vtjax.train import MULTI_SEED_LAYOUTS, make_env, make_multi_seed, make_train, seed_map

from bench import envs  # siblings in experiments/tools/: benchmark.py's env rows and timing
from bench.common import timing

ENV_TASK, ENV_POLICY, ENV_SIZE = "tactile_reach", "random", 84
ENV_SECONDS = 2.0  # timed seconds per env row
PROFILE_CALLS = 3  # traced calls per profiled row
TOP_KERNELS = 30


def kernel_table(trace_dir: pathlib.Path, calls: int) -> tuple[list[dict], dict]:
    """Device kernels of the newest `jax.profiler` trace in `trace_dir`, by total time.

    Reads the trace viewer's JSON (``*.trace.json.gz``): complete events on the threads of the
    device processes (``/device:...``) are kernels, memcpys and memsets. Returns rows
    {name, total_us, per_call_us, count, share} and totals {device_us, window_us} per call.
    """
    traces = sorted(trace_dir.glob("plugins/profile/*/*.trace.json.gz"))
    events = json.load(gzip.open(traces[-1]))["traceEvents"]
    device_pids = {e["pid"] for e in events if e.get("ph") == "M" and e.get("name") == "process_name"
                   and str(e.get("args", {}).get("name", "")).startswith("/device:")}
    thread_names = {(e["pid"], e["tid"]): str(e.get("args", {}).get("name", "")) for e in events
                    if e.get("ph") == "M" and e.get("name") == "thread_name"}
    total, count = collections.Counter(), collections.Counter()
    first, last = float("inf"), 0.0
    # Derived rows ("XLA Ops", "XLA Modules", steps) would count each kernel twice: only streams.
    streams = {k for k, v in thread_names.items() if k[0] in device_pids and "stream" in v.lower()}
    for e in events:
        if e.get("ph") != "X" or e.get("pid") not in device_pids:
            continue
        if streams and (e["pid"], e.get("tid")) not in streams:
            continue
        name = str(e.get("name", "?"))[:90]
        total[name] += float(e.get("dur", 0.0))
        count[name] += 1
        first, last = min(first, float(e["ts"])), max(last, float(e["ts"]) + float(e.get("dur", 0.0)))
    device_us = sum(total.values())
    rows = [{"name": n, "total_us": t, "per_call_us": t / calls, "count": count[n] / calls,
             "share": t / device_us if device_us else 0.0} for n, t in total.most_common()]
    return rows, {"device_us_per_call": device_us / calls, "window_us_per_call": (last - first) / calls
                  if last > first else 0.0, "kernels_per_call": sum(count.values()) / calls,
                  "threads": sorted({thread_names.get(k, "?") for k in streams})}


def profiled(profile_dir: pathlib.Path | None, label: str, fn, args_fn, calls: int = PROFILE_CALLS):
    """Traces `calls` calls of fn(*args_fn()) and writes kernels_<label>.md; returns totals."""
    if profile_dir is None:
        return {}
    trace_dir = profile_dir / f"trace_{label}"
    try:
        with jax.profiler.trace(str(trace_dir)):
            for _ in range(calls):
                jax.block_until_ready(fn(*args_fn()))
        rows, totals = kernel_table(trace_dir, calls)
    except Exception as e:  # noqa: BLE001  (a profiler failure must not cost the row's timing)
        return {"profile_error": f"{type(e).__name__}: {str(e)[:200]}"}
    lines = [f"# {label}", "", f"device busy {totals['device_us_per_call']:.0f} us per call over a "
             f"{totals['window_us_per_call']:.0f} us window, {totals['kernels_per_call']:.0f} kernels per call "
             f"(threads: {', '.join(totals.pop('threads')) or 'all of the device'})", "",
             "| kernel | us per call | share | count per call |", "|---|---:|---:|---:|"]
    lines += [f"| `{r['name']}` | {r['per_call_us']:.1f} | {100 * r['share']:.1f}% | {r['count']:.1f} |"
              for r in rows[:TOP_KERNELS]]
    (profile_dir / f"kernels_{label}.md").write_text("\n".join(lines) + "\n")
    return {"profile": totals, "top": [(r["name"], round(100 * r["share"], 1)) for r in rows[:8]]}


def env_rows(batch: int, size: int = ENV_SIZE, seconds: float = ENV_SECONDS, policy: str = ENV_POLICY,
             task: str = ENV_TASK):
    """Physics, camera, tactile and full env rows at `batch`: `bench/envs.py`'s carried rows
    (`bench_physics`, `bench_render`, `bench_full_env`), in this probe's row format."""
    cases = {
        "physics": lambda: envs.bench_physics(task, batch, seconds, policy),
        "camera": lambda: envs.bench_render(task, batch, seconds, "camera", size, policy),
        "tactile": lambda: envs.bench_render(task, batch, seconds, "tactile", size, policy),
        "env camera+tactile+proprio": lambda: envs.bench_full_env(task, batch, seconds, size, policy),
    }
    try:
        for name, bench in cases.items():
            row = {"what": name, "batch": batch, "task": task, "policy": policy, "states": "carried"}
            if name != "physics":
                row["image_size"] = size
            try:
                r = bench()
                row.update(per_s=r["rate"], unit=r["unit"], compile_s=r["compile_s"], note=r["note"])
            except Exception as e:  # noqa: BLE001  (out of memory is a result here)
                row["error"] = f"{type(e).__name__}: {str(e)[:200]}"
            yield row
    finally:
        envs.trajectory_states.cache_clear()  # the render rows' states: not held through later rows


LAYOUTS = ("one", "vmap", "lax.map", "seed_map")
UPDATES_PER_CALL = 10  # updates in one compiled scan, so launch gaps between calls stay out


def update_rows(seeds: int = 2, batch: int = 256, layouts=LAYOUTS, dtypes=("float32",), profile_dir=None):
    env = vtjax.make("tactile_reach", sensors=("camera", "tactile", "proprio"))
    spec = {**env.observation_spec, "contact": jax.ShapeDtypeStruct((), bool)}
    k = jax.random.key(0)

    def rand(key, s):
        if s.dtype == jnp.uint8:
            return jax.random.randint(key, s.shape, 0, 255).astype(jnp.uint8)
        if s.dtype == bool:
            return jnp.ones(s.shape, bool)
        return jax.random.normal(key, s.shape, s.dtype)

    base = make_config("mp_drqv2")
    stacked = jax.eval_shape(lambda: frame_stack.stack_frames(
        {n: jnp.zeros((batch, base.frame_stack) + v.shape, v.dtype) for n, v in spec.items()}))
    obs = {n: rand(jax.random.fold_in(k, i), v) for i, (n, v) in enumerate(stacked.items())}
    next_obs = {n: rand(jax.random.fold_in(k, 100 + i), v) for i, (n, v) in enumerate(stacked.items())}
    a = env.action_size
    b = {"obs": obs, "next_obs": next_obs, "action": jax.random.uniform(k, (batch, a), minval=-1, maxval=1),
         "reward": jnp.ones((batch,)), "discount": jnp.full((batch,), 0.99**3)}

    for dtype in dtypes:
        cfg = make_config("mp_drqv2", compute_dtype=dtype)
        one = drqv2.init(k, cfg, spec, a)

        def upd(agent, key):
            def body(agent, kk):
                return drqv2.update(agent, b, kk, 100_000)[0], None
            return jax.lax.scan(body, agent, jax.random.split(key, UPDATES_PER_CALL))[0]

        agents = jax.vmap(lambda kk: drqv2.init(kk, cfg, spec, a))(jax.random.split(k, seeds))
        keys = jax.random.split(jax.random.key(1), seeds)
        cases = {
            "one": (jax.jit(upd, donate_argnums=0), lambda: (one, jax.random.key(1)), 1),
            "vmap": (jax.jit(jax.vmap(upd), donate_argnums=0), lambda: (agents, keys), seeds),
            "lax.map": (jax.jit(lambda a, kk: jax.lax.map(lambda x: upd(*x), (a, kk)), donate_argnums=0),
                        lambda: (agents, keys), seeds),
            # The layout make_multi_seed trains with: a fori_loop over seeds, each slice updated in place.
            "seed_map": (jax.jit(lambda a, kk: _seed_map_update(upd, a, kk), donate_argnums=0),
                         lambda: (agents, keys), seeds),
        }
        for layout in layouts:  # in the order asked for: a run cut short keeps the first rows
            name = "update 1 seed" if layout == "one" else f"update {seeds} seeds {layout}"
            fn, args, n = cases[layout]
            state, key = args()
            state = jax.tree.map(jnp.copy, state)  # donated: `one` and `agents` serve the next layouts
            t = timing(fn, state, key, seconds=3.0, min_calls=5, carry=True)
            row = {"what": name, "dtype": dtype, "batch": batch, "per_s": n * UPDATES_PER_CALL / t.per_call,
                   "compile_s": t.compile_s, "note": "updates/s summed over seeds"}
            row.update(profiled(profile_dir, f"update_{layout}_{dtype}", _going_on(t, key), lambda: ()))
            yield row


def _going_on(t, *rest):
    """A call of `t`'s compiled program that goes on from its last output (a profile's calls)."""
    holder = [t.out]

    def again():
        holder[0] = t.compiled(holder[0], *rest)
        return holder[0]
    return again


def env_step_row(num_envs: int, chunk_steps: int, profile_dir=None) -> dict:
    """The env step alone (camera + tactile + proprio) at `num_envs`: the iteration's non-update
    part, `chunk_steps` steps a call, each call going on from the states the last one left."""
    env = make_env(TrainConfig(num_envs=num_envs, chunk_steps=chunk_steps))
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), num_envs))
    actions = jax.random.uniform(jax.random.key(1), (chunk_steps, num_envs, env.action_size), minval=-1, maxval=1)
    steps = jax.jit(lambda s, a: jax.lax.scan(lambda s, a_t: (env.batch_step(s, a_t), None), s, a)[0])
    t = timing(steps, states, actions, seconds=2.0, min_calls=3, carry=True)
    row = {"what": "env step alone (camera+tactile+proprio)", "batch": num_envs, "states": "carried",
           "per_s": num_envs * chunk_steps / t.per_call, "ms_per_iteration": 1e3 * t.per_call / chunk_steps,
           "compile_s": t.compile_s}
    row.update(profiled(profile_dir, f"env_step_{num_envs}", _going_on(t, actions), lambda: ()))
    return row


def chunk_row(num_envs: int, dtype: str, seeds: int, layout: str, chunk_steps: int, capacity: int,
              profile_dir=None) -> dict:
    """The compiled training chunk (VTP MP) of `seeds` seeds in `layout`: env steps/s and updates/s in all."""
    agent = make_config("mp_drqv2", compute_dtype=dtype, replay_capacity=capacity, num_seed_frames=num_envs * 10)
    trainer = make_train(TrainConfig(num_envs=num_envs, chunk_steps=chunk_steps, agent=agent))
    if seeds > 1:
        multi = make_multi_seed(trainer, seeds, layout)
        init, chunk = (lambda k: multi.init(jax.random.split(k, seeds))), multi.train_chunk
    else:
        init, chunk = trainer.init, trainer.train_chunk
    # A warm-up chunk, then 4 timed, each going on from the train state the last one left.
    t = timing(chunk, init(jax.random.key(0)), seconds=0.0, min_calls=4, carry=lambda out: out[0])
    ts, summary = t.out
    updates, dt, compile_s = float(jnp.sum(summary["updates"])), t.per_call, t.compile_s  # the last chunk's updates
    row = {"what": f"train chunk TactileReach VTP MP, {seeds} seed(s)" + (f" {layout}" if seeds > 1 else ""),
           "dtype": dtype, "num_envs": num_envs, "seeds": seeds, "env_steps_per_s": seeds * num_envs * chunk_steps / dt,
           "updates_per_s": updates / dt, "ms_per_iteration": 1e3 * dt / chunk_steps, "compile_s": compile_s}
    holder = [ts]

    def again():
        holder[0], out = t.compiled(holder[0])
        return out
    label = f"chunk_{num_envs}_{dtype}" + (f"_{seeds}{layout}" if seeds > 1 else "")
    row.update(profiled(profile_dir, label, again, lambda: (), calls=1))
    return row


def train_rows(num_envs: int = 16, dtypes=("float32",), seeds: int = 3, layouts=("interleaved",),
               chunk_steps: int = 50, capacity: int = 50_000, profile_dir=None):
    """Env step alone, then the chunk: the last dtype first (one seed, then `seeds` seeds per layout),
    then the other dtypes with one seed, then the env step at seeds x num_envs."""
    yield env_step_row(num_envs, chunk_steps, profile_dir)
    first = dtypes[-1]
    yield chunk_row(num_envs, first, 1, "", chunk_steps, capacity, profile_dir)
    if seeds > 1:
        yield chunk_row(num_envs, first, seeds, layouts[0], chunk_steps, capacity, profile_dir)
    for dtype in dtypes[:-1]:
        yield chunk_row(num_envs, dtype, 1, "", chunk_steps, capacity, profile_dir)
    if seeds > 1:
        yield env_step_row(seeds * num_envs, chunk_steps, profile_dir)
        for layout in layouts[1:]:
            yield chunk_row(num_envs, first, seeds, layout, chunk_steps, capacity, profile_dir)


def _seed_map_update(upd, agents, keys):
    """`upd` of every seed through vtjax.train.seed_map (keys ride along as raw key data)."""
    def one(state):
        agent, data = state
        return (upd(agent, jax.random.wrap_key_data(data)), data), jnp.zeros(())
    (agents, _), _ = seed_map(one, (agents, jax.random.key_data(keys)))
    return agents


def _list(p, flag, text, valid):
    items = tuple(x for x in text.split(",") if x)
    if not items or not set(items) <= set(valid):
        p.error(f"unknown {flag} {text!r}; valid: {', '.join(valid)}")
    return items


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=pathlib.Path, required=True, help="JSON-lines file of results")
    p.add_argument("--batch", default="1024,4096", help="env batch sizes (default: 1024,4096)")
    p.add_argument("--update-batch", type=int, default=256, help="DrQ-v2 update batch (default: 256)")
    p.add_argument("--layouts", default=",".join(LAYOUTS),
                   help=f"comma list of update seed layouts, measured in this order (default: {','.join(LAYOUTS)})")
    p.add_argument("--dtypes", default="float32",
                   help=f"comma list of compute dtypes for the update and train rows (valid: {', '.join(COMPUTE_DTYPES)};"
                        " default: float32)")
    p.add_argument("--train-envs", type=int, default=16, help="envs of the train rows (default: 16)")
    p.add_argument("--train-seeds", type=int, default=3, help="seeds of the multi-seed train rows (default: 3)")
    p.add_argument("--train-layouts", default="interleaved,vmap",
                   help=f"multi-seed layouts of the train rows, in this order (valid: {', '.join(MULTI_SEED_LAYOUTS)};"
                        " default: interleaved,vmap)")
    p.add_argument("--profile", type=pathlib.Path, default=None,
                   help="folder for per-kernel tables of the update and train rows (default: no profile)")
    p.add_argument("--skip", default="", help="comma list of parts to skip: update, train, env")
    args = p.parse_args(argv)
    skip = set(args.skip.split(","))
    layouts = _list(p, "--layouts", args.layouts, LAYOUTS)
    dtypes = _list(p, "--dtypes", args.dtypes, COMPUTE_DTYPES)
    train_layouts = _list(p, "--train-layouts", args.train_layouts, MULTI_SEED_LAYOUTS)
    if args.profile is not None:
        args.profile.mkdir(parents=True, exist_ok=True)
    header = {"what": "machine", "device": str(jax.devices()[0].device_kind), "jax": jax.__version__,
              "backend": jax.default_backend()}
    parts = []
    if "update" not in skip:
        parts.append(update_rows(batch=args.update_batch, layouts=layouts, dtypes=dtypes, profile_dir=args.profile))
    if "train" not in skip:
        parts.append(train_rows(num_envs=args.train_envs, dtypes=dtypes, seeds=args.train_seeds,
                                layouts=train_layouts, profile_dir=args.profile))
    if "env" not in skip:
        parts.extend(env_rows(int(b)) for b in args.batch.split(","))
    with open(args.out, "a") as f:
        f.write(json.dumps(header) + "\n")
        print(header, flush=True)
        for part in parts:
            try:
                for row in part:
                    print(row, flush=True)
                    f.write(json.dumps(row) + "\n")
                    f.flush()
            except Exception as e:  # noqa: BLE001  (the next part still runs)
                row = {"what": "part failed", "error": f"{type(e).__name__}: {str(e)[:300]}"}
                print(row, flush=True)
                f.write(json.dumps(row) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
