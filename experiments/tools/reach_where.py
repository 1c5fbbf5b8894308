"""Where a TactileReach policy puts its palm: which of the cylinder's three features the pad
touches, how close it comes to each, and where it ends.

    python experiments/tools/reach_where.py experiments/results/tactile_reach/state --episodes 10
    python experiments/tools/reach_where.py RUN_DIR --seed 1 --out where.json

TactileReach's target feature can be told apart only by touch: its place on the cylinder's top
face follows the cylinder's random yaw, which the camera cannot see on three small features of
the cylinder's colour. A state policy (its object state holds the target's position) can go
straight to it; a pixel policy can only find it by touching. This measures which one a policy
does. The run's seed (default: the best final evaluation, `folders.best_seed`) plays
--episodes Same-protocol episodes with the mean action (the episode keys of
`vtjax.train.evaluate` from --key); for each episode and feature it records whether the pad
pressed into the feature (deeper than 0.1 mm: the success test's depth), the closest pad-to-feature
distance, and at the last step the distances from the pad to the target, to the nearest other
feature and to the top face's centre. Prints one JSON object (--out writes it too).
Exit status 2, with nothing written, for a run that is not TactileReach's or cannot be loaded.
"""

from __future__ import annotations

import json
import pathlib
import sys

import vtjax  # noqa: F401 - sets CPU XLA flags before jax starts

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from vtjax.cli import Parser, UsageError, count, script_main
from vtjax.envs import scenes
from vtjax.envs.base import PAD_CONTACT_DEPTH
from vtjax.runs.checkpoint import CheckpointError
from vtjax.runs.files import write_json
from vtjax.runs.folders import best_final_seed
from vtjax.runs.policy import load_agent
from vtjax.runs.record import read_record
from vtjax.train import episode_keys, rollout

PROG = "reach_where.py"


def parser() -> Parser:
    p = Parser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", type=pathlib.Path, metavar="RUN_DIR", help="a TactileReach run folder")
    p.add_argument("--seed", type=count(0), default=None, help="the seed to play (default: the best final evaluation)")
    p.add_argument("--episodes", type=count(1), default=10, help="episodes (default: 10)")
    p.add_argument("--key", type=count(0), default=0, help="PRNG seed of the episodes (default: 0)")
    p.add_argument("--out", type=pathlib.Path, default=None, help="also write the JSON here")
    return p


def measure(task, data) -> dict:
    """Per env step: pad-to-feature distances and presses (one per feature), and where the pad
    is relative to the top face's centre."""
    m = task.mj_model
    sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"target_{f}") for f in scenes.REACH_FEATURES]
    pad = data.site_xpos[task.pad_site]
    dist = jnp.stack([jnp.linalg.norm(pad - data.site_xpos[s]) for s in sites])
    press = jnp.stack([task.geom_contact(data, task.pad_geoms, (g,), PAD_CONTACT_DEPTH) for g in task.feature_geoms])
    centre = data.mocap_pos[task.mocap_id] + jnp.array([0.0, 0.0, scenes.REACH_CYLINDER_HALF_HEIGHT])
    return {"distance": dist, "press": press, "centre": jnp.linalg.norm(pad - centre)}


def where(agent, env, key: jax.Array, episodes: int) -> dict:
    """`vtjax.train.evaluate`'s episodes, with `measure` at every step (arrays [steps, episodes, ...])."""
    task = env.unwrapped
    state, steps = rollout(agent, env, jax.vmap(env.reset)(episode_keys(key, episodes)),
                           lambda states: jax.vmap(lambda d: measure(task, d))(states.data))
    return {**steps, "success": state.metrics["success_any"], "return": state.metrics["return"]}


def summarise(steps: dict, target: str) -> dict:
    """The JSON report of `where`'s arrays."""
    dist, press = np.asarray(steps["distance"]), np.asarray(steps["press"])  # [T, N, 3]
    t = scenes.REACH_FEATURES.index(target)
    others = [i for i in range(len(scenes.REACH_FEATURES)) if i != t]
    touched = press.any(axis=0)  # [N, 3]
    per_feature = {f: {"episodes_pressed": float(touched[:, i].mean()), "closest_m": float(dist[:, :, i].min(0).mean()),
                       "steps_pressed": float(press[:, :, i].sum(0).mean())}
                   for i, f in enumerate(scenes.REACH_FEATURES)}
    return {"episodes": int(dist.shape[1]), "target": target,
            "success_rate": float(np.asarray(steps["success"]).mean()),
            "return_mean": float(np.asarray(steps["return"]).mean()),
            "features": per_feature,
            "episodes_pressing_another_feature_first": float(np.mean(
                [_first(press[:, n], t) not in (None, t) for n in range(press.shape[1])])),
            "final_m": {"target": float(dist[-1, :, t].mean()),
                        "nearest_other": float(dist[-1][:, others].min(1).mean()),
                        "top_centre": float(np.asarray(steps["centre"])[-1].mean())}}


def _first(press_n: np.ndarray, target: int) -> int | None:
    """The feature an episode's pad pressed first (the target where several start together)."""
    for row in press_n:
        if row.any():
            return target if row[target] else int(np.argmax(row))
    return None


def _main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        rec = read_record(args.run_dir)
    except CheckpointError as e:
        raise UsageError(str(e)) from None
    if rec.config.task != "tactile_reach":
        raise UsageError(f"{args.run_dir} is a {rec.config.task} run; this measures tactile_reach runs")
    if args.out is not None and not args.out.absolute().parent.is_dir():
        raise UsageError(f"--out {args.out}: no folder {args.out.absolute().parent}")
    seed = best_final_seed(args.run_dir, rec.seeds) if args.seed is None else args.seed
    try:
        loaded = load_agent(args.run_dir, seed=seed)
    except CheckpointError as e:
        raise UsageError(str(e)) from None
    env = loaded.trainer.eval_env
    steps = jax.device_get(jax.jit(lambda a, k: where(a, env, k, args.episodes))(loaded.agent, jax.random.key(args.key)))
    report = {"run": str(args.run_dir), "seed": seed, "step": loaded.step, "sensors": list(rec.config.sensors),
              **summarise(steps, env.unwrapped.target)}
    print(json.dumps(report, indent=2))
    if args.out is not None:
        write_json(args.out, report)
    return 0


def main(argv=None) -> int:
    return script_main(PROG, _main, argv)


if __name__ == "__main__":
    sys.exit(main())
