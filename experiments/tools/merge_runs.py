"""Seeds trained apart gathered into one run folder (`vtjax.runs.merge.merge_runs`).

    python experiments/tools/merge_runs.py gpu/door_s1 gpu/door_s2 experiments/results/door/vtp_mp \\
        --out runs/door_vtp_mp

For seeds of one config trained in separate processes or on separate machines (e.g. two runs
sharing a GPU): the new folder reads like one run.py run of all their seeds, so evaluate.py,
table1.py and plots.py take it as such. Each seed folder is copied whole (policy.npz, tb/ and
checkpoints/ included). Exit status 2, with nothing written, when the folders cannot be merged.
"""

from __future__ import annotations

import pathlib
import sys

from vtjax.cli import Parser, script_main
from vtjax.runs.merge import merge_runs

PROG = "merge_runs.py"


def parser() -> Parser:
    p = Parser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("sources", nargs="+", type=pathlib.Path, help="finished run folders of one config, seeds apart")
    p.add_argument("--out", type=pathlib.Path, required=True, help="the new run folder (absent or empty)")
    return p


def _main(argv=None) -> int:
    args = parser().parse_args(argv)
    record = merge_runs(args.sources, args.out)
    print(f"{args.out}: seeds {record['seeds']} of {record['config']['task']} {record['config']['agent']['variant']}"
          f" from {len(args.sources)} run folders")
    return 0


def main(argv=None) -> int:
    return script_main(PROG, _main, argv)


if __name__ == "__main__":
    sys.exit(main())
