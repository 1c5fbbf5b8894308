"""Shared by test_reliability.py and test_fuzz.py: the CLI module, the stand-in trainer with
fault hooks (tests/standin.py's), and folder snapshots. Loaded by path (not collected: no
test_ prefix)."""

from __future__ import annotations

import csv
import hashlib
import importlib.util
import json
import pathlib
import sys

from standin import FAKE, FAULTS, TASK_SIZES, FakeTrainer, fake_make_multi_seed, fake_make_train  # noqa: F401

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "experiments" / "run.py"


def load_cli():
    """experiments/run.py as a module (the same object for every test file that loads it)."""
    name = "vtjax_run_cli"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def snapshot(folder: pathlib.Path) -> dict:
    """{relative path: sha1} of every file under `folder` (folders as None)."""
    folder = pathlib.Path(folder)
    if not folder.exists():
        return {}
    if folder.is_file():
        return {".": hashlib.sha1(folder.read_bytes()).hexdigest()}
    return {str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest() if p.is_file() else None
            for p in sorted(folder.rglob("*"))}


def rows(folder: pathlib.Path) -> tuple[list[dict], list[dict]]:
    """(metrics.jsonl rows, metrics.csv rows) of a run folder."""
    folder = pathlib.Path(folder)
    jsonl = [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines()]
    with (folder / "metrics.csv").open(newline="") as f:
        csv_rows = list(csv.DictReader(f))
    return jsonl, csv_rows


TIMING = ("time", "wall_s", "chunk_s", "env_steps_per_s", "updates_per_s", "compile_s", "eval_s")


def untimed(row: dict) -> dict:
    """A metrics row without its timing columns (those differ between runs by nature)."""
    return {k: v for k, v in row.items() if k not in TIMING}


FAST = ["--chunk-steps", "20", "--eval-every", "40", "--eval-episodes", "3", "--image-size", "16", "--horizon", "10",
        "--checkpoint-every", "20", "--keep-checkpoints", "3", "--videos", "0"]
