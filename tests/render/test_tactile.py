"""Tactile imprints: zero without contact, analytic shapes, MuJoCo's contact list, exclusion, vmap."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from vtjax.render import scene as S
from vtjax.render import tactile as T

RES = 33  # odd: a pixel centre lies on the pad centre, over each feature apex
AX = 0.02  # pad half-size (m)
AZ = 0.002  # pad half-thickness: membrane h = 2 az = 4 mm
R_SPHERE = 0.006
FEATURE_TOP = 0.006  # every feature's top is 6 mm above the table
FEATURE_X = {"sphere": 0.0, "box": 0.1, "prism": 0.2}

TACTILE_XML = f"""
<mujoco model="tactile">
  <asset>
    <mesh name="prism" vertex="-.006 -.006 0  .006 -.006 0  0 -.006 .006  -.006 .006 0  .006 .006 0  0 .006 .006"/>
  </asset>
  <worldbody>
    <geom name="table" type="box" size="0.3 0.3 0.025" pos="0.1 0 -0.025"/>
    <body name="f_sphere" pos="{FEATURE_X['sphere']} 0 0"><geom name="sphere" type="sphere" size="{R_SPHERE}"/></body>
    <body name="f_box" pos="{FEATURE_X['box']} 0 0.003"><geom name="box" type="box" size="0.006 0.006 0.003"/></body>
    <body name="f_prism" pos="{FEATURE_X['prism']} 0 0"><geom name="prism" type="mesh" mesh="prism"/></body>
    <!-- Far-away distractors, so culling has something to cull. -->
    <geom name="far_sphere1" type="sphere" size="0.01" pos="0 0.2 0.01"/>
    <geom name="far_sphere2" type="sphere" size="0.01" pos="0.1 0.2 0.01"/>
    <geom name="far_box1" type="box" size="0.01 0.01 0.01" pos="0 -0.2 0.01"/>
    <geom name="far_box2" type="box" size="0.01 0.01 0.01" pos="0.2 -0.2 0.01"/>
    <body name="robot" pos="0 0 0.1">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <geom name="palm" type="box" size="0.03 0.03 0.01" pos="0 0 0.013"/>
      <body name="finger" pos="0.017 0 0">
        <geom name="lip" type="box" size="0.002 0.02 0.0015" pos="0 0 -0.0005"/>
      </body>
      <!-- Pad membrane normal (+z local) points down, at the objects. -->
      <geom name="pad" type="box" size="{AX} {AX} {AZ}" euler="180 0 0"/>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="session")
def tac_model():
    return mujoco.MjModel.from_xml_string(TACTILE_XML)


@pytest.fixture(scope="session")
def sensor(tac_model):
    return T.tactile_sensor(tac_model, "pad", exclude_geoms=S.subtree_geoms(tac_model, "robot"), resolution=RES)


@pytest.fixture(scope="session")
def jit_imprint():
    return jax.jit(T.imprint)


def _state(model, x, penetration):
    """Data with the pad centred over x and its front face ``penetration`` (m) below the feature tops."""
    data = mujoco.MjData(model)
    data.qpos[:] = [x, FEATURE_TOP - penetration + AZ - 0.1]
    mujoco.mj_forward(model, data)
    return data


def _imprint(jit_imprint, sensor, data):
    return np.asarray(jit_imprint(sensor, jnp.asarray(data.geom_xpos), jnp.asarray(data.geom_xmat)), np.float64)


def _pixel_xy():
    """World (x, y) offsets of pixel centres from the pad centre; the pad is flipped about x."""
    c = -AX + (np.arange(RES) + 0.5) * 2 * AX / RES
    local_x, local_y = np.meshgrid(c, -c)
    return local_x, -local_y  # euler 180 about x: world y = -local y


def _analytic(name, penetration):
    """Expected imprint (m) of a feature pressed ``penetration`` into the pad's front face."""
    x, y = _pixel_xy()
    if name == "sphere":
        rho2 = x * x + y * y
        height = np.where(rho2 <= R_SPHERE ** 2, np.sqrt(np.maximum(R_SPHERE ** 2 - rho2, 0.0)), -np.inf)
    elif name == "box":
        height = np.where((np.abs(x) <= 0.006) & (np.abs(y) <= 0.006), FEATURE_TOP, -np.inf)
    else:  # 45-degree ridge along y
        height = np.where((np.abs(x) <= 0.006) & (np.abs(y) <= 0.006), FEATURE_TOP - np.abs(x), -np.inf)
    return np.clip(height - (FEATURE_TOP - penetration), 0.0, 2 * AZ)


def test_defaults(sensor):
    import vtjax.render

    assert vtjax.render.imprint is T.imprint and vtjax.render.contact_signal is T.contact_signal
    assert sensor.membrane_m == pytest.approx(2 * AZ)
    assert T.DEFAULT_RESOLUTION == 84
    assert T.DEFAULT_CONTACT_THRESHOLD_M == pytest.approx(1e-4)


def test_no_contact_gives_exactly_zero(tac_model, sensor, jit_imprint):
    for name, x in FEATURE_X.items():
        img = _imprint(jit_imprint, sensor, _state(tac_model, x, -0.0005))
        assert img.shape == (RES, RES)
        assert np.all(img == 0.0), name
        assert not bool(T.contact_signal(img))


@pytest.mark.parametrize("name", ["sphere", "box", "prism"])
def test_imprint_grows_with_penetration_and_matches_the_shape(tac_model, sensor, jit_imprint, name):
    peaks, areas = [], []
    for penetration in (0.0005, 0.001, 0.002, 0.003):
        img = _imprint(jit_imprint, sensor, _state(tac_model, FEATURE_X[name], penetration))
        # Pixel-exact analytic imprint, up to float32 and the pad's float pose.
        np.testing.assert_allclose(img, _analytic(name, penetration), atol=2e-6)
        peaks.append(img.max())
        areas.append((img > 0).sum())
    np.testing.assert_allclose(peaks, [0.0005, 0.001, 0.002, 0.003], atol=2e-6)
    assert np.all(np.diff(areas) >= 0)
    if name != "box":  # a flat top touches with its whole face at once
        assert areas[-1] > areas[0]


def test_features_give_distinguishable_imprints(tac_model, sensor, jit_imprint):
    imgs = {name: _imprint(jit_imprint, sensor, _state(tac_model, x, 0.002)) for name, x in FEATURE_X.items()}
    contact = {name: img[img > 1e-4] for name, img in imgs.items()}
    # Box: flat plateau. Sphere and prism: peaked, the prism's ridge running along one image axis.
    assert contact["box"].std() < 1e-6
    assert contact["sphere"].std() > 2e-4 and contact["prism"].std() > 2e-4
    prism_rows = imgs["prism"].max(axis=1)  # ridge along world y = image rows
    prism_cols = imgs["prism"].max(axis=0)
    assert (prism_rows > 1e-3).sum() > 3 * (prism_cols > 1e-3).sum()
    sphere_rows, sphere_cols = (imgs["sphere"].max(axis=1) > 1e-3).sum(), (imgs["sphere"].max(axis=0) > 1e-3).sum()
    assert abs(int(sphere_rows) - int(sphere_cols)) <= 1
    for a in imgs:
        for b in imgs:
            if a < b:
                rel = np.abs(imgs[a] - imgs[b]).sum() / max(imgs[a].sum(), imgs[b].sum())
                assert rel > 0.3, (a, b, rel)


def _mujoco_pad_contact(model, data):
    pad = model.geom("pad").id
    return any(pad in (c.geom1, c.geom2) and c.dist < 0 for c in data.contact[:data.ncon])


def test_contact_signal_agrees_with_mujoco_contacts(tac_model, sensor, jit_imprint):
    checked = 0
    for x in (*FEATURE_X.values(), 0.05):  # 0.05: between features, only the table is reachable
        for penetration in (-0.003, -0.001, -0.0003, 0.0003, 0.001, 0.002):
            data = _state(tac_model, x, penetration)
            ours = bool(T.contact_signal(_imprint(jit_imprint, sensor, data)))
            assert ours == _mujoco_pad_contact(tac_model, data), (x, penetration)
            checked += ours
    assert checked >= 9  # contacts occurred over all three features
    # The table itself: pad 1 mm into the table between features.
    data = mujoco.MjData(tac_model)
    data.qpos[:] = [0.05, AZ - 0.001 - 0.1]
    mujoco.mj_forward(tac_model, data)
    img = _imprint(jit_imprint, sensor, data)
    assert _mujoco_pad_contact(tac_model, data) and bool(T.contact_signal(img))
    np.testing.assert_allclose(img[img > 0].min(), 0.001, atol=2e-6)


def test_robot_geoms_are_excluded(tac_model, sensor, jit_imprint):
    data = _state(tac_model, 0.05, -0.002)  # nothing but the robot's own finger lip near the pad
    unexcluded = T.tactile_sensor(tac_model, "pad", resolution=RES, collide_only=False)
    seen = _imprint(jit_imprint, unexcluded, data)
    assert seen.max() > 1e-3  # the lip sits inside the membrane volume
    assert np.all(_imprint(jit_imprint, sensor, data) == 0.0)
    lip = tac_model.geom("lip").id
    assert lip not in sensor.scene.geom_ids and lip in unexcluded.scene.geom_ids


def test_culling_matches_dense(tac_model, sensor, jit_imprint):
    culled = T.tactile_sensor(tac_model, "pad", exclude_geoms=S.subtree_geoms(tac_model, "robot"),
                              resolution=RES, max_per_type=2)
    assert len(culled.scene.ids_of(S.BOX)) == 4 and len(culled.scene.ids_of(S.SPHERE)) == 3
    for name, x in FEATURE_X.items():
        data = _state(tac_model, x, 0.002)
        np.testing.assert_array_equal(_imprint(jit_imprint, culled, data), _imprint(jit_imprint, sensor, data))


def test_jit_vmap_over_states_equals_one_at_a_time(tac_model, sensor):
    states = [_state(tac_model, x, p) for x, p in ((0.0, 0.001), (0.1, 0.002), (0.2, 0.003), (0.05, -0.001))]
    xpos = jnp.stack([jnp.asarray(d.geom_xpos) for d in states])
    xmat = jnp.stack([jnp.asarray(d.geom_xmat) for d in states])
    batched = np.asarray(jax.jit(jax.vmap(T.imprint, in_axes=(None, 0, 0)))(sensor, xpos, xmat))
    single = jax.jit(T.imprint)
    for i in range(len(states)):
        np.testing.assert_allclose(batched[i], np.asarray(single(sensor, xpos[i], xmat[i])), atol=1e-7)
    flags = np.asarray(jax.vmap(T.contact_signal)(jnp.asarray(batched)))
    np.testing.assert_array_equal(flags, [True, True, True, False])


def test_to_uint8_scales_membrane_to_255():
    img = jnp.array([[0.0, 0.002], [0.004, 0.005]])
    np.testing.assert_array_equal(np.asarray(T.to_uint8(img, 0.004)), [[0, 128], [255, 255]])
