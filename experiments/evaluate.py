"""Evaluate a finished run with the paper's protocol (Table I, SPEC section 5).

    python experiments/evaluate.py runs/tactile_reach-mp_drqv2-20250101-120000
    python experiments/evaluate.py RUN_DIR --protocol dr_visual --videos 2

1. Every seed of the run, from its newest checkpoint (without one, from the policy.npz of its
   newest evaluation, as a --checkpoint-every 0 run leaves), plays --episodes (5) episodes in the
   "Same" environment (no randomisation) with the deterministic (mean) action; the same
   episode keys for every seed. This is Table I's training row (all seeds x 5 episodes).
2. The seed with the highest mean return is the best seed (ties: the lowest seed).
3. The best seed plays --best-episodes (10) episodes under each chosen protocol: Same (no
   randomisation), DR Dynamics (object physics re-drawn per episode) and DR Visual (lights,
   camera pose and colours re-drawn per episode). --protocol all runs all three.

Writes RUN_DIR/evaluation.json and evaluation.csv (per row: mean, std, per-episode returns,
success rate, tactile contacts), and with --videos N, N episodes of the best seed as GIFs in
RUN_DIR/videos/ (camera view beside the tactile imprints), with an mp4 beside each where
imageio-ffmpeg is installed. Protocols evaluated earlier for the
same best seed, checkpoint step, episode count and --seed are kept in evaluation.json.
Each protocol's episodes come from its own key (fold_in(key(--seed), index)), so a protocol
gives the same numbers whether evaluated alone or with --protocol all.

Exit status: 0 done, 2 bad input (a message, nothing written), 130 interrupted.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime
import io
import json
import pathlib
import sys
import time

import vtjax  # sets CPU XLA flags before jax starts
import jax
import numpy as np

from vtjax import train
from vtjax.runs import checkpoint as ckpt
from vtjax.runs.record import read_record

from vtjax.cli import Parser, UsageError, count, script_main
from vtjax.paper import PROTOCOL_DR, PROTOCOL_LABELS, PROTOCOLS
from vtjax.runs.files import enable_compilation_cache, write_atomic, write_json
from vtjax.runs.folders import EVALUATION_FILE, VIDEO_DIR, best_seed, seed_dir
from vtjax.runs.metrics import evaluation_record
from vtjax.runs.policy import has_agent, seed_agent

PROG = "evaluate.py"
CSV_FILE = "evaluation.csv"
PROTOCOL_CHOICES = (*PROTOCOLS, "all")
CSV_COLUMNS = ("protocol", "seed", "step", "episodes", "return_mean", "return_std", "success_rate", "contacts_mean",
               "returns")


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=pathlib.Path, metavar="RUN_DIR", help="a run folder written by experiments/run.py")
    p.add_argument("--protocol", default="all", metavar="PROTOCOL",
                   help=f"one of {', '.join(PROTOCOL_CHOICES)}: the best seed's evaluation environment(s) "
                        "(default: all)")
    p.add_argument("--episodes", type=count(1), default=5,
                   help="episodes per seed for the all-seeds row and the choice of the best seed (default: 5)")
    p.add_argument("--best-episodes", type=count(1), default=10,
                   help="episodes of the best seed under each protocol (default: 10)")
    p.add_argument("--seed", type=count(0), default=0, help="PRNG seed of the evaluation episodes (default: 0)")
    p.add_argument("--out", type=pathlib.Path,
                   help=f"evaluation JSON path; the CSV goes beside it (default: RUN_DIR/{EVALUATION_FILE})")
    p.add_argument("--videos", type=count(0), default=0,
                   help=f"GIFs (and mp4s, with imageio-ffmpeg) of this many of the best seed's evaluation episodes in "
                        f"RUN_DIR/{VIDEO_DIR}/, at most "
                        "--best-episodes (default: 0)")
    p.add_argument("--video-protocol", metavar="PROTOCOL",
                   help=f"protocol of the video episodes, one of {', '.join(PROTOCOLS)} (default: same if "
                        "evaluated, else the first protocol evaluated)")
    p.add_argument("--video-size", type=count(16),
                   help="camera render side in pixels for the videos (default: the run's image size, the agent's "
                        "own view)")
    return p


# ---------------------------------------------------------------------- loading

@dataclasses.dataclass
class LoadedRun:
    run_dir: pathlib.Path
    record: dict
    config: train.TrainConfig
    trainer: train.Trainer
    agents: dict  # {seed: AgentState}
    steps: dict  # {seed: checkpoint step}
    missing: list  # seeds without any checkpoint


def load_run(run_dir: pathlib.Path) -> LoadedRun:
    """Config, trainer and the newest agent of every seed; UsageError for anything unusable."""
    if not run_dir.exists():
        raise UsageError(f"no run folder {run_dir}")
    if not run_dir.is_dir():
        raise UsageError(f"{run_dir} is not a folder")
    try:
        rec = read_record(run_dir)
    except ckpt.CheckpointError as e:
        raise UsageError(str(e)) from None
    record, cfg, seeds = rec.data, rec.config, rec.seeds
    dirs = {s: seed_dir(run_dir, s) for s in seeds}

    # A seed's agent comes from its newest checkpoint, else (a run with --checkpoint-every 0, or
    # cut short before its first checkpoint) from the policy.npz of its newest evaluation.
    try:
        found = [s for s, d in dirs.items() if has_agent(d)]
    except ckpt.CheckpointError as e:
        raise UsageError(str(e)) from None
    missing = [s for s in seeds if s not in found]
    if not found:
        where = ", ".join(str(d / ckpt.CHECKPOINT_DIR) for d in dirs.values())
        raise UsageError(f"no checkpoint to evaluate in {run_dir} (looked in {where}, and for {ckpt.POLICY_FILE}); "
                         f"train it with experiments/run.py first")
    try:
        trainer = train.make_train(dataclasses.replace(cfg, seed=min(found)))
    except ValueError as e:
        raise UsageError(f"{run_dir / ckpt.CONFIG_FILE}: {e}") from None
    template = jax.eval_shape(trainer.init, jax.random.key(0)).agent
    agents, steps = {}, {}
    for seed in found:
        try:
            agents[seed], steps[seed] = seed_agent(dirs[seed], template)
        except ckpt.CheckpointError as e:
            raise UsageError(str(e)) from None
    return LoadedRun(run_dir, record, cfg, trainer, agents, steps, missing)


# ---------------------------------------------------------------------- evaluation

class Evaluator:
    """Jit-compiled `vtjax.train.evaluate` per (protocol, episodes), shared by all seeds."""

    def __init__(self, loaded: LoadedRun):
        self.loaded = loaded
        self.env = self.env_of("same")

    def env_of(self, protocol: str):
        return train.eval_env(self.loaded.config, PROTOCOL_DR[protocol])

    def fn(self, protocol: str, episodes: int):
        # Same protocol and episodes as the run's evaluations: the trainer's own program.
        return train.evaluation(self.loaded.config, PROTOCOL_DR[protocol], episodes)

    def __call__(self, protocol: str, agent, key, episodes: int) -> dict:
        return jax.device_get(self.fn(protocol, episodes)(agent, key))


def protocol_key(base: jax.Array, protocol: str) -> jax.Array:
    return jax.random.fold_in(base, 1 + PROTOCOLS.index(protocol))


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def evaluate_run(loaded: LoadedRun, protocols, episodes: int, best_episodes: int, seed: int) -> dict:
    """The evaluation record (what evaluation.json holds, less the merge with an older one)."""
    ev = Evaluator(loaded)
    base = jax.random.key(seed)
    per_seed = {}
    for s, agent in sorted(loaded.agents.items()):
        t0 = time.perf_counter()
        per_seed[s] = {"step": loaded.steps[s], **evaluation_record(ev("same", agent, jax.random.fold_in(base, 0), episodes))}
        _log(f"seed {s} (step {loaded.steps[s]}): {episodes} episodes, return {per_seed[s]['return_mean']:.2f} ± "
             f"{per_seed[s]['return_std']:.2f} ({time.perf_counter() - t0:.1f} s)")
    best = best_seed({s: v["return_mean"] for s, v in per_seed.items()})
    pooled = {k: [x for s in per_seed.values() for x in s["per_episode"][k]] for k in ("return", "success", "contacts")}
    training = {"seeds": sorted(per_seed), "episodes_per_seed": episodes, **evaluation_record(pooled),
                "seed_means_std": float(np.std([s["return_mean"] for s in per_seed.values()]))}
    training.pop("per_episode")
    out_protocols = {}
    for p in protocols:
        t0 = time.perf_counter()
        result = ev(p, loaded.agents[best], protocol_key(base, p), best_episodes)
        out_protocols[p] = {"label": PROTOCOL_LABELS[p], "dr": PROTOCOL_DR[p], "seed": best,
                            "step": loaded.steps[best], **evaluation_record(result)}
        _log(f"best seed {best}, {PROTOCOL_LABELS[p]}: {best_episodes} episodes, return "
             f"{out_protocols[p]['return_mean']:.2f} ± {out_protocols[p]['return_std']:.2f} "
             f"({time.perf_counter() - t0:.1f} s)")
    cfg = loaded.config
    return {
        "run": str(loaded.run_dir), "task": cfg.task, "agent": cfg.agent.variant, "sensors": list(cfg.sensors),
        "train_dr": cfg.agent.train_dr, "train_steps": cfg.steps, "eval_seed": seed,
        "seeds": {str(s): v for s, v in per_seed.items()}, "missing_seeds": loaded.missing,
        "training": training, "best_seed": best, "best_step": loaded.steps[best], "best_episodes": best_episodes,
        "protocols": out_protocols,
        "created": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "versions": {"vtjax": vtjax.__version__, "jax": jax.__version__},
        "_evaluator": ev,
    }


def merge_previous(record: dict, previous) -> dict:
    """Keeps protocols of an older evaluation.json that this one did not redo, when they were
    evaluated for the same best seed, step, episode count and evaluation seed."""
    if not isinstance(previous, dict) or not isinstance(previous.get("protocols"), dict):
        return record
    same = all(previous.get(k) == record[k] for k in ("best_seed", "best_step", "best_episodes", "eval_seed"))
    if not same:
        return record
    kept = {p: v for p, v in previous["protocols"].items() if p in PROTOCOLS and p not in record["protocols"]}
    merged = {p: (record["protocols"].get(p) or kept.get(p)) for p in PROTOCOLS
              if p in record["protocols"] or p in kept}
    return {**record, "protocols": merged}


# ---------------------------------------------------------------------- output

def csv_rows(record: dict) -> list[dict]:
    def row(protocol, seed, step, s, returns):
        return {"protocol": protocol, "seed": seed, "step": step, "episodes": s["episodes"],
                "return_mean": s["return_mean"], "return_std": s["return_std"], "success_rate": s["success_rate"],
                "contacts_mean": s["contacts_mean"], "returns": " ".join(f"{r:.4f}" for r in returns)}

    t = record["training"]
    pooled = [r for s in record["seeds"].values() for r in s["per_episode"]["return"]]
    steps = sorted({s["step"] for s in record["seeds"].values()})
    rows = [row("training", "all", "/".join(map(str, steps)), t, pooled)]
    rows += [row("training", seed, s["step"], s, s["per_episode"]["return"]) for seed, s in record["seeds"].items()]
    rows += [row(p, v["seed"], v["step"], v, v["per_episode"]["return"]) for p, v in record["protocols"].items()]
    return rows


def format_table(record: dict) -> str:
    rows = csv_rows(record)
    head = ("protocol", "seed", "step", "episodes", "return", "success", "contacts")
    body = [(PROTOCOL_LABELS.get(r["protocol"], r["protocol"]) if r["seed"] == "all" or r["protocol"] != "training"
             else "  seed", str(r["seed"]), str(r["step"]), str(r["episodes"]),
             f"{r['return_mean']:.2f} ± {r['return_std']:.2f}", f"{r['success_rate']:.2f}",
             f"{r['contacts_mean']:.1f}") for r in rows]
    widths = [max(len(x) for x in col) for col in zip(head, *body)]
    lines = [f"{record['task']} {record['agent']} ({'+'.join(record['sensors'])}), best seed {record['best_seed']}"]
    lines.append("  ".join(h.ljust(w) for h, w in zip(head, widths)))
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(x.ljust(w) for x, w in zip(r, widths)) for r in body]
    return "\n".join(lines)


def write_outputs(record: dict, out: pathlib.Path) -> pathlib.Path:
    csv_path = out.with_name(CSV_FILE) if out.name == EVALUATION_FILE else out.with_suffix(".csv")
    buf = io.StringIO()
    writer = csv.DictWriter(buf, CSV_COLUMNS)
    writer.writeheader()
    writer.writerows(csv_rows(record))
    write_json(out, record)
    write_atomic(csv_path, buf.getvalue())
    return csv_path


# ---------------------------------------------------------------------- main

def _check_args(args) -> tuple[list[str], str | None, pathlib.Path]:
    if args.protocol not in PROTOCOL_CHOICES:
        raise UsageError(f"unknown protocol {args.protocol!r}; valid protocols: {', '.join(PROTOCOL_CHOICES)}")
    protocols = list(PROTOCOLS) if args.protocol == "all" else [args.protocol]
    video_protocol = None
    if args.videos:
        if args.videos > args.best_episodes:
            raise UsageError(f"--videos {args.videos}: at most --best-episodes ({args.best_episodes}) episodes, "
                             "the ones the evaluation plays")
        video_protocol = args.video_protocol or ("same" if "same" in protocols else protocols[0])
        if video_protocol not in protocols:
            raise UsageError(f"--video-protocol {video_protocol!r}: choose one of the evaluated protocols "
                             f"({', '.join(protocols)})")
    elif args.video_protocol is not None and args.video_protocol not in PROTOCOLS:
        raise UsageError(f"unknown --video-protocol {args.video_protocol!r}; valid: {', '.join(PROTOCOLS)}")
    out = args.out if args.out is not None else args.run_dir / EVALUATION_FILE
    if out.is_dir():
        raise UsageError(f"--out {out} is a folder; give a file path such as {out / EVALUATION_FILE}")
    if args.out is not None and not out.parent.is_dir():
        raise UsageError(f"--out {out}: no folder {out.parent}")
    return protocols, video_protocol, out


def _run(argv) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    protocols, video_protocol, out = _check_args(args)
    t0 = time.perf_counter()
    loaded = load_run(args.run_dir)
    _log(f"{args.run_dir}: {loaded.config.task} {loaded.config.agent.variant}, seeds "
         f"{sorted(loaded.agents)} at steps {[loaded.steps[s] for s in sorted(loaded.agents)]}"
         + (f", no checkpoint for seeds {loaded.missing} (skipped)" if loaded.missing else "")
         + f"; loaded in {time.perf_counter() - t0:.1f} s")
    record = evaluate_run(loaded, protocols, args.episodes, args.best_episodes, args.seed)
    ev = record.pop("_evaluator")
    videos = []
    if args.videos:
        from vtjax.runs import videos as videos_lib

        best = record["best_seed"]
        keys = train.episode_keys(protocol_key(jax.random.key(args.seed), video_protocol), args.best_episodes)
        t1 = time.perf_counter()
        frames = videos_lib.rollout_frames(loaded.agents[best], ev.env_of(video_protocol), keys[:args.videos],
                                           camera_size=args.video_size)
        videos = [{**r, "protocol": video_protocol, "seed": best} for r in videos_lib.write_video_records(
            frames, args.run_dir, VIDEO_DIR, prefix=f"{video_protocol}_seed{best}", mp4=videos_lib.has_mp4())]
        _log(f"wrote {len(videos)} video(s) to {args.run_dir / VIDEO_DIR} ({time.perf_counter() - t1:.1f} s)")
    record["videos"] = videos
    try:
        previous = json.loads(out.read_text()) if out.is_file() else None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        _log(f"{out} was unreadable; replaced")
        previous = None
    if not videos and isinstance(previous, dict) and previous.get("best_seed") == record["best_seed"]:
        record["videos"] = previous.get("videos", [])
    record = merge_previous(record, previous)
    csv_path = write_outputs(record, out)
    print(format_table(record))
    _log(f"wrote {out} and {csv_path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit status (0 done, 2 bad input, 130 interrupted)."""
    enable_compilation_cache()
    return script_main(PROG, _run, argv, interrupted="interrupted; nothing written")


if __name__ == "__main__":
    sys.exit(main())
