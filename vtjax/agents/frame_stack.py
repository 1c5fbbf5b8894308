"""Frame stacking: from single env frames to the agent's observation.

A *frame* is a dict of one step's fields, each with leading batch axes:

* ``"camera"``: uint8[..., H, W, 3], ``"tactile"``: uint8[..., H, W, n_pads] (images),
* ``"proprio"``: float32[..., P],
* ``"contact"``: bool[...], the tactile contact signal (the gate input).

The agent sees the last `num_frames` frames (DrQ-v2: 3), oldest first: images concatenated on
the channel axis (camera 9 channels = 3 frames x RGB), proprio concatenated, and contact
OR-ed over the stack, so the gate is open whenever the stacked tactile input holds an imprint.
At an episode's first step the first frame is repeated, as DrQ-v2's FrameStack does at reset.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from vtjax.config import IMAGE_SENSORS


def stack_frames(frames: dict) -> dict:
    """frames[key][..., S, *shape] (oldest first) -> the agent's stacked observation."""
    obs = {}
    for key, value in frames.items():
        if key in IMAGE_SENSORS:
            value = jnp.moveaxis(value, -4, -2)  # [..., S, H, W, C] -> [..., H, W, S, C]
            obs[key] = value.reshape(value.shape[:-2] + (-1,))
        elif key == "contact":
            obs[key] = jnp.any(value, axis=-1)
        else:
            obs[key] = value.reshape(value.shape[:-2] + (-1,))
    return obs


def init(frame: dict, num_frames: int = 3) -> dict:
    """A stack of `num_frames` copies of the first frame: dict of [N, S, *shape]."""
    return jax.tree.map(lambda x: jnp.repeat(x[:, None], num_frames, axis=1), frame)


def push(frames: dict, frame: dict, first: jax.Array) -> dict:
    """Drops the oldest frame and appends `frame`; where first[N], restarts from `frame`."""

    def push_one(stack, new):
        shifted = jnp.concatenate([stack[:, 1:], new[:, None]], axis=1)
        restarted = jnp.repeat(new[:, None], stack.shape[1], axis=1)
        return jnp.where(first.reshape((-1,) + (1,) * (stack.ndim - 1)), restarted, shifted)

    return jax.tree.map(push_one, frames, frame)
