"""DR Visual: perturbation sizes, identity = no DR bit for bit, keys change images, physics untouched."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from vtjax.render import camera as C
from vtjax.render import dr_visual as D
from vtjax.render import scene as S

from .conftest import poses

H, W = 24, 32
N_KEYS = 512


@pytest.fixture(scope="session")
def setup(prim_model):
    return S.scene_from_model(prim_model), C.lights_from_model(prim_model), C.default_visual_params(prim_model)


@pytest.fixture(scope="session")
def batch_params(setup):
    keys = jax.random.split(jax.random.key(0), N_KEYS)
    return jax.device_get(jax.jit(jax.vmap(D.randomize_visual, in_axes=(0, None)))(keys, setup[2]))


@pytest.fixture(scope="session")
def render_batch(setup):
    scene, lights, _ = setup
    return jax.jit(jax.vmap(lambda p, s: C.render(scene, lights, p, s, camera=0, height=H, width=W), in_axes=(0, None)))


def _angle(a, b):
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.arccos(np.clip(np.sum(a * b, -1), -1, 1))


def test_no_dr_config_returns_defaults_and_identical_images(prim_data, setup, render_batch):
    scene, lights, defaults = setup
    same = D.randomize_visual(jax.random.key(7), defaults, D.NO_DR)
    for a, b in zip(jax.tree.leaves(same), jax.tree.leaves(defaults)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    img_dr = jax.device_get(render_batch(jax.tree.map(lambda x: x[None], same), poses(prim_data)))
    img_off = jax.device_get(render_batch(jax.tree.map(lambda x: x[None], defaults), poses(prim_data)))
    np.testing.assert_array_equal(img_dr.rgb, img_off.rgb)
    np.testing.assert_array_equal(img_dr.depth_m, img_off.depth_m)


def test_light_perturbations_within_robosuite_sizes(setup, batch_params):
    d, p = setup[2], batch_params
    delta = p.light_pos - np.asarray(d.light_pos)[None]
    assert np.abs(delta).max() <= 0.1 + 1e-6 and np.abs(delta).max() > 0.09
    angle = _angle(p.light_dir, np.asarray(d.light_dir)[None])
    assert angle.max() <= 0.35 + 1e-5 and angle.max() > 0.3
    off = np.all(p.light_diffuse == 0, axis=-1)  # switched off: no direct light, ambient kept
    assert 0.4 < off.mean() < 0.6
    np.testing.assert_array_equal(p.light_active, 1.0)
    for name in ("light_ambient", "light_diffuse", "light_specular"):
        value, base = getattr(p, name), np.broadcast_to(np.asarray(getattr(d, name)), getattr(p, name).shape)
        assert np.all((value >= 0) & (value <= 1))
        jitter = np.abs(value - base) if name == "light_ambient" else np.abs(value - base)[~off]
        assert 0.09 < jitter.max() <= 0.1 + 1e-6


def test_switched_off_lights_keep_their_ambient_unless_asked(setup):
    d = setup[2]
    keys = jax.random.split(jax.random.key(5), 64)
    config = D.VisualDRConfig(randomize_camera=False, randomize_colors=False)
    whole = dataclasses.replace(config, light_off_keeps_ambient=False)
    draw = jax.jit(jax.vmap(D.randomize_visual, in_axes=(0, None, None)), static_argnums=2)
    kept, gone = jax.device_get(draw(keys, d, config)), jax.device_get(draw(keys, d, whole))
    off = gone.light_active == 0  # the same keys switch the same lights off
    assert 0 < off.mean() < 1
    np.testing.assert_array_equal(np.all(kept.light_diffuse == 0, -1) & np.all(kept.light_specular == 0, -1), off)
    np.testing.assert_array_equal(kept.light_ambient, gone.light_ambient)  # ambient drawn, then kept when off
    np.testing.assert_array_equal(kept.light_diffuse[~off], gone.light_diffuse[~off])


def test_camera_perturbations_within_robosuite_sizes(setup, batch_params):
    d, p = setup[2], batch_params
    assert 0.009 < np.abs(p.cam_pos_offset).max() <= 0.01 + 1e-7
    angle = np.arccos(np.clip((np.trace(p.cam_rot, axis1=-2, axis2=-1) - 1) / 2, -1, 1))
    assert angle.max() <= 0.087 + 1e-4 and angle.max() > 0.08
    # Angles are uniform on [0, 0.087] (robosuite's random_axis_angle).
    assert abs(angle.mean() - 0.087 / 2) < 0.005
    np.testing.assert_allclose(p.cam_rot @ np.swapaxes(p.cam_rot, -1, -2), np.broadcast_to(np.eye(3), p.cam_rot.shape),
                               atol=1e-5)
    fovy = p.cam_fovy - np.asarray(d.cam_fovy)[None]
    assert np.abs(fovy).max() <= 5.0 + 1e-4 and np.abs(fovy).max() > 4.5


def test_colours_are_local_perturbations(setup, batch_params):
    d, p = setup[2], batch_params
    lower = 0.8 * np.asarray(d.geom_rgb)[None]
    assert np.all(p.geom_rgb >= lower - 1e-6) and np.all(p.geom_rgb <= lower + 0.2 + 1e-6)
    assert np.all(p.geom_rgb.std(axis=0) > 0.04)  # every geom's colour varies across episodes


def test_colour_groups_share_one_draw(setup, prim_model):
    d = setup[2]
    sphere, box = prim_model.geom("sphere").id, prim_model.geom("box").id
    groups = list(range(prim_model.ngeom))
    groups[box] = sphere
    config = D.VisualDRConfig(color_interpolation=1.0, color_groups=tuple(groups))
    p = jax.jit(D.randomize_visual, static_argnames="config")(jax.random.key(3), d, config=config)
    np.testing.assert_array_equal(np.asarray(p.geom_rgb[sphere]), np.asarray(p.geom_rgb[box]))
    assert not np.array_equal(np.asarray(p.geom_rgb[sphere]), np.asarray(p.geom_rgb[0]))


def test_different_keys_give_different_images(prim_data, batch_params, render_batch):
    four = jax.tree.map(lambda x: x[:4], batch_params)
    imgs = np.asarray(render_batch(four, poses(prim_data)).rgb).astype(int)
    for i in range(4):
        for j in range(i + 1, 4):
            assert np.abs(imgs[i] - imgs[j]).mean() > 2.0, (i, j)


def test_same_key_same_params(setup):
    a = D.randomize_visual(jax.random.key(11), setup[2])
    b = D.randomize_visual(jax.random.key(11), setup[2])
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_physics_untouched(prim_model):
    before = {f: np.array(getattr(prim_model, f)) for f in
              ("geom_rgba", "mat_rgba", "light_pos", "light_dir", "light_diffuse", "cam_pos", "cam_quat", "cam_fovy",
               "geom_friction", "body_mass")}
    params = D.randomize_visual(jax.random.key(1), C.default_visual_params(prim_model))
    assert isinstance(params, C.VisualParams)
    for f, value in before.items():
        np.testing.assert_array_equal(getattr(prim_model, f), value, err_msg=f)
    # The same physics trajectory with or without DR parameters drawn in between.
    trajectories = []
    for draw in (False, True):
        data = mujoco.MjData(prim_model)
        for _ in range(20):
            if draw:
                D.randomize_visual(jax.random.key(2), C.default_visual_params(prim_model))
            mujoco.mj_step(prim_model, data)
        trajectories.append(data.qpos.copy())
    np.testing.assert_array_equal(trajectories[0], trajectories[1])


def test_random_rotation_is_a_rotation_of_bounded_angle():
    rot = np.asarray(jax.jit(D.random_rotation, static_argnums=(1, 2))(jax.random.key(4), 1000, 0.5))
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-5)
    angle = np.arccos(np.clip((np.trace(rot, axis1=-2, axis2=-1) - 1) / 2, -1, 1))
    assert angle.max() <= 0.5 + 1e-4 and abs(angle.mean() - 0.25) < 0.02
    assert jnp.asarray(rot).shape == (1000, 3, 3)
