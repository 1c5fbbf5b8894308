"""Episode bookkeeping over a task env, as small wrappers that compose (the task env keeps
physics, reward and observations):

    core = TactileReach(...)          # reset / step: one episode, `done` at the horizon
    Totals(core)                      # the ongoing episode's running totals; step never resets
    AutoReset(Totals(core))           # where a step ends an episode: a fresh one, its totals kept
    env = Episodes(core)              # BatchStep(AutoReset(Totals(core))): what `vtjax.make` returns
    state = env.step(state, action)   # a fresh episode where one ended, its totals in episode_*

A wrapper forwards `reset` and `step` and their halves (`reset_unobserved`, `step_unobserved`,
`observe`) to the env it wraps by name, so a wrapper in the middle that changes a half is
part of every path through it, `batch_step`'s included; other attributes (`sensors`,
`horizon`, `render`, `mj_model`, ...) come from the env it wraps. `unwrapped` is the task env.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from vtjax.envs.base import State

# Running total of the ongoing episode -> the name of its finished-episode copy (episode_<name>).
TOTALS = {"return": "return", "success_any": "success", "contacts": "contacts"}


class Wrapper:
    """An env around `env`: reset, step and their halves pass through; other attributes come from `env`."""

    def __init__(self, env):
        self.env = env

    def __getattr__(self, name: str):
        if name == "env":  # not set yet (copy, unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def unwrapped(self):
        """The task env under every wrapper."""
        return self.env.unwrapped

    def reset(self, key: jax.Array) -> State:
        return self.env.reset(key)

    def step(self, state: State, action: jax.Array) -> State:
        return self.env.step(state, action)

    def reset_unobserved(self, key: jax.Array) -> State:
        """`reset` up to the observations (the task env's `reset_unobserved`)."""
        return self.env.reset_unobserved(key)

    def step_unobserved(self, state: State, action: jax.Array) -> State:
        """`step` up to the observations (the task env's `step_unobserved`)."""
        return self.env.step_unobserved(state, action)

    def observe(self, state: State) -> State:
        """The state with its observations and contact flag rendered (the task env's `observe`)."""
        return self.env.observe(state)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.env!r})"


class Totals(Wrapper):
    """Running totals of the ongoing episode; `step` never resets.

    metrics gains: return / success_any / contacts (the ongoing episode: summed reward, any
    success step, steps with tactile contact), and zeros for episode_return / episode_success /
    episode_contacts and episodes, which `AutoReset` fills when an episode ends. info gains
    final_obs / final_contact: the state's own observation and contact flag (`AutoReset`
    keeps the finished episode's there).
    """

    def reset(self, key: jax.Array) -> State:
        s = self.env.reset(key)
        zero = jnp.zeros((), jnp.float32)
        metrics = {**s.metrics, **{k: zero for k in TOTALS}, **{f"episode_{k}": zero for k in TOTALS.values()},
                   "episodes": zero}
        return s.replace(metrics=metrics, info=dict(s.info, final_obs=s.obs, final_contact=s.info["contact"]))

    def step(self, state: State, action: jax.Array) -> State:
        """One control step without the auto-reset: where `done` is set, the state is the episode's last."""
        return self.tally(self.env.step(state, action))

    def tally(self, s: State) -> State:
        """An observed step's state with the running totals updated and it as the final observation."""
        met = s.metrics
        metrics = dict(met, **{"return": met["return"] + s.reward,
                               "success_any": jnp.maximum(met["success_any"], met["success"]),
                               "contacts": met["contacts"] + s.info["contact"].astype(jnp.float32)})
        return s.replace(metrics=metrics, info=dict(s.info, final_obs=s.obs, final_contact=s.info["contact"]))


class AutoReset(Wrapper):
    """Over `Totals`: where a step ends its episode, a fresh episode from the state's key in its
    place, the finished one's totals in `episode_*` (and `episodes` counted) and its last
    observation in `info["final_obs"]`; elsewhere the step's state."""

    def advance(self, state: State, action: jax.Array) -> State:
        """One control step without the auto-reset: where `done` is set, the state is the episode's last."""
        return self.env.step(state, action)

    def auto_reset(self, state: State) -> State:
        """Where `state.done`: a fresh episode from the state's key, the finished one's totals
        in `episode_*` and its last observation in `info["final_obs"]`. Elsewhere: unchanged."""
        return self.restart(state, self.env.reset(state.info["key"]))

    def step(self, state: State, action: jax.Array) -> State:
        """`advance`, then `auto_reset`."""
        return self.auto_reset(self.advance(state, action))

    def restart(self, state: State, fresh: State) -> State:
        """`state` where it is not done; where it is, `fresh`'s physics, observations and
        bookkeeping, with the finished episode's totals and last observation kept."""
        done = state.done
        pick = lambda a, b: _where(done, a, b)  # noqa: E731
        met = dict(state.metrics)
        for ongoing, name in TOTALS.items():
            met[f"episode_{name}"] = jnp.where(done, met[ongoing], met[f"episode_{name}"])
            met[ongoing] = jnp.where(done, 0.0, met[ongoing])
        met["episodes"] = met["episodes"] + done.astype(jnp.float32)
        keys = [k for k in state.info if k in fresh.info and not k.startswith("final_")]
        info = pick({k: fresh.info[k] for k in keys}, {k: state.info[k] for k in keys})
        info = dict(state.info, **info, final_obs=state.obs, final_contact=state.info["contact"])
        return state.replace(data=pick(fresh.data, state.data), obs=pick(fresh.obs, state.obs), metrics=met,
                             info=info)


class BatchStep(Wrapper):
    """Over `AutoReset(Totals(...))`: `batch_step`, what `jax.vmap(env.step)` gives for a batch."""

    def batch_step(self, states: State, actions: jax.Array) -> State:
        """`jax.vmap(env.step)` over a batch, with equal results and less work and compile: the
        reset's physics runs only on steps where some environment is done, and the observation
        (camera, pads) is compiled once, in a loop of one pass (the step's last observations)
        or two (then the fresh episodes')."""
        auto_reset = self.env
        totals = auto_reset.env
        stepped = jax.vmap(totals.step_unobserved)(states, actions)
        done = stepped.done

        def started(s):  # every env's fresh episode, unobserved; `restart` keeps it where done
            fresh = jax.vmap(totals.reset_unobserved)(s.info["key"])
            return s.replace(data=fresh.data, info=dict(s.info, **fresh.info))

        restarted = jax.lax.cond(jnp.any(done), started, lambda s: s, stepped)
        views = (stepped, restarted)

        def render(i, bufs):
            pick = lambda a, b: jnp.where(i == 0, a, b)  # noqa: E731
            src = State(data=jax.tree.map(pick, *(v.data for v in views)), obs={}, reward=stepped.reward,
                        done=done, metrics={}, info={k: jax.tree.map(pick, *(v.info[k] for v in views))
                                                     for k in ("sys", "visual")})
            seen = jax.vmap(totals.observe)(src)
            return jax.tree.map(lambda b, x: b.at[i].set(x), bufs, (seen.obs, seen.info["contact"]))

        empty = jax.tree.map(lambda x: jnp.zeros((2, *x.shape), x.dtype), (states.obs, states.info["contact"]))
        obs, contact = jax.lax.fori_loop(0, 1 + jnp.any(done).astype(jnp.int32), render, empty)
        last = stepped.replace(obs=jax.tree.map(lambda x: x[0], obs), info=dict(stepped.info, contact=contact[0]))
        first = restarted.replace(obs=jax.tree.map(lambda x: x[1], obs),
                                  info=dict(restarted.info, contact=contact[1]))
        return auto_reset.restart(totals.tally(last), first)


class Episodes(BatchStep):
    """Running totals, the auto-reset and the batched step over a task env:
    `BatchStep(AutoReset(Totals(env)))`, what `vtjax.make` returns.

    metrics gains: return / success_any / contacts (the ongoing episode: summed reward, any
    success step, steps with tactile contact), episode_return / episode_success /
    episode_contacts (the last finished episode) and episodes (how many finished). info gains
    final_obs / final_contact: after a reset, the finished episode's last observation and
    contact flag (elsewhere they equal obs and info["contact"]).
    """

    def __init__(self, env):
        super().__init__(AutoReset(Totals(env)))

    def __repr__(self) -> str:
        return f"Episodes({self.env.env.env!r})"


def _where(done: jax.Array, a, b):
    """Per environment (leading axes of `done`), `a` where done, else `b`, over matching pytrees."""
    return jax.tree_util.tree_map(
        lambda x, y: jnp.where(done.reshape(done.shape + (1,) * (x.ndim - done.ndim)), x, y), a, b)


__all__ = ["AutoReset", "BatchStep", "Episodes", "TOTALS", "Totals", "Wrapper"]
