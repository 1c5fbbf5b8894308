"""The training loop of a run folder, shared by the command-line scripts.

    trainer = make_train(cfg)
    opts = RunOptions(checkpoint_every=10_000, keep=3, command=[])
    finals = train_run(trainer, cfg, {0: run_dir}, opts, resume={0: False})          # one seed
    finals = train_run(trainer, cfg, {0: d0, 1: d1}, opts, resume={0: False, 1: False},
                       multi=make_multi_seed(trainer, 2))                           # two, one program

`train_run` trains the seeds in their run folders: a compiled chunk, then the NaN guard, an
evaluation when one is due (and the policy, policy.npz), a metrics row (metrics.jsonl +
metrics.csv, TensorBoard when tensorboardX imports), a checkpoint when one is due, then the
stop flag (SIGINT/SIGTERM finish the chunk and save). Ahead of it, `check_memory` refuses a
train state that cannot fit the device before anything is allocated, and `compile_all`
compiles the chunk and the evaluation at once.
"""

from __future__ import annotations

import collections
import concurrent.futures
import csv
import dataclasses
import datetime
import importlib.metadata
import io
import json
import math
import os
import pathlib
import platform
import shutil
import signal
import subprocess
import sys
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from vtjax import checkpoint as ckpt
from vtjax._checks import is_int
from vtjax.agents import drqv2
from vtjax.agents import replay as replay_lib
from vtjax.cli import UsageError, write_json
from vtjax.runfolders import EVAL_FILE, METRICS_CSV, METRICS_JSONL, PROTOCOL_DR, PROTOCOL_FILE, VIDEO_DIR, seed_dir
from vtjax.train import (INT32_MAX, MULTI_SEED_LAYOUTS, TrainConfig, episode_keys, evaluation, make_multi_seed,
                         make_train, seed_slice, stack_seeds)


def log(message: str) -> None:
    """A line on stderr that does not break a progress bar."""
    tqdm.write(message, file=sys.stderr)


def _clean(value):
    """A JSON-safe scalar: numpy/JAX scalars as floats or ints, NaN and inf as None."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    value = float(value)
    return value if math.isfinite(value) else None


TB_DIR = "tb"


def _import_tensorboardx():
    """tensorboardX (a dependency), or the reason it cannot be imported.

    tensorboardX imports torch, when present, only to accept torch tensors; torch takes seconds
    to import and a broken torch install fails the import, so it is hidden while tensorboardX
    loads (unless torch is already imported)."""
    if "tensorboardX" in sys.modules:
        return sys.modules["tensorboardX"], None
    hide = "torch" not in sys.modules
    if hide:
        sys.modules["torch"] = None  # `import torch` raises ImportError, which tensorboardX handles
    try:
        import tensorboardX
        return tensorboardX, None
    except Exception as e:  # a missing or broken install: the run goes on without event files
        return None, f"{type(e).__name__}: {e}"
    finally:
        if hide and sys.modules.get("torch", 0) is None:
            del sys.modules["torch"]


def tb_status() -> str:
    module, error = _import_tensorboardx()
    return f"{TB_DIR}/ via tensorboardX {module.__version__}" if module else f"skipped: tensorboardX: {error}"


def _tensorboard_writer(run_dir: pathlib.Path, purge_step: int | None = None):
    """A tensorboardX SummaryWriter on run_dir/tb (None if tensorboardX cannot be imported).

    On a resume from step S, `purge_step` = S + 1 makes TensorBoard drop the events that an
    interrupted process wrote past the checkpoint, as the metrics files drop their rows."""
    module, _ = _import_tensorboardx()
    if module is None:
        return None
    # Event file names carry whole seconds; the suffix (nanoseconds within that second) keeps
    # two writers of the same second (a quick resume) apart and in order.
    return module.SummaryWriter(str(run_dir / TB_DIR), purge_step=purge_step, flush_secs=30,
                                filename_suffix=f".{time.time_ns() % 10**9:09d}")


class Metrics:
    """metrics.csv and metrics.jsonl of a run folder: one row per chunk, appended and flushed.

    metrics.jsonl is the record; `truncate` (at every start) rewrites both files from its rows
    up to the checkpoint the run starts from, so rows of an interrupted process past its last
    checkpoint, a line cut short by a kill, or a CSV left behind the JSONL all disappear, and
    every step is in each file exactly once."""

    FIRST = ("step", "time", "wall_s", "chunk_s", "env_steps_per_s", "updates_per_s", "compile_s")
    EVAL = ("eval_return_mean", "eval_return_std", "eval_success_rate", "eval_contacts_mean", "eval_s")
    TIMING = ("time", "wall_s", "chunk_s", "env_steps_per_s", "updates_per_s", "compile_s", "eval_s")

    def __init__(self, run_dir: pathlib.Path):
        self.csv_path, self.jsonl_path = run_dir / METRICS_CSV, run_dir / METRICS_JSONL
        self.columns: list[str] | None = None

    @classmethod
    def columns_of(cls, row: dict) -> list[str]:
        """The CSV columns: a function of the first row only, so a rewrite gives the same header."""
        rest = sorted(k for k in row if k not in cls.FIRST and k not in cls.EVAL)
        return [*cls.FIRST, *rest, *cls.EVAL]

    def rows(self) -> list[dict]:
        if not self.jsonl_path.exists():
            return []
        out = []
        for line in self.jsonl_path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue  # a line cut short by a crash
        return out

    def truncate(self, step: int) -> list[dict]:
        """Keeps the rows up to `step` (the checkpoint a run starts from), one per step, in both
        files (each replaced atomically); returns them."""
        kept, seen = [], set()
        for r in self.rows():
            if (isinstance(r, dict) and isinstance(r.get("step"), int) and not isinstance(r["step"], bool)
                    and r["step"] <= step and r["step"] not in seen and (not kept or r["step"] > kept[-1]["step"])):
                kept.append(r)
                seen.add(r["step"])
        tmp = self.jsonl_path.with_name(self.jsonl_path.name + ".tmp")
        tmp.write_text("".join(json.dumps(r) + "\n" for r in kept))
        os.replace(tmp, self.jsonl_path)
        self.columns = self.columns_of(kept[0]) if kept else None
        if self.columns:
            buf = io.StringIO()
            writer = csv.DictWriter(buf, self.columns, extrasaction="ignore")
            writer.writeheader()
            for r in kept:
                writer.writerow({k: "" if r.get(k) is None else r[k] for k in self.columns})
            tmp = self.csv_path.with_name(self.csv_path.name + ".tmp")
            tmp.write_text(buf.getvalue())
            os.replace(tmp, self.csv_path)
        elif self.csv_path.exists():
            self.csv_path.unlink()
        return kept

    def append(self, row: dict) -> None:
        with self.jsonl_path.open("a") as f:
            f.write(json.dumps(row, allow_nan=False) + "\n")
        new = self.columns is None
        if new:
            self.columns = self.columns_of(row)
        with self.csv_path.open("a", newline="") as f:
            writer = csv.DictWriter(f, self.columns, extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerow({k: "" if row.get(k) is None else row[k] for k in self.columns})


def _crossed(prev: int, now: int, every: int) -> bool:
    return now // every > prev // every


def compile_all(jobs: dict) -> tuple[dict, dict, float]:
    """Ahead-of-time compiles {name: (jitted fn, args)}: ({name: callable}, {name: s}, wall s).

    Lowering (tracing) runs here one after another; the XLA compilations run in threads at
    once, since XLA compiles with the GIL released. A function without `.lower` is returned
    as is, and its first call will include its compilation.
    """
    t0 = time.perf_counter()
    lowered = {name: fn.lower(*args) if hasattr(fn, "lower") else fn for name, (fn, args) in jobs.items()}

    def compile_one(item):
        name, low = item
        t = time.perf_counter()
        out = low.compile() if hasattr(low, "compile") else low
        return name, out, time.perf_counter() - t

    with concurrent.futures.ThreadPoolExecutor(len(jobs)) as pool:
        results = list(pool.map(compile_one, lowered.items()))
    return {n: f for n, f, _ in results}, {n: t for n, _, t in results}, time.perf_counter() - t0


def eta(remaining: int, per_chunk: int, chunk_s: float, eval_every: int, eval_s: float) -> float:
    """Seconds to train `remaining` agent steps: chunks at the recent chunk time, plus evaluations."""
    if remaining <= 0:
        return 0.0
    return math.ceil(remaining / per_chunk) * chunk_s + (remaining // eval_every + 1) * eval_s


def format_s(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def evaluation_record(result: dict) -> dict:
    """One evaluation's record, as eval.json and each protocol of protocol.json hold it: the
    episode count, return mean / std, success rate, mean contact steps and the per-episode
    arrays."""
    return {"episodes": len(np.asarray(result["return"])),
            **{k.removeprefix("eval_"): v for k, v in _eval_summary(result).items()},
            "per_episode": {k: np.asarray(v).tolist() for k, v in result.items()}}


def _eval_summary(result: dict) -> dict:
    ret = np.asarray(result["return"], np.float64)
    return {"eval_return_mean": float(ret.mean()), "eval_return_std": float(ret.std()),
            "eval_success_rate": float(np.mean(np.asarray(result["success"], np.float64))),
            "eval_contacts_mean": float(np.mean(np.asarray(result["contacts"], np.float64)))}


def _summary_row(summary: dict) -> dict:
    out = {}
    no_updates = float(summary.get("updates", 1.0)) == 0.0
    no_episodes = float(summary.get("train_episodes", 1.0)) == 0.0
    per_update = {"updates", "train_episodes", "train_reward_mean", "train_contact_rate"}
    for key, value in summary.items():
        value = _clean(np.asarray(value).item())
        if key.startswith("train_episode_") and no_episodes:
            value = None  # no episode ended in this chunk: a mean over nothing
        elif no_updates and key not in per_update and not key.startswith("train_"):
            value = None  # losses of a chunk of seed frames only
        out[key] = value
    return out


@dataclasses.dataclass
class RunOptions:
    checkpoint_every: int
    keep: int
    command: list[str]
    videos: int = 0  # episodes of the final evaluation written as videos to <seed folder>/videos/
    seed_layout: str = "chunks"  # how several seeds share one program (vtjax.train.MULTI_SEED_LAYOUTS)
    protocol_episodes: int = 0  # episodes of each protocol for each seed's final agent (protocol.json)


def checkpoint_steps(run_dir: pathlib.Path) -> list[int]:
    """Complete checkpoint steps of a run folder ([] without a checkpoint folder)."""
    if not (run_dir / ckpt.CHECKPOINT_DIR).is_dir():
        return []
    with ckpt.Checkpoints(run_dir / ckpt.CHECKPOINT_DIR, create=False) as c:
        return c.steps()


def finished(run_dir: pathlib.Path, steps: int) -> dict | None:
    """The final evaluation of a seed that already reached `steps` (its eval.json at its newest
    checkpoint), else None."""
    try:
        final = json.loads((run_dir / EVAL_FILE).read_text())
        with ckpt.Checkpoints(run_dir / ckpt.CHECKPOINT_DIR, create=False) as c:
            latest = c.latest_step()
    except (OSError, json.JSONDecodeError, ckpt.CheckpointError):
        return None
    ok = isinstance(final, dict) and latest is not None and final.get("step") == latest and latest >= steps
    return final if ok else None


class StopFlag:
    """Set by SIGINT/SIGTERM: the loop finishes its chunk, saves a checkpoint and stops.

    The handler only records the signal (and writes one line with os.write, which is safe in
    a handler); a second signal raises KeyboardInterrupt: stop at once, without a checkpoint.
    """

    def __init__(self, prog: str = "vtjax"):
        self.signum: int | None = None
        self.prog = prog  # the name the notice starts with

    def handler(self, signum, frame):
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        name = signal.Signals(signum).name
        try:
            os.write(2, f"\n{self.prog}: {name} received: finishing the current chunk, then saving a checkpoint "
                        f"(send it again to stop at once)\n".encode())
        except OSError:
            pass

    def install(self) -> dict:
        """Installs the handler for SIGINT and SIGTERM (main thread only); returns the old ones."""
        if threading.current_thread() is not threading.main_thread():
            return {}
        old = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, self.handler)
        return old


class Stopped(Exception):
    """A signal stopped the run after a checkpoint (exit status 128 + signum)."""

    def __init__(self, signum: int, step: int | None, checkpoint: pathlib.Path | None):
        super().__init__(signal.Signals(signum).name)
        self.signum, self.step, self.checkpoint = signum, step, checkpoint
        self.out: pathlib.Path | None = None  # the run folder, set by `run`
        self.written = False  # whether `run` had written the folder's config.json (a resume is possible)


class NonFinite(Exception):
    """The NaN guard stopped the run (exit status 3)."""


def _float_leaves(tree) -> tuple[list[str], list]:
    """(names, arrays) of the floating-point leaves of `tree`, names as "agent.params[...]"."""
    names, leaves = [], []
    for path, x in jax.tree_util.tree_leaves_with_path(tree):
        if hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating):
            names.append("agent" + jax.tree_util.keystr(path))
            leaves.append(x)
    return names, leaves


@jax.jit
def _all_finite(leaves: list) -> jax.Array:
    """bool[len(leaves)]: every value of each leaf is finite."""
    return jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]) if leaves else jnp.ones((0,), bool)


def _nonfinite_quantity(summary: dict, agent=None) -> str | None:
    """What is not finite after a chunk (None if all is): a loss or other summary value, the
    observations and rewards (the chunk's nonfinite_obs count), or an agent leaf (when `agent`
    is given)."""
    count = summary.get("nonfinite_obs")
    if count is not None and float(np.asarray(count)) > 0:
        return f"observations or rewards ({int(float(np.asarray(count)))} non-finite values during the chunk)"
    for key, value in summary.items():
        a = np.asarray(value)
        if np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a)):
            return f"{key} ({a.item() if a.size == 1 else 'non-finite entries'})"
    names, leaves = _float_leaves(agent) if agent is not None else ([], [])
    if leaves:
        ok = np.asarray(jax.device_get(_all_finite(leaves)))
        bad = [n for n, good in zip(names, ok) if not good]
        if bad:
            more = f" and {len(bad) - 1} more" if len(bad) > 1 else ""
            return f"parameters: {bad[0]}{more}"
    return None


def train_run(trainer, cfg: TrainConfig, run_dirs: dict, opts: RunOptions, resume: dict, multi=None,
              position: str = "", on_start=lambda seed: None, template=None, stop: StopFlag | None = None) -> dict:
    """Trains the seeds of `run_dirs` ({seed: run folder}) to cfg.steps, together, and returns
    {seed: final evaluation (eval.json)}.

    One seed runs `trainer.train_chunk`; several run `multi.train_chunk` (a
    `vtjax.train.make_multi_seed` program of that many seeds, in `run_dirs`' order): every
    leaf of the state gains a seed axis, and the seeds advance in lockstep. Each seed keeps its
    own folder: metrics, TensorBoard events, checkpoints (its slice of the state), eval.json.

    `resume[seed]`: restore that seed's newest checkpoint first (CheckpointError if it cannot);
    the seeds must then start from one step. No file of a folder is touched until every state is
    ready; `on_start(seed)` runs for each seed then, before any file of the run is written.
    `template`: one seed's train state shapes (``jax.eval_shape(trainer.init, key)``; computed if
    None). `stop`: a StopFlag; once set, the run saves every seed's checkpoint after its chunk
    and raises Stopped. Non-finite values after a chunk raise NonFinite, with that chunk neither
    logged nor saved. At each evaluation every seed's policy (encoder and actor) goes to its
    policy.npz, so a run cut short can be evaluated; `opts.checkpoint_every` 0 keeps no
    checkpoints but the one a signal asks for. With `opts.videos` > 0, the first `opts.videos`
    episodes of each seed's final evaluation are replayed in the trainer's evaluation env and
    written to its videos/; with `opts.protocol_episodes` > 0, each seed's final agent is
    evaluated under every protocol (protocol.json).
    """
    seeds = list(run_dirs)
    if (multi is None) != (len(seeds) == 1) or (multi is not None and multi.seeds != len(seeds)):
        raise ValueError(f"{len(seeds)} seeds need a multi-seed program of as many seeds, got {multi}")
    one = multi is None
    t_start = time.perf_counter()
    keys = {s: jax.random.split(jax.random.key(s)) for s in seeds}  # (init, eval) per seed
    stop = stop or StopFlag()
    states, wall0 = {}, 0.0
    metas = {}
    for s in seeds:
        if resume[s]:
            if template is None:
                template = jax.eval_shape(trainer.init, keys[s][0])
            with ckpt.Checkpoints(run_dirs[s] / ckpt.CHECKPOINT_DIR, create=False) as c:
                states[s], metas[s] = c.restore(template)
        else:
            states[s] = trainer.init(keys[s][0])
    starts = {s: int(states[s].step) for s in seeds}
    if len(set(starts.values())) > 1:
        raise ValueError(f"seeds trained together must start from one step, got {starts}")
    for s in seeds:
        on_start(s)
    metrics = {s: Metrics(run_dirs[s]) for s in seeds}
    for s in seeds:
        kept = metrics[s].truncate(int(metas[s]["step"]) if s in metas else 0)
        if s in metas:
            wall0 = max(wall0, float(metas[s].get("wall_s", kept[-1]["wall_s"] if kept else 0.0)))
            log(f"{position}resumed {run_dirs[s]} at step {starts[s]} ({time.perf_counter() - t_start:.1f} s)")
    ts = states[seeds[0]] if one else stack_seeds([states[s] for s in seeds])
    del states
    # Committed like a restored state, so a fresh run and its resume compile the same
    # program (commitment changes the lowered HLO, hence the compilation cache key).
    ts = jax.block_until_ready(jax.device_put(ts, jax.tree.map(lambda x: x.sharding, ts)))
    if len(metas) < len(seeds):
        log(f"{position}initialised in {time.perf_counter() - t_start:.1f} s")
    seed_state = (lambda ts, j: ts) if one else seed_slice  # noqa: E731
    ckpts = {s: ckpt.Checkpoints(run_dirs[s] / ckpt.CHECKPOINT_DIR, keep=opts.keep, cleanup_tmp=True) for s in seeds}
    step = starts[seeds[0]]
    state_gb = sum(x.nbytes for x in jax.tree.leaves(ts)) / 1e9
    buffer = getattr(ts, "buffer", None)
    replay_gb = sum(x.nbytes for x in jax.tree.leaves(buffer)) / 1e9
    each = "" if one else " per seed"
    slots = f"{buffer.reward.size // len(seeds):,} transitions{each}, " if buffer is not None else ""
    log(f"{position}train state {state_gb:.2f} GB (replay {slots}{replay_gb:.2f} GB: agent.replay_capacity "
        f"{cfg.agent.replay_capacity:,} or what {cfg.steps:,} steps write, whichever is less), about what "
        f"{'each checkpoint writes' if one else 'the checkpoints write together'} before compression")
    wall = lambda: wall0 + time.perf_counter() - t_start  # noqa: E731

    agent0 = seed_state(ts, 0).agent
    fns, compile_s, compile_wall = compile_all({
        "train_chunk": ((trainer if one else multi).train_chunk, (ts,)),
        "evaluate": (trainer.evaluate, (agent0, keys[seeds[0]][1]))})
    del agent0
    chunk_fn, eval_fn = fns["train_chunk"], fns["evaluate"]
    per_chunk = trainer.iterations_per_chunk * cfg.num_envs
    log(f"{position}compiled in {compile_wall:.1f} s (train_chunk {compile_s['train_chunk']:.1f} s, evaluate "
        f"{compile_s['evaluate']:.1f} s, in parallel); {per_chunk} agent steps per chunk"
        + ("" if one else f" for each of {len(seeds)} seeds"))
    writers = {s: _tensorboard_writer(run_dirs[s], purge_step=step + 1 if s in metas else None) for s in seeds}
    label = {s: position if one else f"{position}seed {s}: " for s in seeds}

    def evaluate(j: int, at: int):
        t0 = time.perf_counter()
        s = seeds[j]
        result = jax.device_get(eval_fn(seed_state(ts, j).agent, jax.random.fold_in(keys[s][1], at)))
        return result, time.perf_counter() - t0

    def save_all(at: int, wall_s: float):
        for j, s in enumerate(seeds):
            ckpts[s].save(at, seed_state(ts, j), meta={"wall_s": wall_s, "seed": s})

    def stop_here(at: int, wall_s: float):
        """Saves every seed's state (a no-op where step `at` is saved already) and raises Stopped."""
        save_all(at, wall_s)
        raise Stopped(stop.signum, at, run_dirs[seeds[0]] / ckpt.CHECKPOINT_DIR / str(at))

    last_eval, last_result = {}, {}
    # On a terminal a tqdm bar (its ETA from the measured chunk rate: compilation is already
    # done); in a log file only the evaluation lines, each with its own ETA.
    names = f"seed {seeds[0]}" if one else f"seeds {','.join(map(str, seeds))}"
    bar = tqdm(total=cfg.steps, initial=min(step, cfg.steps), unit="step", dynamic_ncols=True, smoothing=0.1,
               desc=f"{position}{cfg.task} {cfg.agent.variant} {names}", file=sys.stderr,
               disable=not sys.stderr.isatty())
    start_step = step
    # Seconds of the last chunks, without evaluation; only chunks with updates once there are
    # some, since seed-frame chunks (no updates) run many times faster.
    recent, recent_updating = collections.deque(maxlen=5), collections.deque(maxlen=5)
    try:
        if stop.signum is not None and step < cfg.steps:  # a signal during start-up or compilation
            stop_here(step, wall())
        while step < cfg.steps:
            t0 = time.perf_counter()
            ts, summary = chunk_fn(ts)
            summary = jax.device_get(summary)
            chunk_s = time.perf_counter() - t0
            prev, step = step, int(np.max(np.asarray(ts.step)))
            own = {s: summary if one else {k: np.asarray(v)[j] for k, v in summary.items()}
                   for j, s in enumerate(seeds)}
            # One pass over the (stacked) parameters each chunk; only a failure looks for its seed.
            agent = ts.agent if one else None
            bad = next(((s, b) for s in seeds if (b := _nonfinite_quantity(own[s], agent))), None)
            if bad is None and not one and _nonfinite_quantity({}, ts.agent) is not None:
                bad = next((s, b) for j, s in enumerate(seeds)
                           if (b := _nonfinite_quantity({}, seed_slice(ts.agent, j))))
            if bad is not None:
                s, what = bad
                latest = ckpts[s].latest_step()
                kept = (f"the newest good checkpoint is step {latest} in {ckpts[s].directory}" if latest is not None
                        else "no checkpoint was written yet")
                raise NonFinite(f"training diverged: non-finite {what} at step {step} (the chunk of steps "
                                f"{prev}-{step}, seed {s}); stopped without logging or saving that chunk; {kept}")
            updating = float(np.mean([float(own[s].get("updates", 1.0)) for s in seeds])) > 0
            (recent_updating if updating else recent).append(chunk_s)
            due = _crossed(prev, step, cfg.eval_every) or step >= cfg.steps
            rows = {}
            for j, s in enumerate(seeds):
                rows[s] = {"step": step, "time": time.time(), "wall_s": None, "chunk_s": chunk_s,
                           "env_steps_per_s": (step - prev) * len(seeds) / chunk_s,
                           "updates_per_s": float(own[s].get("updates", 0.0)) / chunk_s,
                           "compile_s": compile_wall if prev == start_step else None, **_summary_row(own[s]),
                           **dict.fromkeys(Metrics.EVAL)}  # the same keys in every row, None where no eval ran
                if due:
                    last_result[s], eval_s = evaluate(j, step)
                    last_eval[s] = {**_eval_summary(last_result[s]), "eval_s": eval_s}
                    if not math.isfinite(last_eval[s]["eval_return_mean"]):
                        raise NonFinite(f"training diverged: non-finite evaluation return at step {step} (seed "
                                        f"{s}); stopped without logging or saving that chunk; the newest good "
                                        f"checkpoint is step {ckpts[s].latest_step()} in {ckpts[s].directory}")
                    rows[s].update(last_eval[s])
            if due:
                timed = recent_updating or recent
                eval_s = sum(e["eval_s"] for e in last_eval.values())
                left = eta(cfg.steps - step, step - prev, sum(timed) / len(timed), cfg.eval_every, eval_s)
                # Before the first update no chunk with updates is timed: the ETA is a lower bound.
                bound = "" if recent_updating or cfg.steps <= cfg.agent.num_seed_frames else ">= "
                left = bound + format_s(left)
                for s in seeds:
                    e = last_eval[s]
                    log(f"{label[s]}step {step}/{cfg.steps}: eval return {e['eval_return_mean']:.2f} ± "
                        f"{e['eval_return_std']:.2f}, success {e['eval_success_rate']:.2f}, "
                        f"contacts {e['eval_contacts_mean']:.1f}; {rows[s]['env_steps_per_s']:.1f} steps/s "
                        f"training, ETA {left}")
            for s in seeds:
                rows[s]["wall_s"] = wall()
                metrics[s].append(rows[s])
                if writers[s] is not None:
                    for k, v in rows[s].items():
                        if k not in ("step", "time") and v is not None:
                            writers[s].add_scalar(k, v, step)
                    writers[s].flush()
            if due and isinstance(ts.agent, drqv2.AgentState):  # enough to evaluate a run cut short
                for j, s in enumerate(seeds):
                    ckpt.save_policy(run_dirs[s] / ckpt.POLICY_FILE, seed_state(ts, j).agent, step)
            if opts.checkpoint_every and (_crossed(prev, step, opts.checkpoint_every) or step >= cfg.steps):
                save_all(step, rows[seeds[-1]]["wall_s"])
            if stop.signum is not None and step < cfg.steps:
                stop_here(step, rows[seeds[-1]]["wall_s"])
            bar.update(min(step, cfg.steps) - bar.n)
            postfix = {"steps/s": f"{rows[seeds[0]]['env_steps_per_s']:.1f}"}
            if last_eval:
                postfix["eval"] = f"{np.mean([e['eval_return_mean'] for e in last_eval.values()]):.1f}"
            bar.set_postfix(postfix, refresh=True)
    finally:
        bar.close()
        for s in seeds:
            if writers[s] is not None:
                writers[s].close()
            ckpts[s].close()
    finals = {}
    for j, s in enumerate(seeds):
        if s not in last_result:  # resumed at or past the target: evaluate the restored agent
            last_result[s], _ = evaluate(j, step)
        result = last_result[s]
        final = {"step": step, "seed": s, **evaluation_record(result)}
        write_json(run_dirs[s] / EVAL_FILE, final)
        if opts.videos:
            # After eval.json: a video that cannot be made (a missing Pillow, a full disk) costs the
            # videos and a warning, not the trained run's results.
            try:
                final["videos"] = write_videos(seed_state(ts, j).agent, trainer,
                                               jax.random.fold_in(keys[s][1], step), opts.videos, run_dirs[s], step)
            except Exception as e:  # noqa: BLE001
                final["videos_error"] = f"{type(e).__name__}: {(str(e).splitlines() or [''])[0]}"
                log(f"{label[s]}warning: no videos of the final evaluation ({final['videos_error']}); eval.json and "
                    "the checkpoints are complete")
            write_json(run_dirs[s] / EVAL_FILE, final)
        if opts.protocol_episodes:
            t0 = time.perf_counter()
            agent = seed_state(ts, j).agent
            policy = drqv2.policy_only(agent) if isinstance(agent, drqv2.AgentState) else agent
            protocol = evaluate_protocols(trainer, policy,
                                          jax.random.fold_in(jax.random.key(s), PROTOCOL_KEY), opts.protocol_episodes)
            protocol.update(step=step, seed=s, wall_s=round(time.perf_counter() - t0, 1))
            write_json(run_dirs[s] / PROTOCOL_FILE, protocol)
            log(f"{label[s]}protocols of the final agent: " + ", ".join(
                f"{k} {v['return_mean']:.1f} ± {v['return_std']:.1f}" for k, v in protocol.items()
                if isinstance(v, dict)))
        finals[s] = final
    return finals


PROTOCOL_KEY = 10**9  # a seed's protocol episodes: fold_in(key(seed), PROTOCOL_KEY)


def evaluate_protocols(trainer, agent, key, episodes: int) -> dict:
    """`agent` under Same, DR Dynamics and DR Visual, `episodes` each: per protocol the
    `evaluation_record` of its episodes (what protocol.json holds)."""
    out = {}
    for name, dr in PROTOCOL_DR.items():
        t0 = time.perf_counter()
        r = jax.device_get(evaluation(trainer.config, dr, episodes)(agent, key))
        log(f"  {name}: {episodes} episodes in {time.perf_counter() - t0:.0f} s")  # minutes each on a CPU
        out[name] = evaluation_record(r)
    return out


def write_videos(agent, trainer, eval_key, count: int, run_dir: pathlib.Path, step: int) -> list[dict]:
    """GIFs (and mp4s, with imageio-ffmpeg) of the first `count` episodes of `trainer.evaluate`
    with `eval_key`, replayed in its env (the same reset keys, so the same episodes); their paths
    (relative to run_dir) and returns. One env for every seed, so the video program compiles once."""
    from vtjax import videos as videos_lib  # Pillow and the GIF code only when videos are asked for

    t0 = time.perf_counter()
    keys = episode_keys(eval_key, trainer.config.eval_episodes)[:count]
    frames = videos_lib.rollout_frames(agent, trainer.eval_env, keys)
    records = videos_lib.write_video_records(frames, run_dir, VIDEO_DIR, prefix=f"final_step{step}",
                                             mp4=videos_lib.has_mp4())
    log(f"{len(records)} video(s) of the final evaluation in {run_dir / VIDEO_DIR} ({time.perf_counter() - t0:.1f} s)")
    return records


def nbytes(tree) -> int:
    """Bytes of the arrays of a tree of arrays or ShapeDtypeStructs (PRNG keys as their data)."""
    return sum(math.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(ckpt._abstract(tree)))


def available_memory(device) -> tuple[int | None, str]:
    """(free bytes, where from) of `device`: on a CPU the host's MemAvailable, on an
    accelerator its allocator's limit minus what is in use; (None, why) if unknown."""
    if device.platform == "cpu":
        try:
            for line in pathlib.Path("/proc/meminfo").read_text().splitlines():
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024, "host RAM (MemAvailable in /proc/meminfo)"
        except (OSError, ValueError, IndexError):
            pass
        return None, "unknown (no /proc/meminfo)"
    try:
        stats = device.memory_stats() or {}
    except Exception:  # some backends do not implement it
        stats = {}
    if "bytes_limit" in stats:
        return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0)), f"{device} (memory_stats)"
    return None, f"unknown ({device} reports no memory_stats)"


def gb(n: float) -> str:
    return f"{n / 1e9:.2f} GB"


def check_memory(template, cfg: TrainConfig, device=None) -> dict:
    """UsageError when the train state (replay first) cannot fit the device, before anything
    is allocated; returns the estimate {"state", "replay", "per_transition", "capacity",
    "eval", "available", "source"}.

    `template`: the train state's shapes (jax.eval_shape of trainer.init). The replay's share
    is replay.bytes_per_transition x its capacity; evaluation adds eval_episodes env states."""
    device = device or jax.devices()[0]
    state = nbytes(template)
    est = {"state": state, "replay": 0, "per_transition": None, "capacity": None, "eval": 0}
    buffer = getattr(template, "buffer", None)
    if buffer is not None and hasattr(buffer, "frames"):
        n, c = buffer.reward.shape[:2]
        spec = {k: jax.ShapeDtypeStruct(v.shape[2:], v.dtype) for k, v in buffer.frames.items()}
        est["per_transition"] = replay_lib.bytes_per_transition(spec, buffer.action.shape[-1])
        est["capacity"] = n * c
        est["replay"] = est["per_transition"] * est["capacity"]
    env_state = getattr(template, "env_state", None)
    if env_state is not None:  # evaluation runs eval_episodes envs (and frame stacks) beside the state
        per_env = (nbytes(env_state) + nbytes(getattr(template, "frames", {}))) / cfg.num_envs
        est["eval"] = int(per_env * cfg.eval_episodes)
    available, source = available_memory(device)
    est["available"], est["source"] = available, source
    needed = state + est["eval"]
    if available is not None and needed > available:
        if est["per_transition"]:
            rest = needed - est["replay"]
            fit = max(0, (available - rest) // est["per_transition"])
            raise UsageError(
                f"the replay does not fit in memory: it needs {est['replay']:,} bytes ({gb(est['replay'])}: "
                f"{est['per_transition']:,} bytes per transition x {est['capacity']:,} transitions, "
                f"replay_capacity={cfg.agent.replay_capacity}), {needed:,} bytes ({gb(needed)}) with the rest of the "
                f"train state and evaluation, but {available:,} bytes ({gb(available)}) are available in {source}; "
                f"lower agent.replay_capacity (about {fit:,} fit) or image_size")
        raise UsageError(f"the train state does not fit in memory: it needs {needed:,} bytes ({gb(needed)}), but "
                         f"{available:,} bytes ({gb(available)}) are available in {source}")
    return est


# ---------------------------------------------------------------------- a run folder, new or resumed

PACKAGES = ("vtjax", "jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "mujoco", "mujoco-mjx", "numpy", "tqdm",
            "tensorboardX")
RESUMABLE = ("num_train_steps",)  # config fields a resume may change
SOURCE = pathlib.Path(__file__).resolve().parent.parent  # the checkout vtjax runs from, for its git commit


def versions() -> dict:
    """Python's and the packages' versions (None where not installed)."""
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def git_state() -> dict | None:
    """{"commit", "dirty"} of the git checkout vtjax runs from; None outside one."""
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=SOURCE, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=SOURCE,
                               capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    if rev.returncode:
        return None
    return {"commit": rev.stdout.strip(), "dirty": bool(dirty.stdout.strip())}


def _now() -> str:
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


def _options_record(opts: RunOptions) -> dict:
    return {"checkpoint_every": opts.checkpoint_every, "keep_checkpoints": opts.keep, "videos": opts.videos,
            "seed_layout": opts.seed_layout, "protocol_episodes": opts.protocol_episodes}


def new_record(cfg: TrainConfig, seeds, opts: RunOptions, preset: str | None, tb: str) -> dict:
    """A new run's config.json: the config, seeds, options, versions, git commit, host, command."""
    return {"config": ckpt.config_to_dict(cfg), "seeds": list(seeds), "preset": preset, **_options_record(opts),
            "tensorboard": tb, "versions": versions(), "git": git_state(),
            "host": {"platform": platform.platform(), "cpus": os.cpu_count(),
                     "devices": [str(d) for d in jax.devices()]},
            "command": opts.command, "created": _now(), "resumed": []}


class RunFolderExists(UsageError):
    """The folder a new run was to write holds files already: each caller names its own way out
    (run.py: --resume or another --out)."""


def check_new_folder(out: pathlib.Path) -> None:
    """UsageError unless `out` can become a new run folder (absent or an empty folder, under a
    writable folder); RunFolderExists if it holds files."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise RunFolderExists(f"run folder {out} already exists and is not empty")
    parent = out.absolute()
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"run folder {out}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"run folder {out}: cannot create folders in {parent} (permission denied)")


def read_resume_record(out: pathlib.Path) -> dict:
    """The config.json record of the run in `out`, its fields and config checked; UsageError if unusable."""
    try:
        record = ckpt.read_run_config(out)
    except ckpt.CheckpointError as e:
        raise UsageError(f"cannot resume: {e}") from None
    where = f"cannot resume: {out / ckpt.CONFIG_FILE}"
    seeds = record.get("seeds")
    if seeds is not None and (not isinstance(seeds, list) or not seeds
                              or not all(is_int(s, 0, INT32_MAX) for s in seeds) or len(set(seeds)) != len(seeds)):
        raise UsageError(f"{where}: \"seeds\" must be a list of distinct non-negative integers, got {seeds!r}")
    for key, low, what in (("checkpoint_every", 0, "non-negative"), ("keep_checkpoints", 1, "positive"),
                           ("videos", 0, "non-negative"), ("protocol_episodes", 0, "non-negative")):
        value = record.get(key)
        if value is not None and not is_int(value, low, INT32_MAX):
            raise UsageError(f"{where}: \"{key}\" must be a {what} integer, got {value!r}")
    layout = record.get("seed_layout")
    if layout is not None and layout not in MULTI_SEED_LAYOUTS:
        raise UsageError(f"{where}: \"seed_layout\" must be one of {', '.join(MULTI_SEED_LAYOUTS)}, got {layout!r}")
    if not isinstance(record.get("resumed", []), list):
        raise UsageError(f"{where}: \"resumed\" must be a list, got {record['resumed']!r}")
    if "agent" in record["config"] and not isinstance(record["config"]["agent"], dict):
        raise UsageError(f"{where}: \"config\".\"agent\" must be an object, got {record['config']['agent']!r}")
    _saved_config(out, record)
    return record


def _saved_config(out: pathlib.Path, record: dict) -> TrainConfig:
    try:
        return ckpt.config_from_dict(record["config"])
    except (ValueError, TypeError) as e:
        raise UsageError(f"cannot resume: {out / ckpt.CONFIG_FILE}: {e}") from None


def check_resume(out: pathlib.Path, record: dict, cfg: TrainConfig, seeds=None) -> tuple[int, ...]:
    """The seeds of the run in `out` (its `record`), after checking that `cfg` (and `seeds`, if
    given) continue it: only agent.num_train_steps may differ from the saved config, and some
    seed folder must hold a complete checkpoint of its own seed. UsageError otherwise. Reads
    only config.json and each checkpoint's metadata."""
    saved_cfg = _saved_config(out, record)
    changed = [f"{f.name}: {getattr(saved_cfg, f.name)!r} -> {getattr(cfg, f.name)!r}"
               for f in dataclasses.fields(TrainConfig)
               if f.name != "agent" and getattr(cfg, f.name) != getattr(saved_cfg, f.name)]
    changed += [f"{f.name}: {getattr(saved_cfg.agent, f.name)!r} -> {getattr(cfg.agent, f.name)!r}"
                for f in dataclasses.fields(type(cfg.agent))
                if f.name not in RESUMABLE and getattr(cfg.agent, f.name) != getattr(saved_cfg.agent, f.name)]
    saved_seeds = tuple(record.get("seeds") or (saved_cfg.seed,))
    if saved_cfg.seed != saved_seeds[0]:
        raise UsageError(f"cannot resume: {out / ckpt.CONFIG_FILE} is inconsistent: its config's seed is "
                         f"{saved_cfg.seed}, its seeds {list(saved_seeds)} (the config's seed is the first)")
    if seeds is not None and tuple(seeds) != saved_seeds:
        changed.append(f"seeds: {list(saved_seeds)} -> {list(seeds)}")
    if changed:
        raise UsageError(f"a resume continues {out} with its saved config; only agent.num_train_steps (the steps) "
                         f"may change, but these differ: {'; '.join(changed)}")
    dirs = [seed_dir(out, s) for s in saved_seeds]
    fresh = (f"the run stopped before its first checkpoint, so there is nothing to resume: start it again with "
             f"another folder (or delete {out})")
    any_ckpt = False
    for seed, d in zip(saved_seeds, dirs):
        if not (d / ckpt.CHECKPOINT_DIR).is_dir():
            if len(dirs) == 1:
                raise UsageError(f"cannot resume: no checkpoint in {d / ckpt.CHECKPOINT_DIR}; {fresh}")
            continue
        try:
            with ckpt.Checkpoints(d / ckpt.CHECKPOINT_DIR, create=False) as c:
                if c.latest_step() is None:
                    if len(dirs) == 1:
                        raise UsageError(f"cannot resume: no complete checkpoint in {c.directory}; {fresh}")
                    continue
                meta = c.check()
                if meta.get("seed", seed) != seed:
                    raise UsageError(f"cannot resume: the checkpoint in {c.directory} is of seed {meta.get('seed')!r}, "
                                     f"the folder's seed is {seed}")
                any_ckpt = True
        except ckpt.CheckpointError as e:
            raise UsageError(f"cannot resume: {e}") from None
    if not any_ckpt:
        raise UsageError(f"cannot resume: no checkpoint in any seed folder of {out}; {fresh}")
    return saved_seeds


def run(cfg: TrainConfig, out: pathlib.Path, seeds=None, opts: RunOptions | None = None, record: dict | None = None,
        preset: str | None = None, stop: StopFlag | None = None) -> dict:
    """Trains `seeds` (default: cfg.seed alone) of `cfg` in the run folder `out`; returns
    {seed: final evaluation (its eval.json)} and writes the folder's eval.json summary.

    record None: a new run (`out` must be absent or empty: `check_new_folder`); the seeds train together
    in one program (`make_multi_seed`, `opts.seed_layout`). record: the saved config.json of a
    resume (`read_resume_record` + `check_resume`): seeds with a checkpoint continue from it,
    seeds that reached cfg.steps are skipped, and seeds that stopped at different steps train
    each such group in turn. A config that cannot be built, or a train state that cannot fit
    the device, raises UsageError before anything is written; no run-folder file is written
    until the first seed's state is ready. A signal (`stop`) raises Stopped after saving.
    """
    if record is None:
        check_new_folder(out)
    seeds = tuple(seeds) if seeds is not None else (cfg.seed,)
    opts = opts or RunOptions(checkpoint_every=cfg.eval_every, keep=3, command=[])
    stop = stop or StopFlag()
    if opts.videos > cfg.eval_episodes:
        raise UsageError(f"videos ({opts.videos}) must be at most eval_episodes ({cfg.eval_episodes}): only the "
                         "final evaluation's episodes are recorded")
    t0 = time.perf_counter()
    try:
        trainer = make_train(cfg)
        template = jax.eval_shape(trainer.init, jax.random.key(cfg.seed))
    except ValueError as e:
        raise UsageError(str(e)) from None
    build_s = time.perf_counter() - t0
    mem = check_memory(template, cfg)
    disk = shutil.disk_usage(next(p for p in [out.absolute(), *out.absolute().parents] if p.exists())).free
    if disk < (opts.keep + 1) * mem["state"]:
        log(f"warning: {gb(disk)} free on the disk of {out}, but each checkpoint writes up to "
            f"{gb(mem['state'])} and {opts.keep} are kept (plus one being written)")
    if stop.signum is not None:
        raise Stopped(stop.signum, None, None)

    # Everything is validated: files are written from here on, each run folder's only once its
    # state is ready (a resume whose checkpoint turns out unreadable leaves the folder as it was).
    tb = tb_status()
    now = _now()
    top_written = False

    def write_top():
        nonlocal top_written
        if top_written:
            return
        out.mkdir(parents=True, exist_ok=True)
        if record is None:
            rec = new_record(cfg, seeds, opts, preset, tb)
        else:
            rec = {**record, **_options_record(opts)}
            rec["config"].setdefault("agent", {})["num_train_steps"] = cfg.steps
            rec["resumed"] = [*rec.get("resumed", []), {"command": opts.command, "time": now, "versions": versions()}]
        write_json(out / ckpt.CONFIG_FILE, rec)
        top_written = True
        avail = f"{gb(mem['available'])} available" if mem["available"] is not None else mem["source"]
        log(f"run folder {out} ({cfg.task}, {cfg.agent.variant}, sensors {','.join(cfg.sensors)}, {cfg.steps} steps, "
            f"seeds {list(seeds)}); trainer built in {build_s:.1f} s; train state {gb(mem['state'])} ({avail}); "
            f"TensorBoard: {tb}")

    folder_of = {s: seed_dir(out, s) for s in seeds}
    finals, groups, resumed = {}, {}, {}  # groups: start step -> seeds
    for seed, run_dir in folder_of.items():
        saved = checkpoint_steps(run_dir) if record is not None else []
        if saved and (done := finished(run_dir, cfg.steps)) is not None:
            log(f"{run_dir} already reached step {done['step']}; skipped")
            finals[seed] = done
            continue
        resumed[seed] = bool(saved)
        groups.setdefault(saved[-1] if saved else 0, []).append(seed)

    def on_start(seed):
        write_top()
        folder_of[seed].mkdir(exist_ok=True)

    try:
        for i, group in enumerate(groups.values()):
            if stop.signum is not None:
                raise Stopped(stop.signum, None, None)
            position = f"[{i + 1}/{len(groups)}] " if len(groups) > 1 else ""
            multi = make_multi_seed(trainer, len(group), opts.seed_layout) if len(group) > 1 else None
            try:
                finals.update(train_run(trainer, cfg, {s: folder_of[s] for s in group}, opts,
                                        resume={s: resumed[s] for s in group}, multi=multi, position=position,
                                        on_start=on_start, template=template, stop=stop))
            except ckpt.CheckpointError as e:
                raise UsageError(f"cannot resume: {e}") from None
    except Stopped as e:
        e.out, e.written = out, top_written
        raise
    finals = {seed: finals[seed] for seed in seeds}  # in the seeds' order
    returns = [f["return_mean"] for f in finals.values()]
    write_json(out / EVAL_FILE, {
        "step": max(f["step"] for f in finals.values()), "seeds": list(seeds),
        "return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)),
        "success_rate": float(np.mean([f["success_rate"] for f in finals.values()])),
        "per_seed": {str(s): {k: f[k] for k in ("return_mean", "return_std", "success_rate", "contacts_mean")}
                     for s, f in finals.items()}})
    for seed, f in finals.items():
        log(f"seed {seed}: final eval at step {f['step']}: return {f['return_mean']:.2f} ± {f['return_std']:.2f}, "
            f"success {f['success_rate']:.2f}")
    return finals
