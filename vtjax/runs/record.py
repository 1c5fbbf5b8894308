"""A run folder's record, config.json: what a new run writes there (config, seeds, options,
versions, git commit, host, command) and what a resume checks against it, before anything is
built; and what each seed folder holds already (its checkpoints, whether it finished).

    check_new_folder(out)                              # RunFolderExists if it holds files
    record = new_record(cfg, seeds, opts, preset, tb_status())
    record = read_resume_record(out)                   # a resume: RunError if unusable
    seeds = check_resume(out, record, cfg)
    rec = read_record(run_dir)                         # config and seeds, for any reader
"""

from __future__ import annotations

import dataclasses
import datetime
import importlib.metadata
import json
import os
import pathlib
import platform
import subprocess
from typing import NamedTuple

import jax

from vtjax._checks import is_int
from vtjax.config import INT32_MAX, TrainConfig, from_dict, to_dict, validate
from vtjax.runs.checkpoint import CheckpointError, Checkpoints, read_run_config
from vtjax.runs.errors import RunError
from vtjax.runs.folders import CHECKPOINT_DIR, CONFIG_FILE, EVAL_FILE, record_seeds, seed_dir
from vtjax.train import MULTI_SEED_LAYOUTS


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
    if not (run_dir / CHECKPOINT_DIR).is_dir():
        return []
    with Checkpoints(run_dir / CHECKPOINT_DIR, create=False) as c:
        return c.steps()


def finished(run_dir: pathlib.Path, steps: int) -> dict | None:
    """The final evaluation of a seed that already reached `steps` (its eval.json at its newest
    checkpoint), else None."""
    try:
        final = json.loads((run_dir / EVAL_FILE).read_text())
        with Checkpoints(run_dir / CHECKPOINT_DIR, create=False) as c:
            latest = c.latest_step()
    except (OSError, json.JSONDecodeError, CheckpointError):
        return None
    ok = isinstance(final, dict) and latest is not None and final.get("step") == latest and latest >= steps
    return final if ok else None


PACKAGES = ("vtjax", "jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "mujoco", "mujoco-mjx", "numpy", "tqdm",
            "tensorboardX")
RESUMABLE = ("num_train_steps",)  # config fields a resume may change
SOURCE = pathlib.Path(__file__).resolve().parents[2]  # the checkout vtjax runs from, for its git commit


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


def now() -> str:
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


def options_record(opts: RunOptions) -> dict:
    return {"checkpoint_every": opts.checkpoint_every, "keep_checkpoints": opts.keep, "videos": opts.videos,
            "seed_layout": opts.seed_layout, "protocol_episodes": opts.protocol_episodes}


def new_record(cfg: TrainConfig, seeds, opts: RunOptions, preset: str | None, tb: str) -> dict:
    """A new run's config.json: the config, seeds, options, versions, git commit, host, command."""
    return {"config": to_dict(cfg), "seeds": list(seeds), "preset": preset, **options_record(opts),
            "tensorboard": tb, "versions": versions(), "git": git_state(),
            "host": {"platform": platform.platform(), "cpus": os.cpu_count(),
                     "devices": [str(d) for d in jax.devices()]},
            "command": opts.command, "created": now(), "resumed": []}


class RunFolderExists(RunError):
    """The folder a new run was to write holds files already: each caller names its own way out
    (run.py: --resume or another --out)."""


def check_new_folder(out: pathlib.Path) -> None:
    """RunError unless `out` can become a new run folder (absent or an empty folder, under a
    writable folder); RunFolderExists if it holds files."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise RunFolderExists(f"run folder {out} already exists and is not empty")
    parent = out.absolute()
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise RunError(f"run folder {out}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise RunError(f"run folder {out}: cannot create folders in {parent} (permission denied)")


class RunRecord(NamedTuple):
    """A run folder's config.json, read and checked once (`read_record`)."""

    path: pathlib.Path  # the run folder
    data: dict  # the parsed config.json
    config: TrainConfig  # its "config", validated
    seeds: tuple[int, ...]  # its seeds (`folders.record_seeds`)

    def seed_config(self, seed: int) -> TrainConfig:
        """The config of one of the run's seeds; CheckpointError for a seed the run does not have."""
        if seed not in self.seeds:
            raise CheckpointError(f"{self.path} has no seed {seed}; its seeds: {list(self.seeds)}")
        return dataclasses.replace(self.config, seed=seed)


def read_record(run_dir: str | pathlib.Path) -> RunRecord:
    """The record of the run in `run_dir`: the one reader of config.json behind resume,
    `vtjax.runs.policy.load_agent` / `load_teacher` and experiments/evaluate.py. CheckpointError,
    naming the file, when the folder or its config.json is missing or unreadable, its config
    does not validate, or its seeds break `folders.record_seeds`' rule."""
    run_dir = pathlib.Path(run_dir)
    data = read_run_config(run_dir)
    try:
        cfg = from_dict(data["config"])
        validate(cfg)
        seeds = record_seeds(data)
    except (ValueError, TypeError) as e:
        raise CheckpointError(f"{run_dir / CONFIG_FILE}: {e}") from None
    return RunRecord(path=run_dir, data=data, config=cfg, seeds=seeds)


def read_resume_record(out: pathlib.Path) -> dict:
    """The config.json record of the run in `out`, its fields and config checked; RunError if unusable."""
    try:
        record = read_record(out).data
    except CheckpointError as e:
        raise RunError(f"cannot resume: {e}") from None
    where = f"cannot resume: {out / CONFIG_FILE}"
    for key, low, what in (("checkpoint_every", 0, "non-negative"), ("keep_checkpoints", 1, "positive"),
                           ("videos", 0, "non-negative"), ("protocol_episodes", 0, "non-negative")):
        value = record.get(key)
        if value is not None and not is_int(value, low, INT32_MAX):
            raise RunError(f"{where}: \"{key}\" must be a {what} integer, got {value!r}")
    layout = record.get("seed_layout")
    if layout is not None and layout not in MULTI_SEED_LAYOUTS:
        raise RunError(f"{where}: \"seed_layout\" must be one of {', '.join(MULTI_SEED_LAYOUTS)}, got {layout!r}")
    if not isinstance(record.get("resumed", []), list):
        raise RunError(f"{where}: \"resumed\" must be a list, got {record['resumed']!r}")
    return record


def _saved_config(out: pathlib.Path, record: dict) -> TrainConfig:
    try:
        return from_dict(record["config"])
    except (ValueError, TypeError) as e:
        raise RunError(f"cannot resume: {out / CONFIG_FILE}: {e}") from None


def check_resume(out: pathlib.Path, record: dict, cfg: TrainConfig, seeds=None) -> tuple[int, ...]:
    """The seeds of the run in `out` (its `record`), after checking that `cfg` (and `seeds`, if
    given) continue it: only agent.num_train_steps may differ from the saved config, and some
    seed folder must hold a complete checkpoint of its own seed. RunError otherwise. Reads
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
        raise RunError(f"cannot resume: {out / CONFIG_FILE} is inconsistent: its config's seed is "
                         f"{saved_cfg.seed}, its seeds {list(saved_seeds)} (the config's seed is the first)")
    if seeds is not None and tuple(seeds) != saved_seeds:
        changed.append(f"seeds: {list(saved_seeds)} -> {list(seeds)}")
    if changed:
        raise RunError(f"a resume continues {out} with its saved config; only agent.num_train_steps (the steps) "
                         f"may change, but these differ: {'; '.join(changed)}")
    dirs = [seed_dir(out, s) for s in saved_seeds]
    fresh = (f"the run stopped before its first checkpoint, so there is nothing to resume: start it again with "
             f"another folder (or delete {out})")
    any_ckpt = False
    for seed, d in zip(saved_seeds, dirs):
        if not (d / CHECKPOINT_DIR).is_dir():
            if len(dirs) == 1:
                raise RunError(f"cannot resume: no checkpoint in {d / CHECKPOINT_DIR}; {fresh}")
            continue
        try:
            with Checkpoints(d / CHECKPOINT_DIR, create=False) as c:
                if c.latest_step() is None:
                    if len(dirs) == 1:
                        raise RunError(f"cannot resume: no complete checkpoint in {c.directory}; {fresh}")
                    continue
                meta = c.check()
                if meta.get("seed", seed) != seed:
                    raise RunError(f"cannot resume: the checkpoint in {c.directory} is of seed {meta.get('seed')!r}, "
                                     f"the folder's seed is {seed}")
                any_ckpt = True
        except CheckpointError as e:
            raise RunError(f"cannot resume: {e}") from None
    if not any_ckpt:
        raise RunError(f"cannot resume: no checkpoint in any seed folder of {out}; {fresh}")
    return saved_seeds


__all__ = ["PACKAGES", "RESUMABLE", "RunFolderExists", "RunOptions", "RunRecord", "check_new_folder", "check_resume",
           "checkpoint_steps", "finished", "git_state", "new_record", "now", "options_record", "read_record",
           "read_resume_record", "versions"]
