"""Scripted policies that solve each task from privileged state: proof that the scenes as built
are solvable, and a source of demonstrations. Pure jnp: `policy(state) -> action`, jit-able.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from vtjax.envs import osc, scenes
from vtjax.envs.base import Env, State
from vtjax.envs.tasks import Door, TactileLift, TactileReach


def move_toward(ee: jax.Array, target: jax.Array, gain: float = 1.0) -> jax.Array:
    """Position action[3] that heads for `target` at full speed, slowing in the last 5 cm."""
    return jnp.clip(gain * (target - ee) / osc.OUTPUT_MAX_POS, -1.0, 1.0)


def _ee(env: Env, state: State) -> jax.Array:
    return state.data.site_xpos[env.arm.site]


def reach_policy(env: TactileReach, state: State) -> jax.Array:
    """Hover over the target feature, then press down onto it."""
    d = state.data
    target = d.site_xpos[env.target_site]
    pad = d.site_xpos[env.pad_site]
    above = jnp.linalg.norm((pad - target)[:2]) > 0.004
    goal = jnp.where(above, target + jnp.array([0.0, 0.0, 0.03]), target - jnp.array([0.0, 0.0, 0.008]))
    return jnp.concatenate([move_toward(pad, goal, 0.6), jnp.zeros(3)])


def door_policy(env: Door, state: State) -> jax.Array:
    """Press the lever down past the latch, then push the door open from the panel."""
    d = state.data
    pad = d.site_xpos[env.eef_site]
    handle = d.site_xpos[env.handle_site]
    latched = env.latched(d)
    # The door's push direction is its frame's local +y (away from the robot).
    frame_mat = d.xmat[env.frame_body].reshape(3, 3)
    push = frame_mat[:, 1]
    over_handle = handle + jnp.array([0.0, 0.0, 0.03])
    hovering = (jnp.linalg.norm((pad - over_handle)[:2]) > 0.01) & latched & (d.qpos[env.latch_qpos] < 0.1)
    press = handle + jnp.array([0.0, 0.0, -0.08])
    goal = jnp.where(hovering, over_handle, jnp.where(latched, press, pad + 0.05 * push))
    return jnp.concatenate([move_toward(pad, goal, 0.8), jnp.zeros(3)])


def lift_policy(env: TactileLift, state: State) -> jax.Array:
    """Open over the cube, descend, close the fingers, lift."""
    d = state.data
    ee = d.site_xpos[env.eef_site]
    cube = env.cube_pos(d)
    aligned = jnp.linalg.norm((ee - cube)[:2]) < 0.006
    low = jnp.abs(ee[2] - cube[2]) < 0.008
    held = jnp.abs(ee[2] - cube[2]) < 0.02
    fingers = d.qpos[jnp.array(env.finger_qpos)]
    closed = (jnp.sum(fingers) < 2 * scenes.LIFT_CUBE_HALF_RANGE[1] + 0.003) & aligned & held
    goal = jnp.where(aligned, cube, cube + jnp.array([0.0, 0.0, 0.06]))
    goal = jnp.where(closed, cube + jnp.array([0.0, 0.0, 0.15]), goal)
    # Close once low enough; keep closed while the cube stays between the fingers.
    grip = jnp.where(aligned & (low | (closed & held)), 1.0, -1.0)
    return jnp.concatenate([move_toward(ee, goal, 0.8), jnp.zeros(3), grip[None]])


POLICIES = {"tactile_reach": reach_policy, "door": door_policy, "tactile_lift": lift_policy}


def scripted_policy(env: Env):
    """The scripted policy of `env`'s task, as `policy(state) -> action`."""
    fn = POLICIES[env.name]
    return lambda state: fn(env, state)
