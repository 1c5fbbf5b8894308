"""Throughput benchmarks: prints a table and writes it, dated, to its own report file.

    python experiments/tools/benchmark.py                      # physics, render, env, agent, train
    python experiments/tools/benchmark.py --robosuite          # ... and the robosuite baseline rows
    python experiments/tools/benchmark.py --only physics --batch 1,16,128
    python experiments/tools/benchmark.py --only env,robosuite --tasks tactile_lift --batch 1,16,128
    python experiments/tools/benchmark.py --only rounds --batch 128 --rounds 5 --seconds 5
    python experiments/tools/benchmark.py --only agent --agent-batch 256,1024,4096
    python experiments/tools/benchmark.py --only distill --distill-batch 64,256 --train-envs 16
    python experiments/tools/benchmark.py --quick --no-write   # every section, small sizes, minutes
    python experiments/tools/benchmark.py --no-write           # print only
    python experiments/tools/benchmark.py --report run.md      # the report there (default: docs/benchmarks/)

Sections:

* ``physics``: C MuJoCo mj_step and MJX control steps/s (OSC + 10 substeps + reward).
* ``render``: camera images/s and tactile imprints/s of the ray caster, on states along a
    trajectory.
* ``env``: full env control steps/s with camera + tactile + proprio.

* ``agent``: DrQ-v2 updates/s (vtjax.agents.drqv2.update, flax) at ``--agent-batch`` for
    multipath (camera + tactile, 2 encoders), singlepath (1 encoder on the stacked images)
    and camera-only (DrQ-v2 as published), each next to a PyTorch DrQ-v2 update of the same
    shapes on the CPU (`experiments/tools/torch_drqv2.py`; skipped with a message without torch).
    Beside them: this machine's dense float32 matmul rate (a chained `jnp.dot` row), each
    update's FLOPs (XLA's cost analysis) and the share of that rate they reach, and with
    ``--agent-parts`` each part of the update alone (augment, critic, actor, target).
* ``train``: `vtjax.train.make_train` env steps/s and updates/s over whole compiled chunks,
    the compile time of ``train_chunk``, and replay bytes per transition.
* ``distill`` (only on request): a student's behaviour-cloning update (`drqv2.update_bc`, encoder
    and actor) beside the RL update of the same variant and batch (``--distill-batch``), and
    `vtjax.distill.make_distill`'s compiled chunk in env steps/s with Door's state teacher.
* ``robosuite`` (only on request: ``--robosuite`` or ``--only robosuite``): robosuite Lift and
    Door control steps/s with one camera (robosuite's renderer defaults, and tuned: shadows,
    reflections, anti-aliasing off) and with no camera, in its own virtual environment
    (robosuite 1.5.2 breaks on mujoco >= 3.12), created on first use in ``--robosuite-venv``.
* ``rounds`` (only on request): robosuite Lift (default camera), each task's full env (carried,
    at the largest ``--batch``) and robosuite Door timed in turn for ``--rounds`` rounds; each
    ratio is taken per round, then its median and range are reported, so a machine whose speed
    drifts moves both sides of a ratio together.

The physics and env rows carry their states from call to call, as training does: each timed
call starts where the last ended, after a reset and ``WARMUP_STEPS`` untimed control steps,
with auto-resets at the horizon. ``--policies`` picks the actions: ``random`` (uniform) and
``scripted`` (each task's scripted policy, `vtjax/envs/scripted.py`: it presses, turns and
grasps, so the pads and the contact solver work); a row's note gives the share of its timed
steps with pad contact. The render rows time the states that follow the same warm-up.
Each measurement: compile (``lower().compile()``, timed alone), one warm-up call, then
repeated calls for at least --seconds. Rates are summed over the batch. Each row records the
process's peak host RSS during the measurement (VmHWM, reset before each row) and the device
allocator's peak (``memory_stats()``, cumulative; none on CPU). A measurement whose compiled
program would not fit in free memory, or that runs out of memory, is recorded as "OOM" and
larger batches of it are skipped. Baselines run in the same invocation, side by side, so the
printed ratios hold on a noisy machine. JAX's persistent compilation cache is turned off
(compile times would be cache loads) unless --use-cache.
"""

from __future__ import annotations

import argparse
import pathlib
import datetime
import sys

import vtjax  # sets CPU XLA flags before jax starts
import jax

from vtjax.cli import Parser, script_main
from vtjax.config import ConfigError, check_image_size, check_task
from vtjax.runs.files import write_atomic

from bench import DEFAULT_SECTIONS, SECTIONS
from bench import train as train_section
from bench.agent import AGENT_CONFIGS
from bench.common import ROOT, Runner, table
from bench.envs import POLICIES
from bench.report import machine, memory_table, ratios, versions
from bench.robosuite import ROBOSUITE_ENVS, ROBOSUITE_VENV

PROG = "benchmark.py"


def _int_list(p, flag: str, text: str) -> list[int]:
    try:
        values = [int(b) for b in text.split(",") if b]
    except ValueError:
        p.error(f"{flag} must be a comma list of integers, got {text!r}")
    if not values or any(v <= 0 for v in values):
        p.error(f"{flag} values must be positive integers, got {text!r}")
    return values


def parse_args(argv=None):
    p = Parser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", default=None,
                   help=f"comma list of sections: {', '.join(SECTIONS)} (default: all but robosuite and rounds)")
    p.add_argument("--robosuite", action="store_true", help="add the robosuite section (creates its venv once)")
    p.add_argument("--tasks", default=None, help="comma list of tasks (default: all; --quick: tactile_reach)")
    p.add_argument("--batch", default=None,
                   help="env batch sizes for physics, render, env (default: 1,16,128; up to 4096 where memory "
                        "allows; --quick: 4)")
    p.add_argument("--policies", default=",".join(POLICIES),
                   help=f"comma list of {', '.join(POLICIES)}: the actions the physics, render and env rows are "
                        "carried under (default: both)")
    p.add_argument("--agent-batch", default=None, help="DrQ-v2 update batch sizes (default: 256; --quick: 32)")
    p.add_argument("--agent-parts", action="store_true",
                   help="also time each part of the update alone (augment, critic, actor, target) with its FLOPs")
    p.add_argument("--agent-configs", default=",".join(AGENT_CONFIGS),
                   help=f"comma list of {', '.join(AGENT_CONFIGS)} (default: all)")
    p.add_argument("--updates-per-call", type=int, default=None,
                   help="DrQ-v2 updates per compiled call, a lax.scan (default: 5; --quick: 1)")
    p.add_argument("--torch-threads", type=int, default=None,
                   help="torch.set_num_threads for the PyTorch baseline (default: torch's own default)")
    p.add_argument("--distill-batch", default=None,
                   help="update batch sizes of the distill section (default: 64,256; --quick: 8)")
    p.add_argument("--train-envs", default=None, help="num_envs of the train section (default: 2,16; --quick: 2)")
    p.add_argument("--train-batch", type=int, default=None, help="update batch of the train section (default 256)")
    p.add_argument("--train-chunk", type=int, default=None, help="iterations per train chunk (default 10; --quick 4)")
    p.add_argument("--train-capacity", type=int, default=20_000,
                   help="replay transitions of the train section (default 20,000)")
    p.add_argument("--image-size", type=int, default=84, help="camera/tactile image size (default 84)")
    p.add_argument("--robosuite-envs", default=",".join(ROBOSUITE_ENVS), help="default: Lift,Door")
    p.add_argument("--robosuite-venv", type=pathlib.Path, default=ROBOSUITE_VENV,
                   help=f"robosuite's virtual environment (default {ROBOSUITE_VENV}; VTJAX_ROBOSUITE_VENV)")
    p.add_argument("--rounds", type=int, default=5,
                   help="rounds of the rounds section: each of its windows once per round (default 5)")
    p.add_argument("--seconds", type=float, default=None,
                   help="minimum timed seconds per measurement (default: 3; --quick: 0.5)")
    p.add_argument("--quick", action="store_true",
                   help="small sizes and short timings for a smoke run (flags given explicitly still win)")
    p.add_argument("--use-cache", action="store_true",
                   help="keep JAX's persistent compilation cache on (compile times then measure cache loads)")
    p.add_argument("--no-write", action="store_true", help="print the table but write no report file")
    p.add_argument("--report", type=pathlib.Path, default=None,
                   help="the report file to write (default: docs/benchmarks/<date>-<sections>.md, a new file; "
                        "BENCHMARKS.md files what it measures by hand)")
    args = p.parse_args(argv)

    q = args.quick
    if args.only is None:
        sections = list(DEFAULT_SECTIONS)
    else:
        sections = [s for s in args.only.split(",") if s]
    if args.robosuite and "robosuite" not in sections:
        sections.append("robosuite")
    bad = [s for s in sections if s not in SECTIONS]
    if bad or not sections:
        p.error(f"unknown section(s) {', '.join(bad) or '(none)'}; valid: {', '.join(SECTIONS)}")
    args.sections = [s for s in SECTIONS if s in sections]
    args.tasks = [t for t in (args.tasks or ("tactile_reach" if q else ",".join(vtjax.TASKS))).split(",") if t]
    try:
        for t in args.tasks:
            check_task(t)
        check_image_size(args.image_size)
    except ConfigError as e:
        p.error(str(e))
    args.batches = _int_list(p, "--batch", args.batch or ("4" if q else "1,16,128"))
    args.agent_batches = _int_list(p, "--agent-batch", args.agent_batch or ("32" if q else "256"))
    args.train_envs = _int_list(p, "--train-envs", args.train_envs or ("2" if q else "2,16"))
    args.distill_batches = _int_list(p, "--distill-batch", args.distill_batch or ("8" if q else "64,256"))
    args.agent_configs = [c for c in args.agent_configs.split(",") if c]
    bad = [c for c in args.agent_configs if c not in AGENT_CONFIGS]
    if bad or not args.agent_configs:
        p.error(f"unknown agent config(s) {bad}; valid: {', '.join(AGENT_CONFIGS)}")
    args.policies = [x for x in args.policies.split(",") if x]
    bad = [x for x in args.policies if x not in POLICIES]
    if bad or not args.policies:
        p.error(f"unknown policy(s) {bad}; valid: {', '.join(POLICIES)}")
    args.robosuite_envs = [e for e in args.robosuite_envs.split(",") if e]
    bad = [e for e in args.robosuite_envs if e not in ROBOSUITE_ENVS]
    if bad or not args.robosuite_envs:
        p.error(f"unknown robosuite env(s) {bad}; valid: {', '.join(ROBOSUITE_ENVS)}")
    args.updates_per_call = args.updates_per_call or (1 if q else 5)
    args.train_batch = args.train_batch or 256
    args.train_chunk = args.train_chunk or (4 if q else 10)
    args.seconds = args.seconds if args.seconds is not None else (0.5 if q else 3.0)
    for name in ("updates_per_call", "train_batch", "train_chunk", "train_capacity", "rounds"):
        if getattr(args, name) <= 0:
            p.error(f"--{name.replace('_', '-')} must be positive")
    if args.seconds < 0:
        p.error("--seconds must be non-negative")
    return args


def benchmark(argv=None) -> tuple[list[dict], str]:
    """Runs the requested sections; returns (rows, the markdown section it prints)."""
    args = parse_args(argv)
    cache_was = jax.config.jax_enable_compilation_cache
    if not args.use_cache:
        jax.config.update("jax_enable_compilation_cache", False)
    runner = Runner()
    try:
        for name in args.sections:
            SECTIONS[name](runner, args)
    finally:
        jax.config.update("jax_enable_compilation_cache", cache_was)

    rows = runner.rows
    header = (f"## Benchmark run: {', '.join(args.sections)} "
              f"({jax.devices()[0].device_kind}, {datetime.date.today().isoformat()})\n\n"
              f"Machine: {machine()}  \nVersions: {versions()}  \n"
              f"Command: `python experiments/tools/benchmark.py {' '.join(argv if argv is not None else sys.argv[1:])}`\n\n")
    text = header + table(rows) + "\n\nPeak memory per section:\n\n" + memory_table(rows)
    if "train" in args.sections:
        text += "\n\n" + train_section.describe(args)
    lines = ratios(rows)
    if lines:
        text += "\n\nRatios (this run):\n\n" + "\n".join(f"- {line}" for line in lines)
    return rows, text


def _run(argv) -> int:
    args = parse_args(argv)
    rows, text = benchmark(argv)
    print()
    print(text)
    if not args.no_write:
        path = args.report or report_path(ROOT / "docs" / "benchmarks", args.sections, datetime.date.today())
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, "# " + text.removeprefix("## ") + "\n")
        print(f"\nwritten to {path}")
    return 0


def report_path(folder: pathlib.Path, sections, day: datetime.date) -> pathlib.Path:
    """A new report file in `folder` named by the day and the sections; never an existing one."""
    stem = f"{day.isoformat()}-{'-'.join(sections)}"
    path, n = folder / f"{stem}.md", 2
    while path.exists():
        path, n = folder / f"{stem}-{n}.md", n + 1
    return path


def main(argv=None) -> int:
    return script_main(PROG, _run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
