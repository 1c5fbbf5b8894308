"""vtjax.runs.videos: frame layout, GIF and mp4 writing (no JAX compilation)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from vtjax.runs import videos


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


def test_mp4_is_h264_with_one_frame_per_step(tmp_path):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    rng = np.random.default_rng(0)
    camera = rng.integers(0, 255, (6, 16, 16, 3), dtype=np.uint8)
    tactile = np.zeros((6, 16, 16, 1), np.uint8)
    tactile[3:, 4:12, 4:12] = 200
    contact = np.arange(6) >= 3
    path = videos.write_mp4(tmp_path / "sub" / "e.mp4", camera, tactile, reward=np.ones(6), contact=contact,
                            height=48, title="x")
    assert path.exists() and not list(tmp_path.rglob("*.tmp*"))
    reader = imageio_ffmpeg.read_frames(str(path))
    info = next(reader)
    assert info["codec"] == "h264" and info["fps"] == 20.0
    frames = list(reader)
    assert len(frames) == 6
    w, h = info["size"]
    expected = videos.mp4_frames(camera, tactile, np.ones(6), contact, height=48, title="x")
    assert (h, w) == expected.shape[1:3] and h % 2 == 0 and w % 2 == 0
    last = np.frombuffer(frames[-1], np.uint8).reshape(h, w, 3).astype(int)
    assert np.abs(last - expected[-1]).mean() < 8  # lossy, but the same picture


def test_mp4_frames_draw_the_contact_flag_and_return():
    camera = np.zeros((2, 16, 16, 3), np.uint8)
    tactile = np.zeros((2, 16, 16, 1), np.uint8)
    frames = videos.mp4_frames(camera, tactile, reward=np.array([0.0, 0.5]), contact=np.array([False, True]),
                               height=32)
    from vtjax.render import layout

    flag_y = layout.CAPTION_H + layout.GAP
    flag_x = layout.GAP * 3 + 64
    assert np.all(frames[0, flag_y, flag_x] == layout.CONTACT_OFF)
    assert np.all(frames[1, flag_y, flag_x] == layout.CONTACT_ON)
    assert not np.array_equal(frames[0, :layout.CAPTION_H], frames[1, :layout.CAPTION_H])  # the caption's return


def test_video_records_put_an_mp4_beside_each_gif(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    rng = np.random.default_rng(1)
    frames = {"camera": rng.integers(0, 255, (2, 3, 16, 16, 3), dtype=np.uint8),
              "tactile": np.zeros((2, 3, 16, 16, 1), np.uint8), "reward": np.ones((2, 3)),
              "contact": np.zeros((2, 3), bool), "return": np.array([3.0, 3.0])}
    records = videos.write_video_records(frames, tmp_path, "videos", prefix="same")
    assert [r["path"] for r in records] == ["videos/same_ep0.gif", "videos/same_ep1.gif"]
    assert [r["mp4"] for r in records] == ["videos/same_ep0.mp4", "videos/same_ep1.mp4"]
    assert all((tmp_path / r["mp4"]).stat().st_size > 0 for r in records)
