"""Train one variant on one task and record its learning curve (CSV) and evaluations (JSON).

A lean companion of run.py for accelerator runs: no checkpoints or videos, one line per
chunk on stdout, results written as they come so a run cut short still leaves its curve.

    python experiments/learning_curve.py --task tactile_reach --agent mp_drqv2_tac_gate \\
        --steps 100000 --num-envs 16 --out experiments/results/tactile_reach/mp_drqv2_tac_gate
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

import vtjax  # noqa: E402,F401  (CPU XLA flags before jax starts)
import jax  # noqa: E402
import numpy as np  # noqa: E402

from vtjax.agents import make_config  # noqa: E402
from vtjax.agents.config import VARIANTS  # noqa: E402
from vtjax.train import TrainConfig, evaluate, make_train  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=vtjax.TASKS, default="tactile_reach")
    p.add_argument("--agent", choices=tuple(VARIANTS), default="mp_drqv2")
    p.add_argument("--sensors", default="camera,tactile,proprio")
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--chunk-steps", type=int, default=125, help="iterations per compiled chunk")
    p.add_argument("--eval-every", type=int, default=10_000)
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=pathlib.Path, required=True)
    p.add_argument("--protocol-episodes", type=int, default=10,
                   help="after training, episodes of the final agent under each evaluation protocol "
                        "(Same, DR Dynamics, DR Visual), written to protocol.json; 0 skips (default: 10)")
    args = p.parse_args(argv)
    if args.steps <= 0 or args.num_envs <= 0 or args.protocol_episodes < 0:
        p.error("--steps and --num-envs must be positive, --protocol-episodes not negative")
    if args.out.exists() and any(args.out.iterdir()):
        p.error(f"{args.out} exists and is not empty; choose another --out")
    args.out.mkdir(parents=True, exist_ok=True)

    agent = make_config(args.agent, num_train_steps=args.steps)
    cfg = TrainConfig(task=args.task, sensors=tuple(args.sensors.split(",")), agent=agent, num_envs=args.num_envs,
                      chunk_steps=args.chunk_steps, eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                      seed=args.seed)
    (args.out / "config.json").write_text(json.dumps({"argv": sys.argv, "device": str(jax.devices()[0]),
                                                      "jax": jax.__version__, **vars(args), "out": str(args.out)},
                                                     indent=2, default=str))
    trainer = make_train(cfg)
    key = jax.random.key(args.seed)
    ts = trainer.init(key)
    per_chunk = cfg.chunk_steps * cfg.num_envs
    n_chunks = -(-args.steps // per_chunk)
    evals = []
    t_start = time.perf_counter()
    with open(args.out / "metrics.csv", "w", newline="") as f:
        writer = None
        next_eval = 0
        for i in range(n_chunks):
            t0 = time.perf_counter()
            ts, summary = trainer.train_chunk(ts)
            summary = {k: float(v) for k, v in jax.device_get(summary).items()}
            dt = time.perf_counter() - t0
            step = int(ts.step)
            row = {"step": step, "wall_s": round(time.perf_counter() - t_start, 2), "chunk_s": round(dt, 3),
                   "env_steps_per_s": per_chunk / dt, "updates_per_s": summary["updates"] / dt, **summary}
            if step >= next_eval or i == n_chunks - 1:
                result = jax.device_get(trainer.evaluate(ts.agent, jax.random.fold_in(key, step)))
                row.update(eval_return=float(np.mean(result["return"])), eval_return_std=float(np.std(result["return"])),
                           eval_success=float(np.mean(result["success"])),
                           eval_contacts=float(np.mean(result["contacts"])))
                evals.append({"step": step, **{k: np.asarray(v).tolist() for k, v in result.items()}})
                (args.out / "eval.json").write_text(json.dumps(evals, indent=1))
                next_eval += cfg.eval_every
            if writer is None:
                names = list(row) + [k for k in ("eval_return", "eval_return_std", "eval_success", "eval_contacts")
                                     if k not in row]
                writer = csv.DictWriter(f, fieldnames=names)
                writer.writeheader()
            writer.writerow(row)
            f.flush()
            print(f"step {step:>7} | {row['env_steps_per_s']:7.0f} steps/s | {row['updates_per_s']:6.0f} upd/s | "
                  f"train ret {summary['train_episode_return']:7.2f} | eval {row.get('eval_return', float('nan')):7.2f}",
                  flush=True)
    if args.protocol_episodes:
        protocol = evaluate_protocols(trainer, ts.agent, jax.random.fold_in(key, 10**9), args.protocol_episodes)
        protocol.update(step=int(ts.step), seed=args.seed, wall_s=round(time.perf_counter() - t_start, 1))
        (args.out / "protocol.json").write_text(json.dumps(protocol, indent=1))
        print("protocol: " + ", ".join(f"{k} {v['mean']:.1f} +- {v['std']:.1f}" for k, v in protocol.items()
                                       if isinstance(v, dict)), flush=True)
    return 0


PROTOCOLS = {"same": None, "dr_dynamics": "dynamics", "dr_visual": "visual"}


def evaluate_protocols(trainer, agent, key, episodes: int) -> dict:
    """The final agent under Same, DR Dynamics and DR Visual: per-episode arrays and mean/std."""
    out = {}
    for name, dr in PROTOCOLS.items():
        env = trainer.env.with_dr(dr)
        run = jax.jit(lambda a, k, env=env: evaluate(a, env, k, episodes))
        r = jax.device_get(run(agent, key))
        out[name] = {"mean": float(np.mean(r["return"])), "std": float(np.std(r["return"])),
                     "success_rate": float(np.mean(r["success"])), "contacts_mean": float(np.mean(r["contacts"])),
                     "episodes": episodes, **{k: np.asarray(v).tolist() for k, v in r.items()}}
    return out


if __name__ == "__main__":
    raise SystemExit(main())
