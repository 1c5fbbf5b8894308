"""The paper's figures from run folders, as PNG (matplotlib, Agg backend).

    python experiments/plots.py runs/                                 # every run under runs/
    python experiments/plots.py runs/a runs/b --out figures --band std
    python experiments/plots.py experiments/results/tactile_reach    # the committed results

Writes into --out (default: the single PATH given, else the current folder):
- learning_curves_<task>.png (Fig. 5): evaluation return over agent steps, one line per run
  (the mean over its seeds, on the steps all its seeds reached) with a band: min-max over
  seeds (--band minmax, the default) or mean ± std over seeds (--band std); a run of one seed
  gets ± std over its evaluation episodes. The paper's Table I training number of the run's column is a dashed line.
- success_curves_<task>.png: the evaluations' success rate over agent steps, the same lines and bands.
- contacts_<task>.png (Fig. 4): tactile contact steps per training episode over agent steps
  (chunks in which an episode ended), same bands.
- robustness_<task>.png (Fig. 6 and 7): for runs with a protocol evaluation (evaluation.json of
  experiments/evaluate.py, or the seeds' protocol.json of run.py --protocol-episodes), the return in Same, DR
  Dynamics and DR Visual of the best seed among those evaluated, mean with std error bars,
  grouped by run; each bar's label names the seed and step.

PATHs may be run folders of experiments/run.py or folders holding them (searched
recursively). Exit status: 0 done, 2 bad input (nothing written).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys

import matplotlib

matplotlib.use("Agg")  # before pyplot: no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from vtjax.cli import Parser, UsageError, script_main  # noqa: E402
from vtjax.paper import COLUMNS, PAPER, PROTOCOL_LABELS, PROTOCOLS, TASK_LABELS
from vtjax.runs.folders import Run, find_runs  # noqa: E402

PROG = "plots.py"
BANDS = ("minmax", "std")


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("paths", nargs="+", type=pathlib.Path, metavar="PATH", help="run folders or folders holding them")
    p.add_argument("--out", type=pathlib.Path,
                   help="folder for the PNGs, created if missing (default: PATH if one is given, else .)")
    p.add_argument("--band", default="minmax", metavar="BAND",
                   help=f"band around the mean over seeds: {' or '.join(BANDS)} (default: minmax)")
    p.add_argument("--dpi", type=int, default=110, help="PNG resolution (default: 110)")
    return p


def _paper_training(run: Run):
    return PAPER.get((run.task, "training", run.column)) if run.column else None


def _aggregate(xs: list, ys: list, band: str, spread: list | None = None):
    """(steps, mean, lo, hi) over seeds on the steps all seeds share (the union if a seed is alone)."""
    if len(xs) == 1:
        x, y = np.asarray(xs[0], float), np.asarray(ys[0], float)
        s = np.asarray(spread[0], float) if spread is not None else np.zeros_like(y)
        return x, y, y - s, y + s
    common = sorted(set.intersection(*(set(x) for x in xs)))
    if not common:
        common = sorted(set().union(*(set(x) for x in xs)))
    grid = np.asarray(common, float)
    stacked = np.stack([np.interp(grid, np.asarray(x, float), np.asarray(y, float)) for x, y in zip(xs, ys)])
    mean = stacked.mean(0)
    if band == "std":
        std = stacked.std(0)
        return grid, mean, mean - std, mean + std
    return grid, mean, stacked.min(0), stacked.max(0)


def learning_curves(runs: list[Run], out: pathlib.Path, band: str, dpi: int, kind: str) -> list[pathlib.Path]:
    """kind "return" (Fig. 5), "success" (the evaluations' success rate) or "contacts" (Fig. 4);
    one PNG per task with any curve."""
    written = []
    for task in sorted({r.task for r in runs}):
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        drawn = 0
        for i, run in enumerate(r for r in runs if r.task == task):
            curves = [c for c in run.curves()]
            if kind == "return":
                curves = [c for c in curves if c.eval_steps]
                xs, ys, sp = [c.eval_steps for c in curves], [c.eval_return for c in curves], \
                    [c.eval_return_std for c in curves]
            elif kind == "success":
                curves = [c for c in curves if c.eval_steps and None not in c.eval_success]
                xs, ys, sp = [c.eval_steps for c in curves], [c.eval_success for c in curves], None
            else:
                curves = [c for c in curves if c.train_steps]
                xs, ys, sp = [c.train_steps for c in curves], [c.train_contacts for c in curves], None
            if not curves:
                continue
            x, mean, lo, hi = _aggregate(xs, ys, band, sp)
            colour = f"C{i % 10}"
            n = len(curves)
            ax.plot(x, mean, color=colour, marker="o" if len(x) < 8 else None, ms=3,
                    label=f"{run.label} ({n} seed{'s' if n > 1 else ''})")
            ax.fill_between(x, lo, hi, color=colour, alpha=0.2, lw=0)
            paper = _paper_training(run) if kind == "return" else None
            if paper is not None:
                ax.axhline(paper[0], color=colour, ls="--", lw=0.8)
            drawn += 1
        if not drawn:
            plt.close(fig)
            continue
        band_text = "band: min–max over seeds" if band == "minmax" else "band: ± std over seeds"
        if kind == "return":
            band_text += "; one seed: ± std over its episodes"
        if kind == "return":
            ax.set(xlabel="agent steps", ylabel="evaluation return", title=f"{TASK_LABELS.get(task, task)}: "
                   f"evaluation return\n(mean, {band_text}; dashed: paper at 500k)")
        elif kind == "success":
            ax.set(xlabel="agent steps", ylabel="evaluation success rate", ylim=(-0.03, 1.03),
                   title=f"{TASK_LABELS.get(task, task)}: evaluation success rate\n(mean, {band_text})")
        else:
            ax.set(xlabel="agent steps", ylabel="tactile contact steps per episode",
                   title=f"{TASK_LABELS.get(task, task)}: tactile contacts per training episode\n({band_text})")
        ax.title.set_fontsize(8)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        name = {"return": "learning_curves", "success": "success_curves", "contacts": "contacts"}[kind]
        path = out / f"{name}_{task}.png"
        _save(fig, path, dpi)
        written.append(path)
    return written


def robustness(runs: list[Run], out: pathlib.Path, dpi: int) -> list[pathlib.Path]:
    """Fig. 6/7: per task, bars of Same / DR Dynamics / DR Visual for each evaluated run."""
    written = []
    for task in sorted({r.task for r in runs}):
        evaluated = [(r, r.evaluation) for r in runs if r.task == task]
        evaluated = [(r, e) for r, e in evaluated if e and isinstance(e.get("protocols"), dict) and e["protocols"]]
        if not evaluated:
            continue
        fig, ax = plt.subplots(figsize=(max(4.0, 1.6 * len(evaluated) + 1.5), 4.0))
        width = 0.8 / len(PROTOCOLS)
        for j, p in enumerate(PROTOCOLS):
            xs, means, stds = [], [], []
            for i, (_, e) in enumerate(evaluated):
                v = e["protocols"].get(p)
                if isinstance(v, dict):
                    xs.append(i + (j - (len(PROTOCOLS) - 1) / 2) * width)
                    means.append(v["return_mean"])
                    stds.append(v["return_std"])
            if xs:
                ax.bar(xs, means, width, yerr=stds, capsize=3, color=f"C{j}", label=PROTOCOL_LABELS[p])
        ax.set_xticks(range(len(evaluated)))
        ax.set_xticklabels([f"{r.label}\nseed {e.get('best_seed')}, step {e.get('best_step')}" for r, e in evaluated],
                           fontsize=7)
        ax.set(ylabel="evaluation return (mean ± std over episodes)",
               title=f"{TASK_LABELS.get(task, task)}: robustness of each agent's best seed with a protocol evaluation")
        ax.legend(fontsize=7)
        ax.grid(axis="y", alpha=0.3)
        fig.tight_layout()
        path = out / f"robustness_{task}.png"
        _save(fig, path, dpi)
        written.append(path)
    return written


def _save(fig, path: pathlib.Path, dpi: int) -> None:
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    os.replace(tmp, path)


def _run(argv) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.band not in BANDS:
        raise UsageError(f"unknown --band {args.band!r}; valid: {', '.join(BANDS)}")
    if args.dpi <= 0:
        raise UsageError(f"--dpi must be positive, got {args.dpi}")
    runs = []
    for path in args.paths:
        if not path.is_dir():
            raise UsageError(f"no folder {path}")
        found = find_runs(path)
        if not found:
            raise UsageError(f"no run folder (a config.json of experiments/run.py) under {path}")
        runs += [r for r in found if r.path not in {x.path for x in runs}]
    order = {c.key: i for i, c in enumerate(COLUMNS)}
    runs.sort(key=lambda r: (order.get(r.column, len(order)), str(r.path)))  # the paper's column order and colours
    out = args.out if args.out is not None else (args.paths[0] if len(args.paths) == 1 else pathlib.Path("."))
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    written = learning_curves(runs, out, args.band, args.dpi, "return")
    written += learning_curves(runs, out, args.band, args.dpi, "success")
    written += learning_curves(runs, out, args.band, args.dpi, "contacts")
    written += robustness(runs, out, args.dpi)
    for path in written:
        print(path)
    if not written:
        print(f"{PROG}: the runs under {', '.join(map(str, args.paths))} have no evaluations or metrics yet; "
              "nothing plotted", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit status (0 done, 2 bad input)."""
    return script_main(PROG, _run, argv)


if __name__ == "__main__":
    sys.exit(main())
