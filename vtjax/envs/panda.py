"""The Franka Panda arm as MJCF built from primitive geoms, with a palm or a gripper.

Kinematics, joint limits and torque limits are the Panda's published values (the same body
frames as MuJoCo Menagerie's `franka_emika_panda/panda.xml`). Each link is drawn as a capsule
"bone" from its frame to the next joint; the link's mass (Franka's identified link masses)
sits on that bone and MuJoCo derives the inertia from it, so masses are close to the real
arm and inertias are those of the capsules.

Collision bits (contype / conaffinity), chosen so that MJX only tests the pairs that matter:
    1  static world (the table plane)     collides with objects and the end-effector
    2  end-effector (hand, palm, pads)    collides with world and objects
    4  objects                            collide with world and the end-effector
The arm's links never collide (robosuite's Panda tasks never rely on link contacts), which
removes most candidate pairs from MJX's collision pass.
"""

from __future__ import annotations

import numpy as np

# robosuite Panda init_qpos.
INIT_QPOS = np.array([0.0, np.pi / 16.0, 0.0, -np.pi / 2.0 - np.pi / 3.0, 0.0, np.pi - 0.2, np.pi / 4.0])
JOINT_RANGES = np.array([
    [-2.8973, 2.8973],
    [-1.7628, 1.7628],
    [-2.8973, 2.8973],
    [-3.0718, -0.0698],
    [-2.8973, 2.8973],
    [-0.0175, 3.7525],
    [-2.8973, 2.8973],
])
TORQUE_LIMITS = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
LINK_MASSES = np.array([4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522])
ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
# Where the robot base sits: robosuite's Panda on its mount, in front of a table centred
# at the origin with its top at z = 0.8.
BASE_POS = (-0.56, 0.0, 0.912)

# Tactile membrane: a thin box, its local +z the outward normal. MEMBRANE_H is the sensing
# depth from the back plane (the membrane's full thickness, so a touch on the front face
# reads ~0 and deeper penetration reads more). Public optical-tactile simulators use
# 4-10 mm gels; 4 mm keeps the pad thin on a Panda finger.
MEMBRANE_H = 0.004
PALM_PAD_HALF = (0.02, 0.02, MEMBRANE_H / 2.0)
FINGER_PAD_HALF = (0.009, 0.012, MEMBRANE_H / 2.0)
# The gel is softer than the rigid objects: a longer solref time constant lets an object
# sink a few millimetres into the pad under the forces the OSC applies, as a gel would.
PAD_SOLREF = "0.2 1"
PAD_SOLIMP = "0.5 0.95 0.004"
# Finger pads are stiffer: a grasp on a soft pad creeps (MuJoCo's soft friction), and the
# gripper presses far harder (up to 20 N) than the palm.
FINGER_PAD_SOLREF = "0.05 1"

GRIPPER_OPEN = 0.04  # finger travel per side (m)

_WHITE = "0.95 0.95 0.95 1"
_GREY = "0.35 0.35 0.38 1"
_PAD = "0.25 0.55 0.85 1"
_ARM = 'contype="0" conaffinity="0"'
_EE = 'contype="2" conaffinity="5"'


def _palm_xml() -> str:
    ax, ay, az = PALM_PAD_HALF
    plate = 0.008
    pad_z = 2 * plate + az
    front = pad_z + az
    return f"""
        <geom name="palm_plate" type="box" size="0.03 0.03 {plate}" pos="0 0 {plate}" rgba="{_GREY}" mass="0.6" {_EE}/>
        <geom name="palm_pad" type="box" size="{ax} {ay} {az}" pos="0 0 {pad_z}" rgba="{_PAD}" mass="0.01"
              solref="{PAD_SOLREF}" solimp="{PAD_SOLIMP}" {_EE}/>
        <site name="palm_pad" pos="0 0 {front}" size="0.004" rgba="1 0 0 1" group="4"/>
        <site name="eef" pos="0 0 {front}" size="0.004" rgba="0 1 0 1" group="4"/>"""


def _finger_xml(side: str, sign: float) -> str:
    ax, ay, az = FINGER_PAD_HALF
    # The finger's inner face is at local y = 0; the finger body extends outward (sign * y).
    # The pad sits on the inner face, its +z pointing at the other finger (-sign * y).
    quat = "0.7071068 0.7071068 0 0" if sign > 0 else "0.7071068 -0.7071068 0 0"
    return f"""
        <body name="{side}_finger" pos="0 0 0.0584">
          <joint name="{side}_finger_joint" type="slide" axis="0 {sign:g} 0" range="0 {GRIPPER_OPEN}" damping="5" armature="0.1"/>
          <geom name="{side}_finger" type="box" size="0.01 0.008 0.026" pos="0 {sign * (0.008 + 2 * az):g} 0.026"
                rgba="{_GREY}" mass="0.1" {_EE}/>
          <geom name="{side}_pad" type="box" size="{ax} {ay} {az}" pos="0 {sign * az:g} 0.036" quat="{quat}"
                rgba="{_PAD}" mass="0.005" solref="{FINGER_PAD_SOLREF}" solimp="{PAD_SOLIMP}" {_EE}/>
        </body>"""


def _gripper_xml() -> str:
    return f"""
        <geom name="hand" type="box" size="0.025 0.1 0.03" pos="0 0 0.028" rgba="{_WHITE}" mass="0.73" {_EE}/>
        {_finger_xml("left", 1.0)}
        {_finger_xml("right", -1.0)}
        <site name="eef" pos="0 0 0.0944" size="0.004" rgba="0 1 0 1" group="4"/>"""


def robot_xml(end_effector: str) -> str:
    """MJCF <body> of the Panda with `end_effector` in {"palm", "gripper"} at the flange."""
    if end_effector not in ("palm", "gripper"):
        raise ValueError(f"end_effector must be 'palm' or 'gripper', got {end_effector!r}")
    tool = _palm_xml() if end_effector == "palm" else _gripper_xml()
    m = LINK_MASSES
    r = JOINT_RANGES
    bx, by, bz = BASE_POS
    return f"""
    <body name="mount" pos="{bx} {by} {bz}">
      <geom name="pedestal" type="box" size="0.11 0.11 {bz / 2}" pos="-0.04 0 {-bz / 2}" rgba="0.2 0.2 0.22 1" {_ARM}/>
      <body name="link0" childclass="panda">
        <geom name="link0" type="capsule" fromto="0 0 0.02 0 0 0.2" size="0.07" rgba="{_WHITE}" {_ARM}/>
        <body name="link1" pos="0 0 0.333">
          <joint name="joint1" range="{r[0, 0]} {r[0, 1]}"/>
          <geom name="link1" type="capsule" fromto="0 0 -0.13 0 0 0.0" size="0.065" rgba="{_WHITE}" mass="{m[0]}" {_ARM}/>
          <body name="link2" quat="1 -1 0 0">
            <joint name="joint2" range="{r[1, 0]} {r[1, 1]}"/>
            <geom name="link2" type="capsule" fromto="0 0 0 0 -0.25 0" size="0.06" rgba="{_WHITE}" mass="{m[1]}" {_ARM}/>
            <body name="link3" pos="0 -0.316 0" quat="1 1 0 0">
              <joint name="joint3" range="{r[2, 0]} {r[2, 1]}"/>
              <geom name="link3" type="capsule" fromto="0 0 -0.07 0.0825 0 0" size="0.058" rgba="{_WHITE}" mass="{m[2]}" {_ARM}/>
              <body name="link4" pos="0.0825 0 0" quat="1 1 0 0">
                <joint name="joint4" range="{r[3, 0]} {r[3, 1]}"/>
                <geom name="link4" type="capsule" fromto="0 0 0 -0.0825 0.3 0" size="0.055" rgba="{_WHITE}" mass="{m[3]}" {_ARM}/>
                <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0">
                  <joint name="joint5" range="{r[4, 0]} {r[4, 1]}"/>
                  <geom name="link5" type="capsule" fromto="0 0 -0.1 0 0 0" size="0.05" rgba="{_WHITE}" mass="{m[4]}" {_ARM}/>
                  <body name="link6" quat="1 1 0 0">
                    <joint name="joint6" range="{r[5, 0]} {r[5, 1]}"/>
                    <geom name="link6" type="capsule" fromto="0 0 0 0.088 0 0" size="0.045" rgba="{_GREY}" mass="{m[5]}" {_ARM}/>
                    <body name="link7" pos="0.088 0 0" quat="1 1 0 0">
                      <joint name="joint7" range="{r[6, 0]} {r[6, 1]}"/>
                      <geom name="link7" type="capsule" fromto="0 0 -0.04 0 0 0.09" size="0.042" rgba="{_WHITE}" mass="{m[6]}" {_ARM}/>
                      <body name="hand" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834">
                        {tool}
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>"""


def actuator_xml(end_effector: str) -> str:
    """Torque motors on the seven arm joints (the OSC writes them), plus finger position servos."""
    motors = "\n".join(
        f'    <motor name="{j}" joint="{j}" ctrlrange="{-t} {t}" ctrllimited="true"/>'
        for j, t in zip(ARM_JOINTS, TORQUE_LIMITS)
    )
    if end_effector == "gripper":
        motors += "\n" + "\n".join(
            f'    <position name="{s}_finger" joint="{s}_finger_joint" kp="1000" kv="10" ctrlrange="0 {GRIPPER_OPEN}"'
            f' forcerange="-20 20" forcelimited="true"/>'
            for s in ("left", "right")
        )
    return f"  <actuator>\n{motors}\n  </actuator>"


ROBOT_DEFAULTS = """
    <default class="panda">
      <joint type="hinge" axis="0 0 1" damping="0.1" armature="0.1"/>
    </default>"""
