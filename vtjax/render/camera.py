"""Pinhole camera images by ray casting: uint8 RGB and z-depth, jitted and vmap-able.

Conventions (MuJoCo's): a camera looks along its local -z with +y up and +x to the right;
``fovy`` is the vertical field of view in degrees; pixel (i, j) is row i from the top,
column j from the left, its ray through the pixel centre. Depth is z-depth, the distance
along the camera's viewing axis, which is what ``mujoco.Renderer`` returns with depth
rendering on; misses get ``inf`` (MuJoCo's renderer returns its far-clip distance).

Shading is OpenGL fixed-function style, as MuJoCo's renderer does it without shadows,
reflections, fog, textures or skybox: per light
``att * spot * (ambient * rgb + diffuse * rgb * max(n.l, 0) + specular_l * specular_g *
max(n.h, 0)^(128 shininess))`` summed with ``emission * rgb``, then clipped to [0, 1].
MuJoCo's headlight (a directional light along the camera axis, ``model.vis.headlight``)
is included. Misses get ``background_rgb``. Against ``mujoco.Renderer`` with shadows,
reflections, fog and skybox off, pixels showing the same geom differ by 3-4 levels of 255
on average (tests/render/test_camera.py).

Every appearance and camera quantity that domain randomisation changes sits in
:class:`VisualParams`, an explicit pytree argument (batched per environment under vmap).
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from vtjax.render.raycast import DEFAULT_RAY_CHUNK, batch_any, cast, cone_may_hit, map_chunks, rotate
from vtjax.render.scene import Scene, effective_rgba

LIGHT_SPOT = int(mujoco.mjtLightType.mjLIGHT_SPOT)
LIGHT_DIRECTIONAL = int(mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)

# mjvGeom defaults for a geom without material (mjv's setMaterial).
_NO_MATERIAL_SPECULAR = 0.5
_NO_MATERIAL_SHININESS = 0.5

DEFAULT_BACKGROUND_RGB = (0.0, 0.0, 0.0)
# Side of the square pixel tiles the camera casts at a time (see render_camera); 84 = 7 x 12.
# Smaller tiles cull tighter and cost more steps: 12 was the fastest at batch 128 (BENCHMARKS.md).
DEFAULT_TILE = 12


@struct.dataclass
class VisualParams:
    """Per-episode appearance, lights and camera perturbations (all arrays; vmap-able).

    Attributes:
        geom_rgb: ``[ngeom, 3]`` colour in [0, 1].
        geom_emission, geom_specular, geom_shininess: ``[ngeom]`` material terms (MuJoCo's).
        light_pos: ``[nlight, 3]`` position in the light's body frame (m), like ``model.light_pos``.
        light_dir: ``[nlight, 3]`` direction in the light's body frame, like ``model.light_dir``.
        light_ambient, light_diffuse, light_specular: ``[nlight, 3]`` colours.
        light_active: ``[nlight]`` 1.0 on, 0.0 off.
        headlight_ambient, headlight_diffuse, headlight_specular: ``[3]``; zeros turn it off.
        cam_pos_offset: ``[ncam, 3]`` added to the camera position, camera frame (m).
        cam_rot: ``[ncam, 3, 3]`` rotation applied in the camera frame
            (``cam_xmat @ cam_rot``); identity = unperturbed.
        cam_fovy: ``[ncam]`` vertical field of view (degrees).
        background_rgb: ``[3]`` colour of rays that hit nothing.
    """

    geom_rgb: jnp.ndarray
    geom_emission: jnp.ndarray
    geom_specular: jnp.ndarray
    geom_shininess: jnp.ndarray
    light_pos: jnp.ndarray
    light_dir: jnp.ndarray
    light_ambient: jnp.ndarray
    light_diffuse: jnp.ndarray
    light_specular: jnp.ndarray
    light_active: jnp.ndarray
    headlight_ambient: jnp.ndarray
    headlight_diffuse: jnp.ndarray
    headlight_specular: jnp.ndarray
    cam_pos_offset: jnp.ndarray
    cam_rot: jnp.ndarray
    cam_fovy: jnp.ndarray
    background_rgb: jnp.ndarray


@struct.dataclass
class Lights:
    """Static light description (what domain randomisation never changes)."""

    light_type: tuple[int, ...] = struct.field(pytree_node=False)
    bodyid: jnp.ndarray  # [nlight] int32
    cutoff_deg: jnp.ndarray  # [nlight]
    exponent: jnp.ndarray  # [nlight]
    attenuation: jnp.ndarray  # [nlight, 3] constant, linear, quadratic


@struct.dataclass
class CameraImage:
    """One rendered view.

    Attributes:
        rgb: ``[h, w, 3]`` uint8.
        depth_m: ``[h, w]`` float32 z-depth (m), inf where no geom was hit.
        geom_id: ``[h, w]`` int32 model geom id seen at each pixel, -1 where none.
    """

    rgb: jnp.ndarray
    depth_m: jnp.ndarray
    geom_id: jnp.ndarray


def default_visual_params(model: mujoco.MjModel, background_rgb=DEFAULT_BACKGROUND_RGB) -> VisualParams:
    """The model's own appearance, lights and cameras: rendering with these is 'DR off'."""
    f32 = lambda x: jnp.asarray(np.asarray(x, np.float32))  # noqa: E731
    matid = np.asarray(model.geom_matid)
    has_mat = matid >= 0
    mat = np.where(has_mat, matid, 0)

    def pick(mat_values, default):
        """Per-geom material value, ``default`` for geoms without a material."""
        return np.where(has_mat, np.asarray(mat_values)[mat] if model.nmat else default, default)

    hl = model.vis.headlight
    hl_on = float(hl.active != 0)
    ncam = model.ncam
    return VisualParams(
        geom_rgb=f32(effective_rgba(model)[:, :3]),
        geom_emission=f32(pick(model.mat_emission, 0.0)),
        geom_specular=f32(pick(model.mat_specular, _NO_MATERIAL_SPECULAR)),
        geom_shininess=f32(pick(model.mat_shininess, _NO_MATERIAL_SHININESS)),
        light_pos=f32(np.reshape(model.light_pos, (-1, 3))),
        light_dir=f32(np.reshape(model.light_dir, (-1, 3))),
        light_ambient=f32(np.reshape(model.light_ambient, (-1, 3))),
        light_diffuse=f32(np.reshape(model.light_diffuse, (-1, 3))),
        light_specular=f32(np.reshape(model.light_specular, (-1, 3))),
        light_active=f32(np.asarray(model.light_active) != 0),
        headlight_ambient=f32(np.asarray(hl.ambient) * hl_on),
        headlight_diffuse=f32(np.asarray(hl.diffuse) * hl_on),
        headlight_specular=f32(np.asarray(hl.specular) * hl_on),
        cam_pos_offset=f32(np.zeros((ncam, 3))),
        cam_rot=f32(np.tile(np.eye(3), (ncam, 1, 1))),
        cam_fovy=f32(model.cam_fovy),
        background_rgb=f32(background_rgb),
    )


def lights_from_model(model: mujoco.MjModel) -> Lights:
    """Static light data. Lights are treated as fixed to their body (light mode 'fixed').

    MJX does not compute ``light_xpos`` / ``light_xdir``, so :func:`light_world` places lights
    from their body pose; tracking modes (track, trackcom, target*) on a moving body would
    need MuJoCo's camera-light kinematics and are rendered as if fixed (warned here).
    """
    moving = (np.asarray(model.light_mode) != int(mujoco.mjtCamLight.mjCAMLIGHT_FIXED)) & (
        np.asarray(model.light_bodyid) != 0)
    if moving.any():
        warnings.warn(f"lights {np.flatnonzero(moving).tolist()} use a tracking mode; rendered as fixed to their body")
    return Lights(
        light_type=tuple(int(t) for t in np.asarray(model.light_type)),
        bodyid=jnp.asarray(model.light_bodyid, jnp.int32),
        cutoff_deg=jnp.asarray(model.light_cutoff, jnp.float32),
        exponent=jnp.asarray(model.light_exponent, jnp.float32),
        attenuation=jnp.asarray(np.reshape(model.light_attenuation, (-1, 3)), jnp.float32),
    )


def camera_rays(fovy_deg, height: int, width: int):
    """Unit ray directions in the camera frame, ``[h * w, 3]``, and ``z_per_t[h * w]``.

    ``z_per_t`` converts distance along a ray into z-depth (cosine to the optical axis).
    """
    tan_half = jnp.tan(jnp.deg2rad(fovy_deg) / 2.0)
    y = (1.0 - 2.0 * (jnp.arange(height, dtype=jnp.float32) + 0.5) / height) * tan_half
    x = (2.0 * (jnp.arange(width, dtype=jnp.float32) + 0.5) / width - 1.0) * tan_half * (width / height)
    xx, yy = jnp.meshgrid(x, y)
    d = jnp.stack([xx, yy, -jnp.ones_like(xx)], axis=-1).reshape(-1, 3)
    norm = jnp.linalg.norm(d, axis=-1)
    return d / norm[:, None], 1.0 / norm


def light_world(lights: Lights, params: VisualParams, xpos, xmat):
    """World light positions ``[nlight, 3]`` (m) and unit directions ``[nlight, 3]``.

    ``xpos[nbody, 3]``, ``xmat[nbody, 3, 3]`` are body poses (``data.xpos``, ``data.xmat``).
    """
    xmat = jnp.reshape(jnp.asarray(xmat, jnp.float32), (-1, 3, 3))[lights.bodyid]
    pos = jnp.asarray(xpos, jnp.float32)[lights.bodyid] + rotate(xmat, params.light_pos)
    direction = rotate(xmat, params.light_dir)
    direction = direction / jnp.maximum(jnp.linalg.norm(direction, axis=-1, keepdims=True), 1e-12)
    return pos, direction


def _phong(normal, to_light, to_eye, rgb, specular, shininess, amb, dif, spe, with_specular: bool = True):
    n_dot_l = jnp.sum(normal * to_light, -1, keepdims=True)
    lit = amb * rgb + dif * rgb * jnp.maximum(n_dot_l, 0.0)
    if not with_specular:
        return lit
    half = to_light + to_eye
    half = half / jnp.maximum(jnp.linalg.norm(half, axis=-1, keepdims=True), 1e-12)
    n_dot_h = jnp.maximum(jnp.sum(normal * half, -1, keepdims=True), 0.0)
    spec = jnp.where(n_dot_l > 0, n_dot_h ** (128.0 * shininess[:, None]), 0.0) * specular[:, None]
    return lit + spe * spec


def shade(lights: Lights, params: VisualParams, hit_point, normal, geom_id, view_dir, light_xpos, light_xdir,
          cam_forward):
    """Linear RGB ``[n, 3]`` (unclipped) of hits.

    ``hit_point, normal, view_dir [n, 3]`` world frame (``view_dir`` = ray direction),
    ``geom_id [n]``, ``light_xpos, light_xdir [nlight, 3]`` from :func:`light_world`,
    ``cam_forward [3]`` the camera's viewing direction (the headlight's direction).
    """
    gid = jnp.maximum(geom_id, 0)
    rgb = params.geom_rgb[gid]
    specular, shininess = params.geom_specular[gid], params.geom_shininess[gid]
    to_eye = -view_dir
    # Two-sided lighting: a face seen from behind is lit as if it faced the camera.
    normal = jnp.where(jnp.sum(normal * to_eye, -1, keepdims=True) < 0, -normal, normal)
    color = params.geom_emission[gid][:, None] * rgb
    color += _phong(normal, -cam_forward[None], to_eye, rgb, specular, shininess,
                    params.headlight_ambient, params.headlight_diffuse, params.headlight_specular)
    for i, light_type in enumerate(lights.light_type):
        if light_type == LIGHT_DIRECTIONAL:
            to_light = jnp.broadcast_to(-light_xdir[i], hit_point.shape)
            factor = jnp.ones(hit_point.shape[:1] + (1,))
        else:
            offset = light_xpos[i] - hit_point
            dist = jnp.linalg.norm(offset, axis=-1, keepdims=True)
            to_light = offset / jnp.maximum(dist, 1e-12)
            att = lights.attenuation[i]
            factor = 1.0 / jnp.maximum(att[0] + att[1] * dist + att[2] * dist * dist, 1e-12)
            if light_type == LIGHT_SPOT:
                cos = jnp.sum(-to_light * light_xdir[i], -1, keepdims=True)
                in_cone = cos >= jnp.cos(jnp.deg2rad(lights.cutoff_deg[i]))
                factor *= jnp.where(in_cone, jnp.maximum(cos, 0.0) ** lights.exponent[i], 0.0)
        terms = (normal, to_light, to_eye, rgb, specular, shininess, params.light_ambient[i],
                 params.light_diffuse[i], params.light_specular[i])
        # A light with no specular colour in any env of the batch skips the highlight's power.
        contrib = jax.lax.cond(batch_any(jnp.any(params.light_specular[i] != 0)),
                               lambda t: _phong(*t), lambda t: _phong(*t, with_specular=False), terms)
        color += params.light_active[i] * factor * contrib
    return color


def camera_pose(params: VisualParams, cam_xpos, cam_xmat, camera: int):
    """World position ``[3]`` and orientation ``[3, 3]`` (columns: camera x, y, z) of camera
    ``camera`` with this episode's perturbation (``cam_pos_offset``, ``cam_rot``) applied."""
    xmat = jnp.reshape(jnp.asarray(cam_xmat, jnp.float32), (-1, 3, 3))[camera]
    pos = jnp.asarray(cam_xpos, jnp.float32)[camera] + xmat @ params.cam_pos_offset[camera]
    return pos, xmat @ params.cam_rot[camera]


def project(point, cam_pos, cam_mat, fovy_deg, height: int, width: int):
    """Image position ``[..., 2]`` (row, column; continuous, pixel centres at i + 0.5) of world
    points ``point[..., 3]`` seen by a pinhole camera at ``cam_pos[..., 3]`` with orientation
    ``cam_mat[..., 3, 3]`` and vertical field of view ``fovy_deg[...]``; the inverse of
    :func:`camera_rays`. Points behind the camera get NaN. NumPy or JAX arrays."""
    xp = jnp if any(isinstance(a, jnp.ndarray) for a in (point, cam_pos, cam_mat, fovy_deg)) else np
    local = xp.einsum("...ji,...j->...i", cam_mat, xp.asarray(point) - cam_pos)
    depth = -local[..., 2]
    focal = (height / 2.0) / xp.tan(xp.deg2rad(fovy_deg) / 2.0)
    depth = xp.where(depth > 0, depth, xp.nan)
    col = width / 2.0 + focal * local[..., 0] / depth
    row = height / 2.0 - focal * local[..., 1] / depth
    return xp.stack([row, col], axis=-1)


def tile_order(height: int, width: int, tile: int) -> tuple[np.ndarray, np.ndarray]:
    """Static pixel orders: ``order`` lists the pixels tile by tile (``tile x tile`` squares,
    row-major; edge tiles repeat their last row / column), ``inverse[p]`` is pixel p's place."""
    rows, cols = -(-height // tile), -(-width // tile)
    r = np.minimum(np.arange(rows * tile), height - 1).reshape(rows, 1, tile, 1)
    c = np.minimum(np.arange(cols * tile), width - 1).reshape(1, cols, 1, tile)
    order = np.broadcast_to(r * width + c, (rows, cols, tile, tile)).reshape(-1)
    inverse = np.zeros(height * width, np.int32)
    inverse[order[::-1]] = np.arange(order.size - 1, -1, -1, dtype=np.int32)  # first occurrence wins
    return order.astype(np.int32), inverse


def render_camera(scene: Scene, lights: Lights, params: VisualParams, geom_xpos, geom_xmat, xpos, xmat,
                  cam_xpos, cam_xmat, camera: int, height: int, width: int, geom_mask=None,
                  ray_chunk: int | None = DEFAULT_RAY_CHUNK, tile: int | None = DEFAULT_TILE) -> CameraImage:
    """Renders camera ``camera`` from explicit pose arrays (see :func:`render`).

    Args:
        geom_xpos, geom_xmat: ``[ngeom, 3]``, ``[ngeom, 3, 3]`` geom poses (world).
        xpos, xmat: ``[nbody, 3]``, ``[nbody, 3, 3]`` body poses (for lights on bodies).
        cam_xpos, cam_xmat: ``[ncam, 3]``, ``[ncam, 3, 3]`` camera poses (world).
        camera, height, width: static ints.
        geom_mask: optional ``[ngeom]`` bool visibility mask.
        ray_chunk: rays cast per step without ``tile`` (static; None = all at once, best on a GPU).
        tile: static; cast the image in ``tile x tile`` squares, each against only the geoms
            whose bounding spheres its rays may reach (``raycast.cone_may_hit``): the same
            image for less work on a CPU. None: ``ray_chunk`` rows at a time, every geom.
    """
    cam_pos, cam_mat = camera_pose(params, cam_xpos, cam_xmat, camera)
    d_cam, z_per_t = camera_rays(params.cam_fovy[camera], height, width)
    light_xpos, light_xdir = light_world(lights, params, xpos, xmat)

    def trace(dirs):
        may_hit = None if tile is None else cone_may_hit(scene, geom_xpos, cam_pos, dirs)
        hit = cast(scene, geom_xpos, geom_xmat, cam_pos, dirs, geom_mask=geom_mask, may_hit=may_hit)
        found = hit.geom_id >= 0
        point = cam_pos + jnp.where(found, hit.dist_m, 0.0)[:, None] * dirs
        color = shade(lights, params, point, hit.normal, hit.geom_id, dirs, light_xpos, light_xdir, -cam_mat[:, 2])
        color = jnp.where(found[:, None], color, params.background_rgb[None])
        return jnp.round(jnp.clip(color, 0.0, 1.0) * 255.0).astype(jnp.uint8), hit.dist_m, hit.geom_id

    dirs = rotate(cam_mat, d_cam)
    # Shading runs inside the chunks too, so no full-image temporaries are built.
    if tile is None:
        rgb, dist_m, geom_id = map_chunks(trace, ray_chunk or d_cam.shape[0], dirs)
    else:
        order, inverse = tile_order(height, width, tile)
        tiled = map_chunks(trace, tile * tile, dirs[order])
        rgb, dist_m, geom_id = (x[inverse] for x in tiled)
    return CameraImage(
        rgb=rgb.reshape(height, width, 3),
        depth_m=(dist_m * z_per_t).reshape(height, width),
        geom_id=geom_id.reshape(height, width),
    )


def render(scene: Scene, lights: Lights, params: VisualParams, data, camera: int, height: int, width: int,
           geom_mask=None, ray_chunk: int | None = DEFAULT_RAY_CHUNK, tile: int | None = DEFAULT_TILE) -> CameraImage:
    """Renders camera ``camera`` (static id) of ``data``.

    ``data`` is anything with ``geom_xpos, geom_xmat, xpos, xmat, cam_xpos, cam_xmat``: an
    ``mjx.Data`` (a pytree, so jit and vmap work), or a ``mujoco.MjData`` outside jit.

    Returns a :class:`CameraImage`: ``rgb[h, w, 3]`` uint8, ``depth_m[h, w]`` z-depth (m),
    ``geom_id[h, w]``. Batch with ``jax.vmap(render, in_axes=(None, None, 0, 0, None, None, None))``
    (or ``params`` unbatched with ``None``).
    """
    return render_camera(scene, lights, params, data.geom_xpos, data.geom_xmat, data.xpos, data.xmat,
                         data.cam_xpos, data.cam_xmat, camera, height, width, geom_mask=geom_mask,
                         ray_chunk=ray_chunk, tile=tile)
