"""experiments/tools/benchmark.py: the agent, train and robosuite sections at tiny sizes (16 px images,
batches of 4, one timed call), the carried rollout (on a stand-in env; the real rows in the slow
tier), the rounds section on stand-ins, the out-of-memory bookkeeping, the ratios and the flags.

These prove the code paths run and the table holds their rows; no timing is asserted. The
robosuite test needs robosuite's venv (`python experiments/tools/benchmark.py --only robosuite`
creates it once) and is skipped without it.
"""

import functools
import math
import subprocess
import sys

import jax
import jax.numpy as jnp
import pytest

from vtjax.cli import UsageError

from .conftest import ROOT, load_script

benchmark = load_script("benchmark")  # puts experiments/ on the path for its sibling imports
from bench import agent, common, envs, report, robosuite, rounds  # noqa: E402  (experiments/ is on the path now)
from bench import train as train_section  # noqa: E402
TINY = ["--quick", "--no-write", "--use-cache", "--image-size", "16", "--seconds", "0"]


def _rows(rows, prefix):
    return [r for r in rows if r["what"].startswith(prefix)]


def test_agent_section_flax_and_torch():
    rows, text = benchmark.benchmark(["--only", "agent", "--agent-batch", "4", "--agent-configs", "multipath", *TINY])
    (flax,) = _rows(rows, "agent flax multipath")
    assert flax["rate"] > 0 and flax["compile_s"] > 0 and flax["unit"] == "updates/s" and flax["batch"] == 4
    assert flax["host_mb"] > 0
    assert "camera 9 ch + tactile 3 ch + proprio 42" in flax["note"]
    torch_rows = _rows(rows, "agent torch multipath")
    assert len(torch_rows) == 1
    if agent.torch_available()[0]:
        assert all(r["rate"] > 0 for r in torch_rows)
        assert "vtjax / torch" in text
    else:
        assert all(r["status"] == "skipped" and "torch not installed" in r["note"] for r in torch_rows)
    assert "| agent |" in text  # the per-section memory table
    # The FLOP rate beside the cores' own: a dense-matmul row, and the update's FLOPs at least the
    # camera encoder's four VALID 3x3 convolutions (32 channels; stride 2, then 1) forward on obs
    # and next obs, counted by hand.
    (matmul,) = _rows(rows, "agent matmul float32")
    assert matmul["rate"] > 0 and matmul["unit"] == "GFLOP/s"
    sides = [(16 - 3) // 2 + 1]
    sides += [sides[-1] - 2, sides[-1] - 4, sides[-1] - 6]
    camera_forward = 2 * 4 * 9 * (sides[0] ** 2 * 32 * 9 + sum(h * h * 32 * 32 for h in sides[1:]))
    assert flax["flops"] >= 2 * camera_forward
    assert "GFLOP per update" in flax["note"] and "of this machine's dense float32 matmul rate" in text


@pytest.mark.slow  # five update programs to compile
def test_the_update_parts_add_up_to_the_update():
    # XLA's FLOP count of the four parts, each on the inputs it sees in the update, is the whole
    # update's (what the update adds: the split of its key and a few means).
    rows, text = benchmark.benchmark(["--only", "agent", "--agent-batch", "4", "--agent-configs", "camera-only",
                                      "--agent-parts", *TINY])
    (whole,) = _rows(rows, "agent flax camera-only")
    parts = _rows(rows, "agent part")
    assert [r["part"] for r in parts] == list(agent.UPDATE_PARTS) and all(r["rate"] > 0 for r in parts)
    assert sum(r["flops"] for r in parts) == pytest.approx(whole["flops"], rel=0.02)
    assert "its parts alone: augment" in text
    with pytest.raises(ValueError, match="valid: augment, critic, actor, target"):
        agent.update_part(None, None, None, None, "encoder")


def test_agent_section_without_torch(monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # `import torch` raises ImportError
    ok, message = agent.torch_available()
    assert not ok and "pip install" in message
    rows, text = benchmark.benchmark(["--only", "agent", "--agent-batch", "4", "--agent-configs", "singlepath", *TINY])
    (flax,) = _rows(rows, "agent flax singlepath")
    assert flax["rate"] > 0 and "1 encoder on 12 ch + proprio 42" in flax["note"]
    (torch_row,) = _rows(rows, "agent torch")
    assert torch_row["rate"] is None and torch_row["status"] == "skipped"
    assert "| skipped |" in text and "vtjax / torch" not in text


def test_torch_update_shapes():
    torch = pytest.importorskip("torch")
    import torch_drqv2  # experiments/ is on the path (load_script)

    agent = torch_drqv2.DrQV2({"camera": 9, "tactile": 3}, 84, 42, 6)
    assert agent.encoder.repr_dim == 2 * 39_200 + 42  # DrQ-v2's 32 x 35 x 35 per encoder
    single = torch_drqv2.DrQV2({"singlepath": 12}, 16, 0, 6, singlepath=True)
    batch = torch_drqv2.random_batch(3, {"camera": 9, "tactile": 3}, 16, 0, 6)
    before = [p.clone() for p in single.critic_target.parameters()]
    metrics = single.update(batch)
    assert all(math.isfinite(v) for v in metrics.values())
    after = list(single.critic_target.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(before, after))  # the target moved by tau
    shifted = torch_drqv2.random_shift(torch.arange(2 * 16 * 16, dtype=torch.float32).reshape(2, 1, 16, 16))
    assert shifted.shape == (2, 1, 16, 16)


@pytest.mark.slow  # compiles a training chunk of its own: ~100 s on 2 cores from a cold cache
def test_train_section_and_replay_bytes():
    rows, text = benchmark.benchmark(["--only", "train", "--train-envs", "2", "--train-batch", "4", "--train-chunk", "2",
                                  "--train-capacity", "256", *TINY])
    (train,) = _rows(rows, "train ")
    assert train["batch"] == 2 and train["rate"] > 0 and train["compile_s"] > 0 and train["unit"] == "env steps/s"
    assert "updates/s" in train["note"]
    palm, pads = _rows(rows, "replay")
    # 16 px: camera 768 + tactile 256 (palm) / 512 (2 pads) + proprio + contact + action + reward + first.
    assert palm["rate"] == 768 + 256 + 14 * 4 + 1 + 6 * 4 + 4 + 1
    assert pads["rate"] == 768 + 512 + 18 * 4 + 1 + 7 * 4 + 4 + 1
    assert "Train config: task tactile_reach" in text


@pytest.mark.slow  # compiles both updates and a distillation chunk: ~3 min on 2 cores from a cold cache
def test_distill_section_times_both_updates_and_the_loop():
    rows, text = benchmark.benchmark(["--only", "distill", "--distill-batch", "4", "--train-envs", "2",
                                      "--train-chunk", "2", *TINY])
    (bc,), (rl,), (loop,) = _rows(rows, "distill bc"), _rows(rows, "distill rl"), _rows(rows, "distill loop")
    assert bc["rate"] > 0 and rl["rate"] > 0 and "ms/update" in bc["note"] and bc["unit"] == "updates/s"
    assert loop["rate"] > 0 and loop["unit"] == "env steps/s" and "teacher seed" in loop["note"]
    assert "student update's speed / RL update's, batch 4" in text


@pytest.mark.slow  # compiles TactileLift's physics and full env under two policies: ~6 min on 2 cores
def test_physics_render_env_rows_are_carried_under_both_policies():
    rows, text = benchmark.benchmark(["--only", "physics,render,env", "--tasks", "tactile_lift", "--batch", "2", *TINY])
    env = {r["policy"]: r for r in _rows(rows, "env ")}
    assert set(env) == {"random", "scripted"} and all(r["rate"] > 0 and r["batch"] == 2 for r in env.values())
    share = lambda r: float(r["note"].split("pad contact in ")[1].split("%")[0])  # noqa: E731
    # The scripted grasp presses both finger pads for most of the timed steps after the warm-up.
    assert "carried" in env["scripted"]["note"] and share(env["scripted"]) > 20
    assert {r["what"] for r in _rows(rows, "physics ")} == {"physics tactile_lift, random",
                                                           "physics tactile_lift, scripted"}
    assert len(_rows(rows, "camera ")) == len(_rows(rows, "tactile ")) == 2
    assert "tactile_lift, batch 2: scripted / random actions" in text


def test_replay_bytes_per_transition_at_84_px():
    full = train_section.replay_bytes("tactile_reach", 84)
    assert full["rate"] == 28_310 and "target <= 30,000 B: met" in full["note"]
    assert train_section.replay_bytes("tactile_lift", 84)["rate"] == 35_386


def test_robosuite_section():
    if not robosuite._venv_ready(robosuite._venv_python(robosuite.ROBOSUITE_VENV)):
        pytest.skip(f"no robosuite venv in {robosuite.ROBOSUITE_VENV} (python experiments/tools/benchmark.py --only robosuite)")
    rows, text = benchmark.benchmark(["--only", "robosuite", "--robosuite-envs", "Lift", *TINY[:-1], "0.2"])
    assert [r["what"] for r in rows] == ["robosuite Lift default", "robosuite Lift tuned", "robosuite Lift none"]
    assert all(r["rate"] > 0 and r["host_mb"] > 0 for r in rows)
    assert "mujoco 3.3.7" in rows[0]["note"] and "MUJOCO_GL=" in rows[0]["note"]


def test_out_of_memory_is_recorded_and_larger_batches_skipped():
    runner = common.Runner()

    def fake(batch):
        if batch >= 8:
            raise common.PredictedOOM("out of memory (predicted): needs 9.0 GiB, 1.0 GiB free")
        return {"rate": 10.0 * batch, "unit": "control steps/s", "compile_s": 0.1}

    for b in (4, 8, 16):
        runner.run("env", "fake", b, fake, b)
    ok, oom, skipped = runner.rows
    assert ok["rate"] == 40.0 and oom["status"] == "OOM" and "needs 9.0 GiB" in oom["note"]
    assert skipped["status"] == "OOM" and "skipped: batch 8" in skipped["note"]
    text = common.table(runner.rows)
    assert text.count("| OOM |") == 2
    with pytest.raises(ValueError):  # anything but out-of-memory propagates
        runner.run("env", "broken", 1, lambda: (_ for _ in ()).throw(ValueError("bug")))
    assert common.is_oom(RuntimeError("RESOURCE_EXHAUSTED: Out of memory allocating 1 bytes"))


def test_compile_predicts_out_of_memory(monkeypatch):
    monkeypatch.setattr(common, "free_memory_bytes", lambda: 1024)
    with pytest.raises(common.PredictedOOM):
        common._compile(jax.jit(lambda x: jnp.outer(x, x)), jnp.ones(1024))
    monkeypatch.setattr(common, "free_memory_bytes", lambda: None)
    compiled, seconds = common._compile(jax.jit(lambda x: x + 1), jnp.ones(4))
    assert seconds >= 0 and float(compiled(jnp.ones(4))[0]) == 2.0


def test_ratios_and_memory_table():
    def row(section, what, batch, rate, task=None, policy=None):
        out = {"section": section, "what": what, "batch": batch, "rate": rate, "host_mb": 100.0 + rate,
               "device_mb": None}
        return dict(out, task=task, policy=policy) if task else out

    env = "env camera+tactile+proprio 84px"
    rows = [row("env", f"{env} tactile_lift, random", 16, 300.0, "tactile_lift", "random"),
            row("env", f"{env} tactile_lift, random", 128, 600.0, "tactile_lift", "random"),
            row("env", f"{env} tactile_lift, scripted", 128, 480.0, "tactile_lift", "scripted"),
            row("env", f"{env} door, random", 128, 450.0, "door", "random"),
            row("robosuite", "robosuite Lift default", 1, 12.0),
            row("robosuite", "robosuite Lift tuned", 1, 15.0),
            row("robosuite", "robosuite Door default", 1, 10.0),
            row("agent", "agent flax multipath 84px", 256, 1.0),
            row("agent", "agent torch multipath 84px", 256, 0.5)]
    text = "\n".join(report.ratios(rows))
    assert ("vtjax env tactile_lift (random actions, carried, batch 128) / robosuite Lift with camera: 50.0x"
            in text)
    assert "vtjax env tactile_lift (scripted actions, carried, batch 128) / robosuite Lift with camera: 40.0x" in text
    assert "vtjax env door (random actions, carried, batch 128) / robosuite Door with camera: 45.0x" in text
    assert "robosuite Lift with tuned camera: 40.0x" in text
    assert "vtjax env tactile_lift, batch 128: scripted / random actions 0.80x (480 vs 600" in text
    assert "door, batch 128: scripted" not in text  # no scripted door row to pair
    assert "multipath 84px DrQ-v2 update, batch 256: vtjax / torch 2.00x" in text
    student = report.ratios([row("distill", "distill bc multipath 84px", 64, 4.0),
                             row("distill", "distill rl multipath 84px", 64, 2.0)])
    assert student == ["multipath 84px student update's speed / RL update's, batch 64: 2.00x (250 vs 500 ms per update)"]
    memory = report.memory_table(rows)
    assert "| env | 700 | - |" in memory and "| robosuite | 115 | - |" in memory


class _Counter:
    """A stand-in env for the carried rollout: its state counts steps; contact on odd steps."""

    action_size = 2

    def step(self, s, a):
        n = s.info["n"] + 1
        return s.replace(reward=s.reward + a[:, 0] * 0, info={"n": n, "contact": n % 2 == 1})


def test_rollout_carries_state_and_counts_contact_of_timed_calls_only():
    from vtjax.envs.base import State

    env = _Counter()
    batch = 3
    s0 = State(data=jnp.zeros(batch), obs={}, reward=jnp.zeros(batch), done=jnp.zeros(batch, bool), metrics={},
               info={"n": jnp.zeros(batch, jnp.int32), "contact": jnp.zeros(batch, bool)})
    act = envs.policy_actions(env, "random")
    assert act(s0, jax.random.key(0)).shape == (batch, 2)
    run = envs.rollout(env.step, act)
    carry = {"states": s0, "key": jax.random.key(1), "contacts": jnp.zeros(())}
    carry, kept = run(carry)
    assert kept is None and int(carry["states"].info["n"][0]) == envs.STEPS_PER_CALL
    assert float(carry["contacts"]) == batch * envs.STEPS_PER_CALL / 2  # steps 1, 3, ... of 10
    _, kept = envs.rollout(env.step, act, keep=True)(carry)
    assert kept.info["n"][:, 0].tolist() == list(range(11, 11 + envs.STEPS_PER_CALL))
    compile_s, per_call, calls, out = envs.timed_rollout(lambda c: run(c)[0], carry, seconds=0)
    assert calls == 1 and per_call > 0 and compile_s > 0
    # Warm-up calls, then one timed: each call starts where the last ended; contacts: the timed one only.
    assert int(out["states"].info["n"][0]) == (2 + envs.WARMUP_CALLS) * envs.STEPS_PER_CALL
    assert float(out["contacts"]) == batch * envs.STEPS_PER_CALL / 2
    # A later window goes on from there (the rounds section's windows), counting its own contacts.
    compiled, _, warm = envs.prepare(lambda c: run(c)[0], carry)
    _, n1, after = envs.window(compiled, warm, seconds=0)
    _, n2, later = envs.window(compiled, after, seconds=0)
    assert int(later["states"].info["n"][0]) == int(warm["states"].info["n"][0]) + (n1 + n2) * envs.STEPS_PER_CALL
    assert float(later["contacts"]) == n2 * batch * envs.STEPS_PER_CALL / 2
    with pytest.raises(ValueError, match="valid: random, scripted"):
        envs.policy_actions(env, "greedy")


def test_flags():
    args = benchmark.parse_args(["--robosuite", "--only", "env"])
    assert args.sections == ["env", "robosuite"]
    args = benchmark.parse_args([])
    assert args.sections == list(benchmark.DEFAULT_SECTIONS) and args.agent_batches == [256]
    assert args.batches == [1, 16, 128] and args.seconds == 3.0
    assert args.rounds == 5 and benchmark.parse_args(["--only", "rounds", "--rounds", "2"]).sections == ["rounds"]
    quick = benchmark.parse_args(["--quick", "--batch", "8"])
    assert quick.batches == [8] and quick.seconds == 0.5 and quick.tasks == ["tactile_reach"]
    assert args.policies == ["random", "scripted"]
    assert benchmark.parse_args(["--policies", "scripted"]).policies == ["scripted"]
    for bad in (["--only", "nope"], ["--batch", "0"], ["--image-size", "8"], ["--agent-configs", "x"],
                ["--policies", "greedy"], ["--policies", ","], ["--rounds", "0"],
                ["--robosuite-envs", "Stack"]):
        with pytest.raises(UsageError):
            benchmark.parse_args(bad)
    assert common.host_peak_mb() > 0 and isinstance(common.reset_host_peak(), bool)


def test_bad_flags_exit_2_with_one_line_and_nothing_written(capsys):
    before = (ROOT / "BENCHMARKS.md").read_text()
    assert benchmark.main(["--only", "physics", "--tasks", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == "benchmark.py: error: unknown task 'nope'; valid tasks: tactile_reach, door, tactile_lift"
    assert (ROOT / "BENCHMARKS.md").read_text() == before


def test_every_section_has_its_module_in_the_registry():
    import bench

    assert list(bench.SECTIONS) == ["physics", "render", "env", "agent", "train", "distill", "robosuite", "rounds"]
    assert set(bench.DEFAULT_SECTIONS) == set(bench.SECTIONS) - {"distill", "robosuite", "rounds"}
    assert bench.SECTIONS["env"] is envs.run_env and bench.SECTIONS["robosuite"] is robosuite.run


def test_robosuite_script_starts_without_vtjax(tmp_path):
    # It runs in robosuite's venv: its imports, the shared hostmem included, need no vtjax or jax.
    code = ("import sys; sys.modules['vtjax'] = sys.modules['jax'] = None; "
            "sys.argv = ['robosuite_bench.py', '--help']; "
            f"sys.path.insert(0, {str(ROOT / 'experiments' / 'tools')!r}); import runpy; "
            f"runpy.run_path({str(ROOT / 'experiments' / 'tools' / 'robosuite_bench.py')!r}, run_name='__main__')")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert done.returncode == 0 and "--camera" in done.stdout, done.stderr


def test_failed_baseline_is_a_row(capsys):
    def broken(*args):
        raise RuntimeError("robosuite Lift (default) failed: MUJOCO_GL=egl: no display")

    row = common.Runner().run("robosuite", "robosuite Lift default", 1, robosuite._tolerant(broken), "py")
    assert row["rate"] is None and row["status"] == "failed" and "no display" in row["note"]
    assert "| failed |" in common.table([row])
    assert "baseline failed" in capsys.readouterr().err


def test_rounds_time_each_window_once_per_round_and_take_ratios_per_round(monkeypatch):
    """The rounds section on stand-ins: robosuite Lift, then each task's env, then robosuite Door,
    once per round; each ratio divides rates of the same round."""
    calls = []
    speed = iter([2.0, 1.0, 2.0])  # the machine's speed after each round: both sides of a ratio move

    def fake_robosuite(py, env_name, variant, size, seconds):
        calls.append(env_name)
        return {"rate": {"Lift": 10.0, "Door": 20.0}[env_name] * current["speed"], "note": f"{env_name} camera"}

    def fake_env(task, policy, batch, size, seconds):
        def timed():
            calls.append(f"{task} {policy}")
            return {"tactile_lift": 300.0, "door": 500.0}[task] * current["speed"] * (0.5 if policy == "scripted" else 1)
        return timed

    current = {"speed": 1.0}

    def log(message):
        current["speed"] = next(speed)

    monkeypatch.setattr(rounds, "ensure_robosuite_venv", lambda venv: "py")
    monkeypatch.setattr(rounds, "bench_robosuite", fake_robosuite)
    monkeypatch.setattr(rounds, "_env_window", fake_env)
    monkeypatch.setattr(rounds, "alternate", functools.partial(rounds.alternate, log=log))
    rows, text = benchmark.benchmark(["--only", "rounds", "--tasks", "tactile_lift,door", "--policies", "random,scripted",
                                      "--batch", "4,8", "--rounds", "3", *TINY])
    per_round = ["Lift", "tactile_lift random", "tactile_lift scripted", "door random", "door scripted", "Door"]
    assert calls == per_round * 3
    by = {r["what"].removeprefix("rounds: "): r for r in rows}
    lift = by["env camera+tactile+proprio 16px tactile_lift, random"]
    assert lift["rates"] == [300.0, 600.0, 300.0] and lift["rate"] == 300.0 and lift["batch"] == 8
    assert lift["ratios"] == {"Lift": [30.0, 30.0, 30.0]}  # the drift cancels round by round
    door = by["env camera+tactile+proprio 16px door, scripted"]
    assert door["ratios"] == {"Lift": [25.0] * 3, "Door": [12.5] * 3}
    assert by["robosuite Door default"]["rates"] == [20.0, 40.0, 20.0] and "ratios" not in by["robosuite Door default"]
    assert "median of 3 rounds (300.0-600.0)" in lift["note"] and "/ robosuite Lift: 30.0x (30.0-30.0x)" in lift["note"]
    assert ("rounds: vtjax env door (scripted actions, carried, batch 8) / robosuite Door with camera, timed in "
            "turn: median 12.5x (12.5-12.5x over 3 rounds)") in text
    assert "| rounds: robosuite Lift default | 1 | 10 | control steps/s |  |  |  | Lift camera; median of 3" in text


def test_rounds_without_robosuite_is_one_failed_row(monkeypatch, capsys):
    def no_venv(venv):
        raise RuntimeError("no network")

    monkeypatch.setattr(rounds, "ensure_robosuite_venv", no_venv)
    rows, _ = benchmark.benchmark(["--only", "rounds", *TINY])
    (row,) = rows
    assert row["status"] == "failed" and "no network" in row["note"]
    with pytest.raises(ValueError, match="rounds differ: 2 against 3"):
        rounds.round_ratios([1.0, 2.0], [1.0, 2.0, 3.0])


def test_a_run_writes_its_own_report_and_leaves_benchmarks_md_alone(tmp_path, monkeypatch, capsys):
    import datetime

    before = (ROOT / "BENCHMARKS.md").read_text()
    text = "## Benchmark run: physics (cpu, 2026-12-22)\n\n| what | rate |"
    monkeypatch.setattr(benchmark, "benchmark", lambda argv: ([], text))
    out = tmp_path / "runs" / "r.md"
    assert benchmark.main(["--only", "physics", "--report", str(out)]) == 0
    assert out.read_text() == "# Benchmark run: physics (cpu, 2026-12-22)\n\n| what | rate |\n"
    assert f"written to {out}" in capsys.readouterr().out
    assert (ROOT / "BENCHMARKS.md").read_text() == before
    day = datetime.date(2026, 12, 22)
    first = benchmark.report_path(tmp_path, ["env", "rounds"], day)
    assert first == tmp_path / "2026-12-22-env-rounds.md"
    first.write_text("x")
    assert benchmark.report_path(tmp_path, ["env", "rounds"], day) == tmp_path / "2026-12-22-env-rounds-2.md"
