"""Ray-primitive intersection against mjx.ray, analytic cylinder ground truth and ray marching."""

import copy
import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from vtjax.render import raycast as R
from vtjax.render import scene as S

N_RAYS = 1500


@pytest.fixture(scope="session")
def mjx_pair(prim_model):
    # mjx lacks some collision pairs of this scene; rays need no collisions.
    model = copy.deepcopy(prim_model)
    model.geom_contype[:] = 0
    model.geom_conaffinity[:] = 0
    mx = mjx.put_model(model)
    return mx, jax.jit(mjx.forward)(mx, mjx.make_data(mx))


@pytest.fixture(scope="session")
def jit_cast():
    return jax.jit(R.cast, static_argnames=("max_per_type",))


def _pose(data, g):
    return np.asarray(data.geom_xpos[g], np.float64), np.asarray(data.geom_xmat[g], np.float64).reshape(3, 3)


def _rays_at(model, data, geoms, n, rng, start_radius=0.35):
    """Unit rays from outside every geom's bounding sphere toward random points near ``geoms``."""
    centers = np.asarray(data.geom_xpos)
    rbound = np.asarray(model.geom_rbound)
    target_geoms = rng.choice(geoms, size=n)
    spread = np.maximum(rbound[target_geoms], 0.05)[:, None]
    targets = centers[target_geoms] + rng.uniform(-1, 1, (n, 3)) * spread
    u = rng.normal(size=(n, 3))
    u[:, 2] = np.abs(u[:, 2]) + 0.2  # from above the floor
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    origins = targets + start_radius * u
    dirs = targets - origins
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    bounded = rbound > 0
    gap = np.linalg.norm(origins[:, None] - centers[None, bounded], axis=-1) - rbound[None, bounded]
    keep = np.all(gap > 1e-3, axis=1) & (origins[:, 2] > 1e-3)
    return origins[keep].astype(np.float32), dirs[keep].astype(np.float32)


def test_distances_and_ids_match_mjx_ray(prim_model, prim_data, mjx_pair, jit_cast):
    mx, dx = mjx_pair
    cylinder = prim_model.geom("cylinder").id  # mjx.ray ignores cylinders
    geoms = [g for g in S.visible_geoms(prim_model) if g != cylinder]
    scene = S.scene_from_model(prim_model, geoms)
    rng = np.random.default_rng(0)
    origins, dirs = _rays_at(prim_model, prim_data, geoms, N_RAYS, rng)
    ref_dist, ref_id = jax.jit(jax.vmap(lambda p, v: mjx.ray(mx, dx, p, v, geomgroup=(1, 1, 1, 0, 0, 0))))(
        jnp.asarray(origins), jnp.asarray(dirs))
    ref_dist, ref_id = np.asarray(ref_dist), np.asarray(ref_id)
    hit = jit_cast(scene, dx.geom_xpos, dx.geom_xmat, origins, dirs)
    dist, gid = np.asarray(hit.dist_m), np.asarray(hit.geom_id)

    assert len(origins) > 1000
    assert set(np.unique(ref_id)) >= set(geoms)  # every primitive was hit by some rays
    same = gid == ref_id
    assert same.mean() > 0.998, f"geom id agreement {same.mean():.4f}"
    both = same & (gid >= 0)
    err = np.abs(dist[both] - ref_dist[both])
    # Measured: max 4e-6 m (float32 at ~0.4 m).
    assert err.max() < 2e-5, f"max distance error {err.max():.2e} m"
    assert np.all(np.isinf(dist[gid < 0]))


def _inside(geom_type, p, size):
    """Independent numpy membership test of points ``p[..., 3]`` (geom frame)."""
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    if geom_type == S.SPHERE:
        return np.linalg.norm(p, axis=-1) <= size[0]
    if geom_type == S.CAPSULE:
        zc = np.clip(z, -size[1], size[1])
        return np.sqrt(x * x + y * y + (z - zc) ** 2) <= size[0]
    if geom_type == S.ELLIPSOID:
        return np.sum((p / size) ** 2, axis=-1) <= 1.0
    if geom_type == S.CYLINDER:
        return (x * x + y * y <= size[0] ** 2) & (np.abs(z) <= size[1])
    if geom_type == S.BOX:
        return np.all(np.abs(p) <= size, axis=-1)
    if geom_type == S.PLANE:
        return (z <= 0) & (np.abs(x) <= size[0]) & (np.abs(y) <= size[1])
    raise ValueError(geom_type)


def _implicit(geom_type, p, size):
    """A function negative inside, zero on the surface; its gradient is the outward normal."""
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    if geom_type == S.SPHERE:
        return np.linalg.norm(p, axis=-1) - size[0]
    if geom_type == S.CAPSULE:
        zc = np.clip(z, -size[1], size[1])
        return np.sqrt(x * x + y * y + (z - zc) ** 2) - size[0]
    if geom_type == S.ELLIPSOID:
        return np.sum((p / size) ** 2, axis=-1) - 1.0
    if geom_type == S.CYLINDER:
        return np.maximum(np.sqrt(x * x + y * y) - size[0], np.abs(z) - size[1])
    if geom_type == S.BOX:
        return np.max(np.abs(p) - size, axis=-1)
    if geom_type == S.PLANE:
        return z
    raise ValueError(geom_type)


MARCH_STEP = 2e-4


@pytest.mark.parametrize("name", ["floor", "sphere", "capsule", "ellipsoid", "cylinder", "box"])
def test_primitive_matches_ray_marching_and_normals(prim_model, prim_data, jit_cast, name):
    g = prim_model.geom(name).id
    geom_type = int(prim_model.geom_type[g])
    size = np.asarray(prim_model.geom_size[g], np.float64)
    pos, mat = _pose(prim_data, g)
    scene = S.scene_from_model(prim_model, [g])
    rng = np.random.default_rng(g)
    origins, dirs = _rays_at(prim_model, prim_data, [g], 300, rng, start_radius=0.25)
    hit = jit_cast(scene, prim_data.geom_xpos, prim_data.geom_xmat, origins, dirs)
    dist, normal = np.asarray(hit.dist_m, np.float64), np.asarray(hit.normal, np.float64)

    # Oracle: march along each ray in the geom frame, first sample inside the solid.
    o_l = (origins - pos) @ mat
    d_l = dirs @ mat
    ts = np.arange(0.0, 0.6, MARCH_STEP)
    inside = _inside(geom_type, o_l[:, None, :] + ts[None, :, None] * d_l[:, None, :], size)
    marched = np.where(inside.any(axis=1), ts[np.argmax(inside, axis=1)], np.inf)

    agree = np.isfinite(marched) == np.isfinite(dist)
    assert np.isfinite(marched).mean() > 0.3
    assert agree.mean() > 0.99, f"hit/miss agreement {agree.mean():.3f}"  # grazing rays may differ
    both = np.isfinite(marched) & np.isfinite(dist)
    err = dist[both] - marched[both]
    assert np.all(err <= 1e-5) and np.all(err > -MARCH_STEP - 1e-5), (err.min(), err.max())

    # Normals: unit, facing the ray, equal to the implicit function's gradient.
    n_l = normal[both] @ mat
    np.testing.assert_allclose(np.linalg.norm(n_l, axis=1), 1.0, atol=1e-5)
    assert np.all(np.sum(n_l * d_l[both], axis=1) < 1e-6)
    p_l = o_l[both] + dist[both, None] * d_l[both]
    eps = 1e-6
    grad = np.stack([(_implicit(geom_type, p_l + eps * e, size) - _implicit(geom_type, p_l - eps * e, size))
                     for e in np.eye(3)], axis=-1)
    grad /= np.linalg.norm(grad, axis=1, keepdims=True)
    aligned = np.sum(grad * n_l, axis=1) > 0.999
    assert aligned.mean() > 0.97, f"normals aligned with the gradient: {aligned.mean():.3f}"  # edges differ


def _alone(model, data, name):
    """(radius, half-length, pos, mat, scene of that geom alone) of a capsule or cylinder."""
    g = model.geom(name).id
    r, h = model.geom_size[g][:2]
    return (r, h, *_pose(data, g), S.scene_from_model(model, [g]))


def test_capsule_from_one_origin_matches_per_ray_origins(prim_model, prim_data, jit_cast):
    # A shared origin (a camera) takes the capsule's one-cap-sphere entry; per-ray origins the full interval.
    r, h, pos, mat, scene = _alone(prim_model, prim_data, "capsule")
    rng = np.random.default_rng(2)
    # Outside (the side, past each cap, on the axis above a cap) and inside (between the caps, in a cap sphere).
    local_origins = [(0.3, 0.0, 0.0), (0.0, 0.05, h + 0.2), (0.02, -0.03, -h - 0.25), (0.0, 0.0, h + 0.1),
                     (0.0, 0.0, 0.3 * h), (0.0, 0.5 * r, h + 0.5 * r)]
    for o_local in local_origins:
        o = (pos + mat @ np.asarray(o_local)).astype(np.float32)
        aim = pos + rng.uniform(-1, 1, (400, 3)) * (r + h) - o
        aim[:20] = mat[:, 2] * (-1.0 if o_local[2] > 0 else 1.0)  # along the axis, toward the capsule
        dirs = (aim / np.linalg.norm(aim, axis=1, keepdims=True)).astype(np.float32)
        shared = jit_cast(scene, prim_data.geom_xpos, prim_data.geom_xmat, o, dirs)
        per_ray = jit_cast(scene, prim_data.geom_xpos, prim_data.geom_xmat, np.tile(o, (len(dirs), 1)), dirs)
        assert 0.2 < np.isfinite(np.asarray(per_ray.dist_m)).mean(), o_local
        np.testing.assert_array_equal(np.asarray(shared.geom_id), np.asarray(per_ray.geom_id))
        np.testing.assert_allclose(np.asarray(shared.dist_m), np.asarray(per_ray.dist_m), atol=1e-6)
        np.testing.assert_allclose(np.asarray(shared.normal), np.asarray(per_ray.normal), atol=1e-5)


def test_cylinder_analytic_cap_and_side(prim_model, prim_data, jit_cast):
    r, h, pos, mat, scene = _alone(prim_model, prim_data, "cylinder")
    rng = np.random.default_rng(1)
    n = 200
    # Cap: straight down the axis from local z = 0.3 at random (x, y), inside or outside the rim.
    xy = rng.uniform(-1.3 * r, 1.3 * r, (n, 2))
    cap_o = np.column_stack([xy, np.full(n, 0.3)])
    cap_d = np.tile([0.0, 0.0, -1.0], (n, 1))
    cap_truth = np.where(np.hypot(xy[:, 0], xy[:, 1]) <= r, 0.3 - h, np.inf)
    cap_normal = np.tile([0.0, 0.0, 1.0], (n, 1))
    # Side: along local -x from x = 0.3 at random (y, z).
    yz = np.column_stack([rng.uniform(-1.3 * r, 1.3 * r, n), rng.uniform(-1.3 * h, 1.3 * h, n)])
    side_o = np.column_stack([np.full(n, 0.3), yz])
    side_d = np.tile([-1.0, 0.0, 0.0], (n, 1))
    inside = (np.abs(yz[:, 0]) <= r) & (np.abs(yz[:, 1]) <= h)
    side_truth = np.where(inside, 0.3 - np.sqrt(np.maximum(r * r - yz[:, 0] ** 2, 0.0)), np.inf)
    side_normal = np.column_stack([np.sqrt(np.maximum(r * r - yz[:, 0] ** 2, 0.0)), yz[:, 0], np.zeros(n)]) / r

    o_l, d_l = np.vstack([cap_o, side_o]), np.vstack([cap_d, side_d])
    truth, n_truth = np.concatenate([cap_truth, side_truth]), np.vstack([cap_normal, side_normal])
    # Skip rays within 1e-4 of the rim, where float32 may go either way.
    rim = np.concatenate([np.abs(np.hypot(xy[:, 0], xy[:, 1]) - r),
                          np.minimum(np.abs(np.abs(yz[:, 0]) - r), np.abs(np.abs(yz[:, 1]) - h))]) < 1e-4
    hit = jit_cast(scene, prim_data.geom_xpos, prim_data.geom_xmat,
                   (pos + o_l @ mat.T).astype(np.float32), (d_l @ mat.T).astype(np.float32))
    dist = np.asarray(hit.dist_m)
    keep = ~rim
    np.testing.assert_array_equal(np.isfinite(dist[keep]), np.isfinite(truth[keep]))
    finite = keep & np.isfinite(truth)
    assert finite.sum() > 150
    np.testing.assert_allclose(dist[finite], truth[finite], atol=1e-5)
    n_l = np.asarray(hit.normal, np.float64)[finite] @ mat
    np.testing.assert_allclose(n_l, n_truth[finite], atol=2e-3)


def test_mesh_normals_are_face_normals(prim_model, prim_data, jit_cast):
    g = prim_model.geom("prism").id
    scene = S.scene_from_model(prim_model, [g])
    pos, mat = _pose(prim_data, g)
    origins, dirs = _rays_at(prim_model, prim_data, [g], 300, np.random.default_rng(2))
    hit = jit_cast(scene, prim_data.geom_xpos, prim_data.geom_xmat, origins, dirs)
    ok = np.isfinite(np.asarray(hit.dist_m))
    assert ok.sum() > 50
    n_l = np.asarray(hit.normal)[ok] @ mat
    faces = np.asarray(scene.mesh_normals[0])
    assert np.all(np.max(n_l @ faces.T, axis=1) > 1 - 1e-5)
    assert np.all(np.sum(n_l * (dirs[ok] @ mat), axis=1) < 0)


def test_origin_inside_is_distance_zero_and_miss_is_inf(prim_model, prim_data, jit_cast):
    scene = S.scene_from_model(prim_model)
    sphere, box = prim_model.geom("sphere").id, prim_model.geom("box").id
    origins = np.stack([prim_data.geom_xpos[sphere], prim_data.geom_xpos[box], [0.0, 0.0, 1.0]]).astype(np.float32)
    dirs = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    hit = jit_cast(scene, prim_data.geom_xpos, prim_data.geom_xmat, origins, dirs)
    np.testing.assert_array_equal(np.asarray(hit.dist_m), [0.0, 0.0, np.inf])
    np.testing.assert_array_equal(np.asarray(hit.geom_id), [sphere, box, -1])


def test_plane_is_a_bounded_half_space(prim_model, prim_data, jit_cast):
    floor = prim_model.geom("floor").id
    scene = S.scene_from_model(prim_model, [floor])
    origins = np.array([[0, 0, 1], [0, 0, -1], [0.55, 0, 1], [0.65, 0, 1]], np.float32)
    dirs = np.array([[0, 0, -1], [0, 0, 1], [0, 0, -1], [0, 0, -1]], np.float32)
    hit = jit_cast(scene, prim_data.geom_xpos, prim_data.geom_xmat, origins, dirs)
    # size 0.6 x 0.5: x = 0.55 is on the floor, 0.65 is past its edge; below it is inside.
    np.testing.assert_allclose(np.asarray(hit.dist_m), [1.0, 0.0, 1.0, np.inf])


def test_geom_mask_hides_a_geom(prim_model, prim_data, jit_cast):
    scene = S.scene_from_model(prim_model)
    sphere, floor = prim_model.geom("sphere").id, prim_model.geom("floor").id
    origin = (prim_data.geom_xpos[sphere] + [0, 0, 0.5]).astype(np.float32)[None]
    down = np.array([[0, 0, -1]], np.float32)
    mask = np.ones(prim_model.ngeom, bool)
    assert int(jit_cast(scene, prim_data.geom_xpos, prim_data.geom_xmat, origin, down).geom_id[0]) == sphere
    mask[sphere] = False
    hit = jit_cast(scene, prim_data.geom_xpos, prim_data.geom_xmat, origin, down, geom_mask=mask)
    assert int(hit.geom_id[0]) == floor
    np.testing.assert_allclose(float(hit.dist_m[0]), origin[0, 2], rtol=1e-6)


ROW_XML = """<mujoco><worldbody>
  {spheres}{boxes}
</worldbody></mujoco>"""


def test_bounding_sphere_culling_matches_dense():
    spheres = "".join(f'<geom type="sphere" size="0.03" pos="{0.1 * i} 0 0"/>' for i in range(8))
    boxes = "".join(f'<geom type="box" size="0.02 0.02 0.02" pos="{0.1 * i + 0.05} 0 0.01"/>' for i in range(8))
    model = mujoco.MjModel.from_xml_string(ROW_XML.format(spheres=spheres, boxes=boxes))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    scene = S.scene_from_model(model)
    # Rays straight down over a 0.12 m stretch around x = 0.35, starting at z = 0.05.
    rng = np.random.default_rng(3)
    origins = np.column_stack([rng.uniform(0.29, 0.41, 500), rng.uniform(-0.03, 0.03, 500),
                               np.full(500, 0.05)]).astype(np.float32)
    dirs = np.tile(np.float32([0, 0, -1]), (500, 1))
    center, radius = jnp.array([0.35, 0.0, 0.0]), 0.1
    cast = jax.jit(R.cast, static_argnames="max_per_type")
    dense = cast(scene, data.geom_xpos, data.geom_xmat, origins, dirs)
    culled = cast(scene, data.geom_xpos, data.geom_xmat, origins, dirs, cull=(center, radius), max_per_type=3)
    np.testing.assert_array_equal(np.asarray(culled.geom_id), np.asarray(dense.geom_id))
    np.testing.assert_allclose(np.asarray(culled.dist_m), np.asarray(dense.dist_m), atol=1e-7)
    assert len(set(np.asarray(dense.geom_id).tolist())) >= 3
    # Too few candidates for the geoms under the rays changes the answer: culling is real.
    starved = cast(scene, data.geom_xpos, data.geom_xmat, origins, dirs, cull=(center, radius), max_per_type=1)
    assert np.any(np.asarray(starved.geom_id) != np.asarray(dense.geom_id))


def test_ray_chunks_equal_one_piece(prim_model, prim_data, jit_cast):
    scene = S.scene_from_model(prim_model)
    origins, dirs = _rays_at(prim_model, prim_data, list(S.visible_geoms(prim_model)), 150, np.random.default_rng(4))
    whole = jit_cast(scene, prim_data.geom_xpos, prim_data.geom_xmat, origins, dirs)
    chunked = jax.jit(R.cast, static_argnames="ray_chunk")(
        scene, prim_data.geom_xpos, prim_data.geom_xmat, origins, dirs, ray_chunk=37)  # 37 does not divide n
    np.testing.assert_array_equal(np.asarray(chunked.geom_id), np.asarray(whole.geom_id))
    np.testing.assert_allclose(np.asarray(chunked.dist_m), np.asarray(whole.dist_m), atol=2e-6)
    np.testing.assert_allclose(np.asarray(chunked.normal), np.asarray(whole.normal), atol=5e-5)  # jit vs eager float32


def test_shared_origin_equals_per_ray_origins(prim_model, prim_data, jit_cast):
    scene = S.scene_from_model(prim_model)
    origin = np.array([0.05, -0.6, 0.4], np.float32)
    targets = np.random.default_rng(6).uniform([-0.4, -0.3, 0.0], [0.4, 0.3, 0.15], (300, 3))
    dirs = (targets - origin) / np.linalg.norm(targets - origin, axis=1, keepdims=True)
    per_ray = jit_cast(scene, prim_data.geom_xpos, prim_data.geom_xmat, np.tile(origin, (300, 1)), dirs)
    shared = jit_cast(scene, prim_data.geom_xpos, prim_data.geom_xmat, origin, dirs)
    assert (np.asarray(per_ray.geom_id) >= 0).mean() > 0.5
    np.testing.assert_array_equal(np.asarray(shared.geom_id), np.asarray(per_ray.geom_id))
    np.testing.assert_allclose(np.asarray(shared.dist_m), np.asarray(per_ray.dist_m), atol=2e-6)
    np.testing.assert_allclose(np.asarray(shared.normal), np.asarray(per_ray.normal), atol=5e-5)


def test_batch_any_ors_over_the_vmapped_batch_only():
    x = jnp.array([[False, False], [False, True]])
    np.testing.assert_array_equal(jax.jit(R.batch_any)(x), x)
    np.testing.assert_array_equal(jax.jit(jax.vmap(R.batch_any))(x), [[False, True], [False, True]])
    # Inside vmap the result is unbatched, so a cond on it stays a branch taken by every env.
    f = jax.vmap(lambda v: jax.lax.cond(R.batch_any(v > 0), lambda: v * 2, lambda: v))
    np.testing.assert_array_equal(jax.jit(f)(jnp.array([-1.0, -2.0])), [-1.0, -2.0])
    np.testing.assert_array_equal(jax.jit(f)(jnp.array([-1.0, 2.0])), [-2.0, 4.0])


def test_each_env_casts_only_the_geoms_it_may_hit(prim_model, prim_data):
    """Vmapped `may_hit` differing per env (none, one, half, every geom): each env's hits equal
    a dense cast with the others hidden, though the batch casts every geom some env may hit."""
    scene = S.scene_from_model(prim_model)
    rng = np.random.default_rng(5)
    origins, dirs = _rays_at(prim_model, prim_data, list(range(prim_model.ngeom)), 400, rng)
    ngeom = prim_model.ngeom
    masks = np.zeros((4, ngeom), bool)
    masks[1, prim_model.geom("sphere").id] = True
    masks[2] = rng.uniform(size=ngeom) < 0.5
    masks[3] = True
    cast = jax.jit(jax.vmap(lambda m: R.cast(scene, prim_data.geom_xpos, prim_data.geom_xmat, origins, dirs,
                                             may_hit=m)))
    packed = cast(jnp.asarray(masks))
    for i, m in enumerate(masks):
        dense = R.cast(scene, prim_data.geom_xpos, prim_data.geom_xmat, origins, dirs, geom_mask=m)
        np.testing.assert_array_equal(np.asarray(packed.geom_id[i]), np.asarray(dense.geom_id))
        np.testing.assert_allclose(np.asarray(packed.dist_m[i]), np.asarray(dense.dist_m), rtol=1e-6)
    assert np.all(np.asarray(packed.geom_id[0]) == -1) and len(set(np.asarray(packed.geom_id[3]).tolist())) > 3


def test_rotate_equals_matrix_products():
    rng = np.random.default_rng(0)
    m, v = rng.normal(size=(4, 1, 3, 3)).astype(np.float32), rng.normal(size=(5, 3)).astype(np.float32)
    np.testing.assert_allclose(R.rotate(m, v), np.einsum("gnij,nj->gni", m, v), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(R.rotate(m, v, transpose=True), np.einsum("gnji,nj->gni", m, v), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("side", [1, 2, 12])
def test_cone_may_hit_never_drops_a_sphere_a_ray_reaches(side):
    """Against float64 ray-sphere tests: spheres placed around the edge of a tile's cone
    (random tile orientation, 84 px / 45 degree pixels), where the bound's rounding matters."""
    rng = np.random.default_rng(side)
    pix = np.deg2rad(45.0) / 84
    u = (np.arange(side) - (side - 1) / 2) * pix
    dirs = np.stack(np.broadcast_arrays(*np.meshgrid(u, u), -1.0), -1).reshape(-1, 3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    dirs = dirs @ q.T
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    axis = dirs.sum(0) / np.linalg.norm(dirs.sum(0))
    half = np.max(np.arccos(np.clip(dirs @ axis, -1, 1)))
    n = 4000
    dist, radius = rng.uniform(0.2, 2.0, n), rng.uniform(1e-4, 0.05, n)
    # Centre directions at the cone's edge: the half-angle plus the sphere's angular radius, +-2 mrad.
    ang = half + np.arcsin(radius / dist) + rng.uniform(-2e-3, 2e-3, n)
    perp = np.cross(axis, rng.normal(size=(n, 3)))
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    centers = dist[:, None] * (np.cos(ang)[:, None] * axis + np.sin(ang)[:, None] * perp)
    t = np.maximum(centers @ dirs.T, 0.0)  # [n, rays]: closest approach along each ray
    gap = np.linalg.norm(centers[:, None, :] - t[..., None] * dirs[None], axis=-1)
    reached = np.any(gap <= radius[:, None], axis=1)
    scene = types.SimpleNamespace(geom_rbound=jnp.asarray(radius, jnp.float32))
    may = np.asarray(jax.jit(lambda c, d: R.cone_may_hit(scene, c, jnp.zeros(3), d))(
        jnp.asarray(centers, jnp.float32), jnp.asarray(dirs, jnp.float32)))
    assert reached.any() and not may.all()  # both sides of the edge are sampled
    np.testing.assert_array_equal(may[reached], True)
