"""Shared fixtures of the experiments tests: one tiny finished run of two seeds, and its
evaluation under every protocol with one GIF (compilation dominates: built once per session).

TINY (16 px, 10-step episodes, 40 agent steps) is every tiny run's settings (test_run.py's
too), so they share compiled programs. Its replay (40 transitions) is
below what 40 or 60 steps write, so a resume with more --steps keeps the replay's size, and
with it the train program.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
EXPERIMENTS = ROOT / "experiments"
TINY = ["--image-size", "16", "--horizon", "10", "--chunk-steps", "20", "--steps", "40", "--eval-every", "20",
        "--eval-episodes", "2", "--keep-checkpoints", "2", "--videos", "0",
        "--set", "batch_size=8", "--set", "num_seed_frames=20", "--set", "replay_capacity=40"]
EVAL_TINY = ["--episodes", "2", "--best-episodes", "2"]


def load_script(name: str):
    """experiments/<name>.py, or experiments/tools/<name>.py, as a module (its folder on sys.path
    for its sibling imports, as when it runs as a script)."""
    path = EXPERIMENTS / f"{name}.py"
    if not path.exists():
        path = EXPERIMENTS / "tools" / f"{name}.py"
    if str(path.parent) not in sys.path:
        sys.path.insert(0, str(path.parent))
    spec = importlib.util.spec_from_file_location(f"vtjax_experiments_{name}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def snapshot(folder: pathlib.Path) -> dict:
    """{relative path: (sha1, mtime_ns)} of every file under `folder` (folders as None)."""
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): (hashlib.sha1(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
            if p.is_file() else None for p in sorted(folder.rglob("*"))}


def call(main, argv) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of a script's main(argv); a plain argparse parser's exit
    (SystemExit) counts as the status it carries."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(list(map(str, argv)))
        except SystemExit as e:
            rc = e.code
    return rc, out.getvalue(), err.getvalue()


def assert_usage_error(main, argv, prog: str, *fragments, folder: pathlib.Path | None = None) -> str:
    """Exit 2, one line `<prog>: error: ...` naming every fragment, no traceback, folder untouched."""
    before = snapshot(folder) if folder is not None else None
    rc, out, err = call(main, argv)
    assert rc == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith(f"{prog}: error: ")]
    assert len(errors) == 1, err
    assert "Traceback" not in err and "Traceback" not in out
    for fragment in fragments:
        assert fragment in errors[0], err
    if folder is not None:
        assert snapshot(folder) == before
    return errors[0]


@pytest.fixture(scope="session")
def finished_run(tmp_path_factory) -> pathlib.Path:
    """A finished 2-seed run (seed_0/, seed_1/) of the TINY settings, not evaluated."""
    folder = tmp_path_factory.mktemp("runs") / "tactile_reach-mp_drqv2"
    rc, _, err = call(load_script("run").main, [*TINY, "--seeds", "2", "--out", folder])
    assert rc == 0, err
    return folder


@pytest.fixture(scope="session")
def evaluated_run(finished_run, tmp_path_factory) -> tuple[pathlib.Path, str, str]:
    """A copy of finished_run evaluated with --protocol all and one GIF; (folder, stdout, stderr)."""
    import shutil

    folder = tmp_path_factory.mktemp("evaluated") / finished_run.name
    shutil.copytree(finished_run, folder)
    rc, out, err = call(load_script("evaluate").main, [folder, "--protocol", "all", *EVAL_TINY, "--videos", "1"])
    assert rc == 0, err
    return folder, out, err
