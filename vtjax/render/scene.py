"""Static scene description for the ray caster, built once from a ``mujoco.MjModel``.

A :class:`Scene` says which geoms the caster sees and groups them by type, so that each
type is one dense batched intersection (rays x geoms of that type). Geom ids inside a
scene are the model's global ids: poses are read from ``geom_xpos[ngeom, 3]`` and
``geom_xmat[ngeom, 3, 3]`` of an ``mjx.Data`` (or ``mujoco.MjData``) by those ids.

Which geoms a scene holds is a Python-level (static) choice; :func:`visible_geoms` gives
the geoms MuJoCo's own renderer draws by default, :func:`collision_geoms` the geoms that
can touch a given geom (what a tactile pad feels).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence

import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

PLANE = int(mujoco.mjtGeom.mjGEOM_PLANE)
SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
ELLIPSOID = int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)
CYLINDER = int(mujoco.mjtGeom.mjGEOM_CYLINDER)
BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
MESH = int(mujoco.mjtGeom.mjGEOM_MESH)

SUPPORTED_TYPES = (PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX, MESH)
_TYPE_NAMES = {PLANE: "plane", SPHERE: "sphere", CAPSULE: "capsule", ELLIPSOID: "ellipsoid",
               CYLINDER: "cylinder", BOX: "box", MESH: "mesh"}

# MuJoCo's default mjvOption shows geom groups 0, 1 and 2.
DEFAULT_GEOM_GROUPS = (0, 1, 2)


@struct.dataclass
class Scene:
    """Geoms a ray caster sees, grouped by type.

    Attributes:
        ngeom: number of geoms in the model (length of ``geom_xpos``).
        groups: ``((geom_type, (geom_id, ...)), ...)``, one entry per non-empty type, static.
        geom_size: ``[ngeom, 3]`` MuJoCo geom sizes (m), for every model geom.
        geom_rbound: ``[ngeom]`` bounding-sphere radius (m) around ``geom_xpos``; 0 = infinite
            (planes), as in MuJoCo.
        mesh_normals: ``[nmesh_geoms, nfaces, 3]`` outward face normals in the geom frame of
            the scene's mesh geoms (order of the mesh group); zero rows pad.
        mesh_offsets: ``[nmesh_geoms, nfaces]`` plane offsets (m): a point x is inside the
            polytope when ``normal . x <= offset`` for every face.
    """

    ngeom: int = struct.field(pytree_node=False)
    groups: tuple[tuple[int, tuple[int, ...]], ...] = struct.field(pytree_node=False)
    geom_size: jnp.ndarray
    geom_rbound: jnp.ndarray
    mesh_normals: jnp.ndarray
    mesh_offsets: jnp.ndarray

    @property
    def geom_ids(self) -> tuple[int, ...]:
        """All geom ids in the scene, in group order."""
        return tuple(g for _, ids in self.groups for g in ids)

    def ids_of(self, geom_type: int) -> tuple[int, ...]:
        """Geom ids of one type (empty tuple when the scene has none)."""
        for t, ids in self.groups:
            if t == geom_type:
                return ids
        return ()


def effective_rgba(model: mujoco.MjModel) -> np.ndarray:
    """``rgba[ngeom, 4]`` as MuJoCo's visualiser resolves it.

    A geom with a material takes the material's rgba unless its own rgba differs from the
    default (0.5, 0.5, 0.5, 1), in which case the geom's rgba wins (mjv's setMaterial).
    """
    rgba = np.array(model.geom_rgba, dtype=np.float32).reshape(-1, 4)
    matid = np.asarray(model.geom_matid)
    default = np.all(np.isclose(rgba, [0.5, 0.5, 0.5, 1.0]), axis=1)
    use_mat = (matid >= 0) & default
    rgba[use_mat] = np.asarray(model.mat_rgba, dtype=np.float32)[matid[use_mat]]
    return rgba


def visible_geoms(model: mujoco.MjModel, groups: Sequence[int] = DEFAULT_GEOM_GROUPS) -> tuple[int, ...]:
    """Geoms MuJoCo's renderer draws with default options: group in ``groups``, alpha > 0."""
    rgba = effective_rgba(model)
    keep = np.isin(np.asarray(model.geom_group), list(groups)) & (rgba[:, 3] > 0)
    return tuple(int(i) for i in np.flatnonzero(keep))


def collision_geoms(model: mujoco.MjModel, with_geom: int) -> tuple[int, ...]:
    """Geoms that MuJoCo's contype/conaffinity filter lets collide with ``with_geom``.

    Geoms on the same body never collide in MuJoCo and are left out too.
    """
    contype = np.asarray(model.geom_contype)
    conaff = np.asarray(model.geom_conaffinity)
    body = np.asarray(model.geom_bodyid)
    ok = ((contype & conaff[with_geom]) != 0) | ((conaff & contype[with_geom]) != 0)
    ok &= body != body[with_geom]
    ok[with_geom] = False
    return tuple(int(i) for i in np.flatnonzero(ok))


def subtree_geoms(model: mujoco.MjModel, body: int | str) -> tuple[int, ...]:
    """Geoms on ``body`` and all its descendants (e.g. the whole robot from its base)."""
    if isinstance(body, str):
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        if body < 0:
            raise ValueError("no such body")
    parent = np.asarray(model.body_parentid)
    in_tree = np.zeros(model.nbody, dtype=bool)
    in_tree[body] = True
    for b in range(body + 1, model.nbody):  # MuJoCo orders bodies parents first
        in_tree[b] = in_tree[parent[b]]
    return tuple(int(i) for i in np.flatnonzero(in_tree[np.asarray(model.geom_bodyid)]))


def _mesh_halfspaces(model: mujoco.MjModel, mesh_id: int) -> tuple[np.ndarray, np.ndarray]:
    """Outward normals ``[nface, 3]`` and offsets ``[nface]`` of a (convex) mesh's triangles."""
    v0, nv = int(model.mesh_vertadr[mesh_id]), int(model.mesh_vertnum[mesh_id])
    f0, nf = int(model.mesh_faceadr[mesh_id]), int(model.mesh_facenum[mesh_id])
    verts = np.asarray(model.mesh_vert[v0:v0 + nv], dtype=np.float64)
    faces = np.asarray(model.mesh_face[f0:f0 + nf])
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    normals = np.cross(b - a, c - a)
    length = np.linalg.norm(normals, axis=1)
    good = length > 1e-12
    normals, a = normals[good] / length[good, None], a[good]
    offsets = np.sum(normals * a, axis=1)
    # Orient every plane away from the centroid so the polytope is the intersection.
    centroid = verts.mean(axis=0)
    flip = normals @ centroid > offsets
    normals[flip], offsets[flip] = -normals[flip], -offsets[flip]
    # The intersection of a non-convex mesh's half-spaces is smaller than the mesh: refuse.
    slack = verts @ normals.T - offsets[None, :]
    scale = max(1.0, np.abs(verts).max())
    if slack.max() > 1e-6 * scale:
        raise ValueError(f"mesh {mesh_id} is not convex; the ray caster supports convex meshes only")
    # Triangles of one flat face give the same half-space; one plane per face is the same
    # polytope with fewer planes for every ray to test (a 16-gon prism: 60 -> 18).
    keep = []
    for i in range(len(offsets)):
        if not any(np.abs(normals[i] - normals[j]).max() < 1e-6 and abs(offsets[i] - offsets[j]) < 1e-9 * scale
                   for j in keep):
            keep.append(i)
    return normals[keep], offsets[keep]


def scene_from_model(model: mujoco.MjModel, geoms: Iterable[int] | None = None) -> Scene:
    """Builds a :class:`Scene` of ``geoms`` (default: :func:`visible_geoms`).

    Geoms of unsupported types (height fields, SDFs) are skipped with a warning.
    """
    geoms = visible_geoms(model) if geoms is None else tuple(int(g) for g in geoms)
    by_type: dict[int, list[int]] = {t: [] for t in SUPPORTED_TYPES}
    for g in sorted(set(geoms)):
        t = int(model.geom_type[g])
        if t not in by_type:
            warnings.warn(f"geom {g} has type {t}, which the ray caster does not support; skipped")
            continue
        by_type[t].append(g)
    groups = tuple((t, tuple(ids)) for t, ids in by_type.items() if ids)

    planes = [_mesh_halfspaces(model, int(model.geom_dataid[g])) for g in by_type[MESH]]
    nface = max([len(o) for _, o in planes], default=1)
    normals = np.zeros((len(planes), nface, 3), np.float32)
    offsets = np.ones((len(planes), nface), np.float32)  # 0 . x <= 1 holds everywhere
    for i, (n, o) in enumerate(planes):
        normals[i, :len(o)], offsets[i, :len(o)] = n, o

    return Scene(
        ngeom=int(model.ngeom),
        groups=groups,
        geom_size=jnp.asarray(model.geom_size, jnp.float32),
        geom_rbound=jnp.asarray(model.geom_rbound, jnp.float32),
        mesh_normals=jnp.asarray(normals),
        mesh_offsets=jnp.asarray(offsets),
    )


def type_name(geom_type: int) -> str:
    return _TYPE_NAMES.get(geom_type, str(geom_type))
