"""XLA flags for CPU runs, applied before the JAX backend starts.

Two flags make the CPU backend usable for this workload (BENCHMARKS.md, "Numbers behind the
code's choices", has what each is worth):

* ``--xla_cpu_use_fusion_emitters=false`` works around an XLA CPU regression that makes
    ``mjx.step`` orders of magnitude slower (mujoco#2957, jax#33761).
* ``--xla_cpu_experimental_ynn_fusion_type=`` turns off YNN fusions, which make the DrQ-v2
    update several times slower.

XLA reads ``XLA_FLAGS`` when the backend initialises (the first computation), not when
``jax`` is imported, so setting it from ``import vtjax`` works as long as nothing has run
yet. A user-provided ``XLA_FLAGS`` is always left alone.
"""

from __future__ import annotations

import importlib.util
import os

CPU_XLA_FLAGS = "--xla_cpu_use_fusion_emitters=false --xla_cpu_experimental_ynn_fusion_type="

_ACCELERATOR_PLUGINS = ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin", "jax_rocm7_plugin", "libtpu")


def _expects_cpu() -> bool:
    platforms = os.environ.get("JAX_PLATFORMS", "").strip().lower()
    if platforms:
        return platforms.split(",")[0] == "cpu"
    return not any(importlib.util.find_spec(name) is not None for name in _ACCELERATOR_PLUGINS)


def configure_cpu_flags() -> bool:
    """Sets ``XLA_FLAGS`` for a CPU run unless the user set it; returns whether it did."""
    if "XLA_FLAGS" in os.environ or not _expects_cpu():
        return False
    os.environ["XLA_FLAGS"] = CPU_XLA_FLAGS
    return True
