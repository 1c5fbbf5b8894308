"""run.py --teacher end to end at tiny sizes: a distilled student's run folder is a pixel run's
(evaluate.py and load_agent read it unchanged), it resumes with its own teacher, and every bad
teacher is one message, exit 2, nothing written. On a CPU a pixel RL run says how long it
will take and names distillation."""

from __future__ import annotations

import json
import shutil

import jax
import numpy as np
import pytest

from .conftest import EVAL_TINY, ROOT, TINY, assert_usage_error, call, load_script
from vtjax import config as config_lib
from vtjax.agents import drqv2
from vtjax.runs import checkpoint as ckpt
from vtjax.runs import folders, policy

run = load_script("run")
evaluate = load_script("evaluate")
table1 = load_script("table1")
TEACHER = ROOT / "experiments" / "results" / "tactile_reach" / "state"
STUDENT = [*TINY, "--num-envs", "2", "--teacher", str(TEACHER)]


@pytest.fixture(scope="module")
def student_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("distill") / "student"
    rc, _, err = call(run.main, [*STUDENT, "--out", folder])
    assert rc == 0, err
    return folder, err


def test_a_students_config_is_a_pixel_runs_and_names_its_teacher(student_run):
    folder, err = student_run
    record = json.loads((folder / "config.json").read_text())
    cfg = config_lib.from_dict(record["config"])
    assert cfg.agent.variant == "mp_drqv2" and cfg.sensors == ("camera", "tactile", "proprio")
    assert record["preset"] == "distill" and cfg.agent.lr == 3e-4 and cfg.num_envs == 2
    teacher = record["distill"]["teacher"]
    assert teacher["run"] == str(TEACHER) and teacher["seed"] in (0, 1, 2) and len(teacher["policy_sha256"]) == 64
    assert teacher["config"]["agent"]["variant"] == "state_drqv2"
    assert config_lib.distill_from_dict(record["distill"]["config"]) == config_lib.DistillConfig()
    found = folders.read_run(folder)
    assert found.distilled and found.column == "vtp_mp" and found.label == "VTP MP, distilled"
    assert "learns slowly on a CPU" not in err


def test_a_student_logs_its_cloning_and_handover(student_run):
    folder, _ = student_run
    rows = [json.loads(line) for line in (folder / "seed_0" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [40]
    for key in ("bc_loss", "bc_abs_error", "teacher_share", "handover", "student_gap", "eval_return_mean"):
        assert rows[-1][key] is not None and np.isfinite(rows[-1][key]), key
    assert rows[-1]["updates"] > 0 and rows[-1]["teacher_share"] > 0.9  # beta ~ 1 over the first 40 steps


def test_a_student_loads_and_evaluates_like_any_pixel_run(student_run, tmp_path):
    folder, _ = student_run
    loaded = policy.load_agent(folder)
    template = jax.eval_shape(loaded.trainer.init, jax.random.key(0)).agent
    saved, step = policy.load_policy(folder / "seed_0" / "policy.npz", template)
    assert step == loaded.step == 40
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(np.array_equal(a, b)), saved.params,
                                     drqv2.policy_only(loaded.agent).params))
    bare = tmp_path / "no_checkpoints"  # as run.py --checkpoint-every 0 leaves a run
    shutil.copytree(folder, bare, ignore=shutil.ignore_patterns("checkpoints"))
    from_policy = policy.load_agent(bare)
    assert from_policy.step == 40 and jax.tree.all(jax.tree.map(lambda a, b: bool(np.array_equal(a, b)),
                                                                saved.params, from_policy.agent.params))
    with pytest.raises(ckpt.CheckpointError):
        policy.load_agent(bare, step=40)  # a step asks for a checkpoint
    copy = tmp_path / "student"
    shutil.copytree(folder, copy)
    rc, out, err = call(evaluate.main, [copy, *EVAL_TINY])
    assert rc == 0, err
    assert json.loads((copy / "evaluation.json").read_text())["best_seed"] == 0
    # Table I keeps students apart: skipped with a note there, tabled alone by --students.
    rc, out, err = call(table1.main, [tmp_path, "--tasks", "tactile_reach", "--columns", "vtp_mp"])
    assert rc == 0, err
    assert "a student distilled from a teacher, not RL" in out and "| — |" in out
    rc, out, err = call(table1.main, [tmp_path, "--tasks", "tactile_reach", "--columns", "vtp_mp", "--students"])
    assert rc == 0, err
    assert out.startswith("# Distilled students") and "not the paper's reinforcement learning" in out
    assert f"distilled from {TEACHER}" in out and (tmp_path / "table1_students.md").is_file()
    training = next(line for line in out.splitlines() if line.startswith("| TactileReach | Training"))
    assert "—" not in training


def test_a_student_resumes_with_its_own_teacher(student_run, tmp_path):
    folder, _ = student_run
    copy = tmp_path / "student"
    shutil.copytree(folder, copy)
    rc, _, err = call(run.main, ["--resume", copy, "--steps", "80"])
    assert rc == 0, err
    rows = [json.loads(line) for line in (copy / "seed_0" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [40, 80] and rows[-1]["teacher_share"] > 0.9


def test_a_resume_refuses_another_teacher_or_a_changed_one(student_run, tmp_path):
    folder, _ = student_run
    assert_usage_error(run.main, ["--resume", folder, "--teacher", TEACHER], "run.py", "the run's own teacher",
                       folder=folder)
    copy = tmp_path / "student"
    shutil.copytree(folder, copy)
    record = json.loads((copy / "config.json").read_text())
    record["distill"]["teacher"]["policy_sha256"] = "0" * 64
    (copy / "config.json").write_text(json.dumps(record))
    assert_usage_error(run.main, ["--resume", copy, "--steps", "80"], "run.py", "policy.npz changed", folder=copy)


def _damaged_teacher(tmp_path):
    bad = tmp_path / "teacher"
    shutil.copytree(TEACHER, bad)
    for s in (0, 1, 2):
        path = bad / f"seed_{s}" / "policy.npz"
        data = bytearray(path.read_bytes())
        data[len(data) // 2: len(data) // 2 + 64] = bytes(64)
        path.write_bytes(bytes(data))
    return bad


@pytest.mark.parametrize("argv, fragments", [
    (["--teacher", "{tmp}/nowhere"], ("--teacher", "cannot use it as a teacher", "nowhere")),
    (["--teacher", "{damaged}"], ("cannot use it as a teacher", "policy.npz")),
    (["--teacher", str(TEACHER), "--task", "door"], ("trained on task 'tactile_reach'", "'door'")),
    (["--teacher", str(TEACHER), "--agent", "state_drqv2"], ("a student learns from images",)),
    (["--teacher", str(TEACHER), "--teacher-seed", "7"], ("no seed 7",)),
    (["--teacher-seed", "1"], ("--teacher-seed", "--teacher RUN_DIR")),
    (["--set", "distill.action_noise=0.2"], ("--set distill.*", "--teacher")),
    (["--teacher", str(TEACHER), "--set", "distill.handover=2,0,10"], ("distill.handover",)),
    (["--teacher", str(TEACHER), "--set", "distill.beta=1"], ("unknown key 'distill.beta'", "distill.handover")),
])
def test_a_bad_teacher_is_one_message_and_exit_2(argv, fragments, tmp_path):
    argv = [a.format(tmp=tmp_path, damaged=_damaged_teacher(tmp_path) if "{damaged}" in a else "") for a in argv]
    out = tmp_path / "out"
    assert_usage_error(run.main, [*TINY, "--num-envs", "2", *argv, "--out", out], "run.py", *fragments)
    assert not out.exists()


def test_a_long_pixel_rl_run_on_a_cpu_says_how_long_and_names_distillation(tmp_path):
    """Once the run is validated (a stand-in trainer, so nothing trains for days)."""
    from standin import FAKE

    argv = ["--steps", "400000", "--chunk-steps", "400000", "--eval-every", "400000", "--videos", "0"]
    rc, _, err = call(lambda a: run.main(a, builders=FAKE), [*argv, "--out", tmp_path / "pixels"])
    assert rc == 0, err
    notice = next(line for line in err.splitlines() if "learns slowly on a CPU" in line)
    assert notice.startswith("run.py: ") and "198,000 updates" in notice and "days" in notice
    assert "--teacher experiments/results/tactile_reach/state" in notice
    rc, _, err = call(lambda a: run.main(a, builders=FAKE), [*argv, "--agent", "state_drqv2", "--out", tmp_path / "s"])
    assert rc == 0 and "learns slowly" not in err


def test_the_notice_scales_with_the_run_and_keeps_quiet_where_it_does_not_apply():
    from vtjax.runs import loop

    paper = config_lib.TrainConfig(task="door")
    assert "248,000 updates" in loop.cpu_notice(paper, "cpu") and loop.cpu_notice(paper, "gpu") is None
    assert loop.cpu_notice(config_lib.TrainConfig(agent=config_lib.make_config("state_drqv2")), "cpu") is None
    short = config_lib.TrainConfig(agent=config_lib.make_config("mp_drqv2", num_train_steps=6000))
    assert loop.cpu_notice(short, "cpu") is None  # 1,000 updates: under the hour after which it speaks
