"""vtjax: Visuotactile-RL in JAX.

    import vtjax
    env = vtjax.make("tactile_reach", sensors=("proprio",))
    state = env.reset(jax.random.key(0))
    state = env.step(state, action)
"""

from vtjax._xla import configure_cpu_flags as _configure_cpu_flags

_configure_cpu_flags()

from vtjax._mjx_import import import_mjx_quietly as _import_mjx_quietly  # noqa: E402

_import_mjx_quietly()

from vtjax.envs import DR_MODES, SENSORS, TASKS, Env, State, make  # noqa: E402

__all__ = ["DR_MODES", "SENSORS", "TASKS", "Env", "State", "make"]
__version__ = "0.1.0"
