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

# VTJAX_COMPILE_LOG=FILE appends one JSON line per XLA compile (test, program, seconds, cache hit),
# the measure behind tests/README.md's table.
_COMPILE_LOG = os.environ.get("VTJAX_COMPILE_LOG")
_current = {"test": "collection", "hit": False}

if _COMPILE_LOG:
    import json

    from jax import monitoring

    def _on_event(event, **kwargs):
        if event == "/jax/compilation_cache/cache_hits":
            _current["hit"] = True

    def _on_duration(event, duration_secs, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            record = {"test": _current["test"], "fun": kwargs.get("fun_name"), "s": round(duration_secs, 2),
                      "hit": _current["hit"], "pid": os.getpid()}
            _current["hit"] = False
            with open(_COMPILE_LOG, "a") as f:
                f.write(json.dumps(record) + "\n")

    monitoring.register_event_listener(_on_event)
    monitoring.register_event_duration_secs_listener(_on_duration)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _current["test"] = item.nodeid  # fixtures' compiles count for the first test that needs them
    return (yield)


# --- Two tiers --------------------------------------------------------------------------
# `pytest tests` (the README's command, and CI's) runs the quick tier: every unit and oracle
# test at tiny sizes; its time is compilation (tests/README.md: the measured table). Tests marked
# `slow` (learning on CPU, kill-and-resume of real runs, the sharded 4-device programs, ...) each
# compile and run for minutes; they run with `--full` (or VTJAX_FULL_TESTS=1), which also grows
# the stress rollouts to full size (tests/envs/test_stability.py).


def pytest_addoption(parser):
    parser.addoption("--full", action="store_true", default=False,
                     help="also run the slow tier (tests marked `slow`, full-size stress)")


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: minutes per test on 2 cores; runs only with --full")
    # Registered here too, so `-p no:xdist` runs without an unknown-mark warning.
    config.addinivalue_line("markers", "xdist_group(name): the pytest-xdist worker group (below)")
    if config.getoption("--full"):  # test modules read it at import, for their full-size settings
        os.environ["VTJAX_FULL_TESTS"] = "1"


# --- Worker groups (pytest-xdist --dist loadgroup, pyproject's addopts) ---------------------
# Files that share compiled programs in memory (session fixtures, make_train's memo, the
# env Compiled objects) run on one worker; a program traced afresh in another process lowers
# to other function names and misses the persistent cache. Every other file is a group of its
# own, as with --dist loadfile. The two shared groups go first, so they start on different workers.
SHARED_GROUPS = {
    "tiny-runs": ("tests/experiments/test_run.py", "tests/experiments/test_evaluate.py",
                  "tests/experiments/test_table1.py", "tests/experiments/test_plots.py"),
    "env-programs": ("tests/envs/test_base.py", "tests/envs/test_scripted.py", "tests/envs/test_dr.py",
                     "tests/envs/test_osc.py", "tests/envs/test_tasks.py",
                     "tests/envs/test_object_state.py"),
}
_GROUP_OF = {path: name for name, paths in SHARED_GROUPS.items() for path in paths}


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(SHARED_GROUPS)}
    groups = {}
    for item in items:
        path = item.nodeid.split("::")[0]
        groups[item.nodeid] = _GROUP_OF.get(path, path)
        item.add_marker(pytest.mark.xdist_group(groups[item.nodeid]))
    # Stable: collection order within each group and for the rest.
    items.sort(key=lambda item: rank.get(groups[item.nodeid], len(rank)))
    if os.environ.get("VTJAX_FULL_TESTS") == "1":  # --full or set by the caller
        return
    skip = pytest.mark.skip(reason="slow tier: run with `pytest tests --full`")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
