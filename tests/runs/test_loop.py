"""vtjax.runs.loop: the run loop over the stand-in trainer (tests/standin.py: a few numbers,
milliseconds per run), called as a notebook calls it: `loop.run(..., builders=...)`, no command
line in front."""

from __future__ import annotations

import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from standin import FAKE, FAULTS

from vtjax.config import TrainConfig, from_dict, make_config
from vtjax.runs import checkpoint as ckpt
from vtjax.runs import folders, loop, policy
from vtjax.runs.errors import RunError
from vtjax.runs.guards import NonFinite
from vtjax.runs.metrics import Metrics
from vtjax.runs.record import RunOptions, check_resume, read_resume_record

# A failed restore leaves orbax coroutines that are collected later, in whichever test runs then.
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


@pytest.fixture(autouse=True)
def no_faults():
    FAULTS.clear()
    yield
    FAULTS.clear()


def _cfg(steps: int, **fields) -> TrainConfig:
    return TrainConfig(image_size=16, horizon=10, chunk_steps=20, eval_every=40, eval_episodes=3,
                       agent=make_config("mp_drqv2", num_train_steps=steps), **fields)


def _opts(checkpoint_every: int = 40, keep: int = 3, **kw) -> RunOptions:
    return RunOptions(checkpoint_every=checkpoint_every, keep=keep, command=["test"], **kw)


def _resume(out, steps: int | None = None, builders=FAKE) -> dict:
    """A resume as a notebook writes it: the saved record and config, checked, then run."""
    record = read_resume_record(out)
    cfg = from_dict(record["config"])
    if steps is not None:
        cfg = dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, num_train_steps=steps))
    seeds = check_resume(out, record, cfg)
    opts = _opts(record["checkpoint_every"], record["keep_checkpoints"], videos=record["videos"])
    return loop.run(cfg, out, seeds, opts, record=record, builders=builders)


def _steps(seed_folder) -> list[int]:
    return [r["step"] for r in Metrics(seed_folder).rows()]


def test_evaluates_and_checkpoints_on_crossing_their_period_and_at_the_end(tmp_path):
    finals = loop.run(_cfg(100), tmp_path / "r", opts=_opts(checkpoint_every=60, keep=5), builders=FAKE)
    rows = Metrics(tmp_path / "r" / "seed_0").rows()
    assert [r["step"] for r in rows] == [20, 40, 60, 80, 100]
    assert [r["step"] for r in rows if r["eval_return_mean"] is not None] == [40, 80, 100]
    with ckpt.Checkpoints(tmp_path / "r" / "seed_0" / "checkpoints", create=False) as c:
        assert c.steps() == [60, 100]
    assert finals[0]["step"] == 100 and len(finals[0]["per_episode"]["return"]) == 3
    assert json.loads((tmp_path / "r" / "seed_0" / "eval.json").read_text()) == finals[0]


def test_several_seeds_train_in_one_program_in_seed_folders(tmp_path, capsys):
    out = tmp_path / "r"
    finals = loop.run(_cfg(40), out, seeds=(0, 3), opts=_opts(), builders=FAKE)
    assert "agent steps per chunk for each of 2 seeds" in capsys.readouterr().err  # one program
    assert json.loads((out / "config.json").read_text())["seeds"] == [0, 3]
    assert list(finals) == [0, 3] and finals[0]["per_episode"]["return"] != finals[3]["per_episode"]["return"]
    summary = json.loads((out / "eval.json").read_text())
    assert summary["seeds"] == [0, 3] and set(summary["per_seed"]) == {"0", "3"}
    assert summary["return_mean"] == pytest.approx(np.mean([f["return_mean"] for f in finals.values()]))
    with pytest.raises(ckpt.CheckpointError, match=r"holds seeds \[0, 3\]; pass seed="):
        policy.load_agent(out)
    with pytest.raises(ckpt.CheckpointError, match=r"no seed 1; its seeds: \[0, 3\]"):
        policy.load_agent(out, seed=1)
    # Each seed computes what it computes alone (the "chunks" layout).
    alone = loop.run(_cfg(40, seed=3), tmp_path / "alone", seeds=(3,), opts=_opts(), builders=FAKE)
    assert alone[3]["per_episode"] == finals[3]["per_episode"]
    assert [r["critic_loss"] for r in Metrics(tmp_path / "alone" / "seed_3").rows()] == \
        [r["critic_loss"] for r in Metrics(out / "seed_3").rows()]


def test_no_checkpoints_and_the_final_agents_protocols(tmp_path, capsys):
    seen = []

    def evaluation(cfg, dr, episodes):  # stands in for the three protocol programs
        def run_it(agent, key):
            seen.append((dr, episodes))
            ret = agent["w"][0] + jax.random.uniform(key, (episodes,)) + (dr is not None)
            return {"return": ret, "success": ret > 1.0, "contacts": jnp.ones(episodes)}
        return run_it

    out = tmp_path / "r"
    loop.run(_cfg(40), out, seeds=(0, 1), opts=_opts(checkpoint_every=0, protocol_episodes=4),
             builders=FAKE._replace(evaluation=evaluation))
    assert sorted(seen, key=str) == sorted([(None, 4), ("dynamics", 4), ("visual", 4)] * 2, key=str)
    for seed in (0, 1):
        d = out / f"seed_{seed}"
        assert not (d / "checkpoints").exists() or not any((d / "checkpoints").iterdir())
        protocol = json.loads((d / "protocol.json").read_text())
        assert protocol["seed"] == seed and protocol["step"] == 40
        for name in ("same", "dr_dynamics", "dr_visual"):
            assert protocol[name]["episodes"] == 4 and len(protocol[name]["per_episode"]["return"]) == 4
            assert protocol[name]["return_mean"] == pytest.approx(np.mean(protocol[name]["per_episode"]["return"]))
    record = json.loads((out / "config.json").read_text())
    assert record["checkpoint_every"] == 0 and record["protocol_episodes"] == 4
    assert "protocols of the final agent" in capsys.readouterr().err
    # Table I reads the folder: Training from both seeds' final evaluations, the Same / DR rows
    # from the best seed's protocol.json.
    (found,) = folders.find_runs(out)
    finals = {s: json.loads((out / f"seed_{s}" / "eval.json").read_text()) for s in (0, 1)}
    best = max(finals, key=lambda s: finals[s]["return_mean"])
    assert found.evaluation["best_seed"] == best and found.evaluation["training"]["episodes"] == 6
    best_protocol = json.loads((out / f"seed_{best}" / "protocol.json").read_text())
    assert found.evaluation["protocols"]["dr_visual"]["return_mean"] == \
        pytest.approx(best_protocol["dr_visual"]["return_mean"])


def test_resume_of_several_seeds_continues_each_and_starts_missing_ones(tmp_path, capsys):
    out = tmp_path / "r"
    loop.run(_cfg(40), out, seeds=(0, 1), opts=_opts(videos=0), builders=FAKE)
    shutil.rmtree(out / "seed_1")  # as if interrupted before seed 1 began
    _resume(out, steps=60)
    assert _steps(out / "seed_0") == [20, 40, 60] and _steps(out / "seed_1") == [20, 40, 60]
    err = capsys.readouterr().err
    assert "resumed" in err and "initialised" in err
    assert len(json.loads((out / "config.json").read_text())["resumed"]) == 1


def test_resume_of_a_finished_run_skips_it(tmp_path, capsys):
    out = tmp_path / "r"
    loop.run(_cfg(40), out, opts=_opts(), builders=FAKE)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    _resume(out, builders=FAKE._replace(make_multi_seed=None))
    assert "already reached step 40" in capsys.readouterr().err
    after = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert {p for p in set(before) | set(after) if before.get(p) != after.get(p)} <= {out / "config.json"}


def test_resumed_run_continues_the_same_trajectory(tmp_path):
    whole = loop.run(_cfg(80), tmp_path / "a", opts=_opts(), builders=FAKE)
    loop.run(_cfg(40), tmp_path / "b", opts=_opts(), builders=FAKE)
    resumed = _resume(tmp_path / "b", steps=80)
    assert resumed[0]["per_episode"] == whole[0]["per_episode"]
    keep = ("step", "critic_loss", "train_episode_return", "eval_return_mean")
    assert [{k: r[k] for k in keep} for r in Metrics(tmp_path / "a" / "seed_0").rows()] == \
           [{k: r[k] for k in keep} for r in Metrics(tmp_path / "b" / "seed_0").rows()]


def test_a_non_finite_agent_stops_before_its_chunk_is_logged_or_saved(tmp_path):
    FAULTS[60] = ("nan_param", "b")  # a parameter that no summary value shows
    with pytest.raises(NonFinite, match=r"non-finite parameters: agent\['b'\] at step 60 .*step 40"):
        loop.run(_cfg(100), tmp_path / "r", opts=_opts(checkpoint_every=20), builders=FAKE)
    assert _steps(tmp_path / "r" / "seed_0") == [20, 40]
    with ckpt.Checkpoints(tmp_path / "r" / "seed_0" / "checkpoints", create=False) as c:
        assert c.steps() == [20, 40]


def test_the_library_run_refuses_a_folder_that_is_not_empty(tmp_path):
    never = loop.Builders(make_train=lambda cfg: pytest.fail("built a trainer for a folder in use"))
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(RunError, match="already exists"):
        loop.run(TrainConfig(), tmp_path, builders=never)
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


def test_eta_counts_the_chunks_and_evaluations_left():
    # 1,000 steps left at 100 per chunk (10 chunks of 2 s) and evaluations every 500 steps plus
    # the final one (3 of 5 s).
    assert loop.eta(1000, 100, 2.0, 500, 5.0) == pytest.approx(35.0)
    assert loop.eta(150, 100, 2.0, 500, 5.0) == pytest.approx(2 * 2.0 + 5.0)
    assert loop.eta(0, 100, 2.0, 500, 5.0) == 0.0
    assert (loop.format_s(65), loop.format_s(3725), loop.format_s(59.6)) == ("1:05", "1:02:05", "1:00")
