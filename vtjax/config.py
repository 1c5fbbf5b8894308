"""Run configuration: TrainConfig and AgentConfig, the paper's variants, their one `validate`,
and their JSON form.

    cfg = TrainConfig(task="door", agent=make_config("mp_drqv2_tac_gate"))
    validate(cfg)                                  # ConfigError naming the field and the valid values
    assert from_dict(to_dict(cfg)) == cfg          # config.json's "config" object

Agent defaults are DrQ-v2's (facebookresearch/drqv2, ``cfgs/config.yaml`` and ``drqv2.yaml``)
with the paper's one change, a 600,000-transition replay (SPEC section 4). Values the paper
leaves open are marked *(choice)* here and in SPEC.

The bottom floor of vtjax: it imports nothing of the package but `_checks`, so the envs, the
agents, training and the scripts all take their names and checks from here.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing

from vtjax._checks import is_int


def field_types(cls) -> dict:
    """{field name: resolved type} of a config dataclass."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


class ConfigError(ValueError):
    """A config or argument that cannot make a run: the message names it and the valid values."""


TASKS: tuple[str, ...] = ("tactile_reach", "door", "tactile_lift")
SENSORS: tuple[str, ...] = ("camera", "tactile", "proprio", "object")  # also the observations' order
IMAGE_SENSORS = ("camera", "tactile")
VECTOR_SENSORS = ("proprio", "object")
DR_MODES: tuple[str, ...] = ("dynamics", "visual")
TRAIN_DR = (None, *DR_MODES)  # an agent's training randomisation, one `dr` of vtjax.make
FUSIONS = ("multipath", "singlepath")
# "pixels": DrQ-v2 on images (conv encoders, random shift); "state": the same actor-critic on the
# vector sensors alone, with no encoder or augmentation (DDPG with n-step returns and the std schedule).
OBSERVATIONS = ("pixels", "state")
# The sensors a run of each kind of agent takes when none are named (run.py --sensors).
DEFAULT_SENSORS = {"pixels": ("camera", "tactile", "proprio"), "state": ("proprio", "object")}
COMPUTE_DTYPES = ("float32", "bfloat16")
INT32_MAX = 2**31 - 1  # step counters and sizes are int32 on the device
# The DrQ-v2 encoder (VALID 3x3 convolutions, strides 2, 1, 1, 1) leaves a 1x1 map at 16 pixels,
# and the env's images exist to feed it, so vtjax.make and a run share this floor.
MIN_IMAGE_SIZE = 16
MAX_IMAGE_SIZE = 1024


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
    check_variant(variant)
    return dataclasses.replace(VARIANTS[variant], **overrides)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A training run: the env, the agent, and how collection and evaluation are laid out."""

    task: str = "tactile_reach"
    sensors: tuple[str, ...] = DEFAULT_SENSORS["pixels"]
    agent: AgentConfig = dataclasses.field(default_factory=lambda: make_config("mp_drqv2"))
    # "flag": the help of a positive-int command-line flag of experiments/run.py (--num-envs, ...).
    num_envs: int = dataclasses.field(default=1, metadata={"flag": "parallel training envs"})
    horizon: int = dataclasses.field(default=500, metadata={"flag": "control steps per episode"})
    image_size: int = dataclasses.field(
        default=84, metadata={"flag": f"camera and tactile image side in pixels, at least {MIN_IMAGE_SIZE}"})
    chunk_steps: int = dataclasses.field(default=500, metadata={
        "flag": "iterations (each: one step of every env) per compiled chunk: one metrics row, and the "
                "granularity of evaluation and checkpoints"})
    eval_every: int = dataclasses.field(
        default=10_000, metadata={"flag": "agent steps between evaluations, checked at chunk ends"})
    eval_episodes: int = dataclasses.field(default=5, metadata={"flag": "episodes per evaluation"})
    seed: int = 0

    @property
    def steps(self) -> int:
        return self.agent.num_train_steps


@dataclasses.dataclass(frozen=True)
class DistillConfig:
    """How a pixel student learns from a state teacher (vtjax.distill): DAgger, behaviour cloning.

    The student's own TrainConfig is a pixel run's (its agent's batch_size, lr and
    update_every_steps set the cloning updates; num_seed_frames the steps before the first).
    """

    # The probability that an env executes the teacher's action rather than the student's, per
    # env and step: linear(init, final, duration) over agent steps, DAgger's beta (choice: a
    # linear handover from the teacher's states to the student's own).
    handover: tuple[float, float, int] = (1.0, 0.0, 50_000)
    # Gaussian noise on every executed action (choice): the teacher's final exploration std, so
    # the replay holds states just off the teacher's path, labelled with the way back.
    action_noise: float = 0.1


# ---------------------------------------------------------------------- validation

def _need(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


def check_variant(variant) -> None:
    _need(isinstance(variant, str) and variant in VARIANTS,
          f"unknown agent variant {variant!r}; valid variants: {', '.join(VARIANTS)}")


def check_task(task) -> None:
    _need(isinstance(task, str) and task in TASKS, f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}")


def split_names(text: str) -> tuple[str, ...]:
    """The names in "camera,proprio" or "camera+proprio", stripped, empty ones dropped (the one
    parser of sensor and DR lists given as text)."""
    return tuple(v.strip() for v in text.replace("+", ",").split(",") if v.strip())


def parse_sensors(text: str) -> tuple[str, ...]:
    """Sensors from text ("camera,tactile,proprio"), checked (`check_sensors`) and in vtjax.make's order."""
    names = split_names(text)
    check_sensors(names)
    return tuple(s for s in SENSORS if s in names)


def check_sensors(sensors: tuple) -> None:
    """ConfigError unless `sensors` names one or more of SENSORS, each once."""
    _need(len(sensors) > 0, f"at least one sensor is needed; valid sensors: {', '.join(SENSORS)}")
    unknown = [s for s in sensors if s not in SENSORS]
    _need(not unknown, f"unknown sensor(s) {unknown}; valid sensors: {', '.join(SENSORS)}")
    _need(len(set(sensors)) == len(sensors), f"sensors listed twice: {tuple(sensors)!r}")


def check_image_size(image_size) -> None:
    _need(is_int(image_size, MIN_IMAGE_SIZE, MAX_IMAGE_SIZE),
          f"image_size must be an integer number of pixels in [{MIN_IMAGE_SIZE}, {MAX_IMAGE_SIZE}] (the DrQ-v2 "
          f"encoder's smallest input and the renderer's limit), got {image_size!r}")


def validate(config: TrainConfig | AgentConfig | DistillConfig, sensors=None) -> None:
    """ConfigError naming the problem and the valid values when `config` cannot run: a
    TrainConfig as a whole, an AgentConfig on an env with these `sensors`, or a DistillConfig."""
    if isinstance(config, DistillConfig):
        _validate_distill(config)
        return
    if isinstance(config, AgentConfig):
        _validate_agent(config, tuple(sensors))
        return
    check_task(config.task)
    check_sensors(tuple(config.sensors))
    _validate_agent(config.agent, tuple(config.sensors))
    for name in ("num_envs", "horizon", "chunk_steps", "eval_every", "eval_episodes"):
        value = getattr(config, name)
        _need(is_int(value, 1), f"{name} must be a positive integer, got {value!r}")
    check_image_size(config.image_size)
    _need(config.agent.num_train_steps > 0, f"steps must be positive, got {config.agent.num_train_steps}")
    every, n = config.agent.update_every_steps, config.num_envs
    # a zero period is _check_ranges' to report, not a division by zero here
    _need(not (every > 0 and n % every and every % n), f"num_envs ({n}) must divide or be a multiple of update_every_steps "
                                         f"({every}) so the update-to-data ratio stays exact")
    _check_ranges(config)


def _validate_agent(config: AgentConfig, sensors: tuple) -> None:
    def check(ok: bool, message: str) -> None:
        _need(ok, f"agent variant {config.variant!r}: {message}")

    check_variant(config.variant)
    check_sensors(sensors)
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
        check("camera" in sensors and "tactile" in sensors,
              f"singlepath stacks camera and tactile into one encoder, so it needs both sensors, got {sensors}; "
              "use fusion='multipath' otherwise")
    if config.tactile_gate:
        check("tactile" in sensors, f"tactile_gate needs the 'tactile' sensor, got {sensors}")
        check(config.fusion == "multipath",
              "tactile_gate gates the tactile encoder's features, which only exist with fusion='multipath'")
    if not config.tactile_aug:
        check("tactile" in sensors,
              f"tactile_aug=False (no tactile augmentation) needs the 'tactile' sensor, got {sensors}")
    if config.camera_dropout > 0.0:
        check("camera" in sensors, f"camera_dropout needs the 'camera' sensor, got {sensors}")
    check(0.0 <= config.camera_dropout < 1.0, f"camera_dropout must be in [0, 1), got {config.camera_dropout}")
    check(config.nstep >= 1, f"nstep must be >= 1, got {config.nstep}")
    check(config.frame_stack >= 1, f"frame_stack must be >= 1, got {config.frame_stack}")
    check(0.0 < config.critic_target_tau <= 1.0, f"critic_target_tau must be in (0, 1], got {config.critic_target_tau}")


def _validate_distill(config: DistillConfig) -> None:
    init, final, duration = config.handover
    _need(all(math.isfinite(v) and 0 <= v <= 1 for v in (init, final)) and is_int(duration, 1, INT32_MAX),
          f"distill.handover must be (init in [0, 1], final in [0, 1], duration >= 1 steps), got {config.handover}")
    _need(math.isfinite(config.action_noise) and config.action_noise >= 0,
          f"distill.action_noise must be a finite number >= 0, got {config.action_noise}")


_POSITIVE_AGENT_INTS = ("feature_dim", "hidden_dim", "batch_size", "update_every_steps", "replay_capacity")


def _check_ranges(cfg: TrainConfig) -> None:
    """Ranges, finiteness and the int32 limits of the device's counters: cheap, so a bad value
    never costs a compile."""
    a = cfg.agent
    for types_, obj, prefix in ((field_types(TrainConfig), cfg, ""), (field_types(AgentConfig), a, "agent.")):
        for name, tp in types_.items():
            value = getattr(obj, name)
            if tp is int:
                _need(-INT32_MAX <= value <= INT32_MAX, f"{prefix}{name} must be at most {INT32_MAX}, got {value}")
            elif tp is float:
                _need(math.isfinite(value), f"{prefix}{name} must be a finite number, got {value}")
    for name in _POSITIVE_AGENT_INTS:
        _need(getattr(a, name) > 0, f"agent.{name} must be a positive integer, got {getattr(a, name)}")
    _need(a.lr > 0, f"agent.lr must be positive, got {a.lr}")
    _need(0 < a.discount <= 1, f"agent.discount must be in (0, 1], got {a.discount}")
    init_std, final_std, duration = a.stddev_schedule
    _need(all(math.isfinite(v) and v >= 0 for v in (init_std, final_std)) and 0 < duration <= INT32_MAX,
          f"agent.stddev_schedule must be (init >= 0, final >= 0, duration >= 1), got {a.stddev_schedule}")
    _need(a.stddev_clip >= 0, f"agent.stddev_clip must be >= 0, got {a.stddev_clip}")
    _need(a.num_seed_frames >= 0, f"agent.num_seed_frames must be >= 0, got {a.num_seed_frames}")
    _need(a.shift_pad >= 0, f"agent.shift_pad must be >= 0, got {a.shift_pad}")
    _need(0 <= cfg.seed <= INT32_MAX, f"seed must be in [0, {INT32_MAX}], got {cfg.seed}")
    per_chunk = cfg.chunk_steps * cfg.num_envs
    _need(cfg.steps + per_chunk <= INT32_MAX,
          f"steps ({cfg.steps}) plus one chunk ({per_chunk}) must stay below {INT32_MAX} (an int32 step counter)")
    per_env = a.replay_capacity // cfg.num_envs
    _need(per_env > a.frame_stack + a.nstep,
          f"agent.replay_capacity {a.replay_capacity} leaves {per_env} slots per env for {cfg.num_envs} envs; "
          f"each env needs more than frame_stack + nstep = {a.frame_stack + a.nstep}")


# ---------------------------------------------------------------------- JSON form

def to_dict(cfg: TrainConfig | DistillConfig) -> dict:
    """A TrainConfig (or DistillConfig) as JSON-ready dict; the agent's fields under "agent"."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def _type_name(tp) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def coerce(value, tp, name: str):
    """`value` (a JSON value, or a string from the command line) as a field of type `tp`.

    Raises ConfigError naming the field, the expected type and the value.
    """
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    bad = ConfigError(f"{name}: expected {_type_name(tp)}, got {value!r}")
    if origin in (types.UnionType, typing.Union):
        if type(None) in args and (value is None or (isinstance(value, str) and value.lower() in ("none", "null"))):
            return None
        for arg in args:
            if arg is not type(None):
                try:
                    return coerce(value, arg, name)
                except ConfigError:
                    pass
        raise bad
    if origin is tuple:
        return _coerce_tuple(value, args, tp, name, bad)
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "yes", "no", "on", "off", "1", "0"):
            return value.lower() in ("true", "yes", "on", "1")
        raise bad
    if tp is int:
        return _coerce_int(value, bad)
    if tp is float:
        if isinstance(value, bool):
            raise bad
        if isinstance(value, (int, float)):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                raise bad from None
        raise bad
    if tp is str:
        if isinstance(value, str):
            return value
        raise bad
    raise ConfigError(f"{name}: fields of type {_type_name(tp)} cannot be set")


def _coerce_tuple(value, args, tp, name: str, bad: ConfigError) -> tuple:
    if isinstance(value, str):
        text = value.strip()
        if text.startswith("["):
            try:
                value = json.loads(text)
            except json.JSONDecodeError:
                raise bad from None
        else:
            value = [v.strip() for v in text.strip("()").split(",") if v.strip()]
    if not isinstance(value, (list, tuple)):
        raise bad
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(coerce(v, args[0], name) for v in value)
    if len(value) != len(args):
        raise ConfigError(f"{name}: expected {len(args)} values ({_type_name(tp)}), got {value!r}")
    return tuple(coerce(v, a, name) for v, a in zip(value, args))


def _coerce_int(value, bad: ConfigError) -> int:
    if isinstance(value, bool):
        raise bad
    if isinstance(value, int):
        return value
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, str):
        try:
            return int(value)
        except ValueError:
            try:
                f = float(value)
            except ValueError:
                raise bad from None
            if math.isfinite(f) and f.is_integer():
                return int(f)
    raise bad


def _field_types_of(d, cls, what: str) -> dict:
    """{field: type} of `cls`, after checking that `d` is a dict of its fields."""
    if not isinstance(d, dict):
        raise ConfigError(f"{what} config must be a JSON object, got {d!r}")
    types_ = field_types(cls)
    unknown = sorted(set(d) - set(types_))
    if unknown:
        raise ConfigError(f"unknown {what} config fields {unknown}; valid fields: {', '.join(types_)}")
    return types_


def agent_from_dict(d: dict, base: AgentConfig | None = None) -> AgentConfig:
    """An AgentConfig from `d`'s fields over `base` (default: the variant named in `d`)."""
    types_ = _field_types_of(d, AgentConfig, "agent")
    if base is None:
        variant = d.get("variant", "mp_drqv2")
        check_variant(variant)
        base = VARIANTS[variant]
    return dataclasses.replace(base, **{k: coerce(v, types_[k], f"agent.{k}") for k, v in d.items()})


def distill_from_dict(d: dict) -> DistillConfig:
    """A DistillConfig from a dict of its fields (missing ones default), validated."""
    types_ = _field_types_of(d, DistillConfig, "distill")
    config = DistillConfig(**{k: coerce(v, types_[k], f"distill.{k}") for k, v in d.items()})
    validate(config)
    return config


def from_dict(d: dict) -> TrainConfig:
    """A TrainConfig from a dict of its fields (as `to_dict` writes); missing ones default."""
    types_ = _field_types_of(d, TrainConfig, "train")
    fields = {k: coerce(v, types_[k], k) for k, v in d.items() if k != "agent"}
    if "agent" in d:
        fields["agent"] = agent_from_dict(d["agent"])
    return TrainConfig(**fields)


__all__ = ["COMPUTE_DTYPES", "DEFAULT_SENSORS", "DR_MODES", "FUSIONS", "IMAGE_SENSORS", "INT32_MAX", "MAX_IMAGE_SIZE",
           "MIN_IMAGE_SIZE", "OBSERVATIONS", "SENSORS", "TASKS", "TRAIN_DR", "VARIANTS", "VECTOR_SENSORS",
           "AgentConfig", "ConfigError", "DistillConfig", "TrainConfig", "agent_from_dict", "distill_from_dict", "check_image_size", "check_sensors",
           "check_task", "check_variant", "coerce", "field_types", "from_dict", "make_config", "parse_sensors",
           "split_names", "to_dict", "validate"]
