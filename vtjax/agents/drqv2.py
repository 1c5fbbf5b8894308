"""DrQ-v2 (and DrTD3) as pure functions over an explicit `AgentState`.

    state = drqv2.init(key, config, obs_spec, action_size)
    action = drqv2.act(state, obs, step, key, eval_mode=False)       # obs: stacked, batched
    state, metrics = drqv2.update(state, batch, key, step)           # batch: replay.sample(...)
    state, metrics = drqv2.update_bc(state, batch, key)              # batch["action"]: labels

One update is DrQ-v2's: augment obs and next_obs with independent random shifts, encode;
update encoder + critic on the critic loss (target r_n + discount^n * min(Q1', Q2') at a next
action from the actor with clipped noise, next features without gradient); update the actor on
the detached features against the updated critic; then move the target critic by tau toward
the critic. The encoder learns through the critic loss only; there is no target encoder.
DrTD3 is the same update with the `drtd3` config (n = 1, fixed std). `update_bc` is behaviour
cloning instead (vtjax.distill): encoder and actor fitted to labelled actions, critic untouched.

`config` and `action_size` are static fields of the state, so ``jax.jit(act)`` and
``jax.jit(update)`` need no static arguments; `step` and `eval_mode` may be traced.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from vtjax.agents import frame_stack
from vtjax.agents.augment import random_shift
from vtjax.agents.networks import Actor, Critic, MultimodalEncoder
from vtjax.config import SENSORS, AgentConfig, validate

ACTION_EPS = 1e-6  # DrQ-v2's TruncatedNormal keeps samples inside (-1, 1) by this margin


@struct.dataclass
class AgentState:
    params: dict  # {"encoder", "actor", "critic"}: flax variables of each network
    critic_target: dict  # flax variables of the target critic
    opt_state: dict  # {"encoder", "actor", "critic"}: Adam states
    config: AgentConfig = struct.field(pytree_node=False)
    action_size: int = struct.field(pytree_node=False)


def _networks(config: AgentConfig, action_size: int):
    dtype = jnp.dtype(config.compute_dtype)
    return (
        MultimodalEncoder(config.fusion, config.tactile_gate, dtype),
        Actor(action_size, config.feature_dim, config.hidden_dim, dtype),
        Critic(config.feature_dim, config.hidden_dim, dtype),
    )


def _adam(config: AgentConfig) -> optax.GradientTransformation:
    return optax.adam(config.lr)


def stddev(config: AgentConfig, step) -> jax.Array:
    """Exploration std at agent `step`: DrQ-v2's linear(init, final, duration) schedule."""
    init_std, final_std, duration = config.stddev_schedule
    mix = jnp.clip(jnp.asarray(step, jnp.float32) / duration, 0.0, 1.0)
    return (1.0 - mix) * init_std + mix * final_std


def _clamp(action: jax.Array) -> jax.Array:
    """Clamps into (-1, 1) with a straight-through gradient, like DrQ-v2's TruncatedNormal."""
    return action + jax.lax.stop_gradient(jnp.clip(action, -1.0 + ACTION_EPS, 1.0 - ACTION_EPS) - action)


def sample_action(key: jax.Array, mu: jax.Array, std, clip: float | None = None) -> jax.Array:
    """DrQ-v2 TruncatedNormal.sample: mu + clip(std * eps, -clip, clip), clamped into (-1, 1)."""
    noise = std * jax.random.normal(key, mu.shape, mu.dtype)
    if clip is not None:
        noise = jnp.clip(noise, -clip, clip)
    return _clamp(mu + noise)


def init(key: jax.Array, config: AgentConfig, obs_spec: dict, action_size: int) -> AgentState:
    """Fresh agent for single-env frames described by `obs_spec` (see `replay.init`).

    `obs_spec` holds one env frame's fields (camera, tactile, proprio, contact), unstacked;
    the agent itself sees `config.frame_stack` of them (`frame_stack.stack_frames`).
    """
    validate(config, [k for k in obs_spec if k in SENSORS])
    if config.tactile_gate and "contact" not in obs_spec:
        raise ValueError("tactile_gate needs the 'contact' field (env info['contact']) in obs_spec")
    frames = {k: jnp.zeros((1, config.frame_stack) + tuple(s.shape), s.dtype) for k, s in obs_spec.items()}
    obs = frame_stack.stack_frames(frames)
    encoder, actor, critic = _networks(config, action_size)
    k_encoder, k_actor, k_critic = jax.random.split(key, 3)
    encoder_params = encoder.init(k_encoder, obs)
    features = encoder.apply(encoder_params, obs)
    params = {
        "encoder": encoder_params,
        "actor": actor.init(k_actor, features),
        "critic": critic.init(k_critic, features, jnp.zeros((1, action_size))),
    }
    adam = _adam(config)
    return AgentState(
        params=params,
        critic_target=params["critic"],
        opt_state={name: adam.init(p) for name, p in params.items()},
        config=config,
        action_size=action_size,
    )


def policy_only(state: AgentState) -> AgentState:
    """`state` with only what acting needs: the encoder and actor variables, no critic, target
    critic or optimiser state. `act` and `vtjax.train.evaluate` take it like the whole agent;
    `vtjax.runs.policy.save_policy` / `load_policy` store and read exactly this."""
    return state.replace(params={k: state.params[k] for k in ("encoder", "actor")}, critic_target={}, opt_state={})


def act(state: AgentState, obs: dict, step, key: jax.Array, eval_mode=False) -> jax.Array:
    """Actions[N, A] for stacked observations obs[N, ...]: the mean in eval mode, else a sample.

    Exploration noise is N(0, stddev(step)) unclipped, as in DrQ-v2's act; the uniform seed
    actions of the first `config.num_seed_frames` steps are the training loop's.
    """
    encoder, actor, _ = _networks(state.config, state.action_size)
    mu = actor.apply(state.params["actor"], encoder.apply(state.params["encoder"], obs))
    explore = sample_action(key, mu, stddev(state.config, step))
    return jnp.where(eval_mode, mu, explore)


def augment(key: jax.Array, obs: dict, config: AgentConfig) -> dict:
    """Random shift of the camera and (if config.tactile_aug) tactile images of obs[B, ...].

    Multipath shifts each modality independently; singlepath gives both the same shift, as
    the one stacked image it encodes.
    """
    k_camera, k_tactile = jax.random.split(key)
    if config.fusion == "singlepath":
        k_tactile = k_camera
    obs = dict(obs)
    if "camera" in obs:
        obs["camera"] = random_shift(k_camera, obs["camera"], config.shift_pad)
    if "tactile" in obs and config.tactile_aug:
        obs["tactile"] = random_shift(k_tactile, obs["tactile"], config.shift_pad)
    return obs


def update_critic(state: AgentState, batch: dict, key: jax.Array, step) -> tuple[AgentState, jax.Array, dict]:
    """Encoder + critic step on the TD loss; returns the new state, the obs features, metrics.

    `batch` holds already augmented ``obs``/``next_obs``. The returned features come from the
    encoder before this step, as DrQ-v2 encodes once and reuses them for the actor.
    """
    config = state.config
    encoder, actor, critic = _networks(config, state.action_size)
    params = state.params
    next_features = jax.lax.stop_gradient(encoder.apply(params["encoder"], batch["next_obs"]))
    next_mu = actor.apply(params["actor"], next_features)
    next_action = sample_action(key, next_mu, stddev(config, step), config.stddev_clip)
    target_q1, target_q2 = critic.apply(state.critic_target, next_features, next_action)
    target_q = jax.lax.stop_gradient(batch["reward"] + batch["discount"] * jnp.minimum(target_q1, target_q2))

    def loss_fn(trained):
        features = encoder.apply(trained["encoder"], batch["obs"])
        q1, q2 = critic.apply(trained["critic"], features, batch["action"])
        loss = jnp.mean((q1 - target_q) ** 2) + jnp.mean((q2 - target_q) ** 2)
        return loss, (features, q1, q2)

    trained = {"encoder": params["encoder"], "critic": params["critic"]}
    (loss, (features, q1, q2)), grads = jax.value_and_grad(loss_fn, has_aux=True)(trained)
    adam = _adam(config)
    new_params, new_opt = dict(params), dict(state.opt_state)
    for name in trained:
        updates, new_opt[name] = adam.update(grads[name], state.opt_state[name], params[name])
        new_params[name] = optax.apply_updates(params[name], updates)
    metrics = {
        "critic_loss": loss,
        "critic_q1": jnp.mean(q1),
        "critic_q2": jnp.mean(q2),
        "critic_target_q": jnp.mean(target_q),
    }
    return state.replace(params=new_params, opt_state=new_opt), features, metrics


def update_actor(state: AgentState, features: jax.Array, key: jax.Array, step) -> tuple[AgentState, dict]:
    """Actor step: maximise min(Q1, Q2) of a clipped-noise action on detached `features`."""
    config = state.config
    _, actor, critic = _networks(config, state.action_size)
    features = jax.lax.stop_gradient(features)
    std = stddev(config, step)

    def loss_fn(actor_params):
        action = sample_action(key, actor.apply(actor_params, features), std, config.stddev_clip)
        q1, q2 = critic.apply(state.params["critic"], features, action)
        return -jnp.mean(jnp.minimum(q1, q2))

    loss, grads = jax.value_and_grad(loss_fn)(state.params["actor"])
    updates, actor_opt = _adam(config).update(grads, state.opt_state["actor"], state.params["actor"])
    params = {**state.params, "actor": optax.apply_updates(state.params["actor"], updates)}
    opt_state = {**state.opt_state, "actor": actor_opt}
    return state.replace(params=params, opt_state=opt_state), {"actor_loss": loss, "stddev": std}


def update_target(state: AgentState) -> AgentState:
    """target <- tau * critic + (1 - tau) * target."""
    target = optax.incremental_update(state.params["critic"], state.critic_target, state.config.critic_target_tau)
    return state.replace(critic_target=target)


def update(state: AgentState, batch: dict, key: jax.Array, step) -> tuple[AgentState, dict]:
    """One DrQ-v2 update on a replay batch (`replay.sample`): critic, actor, target critic."""
    k_obs, k_next, k_critic, k_actor = jax.random.split(key, 4)
    batch = {
        **batch,
        "obs": augment(k_obs, batch["obs"], state.config),
        "next_obs": augment(k_next, batch["next_obs"], state.config),
    }
    state, features, critic_metrics = update_critic(state, batch, k_critic, step)
    state, actor_metrics = update_actor(state, features, k_actor, step)
    state = update_target(state)
    metrics = {"batch_reward": jnp.mean(batch["reward"]), **critic_metrics, **actor_metrics}
    if "contact" in batch["obs"]:
        metrics["batch_contact"] = jnp.mean(batch["obs"]["contact"].astype(jnp.float32))
    return state, metrics


def update_bc(state: AgentState, batch: dict, key: jax.Array) -> tuple[AgentState, dict]:
    """One behaviour-cloning step on `batch["obs"]` (augmented here, like `update`) and its
    labels `batch["action"]`: encoder and actor together by Adam on the mean squared error of
    the actor's mean action; the critic and its target are left as they are."""
    config = state.config
    encoder, actor, _ = _networks(config, state.action_size)
    obs = augment(key, batch["obs"], config)
    labels = batch["action"]

    def loss_fn(trained):
        mu = actor.apply(trained["actor"], encoder.apply(trained["encoder"], obs))
        return jnp.mean((mu - labels) ** 2), mu

    trained = {"encoder": state.params["encoder"], "actor": state.params["actor"]}
    (loss, mu), grads = jax.value_and_grad(loss_fn, has_aux=True)(trained)
    adam = _adam(config)
    params, opt_state = dict(state.params), dict(state.opt_state)
    for name in trained:
        updates, opt_state[name] = adam.update(grads[name], state.opt_state[name], trained[name])
        params[name] = optax.apply_updates(trained[name], updates)
    metrics = {"bc_loss": loss, "bc_abs_error": jnp.mean(jnp.abs(mu - labels))}
    return state.replace(params=params, opt_state=opt_state), metrics
