"""vtjax.config: the one validation of a run's config, its messages, its JSON form, and the agent's
config with the paper's variants."""

import ast
import dataclasses
import pathlib

import pytest

import vtjax
from vtjax.config import (DEFAULT_SENSORS, MIN_IMAGE_SIZE, SENSORS, TASKS, VARIANTS, AgentConfig, ConfigError,
                          TrainConfig, coerce, field_types, from_dict, make_config, to_dict, validate)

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
    for path in sorted([*(ROOT / "vtjax").rglob("*.py"), *(ROOT / "experiments").rglob("*.py")]):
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
    sources = {p: p.read_text() for p in [*(ROOT / "vtjax").rglob("*.py"), *(ROOT / "experiments").rglob("*.py")]}
    for message in ("valid variants:", "valid tasks:", "valid sensors:", "image_size must be"):
        where = [str(p.relative_to(ROOT)) for p, text in sources.items() if message in text]
        assert where == ["vtjax/config.py"], (message, where)


def test_the_config_module_is_the_bottom_floor():
    # Every import, also inside functions: nothing of vtjax but the argument checks.
    tree = ast.parse((ROOT / "vtjax" / "config.py").read_text())
    names = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    names |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert {n for n in names if n.split(".")[0] == "vtjax"} == {"vtjax._checks"}


# ---------------------------------------------------------------------- the agent's config and the variants
VTP = ("camera", "tactile", "proprio")


def test_defaults_equal_drqv2_with_the_papers_replay_size():
    config = AgentConfig()
    assert (config.feature_dim, config.hidden_dim, config.lr, config.batch_size) == (50, 1024, 1e-4, 256)
    assert (config.nstep, config.discount, config.critic_target_tau, config.update_every_steps) == (3, 0.99, 0.01, 2)
    assert (config.stddev_schedule, config.stddev_clip, config.num_seed_frames) == ((1.0, 0.1, 500_000), 0.3, 4000)
    assert (config.frame_stack, config.shift_pad, config.replay_capacity) == (3, 4, 600_000)
    assert (config.fusion, config.tactile_gate, config.tactile_aug, config.camera_dropout) == ("multipath", False, True, 0.0)


def test_variants_carry_the_papers_names_and_differ_from_the_baseline_in_one_concept():
    base = VARIANTS["mp_drqv2"]
    changed = {
        name: {f.name for f in dataclasses.fields(AgentConfig) if getattr(c, f.name) != getattr(base, f.name)} - {"variant"}
        for name, c in VARIANTS.items()
    }
    assert changed == {
        "mp_drqv2": set(),
        "sp_drqv2": {"fusion"},
        "mp_drqv2_tac_gate": {"tactile_gate"},
        "mp_drqv2_no_tac_aug": {"tactile_aug"},
        "mp_drqv2_cam_drop": {"camera_dropout"},
        "drtd3": {"nstep", "stddev_schedule"},
        "mp_drqv2_dr_dynamics": {"train_dr"},
        "mp_drqv2_dr_visual": {"train_dr"},
        # The state agent: one concept (no images), with the sizes and schedule of a state-based run.
        "state_drqv2": {"observation", "hidden_dim", "frame_stack", "lr", "stddev_schedule", "num_train_steps"},
    }
    assert all(c.variant == name for name, c in VARIANTS.items())
    assert (VARIANTS["mp_drqv2_dr_dynamics"].train_dr, VARIANTS["mp_drqv2_dr_visual"].train_dr) == ("dynamics", "visual")


def test_drtd3_has_one_step_returns_and_a_fixed_std():
    config = VARIANTS["drtd3"]
    init_std, final_std, _ = config.stddev_schedule
    assert config.nstep == 1 and init_std == final_std > 0


def test_every_pixel_variant_is_valid_with_camera_tactile_proprio():
    for config in VARIANTS.values():
        if config.observation == "pixels":
            validate(config, VTP)


def test_state_agent_takes_vector_sensors_and_refuses_images():
    config = VARIANTS["state_drqv2"]
    assert DEFAULT_SENSORS[config.observation] == ("proprio", "object")
    assert (config.hidden_dim, config.frame_stack, config.lr, config.stddev_schedule) == (256, 1, 3e-4, (1.0, 0.1, 50_000))
    for sensors in (("proprio", "object"), ("object",), ("proprio",)):
        validate(config, sensors)
    with pytest.raises(ValueError, match=r"no image encoder; drop \['camera'\].*state sensors: proprio, object"):
        validate(config, ("camera", "proprio", "object"))
    with pytest.raises(ValueError, match="unknown observation 'depth'; valid: pixels, state"):
        validate(dataclasses.replace(config, observation="depth"), ("proprio",))
    with pytest.raises(ValueError, match="needs an image sensor.*use variant 'state_drqv2'"):
        validate(make_config("mp_drqv2"), ("proprio", "object"))


def test_make_config_applies_overrides():
    assert make_config("mp_drqv2_tac_gate", batch_size=8).batch_size == 8


def test_unknown_variant_name_lists_the_valid_names():
    with pytest.raises(ValueError, match="unknown agent variant 'mp_drqv3'.*mp_drqv2_tac_gate"):
        make_config("mp_drqv3")
    with pytest.raises(ValueError, match="unknown agent variant 'custom'.*sp_drqv2"):
        validate(dataclasses.replace(AgentConfig(), variant="custom"), VTP)


@pytest.mark.parametrize(
    "variant, sensors, message",
    [
        ("mp_drqv2_tac_gate", ("camera", "proprio"), "tactile_gate needs the 'tactile' sensor"),
        ("sp_drqv2", ("camera", "proprio"), "singlepath .* needs both sensors"),
        ("sp_drqv2", ("tactile", "proprio"), "singlepath .* needs both sensors"),
        ("mp_drqv2_cam_drop", ("tactile", "proprio"), "camera_dropout needs the 'camera' sensor"),
        ("mp_drqv2_no_tac_aug", ("camera", "proprio"), "tactile_aug=False .* needs the 'tactile' sensor"),
        ("mp_drqv2", ("proprio",), "needs an image sensor"),
        ("mp_drqv2", ("camera", "sonar"), r"unknown sensor\(s\) \['sonar'\]; valid sensors: camera, tactile, proprio"),
    ],
)
def test_incompatible_sensors_are_rejected(variant, sensors, message):
    with pytest.raises(ValueError, match=message):
        validate(make_config(variant), sensors)


def test_tactile_gate_with_singlepath_is_rejected():
    with pytest.raises(ValueError, match="tactile_gate .* fusion='multipath'"):
        validate(make_config("sp_drqv2", tactile_gate=True), VTP)


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"fusion": "latepath"}, "unknown fusion 'latepath'; valid: multipath, singlepath"),
        ({"train_dr": "dr_sound"}, "unknown train_dr 'dr_sound'"),
        ({"camera_dropout": 1.0}, r"camera_dropout must be in \[0, 1\)"),
        ({"nstep": 0}, "nstep must be >= 1"),
    ],
)
def test_invalid_values_are_rejected(overrides, message):
    with pytest.raises(ValueError, match=message):
        validate(make_config("mp_drqv2", **overrides), VTP)
