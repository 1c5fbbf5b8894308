"""Tactile imprints: depth seen from a pad's back plane, as an optical tactile sensor sees it.

A tactile pad is a thin box geom with half-sizes ``(ax, ay, az)``; its local +z is the
membrane normal, pointing out of the robot toward the object. A ``res x res`` grid of rays
starts on the pad's back plane (local z = -az, the face nearest the robot) and runs along
+z. With ``depth`` the distance to the nearest geom the pad can touch,

    imprint = h - clip(depth, 0, h)

where h is the membrane thickness measured from the back plane. With the default
``h = 2 az`` (the pad's full thickness) an object touching the pad's front face gives 0 and
one pressed into the pad gives its penetration depth; h means the object reached the back.

Image layout: row i, column j looks at the pad point
``x = -ax + (j + 0.5) 2 ax / res``, ``y = ay - (i + 0.5) 2 ay / res`` (pad frame): +x to the
right, +y up, i.e. the pad as seen from the object, facing the pad's front face. An odd
resolution puts a pixel on the pad centre. Rays sample the pad at pixel centres: a sharp
feature (an edge, a ridge) between two of them shows up only once it has pressed in by its
drop over half a pixel (84 px over 40 mm: 0.24 mm of a 45-degree ridge).

Defaults and why:
- ``membrane_m = 2 az``: imprint > 0 exactly when an object penetrates the pad's front
  face, which is when MuJoCo reports a contact with the pad (dist < 0). The paper leaves h
  open; public optical-tactile simulators use 4-10 mm membranes, and a 2 mm half-thick pad
  gives h = 4 mm.
- ``resolution = 84``: the paper's tactile images are 84 x 84.
- ``DEFAULT_CONTACT_THRESHOLD_M = 1e-4`` (0.1 mm, 2.5 % of a 4 mm membrane): far above the
  float32 ray error (about 1e-7 m at 1 m from the origin) so noise never triggers it, and
  below the steady penetration of MuJoCo's soft contacts under a light push (default solref
  gives of the order of 0.1-1 mm), so a real touch is not missed.
"""

from __future__ import annotations

from collections.abc import Iterable

import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from vtjax.render.raycast import DEFAULT_RAY_CHUNK, cast, rotate, sphere_may_hit
from vtjax.render.scene import SUPPORTED_TYPES, Scene, collision_geoms, scene_from_model

DEFAULT_RESOLUTION = 84
DEFAULT_CONTACT_THRESHOLD_M = 1e-4


@struct.dataclass
class TactileSensor:
    """Static description of one tactile pad (build with :func:`tactile_sensor`).

    Attributes:
        pad_geom: model geom id of the pad box.
        half_size: pad half-sizes ``(ax, ay, az)`` (m).
        membrane_m: membrane thickness h (m), measured from the back plane.
        resolution: image side in pixels.
        max_per_type: at most this many geoms per type tested per imprint (bounding-sphere
            culling around the pad); None = all.
        ray_chunk: rays cast per step (see ``raycast.cast``); None = all at once.
        scene: the geoms the pad can feel.
    """

    pad_geom: int = struct.field(pytree_node=False)
    half_size: tuple[float, float, float] = struct.field(pytree_node=False)
    membrane_m: float = struct.field(pytree_node=False)
    resolution: int = struct.field(pytree_node=False)
    max_per_type: int | None = struct.field(pytree_node=False)
    ray_chunk: int | None = struct.field(pytree_node=False)
    scene: Scene


def tactile_sensor(model: mujoco.MjModel, pad_geom: int | str, exclude_geoms: Iterable[int] = (),
                   membrane_m: float | None = None, resolution: int = DEFAULT_RESOLUTION,
                   collide_only: bool = True, max_per_type: int | None = None,
                   ray_chunk: int | None = DEFAULT_RAY_CHUNK) -> TactileSensor:
    """Builds a :class:`TactileSensor` for box geom ``pad_geom``.

    Args:
        model: the MuJoCo model.
        pad_geom: geom id or name of the pad (a box).
        exclude_geoms: geoms the pad never sees, e.g. ``subtree_geoms(model, robot_base)``
            so the robot's own links and the other finger do not show up.
        membrane_m: membrane thickness h (m); default the pad's thickness ``2 az``.
        resolution: image side (pixels).
        collide_only: feel only geoms MuJoCo lets collide with the pad (contype/conaffinity,
            not on the pad's body): visual-only geoms are not felt. False: every geom of a
            supported type not on the pad's body.
        max_per_type: enable bounding-sphere culling (see :class:`TactileSensor`), several
            times faster with many felt geoms (BENCHMARKS.md, "Numbers behind the code's choices");
            exact only while no more than that many geoms of one type reach into the pad's volume
            (count the table, the object and every protrusion of one type).
        ray_chunk: rays cast per step (see ``raycast.cast``).
    """
    if isinstance(pad_geom, str):
        name = pad_geom
        pad_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        if pad_geom < 0:
            raise ValueError(f"no geom named {name!r}")
    if int(model.geom_type[pad_geom]) != int(mujoco.mjtGeom.mjGEOM_BOX):
        raise ValueError("a tactile pad must be a box geom")
    if collide_only:
        felt = collision_geoms(model, pad_geom)
    else:
        body = np.asarray(model.geom_bodyid)
        felt = tuple(int(g) for g in range(model.ngeom)
                     if body[g] != body[pad_geom] and int(model.geom_type[g]) in SUPPORTED_TYPES)
    excluded = {int(g) for g in exclude_geoms} | {int(pad_geom)}
    felt = tuple(g for g in felt if g not in excluded)
    half = tuple(float(s) for s in model.geom_size[pad_geom])
    return TactileSensor(
        pad_geom=int(pad_geom),
        half_size=half,
        membrane_m=float(2.0 * half[2] if membrane_m is None else membrane_m),
        resolution=int(resolution),
        max_per_type=max_per_type,
        ray_chunk=ray_chunk,
        scene=scene_from_model(model, felt),
    )


def pad_rays(sensor: TactileSensor, pad_xpos, pad_xmat):
    """Ray origins ``[res * res, 3]`` on the pad's back plane and unit directions, world frame."""
    ax, ay, az = sensor.half_size
    res = sensor.resolution
    x = -ax + (jnp.arange(res, dtype=jnp.float32) + 0.5) * (2.0 * ax / res)
    y = ay - (jnp.arange(res, dtype=jnp.float32) + 0.5) * (2.0 * ay / res)
    xx, yy = jnp.meshgrid(x, y)
    local = jnp.stack([xx, yy, jnp.full_like(xx, -az)], axis=-1).reshape(-1, 3)
    origins = pad_xpos + rotate(pad_xmat, local)
    dirs = jnp.broadcast_to(pad_xmat[:, 2], origins.shape)
    return origins, dirs


def depth(sensor: TactileSensor, geom_xpos, geom_xmat):
    """``depth_m[res, res]``: distance from the back plane along +z to the nearest felt geom.

    Exact up to the membrane thickness h; a geom that cannot come within h of the back
    plane is not tested, so depths beyond h may read inf.
    """
    geom_xmat = jnp.reshape(jnp.asarray(geom_xmat, jnp.float32), (-1, 3, 3))
    geom_xpos = jnp.asarray(geom_xpos, jnp.float32)
    pad_pos, pad_mat = geom_xpos[sensor.pad_geom], geom_xmat[sensor.pad_geom]
    origins, dirs = pad_rays(sensor, pad_pos, pad_mat)
    ax, ay, az = sensor.half_size
    h = sensor.membrane_m
    # Sphere around the box of ray segments [0, h] that matter.
    center = pad_pos + pad_mat[:, 2] * (h / 2.0 - az)
    radius = float(np.sqrt(ax * ax + ay * ay + (h / 2.0) ** 2))
    # Geoms out of the segments' reach are skipped: the imprint clips their hits away anyway.
    may_hit = sphere_may_hit(sensor.scene, geom_xpos, geom_xmat, center, radius)
    hit = cast(sensor.scene, geom_xpos, geom_xmat, origins, dirs, cull=(center, radius),
               max_per_type=sensor.max_per_type, ray_chunk=sensor.ray_chunk, may_hit=may_hit)
    return hit.dist_m.reshape(sensor.resolution, sensor.resolution)


def imprint(sensor: TactileSensor, geom_xpos, geom_xmat):
    """``imprint_m[res, res]`` float32 in [0, h]: ``h - clip(depth, 0, h)`` (m); 0 = no contact.

    Args:
        sensor: from :func:`tactile_sensor`.
        geom_xpos: ``[ngeom, 3]`` geom positions (``data.geom_xpos``), m.
        geom_xmat: ``[ngeom, 3, 3]`` geom orientations (``data.geom_xmat``).
    """
    h = sensor.membrane_m
    return h - jnp.clip(depth(sensor, geom_xpos, geom_xmat), 0.0, h)


def contact_signal(imprint_m, threshold_m: float = DEFAULT_CONTACT_THRESHOLD_M):
    """Bool: any pixel of ``imprint_m[..., h, w]`` deeper than ``threshold_m`` (m)."""
    return jnp.any(imprint_m > threshold_m, axis=(-2, -1))


def to_uint8(imprint_m, membrane_m: float):
    """Imprint as a uint8 image: 0 = no contact, 255 = full membrane depth."""
    return jnp.round(jnp.clip(imprint_m / membrane_m, 0.0, 1.0) * 255.0).astype(jnp.uint8)
