"""DR Dynamics: per-environment object physics within robosuite's ratios, robot untouched."""

import jax
import numpy as np
import pytest

import vtjax
from vtjax.envs import dr as dr_lib


@pytest.mark.parametrize("task", vtjax.TASKS)
def test_dr_dynamics_ranges_and_robot_untouched(task):
    env = vtjax.make(task, dr="dynamics")
    keys = jax.random.split(jax.random.key(0), 8)
    sys = jax.jit(jax.vmap(lambda k: dr_lib.dr_dynamics(k, env.mj_model, env.object_bodies)))(keys)
    masks = dr_lib.object_masks(env.mj_model, env.object_bodies)
    m = env.mj_model
    robot_geoms = np.isin(m.geom_bodyid, env.robot_bodies)
    assert robot_geoms.any() and not (robot_geoms & masks["geom"]).any()
    for field, (ratio, axis) in dr_lib.DYNAMICS_RATIOS.items():
        value = np.asarray(sys[field])
        nominal = np.asarray(getattr(m, field), np.float32)
        mask = masks[axis]
        # Everything that is not an object is exactly nominal (the robot, the table).
        np.testing.assert_array_equal(value[:, ~mask], np.broadcast_to(nominal[~mask], value[:, ~mask].shape))
        if not mask.any():
            continue
        obj, nom = value[:, mask], nominal[mask]
        nonzero = nom != 0
        rel = obj[:, nonzero] / nom[nonzero] - 1.0
        if field == "geom_solimp":
            continue  # clipped into (0, 1); checked below
        assert np.all(np.abs(rel) <= ratio + 1e-6), field
        if rel.size:
            # Different environments get different values.
            assert np.std(rel[:, 0]) > ratio / 10, field
    solimp = np.asarray(sys["geom_solimp"])
    assert np.all((solimp[..., :2] > 0) & (solimp[..., :2] < 1))


def test_dr_dynamics_changes_friction_per_env_in_a_batch():
    env = vtjax.make("tactile_lift", dr="dynamics", horizon=4)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(1), 4))
    friction = np.asarray(states.info["sys"]["geom_friction"])[:, env.cube_geom, 0]
    assert len(np.unique(friction)) == 4
    assert np.all(np.abs(friction - 1.0) <= 0.1 + 1e-6)


def test_no_dr_means_no_model_fields(compiled_by_task):
    c = compiled_by_task("tactile_reach")  # test_base's program: compiled once per session
    state = c.reset(c.keys())
    assert state.info["sys"] == {}
