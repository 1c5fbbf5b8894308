"""Camera and tactile observations of the tasks (the renderer wired into reset/step)."""

import jax
import numpy as np
import pytest

import vtjax
from vtjax.envs.scripted import scripted_policy

SIZE = 24


@pytest.fixture(scope="module")
def reach_rollout():
    """A scripted TactileReach episode with every sensor, per-step imprints and contacts."""
    env = vtjax.make("tactile_reach", sensors=("camera", "tactile", "proprio"), image_size=SIZE, horizon=100)
    policy = scripted_policy(env)

    def run(key):
        def body(s, _):
            s = env.step(s, policy(s))
            return s, (s.obs["tactile"], s.info["contact"], env.pad_contact(s.data), s.obs["camera"],
                       s.metrics["success"])
        return jax.lax.scan(body, env.reset(key), None, length=40)[1]

    return env, [np.asarray(x) for x in jax.jit(run)(jax.random.key(2))]


def test_observation_shapes_and_dtypes(reach_rollout):
    env, (tactile, contact, _, camera, _) = reach_rollout
    assert camera.shape == (40, SIZE, SIZE, 3) and camera.dtype == np.uint8
    assert tactile.shape == (40, SIZE, SIZE, 1) and tactile.dtype == np.uint8
    spec = env.observation_spec
    assert spec["camera"].shape == (SIZE, SIZE, 3) and spec["tactile"].shape == (SIZE, SIZE, 1)
    assert spec["proprio"].shape == (14,)


def test_imprint_zero_before_contact_and_present_on_success(reach_rollout):
    _, (tactile, contact, _, _, success) = reach_rollout
    first_touch = int(np.argmax(contact))
    assert contact.any() and first_touch > 0
    assert tactile[:first_touch].max() == 0
    assert success.any()
    assert np.all(tactile[success == 1].reshape(int(success.sum()), -1).max(axis=1) > 0)


def test_contact_flag_agrees_with_physics_contacts(reach_rollout):
    """The imprint's contact signal against MJX's contact list (pad penetration > 0.1 mm)."""
    _, (_, contact, physics, _, _) = reach_rollout
    assert physics.any()
    assert np.mean(contact == physics) >= 0.9, (contact.astype(int), physics.astype(int))


def test_camera_sees_the_scene(reach_rollout):
    _, (_, _, _, camera, _) = reach_rollout
    # Not blank, not saturated, and the arm moves so frames change.
    assert 20 < camera.mean() < 235
    assert np.abs(camera[0].astype(int) - camera[-1].astype(int)).mean() > 1


def test_gripper_has_two_tactile_channels():
    env = vtjax.make("tactile_lift", sensors=("tactile", "proprio"), image_size=16)
    assert env.observation_spec["tactile"].shape == (16, 16, 2)
    assert env.observation_spec["proprio"].shape == (18,)


def test_bad_image_size_and_camera():
    with pytest.raises(ValueError, match="image_size"):
        vtjax.make("door", sensors="camera", image_size=2)
    with pytest.raises(ValueError, match="agentview, frontview"):
        vtjax.make("door", sensors="camera", camera="topview")


def test_dr_visual_changes_images_not_physics():
    plain = vtjax.make("door", sensors=("camera", "proprio"), image_size=16)
    randomised = vtjax.make("door", sensors=("camera", "proprio"), image_size=16, dr="visual")
    keys = jax.random.split(jax.random.key(3), 3)
    a = jax.jit(jax.vmap(plain.reset))(keys)
    b = jax.jit(jax.vmap(randomised.reset))(keys)
    np.testing.assert_array_equal(np.asarray(a.data.qpos), np.asarray(b.data.qpos))
    np.testing.assert_array_equal(np.asarray(a.obs["proprio"]), np.asarray(b.obs["proprio"]))
    cams = np.asarray(b.obs["camera"]).astype(int)
    assert np.abs(cams[0] - cams[1]).mean() > 1 and np.abs(cams[1] - cams[2]).mean() > 1
    assert np.abs(cams[0] - np.asarray(a.obs["camera"][0]).astype(int)).mean() > 1
    # DR off: identical states give bit-identical images.
    again = jax.jit(jax.vmap(plain.reset))(keys)
    np.testing.assert_array_equal(np.asarray(a.obs["camera"]), np.asarray(again.obs["camera"]))


def test_dr_visual_keeps_reach_features_the_cylinder_colour():
    env = vtjax.make("tactile_reach", sensors=("camera",), image_size=16, dr="visual")
    params = jax.jit(jax.vmap(env.visual_params))(jax.random.split(jax.random.key(0), 4))
    rgb = np.asarray(params.geom_rgb)
    cylinder = env.mj_model.geom("cylinder_visual").id
    for g in env.feature_geoms:
        np.testing.assert_array_equal(rgb[:, g], rgb[:, cylinder])
    assert np.std(rgb[:, cylinder], axis=0).max() > 0
