"""Shared tiny specs, configs and compiled agent functions for the agent tests.

Images are 24x24 (encoder 24 -> 11 -> 9 -> 7 -> 5, 800 features) and batches 8, so a full
update compiles and runs in seconds on two CPU cores.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vtjax.agents import drqv2
from vtjax.config import make_config

TINY = 24
BATCH = 8
ACTION_SIZE = 3
PROPRIO = 4


def frame_spec(sensors=("camera", "tactile", "proprio"), size=TINY, pads=1):
    spec = {}
    if "camera" in sensors:
        spec["camera"] = jax.ShapeDtypeStruct((size, size, 3), jnp.uint8)
    if "tactile" in sensors:
        spec["tactile"] = jax.ShapeDtypeStruct((size, size, pads), jnp.uint8)
        spec["contact"] = jax.ShapeDtypeStruct((), jnp.bool_)
    if "proprio" in sensors:
        spec["proprio"] = jax.ShapeDtypeStruct((PROPRIO,), jnp.float32)
    return spec


def random_batch(seed, spec, batch=BATCH, frame_stack=3, contact=None):
    """A replay-like batch of random stacked observations (NumPy: nothing to compile)."""
    rng = np.random.default_rng(seed)

    def obs():
        out = {}
        for name, s in spec.items():
            shape = (batch,) + s.shape[:-1] + (s.shape[-1] * frame_stack,) if s.shape else (batch,)
            if s.dtype == jnp.uint8:
                out[name] = rng.integers(0, 256, shape, dtype=np.uint8)
            elif s.dtype == jnp.bool_:
                out[name] = rng.random(shape) < 0.5 if contact is None else np.full(shape, contact)
            else:
                out[name] = rng.standard_normal(shape, dtype=np.float32)
        return out

    return jax.tree.map(
        jnp.asarray,
        {
            "obs": obs(),
            "action": rng.uniform(-1, 1, (batch, ACTION_SIZE)).astype(np.float32),
            "reward": rng.random(batch, dtype=np.float32),
            "discount": np.full((batch,), 0.99**3, np.float32),
            "next_obs": obs(),
        },
    )


@pytest.fixture(scope="session")
def make_spec():
    """frame_spec(sensors, size, pads) -> one env frame's spec."""
    return frame_spec


@pytest.fixture(scope="session")
def make_batch():
    """random_batch(seed, spec, batch, frame_stack, contact) -> a random replay-like batch."""
    return random_batch


@pytest.fixture(scope="session")
def tiny_spec():
    return frame_spec()


@pytest.fixture(scope="session")
def gated_state(tiny_spec):
    config = make_config("mp_drqv2_tac_gate")
    return jax.jit(lambda key: drqv2.init(key, config, tiny_spec, ACTION_SIZE))(jax.random.key(0))


@pytest.fixture(scope="session")
def jit_update():
    return jax.jit(drqv2.update)


@pytest.fixture(scope="session")
def jit_update_critic():
    return jax.jit(drqv2.update_critic)


@pytest.fixture(scope="session")
def jit_update_actor():
    return jax.jit(drqv2.update_actor)
