"""Every task is solvable in the scene as built: a scripted policy reaches success."""

import jax
import numpy as np
import pytest

import vtjax
from vtjax.envs.scripted import scripted_policy

STEPS = {"tactile_reach": 60, "door": 120, "tactile_lift": 100}


@pytest.mark.parametrize("task", vtjax.TASKS)
def test_scripted_policy_succeeds(task):
    env = vtjax.make(task, horizon=500)
    policy = scripted_policy(env)

    def rollout(key):
        def body(s, _):
            s = env.step(s, policy(s))
            return s, (s.metrics["success"], s.reward)
        return jax.lax.scan(body, env.reset(key), None, length=STEPS[task])[1]

    success, reward = map(np.asarray, jax.jit(jax.vmap(rollout))(jax.random.split(jax.random.key(7), 2)))
    assert np.all(success.max(axis=1) == 1.0), success.sum(axis=1)
    # Success pays the full per-step reward of 1.
    assert np.all(reward[success == 1] == 1.0)
