"""Image augmentation (DrQ-v2 random shift) and visual degradation (camera dropout)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def random_shift(key: jax.Array, images: jax.Array, pad: int = 4) -> jax.Array:
    """DrQ-v2's RandomShiftsAug on images[B, H, W, C]: replicate-pad, then a random crop.

    Each sample gets its own integer shift (dy, dx), both uniform in [-pad, pad], applied to
    all its channels, so every stacked frame moves together. DrQ-v2 samples the shift with
    `grid_sample` on a pixel-aligned grid, which is exactly this integer crop of the padded
    image. The dtype is kept (uint8 in, uint8 out): no value is interpolated.
    """
    batch, height, width, channels = images.shape
    padded = jnp.pad(images, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    offsets = jax.random.randint(key, (batch, 2), 0, 2 * pad + 1)

    def crop(image, offset):
        return jax.lax.dynamic_slice(image, (offset[0], offset[1], 0), (height, width, channels))

    return jax.vmap(crop)(padded, offsets)


def camera_dropout(key: jax.Array, camera: jax.Array, p: float) -> jax.Array:
    """camera[B, ...] with each sample zeroed with probability p (paper IV-B, image dropout).

    Meant for the single camera frame of each training interaction, before it is frame-stacked
    and stored, the way an observation wrapper would remove it: the agent acts on, and later
    learns from, the degraded observation. Evaluation runs without it.
    """
    keep = jax.random.uniform(key, (camera.shape[0],)) >= p
    return jnp.where(keep.reshape((-1,) + (1,) * (camera.ndim - 1)), camera, jnp.zeros_like(camera))
