"""Test-session set-up: CPU XLA flags and JAX's persistent compilation cache.

Compiled functions are shared through session fixtures in each test module's conftest; the
persistent cache makes a second run of the suite skip most compilation.
"""

import os
import pathlib

# A per-user cache outside the checkout, so a fresh clone on the same machine (CI) reuses it.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(pathlib.Path.home() / ".cache" / "vtjax" / "jax"))
os.environ.setdefault("MUJOCO_GL", "egl")

import vtjax  # noqa: E402,F401  (sets XLA_FLAGS before the backend starts)
import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
