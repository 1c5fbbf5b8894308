"""A seed folder's metrics: one row per chunk in metrics.jsonl (the record), metrics.csv and
TensorBoard event files (tb/, when tensorboardX imports).

    metrics = Metrics(run_dir)
    metrics.truncate(start_step)                       # at every start: rows up to the checkpoint
    writer = tensorboard_writer(run_dir, purge_step=start_step + 1)
    write_row(metrics, writer, {"step": 40, "critic_loss": 0.3, ...})
"""

from __future__ import annotations

import csv
import io
import json
import math
import pathlib
import sys
import time

import numpy as np

from vtjax.runs.files import write_atomic
from vtjax.runs.folders import METRICS_CSV, METRICS_JSONL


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


def tensorboard_writer(run_dir: pathlib.Path, purge_step: int | None = None):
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
        write_atomic(self.jsonl_path, "".join(json.dumps(r) + "\n" for r in kept))
        self.columns = self.columns_of(kept[0]) if kept else None
        if self.columns:
            buf = io.StringIO()
            writer = csv.DictWriter(buf, self.columns, extrasaction="ignore")
            writer.writeheader()
            for r in kept:
                writer.writerow({k: "" if r.get(k) is None else r[k] for k in self.columns})
            write_atomic(self.csv_path, buf.getvalue())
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


def evaluation_record(result: dict) -> dict:
    """One evaluation's record, as eval.json and each protocol of protocol.json hold it: the
    episode count, return mean / std, success rate, mean contact steps and the per-episode
    arrays."""
    return {"episodes": len(np.asarray(result["return"])),
            **{k.removeprefix("eval_"): v for k, v in eval_summary(result).items()},
            "per_episode": {k: np.asarray(v).tolist() for k, v in result.items()}}


def eval_summary(result: dict) -> dict:
    ret = np.asarray(result["return"], np.float64)
    return {"eval_return_mean": float(ret.mean()), "eval_return_std": float(ret.std()),
            "eval_success_rate": float(np.mean(np.asarray(result["success"], np.float64))),
            "eval_contacts_mean": float(np.mean(np.asarray(result["contacts"], np.float64)))}


def summary_row(summary: dict) -> dict:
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


def write_row(metrics: Metrics, writer, row: dict) -> None:
    """Appends `row` to the metrics files and, with a writer, each value but step and time as a
    TensorBoard scalar at the row's step, flushed at once."""
    metrics.append(row)
    if writer is not None:
        for k, v in row.items():
            if k not in ("step", "time") and v is not None:
                writer.add_scalar(k, v, row["step"])
        writer.flush()


__all__ = ["TB_DIR", "Metrics", "eval_summary", "evaluation_record", "summary_row", "tb_status", "tensorboard_writer",
           "write_row"]
