"""Analytic ray-primitive intersection, dense over rays x geoms, pure JAX.

Every primitive is a closed solid in its geom frame. ``_interval_<type>(o, d, size)``
returns the parameter interval ``[t_near, t_far]`` along ``o + t d`` (``d`` unit length)
inside the solid, empty (``t_near > t_far``) on a miss. A ray's distance to a solid is
``max(t_near, 0)`` when ``t_far >= 0``: the entry distance, or 0 when the origin is
already inside (a tactile ray starting inside an object sees it at depth 0).

Solids, in the geom frame (MuJoCo sizes):
- plane: the half-space z <= 0 (as MuJoCo's collisions treat it), limited to
  |x| <= size[0], |y| <= size[1] where those are > 0 (MuJoCo renders a plane of that
  extent); size 0 means infinite. A ray from above hits the front face, as in ``mj_ray``; a
  ray starting below the surface is inside (distance 0): a tactile pad pushed through a
  floor reads full depth, and a camera below a floor sees only the floor (MuJoCo's renderer
  would show the scene through the plane's back face).
- sphere (r), capsule (r, half-length), ellipsoid (3 radii), cylinder (r, half-length),
  box (3 half-sizes): the usual solids.
- mesh: the convex polytope ``normal . x <= offset`` of the mesh's faces (see Scene).

:func:`cast` computes each type group as one batched op over ``[n_rays, n_geoms_of_type]``,
takes the nearest hit, and evaluates the surface normal only at the winning geom.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct
from jax import custom_batching

from vtjax.render.scene import BOX, CAPSULE, CYLINDER, ELLIPSOID, MESH, PLANE, SPHERE, Scene

_EPS = 1e-9  # smaller |direction component| counts as parallel
# Rays per lax.map step in the renderers (84 * 84 = 6 chunks); see cast(ray_chunk=...).
DEFAULT_RAY_CHUNK = 1176
_INF = jnp.inf


@struct.dataclass
class Hit:
    """Nearest hit of each ray.

    Attributes:
        dist_m: ``[n]`` distance along the (unit) ray to the nearest solid, inf on a miss.
        geom_id: ``[n]`` int32 model geom id of that solid, -1 on a miss.
        normal: ``[n, 3]`` unit outward surface normal at the hit, world frame (zeros on a miss).
    """

    dist_m: jnp.ndarray
    geom_id: jnp.ndarray
    normal: jnp.ndarray


def rotate(m, v, transpose: bool = False):
    """``m @ v`` (``m^T @ v`` with ``transpose``) over the last axes, broadcasting the rest:
    m ``[..., 3, 3]``, v ``[..., 3]``. Three multiply-adds, because XLA CPU runs a contraction
    of 3 as a dot kernel of its own, where these fuse into the elementwise work around them."""
    cols = [m[..., j, :] if transpose else m[..., :, j] for j in range(3)]
    return cols[0] * v[..., 0:1] + cols[1] * v[..., 1:2] + cols[2] * v[..., 2:3]


def _safe(x):
    """x with |x| >= _EPS, keeping its sign (0 counts as positive)."""
    return jnp.where(jnp.abs(x) < _EPS, jnp.where(x < 0, -_EPS, _EPS), x)


def _slab(o, d, lo, hi):
    """Interval of t with lo <= o + t d <= hi, per component; d == 0 handled."""
    inv = 1.0 / _safe(d)
    t1, t2 = (lo - o) * inv, (hi - o) * inv
    t_near, t_far = jnp.minimum(t1, t2), jnp.maximum(t1, t2)
    parallel = jnp.abs(d) < _EPS
    inside = (o >= lo) & (o <= hi)
    t_near = jnp.where(parallel, jnp.where(inside, -_INF, _INF), t_near)
    t_far = jnp.where(parallel, jnp.where(inside, _INF, -_INF), t_far)
    return t_near, t_far


def _ball(o, d, r):
    """Interval inside |x| <= r along a unit ray.

    Uses the ray's closest approach ``q = o - (o.d) d`` (disc = r^2 - |q|^2) rather than
    ``(o.d)^2 - |o|^2 + r^2``, which cancels catastrophically for distant small spheres.
    """
    b = jnp.sum(o * d, -1)
    q = o - b[..., None] * d
    disc = r * r - jnp.sum(q * q, -1)
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    hit = disc >= 0
    return jnp.where(hit, -b - sq, _INF), jnp.where(hit, -b + sq, -_INF)


def _interval_plane(o, d, size):
    t0 = -o[..., 2] / _safe(d[..., 2])
    down = d[..., 2] < 0
    t_near = jnp.where(down, t0, -_INF)
    t_far = jnp.where(down, _INF, jnp.where(jnp.abs(d[..., 2]) < _EPS, jnp.where(o[..., 2] <= 0, _INF, -_INF), t0))
    # Finite extent: the entry point must lie on the rendered rectangle.
    p = o + jnp.maximum(t_near, 0.0)[..., None] * d
    inside_x = (size[..., 0] <= 0) | (jnp.abs(p[..., 0]) <= size[..., 0])
    inside_y = (size[..., 1] <= 0) | (jnp.abs(p[..., 1]) <= size[..., 1])
    t_near = jnp.where(inside_x & inside_y, t_near, _INF)
    return t_near, t_far


def _interval_sphere(o, d, size):
    return _ball(o, d, size[..., 0])


def _interval_ellipsoid(o, d, size):
    # Scale to the unit ball; distances there are |d / size| times those along the ray.
    ds = d / size
    scale = jnp.linalg.norm(ds, axis=-1)
    t_near, t_far = _ball(o / size, ds / scale[..., None], 1.0)
    return t_near / scale, t_far / scale


def _interval_infinite_cylinder(o, d, r):
    """Interval inside x^2 + y^2 <= r^2 (all t when the ray is parallel to z and inside)."""
    a = d[..., 0] ** 2 + d[..., 1] ** 2
    parallel = a < _EPS
    a_safe = jnp.where(parallel, 1.0, a)
    b = (o[..., 0] * d[..., 0] + o[..., 1] * d[..., 1]) / a_safe
    # Closest approach in the xy-plane, as in _ball.
    qx, qy = o[..., 0] - b * d[..., 0], o[..., 1] - b * d[..., 1]
    disc = r * r - qx * qx - qy * qy
    half = jnp.sqrt(jnp.maximum(disc, 0.0) / a_safe)
    hit = disc >= 0
    t_near, t_far = jnp.where(hit, -b - half, _INF), jnp.where(hit, -b + half, -_INF)
    inside = o[..., 0] ** 2 + o[..., 1] ** 2 <= r * r
    t_near = jnp.where(parallel, jnp.where(inside, -_INF, _INF), t_near)
    t_far = jnp.where(parallel, jnp.where(inside, _INF, -_INF), t_far)
    return t_near, t_far


def _interval_cylinder(o, d, size):
    r, h = size[..., 0], size[..., 1]
    s_near, s_far = _interval_infinite_cylinder(o, d, r)
    z_near, z_far = _slab(o[..., 2], d[..., 2], -h, h)
    return jnp.maximum(s_near, z_near), jnp.minimum(s_far, z_far)


def _interval_capsule(o, d, size):
    r, h = size[..., 0], size[..., 1]
    c_near, c_far = _interval_cylinder(o, d, size)
    pieces = [(c_near, c_far)]
    for sign in (-1.0, 1.0):
        pieces.append(_ball(o.at[..., 2].add(-sign * h), d, r))
    # A capsule is convex, so the union of its pieces' intervals along a line is an interval.
    t_near = jnp.min(jnp.stack([jnp.where(n <= f, n, _INF) for n, f in pieces]), axis=0)
    t_far = jnp.max(jnp.stack([jnp.where(n <= f, f, -_INF) for n, f in pieces]), axis=0)
    return t_near, t_far


def _capsule_entry(o, d, size):
    """Distance along unit rays to capsules their origins lie outside of, inf on a miss.

    The line enters a capsule where it enters the infinite cylinder if that point lies along
    the segment, else through the cap sphere on that side: one sphere per ray instead of two.
    """
    r, h = size[..., 0], size[..., 1]
    c_near, c_far = _interval_infinite_cylinder(o, d, r)
    z = o[..., 2] + c_near * d[..., 2]  # -inf * d_z only where the ray runs along the axis (|d_z| ~ 1)
    cap = jnp.clip(z, -h, h)
    b_near, b_far = _ball(jnp.broadcast_to(o, d.shape).at[..., 2].add(-cap), d, r)
    side = jnp.abs(z) <= h
    t_near = jnp.where(side, c_near, b_near)
    missed = (c_near > c_far) | (~side & (b_near > b_far))
    return jnp.where(missed | (t_near < 0), _INF, t_near)  # behind the origin: a miss, from outside


def _from_capsule_axis(p, size):
    """Points ``p[..., 3]`` (geom frame) less their nearest point of the capsule's segment."""
    return p.at[..., 2].add(-jnp.clip(p[..., 2], -size[..., 1], size[..., 1]))


def _inside_capsule(p, size):
    """bool: points ``p[..., 3]`` (geom frame) inside the capsule."""
    q = _from_capsule_axis(p, size)
    return jnp.sum(q * q, -1) <= size[..., 0] ** 2


def _interval_box(o, d, size):
    t_near, t_far = _slab(o, d, -size, size)
    return jnp.max(t_near, -1), jnp.min(t_far, -1)


def _interval_polytope(o, d, normals, offsets):
    """Interval inside ``normals . x <= offsets``; o, d ``[..., 3]``, normals ``[..., F, 3]``."""
    denom = jnp.sum(normals * d[..., None, :], -1)
    num = offsets - jnp.sum(normals * o[..., None, :], -1)
    t = num / _safe(denom)
    parallel = jnp.abs(denom) < _EPS
    t_near = jnp.max(jnp.where(~parallel & (denom < 0), t, -_INF), -1)
    t_far = jnp.min(jnp.where(~parallel & (denom > 0), t, _INF), -1)
    outside = jnp.any(parallel & (num < 0), -1)
    return jnp.where(outside, _INF, t_near), jnp.where(outside, -_INF, t_far)


def _normalize(v):
    return v / jnp.maximum(jnp.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _normal_plane(p, size):
    return jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0], p.dtype), p.shape)


def _normal_sphere(p, size):
    return _normalize(p)


def _normal_ellipsoid(p, size):
    return _normalize(p / (size * size))


def _normal_capsule(p, size):
    return _normalize(_from_capsule_axis(p, size))


def _normal_cylinder(p, size):
    r, h = size[..., 0], size[..., 1]
    rho = jnp.sqrt(p[..., 0] ** 2 + p[..., 1] ** 2)
    on_cap = jnp.abs(jnp.abs(p[..., 2]) - h) < jnp.abs(rho - r)
    side = _normalize(p.at[..., 2].set(0.0))
    cap = jnp.zeros_like(p).at[..., 2].set(jnp.where(p[..., 2] < 0, -1.0, 1.0))
    return jnp.where(on_cap[..., None], cap, side)


def _normal_box(p, size):
    axis = jnp.argmax(jnp.abs(p) - size, axis=-1)
    one_hot = jax.nn.one_hot(axis, 3, dtype=p.dtype)
    return one_hot * jnp.where(p < 0, -1.0, 1.0)


def _normal_polytope(p, normals, offsets):
    face = jnp.argmax(jnp.sum(normals * p[..., None, :], -1) - offsets, axis=-1)
    return jnp.take_along_axis(normals, face[..., None, None], axis=-2)[..., 0, :]


_INTERVAL = {PLANE: _interval_plane, SPHERE: _interval_sphere, CAPSULE: _interval_capsule,
             ELLIPSOID: _interval_ellipsoid, CYLINDER: _interval_cylinder, BOX: _interval_box}
_NORMAL = {PLANE: _normal_plane, SPHERE: _normal_sphere, CAPSULE: _normal_capsule,
           ELLIPSOID: _normal_ellipsoid, CYLINDER: _normal_cylinder, BOX: _normal_box}


def interval(geom_type: int, o_local, d_local, size=None, normals=None, offsets=None):
    """``(t_near, t_far)`` of rays ``o_local + t d_local`` (geom frame) through one solid type.

    Shapes broadcast: ``o_local, d_local [..., 3]``, ``size [..., 3]`` (or ``normals
    [..., F, 3]``, ``offsets [..., F]`` for meshes). Empty interval (``t_near > t_far``) on a miss.
    """
    if geom_type == MESH:
        return _interval_polytope(o_local, d_local, normals, offsets)
    return _INTERVAL[geom_type](o_local, d_local, size)


def distance(t_near, t_far):
    """Distance to the solid from an interval: entry distance, 0 if inside, inf on a miss."""
    hit = (t_far >= 0) & (t_near <= t_far)
    return jnp.where(hit, jnp.maximum(t_near, 0.0), _INF)


def map_chunks(fn, chunk: int, *rays):
    """``fn(*rays)`` computed ``chunk`` rows at a time with ``lax.map``; rows padded as needed.

    ``rays`` are ``[n, ...]`` arrays; ``fn`` returns a pytree of ``[chunk, ...]`` arrays.
    """
    n = rays[0].shape[0]
    if chunk >= n:
        return fn(*rays)
    k = -(-n // chunk)
    pad = k * chunk - n
    # Pad with copies of the last row: results are dropped, and stay finite.
    stacked = [jnp.concatenate([r, jnp.repeat(r[-1:], pad, axis=0)]).reshape((k, chunk) + r.shape[1:]) for r in rays]
    out = jax.lax.map(lambda xs: fn(*xs), stacked)
    return jax.tree.map(lambda x: x.reshape((k * chunk,) + x.shape[2:])[:n], out)


@custom_batching.custom_vmap
def batch_any(flags):
    """``flags`` unchanged; under ``vmap``, OR-ed over the batch and returned unbatched.

    What lets a vmapped renderer skip work with ``lax.cond``: a batched predicate would make
    the cond a select that runs both branches, a batch-wide one keeps it a branch.
    """
    return flags


@batch_any.def_vmap
def _batch_any_rule(axis_size, in_batched, flags):
    return (jnp.any(flags, axis=0) if in_batched[0] else flags), False


def sphere_may_hit(scene: Scene, geom_xpos, geom_xmat, center, radius):
    """``[ngeom]`` bool: the geom's bounding sphere (or a plane's half-space) reaches into the
    sphere ``(center, radius)``; False guarantees no point of the geom lies inside it."""
    geom_xpos = jnp.asarray(geom_xpos, jnp.float32)
    rbound = scene.geom_rbound
    gap = jnp.linalg.norm(geom_xpos - center, axis=-1) - rbound - radius
    # A plane's solid is z <= 0 in its frame: out of reach when the sphere is above it.
    normal = jnp.reshape(jnp.asarray(geom_xmat, jnp.float32), (-1, 3, 3))[:, :, 2]
    height = jnp.sum((center - geom_xpos) * normal, -1) - radius
    is_plane = jnp.asarray([i in scene.ids_of(PLANE) for i in range(scene.ngeom)])
    margin = 1e-6 + 1e-5 * (rbound + radius)  # float32 rounding of the distances
    return jnp.where(is_plane, height <= margin, gap <= margin)


def cone_may_hit(scene: Scene, geom_xpos, origin, dirs):
    """``[ngeom]`` bool: some ray ``origin + t dirs[i]`` (unit dirs, t >= 0) may reach the geom.

    Bounding sphere against the cone around the rays' mean direction that holds them all:
    a ray that reaches the sphere (angular radius b seen from the origin) lies within
    angle + b of the cone's axis. Planes (no bounding sphere) always may.
    """
    geom_xpos = jnp.asarray(geom_xpos, jnp.float32)
    axis = jnp.sum(dirs, 0)
    axis = axis / jnp.maximum(jnp.linalg.norm(axis), 1e-12)

    def angle(u, v):  # atan2 keeps small angles accurate where arccos of a dot would not
        return jnp.arctan2(jnp.linalg.norm(jnp.cross(u, v), axis=-1), jnp.sum(u * v, -1))

    # The widest ray from one arccos of the smallest dot, not an atan2 per ray: its float32
    # error stays under sqrt(2 * 2e-7) = 6e-4 rad, inside the 1e-3 rad margin below.
    cos_half = jnp.min(dirs[:, 0] * axis[0] + dirs[:, 1] * axis[1] + dirs[:, 2] * axis[2])
    half = jnp.arccos(jnp.clip(cos_half, -1.0, 1.0))
    v = geom_xpos - origin
    dist = jnp.linalg.norm(v, axis=-1)
    r = scene.geom_rbound * (1.0 + 1e-4) + 1e-6
    inside = dist <= r
    beta = jnp.arcsin(jnp.clip(r / jnp.maximum(dist, 1e-12), 0.0, 1.0))
    # 1e-3 rad covers the float32 error of the angles (a pixel at 84 px is about 1e-2 rad).
    near = angle(axis[None], v) <= half + beta + 1e-3
    return (scene.geom_rbound <= 0) | inside | near


def _group_candidates(scene: Scene, ids, geom_xpos, cull, max_per_type):
    """Indices (into ``ids``) of at most ``max_per_type`` geoms nearest the cull sphere."""
    if cull is None or max_per_type is None or len(ids) <= max_per_type:
        return None
    center, radius = cull
    ids_arr = jnp.asarray(ids)
    gap = jnp.linalg.norm(geom_xpos[ids_arr] - center, axis=-1) - scene.geom_rbound[ids_arr] - radius
    return jax.lax.top_k(-gap, max_per_type)[1]


def cast(scene: Scene, geom_xpos, geom_xmat, origins, dirs, geom_mask=None, cull=None, max_per_type=None,
         ray_chunk=None, may_hit=None) -> Hit:
    """Nearest hit of each ray against the scene's geoms.

    Args:
        scene: static geometry (which geoms, grouped by type).
        geom_xpos: ``[ngeom, 3]`` geom positions, world frame (m).
        geom_xmat: ``[ngeom, 3, 3]`` (or ``[ngeom, 9]``) geom orientations, world frame.
        origins: ``[n, 3]`` ray origins, world frame (m), or ``[3]``: one origin shared by all
            rays (a camera), transformed into each geom frame once instead of per ray.
        dirs: ``[n, 3]`` unit ray directions, world frame.
        geom_mask: optional ``[ngeom]`` bool, False hides a geom (a dynamic visibility mask).
        cull: optional ``(center[3], radius)`` sphere (m) that contains every ray segment of
            interest; with ``max_per_type`` only the ``max_per_type`` geoms of each type
            whose bounding spheres are nearest it are tested (planes always). Exact as long as
            no more than that many geoms of one type overlap the sphere.
        max_per_type: see ``cull``; static int.
        ray_chunk: static int; cast this many rays at a time (``lax.map`` over chunks) so the
            ``[rays, geoms]`` temporaries stay in cache, which is faster on a CPU (BENCHMARKS.md,
            "Numbers behind the code's choices"); None casts all rays at once (what a GPU wants).
        may_hit: optional ``[ngeom]`` bool, the same for every chunk: False promises that no
            ray reaches the geom (:func:`cone_may_hit`), or that its hits do not matter
            (:func:`sphere_may_hit` around the segments of interest). Such a geom reads as a
            miss, and a geom no environment of a vmapped batch may hit is not tested at all.

    Returns:
        :class:`Hit` with ``[n]`` distances (m), geom ids and ``[n, 3]`` world normals.
    """
    if ray_chunk is not None:
        if jnp.ndim(origins) == 1:
            return map_chunks(lambda d: cast(scene, geom_xpos, geom_xmat, origins, d, geom_mask, cull, max_per_type,
                                             may_hit=may_hit), ray_chunk, dirs)
        return map_chunks(lambda o, d: cast(scene, geom_xpos, geom_xmat, o, d, geom_mask, cull, max_per_type,
                                            may_hit=may_hit), ray_chunk, origins, dirs)
    geom_xpos = jnp.asarray(geom_xpos, jnp.float32)
    geom_xmat = jnp.reshape(jnp.asarray(geom_xmat, jnp.float32), (-1, 3, 3))
    origins = jnp.asarray(origins, jnp.float32)
    dirs = jnp.asarray(dirs, jnp.float32)
    n = dirs.shape[0]
    shared = origins.ndim == 1

    def group_best(geom_type, ids_arr, mesh_rows, slot_live):
        """Nearest hit among geoms ``ids_arr`` of one type (``slot_live`` False: skipped)."""
        pos, mat, size = geom_xpos[ids_arr], geom_xmat[ids_arr], scene.geom_size[ids_arr]
        if geom_type == MESH:
            normals, offsets = scene.mesh_normals[mesh_rows], scene.mesh_offsets[mesh_rows]
        # Rays into each geom's frame: x_local = R^T (x - p).
        if shared:  # [1, G, 3], broadcast against the rays
            o_l = rotate(mat, origins[None, :] - pos, transpose=True)[None]
        else:
            o_l = rotate(mat[None], origins[:, None, :] - pos[None], transpose=True)
        d_l = rotate(mat[None], dirs[:, None, :], transpose=True)
        if geom_type == MESH:
            t = distance(*_interval_polytope(o_l, d_l, normals[None], offsets[None]))
        elif geom_type == CAPSULE and shared:  # one origin: inside a capsule or not is known per geom
            t = jnp.where(_inside_capsule(o_l, size[None]), 0.0, _capsule_entry(o_l, d_l, size[None]))
        else:
            t = distance(*_INTERVAL[geom_type](o_l, d_l, size[None]))
        if geom_mask is not None:
            slot_live = jnp.asarray(geom_mask)[ids_arr] & (True if slot_live is None else slot_live)
        if slot_live is not None:
            t = jnp.where(slot_live[None], t, _INF)
        k = jnp.argmin(t, axis=1)
        rows = jnp.arange(n)
        t_k = t[rows, k]
        o_k = o_l[0, k] if shared else o_l[rows, k]
        p_l = o_k + jnp.where(jnp.isfinite(t_k), t_k, 0.0)[:, None] * d_l[rows, k]
        if geom_type == MESH:
            n_l = _normal_polytope(p_l, normals[k], offsets[k])
        else:
            n_l = _NORMAL[geom_type](p_l, size[k])
        n_w = rotate(mat[k], n_l)
        return t_k, ids_arr[k], n_w

    def no_hit():
        return jnp.full((n,), _INF), jnp.full((n,), -1, jnp.int32), jnp.zeros((n, 3))

    best = []  # per group: (dist[n], geom_id[n], normal_world[n, 3])
    for geom_type, ids in scene.groups:
        ids_arr = jnp.asarray(ids, jnp.int32)
        mesh_rows = jnp.arange(len(ids))
        pick = _group_candidates(scene, ids, geom_xpos, cull, max_per_type) if geom_type != PLANE else None
        if pick is not None:
            ids_arr, mesh_rows = ids_arr[pick], mesh_rows[pick]
        if may_hit is None:
            best.append(group_best(geom_type, ids_arr, mesh_rows, None))
            continue
        # Only the geoms some env may hit, packed first in their order (the dense tie-break),
        # cast as a group of the smallest static size that holds them all.
        live = jnp.asarray(may_hit)[ids_arr]
        live_any = batch_any(live)
        count = jnp.sum(live_any)
        order = jnp.argsort(~live_any, stable=True)
        sizes = sorted({min(2 ** i, len(ids_arr)) for i in range(len(ids_arr).bit_length() + 1)})

        def packed(size, geom_type=geom_type, ids_arr=ids_arr, mesh_rows=mesh_rows, live=live, order=order,
                   count=count):
            sel = order[:size]
            return group_best(geom_type, ids_arr[sel], mesh_rows[sel], live[sel] & (jnp.arange(size) < count))

        branches = [no_hit] + [lambda size=size, packed=packed: packed(size) for size in sizes]
        size_index = jnp.searchsorted(jnp.asarray(sizes), count) + (count > 0)  # 0: none live
        best.append(jax.lax.switch(size_index, branches))

    if not best:
        return Hit(*no_hit())
    dist = jnp.stack([b[0] for b in best], axis=1)
    g = jnp.argmin(dist, axis=1)
    rows = jnp.arange(n)
    dist_m = dist[rows, g]
    hit = jnp.isfinite(dist_m)
    geom_id = jnp.where(hit, jnp.stack([b[1] for b in best], axis=1)[rows, g], -1)
    normal = jnp.where(hit[:, None], jnp.stack([b[2] for b in best], axis=1)[rows, g], 0.0)
    return Hit(dist_m, geom_id.astype(jnp.int32), normal)
