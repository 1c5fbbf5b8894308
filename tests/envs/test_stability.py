"""Stress: vmapped environments per task under random actions and DR dynamics (+ visual).

The quick tier runs TactileReach, 32 envs for one 40-step episode, physics only (Door and
TactileLift, a compile of 1.5-2 minutes each, in `--full`; their DR draws and physics are in
test_dr.py, test_base.py and test_scripted.py). `pytest --full` runs all three tasks, 256 envs
for one full 500-step episode (128k control steps per task, about 7 minutes each on 2 cores). The full stress of the reliability issue (1,024 envs, several 500-step episodes, both
images checked every step, DR dynamics and visual together) runs on an accelerator:

    VTJAX_STRESS_ENVS=1024 VTJAX_STRESS_HORIZON=500 VTJAX_STRESS_EPISODES=3 \
    VTJAX_STRESS_IMAGES=1 pytest tests/envs/test_stability.py
"""

import copy
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from jax.extend import core as jcore
from mujoco import mjx

import vtjax
from vtjax.envs import panda, scenes

FULL = os.environ.get("VTJAX_FULL_TESTS") == "1"
N_ENVS = int(os.environ.get("VTJAX_STRESS_ENVS", "256" if FULL else "32"))
HORIZON = int(os.environ.get("VTJAX_STRESS_HORIZON", "500" if FULL else "40"))
EPISODES = int(os.environ.get("VTJAX_STRESS_EPISODES", "1"))
IMAGES = os.environ.get("VTJAX_STRESS_IMAGES", "0") == "1"


@pytest.mark.parametrize("task", [t if t == "tactile_reach" else pytest.param(t, marks=pytest.mark.slow)
                                  for t in vtjax.TASKS])
def test_random_actions_under_dr_dynamics_stay_finite_and_above_table(task):
    if IMAGES:
        env = vtjax.make(task, sensors=("camera", "tactile", "proprio"), dr=("dynamics", "visual"), horizon=HORIZON)
    else:
        env = vtjax.make(task, dr="dynamics", horizon=HORIZON)
    objects = np.array(env.object_bodies)
    steps = HORIZON * EPISODES

    def rollout(keys):
        def body(s, k):
            a = jax.random.uniform(k, (N_ENVS, env.action_size), minval=-1.0, maxval=1.0)
            s = env.batch_step(s, a)
            lowest = jnp.min(s.data.xpos[:, objects, 2])
            bad = ~jnp.all(jnp.isfinite(s.data.qpos)) | ~jnp.all(jnp.isfinite(s.data.qvel))
            bad |= ~jnp.all(jnp.isfinite(s.obs["proprio"]))
            if IMAGES:  # the uint8 observations are in range by type: check the metric imprint
                imp = jax.vmap(env.imprints)(s.data, s.info["sys"])
                bad |= ~jnp.all(jnp.isfinite(imp)) | (jnp.min(imp) < 0) | (jnp.max(imp) > panda.MEMBRANE_H + 1e-6)
            return s, (lowest, bad, jnp.max(jnp.abs(s.data.qvel)), jnp.sum(s.done))
        s0 = jax.vmap(env.reset)(keys)
        return jax.lax.scan(body, s0, jax.random.split(jax.random.key(1), steps))[1]

    lowest, bad, speed, done = map(np.asarray, jax.jit(rollout)(jax.random.split(jax.random.key(0), N_ENVS)))
    assert not bad.any(), f"non-finite physics or images at steps {np.nonzero(bad)[0][:10]}"
    # Every object body stays on or above the table top (a few mm of contact softness aside).
    assert lowest.min() > scenes.TABLE_TOP - 0.005, lowest.min()
    assert speed.max() < 100.0, speed.max()
    # No early resets: only the horizon ends episodes, all at once on each episode's last step.
    ends = np.arange(HORIZON - 1, steps, HORIZON)
    np.testing.assert_array_equal(done[ends], N_ENVS)
    assert done.sum() == N_ENVS * EPISODES


def _cholesky_scopes(jaxpr, path=""):
    """The name-stack path of every Cholesky factorisation in `jaxpr`, sub-jaxprs included."""
    for eqn in jaxpr.eqns:
        here = f"{path}/{eqn.source_info.name_stack}"
        if eqn.primitive.name == "cholesky":
            yield here
        for param in eqn.params.values():
            for sub in param if isinstance(param, (tuple, list)) else (param,):
                if isinstance(sub, jcore.ClosedJaxpr):
                    sub = sub.jaxpr
                if isinstance(sub, jcore.Jaxpr):
                    yield from _cholesky_scopes(sub, f"{here}/{eqn.params.get('name', eqn.primitive.name)}")


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the CPU mass-matrix layout")
def test_cpu_step_has_no_concurrent_lapack_factorisations():
    """The hang this layout avoids (vtjax.envs.base.mass_matrix_layout): with a dense mass matrix,
    MJX's forward pass and its Euler damping solve each run a batched LAPACK Cholesky that does
    not wait for the other, and jaxlib 0.10 deadlocks when two run at once on a 2-thread pool.
    On CPU the env's model is sparse, so every Cholesky left is the Newton solver's, which waits
    for the controls (and they for the OSC's inverses): one chain."""
    env = vtjax.make("tactile_lift")
    assert env.mj_model.opt.jacobian == mujoco.mjtJacobian.mjJAC_SPARSE
    states = jax.eval_shape(jax.vmap(env.reset), jax.random.split(jax.random.key(0), 2))
    actions = jax.ShapeDtypeStruct((2, env.action_size), jnp.float32)
    scopes = list(_cholesky_scopes(jax.make_jaxpr(jax.vmap(env.advance))(states, actions).jaxpr))
    assert scopes and all("/solve/" in s for s in scopes), scopes

    # The same search finds the mass-matrix factorisations of the dense layout.
    dense = copy.deepcopy(env.mj_model)
    dense.opt.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
    model = mjx.put_model(dense)
    data = jax.eval_shape(lambda: jax.vmap(lambda _: mjx.make_data(model))(jnp.arange(2)))
    dense_scopes = list(_cholesky_scopes(jax.make_jaxpr(jax.vmap(lambda d: mjx.step(model, d)))(data).jaxpr))
    assert [s for s in dense_scopes if "/solve/" not in s], dense_scopes
