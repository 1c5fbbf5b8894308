"""experiments/videos.py: frame layout and GIF writing (no JAX compilation)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from .conftest import load_script

videos = load_script("videos")


def test_frame_puts_the_camera_beside_each_pad_scaled_up():
    camera = np.zeros((16, 16, 3), np.uint8)
    camera[..., 0] = 200
    tactile = np.zeros((16, 16, 2), np.uint8)
    tactile[4:8, 4:8, 1] = 255  # a press on the second pad
    frame = videos.compose_frame(camera, tactile, height=64)
    gap = videos.GAP
    assert frame.shape == (64 + 2 * gap, 3 * 64 + 4 * gap, 3)
    cam = frame[gap:gap + 64, gap:gap + 64]
    assert np.all(cam == camera[0, 0])
    pad0 = frame[gap:gap + 64, 2 * gap + 64:2 * gap + 128]
    pad1 = frame[gap:gap + 64, 3 * gap + 128:3 * gap + 192]
    lut = videos._colour_map()
    assert np.all(pad0 == lut[0])
    assert np.all(pad1[16:32, 16:32] == lut[255]) and np.all(pad1[:16] == lut[0])


def test_gif_has_one_frame_per_kept_step(tmp_path):
    rng = np.random.default_rng(0)
    camera = rng.integers(0, 255, (7, 16, 16, 3), dtype=np.uint8)
    tactile = rng.integers(0, 255, (7, 16, 16, 1), dtype=np.uint8)
    path = videos.write_gif(tmp_path / "sub" / "e.gif", camera, tactile, reward=np.ones(7), contact=np.ones(7, bool),
                            every=2, title="x")
    with Image.open(path) as gif:
        assert gif.n_frames == 4 and gif.info["duration"] == 100 and gif.info.get("loop") == 0
        assert gif.size == (2 * 192 + 3 * videos.GAP, 192 + 2 * videos.GAP + videos.CAPTION_H)
    assert not list(tmp_path.rglob("*.tmp"))
    with pytest.raises(ValueError, match="same T"):
        videos.write_gif(tmp_path / "bad.gif", camera, tactile[:3])
