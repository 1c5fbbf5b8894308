"""The Episodes wrapper over a toy task env (no physics: nothing to compile), against hand-kept
totals; the real tasks under it are test_base.py's (auto-reset at the horizon, batch_step)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vtjax
from vtjax.envs import Episodes, State, Wrapper
from vtjax.envs.wrappers import AutoReset, Totals

HORIZON = 3


class Toy:
    """A task env's interface (reset / step, each an unobserved half then `observe`): position
    x += action, reward x, contact when x > 1, success when x > 2, done at the horizon. A reset
    draws x0 from its key and keeps the next key."""

    horizon = HORIZON
    name = "toy"

    @property
    def unwrapped(self):
        return self

    def reset(self, key):
        return self.observe(self.reset_unobserved(key))

    def step(self, state, action):
        return self.observe(self.step_unobserved(state, action))

    def reset_unobserved(self, key):
        key, sub = jax.random.split(key)
        x = jax.random.uniform(sub, ())
        info = {"step": jnp.zeros((), jnp.int32), "key": key, "contact": jnp.zeros((), bool), "sys": {},
                "visual": {}}
        return State(data={"x": x}, obs={}, reward=jnp.zeros(()), done=jnp.zeros((), bool),
                     metrics={"success": jnp.zeros(()), "reward/x": jnp.zeros(())}, info=info)

    def step_unobserved(self, state, action):
        x = state.data["x"] + action
        step = state.info["step"] + 1
        metrics = dict(state.metrics, success=(x > 2.0).astype(jnp.float32), **{"reward/x": x})
        return State(data={"x": x}, obs={}, reward=x, done=step >= self.horizon, metrics=metrics,
                     info=dict(state.info, step=step, contact=jnp.zeros((), bool)))

    def observe(self, state):
        x = state.data["x"]
        return state.replace(obs={"x": x}, info=dict(state.info, contact=x > 1.0))


def test_totals_auto_reset_and_final_observation_against_hand_kept_ones():
    env = Episodes(Toy())
    s = env.reset(jax.random.key(0))
    x0 = float(s.obs["x"])
    assert set(s.metrics) == {"success", "reward/x", "return", "success_any", "contacts", "episode_return",
                              "episode_success", "episode_contacts", "episodes"}
    actions = [0.5, 0.7, 1.0, 0.2]
    x, ret, contacts, any_success = x0, 0.0, 0, 0.0
    for t, a in enumerate(actions[:HORIZON]):
        s = env.step(s, jnp.float32(a))
        x += a
        ret, contacts, any_success = ret + x, contacts + (x > 1.0), max(any_success, float(x > 2.0))
        if t < HORIZON - 1:
            assert not bool(s.done)
            np.testing.assert_allclose(float(s.metrics["return"]), ret, rtol=1e-6)
            assert float(s.metrics["contacts"]) == contacts and float(s.metrics["episodes"]) == 0
            np.testing.assert_allclose(float(s.info["final_obs"]["x"]), x, rtol=1e-6)
    # The horizon's step: done, the finished episode's totals kept, a fresh episode in the state.
    assert bool(s.done) and float(s.metrics["episodes"]) == 1
    np.testing.assert_allclose(float(s.metrics["episode_return"]), ret, rtol=1e-6)
    assert float(s.metrics["episode_contacts"]) == contacts and float(s.metrics["episode_success"]) == any_success
    assert float(s.metrics["return"]) == 0 and float(s.metrics["contacts"]) == 0
    np.testing.assert_allclose([float(s.reward), float(s.metrics["reward/x"])], x, rtol=1e-6)  # the last step's
    np.testing.assert_allclose(float(s.info["final_obs"]["x"]), x, rtol=1e-6)
    assert bool(s.info["final_contact"]) == (x > 1.0) and int(s.info["step"]) == 0
    fresh = Toy().reset(env.reset(jax.random.key(0)).info["key"])  # the next episode: from the state's key
    assert float(s.obs["x"]) == float(fresh.obs["x"]) and float(s.data["x"]) == float(fresh.data["x"])
    assert bool(jnp.all(jax.random.key_data(s.info["key"]) == jax.random.key_data(fresh.info["key"])))
    # advance never resets: at the horizon the state is the episode's last.
    last = env.advance(env.advance(env.advance(env.reset(jax.random.key(0)), 0.5), 0.7), 1.0)
    assert bool(last.done) and int(last.info["step"]) == HORIZON and float(last.metrics["episodes"]) == 0


def test_batch_step_equals_vmapped_step():
    env = Episodes(Toy())
    s = jax.vmap(env.reset)(jax.random.split(jax.random.key(1), 4))
    s = jax.vmap(env.step)(s, jnp.ones(4))  # one step ahead of the next: dones at different steps
    s = s.replace(info=dict(s.info, step=s.info["step"].at[:2].set(0)))
    a, b = s, s
    for t in range(2 * HORIZON):
        a, b = jax.vmap(env.step)(a, jnp.full(4, 0.3)), jax.jit(env.batch_step)(b, jnp.full(4, 0.3))
        for x, y in zip(jax.tree.leaves(jax.tree.map(_data, a)), jax.tree.leaves(jax.tree.map(_data, b))):
            np.testing.assert_array_equal(x, y)
    # Without a done the state is advance's.
    s = jax.vmap(env.reset)(jax.random.split(jax.random.key(2), 4))
    out, ref = jax.jit(env.batch_step)(s, jnp.zeros(4)), jax.vmap(env.advance)(s, jnp.zeros(4))
    assert not bool(jnp.any(out.done)) and np.all(np.asarray(out.info["step"]) == 1)
    for x, y in zip(jax.tree.leaves(jax.tree.map(_data, out)), jax.tree.leaves(jax.tree.map(_data, ref))):
        np.testing.assert_array_equal(x, y)


def _data(x):
    return jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else np.asarray(x)


def test_a_wrapper_forwards_attributes_and_unwraps():
    core = Toy()
    env = Episodes(Wrapper(core))
    assert env.horizon == HORIZON and env.name == "toy" and env.unwrapped is core
    assert repr(env).startswith("Episodes(Wrapper(")


def test_make_returns_the_task_env_under_episodes():
    env = vtjax.make("tactile_reach")
    assert isinstance(env, Episodes) and isinstance(env.unwrapped, vtjax.Env)
    assert env.horizon == 500 and env.sensors == ("proprio",) and env.name == "tactile_reach"
    again = env.with_dr("visual")
    assert isinstance(again, Episodes) and again.dr == ("visual",)


class _Shifted(Wrapper):
    """A wrapper in the middle that changes one half: every observation of x reads x + 10."""

    def observe(self, state):
        seen = self.env.observe(state)
        return seen.replace(obs={"x": seen.obs["x"] + 10.0})

    def reset(self, key):
        return self.observe(self.reset_unobserved(key))

    def step(self, state, action):
        return self.observe(self.step_unobserved(state, action))


def test_a_wrapper_in_the_middle_is_part_of_batch_step():
    env = Episodes(_Shifted(Toy()))
    s = jax.vmap(env.reset)(jax.random.split(jax.random.key(3), 2))
    assert np.all(np.asarray(s.obs["x"]) >= 10.0)
    for _ in range(HORIZON):  # through an auto-reset: the fresh episodes' observations too
        a, b = jax.vmap(env.step)(s, jnp.full(2, 0.4)), jax.jit(env.batch_step)(s, jnp.full(2, 0.4))
        for x, y in zip(jax.tree.leaves(jax.tree.map(_data, a)), jax.tree.leaves(jax.tree.map(_data, b))):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_allclose(np.asarray(b.obs["x"]), np.asarray(b.data["x"]) + 10.0, rtol=1e-6)
        s = b
    assert bool(jnp.all(s.done))


def test_totals_never_reset_and_auto_reset_over_them_is_episodes_step():
    key = jax.random.key(4)
    totals, auto = Totals(Toy()), AutoReset(Totals(Toy()))
    s = totals.reset(key)
    for a in (0.5, 0.7, 1.0):
        s = totals.step(s, jnp.float32(a))
    assert bool(s.done) and int(s.info["step"]) == HORIZON and float(s.metrics["episodes"]) == 0
    x0 = float(totals.reset(key).obs["x"])
    np.testing.assert_allclose(float(s.metrics["return"]), sum(x0 + c for c in (0.5, 1.2, 2.2)), rtol=1e-6)
    a, b = auto.reset(key), Episodes(Toy()).reset(key)
    for action in (0.5, 0.7, 1.0, 0.2):
        a, b = auto.step(a, jnp.float32(action)), Episodes(Toy()).step(b, jnp.float32(action))
        for x, y in zip(jax.tree.leaves(jax.tree.map(_data, a)), jax.tree.leaves(jax.tree.map(_data, b))):
            np.testing.assert_array_equal(x, y)
    assert float(a.metrics["episodes"]) == 1


def test_a_task_env_must_define_the_abstract_hooks():
    class Partial(vtjax.Env):
        def _build_model(self):
            raise AssertionError("not reached: the class is abstract")

    with pytest.raises(TypeError, match="abstract"):
        Partial()
    assert vtjax.Env.__abstractmethods__ == {"_build_model", "reward_terms", "success", "object_state"}
