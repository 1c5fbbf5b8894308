"""What every section, and gpu_probe.py and gym_overhead.py, share: compile with the memory
check, timed calls (`timing`, `timed`, `repeat`, `once`, `alternate`), the row runner and the
markdown table of rows. Those tools time through these, with no clock code of their own."""

from __future__ import annotations

import dataclasses
import functools
import pathlib
import time
from typing import Any, Callable, TypeVar

import jax

from vtjax.runs.memory import available_memory

from hostmem import host_peak_mb, reset_host_peak  # a sibling module, shared with robosuite_bench.py

ROOT = pathlib.Path(__file__).resolve().parents[3]
STEPS_PER_CALL = 10  # control steps per jitted call (a lax.scan), as a training loop does
FULL_SENSORS = ("camera", "tactile", "proprio")
T = TypeVar("T")


def device_peak_mb() -> float | None:
    """Largest allocator peak over local devices (MiB), or None where devices report no stats (CPU)."""
    peaks = []
    for d in jax.local_devices():
        try:
            stats = d.memory_stats()
        except Exception:  # noqa: BLE001 - backends without allocator stats raise or return None
            stats = None
        if stats and "peak_bytes_in_use" in stats:
            peaks.append(stats["peak_bytes_in_use"])
    return max(peaks) / 2**20 if peaks else None


def free_memory_bytes() -> int | None:
    """Free memory of the default device (the library's estimate: MemAvailable on a CPU)."""
    return available_memory(jax.local_devices()[0])[0]


class PredictedOOM(MemoryError):
    """The compiled program needs more memory than is free: not run (recorded as OOM)."""


def is_oom(exc: BaseException) -> bool:
    text = str(exc)
    return isinstance(exc, MemoryError) or "RESOURCE_EXHAUSTED" in text or "out of memory" in text.lower()


def _compile(fn, *args):
    """(compiled, seconds): AOT-compiles jitted `fn` for `args`; raises PredictedOOM if it can't fit."""
    jitted = fn if hasattr(fn, "lower") else jax.jit(fn)
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    try:
        ma = compiled.memory_analysis()
    except Exception:  # noqa: BLE001 - not every backend implements it
        ma = None
    free = free_memory_bytes()
    if ma is not None and free:
        need = ma.temp_size_in_bytes + ma.output_size_in_bytes - ma.alias_size_in_bytes
        if need > 0.9 * free:
            raise PredictedOOM(f"out of memory (predicted): needs {need / 2**30:.1f} GiB, "
                               f"{free / 2**30:.1f} GiB free")
    return compiled, compile_s


def _call(fn, *args):
    """Compiles (with the memory check) and runs `fn` once."""
    compiled, _ = _compile(fn, *args)
    return jax.block_until_ready(compiled(*args))


def once(call) -> float:
    """Seconds of one `call()` (which blocks on its own results)."""
    t0 = time.perf_counter()
    call()
    return time.perf_counter() - t0


def repeat(call, seconds: float, min_calls: int = 1) -> tuple[int, float]:
    """(calls, seconds elapsed) of `call()` repeated until `seconds` have passed and `min_calls`
    calls (one at least) are done."""
    n, t0 = 0, time.perf_counter()
    while True:
        call()
        n += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds and n >= min_calls:
            return n, elapsed


def alternate(calls: dict[str, Callable[[], T]], rounds: int,
              log=functools.partial(print, flush=True)) -> dict[str, list[T]]:
    """results[name] = [result of round 1, ...]: each call once per round, in their order, so a
    drift in the machine's speed (a shared CPU, frequency changes) falls on all of them alike.
    `log` (None: silent) gets a line per round."""
    results = {name: [] for name in calls}
    for r in range(rounds):
        for name, call in calls.items():
            results[name].append(call())
        if log is not None:
            log(f"round {r + 1}/{rounds}: " + ", ".join(f"{n} {v[-1]:,.1f}" for n, v in results.items()))
    return results


@dataclasses.dataclass(frozen=True)
class Timing:
    """What `timing` measured, and what later calls of the same program need."""

    compile_s: float  # ahead-of-time compile seconds (not the first call's)
    per_call: float  # seconds per timed call, each call blocked on its output
    calls: int  # timed calls
    out: Any  # the last call's output (with `carry`: the state to go on from)
    compiled: Any  # the compiled program (a profile's calls reuse it rather than compile again)


def timing(fn, *args, seconds: float, min_calls: int = 1, warmup: int = 1, carry=False) -> Timing:
    """`fn` compiled for `args` (`_compile`: with the memory check), `warmup` untimed calls,
    then calls until `seconds` have passed and `min_calls` are done, each blocked on its output.

    `carry`: False, every call gets `args`; True, each call's output is the next call's first
    argument (a donated state goes on from where the last call left it); a function, each
    call's first argument is `carry(output)` (e.g. `lambda out: out[0]` where `fn` returns
    (state, summary))."""
    compiled, compile_s = _compile(fn, *args)
    next_first = (lambda out: out) if carry is True else carry
    state = {"args": args, "out": None}

    def call():
        out = jax.block_until_ready(compiled(*state["args"]))
        state["out"] = out
        if next_first:
            state["args"] = (next_first(out),) + state["args"][1:]

    for _ in range(warmup):
        call()
    n, elapsed = repeat(call, seconds, min_calls)
    return Timing(compile_s, elapsed / n, n, state["out"], compiled)


def timed(fn, *args, seconds: float, min_calls: int = 1, carry=False) -> tuple[float, float]:
    """(compile s, s per call) of `timing` (one warm-up call)."""
    t = timing(fn, *args, seconds=seconds, min_calls=min_calls, carry=carry)
    return t.compile_s, t.per_call


@dataclasses.dataclass
class Runner:
    """Runs measurements into `rows`: per-row memory, OOM recorded, larger batches skipped after one."""

    rows: list = dataclasses.field(default_factory=list)
    oom_at: dict = dataclasses.field(default_factory=dict)  # what -> smallest batch that ran out

    def run(self, section: str, what: str, batch: int, bench, *args, **kwargs) -> dict:
        if what in self.oom_at and batch >= self.oom_at[what]:
            row = {"what": what, "batch": batch, "rate": None, "status": "OOM",
                   "note": f"skipped: batch {self.oom_at[what]} ran out of memory"}
        else:
            reset_host_peak()
            try:
                row = bench(*args, **kwargs)
            except Exception as exc:  # noqa: BLE001 - only out-of-memory is recorded; the rest is raised
                if not is_oom(exc):
                    raise
                self.oom_at[what] = min(batch, self.oom_at.get(what, batch))
                row = {"what": what, "batch": batch, "rate": None, "status": "OOM",
                       "note": str(exc).strip().splitlines()[0][:120]}
                jax.clear_caches()
            row.setdefault("what", what)
            row.setdefault("batch", batch)
            row.setdefault("host_mb", host_peak_mb())
            row.setdefault("device_mb", device_peak_mb())
        row["section"] = section
        self.rows.append(row)
        print(table([row]).splitlines()[-1], flush=True)
        return row


def _fmt(value, spec: str, empty: str = "") -> str:
    return empty if value is None else format(value, spec)


def table(rows: list[dict]) -> str:
    out = ["| what | batch | rate | unit | compile s | host peak MB | device peak MB | note |",
           "|---|---:|---:|---|---:|---:|---:|---|"]
    for r in rows:
        rate = r.get("status", "") if r.get("rate") is None else f"{r['rate']:,.{2 if r['rate'] < 10 else 0}f}"
        out.append(f"| {r['what']} | {r['batch']} | {rate} | {r.get('unit', '')} | {_fmt(r.get('compile_s'), '.1f')} "
                   f"| {_fmt(r.get('host_mb'), ',.0f')} | {_fmt(r.get('device_mb'), ',.0f')} | {r.get('note', '')} |")
    return "\n".join(out)


