"""Frame-change measures of a randomisation, and the camera projection they rely on."""

import numpy as np
import pytest

from vtjax.render import camera as C
from vtjax.render import frame_change as F


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def test_project_inverts_camera_rays():
    h, w, fovy = 6, 8, 50.0
    dirs, _ = C.camera_rays(fovy, h, w)
    mat, pos = _rotation([0.3, -1.0, 0.5], 0.7), np.array([0.2, -0.4, 1.1])
    points = pos + 1.7 * np.asarray(dirs) @ mat.T
    rc = C.project(points, pos, mat, fovy, h, w)
    rows, cols = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    np.testing.assert_allclose(rc, np.stack([rows.ravel(), cols.ravel()], -1), atol=1e-4)
    assert np.all(np.isnan(C.project(pos + mat[:, 2], pos, mat, fovy, h, w)))  # behind the camera: NaN


def test_camera_pose_applies_offset_and_rotation_in_the_camera_frame():
    xmat, xpos = _rotation([1.0, 2.0, 0.5], 0.4), np.array([0.1, 0.2, 0.3])
    defaults = C.VisualParams(*([np.zeros(1)] * 13), cam_pos_offset=np.zeros((1, 3)), cam_rot=np.eye(3)[None],
                              cam_fovy=np.array([45.0]), background_rgb=np.zeros(3))
    pos, mat = C.camera_pose(defaults, xpos[None], xmat[None], 0)
    np.testing.assert_allclose(pos, xpos, atol=1e-6)
    np.testing.assert_allclose(mat, xmat, atol=1e-6)
    turn = _rotation([0, 1, 0], 0.1)
    moved = defaults.replace(cam_pos_offset=np.array([[0.0, 0.0, -0.5]]), cam_rot=turn[None])
    pos, mat = C.camera_pose(moved, xpos[None], xmat[None], 0)
    np.testing.assert_allclose(pos, xpos - 0.5 * xmat[:, 2], atol=1e-6)  # half a metre along the view
    np.testing.assert_allclose(mat, xmat @ turn, atol=1e-6)


def test_unchanged_frames_measure_zero():
    frames = np.random.default_rng(0).integers(0, 256, (3, 5, 7, 3), dtype=np.uint8)
    pose = (np.zeros((3, 3)), np.broadcast_to(np.eye(3), (3, 3, 3)), np.full(3, 45.0))
    point = np.array([[0.0, 0.0, -1.0]] * 3)
    m = F.frame_changes(frames, frames, point, pose, pose)
    for name in ("mean_abs_change", "brightness_change", "relative_brightness_change", "histogram_change",
                 "pixel_shift", "point_out_of_view"):
        np.testing.assert_allclose(m[name], 0.0, atol=1e-12, err_msg=name)


def test_brightness_near_black_and_histograms():
    grey = np.full((2, 4, 4, 3), 100, np.uint8)
    darker = grey - np.array([10, 90], np.uint8)[:, None, None, None]
    np.testing.assert_allclose(F.mean_abs_change(grey, darker), [10, 90])
    np.testing.assert_allclose(F.brightness(darker) - F.brightness(grey), [-10, -90])
    np.testing.assert_array_equal(F.near_black(darker), [False, True])
    # 100, 90 and 10 fall in three different 8-level bins.
    np.testing.assert_allclose(F.histogram_change(grey, darker), [1.0, 1.0])
    half = grey.copy()
    half[:, :2] = 200  # half the pixels move to another bin
    np.testing.assert_allclose(F.histogram_change(grey, half), [0.5, 0.5])
    with pytest.raises(ValueError, match=r"\[n, h, w, 3\]"):
        F.brightness(grey[..., 0])


def test_pixel_shift_of_a_small_turn():
    h = w = 84
    fovy, angle = 45.0, 0.05
    ref = (np.zeros((1, 3)), np.eye(3)[None], np.array([fovy]))
    turned = (np.zeros((1, 3)), _rotation([0, 1, 0], angle)[None], np.array([fovy]))
    focal = (h / 2) / np.tan(np.deg2rad(fovy) / 2)
    point = np.array([[0.0, 0.0, -2.0]])  # on the optical axis
    np.testing.assert_allclose(F.pixel_shift(point, ref, turned, h, w), focal * np.tan(angle), rtol=1e-6)
    assert not F.in_view(np.array([[5.0, 0.0, -1.0]]), ref, h, w)[0]


def test_summarize():
    s = F.summarize(np.arange(11.0))
    assert s == {"mean": 5.0, "std": pytest.approx(np.arange(11.0).std()), "p10": 1.0, "median": 5.0, "p90": 9.0}
