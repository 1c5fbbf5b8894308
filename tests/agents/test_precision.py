"""compute_dtype: bfloat16 arithmetic against the float32 reference update, and its refusals."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vtjax.agents import drqv2, replay
from vtjax.config import make_config, validate

from .conftest import ACTION_SIZE


def _rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-12)


@pytest.fixture(scope="module")
def states(tiny_spec):
    """The same initial agent (same key) with float32 and bfloat16 arithmetic."""
    out = {}
    for dtype in ("float32", "bfloat16"):
        config = make_config("mp_drqv2_tac_gate", compute_dtype=dtype, hidden_dim=64)
        out[dtype] = jax.jit(lambda key, c=config: drqv2.init(key, c, tiny_spec, ACTION_SIZE))(jax.random.key(0))
    return out


@pytest.fixture(scope="module")
def updated(states, make_batch, tiny_spec, jit_update):
    batch = make_batch(5, tiny_spec, contact=True)
    return {dtype: jit_update(state, batch, jax.random.key(7), 0) for dtype, state in states.items()}


def test_bfloat16_keeps_parameters_adam_state_and_outputs_in_float32(states, updated):
    for tree in (states["bfloat16"].params, states["bfloat16"].opt_state, updated["bfloat16"][0].params):
        assert {x.dtype for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)} == {np.dtype("float32")}
    assert all(v.dtype == jnp.float32 for v in updated["bfloat16"][1].values())


def test_bfloat16_initial_parameters_equal_float32s(states):
    # The dtype is the arithmetic only: the same key gives the very same float32 parameters.
    for a, b in zip(jax.tree.leaves(states["float32"].params), jax.tree.leaves(states["bfloat16"].params)):
        np.testing.assert_array_equal(a, b)


def test_bfloat16_update_follows_the_float32_update(states, updated):
    ref_state, ref_metrics = updated["float32"]
    bf_state, bf_metrics = updated["bfloat16"]
    for name in ("critic_loss", "critic_q1", "critic_target_q", "actor_loss"):
        assert float(bf_metrics[name]) == pytest.approx(float(ref_metrics[name]), rel=3e-2, abs=3e-3), name
    # The parameter step (what Adam moved) of every network points the same way as float32's.
    for net in ("encoder", "actor", "critic"):
        step_ref = [n - o for n, o in zip(jax.tree.leaves(ref_state.params[net]),
                                          jax.tree.leaves(states["float32"].params[net]))]
        step_bf = [n - o for n, o in zip(jax.tree.leaves(bf_state.params[net]),
                                         jax.tree.leaves(states["bfloat16"].params[net]))]
        flat_ref = np.concatenate([np.ravel(x) for x in step_ref])
        flat_bf = np.concatenate([np.ravel(x) for x in step_bf])
        cos = flat_ref @ flat_bf / (np.linalg.norm(flat_ref) * np.linalg.norm(flat_bf))
        assert cos > 0.9, (net, cos)


def test_bfloat16_actions_are_close_to_float32s(states, make_batch, tiny_spec):
    obs = make_batch(9, tiny_spec, batch=6)["obs"]
    act = jax.jit(drqv2.act)
    ref = act(states["float32"], obs, 0, jax.random.key(0), True)
    got = act(states["bfloat16"], obs, 0, jax.random.key(0), True)
    assert got.dtype == jnp.float32 and _rel(got, ref) < 2e-2


def test_unknown_compute_dtype_is_refused_naming_the_valid_ones():
    with pytest.raises(ValueError, match="unknown compute_dtype 'float16'; valid: float32, bfloat16"):
        validate(make_config("mp_drqv2", compute_dtype="float16"), ("camera", "proprio"))


def test_sample_with_precomputed_counts_draws_the_same_batch():
    spec = {"proprio": jax.ShapeDtypeStruct((2,), jnp.float32)}
    buf = replay.init(spec, 1, num_envs=2, capacity=40)
    buf = replay.add_first(buf, {"proprio": jnp.zeros((2, 2))})
    for t in range(12):
        frame = {"proprio": jnp.full((2, 2), t + 1.0)}
        buf = replay.add(buf, frame, jnp.ones((2, 1)), jnp.full((2,), float(t)), jnp.array([t == 6, False]), frame)
    key = jax.random.key(3)
    want = replay.sample(buf, key, 16)
    got = replay.sample(buf, key, 16, replay.start_counts(buf))
    for a, b in zip(jax.tree.leaves(want), jax.tree.leaves(got)):
        np.testing.assert_array_equal(a, b)
