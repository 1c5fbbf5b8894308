"""Shared, compiled-once fixtures for the env tests (each compile costs 15-40 s on 2 cores)."""

import jax
import jax.numpy as jnp
import pytest

import vtjax

BATCH = 4


class Compiled:
    """One task's env with its jitted, vmapped reset and step."""

    def __init__(self, env):
        self.env = env
        self.reset = jax.jit(jax.vmap(env.reset))
        self.step = jax.jit(jax.vmap(env.step))
        self.physics_step = jax.jit(env.physics_step)

    def keys(self, seed: int = 0, n: int = BATCH):
        return jax.random.split(jax.random.key(seed), n)


@pytest.fixture(scope="session", params=vtjax.TASKS)
def compiled(request):
    return Compiled(vtjax.make(request.param, horizon=8))


@pytest.fixture(scope="session")
def compiled_by_task():
    cache = {}

    def get(task, **kwargs):
        key = (task, tuple(sorted(kwargs.items())))
        if key not in cache:
            cache[key] = Compiled(vtjax.make(task, **kwargs))
        return cache[key]

    return get


def zeros_action(env, n=BATCH):
    return jnp.zeros((n, env.action_size))
