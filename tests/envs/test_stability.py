"""Stress: 256 vmapped environments per task, random actions, DR dynamics, one full horizon.

The suite runs a 100-step horizon (256 x 100 control steps = 256k physics steps per task, a
few minutes on 2 cores); set VTJAX_STRESS_HORIZON=500 for the paper's full 500-step episodes.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vtjax
from vtjax.envs import scenes

N_ENVS = 256
HORIZON = int(os.environ.get("VTJAX_STRESS_HORIZON", "100"))


@pytest.mark.parametrize("task", vtjax.TASKS)
def test_random_actions_under_dr_dynamics_stay_finite_and_above_table(task):
    env = vtjax.make(task, dr="dynamics", horizon=HORIZON)
    objects = np.array(env.object_bodies)

    def rollout(keys):
        def body(s, k):
            a = jax.random.uniform(k, (N_ENVS, env.action_size), minval=-1.0, maxval=1.0)
            s = env.batch_step(s, a)
            lowest = jnp.min(s.data.xpos[:, objects, 2])
            bad = ~jnp.all(jnp.isfinite(s.data.qpos)) | ~jnp.all(jnp.isfinite(s.data.qvel))
            return s, (lowest, bad, jnp.max(jnp.abs(s.data.qvel)), jnp.sum(s.done))
        s0 = jax.vmap(env.reset)(keys)
        return jax.lax.scan(body, s0, jax.random.split(jax.random.key(1), HORIZON))[1]

    lowest, bad, speed, done = map(np.asarray, jax.jit(rollout)(jax.random.split(jax.random.key(0), N_ENVS)))
    assert not bad.any(), f"non-finite physics at steps {np.nonzero(bad)[0][:10]}"
    # Every object body stays on or above the table top (a few mm of contact softness aside).
    assert lowest.min() > scenes.TABLE_TOP - 0.005, lowest.min()
    assert speed.max() < 100.0, speed.max()
    # No early resets: only the horizon ends episodes, all at once on the last step.
    assert done[:-1].sum() == 0 and done[-1] == N_ENVS
