"""Distillation: a pixel student learns a state teacher's policy by DAgger, in one compiled loop.

    teacher = Teacher(config=teacher_cfg, agent=teacher_agent)   # e.g. vtjax.runs.policy.load_teacher
    trainer = make_distill(student_cfg, teacher, DistillConfig())
    ts = trainer.init(jax.random.key(0))
    ts, summary = trainer.train_chunk(ts)          # chunk_steps iterations in one lax.scan
    result = trainer.evaluate(ts.agent, key)       # the student, as any pixel agent is evaluated

Each iteration steps N vectorised envs that render the student's sensors and give the
teacher's (proprio + object state) in the same step. The teacher labels every visited state
with its mean action; each env executes the teacher's action with probability beta(step)
(`DistillConfig.handover`, DAgger's mixture) and the student's mean action otherwise, both
with Gaussian noise (`action_noise`). The replay stores the student's frames with the labels,
and update rounds fit the student's encoder and actor to them (`drqv2.update_bc`) at the
student config's update-to-data ratio. The student never sees the teacher-only sensors: they
are dropped from its frames before acting and storing.

The returned `vtjax.train.Trainer` has the RL trainer's interface and evaluation, and the
student's config is an ordinary pixel run's: its policy file, checkpoints' agent and run
folder are those of a pixel agent, so evaluation, videos and the table read a student as
they read an RL run.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

import vtjax
from vtjax.agents import drqv2, frame_stack, replay
from vtjax.config import IMAGE_SENSORS, SENSORS, ConfigError, DistillConfig, TrainConfig, validate
from vtjax.train import Trainer, assemble, env_frame, replay_slots, step_metrics, summarize_chunk, update_schedule


class Teacher(NamedTuple):
    """A trained policy that labels the student's states: its run's config and its agent
    (`drqv2.policy_only` is enough: encoder and actor)."""

    config: TrainConfig
    agent: drqv2.AgentState


@struct.dataclass
class DistillState:
    agent: drqv2.AgentState  # the student
    buffer: replay.ReplayBuffer  # student frames, each slot's action the teacher's label
    env_state: Any
    frames: dict  # the student's frame stack [N, S, ...]
    teacher_frames: dict  # the teacher's frame stack [N, S_teacher, ...]
    key: jax.Array
    step: jax.Array  # int32: agent steps taken so far, over all envs
    iteration: jax.Array  # int32


def handover(dcfg: DistillConfig, step) -> jax.Array:
    """beta at agent `step`: the probability that an env executes the teacher's action."""
    init, final, duration = dcfg.handover
    mix = jnp.clip(jnp.asarray(step, jnp.float32) / duration, 0.0, 1.0)
    return (1.0 - mix) * init + mix * final


def mix(key: jax.Array, beta, label: jax.Array, student: jax.Array, noise: float) -> tuple[jax.Array, jax.Array]:
    """DAgger's mixture: per env, the teacher's action `label[N, A]` with probability `beta`, else
    the student's; plus Gaussian noise of std `noise`, clipped to [-1, 1]. Returns (actions,
    bool[N]: where the teacher's action was taken)."""
    k_choice, k_noise = jax.random.split(key)
    teacher_acts = jax.random.uniform(k_choice, label.shape[:1]) < beta
    chosen = jnp.where(teacher_acts[:, None], label, student)
    return jnp.clip(chosen + noise * jax.random.normal(k_noise, chosen.shape), -1.0, 1.0), teacher_acts


def env_sensors(cfg: TrainConfig, teacher: Teacher) -> tuple[str, ...]:
    """The sensors of the distillation env: the student's and the teacher's, in vtjax.make's order."""
    return tuple(s for s in SENSORS if s in cfg.sensors or s in teacher.config.sensors)


def check_teacher(cfg: TrainConfig, teacher: Teacher) -> None:
    """ConfigError unless `teacher` can label the states of a run of `cfg`."""
    t = teacher.config
    if t.task != cfg.task:
        raise ConfigError(f"the teacher was trained on task {t.task!r}, the student's task is {cfg.task!r}")
    if not any(s in IMAGE_SENSORS for s in cfg.sensors):
        raise ConfigError(f"a student learns from images; its sensors {cfg.sensors} have none "
                          f"({' or '.join(IMAGE_SENSORS)}); a state agent trains by RL without a teacher")
    unknown = [s for s in t.sensors if s not in SENSORS]
    if unknown:
        raise ConfigError(f"the teacher's sensors {unknown} are not sensors of vtjax's envs; valid: {', '.join(SENSORS)}")
    if any(s in IMAGE_SENSORS for s in t.sensors) and t.image_size != cfg.image_size:
        raise ConfigError(f"the teacher sees {t.image_size} px images, the student's env renders {cfg.image_size} px")
    if not isinstance(teacher.agent, drqv2.AgentState):
        raise ConfigError(f"the teacher's agent must be a drqv2.AgentState, got {type(teacher.agent).__name__}")
    if teacher.agent.config != t.agent:
        raise ConfigError("the teacher's agent does not belong to its config (another variant or settings)")


def make_distill(cfg: TrainConfig, teacher: Teacher, dcfg: DistillConfig = DistillConfig()) -> Trainer:
    """The compiled functions of a student run of `cfg` taught by `teacher` (module docstring).

    `cfg` is the student's pixel config; ConfigError when it, `dcfg` or the teacher does not fit.
    """
    validate(cfg)
    validate(dcfg)
    check_teacher(cfg, teacher)
    agent_cfg, t_agent = cfg.agent, teacher.agent
    t_stack = t_agent.config.frame_stack
    env = vtjax.make(cfg.task, sensors=env_sensors(cfg, teacher), dr=agent_cfg.train_dr, horizon=cfg.horizon,
                     image_size=cfg.image_size)
    if t_agent.action_size != env.action_size:
        raise ConfigError(f"the teacher acts in {t_agent.action_size} dimensions, {cfg.task} in {env.action_size}")
    n = cfg.num_envs
    updates_per_iter, update_period = update_schedule(cfg)

    def views(obs: dict, contact: jax.Array) -> tuple[dict, dict]:
        """(student frame, teacher frame) of one env step's observations."""
        frame = env_frame(obs, contact)
        return ({k: v for k, v in frame.items() if k in cfg.sensors or k == "contact"},
                {k: v for k, v in frame.items() if k in teacher.config.sensors or k == "contact"})

    reset = jax.eval_shape(lambda k: env.reset(k), jax.random.key(0))
    frame_spec, _ = jax.eval_shape(views, reset.obs, reset.info["contact"])

    def init(key: jax.Array) -> DistillState:
        k_agent, k_env, key = jax.random.split(key, 3)
        agent = drqv2.init(k_agent, agent_cfg, frame_spec, env.action_size)
        env_state = jax.vmap(env.reset)(jax.random.split(k_env, n))
        frame, t_frame = views(env_state.obs, env_state.info["contact"])
        buffer = replay.init(frame_spec, env.action_size, n, capacity=n * replay_slots(cfg),
                             frame_stack=agent_cfg.frame_stack, nstep=1, discount=agent_cfg.discount)
        return DistillState(agent=agent, buffer=replay.add_first(buffer, frame), env_state=env_state,
                            frames=frame_stack.init(frame, agent_cfg.frame_stack),
                            teacher_frames=frame_stack.init(t_frame, t_stack), key=key,
                            step=jnp.zeros((), jnp.int32), iteration=jnp.zeros((), jnp.int32))

    def labels(teacher_frames: dict) -> jax.Array:
        """The teacher's mean actions on its stacked observations."""
        return drqv2.act(t_agent, frame_stack.stack_frames(teacher_frames), 0, jax.random.key(0), eval_mode=True)

    def collect(ts: DistillState):
        key, k_mix, k_noise, k_upd = jax.random.split(ts.key, 4)
        label = labels(ts.teacher_frames)
        beta = handover(dcfg, ts.step)
        # Skipped while beta is 1 (only the teacher acts); under the seeds' vmap it is a select.
        student = jax.lax.cond(
            beta < 1.0,
            lambda: drqv2.act(ts.agent, frame_stack.stack_frames(ts.frames), 0, k_noise, eval_mode=True),
            lambda: label)
        action, teacher_acts = mix(k_mix, beta, label, student, dcfg.action_noise)
        env_state = env.batch_step(ts.env_state, action)
        frame, t_frame = views(env_state.obs, env_state.info["contact"])
        final, _ = views(env_state.info["final_obs"], env_state.info["final_contact"])
        # Each slot's action is the label of the frame before it: replay.sample's "action" is
        # then the teacher's action on the sampled observation.
        buffer = replay.add(ts.buffer, frame, label, env_state.reward, env_state.done, final)
        step = ts.step + n
        due = (step >= agent_cfg.num_seed_frames) & ((ts.iteration + 1) % update_period == 0)
        out = {**step_metrics(env_state, frame),
               "teacher_share": jnp.mean(teacher_acts.astype(jnp.float32)),
               "handover": beta,
               # The student's mean action against the label on the states it visits, where computed.
               "student_gap_sum": jnp.where(beta < 1.0, jnp.mean(jnp.abs(student - label)), 0.0),
               "student_gap_measured": (beta < 1.0).astype(jnp.float32)}
        ts = ts.replace(buffer=buffer, env_state=env_state, key=key, step=step, iteration=ts.iteration + 1,
                        frames=frame_stack.push(ts.frames, frame, env_state.done),
                        teacher_frames=frame_stack.push(ts.teacher_frames, t_frame, env_state.done))
        return ts, k_upd, due, out

    def summarize(out: dict) -> dict:
        summary = summarize_chunk(out, updates_per_iter)
        summary["teacher_share"] = jnp.mean(out["teacher_share"])
        summary["handover"] = out["handover"][-1]
        measured = jnp.sum(out["student_gap_measured"])
        summary["student_gap"] = jnp.sum(out["student_gap_sum"]) / jnp.maximum(measured, 1.0)
        return summary

    # Cloning leaves the critic alone and has no schedule: the agent step is not used.
    return assemble(cfg, env, init, collect, lambda agent, batch, key, step: drqv2.update_bc(agent, batch, key),
                    summarize)


def teacher_labels(teacher: Teacher, frames: dict) -> jax.Array:
    """The teacher's mean actions on single env frames (`frames[k][N, ...]`, each stacked as at
    an episode's start): what `make_distill` stores as labels on a first step."""
    obs = frame_stack.stack_frames(frame_stack.init(frames, teacher.agent.config.frame_stack))
    return drqv2.act(teacher.agent, obs, 0, jax.random.key(0), eval_mode=True)


__all__ = ["DistillState", "Teacher", "check_teacher", "env_sensors", "handover", "make_distill", "mix", "teacher_labels"]
