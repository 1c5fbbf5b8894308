"""The process's peak resident memory, for benchmark rows: standard library only, so that
`robosuite_bench.py` (in robosuite's own venv, without vtjax or jax) shares it with `benchmark.py`."""

from __future__ import annotations

import resource
import sys


def reset_host_peak() -> bool:
    """Resets the process's peak RSS (VmHWM) to its current RSS; False where unsupported."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def host_peak_mb() -> float:
    """Peak resident memory of this process (MiB): VmHWM, else getrusage's lifetime maxrss."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024  # bytes on macOS, KiB elsewhere
