import dataclasses

import pytest

from vtjax.config import DEFAULT_SENSORS, VARIANTS, AgentConfig, make_config, validate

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
