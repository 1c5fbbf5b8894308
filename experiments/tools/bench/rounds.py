"""The rounds section: robosuite's camera envs and each task's full env timed in turn, round
after round, so that the two rates of each ratio come from the same minutes of the machine.

A VM's speed can drift between runs and within one; rows timed minutes apart then carry
that drift into their ratio. Here every round times robosuite Lift (default camera), each
task's carried env, then robosuite Door, and a ratio is taken per round before its median.
"""

from __future__ import annotations

import json
import statistics
import subprocess
from typing import Callable

import jax

import vtjax

from bench.common import FULL_SENSORS, STEPS_PER_CALL, alternate
from bench.envs import ENV_PREFIX, policy_actions, prepare, rollout, start, window
from bench.robosuite import _failed, bench_robosuite, ensure_robosuite_venv

# The robosuite env each task is compared with, besides Lift (the target's baseline).
OWN_ROBOSUITE = {"door": "Door"}


def spread(values: list[float]) -> tuple[float, float, float]:
    """(median, min, max)."""
    return statistics.median(values), min(values), max(values)


def round_ratios(mine: list[float], theirs: list[float]) -> list[float]:
    """Per-round ratios of two rate lists of one run of `alternate`."""
    if len(mine) != len(theirs) or not mine:
        raise ValueError(f"rounds differ: {len(mine)} against {len(theirs)}")
    return [a / b for a, b in zip(mine, theirs)]


def _env_window(task: str, policy: str, batch: int, size: int, seconds: float) -> Callable[[], float]:
    """A window of `task`'s full env under `policy`, compiled and warmed up now, each later call
    carried on from where the last ended: control steps/s of that window."""
    env = vtjax.make(task, sensors=FULL_SENSORS, image_size=size)
    act = policy_actions(env, policy)
    compiled, _, carry = prepare(lambda c: rollout(env.batch_step, act)(c)[0], start(env, batch))
    state = {"carry": carry}

    def timed() -> float:
        per_call, _, state["carry"] = window(compiled, state["carry"], seconds)
        return batch * STEPS_PER_CALL / per_call

    return timed


def _rows(rates: dict[str, list[float]], meta: dict[str, dict]) -> list[dict]:
    """One row per window: its median rate, the rates of its rounds, and (for vtjax rows) the
    median and range of its per-round ratios against robosuite."""
    rows = []
    for name, values in rates.items():
        median, lo, hi = spread(values)
        about = meta[name].get("about")
        row = dict({k: v for k, v in meta[name].items() if k != "about"}, what=f"rounds: {name}", rate=median,
                   rates=values, unit="control steps/s", compile_s=None, host_mb=None, device_mb=None)
        note = (f"{about}; " if about else "") + f"median of {len(values)} rounds ({lo:,.1f}-{hi:,.1f}): "
        note += ", ".join(f"{v:,.1f}" for v in values)
        task = meta[name].get("task")
        for rs_env in ("Lift", OWN_ROBOSUITE.get(task)) if task else ():
            baseline = f"robosuite {rs_env} default"
            if baseline in rates:
                row.setdefault("ratios", {})[rs_env] = round_ratios(values, rates[baseline])
                m, a, b = spread(row["ratios"][rs_env])
                note += f"; / robosuite {rs_env}: {m:.1f}x ({a:.1f}-{b:.1f}x)"
        rows.append(dict(row, note=note))
    return rows


def run(runner, args) -> None:
    try:
        py = ensure_robosuite_venv(args.robosuite_venv)
    except (OSError, RuntimeError) as exc:
        runner.run("rounds", "rounds: robosuite (venv)", 1, _failed, exc)
        return
    batch, size, seconds = max(args.batches), args.image_size, args.seconds
    windows, meta = {}, {}

    def robosuite_window(env_name: str) -> None:
        name = f"robosuite {env_name} default"
        meta[name] = {"batch": 1}

        def timed() -> float:
            out = bench_robosuite(py, env_name, "default", size, seconds)
            meta[name]["about"] = out["note"]  # its camera, robosuite and mujoco versions, GL backend
            return out["rate"]

        windows[name] = timed

    if "Lift" in args.robosuite_envs:
        robosuite_window("Lift")
    for task in args.tasks:
        for policy in args.policies:
            name = f"{ENV_PREFIX} {size}px {task}, {policy}"
            print(f"compiling {name} at batch {batch} ...", flush=True)
            windows[name] = _env_window(task, policy, batch, size, seconds)
            meta[name] = {"batch": batch, "task": task, "policy": policy}
    for env_name in args.robosuite_envs:
        if env_name != "Lift":
            robosuite_window(env_name)
    try:
        rates = alternate(windows, args.rounds)
    except (RuntimeError, OSError, subprocess.TimeoutExpired, json.JSONDecodeError) as exc:
        # the external baseline failed mid-run: one failed row, no half-made ratios
        runner.run("rounds", "rounds: robosuite", 1, _failed, exc)
        return
    jax.clear_caches()  # the compiled envs' memory goes before any later section
    for row in _rows(rates, meta):
        runner.run("rounds", row["what"], row["batch"], lambda r=row: r)
