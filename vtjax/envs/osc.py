"""Operational-space control of the end-effector pose, as robosuite's OSC_POSE, in pure jnp.

Per control step (20 Hz) an action in [-1, 1]^6 sets a goal: the position delta scaled to at
most 0.05 m, the rotation delta (axis-angle) to at most 0.5 rad, both in the robot base frame
(= world axes here: the base is not rotated). Every physics substep then computes

    wrench = Lambda(q) [kp (x_goal - x) - kd xdot ;  kp e_ori - kd omega]
    tau    = J^T wrench + N^T M (kp_null (q_home - q) - kd_null qdot) + bias(q, qdot)

with Lambda = (J M^-1 J^T)^-1, the dynamically consistent null-space projector N, and bias
the Coriolis, centrifugal and gravity torques; tau is clipped to the Panda's torque limits.
kp = 150, kd = 2 sqrt(kp) * damping_ratio (1), null-space kp = 10 (robosuite's defaults).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from mujoco import mjx

OUTPUT_MAX_POS = 0.05
OUTPUT_MAX_ROT = 0.5
KP = 150.0
DAMPING_RATIO = 1.0
KP_NULL = 10.0


class ArmIndex(NamedTuple):
    """Static indices of the arm in the model: joints' dofs and qpos, the end-effector site."""

    dof: tuple[int, ...]
    qpos: tuple[int, ...]
    joint: tuple[int, ...]
    site: int


class Goal(NamedTuple):
    pos: jax.Array  # [3] m, world
    mat: jax.Array  # [3, 3] world orientation


def axis_angle_to_mat(v: jax.Array) -> jax.Array:
    """Rodrigues: rotation matrix of the rotation vector v[3] (rad)."""
    angle = jnp.linalg.norm(v)
    safe = jnp.where(angle > 1e-9, angle, 1.0)
    k = v / safe
    kx = jnp.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    rot = jnp.eye(3) + jnp.sin(angle) * kx + (1.0 - jnp.cos(angle)) * kx @ kx
    return jnp.where(angle > 1e-9, rot, jnp.eye(3))


def orientation_error(desired: jax.Array, current: jax.Array) -> jax.Array:
    """robosuite's orientation error: 0.5 * sum_i current[:, i] x desired[:, i]."""
    return 0.5 * jnp.sum(jnp.cross(current.T, desired.T), axis=0)


def scale_action(action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Maps a clipped action[6] in [-1, 1] to (dpos [m], drot [rad axis-angle])."""
    a = jnp.clip(action, -1.0, 1.0)
    return a[:3] * OUTPUT_MAX_POS, a[3:6] * OUTPUT_MAX_ROT


def ee_pose(d: mjx.Data, idx: ArmIndex) -> tuple[jax.Array, jax.Array]:
    return d.site_xpos[idx.site], d.site_xmat[idx.site].reshape(3, 3)


def set_goal(d: mjx.Data, idx: ArmIndex, action: jax.Array) -> Goal:
    """The goal pose for this control step: current pose moved by the scaled delta."""
    pos, mat = ee_pose(d, idx)
    dpos, drot = scale_action(action)
    return Goal(pos=pos + dpos, mat=axis_angle_to_mat(drot) @ mat)


def site_jacobian(d: mjx.Data, idx: ArmIndex) -> jax.Array:
    """J[6, n_arm] of the end-effector site over the arm's hinge joints (all ancestors of it)."""
    joints = jnp.array(idx.joint)
    axis = d.xaxis[joints]  # [n, 3]
    anchor = d.xanchor[joints]
    point = d.site_xpos[idx.site]
    jacp = jnp.cross(axis, point - anchor)
    return jnp.concatenate([jacp.T, axis.T], axis=0)


def torques(m: mjx.Model, d: mjx.Data, idx: ArmIndex, goal: Goal, q_home: jax.Array) -> jax.Array:
    """OSC joint torques[n_arm] toward `goal`, clipped to the actuators' control range."""
    dof = jnp.array(idx.dof)
    kp = KP
    kd = 2.0 * jnp.sqrt(kp) * DAMPING_RATIO
    pos, mat = ee_pose(d, idx)
    jac = site_jacobian(d, idx)
    qvel = d.qvel[dof]
    ee_vel = jac @ qvel
    pos_err = goal.pos - pos
    ori_err = orientation_error(goal.mat, mat)
    accel = jnp.concatenate([kp * pos_err - kd * ee_vel[:3], kp * ori_err - kd * ee_vel[3:]])

    mass = mjx.full_m(m, d)[dof[:, None], dof[None, :]]
    mass_inv = jnp.linalg.inv(mass)
    lam_inv = jac @ mass_inv @ jac.T
    lam = jnp.linalg.pinv(lam_inv, rtol=1e-6)
    wrench = lam @ accel

    jbar = mass_inv @ jac.T @ lam
    null = jnp.eye(len(idx.dof)) - jbar @ jac
    q = d.qpos[jnp.array(idx.qpos)]
    kd_null = 2.0 * jnp.sqrt(KP_NULL)
    posture = mass @ (KP_NULL * (q_home - q) - kd_null * qvel)
    tau = jac.T @ wrench + null.T @ posture + d.qfrc_bias[dof]
    lo, hi = m.actuator_ctrlrange[: len(idx.dof), 0], m.actuator_ctrlrange[: len(idx.dof), 1]
    return jnp.clip(tau, lo, hi)
