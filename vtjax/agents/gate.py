"""Tactile gating (paper IV-A): a hard gate on the tactile features from the contact signal."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def tactile_gate(features: jax.Array, contact: jax.Array) -> jax.Array:
    """features[..., F] * contact[...]: zero tactile features, and zero gradient, without contact.

    `contact` is the 0/1 contact signal (bool or float) of each sample. Multiplying by an
    exact 0 makes both the gated features and their gradient exactly 0, so a closed gate lets
    no tactile signal forward and no gradient back into the tactile encoder.
    """
    gate = jax.lax.stop_gradient(jnp.asarray(contact).astype(features.dtype))
    return features * gate[..., None]
