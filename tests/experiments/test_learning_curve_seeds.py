"""learning_curve.py --seeds: several seeds in one program, one results folder per seed."""

from __future__ import annotations

import csv
import json

import pytest

from .conftest import assert_usage_error, call, load_script
from .test_learning_curve import TINY

pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


@pytest.fixture(scope="module")
def lc():
    return load_script("learning_curve")


def test_seeds_need_a_seed_placeholder_and_a_positive_count(lc, tmp_path):
    for argv, fragment in ((["--seeds", "2", "--out", tmp_path / "a"], "must contain '{seed}'"),
                           (["--seeds", "0", "--out", tmp_path / "b"], "--seeds must be positive"),
                           (["--seeds", "2", "--layout", "pmap", "--out", tmp_path / "c{seed}"], "invalid choice")):
        assert_usage_error(lc.main, [*TINY, *argv], "learning_curve.py", fragment)
    assert not any(tmp_path.iterdir())


def test_the_library_validation_refuses_out_of_range_values(lc, tmp_path):
    # vtjax.train.check_config, the one validation run.py and learning_curve.py share.
    for value, fragment in (("lr=-1", "agent.lr must be positive"), ("discount=2", "agent.discount must be in")):
        assert_usage_error(lc.main, [*TINY, "--set", value, "--out", tmp_path / "r"], "learning_curve.py", fragment)
    assert not any(tmp_path.iterdir())


@pytest.mark.slow  # compiles the interleaved two-seed chunk (minutes on 2 cores)
def test_two_seeds_write_two_folders_like_single_runs(lc, tmp_path):
    rc, out, err = call(lc.main, [*TINY, "--seeds", "2", "--seed", "3", "--protocol-episodes", "0",
                                  "--out", tmp_path / "mp_drqv2_seed{seed}"])
    assert rc == 0, err
    for seed in (3, 4):
        folder = tmp_path / f"mp_drqv2_seed{seed}"
        assert sorted(p.name for p in folder.iterdir()) == ["config.json", "eval.json", "metrics.csv", "policy.npz"]
        assert json.loads((folder / "config.json").read_text())["resolved_config"]["seed"] == seed
        with (folder / "metrics.csv").open() as f:
            assert [int(r["step"]) for r in csv.DictReader(f)] == [20, 40]
        assert [e["step"] for e in json.loads((folder / "eval.json").read_text())] == [20, 40]
    first = json.loads((tmp_path / "mp_drqv2_seed3" / "eval.json").read_text())[-1]["return"]
    second = json.loads((tmp_path / "mp_drqv2_seed4" / "eval.json").read_text())[-1]["return"]
    assert first != second
