"""experiments/learning_curve.py: the lean accelerator script behind experiments/results/.

A tiny run writes its curve, evaluations and policy.npz; the policy reproduces the run's last
evaluation; --protocol-of evaluates a folder's policy (slow tier: against the protocol the run
itself wrote); bad input exits 2 and leaves folders untouched.
"""

from __future__ import annotations

import csv
import json
import pathlib
import shutil

import jax
import numpy as np
import pytest

from vtjax import checkpoint as ckpt
from vtjax.runfolders import read_run
from vtjax.train import make_train

from .conftest import ROOT, assert_usage_error, call, load_script

# run.py's tiny settings (conftest.TINY) less its run options: the same TrainConfig, hence programs.
TINY = ["--image-size", "16", "--horizon", "10", "--chunk-steps", "20", "--steps", "40", "--eval-every", "20",
        "--eval-episodes", "2", "--num-envs", "1", "--set", "batch_size=8", "--set", "num_seed_frames=20",
        "--set", "replay_capacity=40"]
OLD_FOLDER = ROOT / "experiments" / "results" / "tactile_reach" / "mp_drqv2"  # no resolved config, no policy

# Failed orbax restores in earlier modules (corrupted-checkpoint tests) leave coroutines that are
# collected later, in whichever test runs then; this module's long tests are often that one.
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


@pytest.fixture(scope="module")
def lc():
    return load_script("learning_curve")


def assert_refused(lc, argv, *fragments, folder: pathlib.Path | None = None) -> None:
    assert_usage_error(lc.main, argv, "learning_curve.py", *fragments, folder=folder)


@pytest.fixture(scope="module")
def curve_run(lc, tmp_path_factory) -> pathlib.Path:
    folder = tmp_path_factory.mktemp("lc") / "mp_drqv2"
    rc, out, err = call(lc.main, [*TINY, "--protocol-episodes", "0", "--out", folder])
    assert rc == 0, err
    assert "step      40" in out
    return folder


def test_a_run_writes_its_curve_evaluations_and_policy(curve_run):
    names = sorted(p.name for p in curve_run.iterdir())
    assert names == ["config.json", "eval.json", "metrics.csv", "policy.npz"]  # no protocol: --protocol-episodes 0
    record = json.loads((curve_run / "config.json").read_text())
    cfg = ckpt.config_from_dict(record["resolved_config"])
    assert (cfg.image_size, cfg.horizon, cfg.agent.batch_size, cfg.agent.replay_capacity) == (16, 10, 8, 40)
    with (curve_run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [20, 40]
    assert all(float(r["eval_return"]) >= 0 for r in rows)
    evals = json.loads((curve_run / "eval.json").read_text())
    assert [e["step"] for e in evals] == [20, 40] and all(len(e["return"]) == 2 for e in evals)


def test_the_saved_policy_replays_the_last_evaluation(curve_run):
    """policy.npz holds the agent of the newest evaluation: evaluated again with that
    evaluation's key it gives the same episodes, to the bit (the run evaluates the policy alone,
    drqv2.policy_only, so both are one program)."""
    cfg = ckpt.config_from_dict(json.loads((curve_run / "config.json").read_text())["resolved_config"])
    trainer = make_train(cfg)
    key = jax.random.key(cfg.seed)
    agent, step = ckpt.load_policy(curve_run / ckpt.POLICY_FILE, jax.eval_shape(trainer.init, key).agent)
    last = json.loads((curve_run / "eval.json").read_text())[-1]
    assert step == last["step"] == 40
    again = jax.device_get(trainer.evaluate(agent, jax.random.fold_in(key, step)))
    np.testing.assert_array_equal(np.asarray(again["return"], np.float32), np.asarray(last["return"], np.float32))
    assert np.asarray(again["contacts"]).tolist() == last["contacts"]


def test_the_results_layout_reads_a_new_folder_like_an_old_one(curve_run, tmp_path):
    """A new folder (with --horizon / --image-size / --set in its config.json) is a results-layout
    run; the older results folders, written without those flags, still read with the defaults."""

    new = read_run(curve_run)
    assert new.layout == "results" and new.horizon == 10 and new.seeds == (0,)
    old = read_run(OLD_FOLDER)
    assert old.layout == "results" and old.horizon == 500


@pytest.mark.slow
def test_protocol_of_a_folder_equals_the_protocol_the_run_wrote(lc, curve_run, tmp_path):
    finished = tmp_path / "finished"
    rc, _, err = call(lc.main, [*TINY, "--protocol-episodes", "2", "--out", finished])
    assert rc == 0, err
    written = json.loads((finished / "protocol.json").read_text())
    again = tmp_path / "again"
    shutil.copytree(finished, again)
    (again / "protocol.json").unlink()
    rc, out, err = call(lc.main, ["--protocol-of", again, "--protocol-episodes", "2"])
    assert rc == 0, err
    assert "policy of step 40" in out
    redone = json.loads((again / "protocol.json").read_text())
    assert redone["step"] == written["step"] == 40 and redone["seed"] == written["seed"] == 0
    for name in ("same", "dr_dynamics", "dr_visual"):
        assert redone[name]["return"] == written[name]["return"]
        assert redone[name]["contacts"] == written[name]["contacts"]
        assert redone[name]["success"] == written[name]["success"]
    # and the folder then reads as a run with Same / DR rows

    assert set(read_run(again).evaluation["protocols"]) == {"same", "dr_dynamics", "dr_visual"}


def test_protocol_of_refuses_folders_it_cannot_evaluate(lc, curve_run, tmp_path):
    assert_refused(lc, ["--protocol-of", tmp_path / "absent"], "no config.json")
    old = tmp_path / "session3"
    shutil.copytree(OLD_FOLDER, old)
    assert_refused(lc, ["--protocol-of", old], "resolved_config", folder=old)
    no_policy = tmp_path / "no_policy"
    shutil.copytree(curve_run, no_policy)
    (no_policy / ckpt.POLICY_FILE).unlink()
    assert_refused(lc, ["--protocol-of", no_policy], "no policy file", folder=no_policy)
    damaged = tmp_path / "damaged"
    shutil.copytree(curve_run, damaged)
    data = (damaged / ckpt.POLICY_FILE).read_bytes()
    (damaged / ckpt.POLICY_FILE).write_bytes(data[: len(data) // 3])
    assert_refused(lc, ["--protocol-of", damaged], "cannot read policy file", folder=damaged)
    done = tmp_path / "done"
    shutil.copytree(curve_run, done)
    (done / "protocol.json").write_text("{}")
    assert_refused(lc, ["--protocol-of", done], "protocol.json exists", folder=done)
    assert_refused(lc, ["--protocol-of", curve_run, "--protocol-episodes", "0"], "at least 1", folder=curve_run)


def test_training_refuses_bad_settings_and_used_folders(lc, curve_run, tmp_path):
    assert_refused(lc, ["--steps", "0", "--out", tmp_path / "a"], "--steps must be positive")
    assert_refused(lc, [*TINY, "--set", "bogus=1", "--out", tmp_path / "b"], "unknown key 'bogus'", "batch_size")
    assert_refused(lc, ["--sensors", "tactile", "--agent", "sp_drqv2", "--out", tmp_path / "c"], "singlepath")
    assert_refused(lc, ["--steps", "40"], "--out RUN_DIR is required")
    assert_refused(lc, [*TINY, "--out", curve_run], "exists and is not empty", folder=curve_run)
    assert not any((tmp_path / n).exists() for n in "abc")
