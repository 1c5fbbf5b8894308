"""Environments: `make(task, sensors, dr, horizon)` -> a pure reset/step env (a task `Env`
under the `Episodes` wrapper: running totals and the auto-reset)."""

from __future__ import annotations

from collections.abc import Iterable

from vtjax._checks import check_positive_int
from vtjax.config import (DR_MODES, SENSORS, TASKS, ConfigError, check_image_size, check_sensors, check_task,
                          split_names)
from vtjax.envs.base import Env, State
from vtjax.envs.tasks import TASK_CLASSES
from vtjax.envs.wrappers import Episodes, Wrapper

CAMERAS: tuple[str, ...] = ("agentview", "frontview")


def check_camera(camera, what: str = "camera") -> None:
    """ConfigError (a ValueError) unless `camera` is one of CAMERAS; `what` names the argument."""
    if camera not in CAMERAS:
        raise ConfigError(f"unknown {what} {camera!r}; valid cameras: {', '.join(CAMERAS)}")


def _as_tuple(value: str | Iterable[str] | None, what: str) -> tuple[str, ...]:
    if value is None:
        return ()
    if isinstance(value, str):
        value = split_names(value)
    try:
        out = tuple(value)
    except TypeError:
        raise ConfigError(f"{what} must be a string or a sequence of strings, got {value!r}") from None
    for v in out:
        if not isinstance(v, str):
            raise ConfigError(f"{what} must contain strings, got {v!r}")
    return out


def make(task: str, sensors: str | Iterable[str] = ("proprio",), dr: str | Iterable[str] | None = None,
         horizon: int = 500, image_size: int = 84, camera: str = "agentview", **task_kwargs) -> Episodes:
    """Builds the environment of `task` (one of TASKS): the task env under `Episodes`, whose
    `step` auto-resets (`.unwrapped` is the task env, whose `step` ends at `done`).

    sensors: any of SENSORS ("camera", "tactile", "proprio", "object"), as a tuple or "camera,proprio";
             "object" is robosuite's object-state (`Env.object_state`), for state-based agents.
    dr:      None, "dynamics", "visual", or a tuple of them: per-episode domain randomisation.
    horizon: control steps per episode (20 Hz); 500 by default.
    image_size: side (pixels) of the camera and tactile images, at least MIN_IMAGE_SIZE (16); 84 by default.
    camera: the MJCF camera of the "camera" observation ("agentview" or "frontview").
    task_kwargs: task options (TactileReach: target="square" | "triangle" | "sphere").
    Bad arguments raise `vtjax.config.ConfigError` (a ValueError) naming the valid values.
    """
    check_task(task)
    sensors = _as_tuple(sensors, "sensors")
    check_sensors(sensors)
    dr = _as_tuple(dr, "dr")
    for d in dr:
        if d not in DR_MODES:
            raise ConfigError(f"unknown domain randomisation {d!r}; valid: {', '.join(DR_MODES)} (or None)")
    check_positive_int(horizon, "horizon", ConfigError, " number of control steps")
    check_image_size(image_size)
    check_camera(camera)
    ordered = tuple(s for s in SENSORS if s in sensors)
    return Episodes(TASK_CLASSES[task](sensors=ordered, dr=dr, horizon=horizon, image_size=image_size,
                                       camera=camera, **task_kwargs))


__all__ = ["CAMERAS", "DR_MODES", "Env", "Episodes", "SENSORS", "State", "TASKS", "Wrapper", "check_camera", "make"]
