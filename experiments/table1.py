"""Table I of the paper from finished runs, beside the paper's own numbers (SPEC section 5).

    python experiments/table1.py runs/                       # collect: runs/table1.md, .csv, _long.csv
    python experiments/table1.py runs/ --tasks tactile_reach --columns vtp_mp,vtp_tac_gate \\
        --run --seeds 5 --steps 500000                        # train and evaluate the missing cells first
    python experiments/table1.py runs/ --run --dry-run -- --num-envs 16   # print the commands only

Every run folder under ROOT (experiments/run.py's) is placed by its config.json: task, sensors,
agent variant and training DR pick its column (the paper's twelve, `--columns` lists their keys). Rows, per task: "Training" (all
seeds x 5 episodes, mean ± std over every episode) and the best seed x 10 episodes in Same,
DR Dynamics and DR Visual, all from the run's evaluation.json (experiments/evaluate.py).
Each row has a "vtjax" line and a "paper" line. A cell without a run or an evaluation is
"—", with a note that says why. A run without evaluation.json whose seeds wrote protocol.json
(run.py --protocol-episodes) fills the Training row from each seed's final eval.json and the
Same / DR rows from the protocol.json of its best seed, and says so. When several runs fit one
cell, the one with the most training steps (then seeds, then the newest) is used.

Distilled students (run.py --teacher) are not the paper's RL: Table I skips them, and
--students tables them alone, in the same layout (default output ROOT/table1_students).

--run launches, for each requested cell without a run, `run.py --task T --agent V --sensors S
[--dr D] --out ROOT/T/<column>` (with --steps, --seeds and the arguments after `--`), and then
`evaluate.py --protocol all` for each requested cell whose run has no evaluation.json yet.

Exit status: 0 done, 1 a launched run or evaluation failed, 2 bad input.
"""

from __future__ import annotations

import argparse
import csv
import io
import pathlib
import shlex
import subprocess
import sys

from vtjax.cli import Parser, UsageError, count, script_main
from vtjax.config import TASKS
from vtjax.paper import COLUMN_BY_KEY, COLUMNS, PAPER, PROTOCOL_LABELS, TASK_LABELS
from vtjax.runs.files import write_atomic
from vtjax.runs.folders import CHECKPOINT_DIR, EVAL_FILE, EVALUATION_FILE, POLICY_FILE, PROTOCOL_FILE, Run, find_runs

HERE = pathlib.Path(__file__).resolve().parent

PROG = "table1.py"
ROWS = ("training", "same", "dr_dynamics", "dr_visual")
DASH = "—"

def _choices(valid, what):
    def parse(text: str) -> tuple[str, ...]:
        names = tuple(s.strip() for s in text.split(",") if s.strip())
        bad = [n for n in names if n not in valid]
        if bad or not names:
            raise argparse.ArgumentTypeError(f"unknown {what} {bad or [text]}; valid: {', '.join(valid)}")
        return tuple(v for v in valid if v in names)
    return parse


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("root", type=pathlib.Path, metavar="ROOT", help="folder holding run folders (searched recursively)")
    p.add_argument("--out", type=pathlib.Path,
                   help="output prefix: writes PREFIX.md, PREFIX.csv (the table) and PREFIX_long.csv (one numeric row "
                        "per cell) (default: ROOT/table1)")
    p.add_argument("--tasks", type=_choices(TASKS, "task"), default=TASKS,
                   help=f"comma list of tasks for the table and --run (default: {','.join(TASKS)})")
    p.add_argument("--columns", type=_choices(tuple(COLUMN_BY_KEY), "column"), default=tuple(COLUMN_BY_KEY),
                   help="comma list of Table I columns for the table and --run: "
                        + ", ".join(f"{c.key} ({c.label})" for c in COLUMNS) + " (default: all)")
    p.add_argument("--students", action="store_true",
                   help="table the distilled students (run.py --teacher) instead of the RL runs (default: RL runs)")
    p.add_argument("--run", action="store_true",
                   help="train the requested cells that have no run, and evaluate those without evaluation.json "
                        "(default: collect only)")
    p.add_argument("--dry-run", action="store_true", help="with --run: print the commands, run nothing (default: off)")
    p.add_argument("--steps", type=count(1), help="with --run: run.py --steps (default: run.py's, 500000)")
    p.add_argument("--seeds", default="5", help="with --run: run.py --seeds (default: 5, the paper's)")
    p.add_argument("--episodes", type=count(1), default=5,
                   help="with --run: evaluate.py --episodes, per seed (default: 5)")
    p.add_argument("--best-episodes", type=count(1), default=10,
                   help="with --run: evaluate.py --best-episodes (default: 10)")
    p.add_argument("--videos", type=int, default=0, help="with --run: evaluate.py --videos (default: 0)")
    p.epilog = "Arguments after `--` go to run.py with --run, e.g. -- --num-envs 16 --image-size 84."
    return p


# ---------------------------------------------------------------------- collection

def _fmt(mean: float, std: float) -> str:
    size = max(abs(mean), abs(std))
    digits = 0 if size >= 10 else 1 if size >= 1 else 2
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def _evaluable(run: Run) -> bool:
    """Whether evaluate.py has an agent to load: some seed's checkpoints or policy."""
    return any((d / CHECKPOINT_DIR).is_dir() or (d / POLICY_FILE).is_file() for d in run.seed_dirs)


def _run_rank(run: Run):
    try:
        created = (run.path / "config.json").stat().st_mtime
    except OSError:
        created = 0.0
    return (run.steps or 0, len(run.seeds), created, str(run.path))


def _protocol_source(run: Run, evaluation: dict) -> str:
    """Which seed's protocol.json gave the Same / DR rows, and why that one."""
    best, with_protocol = evaluation.get("best_seed"), evaluation.get("protocol_seeds") or []
    if len(run.seeds) == 1:
        return f"its {PROTOCOL_FILE} (one seed, no best-seed choice)"
    without = ", ".join(str(s) for s in run.seeds if s not in with_protocol)
    if len(with_protocol) == 1:
        return f"the {PROTOCOL_FILE} of seed {best}, the only seed with one ({without} without one, so no best-seed choice)"
    among = (f" among the seeds with a {PROTOCOL_FILE}: {', '.join(map(str, with_protocol))}; {without} without one"
             if without else "")
    return f"the {PROTOCOL_FILE} of the best seed ({best}, highest last evaluation{among})"


def collect(root: pathlib.Path, tasks, columns, students: bool = False) -> tuple[dict, list[str], dict]:
    """({(task, row, column): cell dict}, notes, {(task, column): chosen Run}) of the RL runs, or
    of the distilled students with `students`."""
    chosen: dict = {}
    notes: list[str] = []
    others: dict = {}
    for run in find_runs(root):
        if run.task not in TASKS:
            notes.append(f"{run.path}: unknown task {run.task!r}; skipped")
            continue
        if run.task not in tasks:
            continue
        if run.distilled != students:
            if run.distilled:
                notes.append(f"{run.path}: a student distilled from a teacher, not RL; tabled by --students")
            continue
        col = run.column
        if col is None:
            notes.append(f"{run.path}: {run.variant} on {'+'.join(run.sensors)} with train DR {run.train_dr} is no "
                         "Table I column; skipped")
            continue
        if col not in columns:
            continue
        key = (run.task, col)
        if key in chosen:
            a, b = sorted([chosen[key], run], key=_run_rank)
            chosen[key] = b
            others.setdefault(key, []).append(a)
        else:
            chosen[key] = run
    for key, runs in sorted(others.items()):
        notes.append(f"{TASK_LABELS[key[0]]} / {COLUMN_BY_KEY[key[1]].label}: used {chosen[key].path}; also found "
                     + ", ".join(str(r.path) for r in runs))

    cells: dict = {}
    for (task, col), run in sorted(chosen.items()):
        where = f"{TASK_LABELS[task]} / {COLUMN_BY_KEY[col].label}"
        evaluation = run.evaluation
        if evaluation is not None and (isinstance(evaluation.get("training"), dict) or evaluation.get("protocols")):
            t = evaluation.get("training")
            steps = sorted({s.get("step") for s in (evaluation.get("seeds") or {}).values() if isinstance(s, dict)},
                           key=str)
            n_seeds = len(t.get("seeds", [])) if isinstance(t, dict) else 0
            if isinstance(t, dict):
                cells[task, "training", col] = {
                    "mean": t["return_mean"], "std": t["return_std"], "episodes": t.get("episodes"), "seeds": n_seeds,
                    "steps": "/".join(map(str, steps)), "success_rate": t.get("success_rate"), "run": str(run.path)}
            for p, v in (evaluation.get("protocols") or {}).items():
                if p in ROWS and isinstance(v, dict):
                    cells[task, p, col] = {"mean": v["return_mean"], "std": v["return_std"],
                                           "episodes": v.get("episodes"), "seeds": 1, "steps": str(v.get("step")),
                                           "success_rate": v.get("success_rate"), "run": str(run.path),
                                           "best_seed": v.get("seed")}
            if evaluation.get("source") == PROTOCOL_FILE:
                notes.append(f"{where}: {run.path}, {n_seeds} seed{'s' if n_seeds != 1 else ''}, last evaluations at steps "
                             + ", ".join(f"{v.get('step')} (seed {s})" for s, v in (evaluation.get("seeds") or {}).items()
                                         if isinstance(v, dict))
                             + f": Training row from each seed's {EVAL_FILE}, Same/DR rows from "
                             + _protocol_source(run, evaluation))
            else:
                notes.append(f"{where}: {run.path}, {n_seeds} seed(s) at step {'/'.join(map(str, steps))} "
                             f"(paper: 5 seeds at 500000), best seed {evaluation.get('best_seed')}")
            if run.distilled:
                teacher = run.config["distill"].get("teacher") or {}
                notes.append(f"{where}: distilled from {teacher.get('run')} (seed {teacher.get('seed')}, step "
                             f"{teacher.get('step')}); the paper line is its pixel RL")
            missing = [PROTOCOL_LABELS[p] for p in ROWS[1:] if p not in (evaluation.get("protocols") or {})]
            if missing:
                notes.append(f"{where}: not evaluated under {', '.join(missing)}: python experiments/evaluate.py "
                             f"{run.path} --protocol all")
        else:
            notes.append(f"{where}: {run.path} not evaluated yet: python experiments/evaluate.py {run.path}")
    return cells, notes, chosen


# ---------------------------------------------------------------------- output

def table_rows(cells: dict, tasks, columns) -> list[list[str]]:
    """The table as rows of strings: task, evaluation, source, then one cell per column."""
    header = ["task", "evaluation", "source", *(COLUMN_BY_KEY[c].label for c in columns)]
    rows = [header]
    for task in tasks:
        first = True
        for row in ROWS:
            ours = [cells.get((task, row, c)) for c in columns]
            paper = [PAPER.get((task, row, c)) for c in columns]
            if not any(ours) and not any(paper):
                continue
            label = PROTOCOL_LABELS[row] if row != "training" else "Training (all seeds x 5 ep.)"
            rows.append([TASK_LABELS[task] if first else "", label, "vtjax",
                         *(_fmt(o["mean"], o["std"]) if o else DASH for o in ours)])
            rows.append(["", "", "paper", *(_fmt(*p) if p else DASH for p in paper)])
            first = False
    return rows


STUDENTS_NOTE = ("These are students distilled from state teachers (run.py --teacher: DAgger, behaviour "
                 "cloning), not the paper's reinforcement learning; the paper rows are its pixel RL, for scale.")


def markdown(rows: list[list[str]], notes: list[str], missing: list[str], students: bool = False) -> str:
    title = "Distilled students in Table I's layout" if students else "Table I"
    lines = [f"# {title}: evaluation return, mean ± std", "", *([STUDENTS_NOTE, ""] if students else []),
             "vtjax rows come from each run's evaluation.json (experiments/evaluate.py), else from its seeds' "
             "eval.json and protocol.json (the notes say which); paper rows are the "
             "paper's Table I. Training: all seeds x 5 episodes (mean ± std over every episode) after the run's "
             "steps (the paper's: 5 seeds, 500,000 steps); Same / DR Dynamics / DR Visual: the best seed x 10 "
             f"episodes, Same without randomisation. {DASH}: no run or no evaluation (vtjax), not reported (paper).",
             ""]
    lines.append("| " + " | ".join(rows[0]) + " |")
    lines.append("|" + "|".join(["---"] * 3 + ["---:"] * (len(rows[0]) - 3)) + "|")
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    lines += ["", "## Notes", ""]
    lines += [f"- {n}" for n in notes] or ["- none"]
    if missing:
        lines += ["", f"## Missing cells ({DASH})", ""]
        lines += [f"- {m}" for m in missing]
    return "\n".join(lines) + "\n"


def long_rows(cells: dict, tasks, columns) -> list[dict]:
    out = []
    for task in tasks:
        for row in ROWS:
            for c in columns:
                o, p = cells.get((task, row, c)), PAPER.get((task, row, c))
                if o is None and p is None:
                    continue
                out.append({"task": task, "evaluation": row, "column": c, "label": COLUMN_BY_KEY[c].label,
                            "mean": "" if o is None else o["mean"], "std": "" if o is None else o["std"],
                            "episodes": "" if o is None else o["episodes"], "seeds": "" if o is None else o["seeds"],
                            "steps": "" if o is None else o["steps"],
                            "success_rate": "" if o is None or o["success_rate"] is None else o["success_rate"],
                            "paper_mean": "" if p is None else p[0], "paper_std": "" if p is None else p[1],
                            "run": "" if o is None else o["run"]})
    return out


def _csv_text(rows, fieldnames=None) -> str:
    buf = io.StringIO()
    if fieldnames is None:
        csv.writer(buf).writerows(rows)
    else:
        w = csv.DictWriter(buf, fieldnames)
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


def missing_cells(cells: dict, chosen: dict, tasks, columns, students: bool = False) -> list[str]:
    """A note per cell of the table that has no vtjax number, saying why."""
    out = []
    for task in tasks:
        for c in columns:
            label = f"{TASK_LABELS[task]} / {COLUMN_BY_KEY[c].label}"
            if (task, c) not in chosen:
                command = _run_command(task, c, None, None, [])
                if students:
                    command += ["--teacher", f"experiments/results/{task}/state"]
                out.append(f"{label}: no run; train it with `{shlex.join(command)}`"
                           + ("" if students else " or table1.py --run"))
            elif (task, "training", c) not in cells:
                out.append(f"{label}: run {chosen[task, c].path} has no evaluation")
            else:
                rows = [PROTOCOL_LABELS[r] for r in ROWS[1:] if (task, r, c) not in cells and (task, r, c) in PAPER]
                if rows:
                    out.append(f"{label}: no {', '.join(rows)} evaluation of {chosen[task, c].path}")
    return out


# ---------------------------------------------------------------------- launching runs

def _run_command(task: str, column: str, steps, seeds, extra, out: pathlib.Path | None = None) -> list[str]:
    col = COLUMN_BY_KEY[column]
    cmd = ["python", "experiments/run.py", "--task", task, "--agent", col.variant, "--sensors", ",".join(col.sensors)]
    if col.train_dr is not None:
        cmd += ["--dr", col.train_dr]
    if steps is not None:
        cmd += ["--steps", str(steps)]
    if seeds is not None:
        cmd += ["--seeds", str(seeds)]
    if out is not None:
        cmd += ["--out", str(out)]
    return cmd + list(extra)


def launch(args, chosen: dict) -> tuple[list[list[str]], int]:
    """Runs (or with --dry-run prints) the commands for the requested cells; (commands, failures)."""
    extra = list(args.run_args)
    commands, failures = [], 0

    def execute(cmd: list[str]) -> bool:
        commands.append(cmd)
        print("$ " + shlex.join(cmd), file=sys.stderr, flush=True)
        if args.dry_run:
            return True
        real = [sys.executable, str(HERE / pathlib.Path(cmd[1]).name), *cmd[2:]]
        return subprocess.run(real, cwd=HERE.parent).returncode == 0

    for task in args.tasks:
        for c in args.columns:
            run = chosen.get((task, c))
            folder = run.path if run is not None else args.root / task / c
            if run is None:
                if folder.exists():
                    cmd = ["python", "experiments/run.py", "--resume", str(folder)]
                    if args.steps is not None:
                        cmd += ["--steps", str(args.steps)]
                else:
                    cmd = _run_command(task, c, args.steps, args.seeds, extra, out=folder)
                if not execute(cmd):
                    failures += 1
                    print(f"{PROG}: training {task} {c} failed; see above", file=sys.stderr)
                    continue
            elif (folder / EVALUATION_FILE).exists() or not _evaluable(run):
                continue
            cmd = ["python", "experiments/evaluate.py", str(folder), "--protocol", "all", "--episodes",
                   str(args.episodes), "--best-episodes", str(args.best_episodes)]
            if args.videos:
                cmd += ["--videos", str(args.videos)]
            if not execute(cmd):
                failures += 1
                print(f"{PROG}: evaluating {folder} failed; see above", file=sys.stderr)
    return commands, failures


# ---------------------------------------------------------------------- main

def _run(argv) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    args = parser.parse_args(argv)
    args.run_args = extra
    if extra and not args.run:
        raise UsageError(f"unexpected arguments {extra}; run.py arguments (after --) need --run")
    if args.dry_run and not args.run:
        raise UsageError("--dry-run only applies with --run")
    if args.students and args.run:
        raise UsageError("--run trains RL cells; students come from run.py --teacher, so --students takes no --run")
    if args.videos < 0:
        raise UsageError(f"--videos must be >= 0, got {args.videos}")
    if not args.root.is_dir() and not args.run:
        raise UsageError(f"no folder {args.root} (pass --run to create runs there)")
    out = args.out if args.out is not None else args.root / ("table1_students" if args.students else "table1")
    if not args.dry_run and args.out is not None and not out.parent.is_dir():
        raise UsageError(f"--out {out}: no folder {out.parent}")
    failures = 0
    if args.run:
        chosen = collect(args.root, args.tasks, args.columns)[2] if args.root.is_dir() else {}
        _, failures = launch(args, chosen)
        if args.dry_run:
            return 0
    out.parent.mkdir(parents=True, exist_ok=True)
    cells, notes, chosen = collect(args.root, args.tasks, args.columns, students=args.students)
    rows = table_rows(cells, args.tasks, args.columns)
    missing = missing_cells(cells, chosen, args.tasks, args.columns, args.students)
    md = markdown(rows, notes, missing, args.students)
    write_atomic(out.with_name(out.name + ".md"), md)
    write_atomic(out.with_name(out.name + ".csv"), _csv_text(rows))
    long = long_rows(cells, args.tasks, args.columns)
    write_atomic(out.with_name(out.name + "_long.csv"),
                  _csv_text(long, ["task", "evaluation", "column", "label", "mean", "std", "episodes", "seeds",
                                   "steps", "success_rate", "paper_mean", "paper_std", "run"]))
    print(md)
    print(f"wrote {out}.md, {out}.csv and {out}_long.csv ({len(chosen)} run(s), {len(missing)} missing cell note(s))",
          file=sys.stderr)
    return 1 if failures else 0


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit status (0 done, 1 a launched job failed, 2 bad input)."""
    return script_main(PROG, _run, argv)


if __name__ == "__main__":
    sys.exit(main())
