"""Gymnasium adapters: a `gymnasium.vector.VectorEnv` over the jitted batched step, and one `gymnasium.Env`.

    import vtjax.gym
    envs = vtjax.gym.make_vec("door", num_envs=64, sensors=("camera", "proprio"), image_size=84)
    obs, info = envs.reset(seed=0)                    # obs: {"camera": uint8[64, 84, 84, 3], "proprio": float32[64, 14]}
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    env = vtjax.gym.make("door")                      # one env, for gymnasium.utils.env_checker.check_env

The vector env runs `jax.jit(jax.vmap(env.reset))` and `jax.jit(env.batch_step)`, the programs
the training loop runs, and converts at the boundary only: NumPy arrays by default, torch
tensors through DLPack with `output="torch"` (no copy; on a GPU they stay on the GPU).

Autoreset: `AutoresetMode.SAME_STEP` (in `metadata["autoreset_mode"]`), because vtjax resets
inside the step: the step that ends an episode returns the next episode's first observation,
with the finished episode's last observation in `info["final_obs"]` (an object array, None for
envs that did not finish) and its totals in `info["final_info"]`, each with a `_`-prefixed mask.
The tasks have no terminal states: the horizon ends an episode as `truncated`; `terminated`
marks only a physics state that went non-finite (its reward is 0 and it must not be bootstrapped).

Per-env info (each key with its `_key` mask, as Gymnasium's vector envs lay them out):
`success` (this step), `contact` (a tactile pad touches), and the ongoing episode's `return`,
`success_any` and `contacts` (steps with contact), and `reward/<term>` for each of the task's
reward terms (`env.reward_terms`): the step's, behind the step's reward (before its success
override), so on a step that ends an episode they are that last step's, as the reward is;
`final_info` holds the same keys for the episode that just finished.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

import vtjax
from vtjax import envs as envs_lib
from vtjax._checks import check_positive_int, is_int

OUTPUTS: tuple[str, ...] = ("numpy", "torch")
RENDER_MODES: tuple[str, ...] = ("rgb_array",)
CONTROL_HZ = 20
GYM_IDS: dict[str, str] = {"tactile_reach": "vtjax/TactileReach-v0", "door": "vtjax/Door-v0",
                           "tactile_lift": "vtjax/TactileLift-v0"}
INFO_KEYS: tuple[str, ...] = ("success", "contact", "return", "success_any", "contacts")


def _terms(metrics: dict) -> dict[str, np.ndarray]:
    """The reward terms among a state's metrics (`reward/<term>`), as float32."""
    return {k: np.asarray(v, np.float32) for k, v in metrics.items() if k.startswith("reward/")}


def observation_space(env: vtjax.Env) -> spaces.Dict:
    """One env's observation space: uint8 images in [0, 255], float32 proprio unbounded."""
    out = {}
    for name, spec in env.observation_spec.items():
        if spec.dtype == jnp.uint8:
            out[name] = spaces.Box(0, 255, spec.shape, np.uint8)
        else:
            out[name] = spaces.Box(-np.inf, np.inf, spec.shape, np.float32)
    return spaces.Dict(out)


def action_space(env: vtjax.Env) -> spaces.Box:
    """One env's action space: the normalised pose delta (and gripper) in [-1, 1]."""
    return spaces.Box(-1.0, 1.0, (env.action_size,), np.float32)


def _check_options(render_mode, output, render_size, options=None):
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"unknown render_mode {render_mode!r}; valid: {', '.join(RENDER_MODES)} (or None)")
    if output not in OUTPUTS:
        raise ValueError(f"unknown output {output!r}; valid outputs: {', '.join(OUTPUTS)}")
    if render_size is not None and not is_int(render_size, 8, 1024):
        raise ValueError(f"render_size must be None or an integer number of pixels in [8, 1024], got {render_size!r}")
    if output == "torch":
        try:
            import torch  # noqa: F401
        except ImportError:
            raise ValueError("output='torch' needs PyTorch installed (pip install torch)") from None


def _check_reset_options(options):
    if options:
        raise ValueError(f"unknown reset options {sorted(options)!r}; vtjax envs take none (options=None or {{}})")


_PROGRAMS: dict = {}


def _programs(task, sensors, dr, horizon, image_size, camera, task_kwargs, batched: bool):
    """(env, reset, step) compiled once per configuration, so a second adapter of it compiles nothing."""
    env = vtjax.make(task, sensors=sensors, dr=dr, horizon=horizon, image_size=image_size, camera=camera,
                     **task_kwargs)
    key = (env.name, env.sensors, env.dr, env.horizon, env.image_size, env.camera,
           tuple(sorted(env.task_kwargs.items())), batched)
    if key not in _PROGRAMS:
        if batched:
            _PROGRAMS[key] = (env, jax.jit(jax.vmap(env.reset)), jax.jit(env.batch_step))
        else:
            _PROGRAMS[key] = (env, jax.jit(env.reset), jax.jit(env.advance))
    return _PROGRAMS[key]


def _to_torch(x):
    import torch

    return torch.from_dlpack(x)


def _action_array(actions, shape: tuple[int, ...]) -> jax.Array:
    """Actions (NumPy, list, JAX or a DLPack tensor such as torch's) as float32 jax.Array of `shape`."""
    if isinstance(actions, jax.Array):
        a = actions
    elif hasattr(actions, "detach") and actions.device.type == "cpu":  # a torch CPU tensor: NumPy shares it
        a = actions.detach().numpy()
    elif hasattr(actions, "__dlpack__") and not isinstance(actions, np.ndarray):
        a = jnp.from_dlpack(actions.detach() if hasattr(actions, "detach") else actions)
    else:
        a = np.asarray(actions)
    if tuple(a.shape) != shape:
        raise ValueError(f"actions must have shape {shape} (num_envs, action_size), got {tuple(a.shape)}")
    return jnp.asarray(a, jnp.float32)


class _Renderer:
    """render(): frames of `camera` at `size`, from the observation when it already is that image."""

    def __init__(self, env: vtjax.Env, camera: str | None, size: int | None, batched: bool):
        self.env = env
        self.camera = camera or env.camera
        self.size = size or env.image_size
        self.from_obs = "camera" in env.sensors and self.camera == env.camera and self.size == env.image_size
        self._fn = None
        self.batched = batched

    def __call__(self, state) -> np.ndarray:
        if self.from_obs:
            return np.array(state.obs["camera"])
        if self._fn is None:
            one = lambda s: self.env.render(s, camera=self.camera, height=self.size, width=self.size)["rgb"]
            self._fn = jax.jit(jax.vmap(one) if self.batched else one)
        return np.array(self._fn(state))


class VtjaxVectorEnv(VectorEnv):
    """`num_envs` copies of a vtjax task stepped together by one jitted program (see the module doc)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": list(RENDER_MODES),
                "render_fps": CONTROL_HZ}

    def __init__(self, task: str, num_envs: int = 1, sensors=("proprio",), dr=None, image_size: int = 84,
                 horizon: int = 500, camera: str = "agentview", render_mode: str | None = None,
                 render_size: int | None = None, render_camera: str | None = None, output: str = "numpy",
                 **task_kwargs):
        check_positive_int(num_envs, "num_envs")
        _check_options(render_mode, output, render_size)
        if render_camera is not None:
            envs_lib.check_camera(render_camera, "render_camera")
        self.env, self._reset_fn, self._step_fn = _programs(task, sensors, dr, horizon, image_size, camera,
                                                            task_kwargs, batched=True)
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.output = output
        self.single_observation_space = observation_space(self.env)
        self.single_action_space = action_space(self.env)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._renderer = _Renderer(self.env, render_camera, render_size, batched=True)
        self.state: vtjax.State | None = None  # the batched vtjax State, for users who want the physics
        self._t = np.zeros(num_envs, np.int64)

    # ------------------------------------------------------------------ conversion
    def _out(self, x):
        return _to_torch(x) if self.output == "torch" else np.array(x)

    def _obs(self, obs: dict) -> dict:
        return {k: self._out(v) for k, v in obs.items()}

    def _info(self, state, done: np.ndarray) -> dict:
        m, inf = jax.device_get((state.metrics, {"contact": state.info["contact"]}))
        info = {"success": (m["success"] > 0) & ~done, "contact": inf["contact"].astype(bool),
                "return": m["return"].astype(np.float32), "success_any": m["success_any"] > 0,
                "contacts": m["contacts"].astype(np.int32), **_terms(m)}
        ones = np.ones(self.num_envs, bool)
        out = {}
        for k in info:
            out[k], out[f"_{k}"] = info[k], ones.copy()
        return out

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        """All envs from fresh episodes. An int seed gives the keys `jax.random.split(jax.random.key(seed), num_envs)`
        (the same episodes as `jax.vmap(env.reset)` of those keys); a list gives one key per env."""
        _check_reset_options(options)
        if isinstance(seed, (list, tuple)):
            if len(seed) != self.num_envs or not all(isinstance(s, (int, np.integer)) for s in seed):
                raise ValueError(f"seed must be None, an int or a list of {self.num_envs} ints, got {seed!r}")
            super().reset(seed=int(seed[0]))
            keys = jnp.stack([jax.random.key(int(s)) for s in seed])
        else:
            if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
                raise ValueError(f"seed must be None, an int or a list of {self.num_envs} ints, got {seed!r}")
            super().reset(seed=None if seed is None else int(seed))
            if seed is None:  # a fresh draw from the env's generator (seeded by the last seed given)
                seed = int(self.np_random.integers(0, 2**31 - 1))
            keys = jax.random.split(jax.random.key(int(seed)), self.num_envs)
        self.state = self._reset_fn(keys)
        self._t = np.zeros(self.num_envs, np.int64)
        return self._obs(self.state.obs), self._info(self.state, np.zeros(self.num_envs, bool))

    def step(self, actions):
        """One control step of every env; envs whose episode ended come back reset (SAME_STEP)."""
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        a = _action_array(actions, (self.num_envs, self.env.action_size))
        self.state = state = self._step_fn(self.state, a)
        done = np.asarray(state.done).astype(bool)
        t = self._t + 1
        truncated = done & (t >= self.env.horizon)
        terminated = done & ~truncated
        self._t = np.where(done, 0, t)
        reward = state.reward
        info = self._info(state, done)
        if done.any():
            final = jax.device_get({"success": state.metrics["success"], "contact": state.info["final_contact"],
                                    "return": state.metrics["episode_return"],
                                    "success_any": state.metrics["episode_success"],
                                    "contacts": state.metrics["episode_contacts"]})
            final_info = {"success": final["success"] > 0, "contact": final["contact"].astype(bool),
                          "return": final["return"].astype(np.float32), "success_any": final["success_any"] > 0,
                          "contacts": final["contacts"].astype(np.int32),
                          **{k: v for k, v in info.items() if k.startswith("reward/")}}  # fetched once, above
            for k in list(final_info):
                final_info[k] = np.where(done, final_info[k], np.zeros_like(final_info[k]))
                final_info[f"_{k}"] = done.copy()
            final_batch = self._obs(state.info["final_obs"])
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final_obs[i] = {k: v[i] for k, v in final_batch.items()}
            info.update(final_obs=final_obs, _final_obs=done.copy(), final_info=final_info, _final_info=done.copy())
        if self.output == "torch":
            return (self._obs(state.obs), _to_torch(reward), _to_torch(jnp.asarray(terminated)),
                    _to_torch(jnp.asarray(truncated)), info)
        return self._obs(state.obs), np.array(reward), terminated, truncated, info

    def render(self) -> tuple[np.ndarray, ...] | None:
        """rgb_array: one uint8[H, W, 3] frame per env (the `render_camera` at `render_size`)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; make_vec(..., render_mode='rgb_array')")
            return None
        if self.state is None:
            raise RuntimeError("call reset() before render()")
        return tuple(self._renderer(self.state))


class VtjaxEnv(gym.Env):
    """One vtjax task as a `gymnasium.Env` (no auto-reset: call reset() after an episode ends).

    Steps with `jax.jit(env.advance)`, the vtjax step without its auto-reset. Observations,
    spaces, info keys and terminated/truncated are those of `VtjaxVectorEnv` for one env.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": CONTROL_HZ}

    def __init__(self, task: str, sensors=("proprio",), dr=None, image_size: int = 84, horizon: int = 500,
                 camera: str = "agentview", render_mode: str | None = None, render_size: int | None = None,
                 render_camera: str | None = None, **task_kwargs):
        _check_options(render_mode, "numpy", render_size)
        if render_camera is not None:
            envs_lib.check_camera(render_camera, "render_camera")
        self.env, self._reset_fn, self._step_fn = _programs(task, sensors, dr, horizon, image_size, camera,
                                                            task_kwargs, batched=False)
        self.render_mode = render_mode
        self.observation_space = observation_space(self.env)
        self.action_space = action_space(self.env)
        self._renderer = _Renderer(self.env, render_camera, render_size, batched=False)
        self.state: vtjax.State | None = None
        self._t = 0

    def _info(self, state) -> dict:
        m, contact = jax.device_get((state.metrics, state.info["contact"]))
        return {"success": bool(m["success"] > 0), "contact": bool(contact), "return": np.float32(m["return"]),
                "success_any": bool(m["success_any"] > 0), "contacts": np.int32(m["contacts"]),
                **{k: np.float32(v) for k, v in _terms(m).items()}}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """A fresh episode; `seed` gives the key `jax.random.key(seed)`, None a draw from `np_random`."""
        _check_reset_options(options)
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise ValueError(f"seed must be None or an int, got {seed!r}")
        super().reset(seed=None if seed is None else int(seed))
        if seed is None:
            seed = int(self.np_random.integers(0, 2**31 - 1))
        self.state = self._reset_fn(jax.random.key(int(seed)))
        self._t = 0
        return {k: np.array(v) for k, v in self.state.obs.items()}, self._info(self.state)

    def step(self, action):
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        if self._t >= self.env.horizon or bool(self.state.done):
            raise RuntimeError("the episode has ended (terminated or truncated): call reset() before step()")
        a = _action_array(action, (self.env.action_size,))
        self.state = state = self._step_fn(self.state, a)
        self._t += 1
        done = bool(state.done)
        truncated = done and self._t >= self.env.horizon
        return ({k: np.array(v) for k, v in state.obs.items()}, float(state.reward), done and not truncated,
                truncated, self._info(state))

    def render(self) -> np.ndarray | None:
        """rgb_array: uint8[H, W, 3] of the `render_camera` at `render_size`."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; make(..., render_mode='rgb_array')")
            return None
        if self.state is None:
            raise RuntimeError("call reset() before render()")
        return self._renderer(self.state)


def make_vec(task: str, num_envs: int = 1, sensors=("proprio",), dr=None, image_size: int = 84, horizon: int = 500,
             camera: str = "agentview", render_mode: str | None = None, render_size: int | None = None,
             render_camera: str | None = None, output: str = "numpy", **task_kwargs) -> VtjaxVectorEnv:
    """A `gymnasium.vector.VectorEnv` of `num_envs` envs of `task` (vtjax.TASKS), stepped by one jitted program.

    sensors / dr / image_size / horizon / camera / task_kwargs: as `vtjax.make`.
    render_mode: None or "rgb_array" (render() gives one frame per env of `render_camera`,
    default the observation camera, at `render_size`, default image_size).
    output: "numpy" (default) or "torch" (observations, rewards, terminated, truncated as
    torch tensors through DLPack; info stays NumPy).
    """
    return VtjaxVectorEnv(task, num_envs=num_envs, sensors=sensors, dr=dr, image_size=image_size, horizon=horizon,
                          camera=camera, render_mode=render_mode, render_size=render_size,
                          render_camera=render_camera, output=output, **task_kwargs)


def make(task: str, sensors=("proprio",), dr=None, image_size: int = 84, horizon: int = 500,
         camera: str = "agentview", render_mode: str | None = None, render_size: int | None = None,
         render_camera: str | None = None, **task_kwargs) -> VtjaxEnv:
    """One env of `task` as a `gymnasium.Env` (NumPy out); arguments as `make_vec`."""
    return VtjaxEnv(task, sensors=sensors, dr=dr, image_size=image_size, horizon=horizon, camera=camera,
                    render_mode=render_mode, render_size=render_size, render_camera=render_camera, **task_kwargs)


def _register() -> None:
    """`gymnasium.make("vtjax/Door-v0", ...)` and `gymnasium.make_vec("vtjax/Door-v0", num_envs=...)`."""
    for task, env_id in GYM_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(env_id, entry_point=lambda task=task, **kw: make(task, **kw),
                     vector_entry_point=lambda num_envs=1, task=task, **kw: make_vec(task, num_envs=num_envs, **kw),
                     disable_env_checker=True, order_enforce=False)


_register()

__all__ = ["GYM_IDS", "OUTPUTS", "RENDER_MODES", "VtjaxEnv", "VtjaxVectorEnv", "action_space", "make", "make_vec",
           "observation_space"]
