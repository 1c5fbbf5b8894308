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
Without evaluation.json, the seeds' eval.json and protocol.json give the Table I rows.

Table I columns (the paper's, left to right) are named by (sensors, agent variant, train DR);
`column_of` maps a run to its column key, or None for a combination the table has no column for.
`PAPER` holds the paper's Table I numbers by (task, row, column key).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import pathlib

CONFIG_FILE, EVALUATION_FILE, EVAL_FILE = "config.json", "evaluation.json", "eval.json"
METRICS_CSV, METRICS_JSONL = "metrics.csv", "metrics.jsonl"  # one row per chunk
CHECKPOINT_DIR, POLICY_FILE = "checkpoints", "policy.npz"  # vtjax.checkpoint writes both
PROTOCOL_FILE = "protocol.json"  # a seed's final agent under each protocol (run.py --protocol-episodes)
VIDEO_DIR = "videos"  # GIFs and mp4s: run.py's final evaluation, evaluate.py --videos
VTP = ("camera", "tactile", "proprio")
VP = ("camera", "proprio")
TP = ("tactile", "proprio")


@dataclasses.dataclass(frozen=True)
class Column:
    key: str
    label: str  # short, for plots
    group: str  # the paper's sensor group heading
    title: str  # the paper's column heading
    sensors: tuple[str, ...]
    variant: str  # agent variant of vtjax.config.VARIANTS (mp_drqv2 for the DR columns)
    train_dr: str | None


# The paper's Table I columns, in its order.
COLUMNS: tuple[Column, ...] = (
    Column("vp_mp", "Vis-Prop MP", "Visual-Proprio", "MP DrQv2", VP, "mp_drqv2", None),
    Column("vp_mp_dr_dyn", "Vis-Prop MP DR Dyn", "Visual-Proprio", "MP DrQv2 DR Dyn", VP, "mp_drqv2", "dynamics"),
    Column("vp_mp_dr_vis", "Vis-Prop MP DR Vis", "Visual-Proprio", "MP DrQv2 DR Vis", VP, "mp_drqv2", "visual"),
    Column("vtp_mp", "VTP MP", "Visual-Tactile-Proprio", "MP DrQv2", VTP, "mp_drqv2", None),
    Column("vtp_mp_dr_dyn", "VTP MP DR Dyn", "Visual-Tactile-Proprio", "MP DrQv2 DR Dyn", VTP, "mp_drqv2", "dynamics"),
    Column("vtp_mp_dr_vis", "VTP MP DR Vis", "Visual-Tactile-Proprio", "MP DrQv2 DR Vis", VTP, "mp_drqv2", "visual"),
    Column("vtp_sp", "VTP SP", "Visual-Tactile-Proprio", "SP DrQv2", VTP, "sp_drqv2", None),
    Column("vtp_tac_gate", "VTP Tac Gate", "Visual-Tactile-Proprio", "MP DrQv2 Tac Gate", VTP, "mp_drqv2_tac_gate",
           None),
    Column("vtp_no_tac_aug", "VTP w/o Tac Aug", "Visual-Tactile-Proprio", "MP DrQv2 w/o Tac Aug", VTP,
           "mp_drqv2_no_tac_aug", None),
    Column("vtp_cam_drop", "VTP Cam Drop", "Visual-Tactile-Proprio", "MP DrQv2 Cam Drop", VTP, "mp_drqv2_cam_drop",
           None),
    Column("vtp_drtd3", "VTP DrTD3", "Visual-Tactile-Proprio", "DrTD3", VTP, "drtd3", None),
    Column("tp_mp", "Tac-Prop MP", "Tactile-Proprio", "MP DrQv2", TP, "mp_drqv2", None),
)
COLUMN_BY_KEY = {c.key: c for c in COLUMNS}

# The paper's Table I (seed/visuotactile-rl.txt): mean ± std of the evaluation return, columns
# in COLUMNS order, "-" where the paper reports none. "training": 5 seeds x 5 episodes after
# 500,000 steps; the others: the best seed x 10 episodes.
_PAPER_TEXT = {
    "tactile_reach": {
        "training": "107±9 | - | 59±14 | 160±79 | - | 53±11 | 109±4 | 236±126 | 109±3 | 67±10 | 115±45 | 74±45",
        "same": "110±19 | - | 57±25 | 361±8 | - | 75±13 | 119±62 | 351±20 | 162±103 | 100±34 | - | 87±99",
        "dr_visual": "45±37 | - | 53±23 | 58±75 | - | 52±22 | 44±37 | 91±134 | 43±33 | 102±79 | - | -",
    },
    "door": {
        "training": "340±51 | 339±26 | 152±80 | 369±3 | 268±127 | 123±45 | 272±152 | 277±127 | 227±155 | 245±157 | "
                    "27±24 | 210±140",
        "same": "370±7 | 328±106 | 54±45 | 372±1 | 358±3 | 26±11 | 372±1 | 369±4 | 260±139 | 366±14 | - | 369±1",
        "dr_dynamics": "279±126 | 240±131 | 37±50 | 350±21 | 317±97 | 25±15 | 309±116 | 218±159 | 277±110 | "
                       "292±131 | - | 273±151",
        "dr_visual": "88±141 | 78±143 | 111±142 | 82±148 | 16±39 | 168±150 | 48±104 | 110±20 | 108±29 | 363±24 | - | "
                     "366±2",
    },
    "tactile_lift": {
        "training": "146±38 | - | - | 167±72 | 190±46 | 49±9 | - | 194±70 | 167±54 | 68±35 | 40±10 | 44±10",
        "same": "328±54 | - | - | 315±103 | 251±125 | 36±15 | - | 305±92 | 235±131 | 136±154 | - | 51±47",
        "dr_dynamics": "235±119 | - | - | 242±124 | 257±103 | 40±13 | - | 246±89 | 242±124 | 98±96 | - | 74±107",
        "dr_visual": "51±67 | - | - | 47±84 | 68±111 | 61±30 | - | 40±31 | 51±108 | 86±110 | - | 57±106",
    },
}


def _parse_paper() -> dict:
    out = {}
    for task, rows in _PAPER_TEXT.items():
        for row, text in rows.items():
            cells = [c.strip() for c in text.split("|")]
            assert len(cells) == len(COLUMNS), (task, row, len(cells))
            for col, cell in zip(COLUMNS, cells):
                if cell != "-":
                    mean, std = cell.split("±")
                    out[task, row, col.key] = (float(mean), float(std))
    return out


PAPER = _parse_paper()  # {(task, row, column key): (mean, std)}
# Variants that are mp_drqv2 trained under a DR (run.py --agent mp_drqv2_dr_dynamics == --dr dynamics).
_DR_VARIANTS = {"mp_drqv2_dr_dynamics": "dynamics", "mp_drqv2_dr_visual": "visual"}

# Evaluation rows: "training" is all seeds x 5 episodes in the training env; the others the
# best seed x 10 episodes (SPEC section 5).
PROTOCOLS = ("same", "dr_dynamics", "dr_visual")
PROTOCOL_DR = {"same": None, "dr_dynamics": "dynamics", "dr_visual": "visual"}
PROTOCOL_LABELS = {"training": "Training (all seeds)", "same": "Same", "dr_dynamics": "DR Dynamics",
                   "dr_visual": "DR Visual"}
TASK_LABELS = {"tactile_reach": "TactileReach", "door": "Door", "tactile_lift": "TactileLift"}


def column_of(sensors, variant: str, train_dr) -> str | None:
    """The Table I column key of a run, or None."""
    sensors = tuple(s for s in ("camera", "tactile", "proprio", "object") if s in tuple(sensors))
    if variant in _DR_VARIANTS:
        if train_dr not in (None, _DR_VARIANTS[variant]):
            return None
        variant, train_dr = "mp_drqv2", _DR_VARIANTS[variant]
    for c in COLUMNS:
        if (c.sensors, c.variant, c.train_dr) == (sensors, variant, train_dr):
            return c.key
    return None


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
        best = max(with_protocol,
                   key=lambda s: mean_and_std(per_seed[s][0])[0] if per_seed[s][0] else -math.inf)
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
    seeds = tuple(int(s) for s in data.get("seeds") or [cfg.get("seed", 0)])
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
