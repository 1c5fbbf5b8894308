"""Agent configuration: one frozen dataclass and the paper's variants by name.

Defaults are DrQ-v2's (facebookresearch/drqv2, ``cfgs/config.yaml`` and ``drqv2.yaml``) with
the paper's one change, a 600,000-transition replay (SPEC section 4). Values the paper leaves
open are marked *(choice)* here and in SPEC.

    config = vtjax.agents.make_config("mp_drqv2_tac_gate")
    validate(config, sensors=("camera", "tactile", "proprio"))
"""

from __future__ import annotations

import dataclasses

FUSIONS = ("multipath", "singlepath")
TRAIN_DR = (None, "dynamics", "visual")  # the `dr` names of vtjax.make
IMAGE_SENSORS = ("camera", "tactile")
VECTOR_SENSORS = ("proprio", "object")
SENSORS = ("camera", "tactile", "proprio", "object")
# "pixels": DrQ-v2 on images (conv encoders, random shift); "state": the same actor-critic on the
# vector sensors alone, with no encoder or augmentation (DDPG with n-step returns and the std schedule).
OBSERVATIONS = ("pixels", "state")
# The sensors a run of each kind of agent takes when none are named (run.py --sensors).
DEFAULT_SENSORS = {"pixels": ("camera", "tactile", "proprio"), "state": ("proprio", "object")}
COMPUTE_DTYPES = ("float32", "bfloat16")


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    """Every hyperparameter of a DrQ-v2-family agent; one agent step = one 20 Hz control step."""

    variant: str = "mp_drqv2"
    observation: str = "pixels"  # OBSERVATIONS: images through conv encoders, or vector state alone.
    fusion: str = "multipath"  # one encoder per image modality, or "singlepath": one shared.
    tactile_gate: bool = False  # hard contact gate on the tactile features (paper IV-A).
    tactile_aug: bool = True  # random shift on tactile images as well as camera images.
    camera_dropout: float = 0.0  # fraction of training interactions with the camera zeroed.
    train_dr: str | None = None  # training-env domain randomisation, passed as vtjax.make(dr=...).

    # Networks (DrQ-v2).
    feature_dim: int = 50
    hidden_dim: int = 1024
    # Arithmetic of the convolutions and matrix products; parameters, Adam state, LayerNorm
    # and the losses stay float32 either way ("bfloat16" halves the encoder's memory traffic).
    compute_dtype: str = "float32"
    # Optimisation (DrQ-v2): Adam for encoder, actor and critic alike.
    lr: float = 1e-4
    batch_size: int = 256
    nstep: int = 3
    discount: float = 0.99
    critic_target_tau: float = 0.01
    update_every_steps: int = 2
    # Exploration: std = linear(init, final, duration) over agent steps, clipped at
    # stddev_clip in the target and actor updates; uniform actions for the seed frames.
    stddev_schedule: tuple[float, float, int] = (1.0, 0.1, 500_000)
    stddev_clip: float = 0.3
    num_seed_frames: int = 4000
    # Data (DrQ-v2 frame stack and shift; replay size from the paper).
    frame_stack: int = 3
    shift_pad: int = 4
    replay_capacity: int = 600_000
    num_train_steps: int = 500_000


# Camera dropout fraction (choice): the paper gives none. With 0.5 the camera is seen on half
# the training steps, enough to learn the visual reach, while the other half can only be
# solved from touch and proprio; Table I shows Cam Drop costing about half the return, which
# points to a large fraction rather than a few percent.
CAMERA_DROPOUT_P = 0.5
# DrTD3 fixed exploration std (choice): TD3's target-policy smoothing noise, 0.2; DrQ-v2 uses
# the same std for exploration and for the (clipped) target smoothing, so one value serves both.
DRTD3_STDDEV = 0.2

_BASE = AgentConfig()

# The state-based agent (choices). Width 256: the hidden layers of the state-based SAC / TD3
# baselines of robosuite's benchmark. One frame: the object state and joint velocities already
# carry what a stack would add. lr 3e-4: those baselines' Adam rate, for networks 4x narrower
# than DrQ-v2's. std linear(1.0, 0.1, 50k): DrQ-v2's easy-task schedule (100k frames at action
# repeat 2), so a 100k-300k-step run explores at the final std for most of it.
STATE_DRQV2 = dataclasses.replace(
    _BASE, variant="state_drqv2", observation="state", hidden_dim=256, frame_stack=1, lr=3e-4,
    stddev_schedule=(1.0, 0.1, 50_000), num_train_steps=300_000)

VARIANTS: dict[str, AgentConfig] = {
    "mp_drqv2": _BASE,
    "sp_drqv2": dataclasses.replace(_BASE, variant="sp_drqv2", fusion="singlepath"),
    "mp_drqv2_tac_gate": dataclasses.replace(_BASE, variant="mp_drqv2_tac_gate", tactile_gate=True),
    "mp_drqv2_no_tac_aug": dataclasses.replace(_BASE, variant="mp_drqv2_no_tac_aug", tactile_aug=False),
    "mp_drqv2_cam_drop": dataclasses.replace(_BASE, variant="mp_drqv2_cam_drop", camera_dropout=CAMERA_DROPOUT_P),
    "drtd3": dataclasses.replace(
        _BASE, variant="drtd3", nstep=1, stddev_schedule=(DRTD3_STDDEV, DRTD3_STDDEV, 1)
    ),
    "mp_drqv2_dr_dynamics": dataclasses.replace(_BASE, variant="mp_drqv2_dr_dynamics", train_dr="dynamics"),
    "mp_drqv2_dr_visual": dataclasses.replace(_BASE, variant="mp_drqv2_dr_visual", train_dr="visual"),
    "state_drqv2": STATE_DRQV2,
}


def make_config(variant: str, **overrides) -> AgentConfig:
    """The registered config of `variant`, with dataclass fields replaced by `overrides`."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown agent variant {variant!r}; valid variants: {', '.join(VARIANTS)}")
    return dataclasses.replace(VARIANTS[variant], **overrides)


def validate(config: AgentConfig, sensors) -> None:
    """Raises ValueError when `config` cannot run on an env with these `sensors`."""
    sensors = tuple(sensors)

    def check(ok: bool, message: str) -> None:
        if not ok:
            raise ValueError(f"agent variant {config.variant!r}: {message}")

    check(config.variant in VARIANTS, f"unknown variant name; valid variants: {', '.join(VARIANTS)}")
    unknown = [s for s in sensors if s not in SENSORS]
    check(not unknown, f"unknown sensors {unknown}; valid sensors: {', '.join(SENSORS)}")
    check(config.observation in OBSERVATIONS,
          f"unknown observation {config.observation!r}; valid: {', '.join(OBSERVATIONS)}")
    if config.observation == "state":
        images = [s for s in sensors if s in IMAGE_SENSORS]
        check(not images, f"a state agent has no image encoder; drop {images} from the sensors, or use a pixel "
                          f"variant; state sensors: {', '.join(VECTOR_SENSORS)}")
        check(any(s in sensors for s in VECTOR_SENSORS),
              f"needs a state sensor ({' or '.join(VECTOR_SENSORS)}), got {sensors}")
    else:
        check(any(s in sensors for s in IMAGE_SENSORS),
              f"needs an image sensor ({' or '.join(IMAGE_SENSORS)}), got {sensors}; for the vector sensors "
              "alone use variant 'state_drqv2'")
    check(config.fusion in FUSIONS, f"unknown fusion {config.fusion!r}; valid: {', '.join(FUSIONS)}")
    check(config.compute_dtype in COMPUTE_DTYPES,
          f"unknown compute_dtype {config.compute_dtype!r}; valid: {', '.join(COMPUTE_DTYPES)}")
    check(config.train_dr in TRAIN_DR, f"unknown train_dr {config.train_dr!r}; valid: {TRAIN_DR}")
    if config.fusion == "singlepath":
        check(
            "camera" in sensors and "tactile" in sensors,
            f"singlepath stacks camera and tactile into one encoder, so it needs both sensors, got {sensors}; "
            "use fusion='multipath' otherwise",
        )
    if config.tactile_gate:
        check("tactile" in sensors, f"tactile_gate needs the 'tactile' sensor, got {sensors}")
        check(
            config.fusion == "multipath",
            "tactile_gate gates the tactile encoder's features, which only exist with fusion='multipath'",
        )
    if not config.tactile_aug:
        check("tactile" in sensors, f"tactile_aug=False (no tactile augmentation) needs the 'tactile' sensor, got {sensors}")
    if config.camera_dropout > 0.0:
        check("camera" in sensors, f"camera_dropout needs the 'camera' sensor, got {sensors}")
    check(0.0 <= config.camera_dropout < 1.0, f"camera_dropout must be in [0, 1), got {config.camera_dropout}")
    check(config.nstep >= 1, f"nstep must be >= 1, got {config.nstep}")
    check(config.frame_stack >= 1, f"frame_stack must be >= 1, got {config.frame_stack}")
    check(0.0 < config.critic_target_tau <= 1.0, f"critic_target_tau must be in (0, 1], got {config.critic_target_tau}")
