"""Distillation (vtjax.distill): the teacher's labels against a numpy recomputation of its
policy.npz, the cloning loss on a fixed batch, the DAgger mixture's schedule, and a student
that never sees the teacher-only sensors.

The trainer tests share one tiny student (16 px, 2 envs, 8-step chunks) of TactileReach,
taught by the committed state teacher, so its programs compile once.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vtjax import config as C
from vtjax import distill
from vtjax.agents import drqv2, replay
from vtjax.runs import policy

ROOT = pathlib.Path(__file__).resolve().parents[1]
TEACHER = ROOT / "experiments" / "results" / "tactile_reach" / "state"
LAYER_NORM_EPS = 1e-5


def numpy_policy(path: pathlib.Path, features: np.ndarray) -> np.ndarray:
    """A state agent's mean action recomputed from its policy.npz with numpy alone: the trunk
    (linear, LayerNorm, tanh), two ReLU layers, tanh (DrQ-v2's actor)."""
    with np.load(path) as f:
        p = {k: f[k].astype(np.float64) for k in f.files}
    a = "actor/params/"
    h = features @ p[a + "trunk/linear/kernel"] + p[a + "trunk/linear/bias"]
    mean, var = h.mean(-1, keepdims=True), h.var(-1, keepdims=True)
    h = np.tanh((h - mean) / np.sqrt(var + LAYER_NORM_EPS) * p[a + "trunk/norm/scale"] + p[a + "trunk/norm/bias"])
    h = np.maximum(0, h @ p[a + "policy0/kernel"] + p[a + "policy0/bias"])
    h = np.maximum(0, h @ p[a + "policy1/kernel"] + p[a + "policy1/bias"])
    return np.tanh(h @ p[a + "policy2/kernel"] + p[a + "policy2/bias"])


@pytest.fixture(scope="module")
def teacher():
    return policy.load_teacher(TEACHER)


def student_config(**agent) -> C.TrainConfig:
    fields = dict(batch_size=8, hidden_dim=32, feature_dim=8, num_seed_frames=8, update_every_steps=2,
                  num_train_steps=64, replay_capacity=200, lr=3e-4)
    fields.update(agent)
    return C.TrainConfig(task="tactile_reach", agent=C.make_config("mp_drqv2", **fields), num_envs=2,
                         image_size=16, horizon=12, chunk_steps=8, eval_episodes=1)


@pytest.fixture(scope="module")
def student(teacher):
    """(trainer, state after one chunk) of a tiny student whose teacher always acts, noise-free."""
    cfg = student_config()
    trainer = distill.make_distill(cfg, teacher[0], C.DistillConfig(handover=(1.0, 1.0, 1), action_noise=0.0))
    ts0 = trainer.init(jax.random.key(0))
    first = jax.device_get(ts0)
    ts, summary = trainer.train_chunk(ts0)
    return trainer, first, jax.device_get(ts), jax.device_get(summary)


def test_the_best_seed_teaches_by_default_and_the_record_names_it(teacher):
    t, record = teacher
    finals = {}
    for s in (0, 1, 2):
        final = json.loads((TEACHER / f"seed_{s}" / "eval.json").read_text())
        finals[s] = final["return_mean"]
    assert record["seed"] == max(finals, key=lambda s: (finals[s], -s)) == t.config.seed
    assert record["run"] == str(TEACHER) and len(record["policy_sha256"]) == 64
    assert t.config.sensors == ("proprio", "object") and t.agent.config.observation == "state"


def test_the_teachers_labels_are_its_policy_recomputed_with_numpy(teacher):
    t, record = teacher
    rng = np.random.default_rng(0)
    spec = jax.eval_shape(policy.make_train(t.config).init, jax.random.key(0)).buffer.frames
    frames = {k: rng.normal(size=(5,) + v.shape[2:]).astype(np.float32) for k, v in spec.items() if k != "contact"}
    frames["contact"] = np.zeros((5,), bool)
    labels = np.asarray(distill.teacher_labels(t, frames))
    features = np.concatenate([frames["proprio"], frames["object"]], axis=-1).astype(np.float64)
    oracle = numpy_policy(TEACHER / f"seed_{record['seed']}" / "policy.npz", features)
    np.testing.assert_allclose(labels, oracle, atol=2e-5)


def test_the_trainer_stores_the_teachers_label_of_each_visited_state(student, teacher):
    trainer, first, ts, _ = student
    # The first step's label (slot 1 of each env) is the teacher's action on the reset state.
    obs0 = {k: v for k, v in first.env_state.obs.items() if k in ("proprio", "object")}
    features = np.concatenate([obs0["proprio"], obs0["object"]], axis=-1).astype(np.float64)
    oracle = numpy_policy(TEACHER / f"seed_{teacher[1]['seed']}" / "policy.npz", features)
    np.testing.assert_allclose(ts.buffer.action[:, 1], oracle, atol=2e-5)


@pytest.mark.slow
def test_every_label_along_the_trajectory_is_the_teachers_action(student, teacher):
    """With the teacher acting noise-free, the env follows the labels: replaying them from the
    same reset, each label is the numpy policy of the state it was given for."""
    trainer, first, ts, _ = student
    path = TEACHER / f"seed_{teacher[1]['seed']}" / "policy.npz"
    state = jax.tree.map(jnp.asarray, first.env_state)
    step = jax.jit(trainer.env.batch_step)
    for t in range(trainer.config.chunk_steps):
        obs = jax.device_get(state.obs)
        features = np.concatenate([obs["proprio"], obs["object"]], axis=-1).astype(np.float64)
        np.testing.assert_allclose(ts.buffer.action[:, t + 1], numpy_policy(path, features), atol=2e-5)
        state = step(state, jnp.asarray(ts.buffer.action[:, t + 1]))


def test_the_student_never_sees_the_object_state(student):
    trainer, first, ts, _ = student
    assert set(ts.buffer.frames) == {"camera", "tactile", "proprio", "contact"}
    assert set(ts.frames) == {"camera", "tactile", "proprio", "contact"}
    assert "object" in ts.env_state.obs and "object" in ts.teacher_frames
    # Its networks are those of an RL agent on the student's own sensors: a pixel run's policy.
    rl = jax.eval_shape(policy.make_train(trainer.config).init, jax.random.key(0)).agent
    assert jax.tree.map(lambda x: x.shape, ts.agent.params) == jax.tree.map(lambda x: x.shape, rl.params)
    proprio = ts.frames["proprio"].shape[-1] * trainer.config.agent.frame_stack
    assert ts.agent.params["actor"]["params"]["trunk"]["linear"]["kernel"].shape[0] == 2 * 32 + proprio


def test_the_teacher_drives_every_env_at_beta_one(student):
    _, _, ts, summary = student
    assert summary["teacher_share"] == 1.0 and summary["handover"] == 1.0
    assert summary["student_gap"] == 0.0  # the student's action is not computed while beta is 1
    assert summary["updates"] > 0 and np.isfinite(summary["bc_loss"])


def test_the_handover_follows_its_linear_schedule():
    dcfg = C.DistillConfig(handover=(1.0, 0.2, 100))
    steps = np.array([0, 25, 50, 100, 1000])
    np.testing.assert_allclose(np.asarray(distill.handover(dcfg, steps)), [1.0, 0.8, 0.6, 0.2, 0.2], atol=1e-6)


def test_the_mixture_takes_the_teachers_action_with_probability_beta():
    label, student = jnp.full((4000, 3), 0.5), jnp.full((4000, 3), -0.5)
    mixed = jax.jit(distill.mix, static_argnums=4)
    for beta in (0.0, 0.3, 1.0):
        action, teacher_acts = mixed(jax.random.key(0), beta, label, student, 0.0)
        # 4,000 draws: 4 standard deviations of the share are at most 0.032.
        assert abs(float(jnp.mean(teacher_acts)) - beta) < 0.032
        np.testing.assert_array_equal(action, jnp.where(teacher_acts[:, None], label, student))
    action, teacher_acts = mixed(jax.random.key(1), 1.0, label, student, 0.1)
    assert abs(float(jnp.std(action - label)) - 0.1) < 0.005 and bool(jnp.all(teacher_acts))
    action, _ = mixed(jax.random.key(2), 1.0, jnp.full((4000, 3), 0.99), student, 0.5)
    assert float(jnp.max(action)) <= 1.0


def test_the_cloning_loss_falls_on_a_fixed_batch():
    cfg = student_config(lr=1e-3)
    spec = {"camera": jax.ShapeDtypeStruct((16, 16, 3), jnp.uint8), "tactile": jax.ShapeDtypeStruct((16, 16, 3), jnp.uint8),
            "proprio": jax.ShapeDtypeStruct((7,), jnp.float32), "contact": jax.ShapeDtypeStruct((), jnp.bool_)}
    agent = drqv2.init(jax.random.key(0), cfg.agent, spec, 4)
    rng = np.random.default_rng(0)
    s = cfg.agent.frame_stack
    batch = {"obs": {"camera": rng.integers(0, 256, (16, 16, 16, 3 * s), dtype=np.uint8),
                     "tactile": rng.integers(0, 256, (16, 16, 16, 3 * s), dtype=np.uint8),
                     "proprio": rng.normal(size=(16, 7 * s)).astype(np.float32), "contact": np.zeros(16, bool)},
             "action": rng.uniform(-0.9, 0.9, (16, 4)).astype(np.float32)}
    step = jax.jit(drqv2.update_bc)
    losses = []
    for i in range(80):
        agent, metrics = step(agent, batch, jax.random.key(i))
        losses.append(float(metrics["bc_loss"]))
    assert max(losses[-5:]) < 0.4 * losses[0], losses
    # The critic is not trained by cloning.
    fresh = drqv2.init(jax.random.key(0), cfg.agent, spec, 4)
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.all(a == b)), agent.params["critic"], fresh.params["critic"]))


@pytest.mark.parametrize("change, fragment", [
    (dict(task="door"), "trained on task 'tactile_reach'"),
])
def test_a_teacher_of_another_task_is_refused(teacher, change, fragment):
    cfg = dataclasses.replace(student_config(), **change)
    with pytest.raises(C.ConfigError, match=fragment):
        distill.check_teacher(cfg, teacher[0])


def test_a_teacher_whose_images_the_env_cannot_give_is_refused(teacher):
    t = teacher[0]
    pixel = distill.Teacher(config=dataclasses.replace(t.config, sensors=("camera", "proprio"), image_size=32),
                            agent=t.agent)
    with pytest.raises(C.ConfigError, match="32 px images"):
        distill.check_teacher(student_config(), pixel)


def test_a_student_without_images_is_refused(teacher):
    cfg = dataclasses.replace(student_config(), sensors=("proprio",),
                              agent=C.make_config("state_drqv2"))
    with pytest.raises(C.ConfigError, match="a student learns from images"):
        distill.check_teacher(cfg, teacher[0])


def test_bad_distill_settings_name_the_field():
    for bad, fragment in ((dict(handover=(1.2, 0.0, 10)), "distill.handover"), (dict(action_noise=-1.0), "action_noise")):
        with pytest.raises(C.ConfigError, match=fragment):
            C.validate(C.DistillConfig(**bad))
    with pytest.raises(C.ConfigError, match="unknown distill config fields"):
        C.distill_from_dict({"beta": 1})


def test_replay_labels_are_sampled_with_their_observations(student):
    """replay.sample's "action" of a start slot is the label stored with the frame after it."""
    _, _, ts, _ = student
    buffer = jax.tree.map(jnp.asarray, ts.buffer)
    batch = jax.device_get(replay.gather(buffer, jnp.array([0, 1]), jnp.array([2, 3])))
    np.testing.assert_array_equal(batch["action"], ts.buffer.action[[0, 1], [3, 4]])
