"""make_train: the compiled collection + update loop, and learning on a small CPU problem.

The learning tests are the slow tier (`pytest tests --full`; about 10 minutes on 2 cores);
the quick tier trains through experiments/run.py's tiny runs (tests/experiments).

One trainer is compiled once for the module (a few minutes on 2 cores) and trained for 3,000
agent steps (fewer leave it too close to a random policy for the learning test); the tests
read its history.

Learning configuration: TactileReach with camera (16 x 16)
and proprio, 25-step episodes, 4 parallel envs, MP-DrQv2 with a smaller network (feature 32,
hidden 128), lr 3e-4, batch 64, 400 seed frames, std linear(1.0 -> 0.2) over the run.
"""

import dataclasses

import jax
import numpy as np
import pytest

from vtjax.config import TrainConfig, make_config
from vtjax.train import chunks_needed, evaluate, make_multi_seed, make_train, replay_slots

STEPS = 3000


@pytest.fixture(scope="module")
def trainer():
    """The learning configuration's trainer (built, not compiled: jit compiles on first call)."""
    agent = make_config("mp_drqv2", num_train_steps=STEPS, num_seed_frames=400, batch_size=64,
                        replay_capacity=20_000, hidden_dim=128, feature_dim=32, lr=3e-4,
                        stddev_schedule=(1.0, 0.2, STEPS))
    cfg = TrainConfig(task="tactile_reach", sensors=("camera", "proprio"), agent=agent, num_envs=4, horizon=25,
                      image_size=16, chunk_steps=50, eval_episodes=8)
    return make_train(cfg)


@pytest.fixture(scope="module")
def trained(trainer):
    cfg = trainer.config
    ts = trainer.init(jax.random.key(0))
    before = trainer.evaluate(ts.agent, jax.random.key(1))
    history = []
    for _ in range(chunks_needed(cfg)):
        ts, summary = trainer.train_chunk(ts)
        history.append({k: float(v) for k, v in summary.items()})
    after = trainer.evaluate(ts.agent, jax.random.key(1))
    return trainer, ts, history, jax.tree.map(np.asarray, before), jax.tree.map(np.asarray, after)


def _random_policy_return(trainer, key, episodes=8):
    env = trainer.env
    horizon = trainer.config.horizon

    def run(key):
        k_reset, k_act = jax.random.split(key)
        s = jax.vmap(env.reset)(jax.random.split(k_reset, episodes))

        def body(s, k):
            a = jax.random.uniform(k, (episodes, env.action_size), minval=-1, maxval=1)
            return jax.vmap(env.advance)(s, a), None
        s, _ = jax.lax.scan(body, s, jax.random.split(k_act, horizon))
        return s.metrics["return"]

    return np.asarray(jax.jit(run)(key))


@pytest.mark.slow
def test_steps_and_update_to_data_ratio(trained):
    trainer, ts, history, _, _ = trained
    assert int(ts.step) == STEPS
    # DrQ-v2: one update per 2 agent steps from the step the 400 seed frames are in: with 4
    # envs, 2 updates on each iteration that ends at step 400, 404, ..., 3000.
    updates = sum(h["updates"] for h in history)
    assert updates == 2 * ((STEPS - 400) // 4 + 1)
    assert all(np.isfinite(h["critic_loss"]) and np.isfinite(h["actor_loss"]) for h in history)


@pytest.mark.slow
def test_replay_holds_every_frame(trained):
    _, ts, _, _, _ = trained
    # Per env: the first reset frame, 750 step frames, and each of the 30 episode ends writes
    # one more slot (the final frame, then the next episode's first).
    np.testing.assert_array_equal(np.asarray(ts.buffer.written), [781] * 4)


def test_the_replay_holds_what_the_run_writes_and_no_more():
    # The slow test above: 750 iterations per env (15 chunks of 50), 30 episode ends, the first
    # frame: 781 slots written, plus the scratch slot.
    agent = make_config("mp_drqv2", num_train_steps=STEPS, replay_capacity=20_000)
    cfg = TrainConfig(agent=agent, num_envs=4, horizon=25, chunk_steps=50)
    assert replay_slots(cfg) == 782
    # Steps past a chunk boundary run a whole chunk: 16 chunks, 800 iterations, 32 episode ends.
    more = dataclasses.replace(agent, num_train_steps=STEPS + 1)
    assert replay_slots(dataclasses.replace(cfg, agent=more)) == 1 + 800 + 32 + 1
    # The capacity's share per env when that is less; never fewer slots than a stack and n-step need.
    assert replay_slots(dataclasses.replace(cfg, agent=dataclasses.replace(agent, replay_capacity=2000))) == 500
    tiny = make_config("mp_drqv2", num_train_steps=1)
    assert replay_slots(TrainConfig(agent=tiny, num_envs=1, chunk_steps=1)) == tiny.frame_stack + tiny.nstep + 1


@pytest.mark.slow
def test_learns_to_beat_a_random_policy(trained):
    trainer, _, history, before, after = trained
    random = _random_policy_return(trainer, jax.random.key(2))
    assert after["return"].mean() > 3 * random.mean(), (after["return"].mean(), random.mean())
    assert after["return"].mean() > 2 * before["return"].mean()
    assert history[-1]["train_episode_return"] > history[0]["train_episode_return"]


SEED_CHUNKS = 3  # 150 iterations = 600 agent steps: 2 chunks of seed frames, then 100 updates


def _params(agent):
    return [np.asarray(x, np.float64) for x in jax.tree.leaves(agent.params)]


def _norm(xs):
    return float(np.sqrt(sum(np.sum(x**2) for x in xs)))


def _replay(ts):
    return [np.asarray(x) for x in jax.tree.leaves(ts.buffer)]


@pytest.fixture(scope="module")
def one_seed_at_a_time(trained):
    trainer = trained[0]
    keys = jax.random.split(jax.random.key(7), 2)
    runs = []
    for k in keys:
        ts = trainer.init(k)
        start = _params(ts.agent)
        for _ in range(SEED_CHUNKS - 1):
            ts, _ = trainer.train_chunk(ts)
        seeded = _replay(ts)  # after the seed frames, before any update
        ts, summary = trainer.train_chunk(ts)
        runs.append({"start": start, "seeded": seeded, "params": _params(ts.agent), "step": int(ts.step),
                     "summary": {k: float(v) for k, v in summary.items()}})
    return keys, runs


@pytest.mark.slow
def test_several_seeds_in_one_program_equal_one_at_a_time(trained, one_seed_at_a_time):
    keys, runs = one_seed_at_a_time
    multi = make_multi_seed(trained[0], seeds=2)
    state = multi.init(keys)
    for _ in range(SEED_CHUNKS - 1):
        state, _ = multi.train_chunk(state)
    seeded = [[np.asarray(x[i]) for x in jax.tree.leaves(state.buffer)] for i in range(2)]
    state, summary = multi.train_chunk(state)
    assert summary["critic_loss"].shape == (2,)
    for i, run in enumerate(runs):
        assert int(state.step[i]) == run["step"] == 600
        assert run["summary"]["updates"] == float(summary["updates"][i]) == 100
        # Up to the first update the replays match: same keys, same random actions, the same
        # physics and images up to float rounding, which contact amplifies over 150 steps
        # (measured: a few camera values one level apart, joint velocities within ~6e-3).
        image_diff, float_diff = 0.0, 0.0
        for a, b in zip(run["seeded"], seeded[i]):
            if a.dtype == np.uint8:
                image_diff = max(image_diff, float(np.mean(a != b)))
            elif a.dtype.kind == "f":
                float_diff = max(float_diff, float(np.max(np.abs(a - b))))
            else:
                np.testing.assert_array_equal(b, a)
        # After 100 Adam updates the rounding is amplified to about one step size (lr) in
        # near-zero-gradient weights: the difference from the seed alone stays a small
        # fraction of how far training moved the weights.
        got = _params(jax.tree.map(lambda x: x[i], state.agent))
        moved = _norm([p - p0 for p, p0 in zip(run["params"], run["start"])])
        apart = _norm([g - p for g, p in zip(got, run["params"])])
        report = f"seed {i}: images differ {image_diff:.2e}, floats {float_diff:.2e}, params {apart:.3g} of {moved:.3g}"
        print(report)
        assert image_diff < 1e-3 and float_diff < 0.05 and apart < 0.1 * moved, report
        np.testing.assert_allclose(float(summary["critic_loss"][i]), run["summary"]["critic_loss"], rtol=0.05)
    # The other seed is a different run: its weights differ by as much as training moved them.
    assert _norm([a - b for a, b in zip(runs[0]["params"], runs[1]["params"])]) > 0.5 * moved
    returns = multi.evaluate(state.agent, jax.random.split(jax.random.key(3), 2))["return"]
    assert returns.shape == (2, trained[0].config.eval_episodes) and np.all(np.isfinite(np.asarray(returns)))


@pytest.mark.slow  # its own trainer: ~2.5 min of compilation on 2 cores
def test_camera_dropout_and_the_update_ratio_inside_the_chunk():
    """One env, camera dropout p = 0.999999 (1 is refused): every frame the loop collects (and the reset frame) reaches
    the replay without its camera, proprio intact; updates run once per 2 agent steps from the
    seed frames on (steps 8, 10, ..., 16 of a 16-step chunk: 5 updates)."""
    agent = make_config("mp_drqv2_cam_drop", camera_dropout=0.999999, num_train_steps=16, num_seed_frames=8,
                        batch_size=4, replay_capacity=64, hidden_dim=16, feature_dim=8)
    cfg = TrainConfig(task="tactile_reach", sensors=("camera", "proprio"), agent=agent, num_envs=1, horizon=6,
                      image_size=16, chunk_steps=16, eval_episodes=1)
    trainer = make_train(cfg)
    ts, summary = trainer.train_chunk(trainer.init(jax.random.key(0)))
    frames = jax.device_get(ts.buffer.frames)
    # Slots: the reset frame, 16 steps (2 of them episode ends at 6 and 12, with their final frame)
    # and the 2 next episodes' first frames.
    assert int(ts.step) == 16 and int(ts.buffer.written[0]) == 19
    assert not np.any(frames["camera"][:, :19]), "a camera frame escaped the dropout"
    assert np.all(np.any(frames["proprio"][:, :19] != 0, axis=-1))
    assert float(summary["updates"]) == 5


def test_num_envs_must_keep_the_update_ratio_exact():
    agent = make_config("mp_drqv2", num_train_steps=100)
    with pytest.raises(ValueError, match=r"num_envs \(3\) must divide or be a multiple of update_every_steps \(2\)"):
        make_train(TrainConfig(sensors=("camera", "proprio"), agent=agent, num_envs=3, image_size=16))


def test_seed_count_is_checked(trainer):
    with pytest.raises(ValueError, match="positive integer"):
        make_multi_seed(trainer, seeds=0)
    with pytest.raises(ValueError, match="2 keys"):
        make_multi_seed(trainer, seeds=2).init(jax.random.split(jax.random.key(0), 3))


@pytest.mark.slow
def test_evaluate_under_domain_randomisation(trained):
    trainer, ts, _, _, after = trained
    same = jax.jit(lambda a, k: evaluate(a, trainer.env, k, 8))(ts.agent, jax.random.key(1))
    # Same env and key as the trainer's evaluate: the same episodes.
    np.testing.assert_allclose(np.asarray(same["return"]), after["return"], rtol=1e-5, atol=1e-6)
    visual = jax.jit(lambda a, k: evaluate(a, trainer.env, k, 8, dr="visual"))(ts.agent, jax.random.key(1))
    assert visual["return"].shape == (8,) and np.all(np.isfinite(np.asarray(visual["return"])))
    # The camera agent sees other colours, lights and camera poses: other actions, other returns.
    assert not np.allclose(np.asarray(visual["return"]), np.asarray(same["return"]))
    with pytest.raises(ValueError, match="positive integer"):
        evaluate(ts.agent, trainer.env, jax.random.key(1), 0)
