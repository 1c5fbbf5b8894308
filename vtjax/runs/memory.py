"""Whether a run's train state fits the device, known before anything is allocated.

    template = jax.eval_shape(trainer.init, key)
    est = check_memory(template, cfg)                  # RunError if the replay cannot fit
    gb(est["state"]), est["available"], est["source"]
"""

from __future__ import annotations

import math
import pathlib

import jax
import numpy as np

from vtjax.agents import replay as replay_lib
from vtjax.config import TrainConfig
from vtjax.runs.checkpoint import abstract
from vtjax.runs.errors import RunError


def nbytes(tree) -> int:
    """Bytes of the arrays of a tree of arrays or ShapeDtypeStructs (PRNG keys as their data)."""
    return sum(math.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(abstract(tree)))


def available_memory(device) -> tuple[int | None, str]:
    """(free bytes, where from) of `device`: on a CPU the host's MemAvailable, on an
    accelerator its allocator's limit minus what is in use; (None, why) if unknown."""
    if device.platform == "cpu":
        try:
            for line in pathlib.Path("/proc/meminfo").read_text().splitlines():
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024, "host RAM (MemAvailable in /proc/meminfo)"
        except (OSError, ValueError, IndexError):
            pass
        return None, "unknown (no /proc/meminfo)"
    try:
        stats = device.memory_stats() or {}
    except Exception:  # some backends do not implement it
        stats = {}
    if "bytes_limit" in stats:
        return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0)), f"{device} (memory_stats)"
    return None, f"unknown ({device} reports no memory_stats)"


def gb(n: float) -> str:
    return f"{n / 1e9:.2f} GB"


def check_memory(template, cfg: TrainConfig, device=None) -> dict:
    """RunError when the train state (replay first) cannot fit the device, before anything
    is allocated; returns the estimate {"state", "replay", "per_transition", "capacity",
    "eval", "available", "source"}.

    `template`: the train state's shapes (jax.eval_shape of trainer.init). The replay's share
    is replay.bytes_per_transition x its capacity; evaluation adds eval_episodes env states."""
    device = device or jax.devices()[0]
    state = nbytes(template)
    est = {"state": state, "replay": 0, "per_transition": None, "capacity": None, "eval": 0}
    buffer = getattr(template, "buffer", None)
    if buffer is not None and hasattr(buffer, "frames"):
        n, c = buffer.reward.shape[:2]
        spec = {k: jax.ShapeDtypeStruct(v.shape[2:], v.dtype) for k, v in buffer.frames.items()}
        est["per_transition"] = replay_lib.bytes_per_transition(spec, buffer.action.shape[-1])
        est["capacity"] = n * c
        est["replay"] = est["per_transition"] * est["capacity"]
    env_state = getattr(template, "env_state", None)
    if env_state is not None:  # evaluation runs eval_episodes envs (and frame stacks) beside the state
        per_env = (nbytes(env_state) + nbytes(getattr(template, "frames", {}))) / cfg.num_envs
        est["eval"] = int(per_env * cfg.eval_episodes)
    available, source = available_memory(device)
    est["available"], est["source"] = available, source
    needed = state + est["eval"]
    if available is not None and needed > available:
        if est["per_transition"]:
            rest = needed - est["replay"]
            fit = max(0, (available - rest) // est["per_transition"])
            raise RunError(
                f"the replay does not fit in memory: it needs {est['replay']:,} bytes ({gb(est['replay'])}: "
                f"{est['per_transition']:,} bytes per transition x {est['capacity']:,} transitions, "
                f"replay_capacity={cfg.agent.replay_capacity}), {needed:,} bytes ({gb(needed)}) with the rest of the "
                f"train state and evaluation, but {available:,} bytes ({gb(available)}) are available in {source}; "
                f"lower agent.replay_capacity (about {fit:,} fit) or image_size")
        raise RunError(f"the train state does not fit in memory: it needs {needed:,} bytes ({gb(needed)}), but "
                         f"{available:,} bytes ({gb(available)}) are available in {source}")
    return est


__all__ = ["available_memory", "check_memory", "gb", "nbytes"]
