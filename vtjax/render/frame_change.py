"""How much a randomisation changes camera frames: per-frame measures against a reference.

NumPy only, so the same numbers come from any renderer's frames (vtjax's, robosuite's).
Frames are ``uint8[n, h, w, 3]``; ``reference[i]`` is the same state as ``frames[i]`` without
randomisation. Camera poses are world positions ``[n, 3]``, orientations ``[n, 3, 3]``
(columns: camera x, y, z) and vertical fields of view ``[n]`` in degrees.
"""

from __future__ import annotations

import numpy as np

from vtjax.render.camera import project

# A frame whose mean level is under a tenth of full scale reads as black to the eye.
NEAR_BLACK_LEVEL = 25.5
HISTOGRAM_BINS = 32


def _float(frames) -> np.ndarray:
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"frames must be [n, h, w, 3], got shape {frames.shape}")
    return frames.astype(np.float64)


def brightness(frames) -> np.ndarray:
    """Mean level ``[n]`` over pixels and channels, 0-255."""
    return _float(frames).mean(axis=(1, 2, 3))


def mean_abs_change(reference, frames) -> np.ndarray:
    """Mean absolute pixel difference ``[n]``, 0-255."""
    return np.abs(_float(frames) - _float(reference)).mean(axis=(1, 2, 3))


def near_black(frames, level: float = NEAR_BLACK_LEVEL) -> np.ndarray:
    """bool ``[n]``: the frame's mean level is under ``level``."""
    return brightness(frames) < level


def histograms(frames, bins: int = HISTOGRAM_BINS) -> np.ndarray:
    """Per-channel colour histograms ``[n, 3, bins]``, each normalised to sum 1."""
    f = np.asarray(frames)
    _float(f)
    idx = (f.astype(np.int64) * bins) // 256
    n = f.shape[0]
    out = np.zeros((n, 3, bins))
    for c in range(3):
        flat = idx[..., c].reshape(n, -1) + bins * np.arange(n)[:, None]
        out[:, c] = np.bincount(flat.ravel(), minlength=n * bins).reshape(n, bins)
    return out / out.sum(-1, keepdims=True)


def histogram_change(reference, frames, bins: int = HISTOGRAM_BINS) -> np.ndarray:
    """Total-variation distance ``[n]`` between the colour histograms, mean over channels:
    0 = same colour distribution, 1 = no colour level in common."""
    return 0.5 * np.abs(histograms(frames, bins) - histograms(reference, bins)).sum(-1).mean(-1)


def histogram_shift(reference, frames) -> np.ndarray:
    """Earth mover's distance ``[n]`` (levels, 0-255) between the colour histograms, mean over
    channels: how far the levels moved, which a bin-overlap distance cannot tell apart once
    flat-shaded surfaces leave their bins."""
    a, b = (np.sort(_float(x).reshape(len(x), -1, 3), axis=1) for x in (np.asarray(reference), np.asarray(frames)))
    return np.abs(a - b).mean(axis=(1, 2))


def shift_sensitivity(frames) -> np.ndarray:
    """Mean absolute change ``[n]`` (0-255) when the image moves by one pixel (mean of the
    row and column neighbours): how much a small camera move can change this scene's pixels."""
    f = _float(frames)
    return 0.5 * (np.abs(np.diff(f, axis=1)).mean(axis=(1, 2, 3)) + np.abs(np.diff(f, axis=2)).mean(axis=(1, 2, 3)))


def _project(point, pose, height: int, width: int) -> np.ndarray:
    """Image positions ``[n, 2]`` of ``point[n, 3]`` under ``pose = (pos, mat, fovy_deg)``, in float64."""
    return project(np.asarray(point, np.float64), *(np.asarray(x, np.float64) for x in pose), height, width)


def _inside(rc, height: int, width: int) -> np.ndarray:
    inside = (rc[..., 0] >= 0) & (rc[..., 0] < height) & (rc[..., 1] >= 0) & (rc[..., 1] < width)
    return inside & np.all(np.isfinite(rc), axis=-1)


def pixel_shift(point, reference_pose, pose, height: int, width: int) -> np.ndarray:
    """Distance ``[n]`` (pixels) between where world points ``point[n, 3]`` appear with the
    reference camera pose and with the perturbed one; a pose is ``(pos, mat, fovy_deg)``."""
    return np.linalg.norm(_project(point, reference_pose, height, width) - _project(point, pose, height, width),
                          axis=-1)


def in_view(point, pose, height: int, width: int) -> np.ndarray:
    """bool ``[n]``: the point projects inside the image (and in front of the camera)."""
    return _inside(_project(point, pose, height, width), height, width)


def frame_changes(reference, frames, point, reference_pose, pose) -> dict[str, np.ndarray]:
    """Every per-frame measure by name (``[n]`` each) of ``frames`` against ``reference``."""
    h, w = np.asarray(frames).shape[1:3]
    b, b_ref = brightness(frames), brightness(reference)
    rc, rc_ref = _project(point, pose, h, w), _project(point, reference_pose, h, w)
    return {
        "mean_abs_change": mean_abs_change(reference, frames),
        "near_black": (b < NEAR_BLACK_LEVEL).astype(np.float64),
        "brightness_change": b - b_ref,
        "relative_brightness_change": b / np.maximum(b_ref, 1e-9) - 1.0,
        "histogram_change": histogram_change(reference, frames),
        "histogram_shift": histogram_shift(reference, frames),
        "pixel_shift": np.linalg.norm(rc - rc_ref, axis=-1),
        "point_out_of_view": (~_inside(rc, h, w)).astype(np.float64),
    }


def summarize(values) -> dict[str, float]:
    """mean, std and the 10th / 50th / 90th percentiles of one measure over frames."""
    v = np.asarray(values, np.float64)
    p10, p50, p90 = np.percentile(v, [10, 50, 90])
    return {"mean": float(v.mean()), "std": float(v.std()), "p10": float(p10), "median": float(p50),
            "p90": float(p90)}
