"""experiments/run.py: config resolution, bad input (one message, exit 2, folder untouched), and a
tiny end-to-end run that writes every file and resumes from its checkpoint.

The end-to-end tests share one run (module fixture): compilation dominates their time.
"""

import contextlib
import csv
import hashlib
import importlib.util
import io
import json
import pathlib
import shutil
import subprocess
import sys

import jax
import numpy as np
import pytest
from PIL import Image

from vtjax import config as config_lib
from vtjax.config import VARIANTS
from vtjax.runs import checkpoint as ckpt
from vtjax.runs import folders, policy
from vtjax.runs import videos

from .conftest import TINY

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "experiments" / "run.py"


def _load_cli():
    spec = importlib.util.spec_from_file_location("vtjax_run_cli", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


run = _load_cli()
# A failed restore leaves orbax coroutines that are collected later, in whichever test runs then.
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


def resolve(*argv, base=None):
    return run.resolve_config(run.build_parser().parse_args(list(argv)), base=base)


def snapshot(folder: pathlib.Path) -> dict:
    """{relative path: sha1} of every file under `folder` (folders as None)."""
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest() if p.is_file() else None
            for p in sorted(folder.rglob("*"))}


def call(argv, capsys):
    rc = run.main(list(argv))
    out = capsys.readouterr()
    return rc, out.err


def assert_usage_error(argv, capsys, *fragments, folder: pathlib.Path | None = None):
    before = snapshot(folder) if folder is not None else None
    rc, err = call(argv, capsys)
    assert rc == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("run.py: error: "), err
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in err, err
    if folder is not None:
        assert snapshot(folder) == before


# ---------------------------------------------------------------------- config resolution

def test_defaults_are_the_papers_main_run():
    cfg = resolve()
    assert cfg.task == "tactile_reach" and cfg.sensors == ("camera", "tactile", "proprio")
    assert cfg.agent == VARIANTS["mp_drqv2"] and cfg.steps == 500_000
    assert (cfg.num_envs, cfg.eval_every, cfg.eval_episodes, cfg.image_size) == (1, 10_000, 5, 84)


def test_state_agent_defaults_to_the_vector_sensors():
    cfg = resolve("--agent", "state_drqv2", "--task", "door")
    assert cfg.sensors == ("proprio", "object") and cfg.agent == VARIANTS["state_drqv2"] and cfg.steps == 300_000
    assert resolve("--agent", "state_drqv2", "--sensors", "object").sensors == ("object",)


def test_quick_preset_sets_its_fields_over_the_variant():
    cfg = resolve("--preset", "quick", "--agent", "drtd3")
    q = run.PRESETS["quick"]
    assert cfg.image_size == q["image_size"] and cfg.horizon == q["horizon"] and cfg.chunk_steps == q["chunk_steps"]
    assert cfg.agent.batch_size == q["agent"]["batch_size"] and cfg.steps == q["agent"]["num_train_steps"]
    assert cfg.agent.nstep == 1  # still DrTD3


def test_flags_override_the_config_file_and_set_overrides_flags(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"task": "door", "horizon": 50, "agent": {"lr": 3e-4, "batch_size": 64}, "nstep": 2}))
    cfg = resolve("--config", str(path), "--horizon", "70", "--set", "batch_size=16", "--set", "agent.discount=0.9")
    assert cfg.task == "door" and cfg.horizon == 70
    assert (cfg.agent.lr, cfg.agent.batch_size, cfg.agent.nstep, cfg.agent.discount) == (3e-4, 16, 2, 0.9)


def test_config_file_may_be_a_runs_config_json(tmp_path):
    cfg = resolve("--agent", "mp_drqv2_tac_gate", "--steps", "1234")
    (tmp_path / "config.json").write_text(json.dumps({"config": config_lib.to_dict(cfg), "seeds": [0]}))
    assert resolve("--config", str(tmp_path / "config.json")) == cfg


def test_dr_overrides_the_variants_train_dr():
    assert resolve("--dr", "dynamics").agent.train_dr == "dynamics"
    assert resolve("--agent", "mp_drqv2_dr_dynamics", "--dr", "none").agent.train_dr is None
    assert resolve("--agent", "mp_drqv2_dr_visual").agent.train_dr == "visual"


def test_set_parses_by_field_type():
    cfg = resolve("--set", "tactile_gate=true", "--set", "stddev_schedule=1,0.2,1000", "--set", "train_dr=none",
                  "--set", "chunk_steps=7", "--set", "lr=1e-3")
    assert cfg.agent.tactile_gate is True and cfg.agent.stddev_schedule == (1.0, 0.2, 1000)
    assert cfg.agent.train_dr is None and cfg.chunk_steps == 7 and cfg.agent.lr == 1e-3


@pytest.mark.parametrize("text, seeds", [("3", (0, 1, 2)), ("0,4", (0, 4)), ("7,", (7,))])
def test_seeds_are_a_count_or_a_list(text, seeds):
    assert run.build_parser().parse_args(["--seeds", text]).seeds == seeds


# ---------------------------------------------------------------------- bad input

@pytest.mark.parametrize("argv, fragments", [
    (["--task", "nope"], ["--task", "tactile_reach", "door", "tactile_lift"]),
    (["--agent", "nope"], ["--agent", "mp_drqv2", "drtd3"]),
    (["--sensors", "camera,sonar"], ["sonar", "camera, tactile, proprio"]),
    (["--sensors", "camera,camera"], ["twice"]),
    (["--dr", "nope"], ["--dr", "none", "dynamics", "visual"]),
    (["--preset", "nope"], ["--preset", "paper", "quick"]),
    (["--agent", "sp_drqv2", "--sensors", "camera,proprio"], ["singlepath", "needs both"]),
    (["--agent", "mp_drqv2_tac_gate", "--sensors", "camera,proprio"], ["tactile_gate", "tactile"]),
    (["--sensors", "proprio"], ["image sensor", "state_drqv2"]),
    (["--agent", "state_drqv2", "--sensors", "camera,proprio"], ["no image encoder", "['camera']"]),
    (["--steps", "0"], ["--steps", "positive"]),
    (["--steps", "-3"], ["--steps", "positive"]),
    (["--steps", "many"], ["--steps", "positive integer"]),
    (["--set", "nope=1"], ["unknown key 'nope'", "batch_size", "chunk_steps"]),
    (["--set", "batch_size=big"], ["batch_size", "expected int", "'big'"]),
    (["--set", "tactile_gate=maybe"], ["tactile_gate", "expected bool"]),
    (["--set", "lr"], ["KEY=VALUE"]),
    (["--set", "variant=drtd3"], ["--agent"]),
    (["--set", "stddev_schedule=1,2"], ["stddev_schedule", "3 values"]),
    (["--set", "horizon=0"], ["horizon", "positive"]),
    (["--image-size", "8"], ["image_size", "16"]),
    (["--seeds", "0,0"], ["--seeds", "distinct"]),
    (["--seeds", "x"], ["--seeds"]),
    (["--bogus"], ["unrecognized arguments: --bogus"]),
])
def test_bad_input_is_one_message_and_exit_2(argv, fragments, capsys, tmp_path):
    assert_usage_error([*argv, "--out", str(tmp_path / "run")], capsys, *fragments)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("content, fragment", [
    (None, "no such file"),
    ("{not json", "not valid JSON"),
    ("[1, 2]", "JSON object"),
    ('{"tsak": "door"}', "unknown field 'tsak'"),
    ('{"agent": {"btach_size": 1}}', "unknown agent field 'btach_size'"),
    ('{"horizon": "long"}', "horizon: expected int"),
])
def test_bad_config_file_is_one_message_and_exit_2(content, fragment, capsys, tmp_path):
    path = tmp_path / "c.json"
    if content is not None:
        path.write_text(content)
    assert_usage_error(["--config", str(path), "--out", str(tmp_path / "run")], capsys, str(path), fragment)
    assert not (tmp_path / "run").exists()


def test_config_file_of_an_unknown_task_is_refused(capsys, tmp_path):
    path = tmp_path / "c.json"
    path.write_text('{"task": "kitchen"}')
    assert_usage_error(["--config", str(path), "--out", str(tmp_path / "run")], capsys, "unknown task 'kitchen'",
                       "door")


def test_existing_run_folder_without_resume_is_refused_untouched(capsys, tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "metrics.csv").write_text("step\n1\n")
    assert_usage_error(["--out", str(folder)], capsys, str(folder), "already exists", "--resume", folder=folder)


def _fake_run_folder(folder: pathlib.Path, **cfg_flags) -> None:
    folder.mkdir(parents=True)
    cfg = resolve(*[x for k, v in cfg_flags.items() for x in (f"--{k.replace('_', '-')}", str(v))])
    (folder / "config.json").write_text(json.dumps({"config": config_lib.to_dict(cfg), "seeds": [0]}))


def test_resume_needs_a_folder(capsys, tmp_path):
    assert_usage_error(["--resume"], capsys, "--resume needs the run folder")
    assert_usage_error(["--resume", str(tmp_path / "absent")], capsys, "no run folder", str(tmp_path / "absent"))
    assert not (tmp_path / "absent").exists()


def test_resume_of_a_folder_that_is_no_run_is_refused(capsys, tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    assert_usage_error(["--resume", str(tmp_path)], capsys, "not a run folder", folder=tmp_path)


def test_resume_without_checkpoint_is_refused_untouched(capsys, tmp_path):
    folder = tmp_path / "run"
    _fake_run_folder(folder, steps=100)
    assert_usage_error(["--resume", str(folder)], capsys, "no checkpoint", folder=folder)
    (folder / "seed_0" / "checkpoints").mkdir(parents=True)
    assert_usage_error(["--out", str(folder), "--resume"], capsys, "no complete checkpoint", folder=folder)


def test_resume_of_a_corrupted_checkpoint_is_refused_untouched(capsys, tmp_path):
    folder = tmp_path / "run"
    _fake_run_folder(folder, steps=100)
    with ckpt.Checkpoints(folder / "seed_0" / "checkpoints") as c:
        c.save(20, {"x": np.zeros(3)})
    (folder / "seed_0" / "checkpoints" / "20" / "meta" / "metadata").write_text("{garbage")
    assert_usage_error(["--resume", str(folder)], capsys, "unreadable", str(folder / "seed_0" / "checkpoints"),
                       folder=folder)


def test_resume_of_a_corrupted_config_is_refused_untouched(capsys, tmp_path):
    (tmp_path / "config.json").write_text('{"config": {"task": 3}}')
    assert_usage_error(["--resume", str(tmp_path)], capsys, "config.json", "task", folder=tmp_path)


def test_help_explains_every_flag_with_its_default(capsys):
    assert run.main(["--help"]) == 0
    text = capsys.readouterr().out
    for flag in ("--task", "--agent", "--sensors", "--dr", "--steps", "--seeds", "--num-envs", "--eval-every",
                 "--eval-episodes", "--image-size", "--horizon", "--out", "--resume", "--config", "--set", "--preset"):
        assert flag in text
    assert text.count("(default:") >= 16
    assert "seed_<n>" in text and "500000" in text


def test_script_exits_2_with_one_line_and_no_traceback(tmp_path):
    proc = subprocess.run([sys.executable, str(SCRIPT), "--agent", "sp_drqv2", "--sensors", "tactile,proprio",
                           "--out", str(tmp_path / "r")], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2
    errors = [line for line in proc.stderr.splitlines() if line.startswith("run.py: error:")]
    assert len(errors) == 1 and "singlepath" in errors[0]
    assert "Traceback" not in proc.stderr and not (tmp_path / "r").exists()


# ---------------------------------------------------------------------- end to end

@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A 2-chunk run (40 agent steps) at 16 px with a final-evaluation video; (folder, stderr).
    (One video: the same program as conftest's evaluate.py GIF, so the compilation cache has it.)"""
    folder = tmp_path_factory.mktemp("e2e") / "run"
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = run.main([*TINY, "--videos", "1", "--out", str(folder)])
    assert rc == 0, err.getvalue()
    return folder, err.getvalue()


def _rows(folder):
    """(metrics.jsonl rows, metrics.csv rows) of a seed folder."""
    jsonl = [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines()]
    with (folder / "metrics.csv").open(newline="") as f:
        csv_rows = list(csv.DictReader(f))
    return jsonl, csv_rows


def test_run_writes_config_with_versions_and_command(tiny_run):
    folder, _ = tiny_run
    record = json.loads((folder / "config.json").read_text())
    cfg = config_lib.from_dict(record["config"])
    assert (cfg.image_size, cfg.horizon, cfg.chunk_steps, cfg.steps, cfg.agent.batch_size) == (16, 10, 20, 40, 8)
    assert record["seeds"] == [0] and record["preset"] == "paper"
    assert record["versions"]["jax"] == jax.__version__ and "orbax-checkpoint" in record["versions"]
    assert record["command"][0] == "run.py" and "--image-size" in record["command"]
    assert "tensorboard" in record


def test_run_writes_one_metrics_row_per_chunk(tiny_run):
    folder, _ = tiny_run
    jsonl, csv_rows = _rows(folder / "seed_0")
    assert [r["step"] for r in jsonl] == [20, 40] and [int(r["step"]) for r in csv_rows] == [20, 40]
    for r in jsonl:
        for key in ("wall_s", "chunk_s", "env_steps_per_s", "updates_per_s", "critic_loss", "actor_loss",
                    "train_episode_return", "train_episode_success", "train_episode_contacts", "eval_return_mean",
                    "eval_return_std", "eval_success_rate", "eval_contacts_mean"):
            assert r[key] is not None and np.isfinite(r[key]), key
        assert r["env_steps_per_s"] > 0 and r["train_episodes"] == 2
    assert jsonl[0]["compile_s"] > 0 and jsonl[1]["compile_s"] is None
    assert jsonl[1]["wall_s"] > jsonl[0]["wall_s"]
    assert float(csv_rows[1]["eval_return_mean"]) == pytest.approx(jsonl[1]["eval_return_mean"])


def test_run_writes_final_eval_per_episode(tiny_run):
    folder, _ = tiny_run
    final = json.loads((folder / "seed_0" / "eval.json").read_text())
    assert final["step"] == 40 and final["episodes"] == 2
    assert set(final["per_episode"]) == {"return", "success", "contacts"}
    assert all(len(v) == 2 for v in final["per_episode"].values())
    assert final["return_mean"] == pytest.approx(np.mean(final["per_episode"]["return"]))


def test_run_writes_the_policy_of_its_last_evaluation(tiny_run):
    folder, _ = tiny_run
    final = json.loads((folder / "seed_0" / "eval.json").read_text())
    loaded = policy.load_agent(folder)
    template = jax.eval_shape(loaded.trainer.init, jax.random.key(0)).agent
    actor, step = policy.load_policy(folder / "seed_0" / ckpt.POLICY_FILE, template)
    assert step == final["step"] == 40
    # The policy alone evaluates as the checkpointed agent does: the same episodes.
    result = loaded.trainer.evaluate(actor, jax.random.fold_in(jax.random.split(jax.random.key(0))[1], step))
    assert np.asarray(result["return"]).tolist() == pytest.approx(final["per_episode"]["return"], abs=1e-5)


def test_run_writes_gifs_of_the_final_evaluation(tiny_run):
    folder, err = tiny_run
    final = json.loads((folder / "seed_0" / "eval.json").read_text())
    assert [v["path"] for v in final["videos"]] == ["videos/final_step40_ep0.gif"]
    mp4 = ["final_step40_ep0.mp4"] if videos.has_mp4() else []
    assert [v.get("mp4") for v in final["videos"]] == ([f"videos/{m}" for m in mp4] or [None])
    assert sorted(p.name for p in (folder / "seed_0" / "videos").iterdir()) == ["final_step40_ep0.gif", *mp4]
    for v in final["videos"]:
        with Image.open(folder / "seed_0" / v["path"]) as gif:
            assert gif.n_frames == 11  # the reset frame and the 10 control steps
        # The GIF replays the evaluation's own episode: same reset key, same mean actions.
        assert v["return"] == pytest.approx(final["per_episode"]["return"][v["episode"]], rel=1e-3, abs=1e-3)
    assert "video(s) of the final evaluation" in err


@pytest.mark.parametrize("argv, fragments", [
    (["--videos", "3"], ["videos (3) must be at most eval_episodes (2)"]),
    (["--videos", "-1"], ["--videos", "non-negative"]),
])
def test_bad_videos_count_is_refused(argv, fragments, capsys, tmp_path):
    assert_usage_error([*TINY, *argv, "--out", str(tmp_path / "run")], capsys, *fragments)
    assert not (tmp_path / "run").exists()


def test_run_keeps_the_newest_checkpoints_and_reports_compile(tiny_run):
    folder, err = tiny_run
    with ckpt.Checkpoints(folder / "seed_0" / "checkpoints", create=False) as c:
        assert c.steps() == [20, 40]
    assert "compiled in" in err and "eval return" in err and "Traceback" not in err
    # Each evaluation line carries the progress: step of total, training rate and time left.
    evals = [line for line in err.splitlines() if "eval return" in line]
    assert len(evals) == 2 and all("steps/s training, ETA " in line for line in evals)
    assert evals[0].split("step ")[1].startswith("20/40") and evals[1].rstrip().endswith("ETA 0:00")


def test_load_agent_restores_the_newest_agent(tiny_run):
    folder, _ = tiny_run
    loaded = policy.load_agent(folder)
    assert loaded.step == 40 and loaded.config.image_size == 16
    template = jax.eval_shape(loaded.trainer.init, jax.random.key(0)).agent
    assert jax.tree.structure(loaded.agent) == jax.tree.structure(template)
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(loaded.agent.params))


def test_resume_with_another_config_is_refused_untouched(tiny_run, capsys):
    folder, _ = tiny_run
    assert_usage_error(["--resume", str(folder), "--horizon", "20"], capsys,
                       "only agent.num_train_steps (the steps) may change", "horizon: 10 -> 20", folder=folder)
    assert_usage_error(["--resume", str(folder), "--set", "lr=1"], capsys, "lr: 0.0001 -> 1.0", folder=folder)


def test_resume_of_an_unreadable_state_is_refused_untouched(tiny_run, capsys, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(tiny_run[0], folder)
    for f in (folder / "seed_0" / "checkpoints" / "40" / "state").rglob("manifest.ocdbt"):
        f.write_bytes(b"broken")
    assert_usage_error(["--resume", str(folder), "--steps", "60"], capsys, "step 40", "unreadable",
                       "fall back to step 20", folder=folder)


def test_resume_continues_from_the_checkpoint_without_duplicate_rows(tiny_run, capsys, tmp_path):
    # A run cut after its step-20 checkpoint: the step-40 checkpoint gone, its row still logged.
    # Same config, so the resume reuses the fixture's compiled programs (make_train's memo).
    folder = tmp_path / "run"
    shutil.copytree(tiny_run[0], folder)
    before, _ = _rows(folder / "seed_0")
    shutil.rmtree(folder / "seed_0" / "checkpoints" / "40")
    rc, err = call(["--resume", str(folder), "--videos", "0"], capsys)
    assert rc == 0, err
    assert "resumed" in err and "at step 20" in err
    jsonl, csv_rows = _rows(folder / "seed_0")
    assert [r["step"] for r in jsonl] == [20, 40] and [int(r["step"]) for r in csv_rows] == [20, 40]
    assert jsonl[0] == before[0] and jsonl[1]["wall_s"] > jsonl[0]["wall_s"] and jsonl[1]["updates"] > 0
    assert json.loads((folder / "config.json").read_text())["resumed"][-1]
    assert json.loads((folder / "seed_0" / "eval.json").read_text())["step"] == 40
    with ckpt.Checkpoints(folder / "seed_0" / "checkpoints", create=False) as c:
        assert c.steps() == [20, 40]


@pytest.mark.slow
def test_resume_with_more_steps_continues_without_duplicate_rows(tiny_run, capsys, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(tiny_run[0], folder)
    before, _ = _rows(folder / "seed_0")
    # A row written after the newest checkpoint (a crash before it was saved) is dropped.
    with (folder / "seed_0" / "metrics.jsonl").open("a") as f:
        f.write(json.dumps({**before[-1], "step": 60}) + "\n")
    # No video: a restored agent's rollout is a program of its own (~75 s to compile here).
    rc, err = call(["--resume", str(folder), "--steps", "60", "--videos", "0"], capsys)
    assert rc == 0, err
    assert "resumed" in err and "at step 40" in err
    jsonl, csv_rows = _rows(folder / "seed_0")
    assert [r["step"] for r in jsonl] == [20, 40, 60] and [int(r["step"]) for r in csv_rows] == [20, 40, 60]
    assert jsonl[:2] == before
    assert jsonl[2]["compile_s"] > 0 and jsonl[2]["wall_s"] > jsonl[1]["wall_s"] and jsonl[2]["updates"] > 0
    record = json.loads((folder / "config.json").read_text())
    assert record["config"]["agent"]["num_train_steps"] == 60 and len(record["resumed"]) == 1
    assert json.loads((folder / "seed_0" / "eval.json").read_text())["step"] == 60
    with ckpt.Checkpoints(folder / "seed_0" / "checkpoints", create=False) as c:
        assert c.steps() == [40, 60]
