"""`import vtjax` itself: what it prints."""

import subprocess
import sys


def test_import_prints_nothing_on_stdout():
    # mujoco-mjx prints "Failed to import warp: ..." on stdout when Warp is absent (as here);
    # vtjax swallows exactly that notice. Checked in a fresh interpreter, where mjx is new.
    out = subprocess.run([sys.executable, "-c", "import vtjax; import mujoco.mjx; print('ok')"],
                         capture_output=True, text=True, check=True, timeout=300)
    assert out.stdout == "ok\n", out.stdout
    plain = subprocess.run([sys.executable, "-c", "from mujoco import mjx"], capture_output=True, text=True,
                           check=True, timeout=300)
    # The check above can fail: without vtjax the notice does appear (when Warp is not installed).
    try:
        import warp  # noqa: F401
    except ImportError:
        assert "Failed to import warp" in plain.stdout
