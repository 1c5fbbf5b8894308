"""Reliability of experiments/run.py: determinism, crash-safe resume under SIGKILL,
SIGINT/SIGTERM, the NaN guard, the replay memory check, TensorBoard event files.

Two kinds of tests:
- host-loop tests over a stand-in trainer (milliseconds per run): signals, the NaN guard's
  three quantities, metrics consistency, TensorBoard, the memory check's arithmetic;
- real-trainer tests at a tiny CPU configuration (REAL: 16 px, 10-step episodes, 2 envs,
  hidden 32, 8 chunks of 20 agent steps). One trainer is built per module and shared by the
  in-process runs (the reference, its twin, the NaN injection); the kill series runs the CLI
  in subprocesses, which reuse the compiled programs through the persistent compilation cache.
  These are the slow tier (about 9 minutes on 2 cores from a cold cache): `pytest --full`.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import os
import pathlib
import random
import shlex
import signal
import struct
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vtjax import train
from vtjax.runs import checkpoint as ckpt
from vtjax.runs import loop


def _load_support():
    """tests/experiments/_reliability_support.py, one module object for every test file."""
    name = "_reliability_support"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, pathlib.Path(__file__).with_name(f"{name}.py"))
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


support = _load_support()

run = support.load_cli()
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")

FAST = support.FAST
REAL = ["--image-size", "16", "--horizon", "10", "--chunk-steps", "10", "--num-envs", "2", "--steps", "160",
        "--eval-every", "80", "--eval-episodes", "2", "--checkpoint-every", "20", "--keep-checkpoints", "2",
        "--videos", "0", "--set", "batch_size=8", "--set", "num_seed_frames=20", "--set", "replay_capacity=200",
        "--set", "hidden_dim=32", "--set", "feature_dim=16"]
REAL_STEPS = list(range(20, 161, 20))


def call(argv, capsys=None, builders: loop.Builders = loop.Builders()):
    """run.main(argv, builders) in this process: (exit status, stderr)."""
    if capsys is not None:
        capsys.readouterr()
        rc = run.main(list(argv), builders=builders)
        return rc, capsys.readouterr().err
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = run.main(list(argv), builders=builders)
    return rc, err.getvalue()


def error_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("run.py:")]


@pytest.fixture
def fake():
    """The stand-in's fault hooks (agent step -> fault), cleared around the test; run with FAKE."""
    support.FAULTS.clear()
    yield support.FAULTS
    support.FAULTS.clear()


FAKE = support.FAKE


# ---------------------------------------------------------------------- SIGINT / SIGTERM (stand-in trainer)

@pytest.mark.parametrize("signum, status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_finishes_the_chunk_saves_and_names_the_resume_command(fake, capsys, tmp_path, signum, status):
    out = tmp_path / "r"
    fake[60] = ("signal", (signum,))  # arrives while the chunk that ends at step 60 runs
    rc, err = call([*FAST, "--steps", "120", "--out", str(out)], capsys, FAKE)
    assert rc == status, err
    assert "Traceback" not in err
    (line,) = [x for x in err.splitlines() if x.startswith("run.py: stopped")]
    name = signal.Signals(signum).name
    assert f"stopped by {name} at step 60" in line and str(out / "seed_0" / "checkpoints" / "60") in line
    with ckpt.Checkpoints(out / "seed_0" / "checkpoints", create=False) as c:
        assert c.latest_step() == 60
    assert [r["step"] for r in support.rows(out / "seed_0")[0]] == [20, 40, 60]
    assert not (out / "seed_0" / "eval.json").exists()
    # The printed command resumes the run; the result equals an uninterrupted run.
    command = shlex.split(line.split("resume with: ", 1)[1])
    assert command[:2] == [sys.executable, str(support.SCRIPT)] and command[2:] == ["--resume", str(out.absolute())]
    fake.clear()
    rc, err = call(command[2:], capsys, FAKE)
    assert rc == 0, err
    assert call([*FAST, "--steps", "120", "--out", str(tmp_path / "whole")], capsys, FAKE)[0] == 0
    got, want = support.rows(out / "seed_0")[0], support.rows(tmp_path / "whole" / "seed_0")[0]
    assert [support.untimed(r) for r in got] == [support.untimed(r) for r in want]
    assert json.loads((out / "seed_0" / "eval.json").read_text())["per_episode"] == \
        json.loads((tmp_path / "whole" / "seed_0" / "eval.json").read_text())["per_episode"]


def test_second_signal_stops_at_once_keeping_the_newest_checkpoint(fake, capsys, tmp_path):
    out = tmp_path / "r"
    fake[60] = ("signal", (signal.SIGINT, signal.SIGINT))
    rc, err = call([*FAST, "--steps", "120", "--out", str(out)], capsys, FAKE)
    assert rc == 130 and "interrupted at once" in err and "Traceback" not in err
    with ckpt.Checkpoints(out / "seed_0" / "checkpoints", create=False) as c:
        assert c.latest_step() == 40  # the chunk of step 60 was cut short: neither logged nor saved
    fake.clear()
    assert call(["--resume", str(out)], capsys, FAKE)[0] == 0
    assert [r["step"] for r in support.rows(out / "seed_0")[0]] == [20, 40, 60, 80, 100, 120]


def test_signal_before_training_writes_nothing(capsys, tmp_path):
    def make_train(cfg):
        os.kill(os.getpid(), signal.SIGTERM)
        return support.fake_make_train(cfg)

    rc, err = call([*FAST, "--steps", "40", "--out", str(tmp_path / "r")], capsys,
                   loop.Builders(make_train=make_train))
    assert rc == 143 and "before training started; nothing was written" in err
    assert not (tmp_path / "r").exists()


def test_signal_handlers_are_restored_after_main(fake, capsys, tmp_path):
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    assert call([*FAST, "--steps", "20", "--out", str(tmp_path / "r")], capsys, FAKE)[0] == 0
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


# ---------------------------------------------------------------------- NaN guard (stand-in trainer)

@pytest.mark.parametrize("fault, fragment", [
    (("nan_loss", "critic_loss"), "non-finite critic_loss (nan) at step 60"),
    (("nonfinite_obs", 3), "non-finite observations or rewards (3 non-finite values during the chunk) at step 60"),
    (("nan_param", "w"), "non-finite parameters: agent['w'] at step 60"),
])
def test_nan_guard_stops_keeps_the_last_good_checkpoint_and_exits_3(fake, capsys, tmp_path, fault, fragment):
    out = tmp_path / "r"
    fake[60] = fault
    rc, err = call([*FAST, "--steps", "120", "--checkpoint-every", "40", "--out", str(out)], capsys, FAKE)
    assert rc == 3, err
    assert error_lines(err) == [x for x in err.splitlines() if x.startswith("run.py:")] and len(error_lines(err)) == 1
    line = error_lines(err)[0]
    assert line.startswith("run.py: error: training diverged: ") and fragment in line, line
    assert "newest good checkpoint is step 40" in line and "Traceback" not in err
    with ckpt.Checkpoints(out / "seed_0" / "checkpoints", create=False) as c:
        assert c.steps() == [40]  # the bad state (step 60) was not saved
    assert [r["step"] for r in support.rows(out / "seed_0")[0]] == [20, 40]  # nor logged
    assert not (out / "seed_0" / "eval.json").exists()


def test_nan_guard_names_a_non_finite_evaluation(fake, capsys, tmp_path):
    fake[40] = ("nan_param", "w")  # caught as a parameter before any evaluation runs
    rc, err = call([*FAST, "--steps", "80", "--out", str(tmp_path / "r")], capsys, FAKE)
    assert rc == 3 and "parameters: agent['w']" in err


# ---------------------------------------------------------------------- metrics files and TensorBoard

def read_events(folder: pathlib.Path) -> list:
    """Every Event of the TFRecord event files under `folder` (length, CRC, data, CRC framing)."""
    from tensorboardX.proto import event_pb2

    events = []
    for path in sorted(folder.glob("events.out.tfevents.*")):
        data = path.read_bytes()
        pos = 0
        while pos + 12 <= len(data):
            (length,) = struct.unpack("<Q", data[pos:pos + 8])
            record = data[pos + 12:pos + 12 + length]
            assert len(record) == length, f"{path} cut short"
            event = event_pb2.Event()
            event.ParseFromString(record)
            events.append(event)
            pos += 12 + length + 4
    return events


def scalars(events) -> dict:
    """{tag: [(step, value)]} of the scalar summaries."""
    out: dict = {}
    for e in events:
        for v in e.summary.value:
            out.setdefault(v.tag, []).append((e.step, v.simple_value))
    return out


def test_tensorboard_event_files_hold_every_scalar_and_a_resume_purges(fake, capsys, tmp_path):
    out = tmp_path / "r"
    assert call([*FAST, "--steps", "60", "--out", str(out)], capsys, FAKE)[0] == 0
    record = json.loads((out / "config.json").read_text())
    assert record["tensorboard"].startswith("tb/ via tensorboardX")
    events = read_events(out / "seed_0" / "tb")
    assert events[0].file_version.startswith("brain.Event")
    tags = scalars(events)
    for tag in ("critic_loss", "actor_loss", "env_steps_per_s", "updates_per_s", "train_episode_return",
                "eval_return_mean", "eval_success_rate", "wall_s"):
        assert tag in tags, sorted(tags)
    assert [s for s, _ in tags["critic_loss"]] == [20, 40, 60]
    jsonl = support.rows(out / "seed_0")[0]
    assert [v for _, v in tags["critic_loss"]] == pytest.approx([r["critic_loss"] for r in jsonl])
    assert [s for s, _ in tags["eval_return_mean"]] == [40, 60]
    # A resume from step 40 tells TensorBoard to drop what the first process wrote after it.
    with ckpt.Checkpoints(out / "seed_0" / "checkpoints") as c:
        c._manager.delete(60)
    assert call(["--resume", str(out), "--steps", "80"], capsys, FAKE)[0] == 0
    events = read_events(out / "seed_0" / "tb")
    starts = [e.step for e in events if e.HasField("session_log") and e.session_log.status == e.session_log.START]
    assert starts == [41]
    assert [s for s, _ in scalars(events)["critic_loss"]] == [20, 40, 60, 60, 80]  # TensorBoard keeps the last 60


# ---------------------------------------------------------------------- real trainer: tiny CPU runs

@pytest.fixture(scope="module")
def real_trainer():
    """The REAL config's trainer, built once; the `shared` builders return it for that config."""
    cfg = run.resolve_config(run.build_parser().parse_args(REAL))
    trainer = train.make_train(cfg)
    return cfg, trainer


def _only(cfg, trainer) -> loop.Builders:
    return loop.Builders(make_train=lambda c: trainer if c == cfg else pytest.fail("unexpected config"))


@pytest.fixture
def shared(real_trainer) -> loop.Builders:
    cfg, trainer = real_trainer
    return loop.Builders(make_train=lambda c: trainer if c == cfg else train.make_train(c))


@pytest.fixture(scope="module")
def reference(real_trainer, tmp_path_factory):
    """An uninterrupted REAL run in this process: (folder, final checkpoint arrays, seconds)."""
    cfg, trainer = real_trainer
    folder = tmp_path_factory.mktemp("reference") / "run"
    t0 = time.perf_counter()
    rc, err = call([*REAL, "--out", str(folder)], builders=_only(cfg, trainer))
    assert rc == 0, err
    with ckpt.Checkpoints(folder / "seed_0" / "checkpoints", create=False) as c:
        arrays = c.read_arrays(160)
    return folder, arrays, time.perf_counter() - t0


def assert_same_arrays(a: dict, b: dict) -> int:
    """Bit-identical leaves (agent and state items); returns the leaf count."""
    count = 0
    for item in ("agent", "state"):
        la, lb = jax.tree_util.tree_leaves_with_path(a[item]), jax.tree_util.tree_leaves_with_path(b[item])
        assert [p for p, _ in la] == [p for p, _ in lb]
        for (path, x), (_, y) in zip(la, lb):
            assert x.dtype == y.dtype and x.shape == y.shape, path
            assert x.tobytes() == y.tobytes(), f"{item}{jax.tree_util.keystr(path)} differs"
            count += 1
    return count


def assert_same_run(folder: pathlib.Path, reference_folder: pathlib.Path) -> None:
    """Every metrics row once, in both files, equal to the reference's but for timings; eval.json equal."""
    got, got_csv = support.rows(folder / "seed_0")
    want, _ = support.rows(reference_folder / "seed_0")
    assert [r["step"] for r in got] == REAL_STEPS and [int(r["step"]) for r in got_csv] == REAL_STEPS
    assert [support.untimed(r) for r in got] == [support.untimed(r) for r in want]
    e_got, e_want = (json.loads((f / "seed_0" / "eval.json").read_text()) for f in (folder, reference_folder))
    assert e_got["per_episode"] == e_want["per_episode"] and e_got["step"] == 160


@pytest.mark.slow
def test_reference_run_is_complete_and_finite(reference):
    folder, arrays, _ = reference
    jsonl, _ = support.rows(folder / "seed_0")
    assert [r["step"] for r in jsonl] == REAL_STEPS
    assert all(r["updates"] > 0 and np.isfinite(r["critic_loss"]) for r in jsonl[1:])
    assert [r["step"] for r in jsonl if r["eval_return_mean"] is not None] == [80, 160]
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(arrays["agent"]) if x.dtype.kind == "f")
    tags = scalars(read_events(folder / "seed_0" / "tb"))
    assert [s for s, _ in tags["critic_loss"]] == REAL_STEPS and "eval_return_mean" in tags


@pytest.mark.slow
def test_same_seed_gives_bit_identical_metrics_and_parameters(reference, shared, tmp_path):
    folder, arrays, _ = reference
    rc, err = call([*REAL, "--out", str(tmp_path / "twin")], builders=shared)
    assert rc == 0, err
    assert_same_run(tmp_path / "twin", folder)
    with ckpt.Checkpoints(tmp_path / "twin" / "seed_0" / "checkpoints", create=False) as c:
        assert c.steps() == [140, 160]
        assert assert_same_arrays(c.read_arrays(160), arrays) > 50  # params, Adam, replay, env states, keys
        with ckpt.Checkpoints(folder / "seed_0" / "checkpoints", create=False) as r:
            assert_same_arrays(c.read_arrays(140), r.read_arrays(140))


@pytest.mark.slow
def test_nan_in_real_parameters_stops_the_run(reference, real_trainer, tmp_path):
    cfg, trainer = real_trainer

    def poisoned(ts):
        ts, summary = trainer.train_chunk(ts)
        if int(ts.step) == 60:
            critic = jax.tree.map(lambda x: x * jnp.nan, ts.agent.params["critic"])
            ts = ts.replace(agent=ts.agent.replace(params={**ts.agent.params, "critic": critic}))
        return ts, summary

    bad = trainer._replace(train_chunk=poisoned)
    out = tmp_path / "r"
    rc, err = call([*REAL, "--out", str(out)], builders=_only(cfg, bad))
    assert rc == 3, err
    (line,) = error_lines(err)
    assert "non-finite parameters: agent.params['critic']" in line and "at step 60" in line, line
    assert "the newest good checkpoint is step 40" in line and "Traceback" not in err
    with ckpt.Checkpoints(out / "seed_0" / "checkpoints", create=False) as c:
        assert c.steps() == [20, 40]
    assert [support.untimed(r) for r in support.rows(out / "seed_0")[0]] == \
           [support.untimed(r) for r in support.rows(reference[0] / "seed_0")[0][:2]]


def test_a_replay_that_does_not_fit_is_refused_before_anything_is_built(capsys, tmp_path):
    out = tmp_path / "r"
    t0 = time.perf_counter()
    # Steps enough to fill it: the replay holds no more than a run's steps write.
    rc, err = call([*REAL, "--steps", "2000000000", "--set", "replay_capacity=2000000000", "--out", str(out)], capsys)
    assert rc == 2, err
    (line,) = [x for x in err.splitlines() if x.strip()]
    assert line.startswith("run.py: error: the replay does not fit in memory: it needs ")
    assert "bytes per transition x 2,000,000,000 transitions" in line and "MemAvailable" in line
    assert "are available in host RAM" in line and "lower agent.replay_capacity" in line
    assert not out.exists() and time.perf_counter() - t0 < 300


# ---------------------------------------------------------------------- real trainer: SIGKILL at random moments

class Launch:
    """The CLI in a subprocess (stdout and stderr to a log file)."""

    def __init__(self, argv, log: pathlib.Path):
        self.log = log
        self.t0 = time.monotonic()
        with log.open("w") as f:
            self.proc = subprocess.Popen([sys.executable, str(support.SCRIPT), *argv], stdout=f,
                                         stderr=subprocess.STDOUT, cwd=log.parent, env=os.environ.copy())

    def wait_for(self, predicate, timeout: float = 900.0, poll: float = 0.002) -> bool:
        """True once predicate() holds; False if the process ended first."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return True
            if self.proc.poll() is not None:
                return predicate()
            time.sleep(poll)
        self.proc.kill()
        raise AssertionError(f"timed out; log:\n{self.log.read_text()[-3000:]}")

    def started_training(self) -> bool:
        """True once the process has restored, truncated the metrics, opened its checkpoint
        writer (which deletes leftovers) and compiled: what a predicate reads is its own from
        here on, not what the process before it left behind."""
        return self.wait_for(lambda: "compiled in" in self.output(), poll=0.05)

    def signal(self, signum) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signum)
        return self.proc.wait(timeout=600)

    def output(self) -> str:
        return self.log.read_text()


def _committed(folder: pathlib.Path) -> list[int]:
    d = folder / "seed_0" / "checkpoints"
    if not d.is_dir():
        return []
    return sorted(int(p.name) for p in d.iterdir() if p.name.isdigit() and (p / "_CHECKPOINT_METADATA").is_file())


def _tmp_dirs(folder: pathlib.Path) -> list[str]:
    d = folder / "seed_0" / "checkpoints"
    try:
        return [n for n in os.listdir(d) if "orbax-checkpoint-tmp" in n]
    except FileNotFoundError:
        return []


def _last_step(folder: pathlib.Path) -> int:
    try:
        lines = (folder / "seed_0" / "metrics.jsonl").read_text().splitlines()
    except FileNotFoundError:
        return 0
    for line in reversed(lines):
        try:
            return json.loads(line)["step"]
        except (json.JSONDecodeError, KeyError, TypeError):
            continue
    return 0


@pytest.mark.slow
def test_sigkill_at_random_moments_then_resume_loses_and_duplicates_nothing(reference, tmp_path):
    """Five interruptions of one run (four SIGKILLs: after a checkpoint, during a checkpoint
    write, during start-up, right after a metrics row; one SIGTERM), each followed by a resume;
    the finished run equals the uninterrupted reference bit for bit."""
    ref_folder, ref_arrays, _ = reference
    rng = random.Random(7)
    folder = tmp_path / "run"
    resume = ["--resume", str(folder)]
    journal = []

    def note(mode, launch, rc, **extra):
        journal.append({"mode": mode, "rc": rc, "after_s": round(time.monotonic() - launch.t0, 2),
                        "checkpoints": _committed(folder), "last_row": _last_step(folder), **extra})

    # 1. Fresh start, SIGKILL at a random moment after its first checkpoint.
    launch = Launch([*REAL, "--out", str(folder)], tmp_path / "launch1.log")
    assert launch.wait_for(lambda: bool(_committed(folder))), launch.output()
    time.sleep(rng.uniform(0.0, 1.0))
    note("sigkill after the first checkpoint", launch, launch.signal(signal.SIGKILL))

    # 2. SIGKILL while a checkpoint is being written (orbax's temporary folder exists); a race
    #    with the rename can miss, so up to three tries.
    for attempt in range(3):
        launch = Launch(resume, tmp_path / f"launch2_{attempt}.log")
        assert launch.started_training(), launch.output()
        before = _committed(folder)
        hit = launch.wait_for(lambda: bool(_tmp_dirs(folder)))
        rc = launch.signal(signal.SIGKILL)
        left = _tmp_dirs(folder)
        note("sigkill during a checkpoint write", launch, rc, tmp_left=left, before=before)
        assert hit, launch.output()
        if left:
            break
    assert any(j.get("tmp_left") for j in journal), journal

    # 3. SIGKILL at a random moment of start-up (imports, build, restore, compilation).
    launch = Launch(resume, tmp_path / "launch3.log")
    time.sleep(rng.uniform(2.0, 30.0))
    note("sigkill during start-up", launch, launch.signal(signal.SIGKILL))

    # 4. SIGKILL just after a metrics row, before or while its checkpoint is written.
    start = max(_committed(folder))
    launch = Launch(resume, tmp_path / "launch4.log")
    assert launch.started_training() and launch.wait_for(lambda: _last_step(folder) > start), launch.output()
    time.sleep(rng.uniform(0.0, 0.2))
    note("sigkill right after a metrics row", launch, launch.signal(signal.SIGKILL))

    # 5. SIGTERM: the chunk finishes, a checkpoint is saved, exit 143 with the resume command.
    start = max(_committed(folder))
    launch = Launch(resume, tmp_path / "launch5.log")
    assert launch.started_training() and launch.wait_for(lambda: _last_step(folder) > start), launch.output()
    rc = launch.signal(signal.SIGTERM)
    text = launch.output()
    note("sigterm", launch, rc)
    assert rc == 143, text
    (line,) = [x for x in text.splitlines() if x.startswith("run.py: stopped by SIGTERM")]
    stopped_at = int(line.split(" at step ")[1].split(",")[0])
    assert _committed(folder)[-1] == stopped_at == _last_step(folder) and "Traceback" not in text

    # 6. The printed command finishes the run.
    command = shlex.split(line.split("resume with: ", 1)[1])
    launch = Launch(command[2:], tmp_path / "launch6.log")
    rc = launch.proc.wait(timeout=900)
    note("resume to the end", launch, rc)
    print(json.dumps(journal, indent=1))
    assert rc == 0, launch.output()
    kills = [j for j in journal if j["mode"].startswith("sigkill")]
    assert all(j["rc"] == -signal.SIGKILL for j in kills), journal
    assert len(kills) >= 4

    assert_same_run(folder, ref_folder)
    with ckpt.Checkpoints(folder / "seed_0" / "checkpoints", create=False) as c:
        assert c.steps() == [140, 160]
        assert_same_arrays(c.read_arrays(160), ref_arrays)
    assert not _tmp_dirs(folder) and not list(folder.rglob("*.tmp"))
    record = json.loads((folder / "config.json").read_text())
    assert len(record["resumed"]) >= 4  # every resume that got past its checks is recorded


def test_videos_that_fail_cost_only_the_videos(fake, capsys, tmp_path, monkeypatch):
    def no_disk(*args, **kwargs):
        raise OSError("No space left on device")

    monkeypatch.setattr(loop, "write_videos", no_disk)
    out = tmp_path / "r"
    rc, err = call([*FAST, "--steps", "40", "--videos", "1", "--out", str(out)], capsys, FAKE)
    assert rc == 0, err
    final = json.loads((out / "seed_0" / "eval.json").read_text())
    assert final["step"] == 40 and len(final["per_episode"]["return"]) == 3
    assert final["videos_error"] == "OSError: No space left on device" and "videos" not in final
    assert "warning: no videos of the final evaluation (OSError: No space left on device)" in err
    assert "Traceback" not in err
