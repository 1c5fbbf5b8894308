"""vtjax.render.notebook_frame: camera | imprint heat map per pad | contact flag (NumPy, no compilation)."""

import numpy as np
import pytest

from vtjax import render
from vtjax.render import layout


def test_notebook_frame_lays_out_camera_heat_maps_and_flag():
    camera = np.full((16, 16, 3), 200, np.uint8)
    tactile = np.zeros((16, 16, 2), np.uint8)
    tactile[:8, :8, 1] = 255
    frame = render.notebook_frame(camera, tactile, contact=True, height=32)
    g = layout.GAP
    assert frame.dtype == np.uint8 and frame.shape == (32 + 2 * g, 3 * 32 + 8 + 5 * g, 3)
    assert np.all(frame[g:g + 32, g:g + 32] == 200)
    lut = layout.heat_map_lut()
    pad1 = frame[g:g + 32, 3 * g + 64:3 * g + 96]
    assert np.all(pad1[:16, :16] == lut[255]) and np.all(pad1[16:, 16:] == lut[0])
    flag = frame[g:g + 8, 4 * g + 96:4 * g + 104]
    assert np.all(flag == layout.CONTACT_ON)
    off = render.notebook_frame(camera, tactile, contact=np.bool_(False), height=32)
    assert np.all(off[g:g + 8, 4 * g + 96:4 * g + 104] == layout.CONTACT_OFF)


def test_notebook_frame_caption_and_jax_inputs():
    import jax.numpy as jnp

    frame = render.notebook_frame(jnp.zeros((16, 16, 3), jnp.uint8), jnp.zeros((16, 16, 1), jnp.uint8),
                                  jnp.array(False), height=16, text="return 1.00")
    assert frame.shape[0] == 16 + 2 * layout.GAP + layout.CAPTION_H
    assert frame[:layout.CAPTION_H].max() > 100  # the caption's text


def test_notebook_frame_refuses_bad_images():
    with pytest.raises(ValueError, match=r"camera must be uint8\[h, w, 3\]"):
        render.notebook_frame(np.zeros((16, 16), np.uint8), np.zeros((16, 16, 1), np.uint8), False)
    with pytest.raises(ValueError, match=r"tactile must be uint8\[R, R, pads\]"):
        render.notebook_frame(np.zeros((16, 16, 3), np.uint8), np.zeros((16, 16), np.float32), False)
