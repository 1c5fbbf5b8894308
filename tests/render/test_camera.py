"""Camera images against MuJoCo's own OpenGL renderer, the shading formula, and vmap."""

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from vtjax.render import camera as C
from vtjax.render import scene as S

from .conftest import poses

H, W = 48, 64


@pytest.fixture(scope="session")
def prim_scene(prim_model):
    return S.scene_from_model(prim_model), C.lights_from_model(prim_model), C.default_visual_params(prim_model)


@pytest.fixture(scope="session")
def jit_render():
    return jax.jit(C.render, static_argnames=("camera", "height", "width"))


def _mujoco_render(model, data, camera, mode):
    renderer = mujoco.Renderer(model, H, W)
    try:
        option = mujoco.MjvOption()
        option.sitegroup[:] = 0
        if mode == "depth":
            renderer.enable_depth_rendering()
        elif mode == "segmentation":
            renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera=camera, scene_option=option)
        for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX", "mjRND_FOG", "mjRND_HAZE"):
            renderer.scene.flags[getattr(mujoco.mjtRndFlag, flag)] = 0
        out = renderer.render().copy()
    finally:
        renderer.close()
    if mode == "segmentation":
        out = np.where(out[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), out[..., 0], -1)
    return out


@pytest.fixture(scope="session")
def mujoco_views(prim_model, prim_data):
    return {cam: {mode: _mujoco_render(prim_model, prim_data, cam, mode) for mode in ("rgb", "depth", "segmentation")}
            for cam in (0, 1)}


@pytest.fixture(scope="session")
def our_views(prim_model, prim_data, prim_scene, jit_render):
    scene, lights, params = prim_scene
    return {cam: jax.device_get(jit_render(scene, lights, params, poses(prim_data), camera=cam, height=H, width=W))
            for cam in (0, 1)}


def _interior(seg):
    """Pixels whose 3x3 neighbourhood shows one geom (away from silhouettes)."""
    pad = np.pad(seg, 1, mode="edge")
    same = np.ones_like(seg, bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            same &= pad[1 + di:1 + di + seg.shape[0], 1 + dj:1 + dj + seg.shape[1]] == seg
    return same


@pytest.mark.parametrize("cam", [0, 1])
def test_segmentation_agrees_with_mujoco(our_views, mujoco_views, cam):
    ours, ref = our_views[cam].geom_id, mujoco_views[cam]["segmentation"]
    assert len(np.unique(ref)) >= 6  # the view shows most primitives
    # Measured: 99.87 % (front), 100 % (side); disagreements are silhouette pixels.
    assert (ours == ref).mean() > 0.995


@pytest.mark.parametrize("cam", [0, 1])
def test_depth_agrees_with_mujoco(our_views, mujoco_views, cam):
    ours, ref, seg = our_views[cam], mujoco_views[cam]["depth"], mujoco_views[cam]["segmentation"]
    both = (ours.geom_id == seg) & (seg >= 0)
    err = np.abs(ours.depth_m - ref)
    # Measured: mean 4e-5 m; max 9e-4 m away from silhouettes (MuJoCo's depth-buffer quantisation).
    assert err[both].mean() < 2e-4, err[both].mean()
    interior = both & _interior(seg) & _interior(ours.geom_id)
    assert err[interior].max() < 3e-3, err[interior].max()
    assert np.all(np.isinf(ours.depth_m[ours.geom_id < 0]))


@pytest.mark.parametrize("cam", [0, 1])
def test_rgb_close_to_mujoco_without_shadows(our_views, mujoco_views, cam):
    ours, ref, seg = our_views[cam], mujoco_views[cam]["rgb"], mujoco_views[cam]["segmentation"]
    both = (ours.geom_id == seg) & (seg >= 0)
    diff = np.abs(ours.rgb.astype(int) - ref.astype(int))[both]
    # Measured mean absolute difference: 4.0 (front), 2.8 (side) levels out of 255.
    assert diff.mean() < 8, diff.mean()
    assert np.percentile(diff, 90) < 25


def test_ambient_only_shading_and_background(prim_model, prim_data, prim_scene, jit_render):
    scene, lights, params = prim_scene
    ambient = jnp.array([0.3, 0.5, 0.7])
    p = params.replace(
        light_ambient=jnp.zeros_like(params.light_ambient).at[0].set(ambient),
        light_diffuse=jnp.zeros_like(params.light_diffuse),
        light_specular=jnp.zeros_like(params.light_specular),
        headlight_ambient=jnp.zeros(3), headlight_diffuse=jnp.zeros(3), headlight_specular=jnp.zeros(3),
        background_rgb=jnp.array([0.2, 0.4, 0.6]),
    )
    # Light 0 is a spot light with attenuation (1, 0, 0); its ambient term still has the cone factor,
    # so use a point light (no cone) to get a pure ambient image.
    point = lights.replace(light_type=(int(mujoco.mjtLightType.mjLIGHT_POINT),) + lights.light_type[1:])
    img = jax.device_get(jit_render(scene, point, p, poses(prim_data), camera=0, height=H, width=W))
    hit = img.geom_id >= 0
    expected = np.round(np.clip(np.asarray(params.geom_rgb)[img.geom_id[hit]] * np.asarray(ambient), 0, 1) * 255)
    np.testing.assert_array_equal(img.rgb[hit], expected.astype(np.uint8))
    assert (~hit).sum() > 0
    background = np.round(np.array([0.2, 0.4, 0.6]) * 255).astype(np.uint8)
    np.testing.assert_array_equal(img.rgb[~hit], np.broadcast_to(background, img.rgb[~hit].shape))


def test_lambertian_floor_under_directional_light(prim_model, prim_data, prim_scene, jit_render):
    scene, lights, params = prim_scene
    sun = 1  # the directional light, dir (0.3, 0.2, -1)
    p = params.replace(
        light_active=jnp.zeros_like(params.light_active).at[sun].set(1.0),
        light_ambient=jnp.zeros_like(params.light_ambient),
        light_diffuse=jnp.zeros_like(params.light_diffuse).at[sun].set(1.0),
        light_specular=jnp.zeros_like(params.light_specular),
        headlight_ambient=jnp.zeros(3), headlight_diffuse=jnp.zeros(3), headlight_specular=jnp.zeros(3),
    )
    img = jax.device_get(jit_render(scene, lights, p, poses(prim_data), camera=0, height=H, width=W))
    floor = img.geom_id == prim_model.geom("floor").id
    assert floor.sum() > 500
    light_dir = np.array([0.3, 0.2, -1.0]) / np.linalg.norm([0.3, 0.2, -1.0])
    expected = np.round(0.6 * -light_dir[2] * 255)  # floor material rgb 0.6, normal +z
    np.testing.assert_array_equal(img.rgb[floor], np.full(img.rgb[floor].shape, expected, np.uint8))


def test_camera_perturbation_is_in_the_camera_frame(prim_model, prim_data, prim_scene, jit_render):
    scene, lights, params = prim_scene
    offset = np.array([0.01, -0.02, 0.03])
    angle = 0.2
    rot = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    perturbed = params.replace(cam_pos_offset=params.cam_pos_offset.at[0].set(offset),
                               cam_rot=params.cam_rot.at[0].set(rot))
    a = jax.device_get(jit_render(scene, lights, perturbed, poses(prim_data), camera=0, height=H, width=W))
    # Oracle: the same pose written straight into the data.
    moved = copy.copy(poses(prim_data))
    cam_mat = np.asarray(prim_data.cam_xmat[0]).reshape(3, 3)
    moved = moved._replace(cam_xpos=moved.cam_xpos.at[0].set(prim_data.cam_xpos[0] + cam_mat @ offset),
                           cam_xmat=moved.cam_xmat.at[0].set((cam_mat @ rot).reshape(9)))
    b = jax.device_get(jit_render(scene, lights, params, moved, camera=0, height=H, width=W))
    assert (a.geom_id == b.geom_id).mean() > 0.999
    np.testing.assert_allclose(a.depth_m[a.geom_id >= 0], b.depth_m[a.geom_id >= 0], rtol=1e-5)
    base = jax.device_get(jit_render(scene, lights, params, poses(prim_data), camera=0, height=H, width=W))
    assert (base.geom_id != a.geom_id).mean() > 0.05


def test_camera_moved_along_its_axis_sees_the_floor_closer(prim_model, prim_data, prim_scene, jit_render):
    scene, lights, params = prim_scene
    step = 0.05
    moved = params.replace(cam_pos_offset=params.cam_pos_offset.at[0].set(jnp.array([0.0, 0.0, -step])))
    base = jax.device_get(jit_render(scene, lights, params, poses(prim_data), camera=0, height=H, width=W))
    fwd = jax.device_get(jit_render(scene, lights, moved, poses(prim_data), camera=0, height=H, width=W))
    floor = (base.geom_id == 0) & (fwd.geom_id == 0)
    # Oracle for a plane z = 0: along the same pixel ray, t' = t - step (n . f) / (n . d), so the
    # z-depth (t cos) drops by step (n . f) / (n . f) = step only at the centre; in general by
    # step * cos * (n . f) / (n . d). Compute it per pixel.
    d_cam, z_per_t = (np.asarray(x) for x in C.camera_rays(float(params.cam_fovy[0]), H, W))
    cam_mat = np.asarray(prim_data.cam_xmat[0]).reshape(3, 3)
    n_dot_d = (d_cam @ cam_mat.T)[:, 2].reshape(H, W)
    n_dot_f = -cam_mat[2, 2]
    expected = step * z_per_t.reshape(H, W) * n_dot_f / n_dot_d
    np.testing.assert_allclose(base.depth_m[floor] - fwd.depth_m[floor], expected[floor], atol=2e-5)


def test_fovy_parameter_zooms(prim_model, prim_data, prim_scene, jit_render):
    scene, lights, params = prim_scene
    wide = params.replace(cam_fovy=params.cam_fovy.at[0].set(90.0))
    a = jax.device_get(jit_render(scene, lights, params, poses(prim_data), camera=0, height=H, width=W))
    b = jax.device_get(jit_render(scene, lights, wide, poses(prim_data), camera=0, height=H, width=W))
    sphere = prim_model.geom("sphere").id
    assert (b.geom_id == sphere).sum() < 0.7 * (a.geom_id == sphere).sum()


def _moved_states(model, n):
    rng = np.random.default_rng(5)
    states = []
    for _ in range(n):
        data = mujoco.MjData(model)
        data.qpos[:] = model.qpos0
        for j in range(model.njnt):
            adr = model.jnt_qposadr[j]
            data.qpos[adr:adr + 3] += rng.uniform(-0.05, 0.05, 3)
        mujoco.mj_forward(model, data)
        states.append(poses(data))
    return states


def test_jit_vmap_over_states_and_params_equals_one_at_a_time(prim_model, prim_scene):
    scene, lights, params = prim_scene
    states = _moved_states(prim_model, 3)
    batch = jax.tree.map(lambda *x: jnp.stack(x), *states)
    batch_params = jax.tree.map(lambda x: jnp.stack([x] * 3), params)
    batch_params = batch_params.replace(cam_fovy=batch_params.cam_fovy.at[:, 0].set(jnp.array([40.0, 45.0, 50.0])))
    fn = lambda p, s: C.render(scene, lights, p, s, camera=0, height=H, width=W)  # noqa: E731
    batched = jax.device_get(jax.jit(jax.vmap(fn))(batch_params, batch))
    single = jax.jit(fn)
    for i, s in enumerate(states):
        one = jax.device_get(single(jax.tree.map(lambda x: x[i], batch_params), s))
        np.testing.assert_array_equal(batched.geom_id[i], one.geom_id)
        np.testing.assert_allclose(batched.depth_m[i], one.depth_m, rtol=1e-6)
        assert np.abs(batched.rgb[i].astype(int) - one.rgb.astype(int)).max() <= 1
    assert not np.array_equal(batched.geom_id[0], batched.geom_id[1])


def test_tiles_cull_without_changing_the_image(prim_model, prim_scene):
    # vmapped, so the batch-wide skip runs; tile 5 does not divide 48 x 64 (edge tiles repeat).
    scene, lights, params = prim_scene
    batch = jax.tree.map(lambda *x: jnp.stack(x), *_moved_states(prim_model, 3))

    def images(tile):
        fn = lambda s: C.render(scene, lights, params, s, camera=0, height=H, width=W, tile=tile)  # noqa: E731
        return jax.device_get(jax.jit(jax.vmap(fn))(batch))

    whole = images(None)
    for tile in (5, C.DEFAULT_TILE):
        tiled = images(tile)
        np.testing.assert_array_equal(tiled.geom_id, whole.geom_id)
        np.testing.assert_allclose(tiled.depth_m, whole.depth_m, rtol=1e-6)
        assert np.abs(tiled.rgb.astype(int) - whole.rgb.astype(int)).max() <= 1


def test_ray_chunking_does_not_change_the_image(prim_data, prim_scene, our_views):
    scene, lights, params = prim_scene
    whole = jax.device_get(jax.jit(C.render, static_argnames=("camera", "height", "width", "ray_chunk"))(
        scene, lights, params, poses(prim_data), camera=0, height=H, width=W, ray_chunk=None))
    np.testing.assert_array_equal(whole.geom_id, our_views[0].geom_id)
    np.testing.assert_allclose(whole.depth_m, our_views[0].depth_m, rtol=1e-6)
    assert np.abs(whole.rgb.astype(int) - our_views[0].rgb.astype(int)).max() <= 1


def test_material_colour_used_when_geom_rgba_is_default(prim_model):
    model = copy.deepcopy(prim_model)
    params = C.default_visual_params(model)
    sphere = model.geom("sphere").id  # material "red", default geom rgba
    np.testing.assert_allclose(params.geom_rgb[sphere], [0.9, 0.1, 0.1], atol=1e-6)
    np.testing.assert_allclose(params.geom_specular[sphere], 0.2, atol=1e-6)
    capsule = model.geom("capsule").id  # own rgba, no material
    np.testing.assert_allclose(params.geom_rgb[capsule], [0.1, 0.8, 0.2], atol=1e-6)
    np.testing.assert_allclose(params.geom_specular[capsule], 0.5, atol=1e-6)
