"""Evaluation episodes as GIFs: the camera view beside the tactile imprint(s), scaled up.

    frames = rollout_frames(agent, env, reset_keys)        # deterministic policy, one compiled scan
    paths = write_gifs(frames, "runs/x/videos", prefix="same_seed0")

`rollout_frames` plays the agent's mean action, as `vtjax.train.evaluate` does, from the
reset keys it is given: with `vtjax.train.episode_keys(key, episodes)[:n]` of an evaluation's key,
the GIFs show the first n episodes of that evaluation. Each GIF frame holds the camera
image (what the agent sees, or a render at `camera_size`) and one imprint per tactile pad
(inferno colour map: black = no contact, yellow = the full 4 mm membrane), every image
scaled up with nearest-neighbour pixels, under a caption with the step, the return so far
and the contact flag. Used by `experiments/evaluate.py --videos N` and `experiments/run.py --videos N`,
which write an mp4 beside each GIF where imageio-ffmpeg is installed.

`write_mp4` / `write_mp4s` write the same episodes as H.264 mp4 (imageio-ffmpeg, which ships
its own ffmpeg), each frame `vtjax.render.notebook_frame`'s camera | imprint heat map(s) |
contact flag under a caption with the step and the return so far; `write_video_records`
writes both formats side by side.
"""

from __future__ import annotations

import importlib.util
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from vtjax import render
from vtjax._checks import check_positive_int
from vtjax.envs import panda
from vtjax.render import layout
from vtjax.train import rollout

TARGET_HEIGHT = 192  # pixels of each image in the GIF, at least (integer upscaling)
CAPTION_H = 14
GAP = 4


def _views(env, state, camera_size: int | None) -> tuple[jax.Array, jax.Array]:
    """(camera uint8[N, H, W, 3], tactile uint8[N, R, R, pads]) of a batch of states."""
    size = camera_size or env.image_size
    if "camera" in state.obs and size == env.image_size:
        cam = state.obs["camera"]
    else:
        cam = jax.vmap(lambda s: env.render(s, camera=env.camera_id, height=size, width=size)["rgb"])(state)
    if "tactile" in state.obs:
        tac = state.obs["tactile"]
    else:
        tac = jax.vmap(lambda s: jnp.moveaxis(render.to_uint8(env.imprints(s.data, s.info["sys"]), panda.MEMBRANE_H),
                                              0, -1))(state)
    return cam, tac


def _rollout(agent, env, reset_keys, camera_size):
    def observe(state):
        cam, tac = _views(env, state, camera_size)
        return {"camera": cam, "tactile": tac, "reward": state.reward, "contact": state.info["contact"]}

    start = jax.vmap(env.reset)(reset_keys)
    cam0, tac0 = _views(env, start, camera_size)
    state, steps = rollout(agent, env, start, observe)
    first = {"camera": cam0, "tactile": tac0, "reward": jnp.zeros_like(state.reward),
             "contact": jnp.zeros_like(state.info["contact"])}
    # [T + 1, N, ...] -> [N, T + 1, ...]
    seq = jax.tree.map(lambda a, b: jnp.swapaxes(jnp.concatenate([a[None], b]), 0, 1), first, steps)
    return {**seq, "return": state.metrics["return"], "success": state.metrics["success_any"],
            "contacts": state.metrics["contacts"]}


_COMPILED: dict = {}


def rollout_frames(agent, env, reset_keys: jax.Array, camera_size: int | None = None) -> dict:
    """Full episodes of `env` from `reset_keys` (one per episode) with the deterministic policy.

    Returns numpy arrays, episodes first: "camera" uint8[N, T+1, H, W, 3] and "tactile"
    uint8[N, T+1, R, R, pads] (the reset frame, then one per control step), "reward" and
    "contact" [N, T+1], and the episode totals "return", "success", "contacts" [N] (as
    `vtjax.train.evaluate` reports them). `camera_size` renders the camera at that side
    instead of the agent's image size.
    """
    fn = _COMPILED.get((id(env), camera_size))
    if fn is None:
        fn = _COMPILED[(id(env), camera_size)] = jax.jit(lambda a, k: _rollout(a, env, k, camera_size))
    return jax.device_get(fn(agent, reset_keys))


def _colour_map() -> np.ndarray:
    """uint8[256, 3]: matplotlib's inferno, or grey levels without matplotlib."""
    return layout.heat_map_lut()


def _upscale(img: np.ndarray, height: int) -> np.ndarray:
    return layout.upscale(img, height)


def compose_frame(camera: np.ndarray, tactile: np.ndarray, height: int = TARGET_HEIGHT) -> np.ndarray:
    """uint8[H', W', 3]: camera (upscaled) | one colour-mapped imprint per pad, on a grey strip."""
    panels = [_upscale(np.asarray(camera, np.uint8), height)]
    lut = _colour_map()
    for pad in range(tactile.shape[-1]):
        panels.append(_upscale(lut[np.asarray(tactile[..., pad], np.uint8)], height))
    h = max(p.shape[0] for p in panels)
    w = sum(p.shape[1] for p in panels) + GAP * (len(panels) + 1)
    out = np.full((h + GAP * 2, w, 3), 60, np.uint8)
    x = GAP
    for p in panels:
        out[GAP:GAP + p.shape[0], x:x + p.shape[1]] = p
        x += p.shape[1] + GAP
    return out


def _episode(camera, tactile, reward):
    """(camera, tactile, return so far per step or None) of one episode, its shapes checked."""
    camera, tactile = np.asarray(camera), np.asarray(tactile)
    if camera.shape[0] != tactile.shape[0] or camera.ndim != 4 or tactile.ndim != 4:
        raise ValueError(f"expected camera [T, H, W, 3] and tactile [T, R, R, pads] of the same T, got "
                         f"{camera.shape} and {tactile.shape}")
    return camera, tactile, (np.cumsum(np.asarray(reward, np.float64)) if reward is not None else None)


def _caption(title: str, t: int, returns) -> str:
    text = f"{title}  t={t}" if title else f"t={t}"
    return text + (f"  return {returns[t]:.2f}" if returns is not None else "")


def write_gif(path: str | pathlib.Path, camera: np.ndarray, tactile: np.ndarray, reward: np.ndarray | None = None,
              contact: np.ndarray | None = None, fps: float = 20.0, every: int = 1,
              height: int = TARGET_HEIGHT, title: str = "") -> pathlib.Path:
    """One episode's frames (camera [T, H, W, 3], tactile [T, R, R, pads]) as a looping GIF.

    `every` keeps every k-th frame (played at fps / k, so the GIF stays in real time at the
    env's 20 Hz with the default fps). Captions show `title`, the step, the return so far
    (from `reward`) and the contact flag. The file is written atomically.
    """
    from PIL import Image, ImageDraw

    check_positive_int(every, "every")
    camera, tactile, returns = _episode(camera, tactile, reward)
    images = []
    for t in range(0, camera.shape[0], every):
        body = compose_frame(camera[t], tactile[t], height)
        frame = np.full((body.shape[0] + CAPTION_H, body.shape[1], 3), 20, np.uint8)
        frame[CAPTION_H:] = body
        img = Image.fromarray(frame)
        text = _caption(title, t, returns)
        if contact is not None and bool(np.asarray(contact)[t]):
            text += "  contact"
        ImageDraw.Draw(img).text((GAP, 2), text, fill=(235, 235, 235))
        images.append(img.convert("P", palette=Image.Palette.ADAPTIVE, colors=255))
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], loop=0,
                   duration=max(20, int(round(1000.0 * every / fps))))
    tmp.replace(path)
    return path


def write_gifs(frames: dict, folder: str | pathlib.Path, prefix: str = "episode", **kwargs) -> list[pathlib.Path]:
    """Every episode of `rollout_frames`' output as `folder/<prefix>_ep<i>.gif`; the paths."""
    paths = []
    for i in range(np.asarray(frames["camera"]).shape[0]):
        title = f"{prefix} ep{i}"
        paths.append(write_gif(pathlib.Path(folder) / f"{prefix}_ep{i}.gif", frames["camera"][i], frames["tactile"][i],
                               reward=frames["reward"][i], contact=frames["contact"][i], title=title, **kwargs))
    return paths


def write_gif_records(frames: dict, root: str | pathlib.Path, folder: str, prefix: str) -> list[dict]:
    """`write_gifs` into root/folder; per GIF {"path" (relative to root), "episode", "return"},
    the record evaluate.py and run.py keep beside their evaluations."""
    root = pathlib.Path(root)
    paths = write_gifs(frames, root / folder, prefix=prefix)
    return [{"path": str(p.relative_to(root)), "episode": i, "return": float(frames["return"][i])}
            for i, p in enumerate(paths)]


def mp4_frames(camera: np.ndarray, tactile: np.ndarray, reward: np.ndarray | None = None,
               contact: np.ndarray | None = None, height: int = TARGET_HEIGHT, title: str = "") -> np.ndarray:
    """uint8[T, H, W, 3]: one `render.notebook_frame` per step (camera | heat maps | contact flag) with a
    caption of `title`, the step and the return so far, padded to even sides for H.264's yuv420p."""
    camera, tactile, returns = _episode(camera, tactile, reward)
    out = []
    for t in range(camera.shape[0]):
        text = _caption(title, t, returns)
        flag = bool(np.asarray(contact)[t]) if contact is not None else False
        out.append(render.notebook_frame(camera[t], tactile[t], flag, height=height, text=text))
    frames = np.stack(out)
    pad_h, pad_w = frames.shape[1] % 2, frames.shape[2] % 2
    return np.pad(frames, ((0, 0), (0, pad_h), (0, pad_w), (0, 0)), constant_values=layout.BACKGROUND)


def write_mp4(path: str | pathlib.Path, camera: np.ndarray, tactile: np.ndarray, reward: np.ndarray | None = None,
              contact: np.ndarray | None = None, fps: float = 20.0, height: int = TARGET_HEIGHT,
              title: str = "") -> pathlib.Path:
    """One episode as an H.264 mp4 (yuv420p, plays in browsers and slides), written atomically."""
    try:
        import imageio_ffmpeg
    except ImportError:
        raise RuntimeError("mp4 videos need imageio-ffmpeg: pip install imageio-ffmpeg (or vtjax[video])") from None
    frames = mp4_frames(camera, tactile, reward, contact, height, title)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.mp4")
    writer = imageio_ffmpeg.write_frames(str(tmp), (frames.shape[2], frames.shape[1]), fps=fps, codec="libx264",
                                         pix_fmt_out="yuv420p", macro_block_size=1, quality=None,
                                         output_params=["-crf", "18"], ffmpeg_log_level="error")
    writer.send(None)  # the generator's start
    for frame in frames:
        writer.send(np.ascontiguousarray(frame))
    writer.close()
    tmp.replace(path)
    return path


def write_mp4s(frames: dict, folder: str | pathlib.Path, prefix: str = "episode", **kwargs) -> list[pathlib.Path]:
    """Every episode of `rollout_frames`' output as `folder/<prefix>_ep<i>.mp4`; the paths."""
    return [write_mp4(pathlib.Path(folder) / f"{prefix}_ep{i}.mp4", frames["camera"][i], frames["tactile"][i],
                      reward=frames["reward"][i], contact=frames["contact"][i], title=f"{prefix} ep{i}", **kwargs)
            for i in range(np.asarray(frames["camera"]).shape[0])]


def has_mp4() -> bool:
    """Whether mp4s can be written: imageio-ffmpeg (the `video` extra) is installed."""
    return importlib.util.find_spec("imageio_ffmpeg") is not None


def write_video_records(frames: dict, root: str | pathlib.Path, folder: str, prefix: str,
                        mp4: bool = True) -> list[dict]:
    """`write_gif_records` plus, with `mp4`, each episode's mp4 beside its GIF ("mp4": the path
    relative to root)."""
    records = write_gif_records(frames, root, folder, prefix)
    if not mp4:
        return records
    root = pathlib.Path(root)
    for record, path in zip(records, write_mp4s(frames, root / folder, prefix=prefix)):
        record["mp4"] = str(path.relative_to(root))
    return records


__all__ = ["compose_frame", "has_mp4", "mp4_frames", "rollout_frames", "write_gif", "write_gif_records", "write_gifs",
           "write_mp4", "write_mp4s", "write_video_records"]
