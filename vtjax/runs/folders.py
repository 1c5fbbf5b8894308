"""Run folders: the one layout that `experiments/run.py` writes and every reader uses.

    runs = find_runs("runs")                 # every run folder under a root (or the root itself)
    run = runs[0]; run.task, run.variant, run.sensors, run.train_dr, run.column, run.seed_dirs
    run.evaluation                           # evaluation.json (experiments/evaluate.py) or None
    run.curves()                             # per seed: eval return/contacts over steps

A run folder holds config.json {"config": TrainConfig fields, "seeds": [...]} and, once
`experiments/evaluate.py` ran, evaluation.json. Each seed has its folder `seed_<n>/`
(`seed_dir`), also when there is one seed: metrics.jsonl / metrics.csv (one row per chunk,
eval_return_mean at evaluations), eval.json (the final evaluation), policy.npz, checkpoints/,
protocol.json (the final agent under each protocol, with --protocol-episodes), tb/ and videos/.
Without evaluation.json, the seeds' eval.json and protocol.json give the Table I rows; a run's
Table I column is `vtjax.paper.column_of` of its config.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import pathlib

from vtjax._checks import is_int
from vtjax.config import INT32_MAX
from vtjax.paper import COLUMN_BY_KEY, PROTOCOL_DR, PROTOCOL_LABELS, PROTOCOLS, VTP, column_of

CONFIG_FILE, EVALUATION_FILE, EVAL_FILE = "config.json", "evaluation.json", "eval.json"
METRICS_CSV, METRICS_JSONL = "metrics.csv", "metrics.jsonl"  # one row per chunk
CHECKPOINT_DIR, POLICY_FILE = "checkpoints", "policy.npz"  # checkpoint.Checkpoints and policy.save_policy write them
PROTOCOL_FILE = "protocol.json"  # a seed's final agent under each protocol (run.py --protocol-episodes)
VIDEO_DIR = "videos"  # GIFs and mp4s: run.py's final evaluation, evaluate.py --videos
def record_seeds(data: dict) -> tuple[int, ...]:
    """The seeds of a parsed config.json: its "seeds" list, or the config's seed without one.
    ValueError unless they are distinct non-negative integers (the one rule every reader uses)."""
    seeds = data.get("seeds")
    if seeds is None:
        seed = data["config"].get("seed", 0)
        seeds = [seed]
    if (not isinstance(seeds, list) or not seeds or not all(is_int(s, 0, INT32_MAX) for s in seeds)
            or len(set(seeds)) != len(seeds)):
        raise ValueError(f"\"seeds\" must be a non-empty list of distinct non-negative integers, got {seeds!r}")
    return tuple(seeds)


def best_seed(means: dict) -> int:
    """The best of {seed: mean evaluation return}: the highest mean, ties to the lowest seed
    (the seed Table I's protocols, evaluate.py and a distillation teacher use)."""
    return max(means, key=lambda s: (means[s], -s))


def run_summary(finals: dict) -> dict:
    """A run folder's eval.json: each seed's final evaluation ({seed: its eval.json}) in brief,
    and their mean (the mean and spread of the seeds' mean returns)."""
    returns = [f["return_mean"] for f in finals.values()]
    mean, std = mean_and_std(returns)
    return {"step": max(f["step"] for f in finals.values()), "seeds": list(finals),
            "return_mean": mean, "return_std": std,
            "success_rate": sum(f["success_rate"] for f in finals.values()) / len(finals),
            "per_seed": {str(s): {k: f[k] for k in ("return_mean", "return_std", "success_rate", "contacts_mean")}
                         for s, f in finals.items()}}


def final_return(run_dir: str | pathlib.Path, seed: int) -> float | None:
    """The mean return of a seed's final evaluation (its eval.json), None if missing or unreadable."""
    data = _read_json(seed_dir(run_dir, seed) / EVAL_FILE)
    value = data.get("return_mean") if isinstance(data, dict) else None
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def best_final_seed(run_dir: str | pathlib.Path, seeds) -> int:
    """`best_seed` of the seeds' final evaluations; the first seed where none is readable."""
    means = {s: score for s in seeds if (score := final_return(run_dir, s)) is not None}
    return best_seed(means) if means else seeds[0]


def seed_dir(run_dir: str | pathlib.Path, seed: int) -> pathlib.Path:
    """A seed's folder in a run folder."""
    return pathlib.Path(run_dir) / f"seed_{seed}"


def _read_json(path: pathlib.Path):
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None


def _num(value) -> float | None:
    if value is None or value == "":
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


@dataclasses.dataclass
class Curve:
    """One seed's curves over agent steps (lists of equal length within each pair)."""

    eval_steps: list
    eval_return: list
    eval_return_std: list
    eval_contacts: list
    train_steps: list  # chunks in which some training episode ended
    train_contacts: list  # tactile contact steps per training episode (mean over the chunk's episodes)
    train_return: list
    eval_success: list = dataclasses.field(default_factory=list)  # success rate, where the row has one


@dataclasses.dataclass
class Run:
    path: pathlib.Path
    task: str
    variant: str
    sensors: tuple[str, ...]
    train_dr: str | None
    steps: int | None
    seeds: tuple[int, ...]
    horizon: int | None
    config: dict

    @property
    def column(self) -> str | None:
        return column_of(self.sensors, self.variant, self.train_dr)

    @property
    def distilled(self) -> bool:
        """A student distilled from a teacher (run.py --teacher), not an RL run."""
        return isinstance(self.config.get("distill"), dict)

    @property
    def label(self) -> str:
        c = self.column
        label = COLUMN_BY_KEY[c].label if c else f"{self.variant} ({'+'.join(self.sensors)})"
        return f"{label}, distilled" if self.distilled else label

    @property
    def seed_dirs(self) -> list[pathlib.Path]:
        return [seed_dir(self.path, s) for s in self.seeds]

    @property
    def evaluation(self) -> dict | None:
        """evaluation.json; without one, the same shape built from the seeds' eval.json and
        protocol.json, or None when no seed has a protocol.json (evaluate.py makes the
        evaluation.json)."""
        data = _read_json(self.path / EVALUATION_FILE)
        if isinstance(data, dict):
            return data
        if not any((d / PROTOCOL_FILE).is_file() for d in self.seed_dirs):
            return None
        return self._built_evaluation()

    def _built_evaluation(self) -> dict:
        """All seeds' last evaluations as the Training row; the Same / DR rows from the
        protocol.json of the best seed (highest mean return in its last evaluation) among the
        seeds that have one (run.py --protocol-episodes)."""
        per_seed = {}  # seed -> (last evaluation's returns, its step, protocol.json or None)
        for seed, folder in zip(self.seeds, self.seed_dirs):
            last = _last_evaluation(folder) or {}
            ret = [float(x) for x in last.get("return") or []]
            proto = _read_json(folder / PROTOCOL_FILE)
            per_seed[seed] = (ret, last.get("step"), proto if isinstance(proto, dict) else None)
        with_protocol = [s for s, (_, _, proto) in per_seed.items() if proto is not None]
        best = best_seed({s: mean_and_std(per_seed[s][0])[0] if per_seed[s][0] else -math.inf
                          for s in with_protocol})
        proto = per_seed[best][2]
        seed, step = proto.get("seed", best), proto.get("step")
        protocols = {}
        for p in PROTOCOLS:
            v = proto.get(p)
            if isinstance(v, dict) and _num(v.get("return_mean")) is not None:
                protocols[p] = {"label": PROTOCOL_LABELS[p], "dr": PROTOCOL_DR[p], "seed": seed, "step": step,
                                "return_std": 0.0, **v}
        seeds = {}
        for s, (ret, st, _) in per_seed.items():
            if ret:
                mean, std = mean_and_std(ret)
                seeds[str(s)] = {"step": st, "episodes": len(ret), "return_mean": mean, "return_std": std}
        every = [x for ret, _, _ in per_seed.values() for x in ret]
        training = None
        if every:
            mean, std = mean_and_std(every)
            training = {"seeds": [s for s, (ret, _, _) in per_seed.items() if ret], "episodes": len(every),
                        "episodes_per_seed": len(per_seed[best][0]), "return_mean": mean,
                        "return_std": std, "success_rate": None}
        return {"source": PROTOCOL_FILE, "task": self.task, "agent": self.variant, "training": training,
                "seeds": seeds, "best_seed": seed, "best_step": step, "protocols": protocols,
                "protocol_seeds": sorted(with_protocol)}

    def curves(self) -> list[Curve]:
        """One Curve per seed that has metrics."""
        return [c for c in (self._curve(d) for d in self.seed_dirs) if c is not None]

    def _curve(self, folder: pathlib.Path) -> Curve | None:
        rows = _metrics_rows(folder)
        if not rows:
            return None
        c = Curve([], [], [], [], [], [], [])
        for r in rows:
            step = _num(r.get("step"))
            if step is None:
                continue
            ret = _num(r.get("eval_return_mean"))
            if ret is not None:
                c.eval_steps.append(step)
                c.eval_return.append(ret)
                c.eval_return_std.append(_num(r.get("eval_return_std")) or 0.0)
                c.eval_contacts.append(_num(r.get("eval_contacts_mean")))
                c.eval_success.append(_num(r.get("eval_success_rate")))
            episodes = _num(r.get("train_episodes"))
            contacts = _num(r.get("train_episode_contacts"))
            if episodes and contacts is not None:
                c.train_steps.append(step)
                c.train_contacts.append(contacts)
                c.train_return.append(_num(r.get("train_episode_return")))
        return c

    def final_evaluations(self) -> list[dict]:
        """Per seed, the last evaluation as {"step", "return": [...], "success": [...], "contacts": [...]}."""
        return [e for e in (_last_evaluation(d) for d in self.seed_dirs) if e is not None]


def _last_evaluation(folder: pathlib.Path) -> dict | None:
    """A seed folder's last evaluation as {"step", "return": [...], ...}, from its eval.json."""
    data = _read_json(folder / EVAL_FILE)
    if isinstance(data, dict) and isinstance(data.get("per_episode"), dict):
        return {"step": data.get("step"), **data["per_episode"]}
    return None


def mean_and_std(values) -> tuple[float, float]:
    """Mean and population standard deviation (numpy's default) of a non-empty sequence."""
    mean = sum(values) / len(values)
    return mean, math.sqrt(sum((x - mean) ** 2 for x in values) / len(values))


def _metrics_rows(folder: pathlib.Path) -> list[dict]:
    jsonl = folder / METRICS_JSONL
    if jsonl.is_file():
        rows = []
        for line in jsonl.read_text().splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(row, dict):
                rows.append(row)
        return rows
    path = folder / METRICS_CSV
    if path.is_file():
        with path.open(newline="") as f:
            return list(csv.DictReader(f))
    return []


def read_run(path: str | pathlib.Path) -> Run | None:
    """The run in `path`, or None if its config.json is not a run's."""
    path = pathlib.Path(path)
    data = _read_json(path / CONFIG_FILE)
    if not isinstance(data, dict) or not isinstance(data.get("config"), dict):
        return None
    cfg = data["config"]
    agent = cfg.get("agent") if isinstance(cfg.get("agent"), dict) else {}
    try:
        seeds = record_seeds(data)
    except ValueError:
        return None
    return Run(path=path, task=cfg.get("task", "tactile_reach"), variant=agent.get("variant", "mp_drqv2"),
               sensors=tuple(cfg.get("sensors") or VTP), train_dr=agent.get("train_dr"),
               steps=agent.get("num_train_steps"), seeds=seeds, horizon=cfg.get("horizon"), config=data)


def find_runs(root: str | pathlib.Path) -> list[Run]:
    """Every run folder at or under `root`, sorted by path; a run's own subfolders (seed_<n>,
    checkpoints) are not searched."""
    root = pathlib.Path(root)
    found = []

    def walk(folder: pathlib.Path):
        run = read_run(folder)
        if run is not None:
            found.append(run)
            return
        try:
            children = sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))
        except OSError:
            return
        for child in children:
            walk(child)

    if root.is_dir():
        walk(root)
    return found
