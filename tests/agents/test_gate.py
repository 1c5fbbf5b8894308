import jax
import jax.numpy as jnp
import numpy as np

from vtjax.agents import frame_stack
from vtjax.agents.gate import tactile_gate
from vtjax.agents.networks import MultimodalEncoder


def test_gate_passes_features_with_contact_and_zeroes_them_without():
    features = jnp.arange(1.0, 7.0).reshape(2, 3)
    gated = tactile_gate(features, jnp.array([True, False]))
    np.testing.assert_array_equal(gated, [[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])


@jax.jit
def _encoder_grads(obs):
    encoder = MultimodalEncoder("multipath", tactile_gate=True)
    params = encoder.init(jax.random.key(0), obs)
    return jax.grad(lambda p: jnp.sum(encoder.apply(p, obs) ** 2))(params)["params"]


def _tactile_grads(contact):
    rng = np.random.default_rng(0)
    frames = {
        "camera": rng.integers(0, 256, (2, 3, 16, 16, 3), dtype=np.uint8),
        "tactile": rng.integers(0, 256, (2, 3, 16, 16, 1), dtype=np.uint8),
        "contact": np.full((2, 3), contact),
    }
    grads = _encoder_grads(frame_stack.stack_frames(jax.tree.map(jnp.asarray, frames)))
    return grads["tactile"], grads["camera"]


def test_closed_gate_blocks_all_gradient_to_the_tactile_encoder():
    tactile, camera = _tactile_grads(contact=False)
    assert all(jnp.all(g == 0) for g in jax.tree.leaves(tactile))
    assert any(jnp.any(g != 0) for g in jax.tree.leaves(camera))


def test_open_gate_passes_gradient_to_the_tactile_encoder():
    tactile, _ = _tactile_grads(contact=True)
    assert all(jnp.any(g != 0) for g in jax.tree.leaves(tactile))
