"""What stops a run between chunks: a signal (StopFlag, then Stopped) and the NaN guard
(NonFinite).

    stop = StopFlag("run.py"); stop.install()         # SIGINT / SIGTERM set stop.signum
    bad = first_nonfinite({0: summary}, ts.agent)      # (seed, what) or None
"""

from __future__ import annotations

import os
import pathlib
import signal
import threading

import jax
import jax.numpy as jnp
import numpy as np


class StopFlag:
    """Set by SIGINT/SIGTERM: the loop finishes its chunk, saves a checkpoint and stops.

    The handler only records the signal (and writes one line with os.write, which is safe in
    a handler); a second signal raises KeyboardInterrupt: stop at once, without a checkpoint.
    """

    def __init__(self, prog: str = "vtjax"):
        self.signum: int | None = None
        self.prog = prog  # the name the notice starts with

    def handler(self, signum, frame):
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        name = signal.Signals(signum).name
        try:
            os.write(2, f"\n{self.prog}: {name} received: finishing the current chunk, then saving a checkpoint "
                        f"(send it again to stop at once)\n".encode())
        except OSError:
            pass

    def install(self) -> dict:
        """Installs the handler for SIGINT and SIGTERM (main thread only); returns the old ones."""
        if threading.current_thread() is not threading.main_thread():
            return {}
        old = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, self.handler)
        return old


class Stopped(Exception):
    """A signal stopped the run after a checkpoint (exit status 128 + signum)."""

    def __init__(self, signum: int, step: int | None, checkpoint: pathlib.Path | None):
        super().__init__(signal.Signals(signum).name)
        self.signum, self.step, self.checkpoint = signum, step, checkpoint
        self.out: pathlib.Path | None = None  # the run folder, set by `run`
        self.written = False  # whether `run` had written the folder's config.json (a resume is possible)


class NonFinite(Exception):
    """The NaN guard stopped the run (exit status 3)."""


def _float_leaves(tree) -> tuple[list[str], list]:
    """(names, arrays) of the floating-point leaves of `tree`, names as "agent.params[...]"."""
    names, leaves = [], []
    for path, x in jax.tree_util.tree_leaves_with_path(tree):
        if hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating):
            names.append("agent" + jax.tree_util.keystr(path))
            leaves.append(x)
    return names, leaves


@jax.jit
def _all_finite(leaves: list) -> jax.Array:
    """bool[len(leaves)]: every value of each leaf is finite."""
    return jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]) if leaves else jnp.ones((0,), bool)


def nonfinite_quantity(summary: dict, agent=None) -> str | None:
    """What is not finite after a chunk (None if all is): a loss or other summary value, the
    observations and rewards (the chunk's nonfinite_obs count), or an agent leaf (when `agent`
    is given)."""
    count = summary.get("nonfinite_obs")
    if count is not None and float(np.asarray(count)) > 0:
        return f"observations or rewards ({int(float(np.asarray(count)))} non-finite values during the chunk)"
    for key, value in summary.items():
        a = np.asarray(value)
        if np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a)):
            return f"{key} ({a.item() if a.size == 1 else 'non-finite entries'})"
    names, leaves = _float_leaves(agent) if agent is not None else ([], [])
    if leaves:
        ok = np.asarray(jax.device_get(_all_finite(leaves)))
        bad = [n for n, good in zip(names, ok) if not good]
        if bad:
            more = f" and {len(bad) - 1} more" if len(bad) > 1 else ""
            return f"parameters: {bad[0]}{more}"
    return None


def first_nonfinite(summaries: dict, agent, stacked: bool = False) -> tuple | None:
    """(seed, what) of the first seed of `summaries` ({seed: chunk summary}) with a non-finite
    value after a chunk, else None. `agent`: one seed's agent, or with `stacked` the seeds'
    agents along a leading axis (in `summaries`' order), checked in one pass; only a failure
    looks for its seed."""
    seeds = list(summaries)
    bad = next(((s, b) for s in seeds if (b := nonfinite_quantity(summaries[s], None if stacked else agent))), None)
    if bad is None and stacked and nonfinite_quantity({}, agent) is not None:
        bad = next((s, b) for j, s in enumerate(seeds)
                   if (b := nonfinite_quantity({}, jax.tree.map(lambda x: x[j], agent))))
    return bad


__all__ = ["NonFinite", "StopFlag", "Stopped", "first_nonfinite", "nonfinite_quantity"]
