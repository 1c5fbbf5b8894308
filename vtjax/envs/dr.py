"""DR Dynamics: per-episode randomisation of the objects' physical properties.

A pure function of a key that returns model fields (full arrays, only object entries
changed); the env writes them into the MJX model each step, so a vmapped batch of
environments each has its own physics. The robot is never touched.

Perturbations are relative to the nominal value, uniform in [-ratio, +ratio], resampled from
the nominal model each episode (robosuite DynamicsModder defaults):
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

# field -> (ratio, what the field is indexed by)
DYNAMICS_RATIOS: dict[str, tuple[float, str]] = {
    "geom_friction": (0.1, "geom"),
    "geom_solref": (0.1, "geom"),
    "geom_solimp": (0.1, "geom"),
    "body_mass": (0.02, "body"),
    "body_inertia": (0.02, "body"),
    "dof_damping": (0.01, "dof"),
    "dof_frictionloss": (0.05, "dof"),
    "dof_armature": (0.01, "dof"),
}


def object_masks(m: mujoco.MjModel, object_bodies: Sequence[int]) -> dict[str, np.ndarray]:
    """bool masks over geoms, bodies and dofs that belong to the task's objects (`object_bodies`)."""
    bodies = np.zeros(m.nbody, bool)
    bodies[list(object_bodies)] = True
    return {
        "body": bodies,
        "geom": bodies[m.geom_bodyid],
        "dof": bodies[m.dof_bodyid] if m.nv else np.zeros(0, bool),
    }


def _perturb(key: jax.Array, nominal: np.ndarray, ratio: float, mask: np.ndarray) -> jax.Array:
    noise = jax.random.uniform(key, nominal.shape, minval=-ratio, maxval=ratio)
    mask = mask.reshape(mask.shape + (1,) * (nominal.ndim - 1))
    return jnp.asarray(nominal, jnp.float32) * (1.0 + jnp.where(mask, noise, 0.0))


def dr_dynamics(key: jax.Array, m: mujoco.MjModel, object_bodies: Sequence[int]) -> dict[str, jax.Array]:
    """Randomised copies of `m`'s DYNAMICS_RATIOS fields for one episode, the objects' entries only."""
    masks = object_masks(m, object_bodies)
    keys = jax.random.split(key, len(DYNAMICS_RATIOS))
    out = {}
    for k, (field, (ratio, axis)) in zip(keys, DYNAMICS_RATIOS.items()):
        out[field] = _perturb(k, np.asarray(getattr(m, field)), ratio, masks[axis])
    # solimp's d0, dmid live in (0, 1); the width stays positive.
    solimp = out["geom_solimp"]
    out["geom_solimp"] = solimp.at[:, :2].set(jnp.clip(solimp[:, :2], 1e-4, 0.9999))
    return out
