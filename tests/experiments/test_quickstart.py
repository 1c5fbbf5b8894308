"""experiments/quickstart.py, the README's tour of the public API, runs end to end."""

from __future__ import annotations

import pytest
from PIL import Image

from .conftest import call, load_script

quickstart = load_script("quickstart")
PNGS = ("frontview.png", "agentview_24px.png", "tactile_obs.png", "tactile_imprint.png", "agentview_at_contact.png",
        "camera_and_tactile.png")


def test_bad_steps_are_refused(tmp_path):
    rc, _, err = call(quickstart.main, ["--steps", "0", "--out", tmp_path / "q"])
    assert rc == 2 and "--steps must be a positive integer, got 0" in err and "Traceback" not in err
    assert not (tmp_path / "q").exists()


def test_a_used_or_unusable_folder_is_refused_before_anything_is_written(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.json").write_text("{}")
    rc, _, err = call(quickstart.main, ["--out", tmp_path])
    assert rc == 2 and "already exists and is not empty (from an earlier quickstart): pass another --out" in err
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["config.json", "run"]
    afile = tmp_path / "afile"
    afile.write_text("x")
    rc, _, err = call(quickstart.main, ["--out", afile])
    assert rc == 2 and f"{afile} is a file, not a folder" in err and "Traceback" not in err
    assert afile.read_text() == "x"


@pytest.mark.slow  # its own env, renderer and trainer programs: ~5 minutes of compilation on 2 cores
def test_quickstart_renders_trains_and_evaluates(tmp_path):
    rc, out, err = call(quickstart.main, ["--steps", "500", "--out", tmp_path])
    assert rc == 0, err
    for name in PNGS:
        with Image.open(tmp_path / name) as img:
            assert img.width >= 24 and img.height >= 24, name
    assert "3. training mp_drqv2_tac_gate for 500 agent steps in 1 chunks of 500 steps" in out
    assert (tmp_path / "run" / "seed_0" / "eval.json").is_file() and "4. evaluation at step 500 over 4 episodes" in out
    assert "done in" in out
    # The scripted policy reached the target: the imprint is not empty.
    assert "contact True" in out.split("2. rendering")[1]
