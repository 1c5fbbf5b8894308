"""Shared, compiled-once fixtures for the env tests (an env program takes a minute or more to compile on 2 cores)."""

import jax
import jax.numpy as jnp
import pytest

import vtjax

BATCH = 4
# The shared programs' horizon: long enough for the scripted episodes (test_scripted.py), so they
# need no program of their own, and short enough to step through to an auto-reset in a loop.
HORIZON = 128


class Compiled:
    """One task's env with its jitted, vmapped reset and step."""

    def __init__(self, env):
        self.env = env
        self.reset = jax.jit(jax.vmap(env.reset))
        self.step = jax.jit(jax.vmap(env.step))
        self.physics_step = jax.jit(env.physics_step)

    def keys(self, seed: int = 0, n: int = BATCH):
        return jax.random.split(jax.random.key(seed), n)


_COMPILED: dict = {}


def _compiled(task, **kwargs) -> Compiled:
    """One Compiled per (task, make kwargs) for the session: a test reusing it hits jax's in-memory
    cache, where a fresh jit of the same env can miss the persistent cache (its lowered module's
    private function names depend on what the process traced before)."""
    key = (task, tuple(sorted(kwargs.items())))
    if key not in _COMPILED:
        _COMPILED[key] = Compiled(vtjax.make(task, **kwargs))
    return _COMPILED[key]


@pytest.fixture(scope="session", params=vtjax.TASKS)
def compiled(request):
    return _compiled(request.param, horizon=HORIZON)


@pytest.fixture(scope="session")
def compiled_by_task():
    """compiled_by_task(task, **make_kwargs) -> the session's Compiled (`compiled`'s own by default)."""
    return lambda task, **kwargs: _compiled(task, **{"horizon": HORIZON, **kwargs})


def zeros_action(env, n=BATCH):
    return jnp.zeros((n, env.action_size))
