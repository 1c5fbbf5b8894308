"""Train one agent on one task, with evaluations, metrics and checkpoints in a run folder.

    python experiments/run.py --task tactile_reach                  # the paper's MP-DrQv2 run
    python experiments/run.py --task door --agent mp_drqv2_tac_gate --seeds 5
    python experiments/run.py --preset quick --out runs/smoke        # whole pipeline in minutes
    python experiments/run.py --resume runs/smoke --steps 8000       # continue a run
    python experiments/run.py --task door --teacher experiments/results/door/state   # a distilled student

Run folder (vtjax.runs.folders): config.json (the resolved config, the seeds, package versions,
command lines), eval.json (the seeds' final evaluations in brief) and one folder seed_<n>/ per
seed, also for one seed, holding metrics.csv + metrics.jsonl (one row per chunk), eval.json
(the final evaluation, per episode), policy.npz, tb/ (TensorBoard event files), checkpoints/
(the newest few) and videos/ (the final evaluation's first --videos episodes as GIFs, camera
beside the tactile imprints, and as mp4s where imageio-ffmpeg is installed). Several seeds
train together in one compiled program (--seed-layout).

With --teacher the run distils a trained state policy into the pixel agent (vtjax.distill:
DAgger with behaviour cloning, the GPU-less way to a pixel policy): the same run folder, whose
config.json names the teacher under "distill", and the "distill" preset's student defaults.

Reliability: every input is validated before anything is built or written (exit status 2);
a replay that does not fit the memory is refused up front; checkpoints are atomic and a
resume drops the metrics rows written after the checkpoint it starts from; SIGINT/SIGTERM
finish the chunk, save a checkpoint and exit with 130/143; non-finite losses, parameters or
observations stop the run (exit status 3) without checkpointing the bad state.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import logging
import pathlib
import shlex
import signal
import sys
import unicodedata

import vtjax  # sets CPU XLA flags before jax starts

from vtjax import config as config_lib
from vtjax.cli import AGENT_TYPES, DISTILL_TYPES, TRAIN_SETTABLE, TRAIN_TYPES, Parser, UsageError, count, parse_set
from vtjax.config import (DEFAULT_SENSORS, INT32_MAX, SENSORS, TRAIN_DR, VARIANTS, ConfigError, DistillConfig,
                          TrainConfig, distill_from_dict, parse_sensors, to_dict)
from vtjax.runs import loop
from vtjax.runs.checkpoint import CheckpointError
from vtjax.runs.errors import RunError
from vtjax.runs.files import enable_compilation_cache
from vtjax.runs.folders import VIDEO_DIR
from vtjax.runs.guards import NonFinite, StopFlag, Stopped
from vtjax.runs.record import RunFolderExists, RunOptions, check_resume, read_resume_record
from vtjax.train import MULTI_SEED_LAYOUTS

PROG = "run.py"
DR_CHOICES = tuple("none" if d is None else d for d in TRAIN_DR)
SCRIPT = pathlib.Path(__file__).resolve()
# Exit statuses (also in --help): interrupted runs exit with 128 + the signal's number.
EXIT_OK, EXIT_USAGE, EXIT_NONFINITE = 0, 2, 3

# Presets: TrainConfig fields and agent fields over the variant's. "paper" is the defaults
# (SPEC sections 4-5). "quick" runs the whole pipeline (seed frames, updates, evaluations,
# checkpoints) in a few minutes on a 2-core CPU; its returns mean nothing. "distill" (the
# default with --teacher) is a student's: within an hour on 2 cores (choices: 16 envs, one
# behaviour-cloning update of 64 samples per 16 agent steps, the ratio whose student still held
# the task when the teacher handed over (BENCHMARKS.md, "Distilled students"); Adam at 3e-4,
# since the targets are fixed labels, not bootstrapped values).
PRESETS: dict[str, dict] = {
    "paper": {},
    "quick": {
        "image_size": 24, "horizon": 50, "chunk_steps": 250, "eval_every": 500, "eval_episodes": 2,
        "agent": {"num_train_steps": 1000, "num_seed_frames": 500, "batch_size": 32, "replay_capacity": 20_000,
                  "hidden_dim": 256},
    },
    "distill": {
        "num_envs": 16, "chunk_steps": 125, "eval_every": 20_000,
        "agent": {"num_train_steps": 100_000, "num_seed_frames": 4000, "batch_size": 64, "update_every_steps": 16,
                  "lr": 3e-4},
    },
}
_DEFAULT = TrainConfig()


_positive_int, _non_negative_int = count(1), count(0)


def _sensors(text: str) -> tuple[str, ...]:
    try:
        return parse_sensors(text)
    except ConfigError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _seeds(text: str) -> tuple[int, ...]:
    text = text.strip()
    try:
        if "," in text:
            seeds = tuple(int(s) for s in text.split(",") if s.strip())
        else:
            count = int(text)
            if count <= 0:
                raise argparse.ArgumentTypeError(f"a seed count must be positive, got {text!r}")
            seeds = tuple(range(count))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a seed count (3) or a comma list (0,4 or 7,), got {text!r}") from None
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"seeds must be distinct non-negative integers, got {text!r}")
    if max(seeds) > INT32_MAX or len(seeds) > 10_000:
        raise argparse.ArgumentTypeError(f"seeds must be at most {INT32_MAX}, and at most 10000 of them, got {text!r}")
    return seeds


# TrainConfig fields with a flag of their own (--num-envs, ...): their help is the field's.
FLAG_FIELDS = tuple(f for f in dataclasses.fields(TrainConfig) if "flag" in f.metadata)


def build_parser() -> argparse.ArgumentParser:
    d, a = _DEFAULT, _DEFAULT.agent
    p = Parser(
        prog=PROG,
        description="Train a DrQ-v2-family agent on a vtjax task (defaults: the paper's main run).\n"
                    "Settings apply in this order, later ones winning: the preset, --config, the flags\n"
                    "below, --set. The paper's 600,000-frame replay at 84 px takes about 17 GB of memory.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run folder: config.json, eval.json (the seeds' final returns) and seed_<n>/ per seed:\n"
               "metrics.csv, metrics.jsonl (one row per chunk of chunk_steps x num_envs agent steps),\n"
               "eval.json (final evaluation per episode), policy.npz, tb/ (TensorBoard event files,\n"
               "one scalar per metrics column), checkpoints/.\n"
               "Exit status: 0 done; 2 bad input (nothing written or changed); 3 non-finite loss,\n"
               "parameter or observation (training stopped, that chunk not saved, the last good\n"
               "checkpoint kept); 130 after SIGINT, 143 after SIGTERM (the current chunk finished\n"
               "and checkpointed; the message names the command that resumes; a second signal\n"
               "stops at once, without that checkpoint).",
    )
    p.add_argument("--task", choices=vtjax.TASKS, help=f"task (default: {d.task})")
    p.add_argument("--agent", choices=tuple(VARIANTS), metavar="VARIANT",
                   help=f"agent variant, one of {', '.join(VARIANTS)} (default: {a.variant})")
    p.add_argument("--sensors", type=_sensors,
                   help=f"comma list of {', '.join(SENSORS)} (default: {','.join(d.sensors)}; "
                        f"{','.join(DEFAULT_SENSORS['state'])} for state_drqv2)")
    p.add_argument("--dr", choices=DR_CHOICES,
                   help="domain randomisation of the training env, overriding the variant's train_dr "
                        "(default: the variant's; none for all but mp_drqv2_dr_*); evaluation is always without")
    p.add_argument("--steps", type=_positive_int,
                   help=f"total agent steps to train, over all envs (default: {a.num_train_steps}); "
                        "with --resume, a larger value continues training to it")
    p.add_argument("--seeds", type=_seeds,
                   help="a count (3: seeds 0,1,2) or a comma list (0,4; one seed s: 's,'); several seeds train "
                        "together in one compiled program (default: one seed, the config's seed "
                        f"({d.seed})); each seed's files are in <out>/seed_<n>")
    p.add_argument("--seed-layout", choices=MULTI_SEED_LAYOUTS,
                   help="how several seeds share the program: chunks (each seed's chunk in turn: every seed "
                        "computes what it would alone), interleaved (all seeds' envs stepped as one batch, then "
                        "each seed's updates), vmap (the same with the updates batched) (default: chunks, or the "
                        "run's with --resume)")
    for f in FLAG_FIELDS:
        p.add_argument("--" + f.name.replace("_", "-"), type=_positive_int,
                       help=f"{f.metadata['flag']} (default: {getattr(d, f.name)})")
    p.add_argument("--checkpoint-every", type=_non_negative_int,
                   help="agent steps between checkpoints, checked at chunk ends; the last step is always "
                        "saved; 0: none, except the one a signal asks for (each evaluation still writes the "
                        "policy, <out>/seed_<n>/policy.npz, so the run can be evaluated) (default: --eval-every)")
    p.add_argument("--protocol-episodes", type=_non_negative_int,
                   help="after training, evaluate each seed's final agent this many episodes under each "
                        "protocol (Same, DR Dynamics, DR Visual) into <out>/seed_<n>/protocol.json; 0: none "
                        "(default: 0)")
    p.add_argument("--keep-checkpoints", type=_positive_int,
                   help="checkpoints kept, newest first (default: 3, or the run's with --resume)")
    p.add_argument("--videos", type=_non_negative_int,
                   help="episodes of the final evaluation (the first N, at most --eval-episodes) written as GIFs "
                        f"to <out>/seed_<n>/{VIDEO_DIR}/final_step<S>_ep<i>.gif, the camera view beside the tactile "
                        "imprints (and .mp4 with imageio-ffmpeg), by each seed that trains in this command; 0: none "
                        "(default: 1, or the run's with --resume)")
    p.add_argument("--out", type=pathlib.Path,
                   help="run folder, which must not exist yet unless --resume "
                        "(default: runs/<task>-<agent>-<YYYYmmdd-HHMMSS>)")
    p.add_argument("--resume", nargs="?", const=True, default=None, metavar="RUN_DIR",
                   help="continue the run in RUN_DIR (or --out) from its newest checkpoint, with its saved "
                        "config; only --steps (and the checkpoint flags and --videos) may change (default: off)")
    p.add_argument("--config", type=pathlib.Path, metavar="JSON",
                   help=f"JSON file of TrainConfig fields ({', '.join(TRAIN_SETTABLE)}) and an \"agent\" object "
                        "of AgentConfig fields (agent fields may also sit at the top level); a run's config.json "
                        "works too (default: none)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any AgentConfig field (lr=3e-4, tactile_gate=true, stddev_schedule=1,0.1,100000, "
                        "train_dr=none) or TrainConfig field (chunk_steps=100), parsed by the field's type; "
                        "repeatable (default: none)")
    p.add_argument("--preset", choices=tuple(PRESETS),
                   help="paper: the paper's settings; quick: " + _describe_preset("quick") + "; distill: a student's: "
                        + _describe_preset("distill") + " (default: paper, or distill with --teacher)")
    p.add_argument("--teacher", type=pathlib.Path, metavar="RUN_DIR",
                   help="distil this run folder's trained policy (a state agent's, e.g. experiments/results/door/state)"
                        " into the pixel agent: DAgger, the teacher labelling every state the student visits, "
                        "instead of RL; distill.* keys of --set tune it ("
                        + ", ".join(f"distill.{k}" for k in DISTILL_TYPES) + ") (default: off)")
    p.add_argument("--teacher-seed", type=_non_negative_int,
                   help="the teacher run's seed whose policy.npz teaches (default: the best final evaluation "
                        "return, ties to the lower seed)")
    return p


def _describe_preset(name: str) -> str:
    preset = dict(PRESETS[name])
    agent = preset.pop("agent", {})
    return ", ".join(f"{k}={v}" for k, v in {**preset, **agent}.items())


# ---------------------------------------------------------------------- config resolution

CONFIG_MAX_BYTES = 1_000_000  # a config file is a few hundred bytes; anything this big is not one


def _read_config_file(path: pathlib.Path) -> dict:
    try:
        if path.is_file() and path.stat().st_size > CONFIG_MAX_BYTES:
            raise UsageError(f"--config {path}: {path.stat().st_size:,} bytes, too large for a config file "
                             f"(at most {CONFIG_MAX_BYTES:,})")
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise UsageError(f"--config {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UsageError(f"--config {path}: cannot read: {e}") from None
    except json.JSONDecodeError as e:
        raise UsageError(f"--config {path}: not valid JSON: {e}") from None
    except RecursionError:
        raise UsageError(f"--config {path}: JSON nested too deeply to be a config") from None
    if isinstance(data, dict) and isinstance(data.get("config"), dict):
        data = data["config"]  # a run's config.json
    if not isinstance(data, dict):
        raise UsageError(f"--config {path}: expected a JSON object of config fields, got {type(data).__name__}")
    return _split_fields(data, f"--config {path}")


def _split_fields(data: dict, where: str) -> dict:
    """{"train": {...}, "agent": {...}} from a flat or nested dict of TrainConfig/AgentConfig fields."""
    train, agent = {}, {}
    for key, value in data.items():
        if key == "agent":
            if not isinstance(value, dict):
                raise UsageError(f"{where}: \"agent\" must be an object of AgentConfig fields, got {value!r}")
            for k, v in value.items():
                if k not in AGENT_TYPES:
                    raise UsageError(f"{where}: unknown agent field {k!r}; valid: {', '.join(AGENT_TYPES)}")
                agent[k] = v
        elif key == "steps":
            agent["num_train_steps"] = value
        elif key in TRAIN_TYPES:
            train[key] = value
        elif key in AGENT_TYPES:
            agent[key] = value
        else:
            raise UsageError(f"{where}: unknown field {key!r}; valid: {', '.join(TRAIN_SETTABLE)}, "
                             f"and agent fields {', '.join(AGENT_TYPES)}")
    return {"train": train, "agent": agent}


def _flag_fields(args) -> dict:
    names = ("task", "sensors", *(f.name for f in FLAG_FIELDS))
    train = {k: getattr(args, k) for k in names if getattr(args, k) is not None}
    agent = {}
    if args.steps is not None:
        agent["num_train_steps"] = args.steps
    if args.dr is not None:
        agent["train_dr"] = None if args.dr == "none" else args.dr
    return {"train": train, "agent": agent}


def resolve_config(args, base: dict | None = None) -> TrainConfig:
    """The TrainConfig of parsed `args`: base (a saved config) or preset, --config, flags, --set."""
    layers = []  # (where, {"train": fields, "agent": fields}), later ones winning
    if base is None:
        preset = dict(PRESETS[_preset_name(args)])
        layers.append(("--preset", {"agent": preset.pop("agent", {}), "train": preset}))
    else:
        layers.append(("saved config", _split_fields(base, "saved config")))
        if args.preset is not None:
            preset = dict(PRESETS[args.preset])
            layers.append(("--preset", {"agent": preset.pop("agent", {}), "train": preset}))
    if args.config is not None:
        layers.append((f"--config {args.config}", _read_config_file(args.config)))
    layers.append(("flags", _flag_fields(args)))
    layers.append(("--set", parse_set(args.set)))

    variant = _DEFAULT.agent.variant
    for _, layer in layers:
        variant = layer["agent"].get("variant", variant)
    if args.agent is not None:
        variant = args.agent
    agent = config_lib.make_config(variant)
    train: dict = {}
    for where, layer in layers:
        try:
            fields = {k: v for k, v in layer["agent"].items() if k != "variant"}
            agent = config_lib.agent_from_dict(fields, base=agent)
            train.update({k: config_lib.coerce(v, TRAIN_TYPES[k], k) for k, v in layer["train"].items()})
        except ConfigError as e:
            raise UsageError(f"{where}: {e}") from None
    # A variant's own kind of sensors where no layer names any (state agents: proprio + object).
    train.setdefault("sensors", DEFAULT_SENSORS[agent.observation])
    cfg = TrainConfig(agent=agent, **train)
    config_lib.validate(cfg)
    return cfg


def _preset_name(args) -> str:
    return args.preset or ("distill" if args.teacher is not None else "paper")


def _distill_config(args) -> DistillConfig:
    try:
        return distill_from_dict(parse_set(args.set)["distill"])
    except ConfigError as e:
        raise UsageError(f"--set: {e}") from None


def _teacher(path: pathlib.Path, seed: int | None, where: str):
    """(Teacher, its record) of a teacher run folder; UsageError naming `where` when it cannot teach."""
    from vtjax.runs.policy import load_teacher  # builds the teacher's trainer: only for a student

    try:
        return load_teacher(path, seed)
    except (CheckpointError, ConfigError) as e:
        raise UsageError(f"{where} {path}: cannot use it as a teacher: {e}") from None


def _distill_builders(cfg: TrainConfig, teacher, dcfg: DistillConfig) -> loop.Builders:
    from vtjax.distill import check_teacher, make_distill

    check_teacher(cfg, teacher[0])  # a teacher of another task or sensors: refused before anything is built
    return loop.Builders(make_train=lambda c: make_distill(c, teacher[0], dcfg))


# ---------------------------------------------------------------------- main

def _default_out(cfg: TrainConfig, distilled: bool = False) -> pathlib.Path:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    dr = cfg.agent.train_dr
    tag = f"-dr_{dr or 'none'}" if dr != VARIANTS[cfg.agent.variant].train_dr else ""
    if distilled:
        tag += "-distill"
    return pathlib.Path("runs") / f"{cfg.task}-{cfg.agent.variant}{tag}-{stamp}"


def _prepare_resume(args, out: pathlib.Path):
    """(cfg, seeds, saved record) of the run in `out`; UsageError if it cannot be resumed as asked.
    Reads only config.json and each checkpoint's metadata, before anything is built or written."""
    record = read_resume_record(out)
    cfg = resolve_config(args, base=record["config"])
    seeds = check_resume(out, record, cfg, args.seeds)
    return cfg, seeds, record


def _resumed_teacher(saved: dict, out: pathlib.Path):
    """The teacher and DistillConfig of a student run being resumed, as its config.json names them."""
    where = f"--resume {out}: config.json's \"distill\""
    try:
        saved_teacher = saved["teacher"]
        dcfg = distill_from_dict(saved["config"])
        teacher = _teacher(pathlib.Path(saved_teacher["run"]), saved_teacher["seed"], f"{where} teacher")
    except (KeyError, TypeError) as e:
        raise UsageError(f"{where} is incomplete: {type(e).__name__}: {e}") from None
    except ConfigError as e:
        raise UsageError(f"{where}: {e}") from None
    if teacher[1]["policy_sha256"] != saved_teacher.get("policy_sha256"):
        raise UsageError(f"{where} teacher {saved_teacher['run']}: its policy.npz changed since the run started")
    return teacher, dcfg


def _resume_command(out: pathlib.Path) -> str:
    return shlex.join([sys.executable, str(SCRIPT), "--resume", str(out.absolute())])


def _run(argv, stop: StopFlag | None = None, builders: loop.Builders = loop.Builders()) -> int:
    stop = stop or StopFlag(PROG)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help
        return int(e.code or 0)

    if args.teacher_seed is not None and args.teacher is None:
        raise UsageError("--teacher-seed picks a seed of --teacher RUN_DIR, which is missing")
    teacher, dcfg, extra = None, None, None
    if args.resume is not None:
        if args.resume is not True and args.out is not None and pathlib.Path(args.resume) != args.out:
            raise UsageError(f"--resume {args.resume} and --out {args.out} name different folders")
        if args.resume is True and args.out is None:
            raise UsageError("--resume needs the run folder: --resume RUN_DIR (or --out RUN_DIR --resume)")
        if args.teacher is not None or parse_set(args.set)["distill"]:
            raise UsageError("--resume continues with the run's own teacher and distill settings; drop --teacher "
                             "and --set distill.*")
        out = args.out if args.resume is True else pathlib.Path(args.resume)
        cfg, seeds, record = _prepare_resume(args, out)
        if "distill" in record:
            teacher, dcfg = _resumed_teacher(record["distill"], out)
    else:
        cfg = resolve_config(args)
        seeds = args.seeds if args.seeds is not None else (cfg.seed,)
        cfg = dataclasses.replace(cfg, seed=seeds[0])
        out = args.out if args.out is not None else _default_out(cfg, distilled=args.teacher is not None)
        record = None
        if args.teacher is not None:
            dcfg = _distill_config(args)
            teacher = _teacher(args.teacher, args.teacher_seed, "--teacher")
            extra = {"distill": {"teacher": teacher[1], "config": to_dict(dcfg)}}
        elif parse_set(args.set)["distill"]:
            raise UsageError("--set distill.* tunes a student's distillation, which needs --teacher RUN_DIR")
    notice = None
    if teacher is not None:
        builders = _distill_builders(cfg, teacher, dcfg)
    else:
        notice = loop.cpu_notice(cfg)
    saved = record or {}

    def given(name, default):  # the flag, else the saved run's value (0 counts), else the default
        return next((v for v in (getattr(args, name), saved.get(name)) if v is not None), default)

    command = [PROG, *(sys.argv[1:] if argv is None else list(argv))]
    opts = RunOptions(checkpoint_every=given("checkpoint_every", cfg.eval_every),
                           keep=given("keep_checkpoints", 3), command=command, videos=given("videos", 1),
                           seed_layout=given("seed_layout", "chunks"),
                           protocol_episodes=given("protocol_episodes", 0))
    try:
        loop.run(cfg, out, seeds, opts, record=record, preset=_preset_name(args), stop=stop, builders=builders,
                 extra=extra, notice=notice and f"{PROG}: {notice}")
    except RunFolderExists as e:
        raise UsageError(f"{e}; pass --resume to continue it, or another --out") from None
    return EXIT_OK


class _QuietOrbaxFailures:
    """While main runs: a failed orbax restore (a corrupted checkpoint, reported as one line)
    leaves asyncio futures and callbacks of its event loop that would otherwise print
    tracebacks ("exception was never retrieved", "Event loop is closed") after the message."""

    def __enter__(self):
        self._logger = logging.getLogger("asyncio")
        self._level = self._logger.level
        self._logger.setLevel(logging.CRITICAL)
        self._hook = sys.excepthook
        original = self._hook

        def hook(tp, value, tb):
            if tp is RuntimeError and str(value) == "Event loop is closed":
                return
            original(tp, value, tb)

        sys.excepthook = hook
        return self

    def __exit__(self, *exc):
        self._logger.setLevel(self._level)
        sys.excepthook = self._hook


def _one_line(text: str) -> str:
    """`text` with control and line-break characters escaped (\\n, \\x1c, \\u2028): an error
    quoting hostile input stays one line."""
    return "".join(ch.encode("unicode_escape").decode("ascii") if unicodedata.category(ch) in ("Cc", "Zl", "Zp")
                   else ch for ch in text)


def main(argv: list[str] | None = None, builders: loop.Builders = loop.Builders()) -> int:
    """The command line; returns the exit status: 0 done, 2 bad input, 3 non-finite values,
    130 after SIGINT, 143 after SIGTERM (see --help). `builders`: the run's trainer factories
    (`vtjax.runs.loop.Builders`; tests pass stand-ins)."""
    enable_compilation_cache()
    stop = StopFlag(PROG)
    old_handlers = stop.install()
    try:
        with _QuietOrbaxFailures():
            return _run(argv, stop, builders)
    except (RunError, ConfigError) as e:
        print(f"{PROG}: error: {_one_line(str(e))}", file=sys.stderr)
        return EXIT_USAGE
    except NonFinite as e:
        print(f"{PROG}: error: {_one_line(str(e))}", file=sys.stderr)
        return EXIT_NONFINITE
    except Stopped as e:
        name = signal.Signals(e.signum).name
        if e.step is None:
            done = ("nothing was trained yet; resume with: " + _resume_command(e.out) if e.out is not None
                    and e.written else "nothing was written")
            print(f"{PROG}: stopped by {name} before training started; {done}", file=sys.stderr)
        else:
            print(f"{PROG}: stopped by {name} at step {e.step}, checkpoint saved in {e.checkpoint}; resume with: "
                  f"{_resume_command(e.out)}", file=sys.stderr)
        return 128 + e.signum
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted at once, without a checkpoint of the current chunk; the newest checkpoint is "
              f"kept: resume with --resume RUN_DIR", file=sys.stderr)
        return 128 + signal.SIGINT
    finally:
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)


if __name__ == "__main__":
    sys.exit(main())
