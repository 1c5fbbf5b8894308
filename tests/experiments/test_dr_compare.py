"""experiments/tools/dr_compare.py: bad input, and (slow) both stacks' frames, measures and outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from .conftest import call, load_script


@pytest.fixture(scope="module")
def dr_compare():
    return load_script("dr_compare")


@pytest.mark.parametrize("argv, fragment", [
    (["--episodes", "0"], "--episodes: must be a positive integer"),
    (["--size", "8"], "--size: must be an integer >= 16"),
    (["--task", "sideways"], "invalid choice: 'sideways'"),
    (["--vtjax-config", "lights_only"], "expected NAME:FIELD=VALUE"),
    (["--vtjax-config", "x:brightness=2"], "'brightness=2' is not FIELD=VALUE"),
    (["--vtjax-config", "x:light_ambient=lots"], "light_ambient: expected"),
    (["--vtjax-config", "full:light_ambient=0.2"], "row name 'full' is taken"),
])
def test_bad_input_exits_2_and_writes_nothing(dr_compare, tmp_path, argv, fragment):
    rc, _, err = call(dr_compare.main, [*argv, "--out", tmp_path / "out", "--no-robosuite"])
    assert rc == 2 and fragment in err, err
    assert not (tmp_path / "out").exists()


def _check_frames(frames, episodes, size):
    names = ("reference", "full", "lighting", "color", "camera")
    for n in names:
        assert frames[f"frames_{n}"].shape == (episodes, size, size, 3) and frames[f"frames_{n}"].dtype == np.uint8
        assert frames[f"cam_mat_{n}"].shape == (episodes, 3, 3)
    assert frames["point"].shape == (episodes, 3)
    # Only the camera part moves the camera; every part changes the frames.
    for n in ("lighting", "color"):
        np.testing.assert_allclose(frames[f"cam_pos_{n}"], frames["cam_pos_reference"], atol=1e-6)
        np.testing.assert_allclose(frames[f"cam_fovy_{n}"], frames["cam_fovy_reference"], atol=1e-5)
    assert np.all(np.abs(frames["cam_fovy_camera"] - frames["cam_fovy_reference"]) > 0)
    for n in names[1:]:
        assert np.any(frames[f"frames_{n}"] != frames["frames_reference"]), n


@pytest.mark.slow
def test_both_stacks_frames_measures_and_outputs(dr_compare, tmp_path):
    from bench import robosuite as venv

    py = venv._venv_python(venv.ROBOSUITE_VENV)
    if not venv._venv_ready(py):
        pytest.skip(f"no robosuite venv at {venv.ROBOSUITE_VENV} (experiments/tools/benchmark.py --robosuite makes it)")
    episodes, size = 2, 32
    stacks = {name: dr_compare.robosuite_frames(py, episodes, size, 0, flags)
              for name, flags in dr_compare.ROBOSUITE_STACKS.items()}
    task_config = dr_compare.vtjax.make("tactile_lift", sensors=("camera",), image_size=size).unwrapped.visual_dr_config()
    configs = {"reference": None, "full": task_config, **dr_compare.part_configs(task_config)}
    stacks["vtjax"] = dr_compare.vtjax_frames("tactile_lift", episodes, size, 0, configs, batch=2)
    for frames in stacks.values():
        _check_frames(frames, episodes, size)
    # robosuite 1.5.2 never uploads its texture draws; with them uploaded its colour part shows.
    as_is, uploaded = stacks["robosuite_as_is"], stacks["robosuite"]
    assert np.abs(uploaded["frames_color"].astype(int) - uploaded["frames_reference"]).mean() > \
        2 * np.abs(as_is["frames_color"].astype(int) - as_is["frames_reference"]).mean()
    summary = dr_compare.summaries(stacks)
    for stack in stacks:
        assert set(summary[stack]) == {"reference", "full", "lighting", "color", "camera"}
        assert summary[stack]["lighting"]["pixel_shift"]["mean"] == pytest.approx(0.0, abs=1e-3)
        assert summary[stack]["camera"]["pixel_shift"]["mean"] > 0.05
        assert set(summary[stack]["full"]) == set(dr_compare.MEASURES)
    text = dr_compare.tables(summary)
    assert "| robosuite | robosuite_as_is | vtjax |" in text and "lighting alone" in text

    out = tmp_path / "out"
    rc, stdout, err = call(dr_compare.main, ["--no-robosuite", "--episodes", "2", "--size", "16", "--sample-rows", "2",
                                             "--vtjax-config", "whole_off:light_off_keeps_ambient=False",
                                             "--out", out])
    assert rc == 0, err
    record = json.loads((out / "results.json").read_text())
    assert set(record["summary"]["vtjax"]) == {"reference", "full", "lighting", "color", "camera", "whole_off"}
    assert record["settings"]["vtjax_configs"]["whole_off"]["light_off_keeps_ambient"] is False
    assert "vtjax (whole_off)" in (out / "table.md").read_text() and "vtjax (whole_off)" in stdout
    from PIL import Image

    assert Image.open(out / "frames.png").size == (2 * 5 * 16, 2 * 2 * 16)
