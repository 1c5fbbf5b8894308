"""Environments: `make(task, sensors, dr, horizon)` -> a pure reset/step env (a task `Env`
under the `Episodes` wrapper: running totals and the auto-reset)."""

from __future__ import annotations

from collections.abc import Iterable

from vtjax._checks import is_int
from vtjax.envs.base import Env, State
from vtjax.envs.tasks import TASK_CLASSES
from vtjax.envs.wrappers import Episodes, Wrapper

TASKS: tuple[str, ...] = ("tactile_reach", "door", "tactile_lift")
SENSORS: tuple[str, ...] = ("camera", "tactile", "proprio", "object")
DR_MODES: tuple[str, ...] = ("dynamics", "visual")
CAMERAS: tuple[str, ...] = ("agentview", "frontview")


def _as_tuple(value: str | Iterable[str] | None, what: str) -> tuple[str, ...]:
    if value is None:
        return ()
    if isinstance(value, str):
        value = [v for v in value.replace("+", ",").split(",") if v]
    try:
        out = tuple(value)
    except TypeError:
        raise ValueError(f"{what} must be a string or a sequence of strings, got {value!r}") from None
    for v in out:
        if not isinstance(v, str):
            raise ValueError(f"{what} must contain strings, got {v!r}")
    return out


def make(task: str, sensors: str | Iterable[str] = ("proprio",), dr: str | Iterable[str] | None = None,
         horizon: int = 500, image_size: int = 84, camera: str = "agentview", **task_kwargs) -> Episodes:
    """Builds the environment of `task` (one of TASKS): the task env under `Episodes`, whose
    `step` auto-resets (`.unwrapped` is the task env, whose `step` ends at `done`).

    sensors: any of SENSORS ("camera", "tactile", "proprio", "object"), as a tuple or "camera,proprio";
             "object" is robosuite's object-state (`Env.object_state`), for state-based agents.
    dr:      None, "dynamics", "visual", or a tuple of them: per-episode domain randomisation.
    horizon: control steps per episode (20 Hz); 500 by default.
    image_size: side (pixels) of the camera and tactile images; 84 by default.
    camera: the MJCF camera of the "camera" observation ("agentview" or "frontview").
    task_kwargs: task options (TactileReach: target="square" | "triangle" | "sphere").
    """
    if not isinstance(task, str) or task not in TASKS:
        raise ValueError(f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
    sensors = _as_tuple(sensors, "sensors")
    if not sensors:
        raise ValueError(f"at least one sensor is needed; valid sensors: {', '.join(SENSORS)}")
    for s in sensors:
        if s not in SENSORS:
            raise ValueError(f"unknown sensor {s!r}; valid sensors: {', '.join(SENSORS)}")
    if len(set(sensors)) != len(sensors):
        raise ValueError(f"sensors listed twice: {sensors!r}")
    dr = _as_tuple(dr, "dr")
    for d in dr:
        if d not in DR_MODES:
            raise ValueError(f"unknown domain randomisation {d!r}; valid: {', '.join(DR_MODES)} (or None)")
    if not is_int(horizon, 1):
        raise ValueError(f"horizon must be a positive integer number of control steps, got {horizon!r}")
    if not is_int(image_size, 8, 1024):
        raise ValueError(f"image_size must be an integer number of pixels in [8, 1024], got {image_size!r}")
    if camera not in CAMERAS:
        raise ValueError(f"unknown camera {camera!r}; valid cameras: {', '.join(CAMERAS)}")
    ordered = tuple(s for s in SENSORS if s in sensors)
    return Episodes(TASK_CLASSES[task](sensors=ordered, dr=dr, horizon=horizon, image_size=image_size,
                                       camera=camera, **task_kwargs))


__all__ = ["CAMERAS", "DR_MODES", "Env", "Episodes", "SENSORS", "State", "TASKS", "Wrapper", "make"]
