"""Test-session set-up: CPU XLA flags and JAX's persistent compilation cache.

Compiled functions are shared through session fixtures in each test module's conftest; the
persistent cache makes a second run of the suite skip most compilation.
"""

import os
import pathlib

import pytest

# A per-user cache outside the checkout, so a fresh clone on the same machine (CI) reuses it.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(pathlib.Path.home() / ".cache" / "vtjax" / "jax"))


def _headless_gl() -> str:
    """MuJoCo's headless GL backend for the renderer-oracle tests: EGL, else OSMesa, else none
    (an image without libEGL, like the GPU machines', then still imports mujoco)."""
    import ctypes.util

    for backend, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(lib):
            return backend
    return "disable"


os.environ.setdefault("MUJOCO_GL", _headless_gl())

import vtjax  # noqa: E402,F401  (sets XLA_FLAGS before the backend starts)
import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


# --- Two tiers --------------------------------------------------------------------------
# `pytest tests` (the README's command, and CI's) runs the quick tier: every unit and oracle
# test at tiny sizes, 30-39 minutes on 2 cores from a cold compilation cache (measured). Tests
# marked `slow` (learning on CPU, kill-and-resume of real runs, the sharded 4-device programs,
# ...) each compile and run for minutes; they run with `--full` (or VTJAX_FULL_TESTS=1), which
# also grows the stress rollouts to full size (tests/envs/test_stability.py): about 70 minutes
# more on 2 cores.


def pytest_addoption(parser):
    parser.addoption("--full", action="store_true", default=False,
                     help="also run the slow tier (tests marked `slow`, full-size stress; ~70 min more on 2 cores)")


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: minutes per test on 2 cores; runs only with --full")
    if config.getoption("--full"):  # test modules read it at import, for their full-size settings
        os.environ["VTJAX_FULL_TESTS"] = "1"


def pytest_collection_modifyitems(config, items):
    if os.environ.get("VTJAX_FULL_TESTS") == "1":  # --full or set by the caller
        return
    skip = pytest.mark.skip(reason="slow tier: run with `pytest tests --full`")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
