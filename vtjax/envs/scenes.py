"""MJCF scenes of the three tasks: arena, Panda, and each task's objects, all primitives.

Physics options (measured; see BENCHMARKS.md): dt = 5 ms with 10 substeps per 20 Hz control
step instead of robosuite's 2 ms x 25. With joint armature and the soft OSC gains the arm is
stable at 5 ms, contacts stay resolved, and MJX does 2.5x fewer steps per control step.
The Newton solver converges in a few iterations on these small contact sets.
"""

from __future__ import annotations

import numpy as np

from vtjax.envs import panda

TABLE_TOP = 0.8
CONTROL_DT = 0.05  # 20 Hz
PHYSICS_DT = 0.005
N_SUBSTEPS = int(round(CONTROL_DT / PHYSICS_DT))
# MJX solves every candidate contact slot, nearly all inactive at a time. Door and TactileLift
# keep their deepest few: more than a scripted episode holds at once in C MuJoCo
# (tests/envs/test_base.py), and far fewer solver rows. TactileReach's physics gained nothing
# from it (BENCHMARKS.md). C MuJoCo ignores the setting.
MAX_CONTACT_POINTS = {"door": 16, "tactile_lift": 32}

_OBJ = 'contype="4" conaffinity="3"'
_OBJ_EE_ONLY = 'contype="4" conaffinity="2"'


def scene_xml(name: str, end_effector: str, table_half: tuple[float, float], objects: str, assets: str = "",
           equality: str = "", extra_default: str = "") -> str:
    """A task's scene as MJCF: the table, lights, cameras, the Panda with `end_effector` ("palm"
    with its tactile pad, or "gripper" with a pad on each finger) and `objects` (MJCF bodies in
    the world body), with `assets`, `equality` constraints and `extra_default` classes. Objects
    that only the end-effector may touch use contype="4" conaffinity="2"; those that also rest
    on the table contype="4" conaffinity="3"."""
    tx, ty = table_half
    cap = MAX_CONTACT_POINTS.get(name)
    custom = f'<custom><numeric name="max_contact_points" data="{cap}"/></custom>' if cap else ""
    return f"""<mujoco model="{name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{PHYSICS_DT}" iterations="8" ls_iterations="8" integrator="Euler">
    <flag warmstart="disable"/>
  </option>
  <visual>
    <quality shadowsize="0"/>
    <map znear="0.001"/>
  </visual>
  <default>{panda.ROBOT_DEFAULTS}{extra_default}
  </default>
  <asset>
    <material name="default" rgba="1 1 1 1"/>{assets}
  </asset>
  <worldbody>
    <light name="sun" pos="1.0 1.0 3.0" dir="-0.3 -0.3 -1" directional="true" diffuse="0.7 0.7 0.7" ambient="0.3 0.3 0.3" specular="0.1 0.1 0.1" castshadow="false"/>
    <light name="fill" pos="-0.5 -1.0 2.5" dir="0.2 0.4 -1" directional="true" diffuse="0.3 0.3 0.3" specular="0 0 0" castshadow="false"/>
    <geom name="floor" type="plane" size="3 3 0.05" rgba="0.55 0.5 0.45 1" contype="0" conaffinity="0"/>
    <body name="table" pos="0 0 {TABLE_TOP}">
      <geom name="table_top" type="box" size="{tx} {ty} 0.025" pos="0 0 -0.025" rgba="0.62 0.52 0.42 1" contype="0" conaffinity="0"/>
      <geom name="table_collision" type="plane" size="{tx} {ty} 0.01" rgba="0 0 0 0" group="3" contype="1" conaffinity="0"
            friction="1 0.005 0.0001"/>
      <geom name="table_leg" type="box" size="0.03 0.03 {TABLE_TOP / 2 - 0.025}" pos="0 0 {-TABLE_TOP / 2 - 0.025}" rgba="0.4 0.35 0.3 1" contype="0" conaffinity="0"/>
    </body>
    <camera name="agentview" pos="-0.25 -0.75 1.45" xyaxes="0.9561 -0.2932 0.0000 0.1641 0.5352 0.8286" fovy="45"/>
    <camera name="frontview" pos="0.9 -0.6 1.5" xyaxes="0.4961 0.8682 0 -0.3594 0.2054 0.9103" fovy="45"/>
    {panda.robot_xml(end_effector)}
    {objects}
  </worldbody>
{panda.actuator_xml(end_effector)}
  {equality}
  {custom}
</mujoco>"""


# ---------------------------------------------------------------- TactileReach

REACH_CYLINDER_RADIUS = 0.06
REACH_CYLINDER_HALF_HEIGHT = 0.03
REACH_FEATURE_RADIUS = 0.03  # distance of each feature from the cylinder axis
REACH_FEATURE_HEIGHT = 0.006  # all three protrude 6 mm above the top face
REACH_FEATURES = ("square", "triangle", "sphere")
REACH_COLOUR = "0.7 0.3 0.25 1"


def _prism_vertices(n: int, radius: float, half_height: float) -> np.ndarray:
    angles = 2 * np.pi * np.arange(n) / n
    ring = np.stack([radius * np.cos(angles), radius * np.sin(angles)], -1)
    return np.concatenate([np.c_[ring, np.full(n, -half_height)], np.c_[ring, np.full(n, half_height)]])


def _vertex_str(v: np.ndarray) -> str:
    return " ".join(f"{x:.6f}" for x in v.ravel())


def tactile_reach_xml() -> str:
    r, hh, fr, fh = REACH_CYLINDER_RADIUS, REACH_CYLINDER_HALF_HEIGHT, REACH_FEATURE_RADIUS, REACH_FEATURE_HEIGHT
    # Collision for the cylinder body is a 16-gon prism (MJX has no box-cylinder collider);
    # the visual is the true cylinder.
    assets = f"""
    <mesh name="cylinder_hull" vertex="{_vertex_str(_prism_vertices(16, r, hh))}"/>
    <mesh name="triangle_prism" vertex="{_vertex_str(_prism_vertices(3, 0.0105, fh / 2))}"/>"""
    angles = 2 * np.pi * np.arange(3) / 3
    fx, fy = fr * np.cos(angles), fr * np.sin(angles)
    features = f"""
        <geom name="feature_square" type="box" size="0.008 0.008 {fh / 2}" pos="{fx[0]:.5f} {fy[0]:.5f} {hh + fh / 2}" rgba="{REACH_COLOUR}" {_OBJ_EE_ONLY}/>
        <geom name="feature_triangle" type="mesh" mesh="triangle_prism" pos="{fx[1]:.5f} {fy[1]:.5f} {hh + fh / 2}" rgba="{REACH_COLOUR}" {_OBJ_EE_ONLY}/>
        <geom name="feature_sphere" type="sphere" size="0.009" pos="{fx[2]:.5f} {fy[2]:.5f} {hh + fh - 0.009}" rgba="{REACH_COLOUR}" {_OBJ_EE_ONLY}/>
        <site name="target_square" pos="{fx[0]:.5f} {fy[0]:.5f} {hh + fh}" size="0.003" group="4"/>
        <site name="target_triangle" pos="{fx[1]:.5f} {fy[1]:.5f} {hh + fh}" size="0.003" group="4"/>
        <site name="target_sphere" pos="{fx[2]:.5f} {fy[2]:.5f} {hh + fh}" size="0.003" group="4"/>"""
    objects = f"""
    <body name="cylinder" mocap="true" pos="0 0 {TABLE_TOP + hh}">
      <geom name="cylinder_visual" type="cylinder" size="{r} {hh}" rgba="{REACH_COLOUR}" contype="0" conaffinity="0"/>
      <geom name="cylinder_collision" type="mesh" mesh="cylinder_hull" rgba="0 0 0 0" group="3" {_OBJ_EE_ONLY}/>
      {features}
    </body>"""
    return scene_xml("tactile_reach", "palm", (0.4, 0.4), objects, assets)


# ---------------------------------------------------------------- Door

DOOR_PANEL_HALF = (0.11, 0.01, 0.15)  # width, thickness, height
DOOR_LATCH_RELEASE = 0.4  # handle angle (rad) past which the latch lets the door move
DOOR_HANDLE_RANGE = np.pi / 2


def door_xml() -> str:
    """A hinged door on a frame, facing -y in its own frame (the robot after the -pi/2 yaw).

    The frame body is placed per episode (body_pos/body_quat); the panel swings on `hinge`
    away from the robot; the lever `latch` turns about the panel normal when pushed down.
    An equality constraint pins the hinge while the latch is closed (robosuite lock=True);
    the env switches it off once the handle angle passes DOOR_LATCH_RELEASE.
    """
    w, t, h = DOOR_PANEL_HALF
    z0 = 0.02 + h  # panel centre height above the table
    objects = f"""
    <body name="door_frame" pos="0.08 0 {TABLE_TOP}" euler="0 0 {-np.pi / 2}">
      <geom name="frame_left" type="box" size="0.015 0.03 {h + 0.03}" pos="{w + 0.03} 0 {h + 0.03}" rgba="0.45 0.3 0.2 1" {_OBJ_EE_ONLY}/>
      <geom name="frame_right" type="box" size="0.015 0.03 {h + 0.03}" pos="{-w - 0.03} 0 {h + 0.03}" rgba="0.45 0.3 0.2 1" {_OBJ_EE_ONLY}/>
      <geom name="frame_top" type="box" size="{w + 0.045} 0.03 0.015" pos="0 0 {2 * h + 0.075}" rgba="0.45 0.3 0.2 1" {_OBJ_EE_ONLY}/>
      <body name="door" pos="{w + 0.012} 0 {z0}">
        <joint name="hinge" type="hinge" axis="0 0 -1" range="0 1.5" damping="0.1" frictionloss="0" armature="0.01"/>
        <geom name="door_panel" type="box" size="{w} {t} {h}" pos="{-w} 0 0" rgba="0.75 0.6 0.4 1" friction="0 0 0"
              mass="2" {_OBJ_EE_ONLY}/>
        <body name="latch" pos="{-2 * w + 0.03} {-t - 0.012} 0.0">
          <joint name="latch" type="hinge" axis="0 1 0" range="0 {DOOR_HANDLE_RANGE}" damping="0.05" stiffness="0.4" springref="0"/>
          <geom name="latch_base" type="capsule" fromto="0 0.012 0 0 -0.01 0" size="0.008" rgba="0.8 0.8 0.82 1" mass="0.05" {_OBJ_EE_ONLY}/>
          <geom name="handle" type="capsule" fromto="0 -0.012 0 0.09 -0.012 0" size="0.011" rgba="0.8 0.8 0.82 1" mass="0.1" {_OBJ_EE_ONLY}/>
          <site name="handle" pos="0.06 -0.012 0" size="0.005" group="4"/>
        </body>
      </body>
    </body>"""
    equality = '<equality><joint name="door_lock" joint1="hinge" polycoef="0 0 0 0 0"/></equality>'
    return scene_xml("door", "palm", (0.4, 0.15), objects, equality=equality)


# ---------------------------------------------------------------- TactileLift

LIFT_CUBE_HALF_RANGE = (0.020, 0.022)
LIFT_N_PROTRUSIONS = 6
LIFT_PROTRUSION_RADIUS = 0.004
# Protrusions are far more slippery than the cube's faces.
LIFT_PROTRUSION_FRICTION = "0.1 0.005 0.0001"


def tactile_lift_xml() -> str:
    s = LIFT_CUBE_HALF_RANGE[0]
    bumps = "\n".join(
        f'      <geom name="protrusion{i}" type="sphere" size="{LIFT_PROTRUSION_RADIUS}" pos="0 0 {s}" rgba="0.2 0.7 0.3 1"'
        f' friction="{LIFT_PROTRUSION_FRICTION}" mass="0.0005" {_OBJ}/>'
        for i in range(LIFT_N_PROTRUSIONS)
    )
    objects = f"""
    <body name="cube" pos="0 0 {TABLE_TOP + s}">
      <freejoint name="cube"/>
      <geom name="cube" type="box" size="{s} {s} {s}" rgba="0.8 0.15 0.15 1" friction="1 0.005 0.0001" density="1000" {_OBJ}/>
{bumps}
    </body>"""
    return scene_xml("tactile_lift", "gripper", (0.4, 0.4), objects)
