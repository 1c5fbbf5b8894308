"""vtjax.runs.record: what a new run records in config.json, and what a resume checks against it."""

import dataclasses
import json

import numpy as np
import pytest

from vtjax.config import TrainConfig, from_dict, make_config
from vtjax.runs import checkpoint as ckpt
from vtjax.runs.errors import RunError
from vtjax.runs.record import (RunFolderExists, RunOptions, check_new_folder, check_resume, finished, new_record,
                             read_resume_record, versions)

CFG = TrainConfig(task="door", image_size=16, agent=make_config("mp_drqv2", num_train_steps=100))
OPTS = RunOptions(checkpoint_every=20, keep=2, command=["run.py", "--task", "door"], videos=0)


def _folder(tmp_path, cfg=CFG, seeds=(0,), checkpoint_seed=None):
    """A run folder as a new run writes it; with a step-20 checkpoint of `checkpoint_seed`."""
    out = tmp_path / "run"
    out.mkdir(parents=True)
    (out / ckpt.CONFIG_FILE).write_text(json.dumps(new_record(cfg, seeds, OPTS, "paper", "skipped")))
    if checkpoint_seed is not None:
        with ckpt.Checkpoints(out / f"seed_{seeds[0]}" / ckpt.CHECKPOINT_DIR) as c:
            c.save(20, {"x": np.ones(1)}, meta={"seed": checkpoint_seed})
    return out


def test_a_new_record_holds_the_config_options_versions_and_command(tmp_path):
    record = read_resume_record(_folder(tmp_path))
    assert from_dict(record["config"]) == CFG and record["seeds"] == [0] and record["resumed"] == []
    assert (record["checkpoint_every"], record["keep_checkpoints"], record["videos"]) == (20, 2, 0)
    assert record["command"] == OPTS.command and record["versions"]["jax"] == versions()["jax"] is not None


def test_a_new_run_needs_an_empty_or_absent_folder(tmp_path):
    check_new_folder(tmp_path / "absent" / "run")
    check_new_folder(tmp_path)
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(RunFolderExists, match="already exists and is not empty"):
        check_new_folder(tmp_path)
    with pytest.raises(RunError, match="is a file, not a folder"):
        check_new_folder(tmp_path / "notes.txt" / "run")


def test_a_resume_may_change_the_steps_only_and_needs_a_checkpoint_of_its_seed(tmp_path):
    out = _folder(tmp_path, checkpoint_seed=0)
    record = read_resume_record(out)
    more = dataclasses.replace(CFG, agent=dataclasses.replace(CFG.agent, num_train_steps=200))
    assert check_resume(out, record, more) == (0,)
    with pytest.raises(RunError, match=r"only agent.num_train_steps .* horizon: 500 -> 50; lr: 0.0001 -> 0.001"):
        check_resume(out, record, dataclasses.replace(CFG, horizon=50, agent=dataclasses.replace(CFG.agent, lr=1e-3)))
    with pytest.raises(RunError, match=r"seeds: \[0\] -> \[1\]"):
        check_resume(out, record, CFG, seeds=(1,))
    other = _folder(tmp_path / "other", checkpoint_seed=3)
    with pytest.raises(RunError, match="is of seed 3, the folder's seed is 0"):
        check_resume(other, read_resume_record(other), CFG)
    fresh = _folder(tmp_path / "fresh")
    with pytest.raises(RunError, match="stopped before its first checkpoint"):
        check_resume(fresh, read_resume_record(fresh), CFG)
    assert finished(out / "seed_0", 20) is None  # a checkpoint but no final evaluation


def test_a_resume_record_with_bad_fields_is_refused(tmp_path):
    out = _folder(tmp_path)
    record = json.loads((out / ckpt.CONFIG_FILE).read_text())
    for key, value, fragment in (("seeds", [0, 0], "distinct"), ("keep_checkpoints", 0, "positive integer"),
                                 ("seed_layout", "diagonal", "chunks, interleaved, vmap")):
        (out / ckpt.CONFIG_FILE).write_text(json.dumps({**record, key: value}))
        with pytest.raises(RunError, match=f"cannot resume: .*{key}.*{fragment}"):
            read_resume_record(out)


def test_one_reader_gives_the_config_and_seeds_and_one_seeds_rule_for_every_reader(tmp_path):
    from vtjax.runs.folders import read_run, record_seeds
    from vtjax.runs.record import read_record

    out = _folder(tmp_path, seeds=(3, 5))
    rec = read_record(out)
    assert rec.config == CFG and rec.seeds == (3, 5) and rec.path == out
    assert rec.seed_config(5).seed == 5 and rec.seed_config(5).agent == CFG.agent
    with pytest.raises(ckpt.CheckpointError, match=r"has no seed 4; its seeds: \[3, 5\]"):
        rec.seed_config(4)
    record = json.loads((out / ckpt.CONFIG_FILE).read_text())
    # Without "seeds", the config's own seed.
    assert record_seeds({"config": {**record["config"], "seed": 7}}) == (7,)
    for bad in ([], [0, 0], [-1], [True], [0.5], [2**31], "0", {"0": 1}):
        (out / ckpt.CONFIG_FILE).write_text(json.dumps({**record, "seeds": bad}))
        with pytest.raises(ckpt.CheckpointError, match=r"config\.json: \"seeds\" must be a non-empty list of distinct"):
            read_record(out)
        with pytest.raises(RunError, match="cannot resume: .*distinct"):
            read_resume_record(out)
        assert read_run(out) is None  # the run finder skips what the readers refuse
    (out / ckpt.CONFIG_FILE).write_text(json.dumps({**record, "config": {**record["config"], "num_envs": 0}}))
    with pytest.raises(ckpt.CheckpointError, match=r"config\.json: .*num_envs"):
        read_record(out)


def test_the_best_seed_is_the_highest_mean_return_ties_to_the_lowest_seed():
    from vtjax.runs.folders import best_seed

    assert best_seed({0: 1.0, 1: 3.0, 2: 2.0}) == 1
    assert best_seed({4: 2.0, 1: 2.0, 9: 2.0}) == 1
    assert best_seed({2: float("-inf")}) == 2
