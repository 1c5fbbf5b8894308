"""Plot learning curves (eval return, mean +- std) and training tactile contacts of runs
written by experiments/learning_curve.py, beside the paper's Table I numbers.

    python experiments/plot_learning_curves.py experiments/results/tactile_reach
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

# Table I (paper), TactileReach, camera+tactile+proprio, after 500k steps.
PAPER = {"mp_drqv2": ("MP-DrQv2", 160), "mp_drqv2_tac_gate": ("MP-DrQv2 + tactile gate", 236)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", type=pathlib.Path, help="folder with one subfolder per variant")
    args = p.parse_args(argv)
    runs = sorted(d for d in args.folder.iterdir() if (d / "eval.json").exists())
    if not runs:
        p.error(f"no run with an eval.json under {args.folder}")
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for i, run in enumerate(runs):
        label, paper = PAPER.get(run.name, (run.name, None))
        ev = json.loads((run / "eval.json").read_text())
        steps = np.array([e["step"] for e in ev])
        mean = np.array([np.mean(e["return"]) for e in ev])
        std = np.array([np.std(e["return"]) for e in ev])
        ax[0].plot(steps, mean, color=f"C{i}", label=label)
        ax[0].fill_between(steps, mean - std, mean + std, color=f"C{i}", alpha=0.2)
        if paper is not None:
            ax[0].axhline(paper, ls="--", lw=0.8, color=f"C{i}", label=f"{label}, paper at 500k")
        rows = list(csv.DictReader(open(run / "metrics.csv")))
        chunk = np.array([float(r["step"]) for r in rows])
        rate = np.array([float(r["train_contact_rate"]) for r in rows])
        ax[1].plot(chunk, rate * 500, color=f"C{i}", label=label)
    ax[0].set(xlabel="agent steps", ylabel="eval return (mean ± std)", title=args.folder.name)
    ax[0].legend(fontsize=7)
    ax[1].set(xlabel="agent steps", ylabel="tactile contacts per 500 training steps", title="Tactile contacts in training")
    fig.tight_layout()
    out = args.folder / "learning_curves.png"
    fig.savefig(out, dpi=110)
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
