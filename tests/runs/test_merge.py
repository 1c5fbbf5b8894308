"""vtjax.runs.merge: seeds trained apart gathered into one run folder, against the same seeds
trained together (the stand-in trainer's "chunks" layout: each seed computes what it computes
alone), and experiments/tools/merge_runs.py's errors."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import pathlib

import pytest
from standin import FAKE

from vtjax.config import TrainConfig, make_config
from vtjax.runs import folders, loop
from vtjax.runs.errors import RunError
from vtjax.runs.merge import merge_runs
from vtjax.runs.record import RunFolderExists, RunOptions, read_record


def _cfg(steps: int = 40, **fields) -> TrainConfig:
    base = {"image_size": 16, "horizon": 10, "chunk_steps": 20, "eval_every": 40, "eval_episodes": 3}
    return TrainConfig(agent=make_config("mp_drqv2", num_train_steps=steps), **{**base, **fields})


OPTS = RunOptions(checkpoint_every=0, keep=1, command=["test"])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Seeds 0 and 3 trained together, and each trained alone (seed 3 with a video of its own)."""
    root = tmp_path_factory.mktemp("runs")
    loop.run(_cfg(), root / "together", seeds=(0, 3), opts=OPTS, builders=FAKE)
    loop.run(_cfg(), root / "s0", seeds=(0,), opts=OPTS, builders=FAKE)
    loop.run(_cfg(seed=3), root / "s3", seeds=(3,), opts=dataclasses.replace(OPTS, command=["other"]), builders=FAKE)
    (root / "s3" / "videos").mkdir()
    (root / "s3" / "videos" / "same_seed3_ep0.gif").write_bytes(b"GIF89a")
    return root


def test_merged_seeds_read_like_the_same_seeds_trained_together(runs, tmp_path):
    out = tmp_path / "merged"
    record = merge_runs([runs / "s3", runs / "s0"], out)
    assert record["seeds"] == [0, 3] and record["config"]["seed"] == 0
    assert [m["seeds"] for m in record["merged_from"]] == [[3], [0]]
    assert [m["command"] for m in record["merged_from"]] == [["other"], ["test"]] and "command" not in record
    rec = read_record(out)
    together = read_record(runs / "together")
    assert rec.config == together.config and rec.seeds == together.seeds == (0, 3)
    assert json.loads((out / "eval.json").read_text()) == json.loads((runs / "together" / "eval.json").read_text())
    for seed in (0, 3):
        for name in ("eval.json",):
            assert (out / f"seed_{seed}" / name).read_bytes() == (runs / ("s0" if seed == 0 else "s3") / f"seed_{seed}" / name).read_bytes()
        merged_rows = folders.read_run(out).curves()
        joint_rows = folders.read_run(runs / "together").curves()
        assert merged_rows == joint_rows
    assert (out / "videos" / "same_seed3_ep0.gif").read_bytes() == b"GIF89a"
    assert record["protocol_episodes"] == 0  # the sources agree
    # A seed trained without its protocols merges with one that has them; each keeps its own.
    loop.run(_cfg(), tmp_path / "p2", seeds=(6,), opts=OPTS, builders=FAKE)
    raw = json.loads((tmp_path / "p2" / "config.json").read_text())
    (tmp_path / "p2" / "config.json").write_text(json.dumps({**raw, "protocol_episodes": 2}))
    mixed = merge_runs([runs / "s0", tmp_path / "p2"], tmp_path / "mixed")
    assert "protocol_episodes" not in mixed and [m["protocol_episodes"] for m in mixed["merged_from"]] == [0, 2]
    assert "created" in record and not list(tmp_path.glob(".merged.merging-*"))


def test_what_cannot_be_merged_is_refused_and_nothing_is_written(runs, tmp_path):
    out = tmp_path / "merged"
    with pytest.raises(RunError, match="at least two run folders"):
        merge_runs([runs / "s0"], out)
    with pytest.raises(RunError, match=r"seed 0 is in both .*s0 and .*together"):
        merge_runs([runs / "s0", runs / "together"], out)
    loop.run(_cfg(horizon=20), tmp_path / "h20", seeds=(5,), opts=OPTS, builders=FAKE)
    with pytest.raises(RunError, match=r"differ beyond the seed: horizon: 10 -> 20"):
        merge_runs([runs / "s0", tmp_path / "h20"], out)
    with pytest.raises(RunError, match=r"cannot merge .*absent: no run folder"):
        merge_runs([runs / "s0", tmp_path / "absent"], out)
    unfinished = tmp_path / "unfinished"
    loop.run(_cfg(), unfinished, seeds=(7,), opts=OPTS, builders=FAKE)
    final = json.loads((unfinished / "seed_7" / "eval.json").read_text())
    (unfinished / "seed_7" / "eval.json").write_text(json.dumps({**final, "step": 20}))
    with pytest.raises(RunError, match=r"seed 7 of .* has not finished: .* step 20 of 40"):
        merge_runs([runs / "s0", unfinished], out)
    (unfinished / "seed_7" / "eval.json").unlink()
    with pytest.raises(RunError, match=r"seed 7 of .* has no final evaluation"):
        merge_runs([runs / "s0", unfinished], out)
    clash = tmp_path / "clash"
    loop.run(_cfg(), clash, seeds=(8,), opts=OPTS, builders=FAKE)
    (clash / "videos").mkdir()
    (clash / "videos" / "same_seed3_ep0.gif").write_bytes(b"x")
    with pytest.raises(RunError, match=r"same_seed3_ep0.gif is in both"):
        merge_runs([runs / "s3", clash], out)
    assert not out.exists() and not list(tmp_path.glob(".merged.merging-*"))
    out.mkdir()
    (out / "mine.txt").write_text("keep")
    with pytest.raises(RunFolderExists, match="already exists and is not empty"):
        merge_runs([runs / "s0", runs / "s3"], out)
    assert [p.name for p in out.iterdir()] == ["mine.txt"]


def test_a_failed_copy_leaves_nothing_behind(runs, tmp_path, monkeypatch):
    import vtjax.runs.merge as merge_module

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(merge_module.shutil, "copytree", full)
    nested = tmp_path / "new" / "deeper" / "merged"
    with pytest.raises(RunError, match=r"cannot merge into .*merged: .*No space left"):
        merge_runs([runs / "s0", runs / "s3"], nested)
    assert list(tmp_path.iterdir()) == []


def test_the_script_merges_and_refuses_with_exit_status_2(runs, tmp_path, capsys):
    path = pathlib.Path(__file__).resolve().parents[2] / "experiments" / "tools" / "merge_runs.py"
    spec = importlib.util.spec_from_file_location("merge_runs_script", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    assert script.main([str(runs / "s0"), str(runs / "s3"), "--out", str(tmp_path / "m")]) == 0
    assert "seeds [0, 3]" in capsys.readouterr().out
    assert script.main([str(runs / "s0"), str(runs / "together"), "--out", str(tmp_path / "n")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("merge_runs.py: error: cannot merge: seed 0 is in both") and err.count("\n") == 1
    assert not (tmp_path / "n").exists()
    assert script.main(["--out", str(tmp_path / "n")]) == 2
