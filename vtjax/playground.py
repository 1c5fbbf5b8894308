"""A vtjax task behind MuJoCo Playground's `MjxEnv` interface, for Brax's trainers.

    from mujoco_playground import wrapper
    from brax.training.agents.ppo import train as ppo
    import vtjax.playground

    env = vtjax.playground.make("door", sensors=("proprio",))
    make_policy, params, metrics = ppo.train(env, num_timesteps=1_000_000, episode_length=500,
                                             wrap_env_fn=functools.partial(wrapper.wrap_for_brax_training,
                                                                           full_reset=True), ...)

The interface: `reset(rng) -> State`, `step(state, action) -> State` (one env; the trainer's
wrappers vmap it), `observation_size`, `action_size`, `mj_model`, `mjx_model`, `dt` (the 20 Hz
control step), `sim_dt`, `n_substeps`. As Playground's envs, `step` does not reset and has no
time limit: `done` marks only a physics state gone non-finite, and the episode length is the
trainer's `episode_length` (Brax's EpisodeWrapper truncates there). `full_reset=True` draws
every episode afresh (object placement, DR); Playground's default reuses each env's first
state, so each env would replay one placement and one randomisation.

Observations: the vector sensors alone (proprio, object, or both, concatenated in that order)
are a flat float32 vector (`observation_size` an int); with images,
a dict {"state": those vectors, "pixels/camera": float32[S, S, 3], "pixels/tactile": float32[S, S,
pads]} scaled to [0, 1], the layout of Brax's vision PPO (`ppo.train(..., vision=True)`).
`state.metrics` holds per-step `success` and `contact` (Brax sums them per episode).

With mujoco_playground installed the class derives from its `MjxEnv` and returns its `State`;
without it, from a stand-in of the same interface (`pip install -e ".[playground]"`).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

import vtjax
from vtjax.config import VECTOR_SENSORS
from vtjax.envs import scenes

try:
    from ml_collections import config_dict
    from mujoco_playground._src import mjx_env as _pg

    HAVE_PLAYGROUND = True
    State = _pg.State
    _Base = _pg.MjxEnv
except ImportError:  # the documented interface, so the adapter works without the extra
    HAVE_PLAYGROUND = False

    @struct.dataclass
    class State:  # type: ignore[no-redef]
        data: Any
        obs: Any
        reward: jax.Array
        done: jax.Array
        metrics: dict
        info: dict

    class _Base:  # type: ignore[no-redef]
        def __init__(self, config, config_overrides=None):
            self._config = config
            self._ctrl_dt = config["ctrl_dt"]
            self._sim_dt = config["sim_dt"]

        @property
        def dt(self) -> float:
            return self._ctrl_dt

        @property
        def sim_dt(self) -> float:
            return self._sim_dt

        @property
        def n_substeps(self) -> int:
            return int(round(self.dt / self.sim_dt))

        @property
        def observation_size(self):
            obs = jax.eval_shape(self.reset, jax.random.PRNGKey(0)).obs
            return jax.tree_util.tree_map(lambda x: x.shape, obs) if isinstance(obs, dict) else obs.shape[-1]

        @property
        def unwrapped(self):
            return self

CONTROL_DT = 0.05  # 20 Hz
NO_TIME_LIMIT = 2**30  # the trainer's episode_length ends episodes, not vtjax's horizon


def _config(**values):
    return config_dict.ConfigDict(values) if HAVE_PLAYGROUND else dict(values)


class PlaygroundEnv(_Base):
    """A vtjax task as a Playground `MjxEnv` (see the module doc)."""

    def __init__(self, task: str, sensors=("proprio",), dr=None, image_size: int = 84, camera: str = "agentview",
                 **task_kwargs):
        # The task env itself: Playground's wrappers do the episode bookkeeping.
        self.env = vtjax.make(task, sensors=sensors, dr=dr, horizon=NO_TIME_LIMIT, image_size=image_size,
                              camera=camera, **task_kwargs).unwrapped
        super().__init__(_config(ctrl_dt=CONTROL_DT, sim_dt=float(self.env.mj_model.opt.timestep)))
        assert self.n_substeps == scenes.N_SUBSTEPS, (self.n_substeps, scenes.N_SUBSTEPS)
        self.task = task

    # ------------------------------------------------------------------ interface
    @property
    def xml_path(self) -> str:
        """vtjax builds its scenes in code (vtjax/envs/scenes.py): there is no XML file."""
        return f"vtjax:{self.task}"

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def mj_model(self):
        return self.env.mj_model

    @property
    def mjx_model(self):
        return self.env.mjx_model

    def _obs(self, obs: dict):
        vectors = [obs[name] for name in VECTOR_SENSORS if name in obs]
        state = jnp.concatenate(vectors) if vectors else None
        if set(obs) <= set(VECTOR_SENSORS):
            return state
        out = {"state": state} if vectors else {}
        for name in ("camera", "tactile"):
            if name in obs:
                out[f"pixels/{name}"] = obs[name].astype(jnp.float32) / 255.0
        return out

    def _wrap(self, s: vtjax.State, carried: dict | None = None) -> State:
        # Keys a wrapper added (Brax's EvalWrapper adds "reward") stay, as Playground's envs keep them:
        # a scan over steps needs the same metrics structure in and out.
        # The task's reward terms (reward/reach, ...) as Playground's envs report theirs.
        terms = {k: v for k, v in s.metrics.items() if k.startswith("reward/")}
        metrics = {**(carried or {}), "success": s.metrics["success"], "contact": s.info["contact"].astype(jnp.float32),
                   **terms}
        return State(data=s.data, obs=self._obs(s.obs), reward=s.reward, done=s.done.astype(jnp.float32),
                     metrics=metrics, info=s.info)

    def reset(self, rng: jax.Array) -> State:
        return self._wrap(self.env.reset(rng))

    def step(self, state: State, action: jax.Array) -> State:
        inner = vtjax.State(data=state.data, obs={}, reward=state.reward, done=state.done > 0, metrics={},
                            info=state.info)
        return self._wrap(self.env.step(inner, action), carried=state.metrics)


def make(task: str, sensors=("proprio",), dr=None, image_size: int = 84, camera: str = "agentview",
         **task_kwargs) -> PlaygroundEnv:
    """`task` (vtjax.TASKS) as a Playground env; arguments as `vtjax.make` (no horizon: the trainer's
    `episode_length` ends episodes)."""
    return PlaygroundEnv(task, sensors=sensors, dr=dr, image_size=image_size, camera=camera, **task_kwargs)


__all__ = ["HAVE_PLAYGROUND", "PlaygroundEnv", "State", "make"]
