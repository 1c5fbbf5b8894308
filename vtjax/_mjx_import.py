"""Imports ``mujoco.mjx`` without its optional-backend notice on stdout.

On first import, mujoco-mjx tries its optional Warp backend and, where Warp is not installed
(CPU machines, and the GPU image), prints "Failed to import warp: ..." and "Failed to import
mujoco_warp: ..." to stdout. vtjax never uses that backend, and the lines would otherwise open
the output of every command and notebook cell. Anything else printed during the import is
passed through unchanged.
"""

from __future__ import annotations

import contextlib
import io
import sys

_NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def import_mjx_quietly() -> None:
    if "mujoco.mjx" in sys.modules:
        return
    captured = io.StringIO()
    with contextlib.redirect_stdout(captured):
        from mujoco import mjx  # noqa: F401
    rest = [line for line in captured.getvalue().splitlines(keepends=True) if not line.startswith(_NOTICES)]
    sys.stdout.write("".join(rest))
