"""Shared fixtures for the render tests: the primitives scene, its MuJoCo state, poses."""

from typing import NamedTuple

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from .scenes import PRIMITIVES_XML


class Poses(NamedTuple):
    """The pose arrays the renderer reads from an ``mjx.Data`` (a pytree, so jit/vmap work)."""

    geom_xpos: jnp.ndarray
    geom_xmat: jnp.ndarray
    xpos: jnp.ndarray
    xmat: jnp.ndarray
    cam_xpos: jnp.ndarray
    cam_xmat: jnp.ndarray


def poses(data: mujoco.MjData) -> Poses:
    return Poses(*(jnp.asarray(np.array(getattr(data, f)), jnp.float32) for f in Poses._fields))


@pytest.fixture(scope="session")
def prim_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(PRIMITIVES_XML)


@pytest.fixture(scope="session")
def prim_data(prim_model) -> mujoco.MjData:
    data = mujoco.MjData(prim_model)
    mujoco.mj_forward(prim_model, data)
    return data
