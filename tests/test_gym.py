"""The Gymnasium adapters (vtjax.gym) and the PyTorch example on them.

The quick tier's vector env is door, proprio, horizon 128, 4 envs: the same `jax.vmap(env.reset)`
and `env.batch_step` programs as tests/envs (conftest's `compiled` and test_base's batch_step),
so they come from the persistent compilation cache. Gymnasium's own env checker on the single
env and the image-sensor vector env compile programs of their own: slow tier.
"""

import importlib.util
import pathlib

import jax
import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import vtjax  # noqa: E402
import vtjax.gym as vgym  # noqa: E402
from gymnasium.vector import AutoresetMode  # noqa: E402
from gymnasium.vector.utils import batch_space  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
N, H = 4, 128  # tests/envs/conftest.py's HORIZON


@pytest.fixture(scope="module")
def vec():
    return vgym.make_vec("door", num_envs=N, horizon=H)


def test_spaces_and_metadata(vec):
    assert vec.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert vec.single_observation_space == gym.spaces.Dict(
        {"proprio": gym.spaces.Box(-np.inf, np.inf, (14,), np.float32)})
    assert vec.observation_space == batch_space(vec.single_observation_space, N)
    assert vec.single_action_space == gym.spaces.Box(-1, 1, (6,), np.float32)
    assert vec.action_space.shape == (N, 6)


def test_reset_equals_vtjax_and_is_seeded(vec):
    obs, info = vec.reset(seed=5)
    ref = jax.jit(jax.vmap(vec.env.reset))(jax.random.split(jax.random.key(5), N))  # a persistent-cache hit
    np.testing.assert_array_equal(obs["proprio"], np.asarray(ref.obs["proprio"]))
    assert obs in vec.observation_space and obs["proprio"].flags.writeable
    terms = ("reward/reach", "reward/turn")  # Door's reward terms
    assert set(info) == {k for key in (*vgym.INFO_KEYS, *terms) for k in (key, f"_{key}")}
    assert all(info[k].dtype == np.float32 and info[k].shape == (N,) for k in terms)
    again, _ = vec.reset(seed=5)
    np.testing.assert_array_equal(again["proprio"], obs["proprio"])
    fresh, _ = vec.reset()
    assert not np.array_equal(fresh["proprio"], obs["proprio"])
    vec.reset(seed=5)
    np.testing.assert_array_equal(vec.reset()[0]["proprio"], fresh["proprio"])  # unseeded draws follow the seed
    per_env, _ = vec.reset(seed=[1, 2, 3, 4])
    assert not np.array_equal(per_env["proprio"][0], per_env["proprio"][1])


def test_random_rollout_truncates_at_the_horizon_same_step(vec):
    """Random actions through one horizon: truncation (never termination) at step H, the reset
    observation returned in the same step, final_obs / final_info for the finished episode."""
    vec.action_space.seed(0)
    obs, _ = vec.reset(seed=3)
    rewards, last = [], None
    for t in range(1, H + 2):
        last = obs
        obs, reward, terminated, truncated, info = vec.step(vec.action_space.sample())
        assert obs in vec.observation_space and reward.shape == (N,)
        assert not terminated.any()
        # The step's reward is the sum of its terms (Door: reach and turn) short of success.
        terms = info["reward/reach"] + info["reward/turn"]
        np.testing.assert_allclose(np.where(info.get("final_info", info)["success"], 1.0, terms), reward, rtol=1e-6)
        assert truncated.all() == (t == H) and truncated.any() == (t == H)
        if t < H:
            rewards.append(reward)
            np.testing.assert_allclose(info["return"], np.sum(rewards, axis=0), rtol=1e-5)
            assert "final_obs" not in info
        elif t == H:
            rewards.append(reward)
            assert info["_final_obs"].all() and info["_final_info"].all()
            final = np.stack([o["proprio"] for o in info["final_obs"]])
            assert not np.allclose(final, obs["proprio"])  # obs is the next episode's first
            assert np.abs(final[:, :7] - last["proprio"][:, :7]).max() < 0.5  # joint angles one step on
            np.testing.assert_allclose(info["final_info"]["return"], np.sum(rewards, axis=0), rtol=1e-5)
            assert info["final_info"]["contacts"].dtype == np.int32
            for k in ("reward/reach", "reward/turn"):  # the last step's, in both
                np.testing.assert_array_equal(info["final_info"][k], info[k])
                assert info["final_info"][f"_{k}"].all()
            np.testing.assert_array_equal(info["return"], 0)
        else:
            assert "final_obs" not in info and not truncated.any()


def test_gymnasium_episode_statistics_wrapper(vec):
    """Gymnasium's RecordEpisodeStatistics reads the autoreset mode and counts H-step episodes."""
    from gymnasium.wrappers.vector import RecordEpisodeStatistics

    wrapped = RecordEpisodeStatistics(vec)
    wrapped.reset(seed=0)
    total = np.zeros(N)
    for _ in range(H):
        _, reward, _, _, info = wrapped.step(np.zeros((N, 6), np.float32))
        total += reward
    np.testing.assert_array_equal(info["episode"]["l"], H)
    np.testing.assert_allclose(info["episode"]["r"], total, rtol=1e-5)


def test_torch_output_through_dlpack(vec):
    torch = pytest.importorskip("torch")
    tv = vgym.make_vec("door", num_envs=N, horizon=H, output="torch")  # same compiled programs as `vec`
    assert tv._step_fn is vec._step_fn
    obs, _ = tv.reset(seed=5)
    assert isinstance(obs["proprio"], torch.Tensor) and obs["proprio"].dtype == torch.float32
    obs, reward, terminated, truncated, _ = tv.step(torch.zeros(N, 6))
    vec.reset(seed=5)
    ref_obs, ref_reward, *_ = vec.step(np.zeros((N, 6), np.float32))
    np.testing.assert_array_equal(obs["proprio"].numpy(), ref_obs["proprio"])
    np.testing.assert_array_equal(reward.numpy(), ref_reward)
    assert terminated.dtype == torch.bool and truncated.shape == (N,)


def test_bad_input_one_clear_error(vec):
    with pytest.raises(ValueError, match="valid tasks: tactile_reach, door, tactile_lift"):
        vgym.make_vec("drawer")
    with pytest.raises(ValueError, match="valid outputs: numpy, torch"):
        vgym.make_vec("door", output="jax")
    with pytest.raises(ValueError, match="valid: rgb_array"):
        vgym.make_vec("door", render_mode="human")
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        vgym.make_vec("door", num_envs=0)
    with pytest.raises(ValueError, match="valid cameras"):
        vgym.make_vec("door", render_camera="topview")
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must have shape \(4, 6\)"):
        vec.step(np.zeros((4, 7)))
    with pytest.raises(ValueError, match="seed must be None, an int or a list of 4 ints"):
        vec.reset(seed="zero")
    with pytest.raises(ValueError, match="unknown reset options"):
        vec.reset(options={"difficulty": 3})


def test_registered_with_gymnasium(vec):
    envs = gym.make_vec("vtjax/Door-v0", num_envs=N, horizon=H)
    assert isinstance(envs, vgym.VtjaxVectorEnv) and envs._step_fn is vec._step_fn


def test_torch_example_runs(vec):
    pytest.importorskip("torch")
    spec = importlib.util.spec_from_file_location("torch_gym_example", ROOT / "examples" / "torch_gym.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    losses = module.main(["--task", "door", "--sensors", "proprio", "--num-envs", str(N), "--horizon", str(H),
                          "--steps", "10"])
    assert len(losses) == 10 and np.all(np.isfinite(losses))


# ---------------------------------------------------------------------------- slow tier
@pytest.mark.slow
def test_gymnasium_env_checker_on_the_single_env():
    from gymnasium.utils.env_checker import check_env

    h = 8  # a program of its own: a short horizon
    env = vgym.make("door", horizon=h, render_mode="rgb_array", render_size=16)
    check_env(env, skip_render_check=False)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (16, 16, 3) and frame.dtype == np.uint8
    for t in range(1, h + 1):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert isinstance(reward, float) and not terminated and truncated == (t == h)
        assert reward == pytest.approx(1.0 if info["success"] else info["reward/reach"] + info["reward/turn"])
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(env.action_space.sample())


@pytest.mark.slow
def test_image_vector_env_render_and_info():
    vec = vgym.make_vec("tactile_reach", num_envs=2, sensors=("camera", "tactile", "proprio"), image_size=16,
                        horizon=4, render_mode="rgb_array")
    obs, _ = vec.reset(seed=0)
    assert obs["camera"].dtype == np.uint8 and obs["camera"].shape == (2, 16, 16, 3)
    assert obs["tactile"].shape == (2, 16, 16, 1) and obs in vec.observation_space
    frames = vec.render()
    assert len(frames) == 2 and frames[0].shape == (16, 16, 3)
    np.testing.assert_array_equal(frames[0], obs["camera"][0])
    for _ in range(4):
        obs, _, _, truncated, info = vec.step(vec.action_space.sample())
    assert truncated.all() and info["final_obs"][0]["tactile"].dtype == np.uint8
    assert vtjax.TASKS[0] == "tactile_reach"


@pytest.mark.slow
def test_overhead_benchmark_rows(capsys, monkeypatch):
    # experiments/tools/gym_overhead.py at the smallest sizes: one row per mode, each against its reference.
    # Its folder goes on the path for its sibling imports (bench.common), as when it runs as a script.
    monkeypatch.syspath_prepend(str(ROOT / "experiments" / "tools"))
    spec = importlib.util.spec_from_file_location("gym_overhead", ROOT / "experiments" / "tools" / "gym_overhead.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    argv = ["--task", "door", "--num-envs", "2", "--horizon", "4", "--steps", "2", "--playground"]
    rows = {r["mode"]: r for r in module.main(argv)}
    assert {"raw", "numpy", "advance", "playground"} <= set(rows) and rows["raw"]["overhead_ms"] == 0.0
    assert all(r["ms"] > 0 and r["num_envs"] == 2 for r in rows.values())
    assert rows["playground"]["overhead_ms"] == pytest.approx(rows["playground"]["ms"] - rows["advance"]["ms"])
    assert rows["numpy"]["overhead_ms"] == pytest.approx(rows["numpy"]["ms"] - rows["raw"]["ms"])
    assert len(capsys.readouterr().out.strip().splitlines()) == len(rows)  # one JSON line per mode
