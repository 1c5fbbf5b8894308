"""vtjax.config: the one validation of a run's config, its messages, and its JSON form."""

import ast
import dataclasses
import pathlib

import pytest

import vtjax
from vtjax.config import (MIN_IMAGE_SIZE, SENSORS, TASKS, VARIANTS, AgentConfig, ConfigError, TrainConfig, coerce,
                          field_types, from_dict, make_config, to_dict, validate)

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_train_config_round_trips_through_json_dicts():
    cfg = TrainConfig(task="door", sensors=("camera", "proprio"), num_envs=2, seed=3,
                      agent=dataclasses.replace(VARIANTS["drtd3"], batch_size=8))
    d = to_dict(cfg)
    assert d["agent"]["stddev_schedule"] == list(cfg.agent.stddev_schedule)
    assert from_dict(d) == cfg


def test_config_from_dict_rejects_unknown_fields_and_bad_types():
    with pytest.raises(ConfigError, match="unknown train config fields"):
        from_dict({"tsak": "door"})
    with pytest.raises(ValueError, match="unknown agent config fields"):
        from_dict({"agent": {"btach_size": 3}})
    with pytest.raises(ValueError, match="agent.batch_size"):
        from_dict({"agent": {"batch_size": "many"}})


@pytest.mark.parametrize("value, tp, expected", [
    ("3", int, 3), ("5e5", int, 500_000), ("500_000", int, 500_000), (4.0, int, 4),
    ("0.5", float, 0.5), (2, float, 2.0), ("true", bool, True), ("off", bool, False),
    ("none", str | None, None), ("visual", str | None, "visual"), (None, str | None, None),
    ("1,0.1,1000", tuple[float, float, int], (1.0, 0.1, 1000)),
    ([1, 0.5, 10], tuple[float, float, int], (1.0, 0.5, 10)),
    ("camera,proprio", tuple[str, ...], ("camera", "proprio")),
])
def test_coerce_parses_each_field_type(value, tp, expected):
    out = coerce(value, tp, "f")
    assert out == expected and type(out) is type(expected)


@pytest.mark.parametrize("value, tp", [("x", int), ("1.5", int), (True, int), ("maybe", bool), (1, bool),
                                       (3, str), ("1,2", tuple[float, float, int]), ("nan?", float)])
def test_coerce_rejects_values_of_the_wrong_type(value, tp):
    with pytest.raises(ConfigError, match="^f: expected"):
        coerce(value, tp, "f")


def test_field_types_cover_every_agent_field():
    assert set(field_types(AgentConfig)) == {f.name for f in dataclasses.fields(AgentConfig)}


def test_validate_raises_config_error_naming_the_field_and_the_valid_values():
    with pytest.raises(ConfigError, match="unknown task 'kitchen'; valid tasks: tactile_reach, door, tactile_lift"):
        validate(TrainConfig(task="kitchen"))
    with pytest.raises(ConfigError, match=r"unknown sensor\(s\) \['sonar'\]; valid sensors: camera, tactile"):
        validate(TrainConfig(sensors=("camera", "sonar")))
    with pytest.raises(ConfigError, match="sensors listed twice"):
        validate(TrainConfig(sensors=("camera", "camera")))
    with pytest.raises(ConfigError, match="num_envs must be a positive integer, got 0"):
        validate(TrainConfig(num_envs=0))
    with pytest.raises(ConfigError, match="agent.update_every_steps must be a positive integer, got 0"):
        validate(TrainConfig(agent=make_config("mp_drqv2", update_every_steps=0)))
    with pytest.raises(ConfigError, match=r"agent.discount must be in \(0, 1\], got 1.5"):
        validate(TrainConfig(agent=make_config("mp_drqv2", discount=1.5)))
    with pytest.raises(ConfigError, match="tactile_gate needs the 'tactile' sensor"):
        validate(make_config("mp_drqv2_tac_gate"), sensors=("camera", "proprio"))
    assert issubclass(ConfigError, ValueError)  # callers that catch ValueError keep working
    validate(TrainConfig())
    validate(TrainConfig(sensors=("proprio", "object"), agent=make_config("state_drqv2")))


def test_an_unknown_variant_gets_one_message_from_every_entry_point():
    messages = set()
    for call in (lambda: make_config("mp_drqv3"), lambda: from_dict({"agent": {"variant": "mp_drqv3"}}),
                 lambda: validate(TrainConfig(agent=dataclasses.replace(AgentConfig(), variant="mp_drqv3")))):
        with pytest.raises(ConfigError) as e:
            call()
        messages.add(str(e.value).split(": ", 1)[-1] if str(e.value).startswith("agent variant") else str(e.value))
    assert messages == {f"unknown agent variant 'mp_drqv3'; valid variants: {', '.join(VARIANTS)}"}


def test_the_env_and_the_run_share_one_image_size_floor():
    below = MIN_IMAGE_SIZE - 1
    with pytest.raises(ConfigError) as env_error:
        vtjax.make("door", sensors="camera", image_size=below)
    with pytest.raises(ConfigError) as run_error:
        validate(TrainConfig(image_size=below))
    assert str(env_error.value) == str(run_error.value) and f"[{MIN_IMAGE_SIZE}, 1024]" in str(run_error.value)
    validate(TrainConfig(image_size=MIN_IMAGE_SIZE))


def _assignments(name: str) -> list[str]:
    """The files of vtjax/ and experiments/ that assign the module-level constant `name`."""
    out = []
    for path in sorted([*(ROOT / "vtjax").rglob("*.py"), *(ROOT / "experiments").glob("*.py")]):
        for node in ast.parse(path.read_text()).body:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(
                node, ast.AnnAssign) else []
            if any(isinstance(t, ast.Name) and t.id == name for t in targets):
                out.append(str(path.relative_to(ROOT)))
    return out


@pytest.mark.parametrize("name", ["TASKS", "SENSORS", "IMAGE_SENSORS", "VECTOR_SENSORS", "DR_MODES", "TRAIN_DR",
                                  "VARIANTS", "INT32_MAX", "MIN_IMAGE_SIZE"])
def test_each_constant_is_defined_once_in_the_config_module(name):
    assert _assignments(name) == ["vtjax/config.py"]
    assert vtjax.SENSORS is SENSORS and vtjax.TASKS is TASKS


def test_each_validation_message_is_written_once():
    sources = {p: p.read_text() for p in [*(ROOT / "vtjax").rglob("*.py"), *(ROOT / "experiments").glob("*.py")]}
    for message in ("valid variants:", "valid tasks:", "valid sensors:", "image_size must be"):
        where = [str(p.relative_to(ROOT)) for p, text in sources.items() if message in text]
        assert where == ["vtjax/config.py"], (message, where)


def test_the_config_module_is_the_bottom_floor():
    # Every import, also inside functions: nothing of vtjax but the argument checks.
    tree = ast.parse((ROOT / "vtjax" / "config.py").read_text())
    names = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    names |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert {n for n in names if n.split(".")[0] == "vtjax"} == {"vtjax._checks"}
