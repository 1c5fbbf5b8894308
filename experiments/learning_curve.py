"""Train one variant on one task and record its learning curve (CSV) and evaluations (JSON).

A lean companion of run.py for accelerator runs: no checkpoints or videos, one line per
chunk on stdout, results written as they come so a run cut short still leaves its curve.

    python experiments/learning_curve.py --task tactile_reach --agent mp_drqv2_tac_gate \\
        --steps 100000 --num-envs 16 --out experiments/results/tactile_reach/mp_drqv2_tac_gate

The folder gets config.json (arguments and the resolved config), metrics.csv (one row per
chunk), eval.json (every evaluation's episodes), policy.npz (the encoder and actor of the
newest evaluation, replaced at each one) and, after the last step, protocol.json (the final
agent under Same, DR Dynamics and DR Visual). A run cut short (a GPU taken back, a time limit)
still has its policy.npz, and its protocol can then be evaluated anywhere, a CPU included:

    python experiments/learning_curve.py --protocol-of experiments/results/tactile_reach/mp_drqv2_seed1

That writes protocol.json for the policy's step with the same episode keys as the run itself
would have used. Exit status 2 on bad input, with nothing in an existing folder changed.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import pathlib
import sys
import time

import vtjax  # noqa: F401  (CPU XLA flags before jax starts)
import jax
import numpy as np

from vtjax import checkpoint as ckpt
from vtjax.cli import UsageError, parse_set, write_atomic
from vtjax.loop import PROTOCOL_KEY, evaluate_protocols
from vtjax.runfolders import EVAL_FILE, METRICS_CSV, PROTOCOL_FILE
from vtjax.agents import drqv2, make_config
from vtjax.agents.config import VARIANTS
from vtjax.train import (MULTI_SEED_LAYOUTS, TrainConfig, check_config, make_multi_seed,
                         make_train, replay_slots)

RESOLVED = "resolved_config"  # config.json's TrainConfig as a dict ("config" would mark a run.py folder)


class _Formatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """The docstring as written, and every flag's default in its help."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="learning_curve.py", description=__doc__, formatter_class=_Formatter)
    p.add_argument("--task", choices=vtjax.TASKS, default="tactile_reach", help="the task")
    p.add_argument("--agent", choices=tuple(VARIANTS), default="mp_drqv2", help="the agent variant (Table I)")
    p.add_argument("--sensors", default="camera,tactile,proprio", help="comma-separated observation sensors")
    p.add_argument("--steps", type=int, default=100_000, help="agent steps (all envs together)")
    p.add_argument("--num-envs", type=int, default=16, help="environments stepped in parallel")
    p.add_argument("--chunk-steps", type=int, default=125, help="iterations (one step of every env) per compiled chunk")
    p.add_argument("--eval-every", type=int, default=10_000, help="agent steps between evaluations")
    p.add_argument("--eval-episodes", type=int, default=5, help="episodes per evaluation (mean action)")
    p.add_argument("--seed", type=int, default=0, help="the run's seed (the first seed with --seeds)")
    p.add_argument("--seeds", type=int, default=1,
                   help="train seeds SEED .. SEED+N-1 in one program; --out must then contain '{seed}'")
    p.add_argument("--layout", choices=MULTI_SEED_LAYOUTS, default="interleaved",
                   help="how --seeds share the device (vtjax.train.make_multi_seed)")
    p.add_argument("--image-size", type=int, default=TrainConfig.image_size,
                   help="camera and tactile image side in pixels")
    p.add_argument("--horizon", type=int, default=TrainConfig.horizon, help="control steps per episode")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one agent or train field, as run.py's --set (e.g. batch_size=64); repeatable")
    p.add_argument("--out", type=pathlib.Path, help="the run folder (new or empty); required unless --protocol-of")
    p.add_argument("--protocol-episodes", type=int, default=10,
                   help="after training, episodes of the final agent under each evaluation protocol "
                        "(Same, DR Dynamics, DR Visual), written to protocol.json; 0 skips")
    p.add_argument("--protocol-of", type=pathlib.Path, metavar="RUN_DIR",
                   help="train nothing: evaluate the protocols of RUN_DIR's policy.npz (a finished or cut-short "
                        "run of this script) and write RUN_DIR/protocol.json")
    return p


def main(argv=None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    if args.protocol_episodes < 0:
        p.error(f"--protocol-episodes must not be negative, got {args.protocol_episodes}")
    if args.protocol_of is not None:
        if args.protocol_episodes == 0:
            p.error("--protocol-of needs --protocol-episodes of at least 1")
        return protocol_of(p, args.protocol_of, args.protocol_episodes)
    if args.out is None:
        p.error("--out RUN_DIR is required (or --protocol-of RUN_DIR)")
    if args.steps <= 0:
        p.error(f"--steps must be positive, got {args.steps}")
    if args.seeds <= 0:
        p.error(f"--seeds must be positive, got {args.seeds}")
    if args.seeds > 1 and "{seed}" not in str(args.out):
        p.error(f"--seeds {args.seeds} writes one folder per seed: --out must contain '{{seed}}', got {args.out}")
    try:
        overrides = parse_set(args.set)
        agent = ckpt.agent_from_dict(overrides["agent"], base=make_config(args.agent, num_train_steps=args.steps))
        cfg = TrainConfig(task=args.task, sensors=tuple(args.sensors.split(",")), agent=agent,
                          **{"num_envs": args.num_envs, "chunk_steps": args.chunk_steps, "eval_every": args.eval_every,
                             "eval_episodes": args.eval_episodes, "seed": args.seed, "image_size": args.image_size,
                             "horizon": args.horizon, **overrides["train"]})
        check_config(cfg)
    except (UsageError, ValueError) as e:
        p.error(str(e))
    seeds = list(range(cfg.seed, cfg.seed + args.seeds))
    outs = [pathlib.Path(str(args.out).replace("{seed}", str(s))) for s in seeds]
    for out in outs:
        if out.exists() and any(out.iterdir()):
            p.error(f"{out} exists and is not empty; choose another --out")
    resolved = {k: getattr(cfg, k) for k in ("num_envs", "chunk_steps", "eval_every", "eval_episodes",
                                              "image_size", "horizon")}  # the flags as --set left them
    cfgs = [dataclasses.replace(cfg, seed=s) for s in seeds]
    for out, c in zip(outs, cfgs):
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps({"argv": sys.argv, "device": str(jax.devices()[0]),
                                                     "jax": jax.__version__, **vars(args), **resolved, "seed": c.seed,
                                                     "steps": c.steps, "out": str(out),
                                                     RESOLVED: ckpt.config_to_dict(c)},
                                                    indent=2, default=str))
    trainer = make_train(cfg)
    print(f"replay: {cfg.num_envs * replay_slots(cfg):,} transitions per seed (agent.replay_capacity "
          f"{cfg.agent.replay_capacity:,} or what {cfg.steps:,} steps write, whichever is less)", flush=True)
    keys = [jax.random.key(s) for s in seeds]
    if len(seeds) == 1:
        ts, chunk = trainer.init(keys[0]), trainer.train_chunk
        # Committed as run.py commits its state: the same lowered program, so a compilation cache hit.
        ts = jax.device_put(ts, jax.tree.map(lambda x: x.sharding, ts))
        evaluate_all = lambda agents, ks: [trainer.evaluate(agents, ks[0])]  # noqa: E731
        agent_of = lambda agents, i: agents  # noqa: E731
    else:
        multi = make_multi_seed(trainer, len(seeds), args.layout)
        ts, chunk = multi.init(jax.numpy.stack(keys)), multi.train_chunk
        agent_of = lambda agents, i: jax.tree.map(lambda x: x[i], agents)  # noqa: E731
        evaluate_all = lambda agents, ks: [agent_of(r, i) for r in [multi.evaluate(agents, jax.numpy.stack(ks))]  # noqa: E731
                                           for i in range(len(ks))]
    per_chunk = cfg.chunk_steps * cfg.num_envs
    n_chunks = -(-cfg.steps // per_chunk)
    evals = [[] for _ in seeds]
    t_start = time.perf_counter()
    files = [open(out / METRICS_CSV, "w", newline="") for out in outs]
    writers = [None for _ in seeds]
    next_eval = 0
    try:
        for i in range(n_chunks):
            t0 = time.perf_counter()
            ts, summary = chunk(ts)
            summary = jax.device_get(summary)
            dt = time.perf_counter() - t0
            step = int(np.max(np.asarray(ts.step)))
            due = step >= next_eval or i == n_chunks - 1
            if due:
                # the policy alone, as --protocol-of reads it back: the same program, the same numbers
                policies = drqv2.policy_only(ts.agent)
                results = jax.device_get(evaluate_all(policies, [jax.random.fold_in(k, step) for k in keys]))
                next_eval += cfg.eval_every
            for j, (out, f) in enumerate(zip(outs, files)):
                own = {k: float(np.asarray(v).reshape(-1)[j if len(seeds) > 1 else 0]) for k, v in summary.items()}
                row = {"step": step, "wall_s": round(time.perf_counter() - t_start, 2), "chunk_s": round(dt, 3),
                       "env_steps_per_s": per_chunk / dt, "updates_per_s": own["updates"] / dt, **own}
                if due:
                    result = results[j]
                    row.update(eval_return=float(np.mean(result["return"])),
                               eval_return_std=float(np.std(result["return"])),
                               eval_success=float(np.mean(result["success"])),
                               eval_contacts=float(np.mean(result["contacts"])))
                    evals[j].append({"step": step, **{k: np.asarray(v).tolist() for k, v in result.items()}})
                    (out / EVAL_FILE).write_text(json.dumps(evals[j], indent=1))
                    ckpt.save_policy(out / ckpt.POLICY_FILE, agent_of(policies, j), step)
                if writers[j] is None:
                    names = list(row) + [k for k in ("eval_return", "eval_return_std", "eval_success", "eval_contacts")
                                         if k not in row]
                    writers[j] = csv.DictWriter(f, fieldnames=names)
                    writers[j].writeheader()
                writers[j].writerow(row)
                f.flush()
                print(f"seed {seeds[j]} step {step:>7} | {row['env_steps_per_s']:7.0f} steps/s | "
                      f"{row['updates_per_s']:6.0f} upd/s | train ret {own['train_episode_return']:7.2f} | "
                      f"eval {row.get('eval_return', float('nan')):7.2f}", flush=True)
    finally:
        for f in files:
            f.close()
    if args.protocol_episodes:
        for j, (out, s) in enumerate(zip(outs, seeds)):
            protocol = evaluate_protocols(trainer, drqv2.policy_only(agent_of(ts.agent, j)),
                                          jax.random.fold_in(keys[j], PROTOCOL_KEY), args.protocol_episodes)
            protocol.update(step=int(np.asarray(ts.step).reshape(-1)[j]), seed=s,
                            wall_s=round(time.perf_counter() - t_start, 1))
            _write_protocol(out, protocol)
    return 0


def protocol_of(p: argparse.ArgumentParser, run_dir: pathlib.Path, episodes: int) -> int:
    """--protocol-of: RUN_DIR/protocol.json from RUN_DIR/policy.npz, with the run's own protocol keys."""
    target = run_dir / PROTOCOL_FILE
    if target.exists():
        p.error(f"{target} exists; move it away to evaluate the protocols again")
    try:
        record = json.loads((run_dir / "config.json").read_text())
        if not isinstance(record, dict) or not isinstance(record.get(RESOLVED), dict):
            raise ValueError(f'no "{RESOLVED}" object (a folder written without a policy has none)')
        cfg = ckpt.config_from_dict(record[RESOLVED])
    except FileNotFoundError:
        p.error(f"{run_dir} is not a learning_curve.py run folder: no config.json")
    except (OSError, ValueError, TypeError) as e:
        p.error(f"cannot read {run_dir / 'config.json'}: {e}")
    if not (run_dir / ckpt.POLICY_FILE).is_file():
        p.error(f"no policy file {run_dir / ckpt.POLICY_FILE} (a folder written without a policy has none)")
    trainer = make_train(cfg)
    key = jax.random.key(cfg.seed)
    try:
        agent, step = ckpt.load_policy(run_dir / ckpt.POLICY_FILE, jax.eval_shape(trainer.init, key).agent)
    except ckpt.CheckpointError as e:
        p.error(str(e))
    print(f"{run_dir}: policy of step {step}, {episodes} episodes under each protocol", flush=True)
    t_start = time.perf_counter()
    protocol = evaluate_protocols(trainer, agent, jax.random.fold_in(key, PROTOCOL_KEY), episodes)
    protocol.update(step=step, seed=cfg.seed, wall_s=round(time.perf_counter() - t_start, 1),
                    source=f"{ckpt.POLICY_FILE} (learning_curve.py --protocol-of)")
    _write_protocol(run_dir, protocol)
    return 0


def _write_protocol(run_dir: pathlib.Path, protocol: dict) -> None:
    write_atomic(run_dir / PROTOCOL_FILE, json.dumps(protocol, indent=1))
    print("protocol: " + ", ".join(f"{k} {v['mean']:.1f} +- {v['std']:.1f}" for k, v in protocol.items()
                                   if isinstance(v, dict)), flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
