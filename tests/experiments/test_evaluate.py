"""experiments/evaluate.py: the paper's protocol on a tiny finished run of two seeds, its files,
the GIF, and bad input (one message, exit 2, nothing in the folder changed)."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest
from PIL import Image

from vtjax.runs import videos

from .conftest import EVAL_TINY, assert_usage_error, call, load_script, snapshot

evaluate = load_script("evaluate")
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
HORIZON = 10


def test_evaluation_json_follows_the_protocol(evaluated_run):
    folder, out, _ = evaluated_run
    record = json.loads((folder / "evaluation.json").read_text())
    assert record["task"] == "tactile_reach" and record["agent"] == "mp_drqv2" and record["eval_seed"] == 0
    assert set(record["seeds"]) == {"0", "1"} and record["missing_seeds"] == []
    for seed in record["seeds"].values():
        assert seed["step"] == 40 and seed["episodes"] == 2
        ret = seed["per_episode"]["return"]
        assert len(ret) == 2 and all(np.isfinite(ret)) and seed["return_mean"] == pytest.approx(np.mean(ret))
    means = {int(s): v["return_mean"] for s, v in record["seeds"].items()}
    assert record["best_seed"] == max(means, key=means.get) and record["best_step"] == 40
    pooled = [r for v in record["seeds"].values() for r in v["per_episode"]["return"]]
    t = record["training"]
    assert t["seeds"] == [0, 1] and t["episodes"] == 4 and t["episodes_per_seed"] == 2
    assert t["return_mean"] == pytest.approx(np.mean(pooled)) and t["return_std"] == pytest.approx(np.std(pooled))
    assert list(record["protocols"]) == ["same", "dr_dynamics", "dr_visual"]
    for name, p in record["protocols"].items():
        assert p["seed"] == record["best_seed"] and p["episodes"] == 2 and p["step"] == 40
        assert p["dr"] == {"same": None, "dr_dynamics": "dynamics", "dr_visual": "visual"}[name]
        per = p["per_episode"]
        assert len(per["return"]) == 2 and all(np.isfinite(per["return"]))
        # rewards are in [0, 1] per step
        assert all(0.0 <= r <= HORIZON for r in per["return"])
        assert 0.0 <= p["success_rate"] <= 1.0 and all(0 <= c <= HORIZON for c in per["contacts"])
        assert p["return_std"] == pytest.approx(np.std(per["return"]))
    # The three protocols see different episodes (own keys, own randomisation).
    assert len({tuple(p["per_episode"]["return"]) for p in record["protocols"].values()}) == 3
    assert "Training (all seeds)" in out and "DR Visual" in out and "DR Dynamics" in out


def test_evaluation_csv_matches_the_json(evaluated_run):
    folder, _, _ = evaluated_run
    record = json.loads((folder / "evaluation.json").read_text())
    with (folder / "evaluation.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["protocol"], r["seed"]) for r in rows] == [
        ("training", "all"), ("training", "0"), ("training", "1"),
        *[(p, str(record["best_seed"])) for p in ("same", "dr_dynamics", "dr_visual")]]
    for r in rows[3:]:
        p = record["protocols"][r["protocol"]]
        assert float(r["return_mean"]) == pytest.approx(p["return_mean"])
        assert [float(x) for x in r["returns"].split()] == pytest.approx(p["per_episode"]["return"], abs=1e-4)
    assert float(rows[0]["return_mean"]) == pytest.approx(record["training"]["return_mean"])


def test_videos_show_an_evaluated_episode(evaluated_run):
    folder, _, _ = evaluated_run
    record = json.loads((folder / "evaluation.json").read_text())
    (video,) = record["videos"]
    assert video["protocol"] == "same" and video["seed"] == record["best_seed"] and video["episode"] == 0
    # The GIF replays the first of the Same evaluation's episodes (same reset key, mean action).
    assert video["return"] == pytest.approx(record["protocols"]["same"]["per_episode"]["return"][0], abs=1e-4)
    path = folder / video["path"]
    assert path.parent == folder / "videos" and path.suffix == ".gif"
    if videos.has_mp4():  # the mp4 of the same episode beside it
        assert video["mp4"] == video["path"].removesuffix(".gif") + ".mp4" and (folder / video["mp4"]).stat().st_size
    with Image.open(path) as gif:
        assert gif.format == "GIF" and gif.n_frames == HORIZON + 1
        width, height = gif.size
    # camera (16 px) and the palm imprint side by side, each scaled up to >= 192 px
    assert height >= 192 and width >= 2 * 192


def test_one_protocol_alone_gives_the_same_numbers_and_keeps_the_others(evaluated_run, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(evaluated_run[0], folder)
    before = json.loads((folder / "evaluation.json").read_text())
    videos_before = snapshot(folder / "videos")
    rc, out, err = call(evaluate.main, [folder, "--protocol", "dr_visual", *EVAL_TINY])
    assert rc == 0, err
    after = json.loads((folder / "evaluation.json").read_text())
    assert after["protocols"]["dr_visual"]["per_episode"] == pytest.approx(before["protocols"]["dr_visual"]["per_episode"])
    assert after["seeds"] == before["seeds"]
    # Same and DR Dynamics were evaluated earlier for this best seed and step: kept.
    assert list(after["protocols"]) == ["same", "dr_dynamics", "dr_visual"]
    assert after["protocols"]["same"] == before["protocols"]["same"]
    assert after["videos"] == before["videos"] and snapshot(folder / "videos") == videos_before
    assert "DR Visual" in out


# ---------------------------------------------------------------------- bad input

def test_missing_folder_is_refused(tmp_path):
    assert_usage_error(evaluate.main, [tmp_path / "absent"], "evaluate.py", "no run folder", str(tmp_path / "absent"))
    assert not (tmp_path / "absent").exists()


def test_folder_that_is_no_run_is_refused_untouched(tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    assert_usage_error(evaluate.main, [tmp_path], "evaluate.py", "not a run folder", folder=tmp_path)


@pytest.mark.parametrize("argv, fragments", [
    (["--protocol", "sideways"], ["unknown protocol 'sideways'", "same, dr_dynamics, dr_visual, all"]),
    (["--videos", "3", "--best-episodes", "2"], ["--videos 3", "--best-episodes"]),
    (["--protocol", "same", "--videos", "1", "--video-protocol", "dr_visual"], ["dr_visual", "evaluated protocols"]),
    (["--episodes", "0"], ["--episodes", "must be a positive integer"]),
    (["--bogus"], ["unrecognized arguments: --bogus"]),
])
def test_bad_options_are_refused_untouched(evaluated_run, argv, fragments):
    folder = evaluated_run[0]
    assert_usage_error(evaluate.main, [folder, *argv], "evaluate.py", *fragments, folder=folder)


def test_out_that_is_a_folder_is_refused(evaluated_run, tmp_path):
    folder = evaluated_run[0]
    assert_usage_error(evaluate.main, [folder, "--out", tmp_path], "evaluate.py", "is a folder", folder=folder)


def test_run_without_checkpoint_is_refused_untouched(finished_run, tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    shutil.copy(finished_run / "config.json", folder / "config.json")
    for seed in (0, 1):  # seed folders with metrics but no checkpoints
        (folder / f"seed_{seed}").mkdir()
        shutil.copy(finished_run / f"seed_{seed}" / "metrics.csv", folder / f"seed_{seed}" / "metrics.csv")
    assert_usage_error(evaluate.main, [folder], "evaluate.py", "no checkpoint", "run.py", folder=folder)


def test_run_without_checkpoints_is_evaluated_from_its_policies(finished_run, tmp_path):
    # As a --checkpoint-every 0 run leaves it: each seed's policy.npz of its last evaluation.
    folder = tmp_path / "run"
    shutil.copytree(finished_run, folder, ignore=shutil.ignore_patterns("checkpoints", "evaluation.*", "videos"))
    rc, _, err = call(evaluate.main, [folder, *EVAL_TINY])
    assert rc == 0, err
    record = json.loads((folder / "evaluation.json").read_text())
    assert sorted(record["seeds"]) == ["0", "1"] and record["best_step"] == 40
    assert all(s["step"] == 40 for s in record["seeds"].values()) and "same" in record["protocols"]


def test_corrupted_checkpoint_is_refused_untouched(evaluated_run, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(evaluated_run[0], folder)
    manifests = list((folder / "seed_1" / "checkpoints" / "40" / "agent").rglob("manifest.ocdbt"))
    assert manifests
    for f in manifests:
        f.write_bytes(b"broken")
    message = assert_usage_error(evaluate.main, [folder, *EVAL_TINY], "evaluate.py", "unreadable", "step 40",
                                 str(folder / "seed_1" / "checkpoints"), folder=folder)
    assert "fall back to step 20" in message


def test_script_exits_2_without_traceback(tmp_path):
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, str(evaluate.__file__), str(tmp_path / "absent"), "--protocol", "all"],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert [line for line in proc.stderr.splitlines() if line.startswith("evaluate.py: error:")]



@pytest.mark.slow
def test_a_state_run_trains_evaluates_and_films(tmp_path):
    """run.py --agent state_drqv2 on the vector sensors, then evaluate.py on its folder: the
    policy has no encoder arrays, evaluation plays it, and the GIF renders a camera the run never had."""
    folder = tmp_path / "state"
    tiny = ["--horizon", "10", "--chunk-steps", "20", "--steps", "40", "--eval-every", "20", "--eval-episodes", "2",
            "--videos", "1", "--set", "batch_size=8", "--set", "num_seed_frames=20", "--set", "replay_capacity=40",
            "--set", "hidden_dim=32"]
    rc, _, err = call(load_script("run").main, [*tiny, "--task", "door", "--agent", "state_drqv2", "--out", folder])
    assert rc == 0, err
    config = json.loads((folder / "config.json").read_text())["config"]
    assert config["sensors"] == ["proprio", "object"] and config["agent"]["variant"] == "state_drqv2"
    assert not [n for n in np.load(folder / "seed_0" / "policy.npz").files if n.startswith("encoder")]
    assert list((folder / "seed_0" / "videos").glob("*.gif"))
    rc, _, err = call(evaluate.main, [folder, *EVAL_TINY, "--protocol", "same", "--videos", "1"])
    assert rc == 0, err
    result = json.loads((folder / "evaluation.json").read_text())
    assert result["agent"] == "state_drqv2" and len(result["protocols"]["same"]["per_episode"]["return"]) == 2
    (gif,) = (folder / "videos").glob("*.gif")
    with Image.open(gif) as img:
        assert img.n_frames > 1
