"""Host-side frame layout for notebooks and videos: camera | imprint heat map(s) | contact flag.

    frame = render.notebook_frame(state.obs["camera"], state.obs["tactile"], state.info["contact"])
    plt.imshow(frame)                                   # or mediapy.show_image(frame)

NumPy in and out (JAX arrays are fetched), so it runs outside jit on any frame the env made.
"""

from __future__ import annotations

import numpy as np

from vtjax._checks import is_int

GAP = 4  # pixels between panels
BACKGROUND = 60
CAPTION_H = 14
CONTACT_ON = np.array([60, 200, 90], np.uint8)  # green: a pad touches
CONTACT_OFF = np.array([35, 35, 35], np.uint8)

_INFERNO: np.ndarray | None = None


def heat_map_lut() -> np.ndarray:
    """uint8[256, 3]: matplotlib's inferno (black = no contact, yellow = full membrane), grey without it."""
    global _INFERNO
    if _INFERNO is None:
        try:
            from matplotlib import colormaps

            _INFERNO = (colormaps["inferno"](np.arange(256))[:, :3] * 255).round().astype(np.uint8)
        except ImportError:
            _INFERNO = np.repeat(np.arange(256, dtype=np.uint8)[:, None], 3, axis=1)
    return _INFERNO


def upscale(img: np.ndarray, height: int) -> np.ndarray:
    """Nearest-neighbour integer upscaling to at least `height` rows (pixels stay sharp)."""
    k = max(1, -(-height // img.shape[0]))
    return np.repeat(np.repeat(img, k, axis=0), k, axis=1)


def heat_map(tactile) -> list[np.ndarray]:
    """One uint8[R, R, 3] inferno image per pad of a uint8[R, R, pads] tactile observation."""
    tactile = np.asarray(tactile)
    if tactile.ndim != 3 or tactile.dtype != np.uint8:
        raise ValueError(f"tactile must be uint8[R, R, pads] (the env's observation), got {tactile.dtype}"
                         f"{list(tactile.shape)}")
    lut = heat_map_lut()
    return [lut[tactile[..., p]] for p in range(tactile.shape[-1])]


def side_by_side(panels: list[np.ndarray], gap: int = GAP) -> np.ndarray:
    """Panels (uint8[h, w, 3]) left to right on a grey strip, top-aligned."""
    h = max(p.shape[0] for p in panels)
    w = sum(p.shape[1] for p in panels) + gap * (len(panels) + 1)
    out = np.full((h + 2 * gap, w, 3), BACKGROUND, np.uint8)
    x = gap
    for p in panels:
        out[gap:gap + p.shape[0], x:x + p.shape[1]] = p
        x += p.shape[1] + gap
    return out


def caption(frame: np.ndarray, text: str) -> np.ndarray:
    """`frame` under a dark strip with `text` (Pillow's default font)."""
    from PIL import Image, ImageDraw

    out = np.full((frame.shape[0] + CAPTION_H, frame.shape[1], 3), 20, np.uint8)
    out[CAPTION_H:] = frame
    img = Image.fromarray(out)
    ImageDraw.Draw(img).text((GAP, 2), text, fill=(235, 235, 235))
    return np.asarray(img)


def notebook_frame(camera, tactile, contact, height: int = 192, text: str | None = None) -> np.ndarray:
    """uint8[H, W, 3]: camera (upscaled) | one imprint heat map per pad | a contact flag square.

    camera: uint8[h, w, 3] (obs["camera"] or env.render(...)["rgb"]); tactile: uint8[R, R, pads]
    (obs["tactile"]); contact: bool (info["contact"]), drawn green when a pad touches. `text`
    adds a caption strip above (e.g. the step and the return).
    """
    camera = np.asarray(camera)
    if camera.ndim != 3 or camera.shape[-1] != 3 or camera.dtype != np.uint8:
        raise ValueError(f"camera must be uint8[h, w, 3], got {camera.dtype}{list(camera.shape)}")
    if not is_int(height, 8):
        raise ValueError(f"height must be an integer number of pixels >= 8, got {height!r}")
    panels = [upscale(camera, height)] + [upscale(h, height) for h in heat_map(tactile)]
    side = max(8, panels[0].shape[0] // 4)
    flag = np.empty((side, side, 3), np.uint8)
    flag[...] = CONTACT_ON if bool(np.asarray(contact)) else CONTACT_OFF
    frame = side_by_side(panels + [flag])
    return caption(frame, text) if text is not None else frame


__all__ = ["caption", "heat_map", "heat_map_lut", "notebook_frame", "side_by_side", "upscale"]
