"""vtjax.make: the public constructor and its input validation."""

import pytest

import vtjax


def test_tasks_listed():
    assert vtjax.TASKS == ("tactile_reach", "door", "tactile_lift")


@pytest.mark.parametrize("task", vtjax.TASKS)
def test_make_builds_each_task(task):
    env = vtjax.make(task)
    assert env.name == task
    assert env.horizon == 500
    assert env.action_size == (7 if task == "tactile_lift" else 6)
    assert env.mj_model.opt.timestep * env.n_substeps == pytest.approx(0.05)


def test_unknown_task_lists_valid_ones():
    with pytest.raises(ValueError, match="tactile_reach, door, tactile_lift"):
        vtjax.make("pick_place")


def test_unknown_sensor_lists_valid_ones():
    with pytest.raises(ValueError, match="valid sensors: camera, tactile, proprio"):
        vtjax.make("door", sensors=("proprio", "sonar"))


def test_unknown_dr_lists_valid_ones():
    with pytest.raises(ValueError, match="dynamics, visual"):
        vtjax.make("door", dr="weather")


@pytest.mark.parametrize("horizon", [0, -5, 2.5, "500", True])
def test_bad_horizon(horizon):
    with pytest.raises(ValueError, match="horizon"):
        vtjax.make("door", horizon=horizon)


def test_sensor_string_form():
    assert vtjax.make("door", sensors="proprio").sensors == ("proprio",)


def test_empty_and_duplicate_sensors_rejected():
    with pytest.raises(ValueError, match="at least one sensor"):
        vtjax.make("door", sensors=())
    with pytest.raises(ValueError, match="twice"):
        vtjax.make("door", sensors=("proprio", "proprio"))


def test_unknown_reach_target():
    with pytest.raises(ValueError, match="square, triangle, sphere"):
        vtjax.make("tactile_reach", target="circle")
