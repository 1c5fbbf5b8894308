"""The report under a run's table: machine, versions, peak memory per section, and the run's
side-by-side ratios."""

from __future__ import annotations

import os
import platform

import jax

import vtjax
from vtjax.runs.record import versions as package_versions

from bench.agent import torch_available
from bench.common import _fmt
from bench.envs import POLICIES
from bench.rounds import spread


def versions() -> str:
    """The versions line: Python and the packages the rows depend on (torch where installed)."""
    v = package_versions()
    out = (f"python {v['python']}, jax {v['jax']} ({jax.default_backend()}), "
           f"mujoco {v['mujoco']}, flax {v['flax']}, optax {v['optax']}")
    ok, torch_version = torch_available()
    return out + (f", torch {torch_version}" if ok else "")


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    devices = ", ".join(sorted({d.device_kind for d in jax.devices()}))
    return f"{cpu}, {os.cpu_count()} cores, {len(jax.devices())} device(s): {devices}"


def memory_table(rows: list[dict]) -> str:
    out = ["| section | host peak MB | device peak MB |", "|---|---:|---:|"]
    for section in dict.fromkeys(r["section"] for r in rows):
        host = [r["host_mb"] for r in rows if r["section"] == section and r.get("host_mb") is not None]
        dev = [r["device_mb"] for r in rows if r["section"] == section and r.get("device_mb") is not None]
        out.append(f"| {section} | {_fmt(max(host) if host else None, ',.0f', '-')} "
                   f"| {_fmt(max(dev) if dev else None, ',.0f', '-')} |")
    return "\n".join(out)


def _best(rows, section: str, prefix: str):
    """The fastest row of `section` whose `what` starts with `prefix`."""
    ok = [r for r in rows if r["section"] == section and r["what"].startswith(prefix) and r.get("rate")]
    return max(ok, key=lambda r: r["rate"]) if ok else None


def _twins(rows: list[dict], section: str, prefix: str, twin: str):
    """(row, its twin) pairs of one section: the row named `twin` in place of `prefix`, same batch."""
    for r in rows:
        if r["section"] == section and r["what"].startswith(prefix) and r.get("rate"):
            other = [t for t in rows if t["what"] == r["what"].replace(prefix, twin, 1) and t["batch"] == r["batch"]
                     and t.get("rate")]
            if other:
                yield r, other[0]


def ratios(rows: list[dict]) -> list[str]:
    """The side-by-side ratios of this run: vtjax env (each task and policy, its fastest batch)
    vs robosuite, scripted vs random actions, the rounds' per-round ratios, flax update vs torch
    update and its FLOP rate against the dense-matmul row's."""
    lines = []
    env_rows = [r for r in rows if r["section"] == "env" and r.get("rate") and r.get("task")]

    def best(task, policy):
        mine = [r for r in env_rows if r["task"] == task and r["policy"] == policy]
        return max(mine, key=lambda r: r["rate"]) if mine else None

    cells = [(t, p) for t in vtjax.TASKS for p in POLICIES if best(t, p)]
    for variant, label in (("default", "with camera"), ("tuned", "with tuned camera")):
        for rs_env, own in (("Lift", None), ("Door", "door")):
            other = _best(rows, "robosuite", f"robosuite {rs_env} {variant}")
            for task, policy in cells if other else ():
                if own is None or task == own:
                    r = best(task, policy)
                    lines.append(f"vtjax env {task} ({policy} actions, carried, batch {r['batch']}) / robosuite "
                                 f"{rs_env} {label}: {r['rate'] / other['rate']:.1f}x ({r['rate']:,.0f} vs "
                                 f"{other['rate']:.1f} control steps/s)")
    for task in vtjax.TASKS:
        for b in sorted({r["batch"] for r in env_rows if r["task"] == task}):
            pair = {r["policy"]: r for r in env_rows if r["task"] == task and r["batch"] == b}
            if "random" in pair and "scripted" in pair:
                lines.append(f"vtjax env {task}, batch {b}: scripted / random actions "
                             f"{pair['scripted']['rate'] / pair['random']['rate']:.2f}x "
                             f"({pair['scripted']['rate']:,.0f} vs {pair['random']['rate']:,.0f} control steps/s)")
    for r in rows:
        for rs_env, values in (r.get("ratios") or {}).items() if r["section"] == "rounds" else ():
            m, lo, hi = spread(values)
            lines.append(f"rounds: vtjax env {r['task']} ({r['policy']} actions, carried, batch {r['batch']}) / "
                         f"robosuite {rs_env} with camera, timed in turn: median {m:.1f}x ({lo:.1f}-{hi:.1f}x "
                         f"over {len(values)} rounds)")
    for r, other in _twins(rows, "agent", "agent flax", "agent torch"):
        lines.append(f"{r['what'].removeprefix('agent flax ')} DrQ-v2 update, batch {r['batch']}: vtjax / "
                     f"torch {r['rate'] / other['rate']:.2f}x ({r['rate']:.2f} vs {other['rate']:.2f} updates/s)")
    matmul = next((r for r in rows if r["what"].startswith("agent matmul") and r.get("rate")), None)
    for r in rows if matmul else ():
        if r["what"].startswith("agent flax") and r.get("rate") and r.get("flops"):
            achieved = r["flops"] * r["rate"] / 1e9
            lines.append(f"{r['what'].removeprefix('agent flax ')} DrQ-v2 update, batch {r['batch']}: "
                         f"{achieved:.1f} GFLOP/s, {achieved / matmul['rate']:.0%} of this machine's dense float32 "
                         f"matmul rate ({matmul['rate']:.1f} GFLOP/s, {matmul['what'].removeprefix('agent matmul ')})")
    for whole in [r for r in rows if r["what"].startswith("agent flax") and r.get("rate")]:
        parts = [r for r in rows if r.get("part") and r.get("rate") and r["batch"] == whole["batch"]
                 and r["what"].endswith(whole["what"].removeprefix("agent flax "))]
        if parts:
            total = sum(1 / r["rate"] for r in parts)
            lines.append(f"{whole['what'].removeprefix('agent flax ')} DrQ-v2 update, batch {whole['batch']}, its parts alone: "
                         + ", ".join(f"{r['part']} {1e3 / r['rate']:.0f} ms ({1 / r['rate'] / total:.0%})" for r in parts)
                         + f"; together {1e3 * total:.0f} ms against {1e3 / whole['rate']:.0f} ms for the whole update")
    for r, other in _twins(rows, "distill", "distill bc", "distill rl"):
        lines.append(f"{r['what'].removeprefix('distill bc ')} student update's speed / RL update's, batch {r['batch']}: "
                     f"{r['rate'] / other['rate']:.2f}x ({1000 / r['rate']:.0f} vs {1000 / other['rate']:.0f} ms "
                     "per update)")
    return lines


