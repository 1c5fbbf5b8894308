"""DrQ-v2 agent: schedule, acting, and the three parts of an update, on 24x24 images."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vtjax.agents import drqv2
from vtjax.config import make_config
from vtjax.agents.networks import MultimodalEncoder

from .conftest import ACTION_SIZE


def leaves_equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


@pytest.fixture(scope="module")
def batch(make_batch, tiny_spec):
    return make_batch(1, tiny_spec, contact=True)


def test_stddev_follows_linear_1_to_0_1_over_500k_steps():
    config = make_config("mp_drqv2")
    stds = [float(drqv2.stddev(config, s)) for s in (0, 250_000, 500_000, 2_000_000)]
    np.testing.assert_allclose(stds, [1.0, 0.55, 0.1, 0.1], rtol=1e-6)
    assert float(drqv2.stddev(make_config("drtd3"), 123_456)) == pytest.approx(0.2)


def test_truncated_sample_clips_noise_and_stays_inside_the_action_box():
    mu = jnp.zeros((10_000, 1)).at[:5000].set(0.99)
    action = np.asarray(drqv2.sample_action(jax.random.key(0), mu, 1.0, clip=0.3))
    assert np.all(np.abs(action[5000:]) <= 0.3 + 1e-6) and np.abs(action[5000:]).max() > 0.29
    assert np.all(np.abs(action) < 1.0)


def test_eval_action_is_the_deterministic_mean_and_exploration_adds_noise(gated_state, make_batch, tiny_spec):
    obs = make_batch(2, tiny_spec, batch=4)["obs"]
    act = jax.jit(drqv2.act)
    mean_a = act(gated_state, obs, 0, jax.random.key(0), True)
    mean_b = act(gated_state, obs, 0, jax.random.key(1), True)
    explore = act(gated_state, obs, 0, jax.random.key(0), False)
    assert mean_a.shape == (4, ACTION_SIZE)
    np.testing.assert_array_equal(mean_a, mean_b)
    assert np.all(np.abs(np.asarray(explore)) < 1.0) and not np.allclose(explore, mean_a)


def test_critic_steps_decrease_the_critic_loss_on_a_fixed_batch(gated_state, batch, jit_update_critic):
    state, losses = gated_state, []
    for _ in range(6):
        state, _, metrics = jit_update_critic(state, batch, jax.random.key(3), 0)
        losses.append(float(metrics["critic_loss"]))
    assert losses[-1] < 0.7 * losses[0], losses


def test_target_critic_moves_by_exactly_tau_toward_the_updated_critic(gated_state, batch, jit_update):
    tau = gated_state.config.critic_target_tau
    old_target = jax.tree.map(lambda x: x + 0.01, gated_state.critic_target)  # make target != critic
    new, _ = jit_update(gated_state.replace(critic_target=old_target), batch, jax.random.key(4), 0)
    expected = jax.tree.map(lambda c, t: tau * c + (1 - tau) * t, new.params["critic"], old_target)
    for got, want, critic in zip(*(jax.tree.leaves(t) for t in (new.critic_target, expected, new.params["critic"]))):
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    assert not leaves_equal(new.critic_target, new.params["critic"])


def test_critic_step_trains_encoder_and_critic_but_not_the_actor(gated_state, batch, jit_update_critic):
    new, _, _ = jit_update_critic(gated_state, batch, jax.random.key(5), 0)
    assert leaves_equal(new.params["actor"], gated_state.params["actor"])
    assert not leaves_equal(new.params["encoder"], gated_state.params["encoder"])
    assert not leaves_equal(new.params["critic"], gated_state.params["critic"])


def test_actor_step_trains_only_the_actor(gated_state, batch, jit_update_actor):
    features = MultimodalEncoder("multipath", True).apply(gated_state.params["encoder"], batch["obs"])
    new, metrics = jit_update_actor(gated_state, features, jax.random.key(6), 0)
    assert leaves_equal(new.params["encoder"], gated_state.params["encoder"])
    assert leaves_equal(new.params["critic"], gated_state.params["critic"])
    assert not leaves_equal(new.params["actor"], gated_state.params["actor"])
    assert np.isfinite(metrics["actor_loss"])


@pytest.mark.parametrize("contact, trained", [(False, False), (True, True)])
def test_tactile_encoder_learns_only_through_an_open_gate(gated_state, make_batch, tiny_spec, jit_update, contact, trained):
    batch = make_batch(7, tiny_spec, contact=contact)
    new, metrics = jit_update(gated_state, batch, jax.random.key(8), 10)
    tactile = lambda s: s.params["encoder"]["params"]["tactile"]  # noqa: E731
    camera = lambda s: s.params["encoder"]["params"]["camera"]  # noqa: E731
    assert leaves_equal(tactile(new), tactile(gated_state)) != trained
    assert not leaves_equal(camera(new), camera(gated_state))
    assert float(metrics["batch_contact"]) == float(contact)
    assert all(np.isfinite(v) for v in metrics.values())


augment = jax.jit(drqv2.augment, static_argnums=2)


def test_augment_shifts_tactile_only_with_tactile_aug(make_batch, tiny_spec):
    obs = make_batch(9, tiny_spec)["obs"]
    for variant, tactile_shifted in (("mp_drqv2", True), ("mp_drqv2_no_tac_aug", False)):
        out = augment(jax.random.key(10), obs, make_config(variant))
        assert not np.array_equal(out["camera"], obs["camera"])
        assert np.array_equal(out["tactile"], obs["tactile"]) != tactile_shifted
        np.testing.assert_array_equal(out["proprio"], obs["proprio"])


def test_singlepath_shifts_camera_and_tactile_together_multipath_independently(make_batch, tiny_spec):
    obs = make_batch(11, tiny_spec)["obs"]
    obs = {**obs, "tactile": obs["camera"][..., :3]}  # same content, so equal shifts give equal outputs
    single = augment(jax.random.key(12), obs, make_config("sp_drqv2"))
    multi = augment(jax.random.key(12), obs, make_config("mp_drqv2"))
    np.testing.assert_array_equal(single["tactile"], single["camera"][..., :3])
    assert not np.array_equal(multi["tactile"], multi["camera"][..., :3])
