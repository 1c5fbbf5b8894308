"""The robosuite section: robosuite Lift and Door control steps/s in robosuite's own virtual
environment, one subprocess of `experiments/tools/robosuite_bench.py` per row."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

from bench.common import ROOT

ROBOSUITE_VERSION = "1.5.2"
ROBOSUITE_MUJOCO = "3.3.7"
ROBOSUITE_ENVS = ("Lift", "Door")
ROBOSUITE_VARIANTS = ("default", "tuned", "none")
ROBOSUITE_VENV = pathlib.Path(os.environ.get("VTJAX_ROBOSUITE_VENV",
                                             pathlib.Path.home() / ".cache" / "vtjax" / "robosuite-venv"))


def _venv_python(venv: pathlib.Path) -> pathlib.Path:
    return venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def _venv_ready(py: pathlib.Path) -> bool:
    if not py.exists():
        return False
    check = (f"import mujoco, robosuite; assert mujoco.__version__ == {ROBOSUITE_MUJOCO!r}, mujoco.__version__")
    return subprocess.run([str(py), "-c", check], capture_output=True, env=_child_env("disable")).returncode == 0


def ensure_robosuite_venv(venv: pathlib.Path = ROBOSUITE_VENV, log=print) -> pathlib.Path:
    """robosuite's own venv (created once): robosuite 1.5.2, its mujoco replaced by mujoco 3.3.7.

    robosuite 1.5.2 fails on mujoco >= 3.12 (a joint-type assertion), and pip installs the
    newest mujoco with it, so mujoco and the packages newer mujoco releases split off
    (mujoco-core, mujoco-studio, mujoco-studio-wasm) are uninstalled before mujoco 3.3.7 goes
    in. Returns the venv's python.
    """
    py = _venv_python(venv)
    if _venv_ready(py):
        return py
    log(f"creating the robosuite venv in {venv} (robosuite {ROBOSUITE_VERSION}, mujoco {ROBOSUITE_MUJOCO}) ...")
    venv.parent.mkdir(parents=True, exist_ok=True)
    steps = [
        [sys.executable, "-m", "venv", str(venv)],
        [str(py), "-m", "pip", "install", "-q", f"robosuite=={ROBOSUITE_VERSION}"],
        [str(py), "-m", "pip", "uninstall", "-y", "-q", "mujoco", "mujoco-core", "mujoco-studio", "mujoco-studio-wasm"],
        [str(py), "-m", "pip", "install", "-q", f"mujoco=={ROBOSUITE_MUJOCO}"],
    ]
    for cmd in steps:
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"`{' '.join(cmd)}` failed ({done.returncode}):\n{done.stderr[-2000:]}")
    if not _venv_ready(py):
        raise RuntimeError(f"{venv}: robosuite with mujoco {ROBOSUITE_MUJOCO} does not import")
    return py


def _child_env(gl: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "XLA_FLAGS")}
    env["MUJOCO_GL"] = gl
    if gl in ("egl", "osmesa"):
        env["PYOPENGL_PLATFORM"] = gl
    return env


def run_in_venv(cmd: list[str], what: str, gls=("egl", "osmesa"), timeout: float | None = None):
    """(the finished process, its MUJOCO_GL) of `cmd` in robosuite's venv, trying each GL
    backend in turn; RuntimeError naming `what` and each backend's last stderr line if none runs."""
    errors = []
    for gl in gls:
        done = subprocess.run(cmd, capture_output=True, text=True, env=_child_env(gl), timeout=timeout)
        if done.returncode == 0:
            return done, gl
        errors.append(f"MUJOCO_GL={gl}: " + (done.stderr.strip().splitlines() or ["(no output)"])[-1])
    raise RuntimeError(f"{what} failed: {' | '.join(errors)}")


def bench_robosuite(py: pathlib.Path, env_name: str, variant: str, size: int, seconds: float,
                    horizon: int = 500) -> dict:
    """One robosuite row from `experiments/tools/robosuite_bench.py` in its venv; EGL, else OSMesa."""
    cmd = [str(py), str(ROOT / "experiments" / "tools" / "robosuite_bench.py"), "--env", env_name, "--camera", variant,
           "--size", str(size), "--seconds", str(seconds), "--horizon", str(horizon)]
    done, _ = run_in_venv(cmd, f"robosuite {env_name} ({variant})",
                          ("egl", "osmesa") if variant != "none" else ("disable",), timeout=600 + 4 * seconds)
    out = json.loads(done.stdout.strip().splitlines()[-1])
    camera = {"default": f"{size}px camera, robosuite renderer defaults",
              "tuned": f"{size}px camera, shadows/reflections/anti-aliasing off",
              "none": "no camera"}[variant]
    note = f"{camera}; robosuite {out['robosuite']}, mujoco {out['mujoco']}"
    if out["gl"]:
        note += f", MUJOCO_GL={out['gl']}"
    return {"rate": out["steps_per_s"], "unit": "control steps/s", "compile_s": None,
            "host_mb": out["host_mb"], "device_mb": None, "note": note, "gl": out["gl"]}


def _failed(exc: BaseException) -> dict:
    print(f"robosuite baseline failed: {exc}", file=sys.stderr, flush=True)
    return {"rate": None, "status": "failed", "unit": "control steps/s", "host_mb": None, "device_mb": None,
            "note": " ".join(str(exc).split())[:200]}


def _tolerant(bench):
    """`bench`, with a failure of the external baseline recorded as a "failed" row, not raised."""

    def run(*args):
        try:
            return bench(*args)
        except (RuntimeError, OSError, subprocess.TimeoutExpired, json.JSONDecodeError) as exc:
            return _failed(exc)

    return run


def run(runner, args) -> None:
    try:
        py = ensure_robosuite_venv(args.robosuite_venv)
    except (OSError, RuntimeError) as exc:  # no network, no venv module: say so, keep the other rows
        py = None
        runner.run("robosuite", "robosuite (venv)", 1, _failed, exc)
    for env_name in args.robosuite_envs if py else ():
        for variant in ROBOSUITE_VARIANTS:
            runner.run("robosuite", f"robosuite {env_name} {variant}", 1, _tolerant(bench_robosuite), py,
                       env_name, variant, args.image_size, args.seconds)
