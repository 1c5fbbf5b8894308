"""Train one agent on one task, with evaluations, metrics and checkpoints in a run folder.

    python experiments/run.py --task tactile_reach                  # the paper's MP-DrQv2 run
    python experiments/run.py --task door --agent mp_drqv2_tac_gate --seeds 5
    python experiments/run.py --preset quick --out runs/smoke        # whole pipeline in minutes
    python experiments/run.py --resume runs/smoke --steps 8000       # continue a run

Run folder: config.json (the resolved config, package versions, command lines),
metrics.csv + metrics.jsonl (one row per chunk), eval.json (the final evaluation, per
episode) and checkpoints/ (the newest few). With several seeds, each seed is a run folder
seed_N inside --out, trained one after another.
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
import math
import os
import pathlib
import platform
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import vtjax  # noqa: E402  (sets CPU XLA flags before jax starts)
import jax  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from vtjax import checkpoint as ckpt  # noqa: E402
from vtjax.agents.config import SENSORS, TRAIN_DR, VARIANTS, AgentConfig  # noqa: E402
from vtjax.train import TrainConfig, check_config, make_train  # noqa: E402

PROG = "run.py"
DR_CHOICES = tuple("none" if d is None else d for d in TRAIN_DR)
METRICS_CSV, METRICS_JSONL, EVAL_FILE = "metrics.csv", "metrics.jsonl", "eval.json"
PACKAGES = ("vtjax", "jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "mujoco", "mujoco-mjx", "numpy", "tqdm")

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
_TRAIN_TYPES = ckpt.field_types(TrainConfig)
_AGENT_TYPES = ckpt.field_types(AgentConfig)
_TRAIN_SETTABLE = tuple(k for k in _TRAIN_TYPES if k != "agent")
_RESUMABLE = ("num_train_steps",)  # config fields a resume may change


def _log(message: str) -> None:
    """A line on stderr that does not break a progress bar."""
    tqdm.write(message, file=sys.stderr)


class UsageError(Exception):
    """Bad input: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(message)


def _positive_int(text: str) -> int:
    try:
        value = ckpt.coerce(text, int, "value")
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value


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
    return seeds


def build_parser() -> argparse.ArgumentParser:
    d, a = _DEFAULT, _DEFAULT.agent
    p = _Parser(
        prog=PROG,
        description="Train a DrQ-v2-family agent on a vtjax task (defaults: the paper's main run).\n"
                    "Settings apply in this order, later ones winning: the preset, --config, the flags\n"
                    "below, --set. The paper's 600,000-frame replay at 84 px takes about 17 GB of memory.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run folder: config.json, metrics.csv, metrics.jsonl (one row per chunk of\n"
               "chunk_steps x num_envs agent steps), eval.json (final evaluation per episode),\n"
               "checkpoints/. TensorBoard event files (tb/) only if tensorboardX or torch is installed.\n"
               "Exit status: 0 done, 2 bad input (nothing written), 130 interrupted (resume with --resume).",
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
    p.add_argument("--out", type=pathlib.Path,
                   help="run folder, which must not exist yet unless --resume "
                        "(default: runs/<task>-<agent>-<YYYYmmdd-HHMMSS>)")
    p.add_argument("--resume", nargs="?", const=True, default=None, metavar="RUN_DIR",
                   help="continue the run in RUN_DIR (or --out) from its newest checkpoint, with its saved "
                        "config; only --steps (and the checkpoint flags) may change (default: off)")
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

def _read_config_file(path: pathlib.Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise UsageError(f"--config {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UsageError(f"--config {path}: cannot read: {e}") from None
    except json.JSONDecodeError as e:
        raise UsageError(f"--config {path}: not valid JSON: {e}") from None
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
                if k not in _AGENT_TYPES:
                    raise UsageError(f"{where}: unknown agent field {k!r}; valid: {', '.join(_AGENT_TYPES)}")
                agent[k] = v
        elif key == "steps":
            agent["num_train_steps"] = value
        elif key in _TRAIN_TYPES:
            train[key] = value
        elif key in _AGENT_TYPES:
            agent[key] = value
        else:
            raise UsageError(f"{where}: unknown field {key!r}; valid: {', '.join(_TRAIN_SETTABLE)}, "
                             f"and agent fields {', '.join(_AGENT_TYPES)}")
    return {"train": train, "agent": agent}


def _parse_set(items: list[str]) -> dict:
    train, agent = {}, {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--set {item!r}: expected KEY=VALUE")
        name = key[len("agent."):] if key.startswith("agent.") else key
        if name == "variant":
            raise UsageError("--set variant=...: pick a variant with --agent (it sets all the variant's fields)")
        if name in _AGENT_TYPES:
            types_, target = _AGENT_TYPES, agent
        elif name in _TRAIN_SETTABLE and not key.startswith("agent."):
            types_, target = _TRAIN_TYPES, train
        else:
            raise UsageError(f"--set {item!r}: unknown key {key!r}; valid keys: agent fields "
                             f"{', '.join(f for f in _AGENT_TYPES if f != 'variant')}; train fields "
                             f"{', '.join(_TRAIN_SETTABLE)}")
        try:
            target[name] = ckpt.coerce(value.strip(), types_[name], f"--set {key}")
        except ValueError as e:
            raise UsageError(str(e)) from None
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
    layers.append(("--set", _parse_set(args.set)))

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
            train.update({k: ckpt.coerce(v, _TRAIN_TYPES[k], k) for k, v in layer["train"].items()})
        except ValueError as e:
            raise UsageError(f"{where}: {e}") from None
    try:
        cfg = TrainConfig(agent=agent, **train)
        check_config(cfg)
    except ValueError as e:
        raise UsageError(str(e)) from None
    return cfg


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


def _write_json(path: pathlib.Path, data) -> None:
    """Atomic: a reader sees the old file or the new one, never half of one."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    os.replace(tmp, path)


def _clean(value):
    """A JSON-safe scalar: numpy/JAX scalars as floats or ints, NaN and inf as None."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    value = float(value)
    return value if math.isfinite(value) else None


_TB_MODULES = ("tensorboardX", "torch.utils.tensorboard")


def _tb_status() -> str:
    for module in _TB_MODULES:
        try:
            __import__(module)
            return f"tb/ via {module}"
        except Exception:  # not installed, or a broken install: TensorBoard is optional
            continue
    return "skipped: neither tensorboardX nor torch.utils.tensorboard is installed"


def _tensorboard_writer(run_dir: pathlib.Path):
    """A SummaryWriter writing to run_dir/tb if one is installed (no dependency is added for it)."""
    for module in _TB_MODULES:
        try:
            return __import__(module, fromlist=["SummaryWriter"]).SummaryWriter(str(run_dir / "tb"))
        except Exception:
            continue
    return None


class Metrics:
    """metrics.csv and metrics.jsonl of a run folder: one row per chunk, appended and flushed."""

    FIRST = ("step", "time", "wall_s", "chunk_s", "env_steps_per_s", "updates_per_s", "compile_s")
    EVAL = ("eval_return_mean", "eval_return_std", "eval_success_rate", "eval_contacts_mean", "eval_s")

    def __init__(self, run_dir: pathlib.Path):
        self.csv_path, self.jsonl_path = run_dir / METRICS_CSV, run_dir / METRICS_JSONL
        self.columns: list[str] | None = None
        if self.csv_path.exists():
            with self.csv_path.open(newline="") as f:
                header = next(csv.reader(f), None)
            self.columns = header or None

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
        """Drops rows past `step` (written after the checkpoint a resume starts from); returns the kept."""
        kept = [r for r in self.rows() if isinstance(r, dict) and isinstance(r.get("step"), int) and r["step"] <= step]
        tmp = self.jsonl_path.with_name(self.jsonl_path.name + ".tmp")
        tmp.write_text("".join(json.dumps(r) + "\n" for r in kept))
        os.replace(tmp, self.jsonl_path)
        if self.columns:
            buf = io.StringIO()
            writer = csv.DictWriter(buf, self.columns, extrasaction="ignore")
            writer.writeheader()
            for r in kept:
                writer.writerow({k: "" if r.get(k) is None else r[k] for k in self.columns})
            tmp = self.csv_path.with_name(self.csv_path.name + ".tmp")
            tmp.write_text(buf.getvalue())
            os.replace(tmp, self.csv_path)
        return kept

    def append(self, row: dict) -> None:
        with self.jsonl_path.open("a") as f:
            f.write(json.dumps(row, allow_nan=False) + "\n")
        new = self.columns is None
        if new:
            rest = sorted(k for k in row if k not in self.FIRST and k not in self.EVAL)
            self.columns = [*self.FIRST, *rest, *self.EVAL]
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


def train_run(trainer, cfg: TrainConfig, run_dir: pathlib.Path, opts: RunOptions, resume: bool,
              position: str = "", on_start=lambda: None) -> dict:
    """Trains one seed in `run_dir` to cfg.steps; returns the final evaluation (eval.json).

    With `resume`, restores the newest checkpoint first (CheckpointError if it cannot) and
    touches no file of the folder until it has; `on_start()` runs once the state is ready,
    before any file of the run is written.
    """
    t_start = time.perf_counter()
    k_init, k_eval = jax.random.split(jax.random.key(cfg.seed))
    wall0 = 0.0
    if resume:
        with ckpt.Checkpoints(run_dir / ckpt.CHECKPOINT_DIR, create=False) as c:
            ts, meta = c.restore(jax.eval_shape(trainer.init, k_init))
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
    ckpts = ckpt.Checkpoints(run_dir / ckpt.CHECKPOINT_DIR, keep=opts.keep)
    step = int(ts.step)
    state_gb = sum(x.nbytes for x in jax.tree.leaves(ts)) / 1e9
    replay_gb = sum(x.nbytes for x in jax.tree.leaves(getattr(ts, "buffer", ()))) / 1e9
    _log(f"{position}train state {state_gb:.2f} GB (replay {replay_gb:.2f} GB), about what each checkpoint "
         f"writes before compression")
    wall = lambda: wall0 + time.perf_counter() - t_start  # noqa: E731

    fns, compile_s, compile_wall = _compile_all({"train_chunk": (trainer.train_chunk, (ts,)),
                                                 "evaluate": (trainer.evaluate, (ts.agent, k_eval))})
    chunk_fn, eval_fn = fns["train_chunk"], fns["evaluate"]
    _log(f"{position}compiled in {compile_wall:.1f} s (train_chunk {compile_s['train_chunk']:.1f} s, evaluate "
         f"{compile_s['evaluate']:.1f} s, in parallel); {trainer.iterations_per_chunk * cfg.num_envs} agent steps "
         f"per chunk")
    writer = _tensorboard_writer(run_dir)

    def evaluate(at: int):
        t0 = time.perf_counter()
        result = jax.device_get(eval_fn(ts.agent, jax.random.fold_in(k_eval, at)))
        return result, time.perf_counter() - t0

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
        while step < cfg.steps:
            t0 = time.perf_counter()
            ts, summary = chunk_fn(ts)
            summary = jax.device_get(summary)
            chunk_s = time.perf_counter() - t0
            (recent_updating if float(summary.get("updates", 1.0)) > 0 else recent).append(chunk_s)
            prev, step = step, int(ts.step)
            row = {"step": step, "time": time.time(), "wall_s": None, "chunk_s": chunk_s,
                   "env_steps_per_s": (step - prev) / chunk_s,
                   "updates_per_s": float(summary.get("updates", 0.0)) / chunk_s,
                   "compile_s": compile_wall if prev == start_step else None, **_summary_row(summary),
                   **dict.fromkeys(Metrics.EVAL)}  # the same keys in every row, None where no eval ran
            if _crossed(prev, step, cfg.eval_every) or step >= cfg.steps:
                last_result, eval_s = evaluate(step)
                last_eval = {**_eval_summary(last_result), "eval_s": eval_s}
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
            if _crossed(prev, step, opts.checkpoint_every) or step >= cfg.steps:
                ckpts.save(step, ts, meta={"wall_s": row["wall_s"], "seed": cfg.seed})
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
    _write_json(run_dir / EVAL_FILE, final)
    return final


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


def _prepare_resume(args, out: pathlib.Path):
    """(cfg, seeds, saved record) of the run in `out`; UsageError if it cannot be resumed as asked."""
    try:
        record = ckpt.read_run_config(out)
    except ckpt.CheckpointError as e:
        raise UsageError(f"--resume: {e}") from None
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
    if args.seeds is not None and tuple(args.seeds) != seeds:
        changed.append(f"seeds: {list(seeds)} -> {list(args.seeds)}")
    if changed:
        raise UsageError(f"--resume continues {out} with its saved config; only --steps may change, but these "
                         f"differ: {'; '.join(changed)}")
    dirs = _seed_dirs(out, seeds)
    any_ckpt = False
    for d in dirs:
        if not (d / ckpt.CHECKPOINT_DIR).is_dir():
            if len(dirs) == 1:
                raise UsageError(f"--resume: no checkpoint in {d / ckpt.CHECKPOINT_DIR} (nothing to resume from)")
            continue
        try:
            with ckpt.Checkpoints(d / ckpt.CHECKPOINT_DIR, create=False) as c:
                if c.latest_step() is None:
                    if len(dirs) == 1:
                        raise UsageError(f"--resume: no complete checkpoint in {c.directory}")
                    continue
                c.read_meta()
                any_ckpt = True
        except ckpt.CheckpointError as e:
            raise UsageError(f"--resume: {e}") from None
    if not any_ckpt:
        raise UsageError(f"--resume: no checkpoint in any seed folder of {out}")
    return cfg, seeds, record


def _run(argv) -> int:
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
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            raise UsageError(f"run folder {out} already exists; pass --resume to continue it, or another --out")
        record = None
    opts = RunOptions(checkpoint_every=args.checkpoint_every or (record or {}).get("checkpoint_every")
                      or cfg.eval_every, keep=args.keep_checkpoints or (record or {}).get("keep_checkpoints") or 3,
                      command=[PROG, *(sys.argv[1:] if argv is None else list(argv))])

    t0 = time.perf_counter()
    try:
        trainer = make_train(cfg)
    except ValueError as e:
        raise UsageError(str(e)) from None
    build_s = time.perf_counter() - t0

    # Everything is validated: files are written from here on, each run folder's only once its
    # state is ready (a resume whose checkpoint turns out unreadable leaves the folder as it was).
    tb = _tb_status()
    dirs = _seed_dirs(out, seeds)
    now = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    preset = args.preset or "paper"

    def updated(rec: dict) -> dict:
        rec["config"]["agent"]["num_train_steps"] = cfg.steps
        rec["checkpoint_every"] = opts.checkpoint_every
        rec["keep_checkpoints"] = opts.keep
        rec.setdefault("resumed", []).append({"command": opts.command, "time": now, "versions": _versions()})
        return rec

    top_written = False

    def write_top():
        nonlocal top_written
        if not top_written:
            out.mkdir(parents=True, exist_ok=True)
            rec = _config_record(cfg, seeds, opts, preset, tb) if record is None else updated(record)
            _write_json(out / ckpt.CONFIG_FILE, rec)
            top_written = True
            _log(f"run folder {out} ({cfg.task}, {cfg.agent.variant}, sensors {','.join(cfg.sensors)}, "
                 f"{cfg.steps} steps, seeds {list(seeds)}); trainer built in {build_s:.1f} s; TensorBoard: {tb}")

    finals = {}
    for i, (seed, run_dir) in enumerate(zip(seeds, dirs)):
        seed_cfg = dataclasses.replace(cfg, seed=seed)
        position = f"[{i + 1}/{len(seeds)}] " if len(seeds) > 1 else ""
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
                _write_json(seed_file, rec)

        try:
            finals[seed] = train_run(trainer, seed_cfg, run_dir, opts, resume=resume_this, position=position,
                                     on_start=on_start)
        except ckpt.CheckpointError as e:
            raise UsageError(f"--resume: {e}") from None
    if len(seeds) > 1:
        returns = [f["return_mean"] for f in finals.values()]
        _write_json(out / EVAL_FILE, {
            "step": max(f["step"] for f in finals.values()), "seeds": list(seeds),
            "return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)),
            "success_rate": float(np.mean([f["success_rate"] for f in finals.values()])),
            "per_seed": {str(s): {k: f[k] for k in ("return_mean", "return_std", "success_rate", "contacts_mean")}
                         for s, f in finals.items()}})
    for seed, f in finals.items():
        _log(f"seed {seed}: final eval at step {f['step']}: return {f['return_mean']:.2f} ± {f['return_std']:.2f}, "
                   f"success {f['success_rate']:.2f}")
    return 0


def _enable_compilation_cache() -> None:
    cache = os.environ.get("JAX_COMPILATION_CACHE_DIR", str(pathlib.Path.home() / ".cache" / "vtjax" / "jax"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit status (0 done, 2 bad input, 130 interrupted)."""
    _enable_compilation_cache()
    try:
        return _run(argv)
    except UsageError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; continue from the newest checkpoint with --resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
