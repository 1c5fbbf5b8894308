"""Train one agent on one task, with evaluations, metrics and checkpoints in a run folder.

    python experiments/run.py --task tactile_reach                  # the paper's MP-DrQv2 run
    python experiments/run.py --task door --agent mp_drqv2_tac_gate --seeds 5
    python experiments/run.py --preset quick --out runs/smoke        # whole pipeline in minutes
    python experiments/run.py --resume runs/smoke --steps 8000       # continue a run

Run folder: config.json (the resolved config, package versions, command lines),
metrics.csv + metrics.jsonl (one row per chunk), eval.json (the final evaluation, per
episode), tb/ (TensorBoard event files), checkpoints/ (the newest few) and videos/ (the
final evaluation's first --videos episodes as GIFs: camera beside the tactile imprints). With several
seeds, each seed is a run folder seed_N inside --out, trained one after another.

Reliability: every input is validated before anything is built or written (exit status 2);
a replay that does not fit the memory is refused up front; checkpoints are atomic and a
resume drops the metrics rows written after the checkpoint it starts from; SIGINT/SIGTERM
finish the chunk, save a checkpoint and exit with 130/143; non-finite losses, parameters or
observations stop the run (exit status 3) without checkpointing the bad state.
"""

from __future__ import annotations

import argparse
import collections
import concurrent.futures
import csv
import dataclasses
import datetime
import importlib.metadata
import io
import json
import logging
import math
import os
import pathlib
import platform
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
import unicodedata

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "experiments"))  # runfolders, videos

import vtjax  # noqa: E402  (sets CPU XLA flags before jax starts)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from vtjax import checkpoint as ckpt  # noqa: E402
from vtjax.agents import replay as replay_lib  # noqa: E402
from vtjax.agents.config import SENSORS, TRAIN_DR, VARIANTS, AgentConfig  # noqa: E402
from vtjax.train import TrainConfig, check_config, episode_keys, make_train  # noqa: E402

from cli import (AGENT_TYPES, TRAIN_SETTABLE, TRAIN_TYPES, Parser, UsageError, count,  # noqa: E402
                 enable_compilation_cache, parse_set, write_json)
from runfolders import VIDEO_DIR  # noqa: E402

PROG = "run.py"
DR_CHOICES = tuple("none" if d is None else d for d in TRAIN_DR)
METRICS_CSV, METRICS_JSONL, EVAL_FILE = "metrics.csv", "metrics.jsonl", "eval.json"
PACKAGES = ("vtjax", "jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "mujoco", "mujoco-mjx", "numpy", "tqdm",
            "tensorboardX")
SCRIPT = pathlib.Path(__file__).resolve()
# Exit statuses (also in --help): interrupted runs exit with 128 + the signal's number.
EXIT_OK, EXIT_USAGE, EXIT_NONFINITE = 0, 2, 3
INT32_MAX = 2**31 - 1  # step counters and sizes are int32 on the device

# Presets: TrainConfig fields and agent fields over the variant's. "paper" is the defaults
# (SPEC sections 4-5). "quick" runs the whole pipeline (seed frames, updates, evaluations,
# checkpoints) in a few minutes on a 2-core CPU; its returns mean nothing.
PRESETS: dict[str, dict] = {
    "paper": {},
    "quick": {
        "image_size": 24, "horizon": 50, "chunk_steps": 250, "eval_every": 500, "eval_episodes": 2,
        "agent": {"num_train_steps": 1000, "num_seed_frames": 500, "batch_size": 32, "replay_capacity": 20_000,
                  "hidden_dim": 256},
    },
}
_DEFAULT = TrainConfig()
_RESUMABLE = ("num_train_steps",)  # config fields a resume may change


def _log(message: str) -> None:
    """A line on stderr that does not break a progress bar."""
    tqdm.write(message, file=sys.stderr)


_positive_int, _non_negative_int = count(1), count(0)


def _sensors(text: str) -> tuple[str, ...]:
    names = [s.strip() for s in text.replace("+", ",").split(",") if s.strip()]
    unknown = [s for s in names if s not in SENSORS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown sensor(s) {unknown or [text]}; valid sensors: {', '.join(SENSORS)}")
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"sensor listed twice in {text!r}")
    return tuple(s for s in SENSORS if s in names)  # vtjax.make's order


def _seeds(text: str) -> tuple[int, ...]:
    text = text.strip()
    try:
        if "," in text:
            seeds = tuple(int(s) for s in text.split(",") if s.strip())
        else:
            count = int(text)
            if count <= 0:
                raise argparse.ArgumentTypeError(f"a seed count must be positive, got {text!r}")
            seeds = tuple(range(count))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a seed count (3) or a comma list (0,4 or 7,), got {text!r}") from None
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"seeds must be distinct non-negative integers, got {text!r}")
    if max(seeds) > INT32_MAX or len(seeds) > 10_000:
        raise argparse.ArgumentTypeError(f"seeds must be at most {INT32_MAX}, and at most 10000 of them, got {text!r}")
    return seeds


def build_parser() -> argparse.ArgumentParser:
    d, a = _DEFAULT, _DEFAULT.agent
    p = Parser(
        prog=PROG,
        description="Train a DrQ-v2-family agent on a vtjax task (defaults: the paper's main run).\n"
                    "Settings apply in this order, later ones winning: the preset, --config, the flags\n"
                    "below, --set. The paper's 600,000-frame replay at 84 px takes about 17 GB of memory.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run folder: config.json, metrics.csv, metrics.jsonl (one row per chunk of\n"
               "chunk_steps x num_envs agent steps), eval.json (final evaluation per episode),\n"
               "tb/ (TensorBoard event files, one scalar per metrics column), checkpoints/.\n"
               "Exit status: 0 done; 2 bad input (nothing written or changed); 3 non-finite loss,\n"
               "parameter or observation (training stopped, that chunk not saved, the last good\n"
               "checkpoint kept); 130 after SIGINT, 143 after SIGTERM (the current chunk finished\n"
               "and checkpointed; the message names the command that resumes; a second signal\n"
               "stops at once, without that checkpoint).",
    )
    p.add_argument("--task", choices=vtjax.TASKS, help=f"task (default: {d.task})")
    p.add_argument("--agent", choices=tuple(VARIANTS), metavar="VARIANT",
                   help=f"agent variant, one of {', '.join(VARIANTS)} (default: {a.variant})")
    p.add_argument("--sensors", type=_sensors,
                   help=f"comma list of {', '.join(SENSORS)} (default: {','.join(d.sensors)})")
    p.add_argument("--dr", choices=DR_CHOICES,
                   help="domain randomisation of the training env, overriding the variant's train_dr "
                        "(default: the variant's; none for all but mp_drqv2_dr_*); evaluation is always without")
    p.add_argument("--steps", type=_positive_int,
                   help=f"total agent steps to train, over all envs (default: {a.num_train_steps}); "
                        "with --resume, a larger value continues training to it")
    p.add_argument("--seeds", type=_seeds,
                   help="a count (3: seeds 0,1,2) or a comma list (0,4; one seed s: 's,'); several seeds run "
                        "one after another, each in its own run folder <out>/seed_N (default: one seed, the "
                        f"config's seed ({d.seed}), files directly in <out>)")
    p.add_argument("--num-envs", type=_positive_int, help=f"parallel training envs (default: {d.num_envs})")
    p.add_argument("--eval-every", type=_positive_int,
                   help=f"agent steps between evaluations, checked at chunk ends (default: {d.eval_every})")
    p.add_argument("--eval-episodes", type=_positive_int, help=f"episodes per evaluation (default: {d.eval_episodes})")
    p.add_argument("--image-size", type=_positive_int,
                   help=f"camera and tactile image side in pixels, at least 16 (default: {d.image_size})")
    p.add_argument("--horizon", type=_positive_int, help=f"control steps per episode (default: {d.horizon})")
    p.add_argument("--chunk-steps", type=_positive_int,
                   help="iterations per compiled chunk: one metrics row, and the granularity of evaluation "
                        f"and checkpoints (default: {d.chunk_steps})")
    p.add_argument("--checkpoint-every", type=_positive_int,
                   help="agent steps between checkpoints, checked at chunk ends; the last step is always "
                        "saved (default: --eval-every)")
    p.add_argument("--keep-checkpoints", type=_positive_int,
                   help="checkpoints kept, newest first (default: 3, or the run's with --resume)")
    p.add_argument("--videos", type=_non_negative_int,
                   help="episodes of the final evaluation (the first N, at most --eval-episodes) written as GIFs "
                        f"to <run>/{VIDEO_DIR}/final_step<S>_ep<i>.gif, the camera view beside the tactile imprints, "
                        "by each seed that trains in this command; 0: none (default: 1, or the run's with --resume)")
    p.add_argument("--out", type=pathlib.Path,
                   help="run folder, which must not exist yet unless --resume "
                        "(default: runs/<task>-<agent>-<YYYYmmdd-HHMMSS>)")
    p.add_argument("--resume", nargs="?", const=True, default=None, metavar="RUN_DIR",
                   help="continue the run in RUN_DIR (or --out) from its newest checkpoint, with its saved "
                        "config; only --steps (and the checkpoint flags and --videos) may change (default: off)")
    p.add_argument("--config", type=pathlib.Path, metavar="JSON",
                   help="JSON file of TrainConfig fields (task, sensors, num_envs, horizon, image_size, "
                        "chunk_steps, eval_every, eval_episodes, seed) and an \"agent\" object of AgentConfig "
                        "fields (agent fields may also sit at the top level); a run's config.json works too "
                        "(default: none)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any AgentConfig field (lr=3e-4, tactile_gate=true, stddev_schedule=1,0.1,100000, "
                        "train_dr=none) or TrainConfig field (chunk_steps=100), parsed by the field's type; "
                        "repeatable (default: none)")
    p.add_argument("--preset", choices=tuple(PRESETS),
                   help="paper: the paper's settings; quick: " + _describe_preset("quick") + " (default: paper)")
    return p


def _describe_preset(name: str) -> str:
    preset = dict(PRESETS[name])
    agent = preset.pop("agent", {})
    return ", ".join(f"{k}={v}" for k, v in {**preset, **agent}.items())


# ---------------------------------------------------------------------- config resolution

CONFIG_MAX_BYTES = 1_000_000  # a config file is a few hundred bytes; anything this big is not one


def _read_config_file(path: pathlib.Path) -> dict:
    try:
        if path.is_file() and path.stat().st_size > CONFIG_MAX_BYTES:
            raise UsageError(f"--config {path}: {path.stat().st_size:,} bytes, too large for a config file "
                             f"(at most {CONFIG_MAX_BYTES:,})")
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise UsageError(f"--config {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UsageError(f"--config {path}: cannot read: {e}") from None
    except json.JSONDecodeError as e:
        raise UsageError(f"--config {path}: not valid JSON: {e}") from None
    except RecursionError:
        raise UsageError(f"--config {path}: JSON nested too deeply to be a config") from None
    if isinstance(data, dict) and isinstance(data.get("config"), dict):
        data = data["config"]  # a run's config.json
    if not isinstance(data, dict):
        raise UsageError(f"--config {path}: expected a JSON object of config fields, got {type(data).__name__}")
    return _split_fields(data, f"--config {path}")


def _split_fields(data: dict, where: str) -> dict:
    """{"train": {...}, "agent": {...}} from a flat or nested dict of TrainConfig/AgentConfig fields."""
    train, agent = {}, {}
    for key, value in data.items():
        if key == "agent":
            if not isinstance(value, dict):
                raise UsageError(f"{where}: \"agent\" must be an object of AgentConfig fields, got {value!r}")
            for k, v in value.items():
                if k not in AGENT_TYPES:
                    raise UsageError(f"{where}: unknown agent field {k!r}; valid: {', '.join(AGENT_TYPES)}")
                agent[k] = v
        elif key == "steps":
            agent["num_train_steps"] = value
        elif key in TRAIN_TYPES:
            train[key] = value
        elif key in AGENT_TYPES:
            agent[key] = value
        else:
            raise UsageError(f"{where}: unknown field {key!r}; valid: {', '.join(TRAIN_SETTABLE)}, "
                             f"and agent fields {', '.join(AGENT_TYPES)}")
    return {"train": train, "agent": agent}


def _flag_fields(args) -> dict:
    train = {k: getattr(args, a) for k, a in (("task", "task"), ("sensors", "sensors"), ("num_envs", "num_envs"),
                                             ("eval_every", "eval_every"), ("eval_episodes", "eval_episodes"),
                                             ("image_size", "image_size"), ("horizon", "horizon"),
                                             ("chunk_steps", "chunk_steps")) if getattr(args, a) is not None}
    agent = {}
    if args.steps is not None:
        agent["num_train_steps"] = args.steps
    if args.dr is not None:
        agent["train_dr"] = None if args.dr == "none" else args.dr
    return {"train": train, "agent": agent}


def resolve_config(args, base: dict | None = None) -> TrainConfig:
    """The TrainConfig of parsed `args`: base (a saved config) or preset, --config, flags, --set."""
    layers = []  # (where, {"train": fields, "agent": fields}), later ones winning
    if base is None:
        preset = dict(PRESETS[args.preset or "paper"])
        layers.append(("--preset", {"agent": preset.pop("agent", {}), "train": preset}))
    else:
        layers.append(("saved config", _split_fields(base, "saved config")))
        if args.preset is not None:
            preset = dict(PRESETS[args.preset])
            layers.append(("--preset", {"agent": preset.pop("agent", {}), "train": preset}))
    if args.config is not None:
        layers.append((f"--config {args.config}", _read_config_file(args.config)))
    layers.append(("flags", _flag_fields(args)))
    layers.append(("--set", parse_set(args.set)))

    variant = _DEFAULT.agent.variant
    for _, layer in layers:
        variant = layer["agent"].get("variant", variant)
    if args.agent is not None:
        variant = args.agent
    if variant not in VARIANTS:
        raise UsageError(f"unknown agent variant {variant!r}; valid variants: {', '.join(VARIANTS)}")
    agent = VARIANTS[variant]
    train: dict = {}
    for where, layer in layers:
        try:
            fields = {k: v for k, v in layer["agent"].items() if k != "variant"}
            agent = ckpt.agent_from_dict(fields, base=agent)
            train.update({k: ckpt.coerce(v, TRAIN_TYPES[k], k) for k, v in layer["train"].items()})
        except ValueError as e:
            raise UsageError(f"{where}: {e}") from None
    try:
        cfg = TrainConfig(agent=agent, **train)
        check_config(cfg)
    except ValueError as e:
        raise UsageError(str(e)) from None
    check_ranges(cfg)
    return cfg


_POSITIVE_AGENT_INTS = ("feature_dim", "hidden_dim", "batch_size", "update_every_steps", "replay_capacity",
                        "num_train_steps")


def check_ranges(cfg: TrainConfig) -> None:
    """UsageError for values that check_config and the agent's validate leave open: ranges,
    finiteness and the int32 limits of the device's counters. Cheap: runs before anything is
    built, so a bad value never costs a compile."""
    a = cfg.agent

    def need(ok: bool, message: str) -> None:
        if not ok:
            raise UsageError(message)

    for types_, obj, prefix in ((TRAIN_TYPES, cfg, ""), (AGENT_TYPES, a, "agent.")):
        for name, tp in types_.items():
            value = getattr(obj, name)
            if tp is int:
                need(-INT32_MAX <= value <= INT32_MAX, f"{prefix}{name} must be at most {INT32_MAX}, got {value}")
            elif tp is float:
                need(math.isfinite(value), f"{prefix}{name} must be a finite number, got {value}")
    for name in _POSITIVE_AGENT_INTS:
        need(getattr(a, name) > 0, f"agent.{name} must be a positive integer, got {getattr(a, name)}")
    need(a.lr > 0, f"agent.lr must be positive, got {a.lr}")
    need(0 < a.discount <= 1, f"agent.discount must be in (0, 1], got {a.discount}")
    init_std, final_std, duration = a.stddev_schedule
    need(all(math.isfinite(v) and v >= 0 for v in (init_std, final_std)) and 0 < duration <= INT32_MAX,
         f"agent.stddev_schedule must be (init >= 0, final >= 0, duration >= 1), got {a.stddev_schedule}")
    need(a.stddev_clip >= 0, f"agent.stddev_clip must be >= 0, got {a.stddev_clip}")
    need(a.num_seed_frames >= 0, f"agent.num_seed_frames must be >= 0, got {a.num_seed_frames}")
    need(a.shift_pad >= 0, f"agent.shift_pad must be >= 0, got {a.shift_pad}")
    need(0 <= cfg.seed <= INT32_MAX, f"seed must be in [0, {INT32_MAX}], got {cfg.seed}")
    need(cfg.image_size <= 1024, f"image_size must be at most 1024 pixels (vtjax.make's limit), got {cfg.image_size}")
    per_chunk = cfg.chunk_steps * cfg.num_envs
    need(cfg.steps + per_chunk <= INT32_MAX,
         f"steps ({cfg.steps}) plus one chunk ({per_chunk}) must stay below {INT32_MAX} (an int32 step counter)")
    per_env = a.replay_capacity // cfg.num_envs
    need(per_env > a.frame_stack + a.nstep,
         f"agent.replay_capacity {a.replay_capacity} leaves {per_env} slots per env for {cfg.num_envs} envs; "
         f"each env needs more than frame_stack + nstep = {a.frame_stack + a.nstep}")


# ---------------------------------------------------------------------- run folder files

def _versions() -> dict:
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def _git() -> dict | None:
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    if rev.returncode:
        return None
    return {"commit": rev.stdout.strip(), "dirty": bool(dirty.stdout.strip())}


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


def _tb_status() -> str:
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


# ---------------------------------------------------------------------- training

def _crossed(prev: int, now: int, every: int) -> bool:
    return now // every > prev // every


def _compile_all(jobs: dict) -> tuple[dict, dict, float]:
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


def _eta(remaining: int, per_chunk: int, chunk_s: float, eval_every: int, eval_s: float) -> float:
    """Seconds to train `remaining` agent steps: chunks at the recent chunk time, plus evaluations."""
    if remaining <= 0:
        return 0.0
    return math.ceil(remaining / per_chunk) * chunk_s + (remaining // eval_every + 1) * eval_s


def _format_s(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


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
    videos: int = 0  # episodes of the final evaluation written as GIFs to <run>/videos/


def _checkpoint_steps(run_dir: pathlib.Path) -> list[int]:
    """Complete checkpoint steps of a run folder ([] without a checkpoint folder)."""
    if not (run_dir / ckpt.CHECKPOINT_DIR).is_dir():
        return []
    with ckpt.Checkpoints(run_dir / ckpt.CHECKPOINT_DIR, create=False) as c:
        return c.steps()


def _finished(run_dir: pathlib.Path, steps: int) -> dict | None:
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

    def __init__(self):
        self.signum: int | None = None

    def handler(self, signum, frame):
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        name = signal.Signals(signum).name
        try:
            os.write(2, f"\n{PROG}: {name} received: finishing the current chunk, then saving a checkpoint "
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
        self.out: pathlib.Path | None = None  # the folder --resume takes, set by _run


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


def _nonfinite_quantity(summary: dict, agent) -> str | None:
    """What is not finite after a chunk (None if all is): a loss or other summary value, the
    observations and rewards (the chunk's nonfinite_obs count), or an agent leaf."""
    count = summary.get("nonfinite_obs")
    if count is not None and float(np.asarray(count)) > 0:
        return f"observations or rewards ({int(float(np.asarray(count)))} non-finite values during the chunk)"
    for key, value in summary.items():
        a = np.asarray(value)
        if np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a)):
            return f"{key} ({a.item() if a.size == 1 else 'non-finite entries'})"
    names, leaves = _float_leaves(agent)
    if leaves:
        ok = np.asarray(jax.device_get(_all_finite(leaves)))
        bad = [n for n, good in zip(names, ok) if not good]
        if bad:
            more = f" and {len(bad) - 1} more" if len(bad) > 1 else ""
            return f"parameters: {bad[0]}{more}"
    return None


def train_run(trainer, cfg: TrainConfig, run_dir: pathlib.Path, opts: RunOptions, resume: bool,
              position: str = "", on_start=lambda: None, template=None, stop: StopFlag | None = None) -> dict:
    """Trains one seed in `run_dir` to cfg.steps; returns the final evaluation (eval.json).

    With `resume`, restores the newest checkpoint first (CheckpointError if it cannot) and
    touches no file of the folder until it has; `on_start()` runs once the state is ready,
    before any file of the run is written. `template`: the train state's shapes
    (``jax.eval_shape(trainer.init, key)``; computed if None). `stop`: a StopFlag; once set,
    the run saves a checkpoint after its chunk and raises Stopped. Non-finite values after a
    chunk raise NonFinite, with that chunk neither logged nor saved. With `opts.videos` > 0,
    the first `opts.videos` episodes of the final evaluation are replayed in the trainer's
    evaluation env and written as GIFs to `run_dir/videos/`.
    """
    t_start = time.perf_counter()
    k_init, k_eval = jax.random.split(jax.random.key(cfg.seed))
    stop = stop or StopFlag()
    wall0 = 0.0
    if resume:
        if template is None:
            template = jax.eval_shape(trainer.init, k_init)
        with ckpt.Checkpoints(run_dir / ckpt.CHECKPOINT_DIR, create=False) as c:
            ts, meta = c.restore(template)
        on_start()
        metrics = Metrics(run_dir)
        kept = metrics.truncate(int(meta["step"]))
        wall0 = float(meta.get("wall_s", kept[-1]["wall_s"] if kept else 0.0))
        _log(f"{position}resumed {run_dir} at step {int(ts.step)} ({time.perf_counter() - t_start:.1f} s)")
    else:
        on_start()
        metrics = Metrics(run_dir)
        metrics.truncate(0)
        ts = trainer.init(k_init)
        # Committed like a restored state, so a fresh run and its resume compile the same
        # program (commitment changes the lowered HLO, hence the compilation cache key).
        ts = jax.block_until_ready(jax.device_put(ts, jax.tree.map(lambda x: x.sharding, ts)))
        _log(f"{position}initialised in {time.perf_counter() - t_start:.1f} s")
    ckpts = ckpt.Checkpoints(run_dir / ckpt.CHECKPOINT_DIR, keep=opts.keep, cleanup_tmp=True)
    step = int(ts.step)
    state_gb = sum(x.nbytes for x in jax.tree.leaves(ts)) / 1e9
    buffer = getattr(ts, "buffer", None)
    replay_gb = sum(x.nbytes for x in jax.tree.leaves(buffer)) / 1e9
    slots = f"{buffer.reward.size:,} transitions, " if buffer is not None else ""
    _log(f"{position}train state {state_gb:.2f} GB (replay {slots}{replay_gb:.2f} GB: agent.replay_capacity "
         f"{cfg.agent.replay_capacity:,} or what {cfg.steps:,} steps write, whichever is less), about what each "
         f"checkpoint writes before compression")
    wall = lambda: wall0 + time.perf_counter() - t_start  # noqa: E731

    fns, compile_s, compile_wall = _compile_all({"train_chunk": (trainer.train_chunk, (ts,)),
                                                 "evaluate": (trainer.evaluate, (ts.agent, k_eval))})
    chunk_fn, eval_fn = fns["train_chunk"], fns["evaluate"]
    _log(f"{position}compiled in {compile_wall:.1f} s (train_chunk {compile_s['train_chunk']:.1f} s, evaluate "
         f"{compile_s['evaluate']:.1f} s, in parallel); {trainer.iterations_per_chunk * cfg.num_envs} agent steps "
         f"per chunk")
    writer = _tensorboard_writer(run_dir, purge_step=step + 1 if resume else None)

    def evaluate(at: int):
        t0 = time.perf_counter()
        result = jax.device_get(eval_fn(ts.agent, jax.random.fold_in(k_eval, at)))
        return result, time.perf_counter() - t0

    def stop_here(at: int, wall_s: float):
        """Saves `ts` (a no-op if step `at` is saved already) and raises Stopped."""
        ckpts.save(at, ts, meta={"wall_s": wall_s, "seed": cfg.seed})
        raise Stopped(stop.signum, at, run_dir / ckpt.CHECKPOINT_DIR / str(at))

    last_eval, last_result = None, None
    # On a terminal a tqdm bar (its ETA from the measured chunk rate: compilation is already
    # done); in a log file only the evaluation lines, each with its own ETA.
    bar = tqdm(total=cfg.steps, initial=min(step, cfg.steps), unit="step", dynamic_ncols=True, smoothing=0.1,
               desc=f"{position}{cfg.task} {cfg.agent.variant} seed {cfg.seed}", file=sys.stderr,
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
            prev, step = step, int(ts.step)
            bad = _nonfinite_quantity(summary, ts.agent)
            if bad is not None:
                latest = ckpts.latest_step()
                kept = (f"the newest good checkpoint is step {latest} in {ckpts.directory}" if latest is not None
                        else "no checkpoint was written yet")
                raise NonFinite(f"training diverged: non-finite {bad} at step {step} (the chunk of steps "
                                f"{prev}-{step}, seed {cfg.seed}); stopped without logging or saving that chunk; "
                                f"{kept}")
            (recent_updating if float(summary.get("updates", 1.0)) > 0 else recent).append(chunk_s)
            row = {"step": step, "time": time.time(), "wall_s": None, "chunk_s": chunk_s,
                   "env_steps_per_s": (step - prev) / chunk_s,
                   "updates_per_s": float(summary.get("updates", 0.0)) / chunk_s,
                   "compile_s": compile_wall if prev == start_step else None, **_summary_row(summary),
                   **dict.fromkeys(Metrics.EVAL)}  # the same keys in every row, None where no eval ran
            if _crossed(prev, step, cfg.eval_every) or step >= cfg.steps:
                last_result, eval_s = evaluate(step)
                last_eval = {**_eval_summary(last_result), "eval_s": eval_s}
                if not math.isfinite(last_eval["eval_return_mean"]):
                    raise NonFinite(f"training diverged: non-finite evaluation return at step {step} (seed "
                                    f"{cfg.seed}); stopped without logging or saving that chunk; the newest good "
                                    f"checkpoint is step {ckpts.latest_step()} in {ckpts.directory}")
                row.update(last_eval)
                timed = recent_updating or recent
                eta = _eta(cfg.steps - step, step - prev, sum(timed) / len(timed), cfg.eval_every, eval_s)
                # Before the first update no chunk with updates is timed: the ETA is a lower bound.
                bound = "" if recent_updating or cfg.steps <= cfg.agent.num_seed_frames else ">= "
                eta = bound + _format_s(eta)
                _log(f"{position}step {step}/{cfg.steps}: eval return {last_eval['eval_return_mean']:.2f} ± "
                     f"{last_eval['eval_return_std']:.2f}, success {last_eval['eval_success_rate']:.2f}, "
                     f"contacts {last_eval['eval_contacts_mean']:.1f}; {row['env_steps_per_s']:.1f} steps/s "
                     f"training, ETA {eta}")
            row["wall_s"] = wall()
            metrics.append(row)
            if writer is not None:
                for k, v in row.items():
                    if k not in ("step", "time") and v is not None:
                        writer.add_scalar(k, v, step)
                writer.flush()
            if _crossed(prev, step, opts.checkpoint_every) or step >= cfg.steps:
                ckpts.save(step, ts, meta={"wall_s": row["wall_s"], "seed": cfg.seed})
            if stop.signum is not None and step < cfg.steps:
                stop_here(step, row["wall_s"])
            bar.update(min(step, cfg.steps) - bar.n)
            postfix = {"steps/s": f"{row['env_steps_per_s']:.1f}"}
            if last_eval is not None:
                postfix["eval"] = f"{last_eval['eval_return_mean']:.1f}"
            bar.set_postfix(postfix, refresh=True)
    finally:
        bar.close()
        if writer is not None:
            writer.close()
        ckpts.close()
    if last_result is None:  # resumed at or past the target: evaluate the restored agent
        last_result, _ = evaluate(step)
    final = {"step": step, "seed": cfg.seed, "episodes": len(np.asarray(last_result["return"])),
             **{k.removeprefix("eval_"): v for k, v in _eval_summary(last_result).items()},
             "per_episode": {k: np.asarray(v).tolist() for k, v in last_result.items()}}
    write_json(run_dir / EVAL_FILE, final)
    if opts.videos:
        # After eval.json: a video that cannot be made (a missing Pillow, a full disk) costs the
        # GIFs and a warning, not the trained run's results.
        try:
            final["videos"] = _write_videos(ts.agent, trainer, jax.random.fold_in(k_eval, step), opts.videos,
                                            run_dir, step)
        except Exception as e:  # noqa: BLE001
            final["videos_error"] = f"{type(e).__name__}: {(str(e).splitlines() or [''])[0]}"
            _log(f"{position}warning: no videos of the final evaluation ({final['videos_error']}); eval.json and the "
                 "checkpoints are complete")
        write_json(run_dir / EVAL_FILE, final)
    return final


def _write_videos(agent, trainer, eval_key, count: int, run_dir: pathlib.Path, step: int) -> list[dict]:
    """GIFs of the first `count` episodes of `trainer.evaluate` with `eval_key`, replayed in its
    env (the same reset keys, so the same episodes); their paths (relative to run_dir) and returns.
    One env for every seed, so the video program compiles once."""
    import videos as videos_lib  # Pillow and the GIF code only when videos are asked for

    t0 = time.perf_counter()
    keys = episode_keys(eval_key, trainer.config.eval_episodes)[:count]
    frames = videos_lib.rollout_frames(agent, trainer.eval_env, keys)
    records = videos_lib.write_gif_records(frames, run_dir, VIDEO_DIR, prefix=f"final_step{step}")
    _log(f"{len(records)} video(s) of the final evaluation in {run_dir / VIDEO_DIR} ({time.perf_counter() - t0:.1f} s)")
    return records


# ---------------------------------------------------------------------- main

def _default_out(cfg: TrainConfig) -> pathlib.Path:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    dr = cfg.agent.train_dr
    tag = f"-dr_{dr or 'none'}" if dr != VARIANTS[cfg.agent.variant].train_dr else ""
    return pathlib.Path("runs") / f"{cfg.task}-{cfg.agent.variant}{tag}-{stamp}"


def _config_record(cfg: TrainConfig, seeds, opts: RunOptions, preset: str | None, tb: str) -> dict:
    return {
        "config": ckpt.config_to_dict(cfg),
        "seeds": list(seeds),
        "preset": preset,
        "checkpoint_every": opts.checkpoint_every,
        "keep_checkpoints": opts.keep,
        "videos": opts.videos,
        "tensorboard": tb,
        "versions": _versions(),
        "git": _git(),
        "host": {"platform": platform.platform(), "cpus": os.cpu_count(),
                 "devices": [str(d) for d in jax.devices()]},
        "command": opts.command,
        "created": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "resumed": [],
    }


def _seed_dirs(out: pathlib.Path, seeds) -> list[pathlib.Path]:
    return [out] if len(seeds) == 1 else [out / f"seed_{s}" for s in seeds]


def _check_record(record: dict, out: pathlib.Path) -> None:
    """UsageError unless the saved record's own fields (besides "config") are usable."""
    where = f"--resume: {out / ckpt.CONFIG_FILE}"
    seeds = record.get("seeds")
    if seeds is not None and (not isinstance(seeds, list) or not seeds
                              or any(isinstance(s, bool) or not isinstance(s, int) or not 0 <= s <= INT32_MAX
                                     for s in seeds) or len(set(seeds)) != len(seeds)):
        raise UsageError(f"{where}: \"seeds\" must be a list of distinct non-negative integers, got {seeds!r}")
    for key, low, what in (("checkpoint_every", 1, "positive"), ("keep_checkpoints", 1, "positive"),
                           ("videos", 0, "non-negative")):
        value = record.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or not low <= value <= INT32_MAX):
            raise UsageError(f"{where}: \"{key}\" must be a {what} integer, got {value!r}")
    if not isinstance(record.get("resumed", []), list):
        raise UsageError(f"{where}: \"resumed\" must be a list, got {record['resumed']!r}")
    if "agent" in record["config"] and not isinstance(record["config"]["agent"], dict):
        raise UsageError(f"{where}: \"config\".\"agent\" must be an object, got {record['config']['agent']!r}")


def _prepare_resume(args, out: pathlib.Path):
    """(cfg, seeds, saved record) of the run in `out`; UsageError if it cannot be resumed as asked.

    Reads only: config.json files and each checkpoint's metadata (a cheap integrity check),
    before anything is built or written."""
    try:
        record = ckpt.read_run_config(out)
    except ckpt.CheckpointError as e:
        raise UsageError(f"--resume: {e}") from None
    _check_record(record, out)
    saved = record["config"]
    try:
        saved_cfg = ckpt.config_from_dict(saved)
    except (ValueError, TypeError) as e:
        raise UsageError(f"--resume: {out / ckpt.CONFIG_FILE}: {e}") from None
    cfg = resolve_config(args, base=saved)
    changed = []
    for f in dataclasses.fields(TrainConfig):
        if f.name == "agent":
            continue
        if getattr(cfg, f.name) != getattr(saved_cfg, f.name):
            changed.append(f"{f.name}: {getattr(saved_cfg, f.name)!r} -> {getattr(cfg, f.name)!r}")
    for f in dataclasses.fields(AgentConfig):
        if f.name not in _RESUMABLE and getattr(cfg.agent, f.name) != getattr(saved_cfg.agent, f.name):
            changed.append(f"{f.name}: {getattr(saved_cfg.agent, f.name)!r} -> {getattr(cfg.agent, f.name)!r}")
    seeds = tuple(record.get("seeds") or (saved_cfg.seed,))
    if saved_cfg.seed != seeds[0]:
        raise UsageError(f"--resume: {out / ckpt.CONFIG_FILE} is inconsistent: its config's seed is {saved_cfg.seed}, "
                         f"its seeds {list(seeds)} (the config's seed is the first)")
    if args.seeds is not None and tuple(args.seeds) != seeds:
        changed.append(f"seeds: {list(seeds)} -> {list(args.seeds)}")
    if changed:
        raise UsageError(f"--resume continues {out} with its saved config; only --steps may change, but these "
                         f"differ: {'; '.join(changed)}")
    dirs = _seed_dirs(out, seeds)
    any_ckpt = False
    fresh = (f"the run stopped before its first checkpoint, so there is nothing to resume: start it again with "
             f"another --out (or delete {out})")
    for d in dirs:
        if d != out and (d / ckpt.CONFIG_FILE).exists():
            try:
                ckpt.read_run_config(d)
            except ckpt.CheckpointError as e:
                raise UsageError(f"--resume: {e}") from None
        if not (d / ckpt.CHECKPOINT_DIR).is_dir():
            if len(dirs) == 1:
                raise UsageError(f"--resume: no checkpoint in {d / ckpt.CHECKPOINT_DIR}; {fresh}")
            continue
        try:
            with ckpt.Checkpoints(d / ckpt.CHECKPOINT_DIR, create=False) as c:
                if c.latest_step() is None:
                    if len(dirs) == 1:
                        raise UsageError(f"--resume: no complete checkpoint in {c.directory}; {fresh}")
                    continue
                meta = c.check()
                seed = seeds[dirs.index(d)]
                if meta.get("seed", seed) != seed:
                    raise UsageError(f"--resume: the checkpoint in {c.directory} is of seed {meta.get('seed')!r}, "
                                     f"the folder's seed is {seed}")
                any_ckpt = True
        except ckpt.CheckpointError as e:
            raise UsageError(f"--resume: {e}") from None
    if not any_ckpt:
        raise UsageError(f"--resume: no checkpoint in any seed folder of {out}; {fresh}")
    return cfg, seeds, record


def _check_out(out: pathlib.Path) -> None:
    """UsageError unless `out` can become a new run folder (absent or an empty folder, under a
    writable folder)."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"run folder {out} already exists; pass --resume to continue it, or another --out")
    parent = out.absolute()
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"--out {out}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"--out {out}: cannot create folders in {parent} (permission denied)")


def _nbytes(tree) -> int:
    """Bytes of the arrays of a tree of arrays or ShapeDtypeStructs (PRNG keys as their data)."""
    return sum(math.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(ckpt._abstract(tree)))


def _available_memory(device) -> tuple[int | None, str]:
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


def _gb(n: float) -> str:
    return f"{n / 1e9:.2f} GB"


def check_memory(template, cfg: TrainConfig, device=None) -> dict:
    """UsageError when the train state (replay first) cannot fit the device, before anything
    is allocated; returns the estimate {"state", "replay", "per_transition", "capacity",
    "eval", "available", "source"}.

    `template`: the train state's shapes (jax.eval_shape of trainer.init). The replay's share
    is replay.bytes_per_transition x its capacity; evaluation adds eval_episodes env states."""
    device = device or jax.devices()[0]
    state = _nbytes(template)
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
        per_env = (_nbytes(env_state) + _nbytes(getattr(template, "frames", {}))) / cfg.num_envs
        est["eval"] = int(per_env * cfg.eval_episodes)
    available, source = _available_memory(device)
    est["available"], est["source"] = available, source
    needed = state + est["eval"]
    if available is not None and needed > available:
        if est["per_transition"]:
            rest = needed - est["replay"]
            fit = max(0, (available - rest) // est["per_transition"])
            raise UsageError(
                f"the replay does not fit in memory: it needs {est['replay']:,} bytes ({_gb(est['replay'])}: "
                f"{est['per_transition']:,} bytes per transition x {est['capacity']:,} transitions, "
                f"replay_capacity={cfg.agent.replay_capacity}), {needed:,} bytes ({_gb(needed)}) with the rest of the "
                f"train state and evaluation, but {available:,} bytes ({_gb(available)}) are available in {source}; "
                f"lower --set replay_capacity (about {fit:,} fit) or --image-size")
        raise UsageError(f"the train state does not fit in memory: it needs {needed:,} bytes ({_gb(needed)}), but "
                         f"{available:,} bytes ({_gb(available)}) are available in {source}")
    return est


def _resume_command(out: pathlib.Path) -> str:
    return shlex.join([sys.executable, str(SCRIPT), "--resume", str(out.absolute())])


def _run(argv, stop: StopFlag | None = None) -> int:
    stop = stop or StopFlag()
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help
        return int(e.code or 0)

    if args.resume is not None:
        if args.resume is not True and args.out is not None and pathlib.Path(args.resume) != args.out:
            raise UsageError(f"--resume {args.resume} and --out {args.out} name different folders")
        if args.resume is True and args.out is None:
            raise UsageError("--resume needs the run folder: --resume RUN_DIR (or --out RUN_DIR --resume)")
        out = args.out if args.resume is True else pathlib.Path(args.resume)
        cfg, seeds, record = _prepare_resume(args, out)
    else:
        cfg = resolve_config(args)
        seeds = args.seeds if args.seeds is not None else (cfg.seed,)
        cfg = dataclasses.replace(cfg, seed=seeds[0])
        out = args.out if args.out is not None else _default_out(cfg)
        _check_out(out)
        record = None
    opts = RunOptions(checkpoint_every=args.checkpoint_every or (record or {}).get("checkpoint_every")
                      or cfg.eval_every, keep=args.keep_checkpoints or (record or {}).get("keep_checkpoints") or 3,
                      command=[PROG, *(sys.argv[1:] if argv is None else list(argv))],
                      videos=args.videos if args.videos is not None else (record or {}).get("videos", 1))
    if opts.videos > cfg.eval_episodes:
        raise UsageError(f"--videos {opts.videos}: at most --eval-episodes ({cfg.eval_episodes}) episodes of the "
                         "final evaluation can be recorded")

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
        _log(f"warning: {_gb(disk)} free on the disk of {out}, but each checkpoint writes up to "
             f"{_gb(mem['state'])} and {opts.keep} are kept (plus one being written)")
    if stop.signum is not None:
        raise Stopped(stop.signum, None, None)

    # Everything is validated: files are written from here on, each run folder's only once its
    # state is ready (a resume whose checkpoint turns out unreadable leaves the folder as it was).
    tb = _tb_status()
    dirs = _seed_dirs(out, seeds)
    now = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    preset = args.preset or "paper"

    def updated(rec: dict) -> dict:
        rec["config"].setdefault("agent", {})["num_train_steps"] = cfg.steps
        rec["checkpoint_every"] = opts.checkpoint_every
        rec["keep_checkpoints"] = opts.keep
        rec["videos"] = opts.videos
        rec.setdefault("resumed", []).append({"command": opts.command, "time": now, "versions": _versions()})
        return rec

    top_written = False

    def write_top():
        nonlocal top_written
        if not top_written:
            out.mkdir(parents=True, exist_ok=True)
            rec = _config_record(cfg, seeds, opts, preset, tb) if record is None else updated(record)
            write_json(out / ckpt.CONFIG_FILE, rec)
            top_written = True
            avail = f"{_gb(mem['available'])} available" if mem["available"] is not None else mem["source"]
            _log(f"run folder {out} ({cfg.task}, {cfg.agent.variant}, sensors {','.join(cfg.sensors)}, "
                 f"{cfg.steps} steps, seeds {list(seeds)}); trainer built in {build_s:.1f} s; train state "
                 f"{_gb(mem['state'])} ({avail}); TensorBoard: {tb}")

    finals = {}
    try:
        for i, (seed, run_dir) in enumerate(zip(seeds, dirs)):
            seed_cfg = dataclasses.replace(cfg, seed=seed)
            position = f"[{i + 1}/{len(seeds)}] " if len(seeds) > 1 else ""
            if stop.signum is not None:
                raise Stopped(stop.signum, None, None)
            resume_this = record is not None and bool(_checkpoint_steps(run_dir))
            if resume_this and (done := _finished(run_dir, cfg.steps)) is not None:
                _log(f"{position}{run_dir} already reached step {done['step']}; skipped")
                finals[seed] = done
                continue

            def on_start(run_dir=run_dir, seed=seed, seed_cfg=seed_cfg, resume_this=resume_this):
                write_top()
                if run_dir != out:
                    run_dir.mkdir(exist_ok=True)
                    seed_file = run_dir / ckpt.CONFIG_FILE
                    if resume_this and seed_file.exists():
                        rec = updated(json.loads(seed_file.read_text()))
                    else:
                        rec = _config_record(seed_cfg, (seed,), opts, preset, tb)
                    write_json(seed_file, rec)

            try:
                finals[seed] = train_run(trainer, seed_cfg, run_dir, opts, resume=resume_this, position=position,
                                         on_start=on_start, template=template, stop=stop)
            except ckpt.CheckpointError as e:
                raise UsageError(f"--resume: {e}") from None
    except Stopped as e:
        e.out = out
        e.written = top_written
        raise
    if len(seeds) > 1:
        returns = [f["return_mean"] for f in finals.values()]
        write_json(out / EVAL_FILE, {
            "step": max(f["step"] for f in finals.values()), "seeds": list(seeds),
            "return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)),
            "success_rate": float(np.mean([f["success_rate"] for f in finals.values()])),
            "per_seed": {str(s): {k: f[k] for k in ("return_mean", "return_std", "success_rate", "contacts_mean")}
                         for s, f in finals.items()}})
    for seed, f in finals.items():
        _log(f"seed {seed}: final eval at step {f['step']}: return {f['return_mean']:.2f} ± {f['return_std']:.2f}, "
                   f"success {f['success_rate']:.2f}")
    return EXIT_OK


class _QuietOrbaxFailures:
    """While main runs: a failed orbax restore (a corrupted checkpoint, reported as one line)
    leaves asyncio futures and callbacks of its event loop that would otherwise print
    tracebacks ("exception was never retrieved", "Event loop is closed") after the message."""

    def __enter__(self):
        self._logger = logging.getLogger("asyncio")
        self._level = self._logger.level
        self._logger.setLevel(logging.CRITICAL)
        self._hook = sys.excepthook
        original = self._hook

        def hook(tp, value, tb):
            if tp is RuntimeError and str(value) == "Event loop is closed":
                return
            original(tp, value, tb)

        sys.excepthook = hook
        return self

    def __exit__(self, *exc):
        self._logger.setLevel(self._level)
        sys.excepthook = self._hook


def _one_line(text: str) -> str:
    """`text` with control and line-break characters escaped (\\n, \\x1c, \\u2028): an error
    quoting hostile input stays one line."""
    return "".join(ch.encode("unicode_escape").decode("ascii") if unicodedata.category(ch) in ("Cc", "Zl", "Zp")
                   else ch for ch in text)


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit status: 0 done, 2 bad input, 3 non-finite values,
    130 after SIGINT, 143 after SIGTERM (see --help)."""
    enable_compilation_cache()
    stop = StopFlag()
    old_handlers = stop.install()
    try:
        with _QuietOrbaxFailures():
            return _run(argv, stop)
    except UsageError as e:
        print(f"{PROG}: error: {_one_line(str(e))}", file=sys.stderr)
        return EXIT_USAGE
    except NonFinite as e:
        print(f"{PROG}: error: {_one_line(str(e))}", file=sys.stderr)
        return EXIT_NONFINITE
    except Stopped as e:
        name = signal.Signals(e.signum).name
        if e.step is None:
            done = ("nothing was trained yet; resume with: " + _resume_command(e.out) if e.out is not None
                    and getattr(e, "written", False) else "nothing was written")
            print(f"{PROG}: stopped by {name} before training started; {done}", file=sys.stderr)
        else:
            print(f"{PROG}: stopped by {name} at step {e.step}, checkpoint saved in {e.checkpoint}; resume with: "
                  f"{_resume_command(e.out)}", file=sys.stderr)
        return 128 + e.signum
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted at once, without a checkpoint of the current chunk; the newest checkpoint is "
              f"kept: resume with --resume RUN_DIR", file=sys.stderr)
        return 128 + signal.SIGINT
    finally:
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)


if __name__ == "__main__":
    sys.exit(main())
