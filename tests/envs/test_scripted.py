"""Every task is solvable in the scene as built: a scripted policy reaches success.

The episodes step through the session's shared env programs (tests/envs/conftest.py, horizon
128) in a loop, with only the small policy compiled here.
"""

import jax
import numpy as np
import pytest

import vtjax
from vtjax.envs.scripted import scripted_policy

STEPS = {"tactile_reach": 60, "door": 120, "tactile_lift": 100}


@pytest.mark.parametrize("task", vtjax.TASKS)
def test_scripted_policy_succeeds(task, compiled_by_task):
    c = compiled_by_task(task)
    assert STEPS[task] < c.env.horizon  # one episode, no auto-reset
    policy = jax.jit(jax.vmap(scripted_policy(c.env)))
    s = c.reset(c.keys(seed=7))
    success, reward = [], []
    for _ in range(STEPS[task]):
        s = c.step(s, policy(s))
        success.append(np.asarray(s.metrics["success"]))
        reward.append(np.asarray(s.reward))
    success, reward = np.stack(success, axis=1), np.stack(reward, axis=1)
    assert np.all(success.max(axis=1) == 1.0), success.sum(axis=1)
    # Success pays the full per-step reward of 1.
    assert np.all(reward[success == 1] == 1.0)
