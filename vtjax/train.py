"""Training: `make_train(config)` -> pure, jit-compiled collection + updates + evaluation.

    trainer = make_train(TrainConfig(task="tactile_reach"))
    ts = trainer.init(jax.random.key(0))
    ts, metrics = trainer.train_chunk(ts)          # chunk_steps iterations in one lax.scan
    result = trainer.evaluate(ts.agent, key)       # eval_episodes episodes, batched

Everything that touches the device runs inside these compiled functions: N vectorised envs
act and step, the replay (single frames) takes the step, and DrQ-v2 updates run at its
update-to-data ratio (one update per `update_every_steps` agent steps, summed over the N
envs). Evaluation is its own compiled, batched function (`trainer.evaluate`), which the host
loop (`vtjax.runs.loop.train_run`) calls between chunks when an evaluation is due, the same function
evaluate.py calls on saved agents; beyond that the host loop only logs, shows progress and
checkpoints between chunks.
One agent step is one 20 Hz control step of one env; `step` counts them over all envs.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

import vtjax
from vtjax._checks import check_positive_int
from vtjax.agents import drqv2, frame_stack, replay
from vtjax.agents.augment import camera_dropout
from vtjax.config import TrainConfig, validate


def replay_slots(cfg: TrainConfig) -> int:
    """Slots per env of the run's replay: its share of agent.replay_capacity, but no more than
    the run writes (whole chunks of steps, a second slot per finished episode, the first frame
    and the scratch slot), so a short run does not reserve the paper's 600k-transition replay.
    A ring that never wraps samples exactly as a larger one would."""
    a, n = cfg.agent, cfg.num_envs
    iterations = -(-cfg.steps // (n * cfg.chunk_steps)) * cfg.chunk_steps
    written = 1 + iterations + -(-iterations // cfg.horizon)
    return min(a.replay_capacity // n, max(written + 1, a.frame_stack + a.nstep + 1))


@struct.dataclass
class TrainState:
    agent: drqv2.AgentState
    buffer: replay.ReplayBuffer
    env_state: Any  # vtjax State, batched over num_envs
    frames: dict  # frame stack of the current observation, [N, S, ...]
    key: jax.Array
    step: jax.Array  # int32: agent steps taken so far, over all envs
    iteration: jax.Array  # int32: collection iterations so far


class LoopParts(NamedTuple):
    """The pure pieces of one training iteration, for layouts that arrange them differently."""

    collect: Callable  # TrainState -> (TrainState, round key, due, metrics): env step + replay insert
    update_round: Callable  # (agent, buffer, key, step) -> (agent, metrics[U]): the iteration's updates
    skipped_round: Callable  # () -> zero metrics[U] of a round that did not run
    summarize: Callable  # records[iterations] -> the chunk's summary


class Trainer(NamedTuple):
    config: TrainConfig
    env: Any
    init: Callable[[jax.Array], TrainState]
    train_chunk: Callable[[TrainState], tuple[TrainState, dict]]
    evaluate: Callable[[drqv2.AgentState, jax.Array], dict]
    iterations_per_chunk: int
    eval_env: Any  # the env `evaluate` runs (no training randomisation)
    parts: LoopParts | None = None  # the iteration's pieces (multi-seed layouts)


def env_frame(obs: dict, contact: jax.Array) -> dict:
    """A single env frame for the agent and the replay: the observations plus the contact flag."""
    return {**obs, "contact": contact}


def make_env(cfg: TrainConfig, dr=None):
    kwargs = {"image_size": cfg.image_size} if any(s in cfg.sensors for s in ("camera", "tactile")) else {}
    return vtjax.make(cfg.task, sensors=cfg.sensors, dr=dr, horizon=cfg.horizon, **kwargs)


def make_train(cfg: TrainConfig) -> Trainer:
    """The compiled functions of a run of `cfg` (see the module docstring).

    Trainers are memoised per config (the seed aside: it only picks keys, which are arguments),
    so a second run of the same config in one process reuses the compiled programs: a fresh
    trace can lower to differently named functions, which the persistent cache would miss.
    """
    validate(cfg)
    return _memoised(_make_train, cfg)._replace(config=cfg)


def _memoised(fn, cfg: TrainConfig, *args):
    try:
        return fn(dataclasses.replace(cfg, seed=0), *args)  # the seed only picks keys, which are arguments
    except TypeError:  # an unhashable field (a list for a tuple): build it uncached
        return fn.__wrapped__(cfg, *args)


def eval_env(cfg: TrainConfig, dr=None):
    """The env that evaluates `cfg`'s agents under DR `dr` (None: none), one per config and process."""
    return _memoised(_eval_env, cfg, dr)


def evaluation(cfg: TrainConfig, dr=None, episodes: int | None = None) -> Callable:
    """jit of ``(agent, key) -> evaluate(agent, eval_env(cfg, dr), key, episodes)`` (default:
    cfg.eval_episodes), one per (config, dr, episodes) and process, as make_train's trainers are."""
    return _memoised(_evaluation, cfg, dr, cfg.eval_episodes if episodes is None else episodes)


@functools.lru_cache(maxsize=8)
def _eval_env(cfg: TrainConfig, dr):
    return make_env(cfg, dr=dr)


@functools.lru_cache(maxsize=16)
def _evaluation(cfg: TrainConfig, dr, episodes: int) -> Callable:
    env = eval_env(cfg, dr)
    return jax.jit(lambda agent, key: evaluate(agent, env, key, episodes))


def _drop_camera(key, frame, p: float):
    """`frame` with camera dropout: it acts on the frames the agent collects, so acting and the
    replay both see the missing camera (per env and frame, a fraction p of training interactions)."""
    return dict(frame, camera=camera_dropout(key, frame["camera"], p))


@functools.lru_cache(maxsize=8)
def _make_train(cfg: TrainConfig) -> Trainer:
    agent_cfg = cfg.agent
    env = make_env(cfg, dr=agent_cfg.train_dr)
    n = cfg.num_envs
    _, update_period = update_schedule(cfg)
    drops_camera = agent_cfg.camera_dropout > 0 and "camera" in cfg.sensors

    drop_camera = functools.partial(_drop_camera, p=agent_cfg.camera_dropout)

    frame_spec = jax.eval_shape(lambda k: env_frame(env.reset(k).obs, env.reset(k).info["contact"]),
                                jax.random.key(0))

    def init(key: jax.Array) -> TrainState:
        k_agent, k_env, key = jax.random.split(key, 3)
        agent = drqv2.init(k_agent, agent_cfg, frame_spec, env.action_size)
        env_state = jax.vmap(env.reset)(jax.random.split(k_env, n))
        frame = env_frame(env_state.obs, env_state.info["contact"])
        if drops_camera:  # the first observation is a training interaction's too
            k_drop, key = jax.random.split(key)
            frame = drop_camera(k_drop, frame)
        buffer = replay.init(frame_spec, env.action_size, n, capacity=n * replay_slots(cfg),
                             frame_stack=agent_cfg.frame_stack, nstep=agent_cfg.nstep, discount=agent_cfg.discount)
        buffer = replay.add_first(buffer, frame)
        return TrainState(agent=agent, buffer=buffer, env_state=env_state,
                          frames=frame_stack.init(frame, agent_cfg.frame_stack), key=key,
                          step=jnp.zeros((), jnp.int32), iteration=jnp.zeros((), jnp.int32))

    def collect(ts: TrainState) -> tuple[TrainState, jax.Array, jax.Array, dict]:
        """One step of every env, into the replay; returns the state, the update round's key,
        whether the round is due and the step's metrics. The agent is left as it was."""
        key, k_act, k_rand, k_drop, k_upd = jax.random.split(ts.key, 5)
        obs = frame_stack.stack_frames(ts.frames)
        policy = drqv2.act(ts.agent, obs, ts.step, k_act)
        uniform = jax.random.uniform(k_rand, policy.shape, minval=-1.0, maxval=1.0)
        action = jnp.where(ts.step < agent_cfg.num_seed_frames, uniform, policy)
        env_state = env.batch_step(ts.env_state, action)
        frame = env_frame(env_state.obs, env_state.info["contact"])
        final = env_frame(env_state.info["final_obs"], env_state.info["final_contact"])
        if drops_camera:
            k_new, k_final = jax.random.split(k_drop)
            frame, final = drop_camera(k_new, frame), drop_camera(k_final, final)
        buffer = replay.add(ts.buffer, frame, action, env_state.reward, env_state.done, final)
        frames = frame_stack.push(ts.frames, frame, env_state.done)
        step = ts.step + n
        due = (step >= agent_cfg.num_seed_frames) & ((ts.iteration + 1) % update_period == 0)
        out = step_metrics(env_state, frame)
        ts = ts.replace(buffer=buffer, env_state=env_state, frames=frames, key=key, step=step,
                        iteration=ts.iteration + 1)
        return ts, k_upd, due, out

    return assemble(cfg, env, init, collect, drqv2.update)


def update_schedule(cfg: TrainConfig) -> tuple[int, int]:
    """(updates per update round, iterations between rounds) of `cfg`'s update-to-data ratio:
    one update per agent.update_every_steps agent steps, N agent steps per iteration."""
    n, every = cfg.num_envs, cfg.agent.update_every_steps
    return max(1, n // every), max(1, every // n)


def assemble(cfg: TrainConfig, env, init: Callable, collect: Callable, update: Callable,
             summarize: Callable | None = None) -> Trainer:
    """A Trainer from its collection step and its update.

    `collect(ts) -> (ts, round key, due, metrics)` steps the envs into `ts.buffer`;
    `update(agent, batch, key, step) -> (agent, metrics)` is one gradient step on a replay batch.
    Each iteration collects, then runs an update round when due (`update_schedule`); a chunk is
    `cfg.chunk_steps` iterations in one `lax.scan`, summarised by `summarize` (default:
    `summarize_chunk`). The RL trainer and the distillation trainer differ only in these parts.
    """
    updates_per_iter, _ = update_schedule(cfg)
    batch_size = cfg.agent.batch_size

    def update_round(agent, buffer, key, step):
        counts = replay.start_counts(buffer)  # the buffer is fixed during the round

        def one(agent, k):
            k_sample, k_update = jax.random.split(k)
            return update(agent, replay.sample(buffer, k_sample, batch_size, counts), k_update, step)
        return jax.lax.scan(one, agent, jax.random.split(key, updates_per_iter))

    # Shapes of one update round's metrics, for the branch of lax.cond that skips updates.
    state = jax.eval_shape(init, jax.random.key(0))
    metric_shapes = jax.eval_shape(lambda a, b, k, s: update_round(a, b, k, s)[1], state.agent, state.buffer,
                                   jax.random.key(0), state.step)

    def skipped_round():
        return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), metric_shapes)

    if summarize is None:
        summarize = functools.partial(summarize_chunk, updates_per_iter=updates_per_iter)

    def iteration(ts, _):
        ts, k_upd, due, out = collect(ts)
        # A scalar predicate: the update round really is skipped during the seed frames.
        agent, upd = jax.lax.cond(due, lambda: update_round(ts.agent, ts.buffer, k_upd, ts.step),
                                  lambda: (ts.agent, skipped_round()))
        return ts.replace(agent=agent), round_record(out, due, upd)

    def train_chunk(ts):
        ts, out = jax.lax.scan(iteration, ts, None, length=cfg.chunk_steps)
        return ts, summarize(out)

    parts = LoopParts(collect=collect, update_round=update_round, skipped_round=skipped_round, summarize=summarize)
    return Trainer(config=cfg, env=env, init=jax.jit(init), train_chunk=jax.jit(train_chunk, donate_argnums=0),
                   evaluate=evaluation(cfg), iterations_per_chunk=cfg.chunk_steps, eval_env=eval_env(cfg),
                   parts=parts)


def step_metrics(env_state, frame: dict) -> dict:
    """One collection step's metrics over its N envs: finished episodes' sums, rewards, contacts,
    and the non-finite values among `frame`'s float observations and the rewards (the NaN
    guard's input)."""
    done, m = env_state.done, env_state.metrics
    return {
        "episodes_done": jnp.sum(done.astype(jnp.float32)),
        "episode_return_sum": jnp.sum(jnp.where(done, m["episode_return"], 0.0)),
        "episode_success_sum": jnp.sum(jnp.where(done, m["episode_success"], 0.0)),
        "episode_contacts_sum": jnp.sum(jnp.where(done, m["episode_contacts"], 0.0)),
        "reward_mean": jnp.mean(env_state.reward),
        "contact_mean": jnp.mean(env_state.info["contact"].astype(jnp.float32)),
        "nonfinite_obs": sum(jnp.sum(~jnp.isfinite(v)) for v in jax.tree.leaves((frame, env_state.reward))
                             if jnp.issubdtype(v.dtype, jnp.floating)).astype(jnp.float32),
    }


def summarize_chunk(out: dict, updates_per_iter: int) -> dict:
    """A chunk's summary from its iterations' records (leading axis: iterations; `round_record`
    of `step_metrics`): updates run, the update rounds' mean metrics, the finished training
    episodes' means, rewards, contact rate and non-finite count."""
    updated = jnp.sum(out["updated"])
    summary = {"updates": updated * updates_per_iter}
    for k, v in out.items():
        if k.startswith("update/"):
            summary[k[len("update/"):]] = jnp.sum(v * out["updated"]) / jnp.maximum(updated, 1.0)
    episodes = jnp.sum(out["episodes_done"])
    summary["train_episodes"] = episodes
    for name in ("return", "success", "contacts"):
        summary[f"train_episode_{name}"] = jnp.sum(out[f"episode_{name}_sum"]) / jnp.maximum(episodes, 1.0)
    summary["train_reward_mean"] = jnp.mean(out["reward_mean"])
    summary["train_contact_rate"] = jnp.mean(out["contact_mean"])
    summary["nonfinite_obs"] = jnp.sum(out["nonfinite_obs"])
    return summary


def round_record(out: dict, due: jax.Array, upd: dict) -> dict:
    """One iteration's record: the collection metrics, whether it updated and the round's mean metrics."""
    return {"updated": due.astype(jnp.float32), **{f"update/{k}": jnp.mean(v, axis=0) for k, v in upd.items()}, **out}


def episode_keys(key: jax.Array, episodes: int) -> jax.Array:
    """The reset key of each of `evaluate(agent, env, key, episodes)`'s episodes: replaying
    the first m of them (videos) replays those very episodes."""
    return jax.random.split(key, episodes)


def rollout(agent: drqv2.AgentState, env, state, observe=None):
    """Full episodes of `env` from the batched reset states `state` (`jax.vmap(env.reset)`), in
    parallel, with the deterministic (mean) action: (the batched states after the last step,
    `observe(states)` of every step stacked along a leading step axis, or None without
    `observe`). The episodes of `evaluate` and of the videos; a measurement of them passes its
    own `observe`."""
    frames = frame_stack.init(env_frame(state.obs, state.info["contact"]), agent.config.frame_stack)
    key = jax.random.key(0)  # unused: the mean action draws nothing

    def body(carry, _):
        state, frames = carry
        action = drqv2.act(agent, frame_stack.stack_frames(frames), 0, key, eval_mode=True)
        state = jax.vmap(env.advance)(state, action)
        frames = frame_stack.push(frames, env_frame(state.obs, state.info["contact"]), state.done)
        return (state, frames), (None if observe is None else observe(state))

    (state, _), steps = jax.lax.scan(body, (state, frames), None, length=env.horizon)
    return state, steps


def evaluate(agent: drqv2.AgentState, env, key: jax.Array, episodes: int, dr=None) -> dict:
    """`episodes` full episodes of `env` in parallel with the deterministic (mean) action.

    Returns per-episode arrays: "return" (sum of rewards), "success" (any success step) and
    "contacts" (control steps with tactile contact). `dr` (None, "dynamics", "visual" or a
    tuple) evaluates under that randomisation instead of `env`'s own; `env` and `episodes`
    are static (wrap with `jax.jit(..., static_argnums=(1, 3))` or close over them).
    """
    check_positive_int(episodes, "episodes")
    if dr is not None:
        env = env.with_dr(dr)
    state, _ = rollout(agent, env, jax.vmap(env.reset)(episode_keys(key, episodes)))
    met = state.metrics
    return {"return": met["return"], "success": met["success_any"], "contacts": met["contacts"]}


class MultiSeedTrainer(NamedTuple):
    """Several seeds of one config in one program: every leaf of the state gains a seed axis.

    init(keys[S]) -> TrainState[S];  train_chunk(TrainState[S]) -> (TrainState[S], summary[S]);
    evaluate(agent[S], keys[S]) -> per-episode arrays [S, episodes].
    """

    trainer: Trainer
    seeds: int
    init: Callable[[jax.Array], TrainState]
    train_chunk: Callable[[TrainState], tuple[TrainState, dict]]
    evaluate: Callable[[drqv2.AgentState, jax.Array], dict]


def seed_slice(tree, i):
    """Seed `i` of a tree whose leaves carry a leading seed axis."""
    return jax.tree.map(lambda x: jax.lax.dynamic_index_in_dim(x, i, keepdims=False), tree)


def stack_seeds(trees):
    """Trees of one seed each, stacked along a new leading seed axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def init_seeds(trainer: Trainer, keys: jax.Array) -> TrainState:
    """`trainer.init` for each key of `keys[S]`, stacked along a leading seed axis."""
    return stack_seeds([trainer.init(keys[i]) for i in range(keys.shape[0])])


def evaluate_seeds(trainer: Trainer, agents: drqv2.AgentState, keys: jax.Array) -> dict:
    """`trainer.evaluate` of each seed's agent (leading axis S) with its key, stacked."""
    return stack_seeds([trainer.evaluate(seed_slice(agents, i), keys[i]) for i in range(keys.shape[0])])


def seed_map(fn, stacked, *inputs):
    """fn(state, *inputs) -> (state, out) over the leading seed axis, one seed after another, in place.

    Unlike `lax.map`, the stacked state is a `fori_loop` carry, so each seed's slice is
    updated in place and the program holds one extra seed's temporaries, not a second stack.
    `inputs` (also stacked over seeds) are read per seed and never written back.
    """
    seeds = jax.tree.leaves(stacked)[0].shape[0]
    _, out_shape = jax.eval_shape(fn, seed_slice(stacked, 0), *seed_slice(inputs, 0))
    outs = jax.tree.map(lambda a: jnp.zeros((seeds,) + a.shape, a.dtype), out_shape)

    def body(i, carry):
        stacked, outs = carry
        new, out = fn(seed_slice(stacked, i), *seed_slice(inputs, i))
        put = lambda xs, x: jax.lax.dynamic_update_index_in_dim(xs, x, i, 0)  # noqa: E731
        return jax.tree.map(put, stacked, new), jax.tree.map(put, outs, out)

    return jax.lax.fori_loop(0, seeds, body, (stacked, outs))


# How `make_multi_seed` lays out S seeds in one program.
MULTI_SEED_LAYOUTS = ("chunks", "interleaved", "vmap")


def make_multi_seed(trainer: Trainer, seeds: int, layout: str = "chunks") -> MultiSeedTrainer:
    """Trains `seeds` seeds of `trainer.config` in one compiled program.

    `layout` says how the seeds share the device:

    * ``"chunks"``: each seed's whole chunk after the other's (`seed_map`): every seed computes
      exactly what `trainer.train_chunk` computes alone.
    * ``"interleaved"``: every iteration steps all seeds' envs as one batch (S x N envs: where
      the env step is latency-bound, a larger batch should cost little more), then runs each
      seed's update round in turn on its own replay.
    * ``"vmap"``: the same, with the seeds' update rounds batched by `vmap` (on a GPU the
      convolutions become grouped convolutions).

    The interleaved layouts equal training each seed alone up to float rounding (the env and
    act programs are batched differently); tests/test_multi_seed.py checks each. `init` and
    `evaluate` call the single-seed functions per seed (already compiled) and stack or split
    the results.
    """
    check_positive_int(seeds, "seeds")
    if layout not in MULTI_SEED_LAYOUTS:
        raise ValueError(f"unknown multi-seed layout {layout!r}; valid: {', '.join(MULTI_SEED_LAYOUTS)}")

    def init(keys: jax.Array) -> TrainState:
        if keys.shape != (seeds,):
            raise ValueError(f"init needs {seeds} keys (one per seed), got shape {keys.shape}")
        return init_seeds(trainer, keys)

    def evaluate(agents: drqv2.AgentState, keys: jax.Array) -> dict:
        return evaluate_seeds(trainer, agents, keys)

    if layout == "chunks":
        chunk = jax.jit(lambda stacked: seed_map(trainer.train_chunk, stacked), donate_argnums=0)
    else:
        chunk = jax.jit(_interleaved_chunk(trainer, seeds, batched_updates=layout == "vmap"), donate_argnums=0)
    return MultiSeedTrainer(trainer=trainer, seeds=seeds, init=init, train_chunk=chunk, evaluate=evaluate)


def _interleaved_chunk(trainer: Trainer, seeds: int, batched_updates: bool):
    """train_chunk(TrainState[S]) of the interleaved layouts (see `make_multi_seed`)."""
    parts = trainer.parts

    def learn(agents, buffers, keys, steps):
        if batched_updates:
            return jax.vmap(parts.update_round)(agents, buffers, keys, steps)
        return seed_map(parts.update_round, agents, buffers, keys, steps)  # replays read in place

    def skipped():
        return jax.tree.map(lambda x: jnp.broadcast_to(x, (seeds,) + x.shape), parts.skipped_round())

    def iteration(ts: TrainState, _):
        ts, k_upd, due, out = jax.vmap(parts.collect)(ts)
        # The seeds advance in lockstep, so one scalar says whether this iteration's round is due.
        agents, upd = jax.lax.cond(due[0], lambda: learn(ts.agent, ts.buffer, k_upd, ts.step),
                                   lambda: (ts.agent, skipped()))
        return ts.replace(agent=agents), jax.vmap(round_record)(out, due, upd)

    def train_chunk(ts: TrainState) -> tuple[TrainState, dict]:
        ts, out = jax.lax.scan(iteration, ts, None, length=trainer.iterations_per_chunk)
        return ts, jax.vmap(parts.summarize, in_axes=1)(out)

    return train_chunk


def chunks_needed(cfg: TrainConfig) -> int:
    return math.ceil(cfg.steps / (cfg.chunk_steps * cfg.num_envs))
