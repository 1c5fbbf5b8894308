"""The files a run writes, written whole: atomic text and JSON, and JAX's persistent compile cache."""

from __future__ import annotations

import json
import os
import pathlib


def write_atomic(path: pathlib.Path, text: str) -> None:
    """A reader sees the old file or the new one, never half of one."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_json(path: pathlib.Path, data) -> None:
    write_atomic(path, json.dumps(data, indent=2, allow_nan=False) + "\n")


def enable_compilation_cache() -> None:
    """JAX's persistent compilation cache in JAX_COMPILATION_CACHE_DIR (default ~/.cache/vtjax/jax)."""
    import jax

    cache = os.environ.get("JAX_COMPILATION_CACHE_DIR", str(pathlib.Path.home() / ".cache" / "vtjax" / "jax"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


__all__ = ["enable_compilation_cache", "write_atomic", "write_json"]
