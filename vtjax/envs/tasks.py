"""The paper's three tasks: TactileReach, Door and TactileLift (SPEC section 1)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from vtjax.envs import panda, scenes
from vtjax.envs.base import PAD_CONTACT_DEPTH, Env, _id

_GEOM, _BODY, _SITE, _JOINT = (mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_SITE,
                               mujoco.mjtObj.mjOBJ_JOINT)


def yaw_quat(yaw: jax.Array) -> jax.Array:
    """Unit quaternion (w, x, y, z) of a rotation by `yaw` rad about world z."""
    return jnp.array([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])


def sample_placement(key: jax.Array, x_range, y_range, yaw_range) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Uniform (x, y, yaw) of an object on the table, each within its (low, high) range."""
    lo = jnp.array([x_range[0], y_range[0], yaw_range[0]])
    hi = jnp.array([x_range[1], y_range[1], yaw_range[1]])
    x, y, yaw = jax.random.uniform(key, (3,), minval=lo, maxval=hi)
    return x, y, yaw


def reach_reward(distance: jax.Array) -> jax.Array:
    """robosuite's reaching term, 1 - tanh(10 d)."""
    return 1.0 - jnp.tanh(10.0 * distance)


class TactileReach(Env):
    """Touch the target feature on a cylinder with the palm's tactile pad.

    The cylinder (fixed to the table: a mocap body) is placed at random, with a random yaw,
    so the three features sit at unknown places on its top face; they share the cylinder's
    colour and protrude only 6 mm, so only touch tells them apart. The target feature is
    fixed per env (`target`, default "triangle").
    reward = 1 on success, else (1 - tanh(10 d)) / 2.25, d = |palm pad - target feature top|.
    success = the pad presses into the target feature (contact deeper than 0.1 mm).
    """

    name = "tactile_reach"
    end_effector = "palm"
    pad_names = ("palm_pad",)
    object_body_names = ("cylinder",)
    # Placement of the cylinder's axis relative to the table centre (m); yaw uniform.
    x_range = (-0.06, 0.08)
    y_range = (-0.12, 0.12)

    def __init__(self, *args, target: str = "triangle", **kwargs):
        if target not in scenes.REACH_FEATURES:
            raise ValueError(f"unknown target feature {target!r}; valid: {', '.join(scenes.REACH_FEATURES)}")
        self.target = target
        super().__init__(*args, **kwargs)

    @property
    def task_kwargs(self) -> dict:
        return {"target": self.target}

    def _build_model(self) -> mujoco.MjModel:
        return mujoco.MjModel.from_xml_string(scenes.tactile_reach_xml())

    def _setup(self) -> None:
        m = self.mj_model
        self.mocap_id = int(m.body_mocapid[_id(m, _BODY, "cylinder")])
        self.target_geom = _id(m, _GEOM, f"feature_{self.target}")
        self.target_site = _id(m, _SITE, f"target_{self.target}")
        self.pad_site = _id(m, _SITE, "palm_pad")
        self.feature_geoms = tuple(_id(m, _GEOM, f"feature_{f}") for f in scenes.REACH_FEATURES)

    def colour_groups(self):
        # The features keep the cylinder's colour under DR Visual: only touch tells them apart.
        groups = list(range(self.mj_model.ngeom))
        cylinder = _id(self.mj_model, _GEOM, "cylinder_visual")
        for g in self.feature_geoms:
            groups[g] = cylinder
        return tuple(groups)

    def _reset_task(self, key, data, sys):
        x, y, yaw = sample_placement(key, self.x_range, self.y_range, (-jnp.pi, jnp.pi))
        pos = jnp.array([x, y, scenes.TABLE_TOP + scenes.REACH_CYLINDER_HALF_HEIGHT])
        data = data.replace(mocap_pos=data.mocap_pos.at[self.mocap_id].set(pos),
                            mocap_quat=data.mocap_quat.at[self.mocap_id].set(yaw_quat(yaw)))
        return data, sys

    def target_distance(self, data: mjx.Data) -> jax.Array:
        return jnp.linalg.norm(data.site_xpos[self.pad_site] - data.site_xpos[self.target_site])

    def success(self, data: mjx.Data) -> jax.Array:
        return self.geom_contact(data, self.pad_geoms, (self.target_geom,), PAD_CONTACT_DEPTH)

    def reward_terms(self, data):
        return {"reach": reach_reward(self.target_distance(data)) / 2.25}

    def object_state(self, data):
        # Door's naming (X_to_eef_pos = X - eef), the palm pad's centre as the eef.
        target = data.site_xpos[self.target_site]
        return {"target_pos": target, "target_to_eef_pos": target - data.site_xpos[self.pad_site]}


class Door(Env):
    """Open a latched door with the palm: turn the lever handle down, then push the door.

    reward = 1 if hinge > 0.3 rad, else 0.25 (1 - tanh(10 |handle - eef|))
             + clip(0.25 |handle_angle / (pi/2)|, -0.25, 0.25)          (robosuite Door)
    The latch (robosuite lock=True) is an equality constraint that pins the hinge while the
    handle is turned less than DOOR_LATCH_RELEASE and the door is closed. The door opens
    away from the robot, so a palm (which cannot pull) can open it.
    """

    name = "door"
    end_effector = "palm"
    pad_names = ("palm_pad",)
    object_body_names = ("door_frame",)
    x_range = (0.07, 0.09)
    y_range = (-0.01, 0.01)
    yaw_range = (-np.pi / 2 - 0.25, -np.pi / 2)
    success_angle = 0.3
    # The latch re-engages only on a closed door (hinge below this angle, rad).
    closed_angle = 0.02

    def _build_model(self) -> mujoco.MjModel:
        return mujoco.MjModel.from_xml_string(scenes.door_xml())

    def _setup(self) -> None:
        m = self.mj_model
        self.frame_body = _id(m, _BODY, "door_frame")
        self.hinge_qpos = int(m.jnt_qposadr[_id(m, _JOINT, "hinge")])
        self.latch_qpos = int(m.jnt_qposadr[_id(m, _JOINT, "latch")])
        self.door_body = _id(m, _BODY, "door")
        self.handle_site = _id(m, _SITE, "handle")
        self.eef_site = _id(m, _SITE, "palm_pad")
        self.lock_eq = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, "door_lock")

    def _reset_task(self, key, data, sys):
        x, y, yaw = sample_placement(key, self.x_range, self.y_range, self.yaw_range)
        body_pos = jnp.asarray(self.mj_model.body_pos, jnp.float32)
        body_quat = jnp.asarray(self.mj_model.body_quat, jnp.float32)
        sys = dict(sys)
        sys["body_pos"] = body_pos.at[self.frame_body].set(jnp.array([x, y, scenes.TABLE_TOP]))
        sys["body_quat"] = body_quat.at[self.frame_body].set(yaw_quat(yaw))
        return data, sys

    def latched(self, data: mjx.Data) -> jax.Array:
        return (data.qpos[self.latch_qpos] < scenes.DOOR_LATCH_RELEASE) & (data.qpos[self.hinge_qpos] < self.closed_angle)

    def _pre_substep(self, m, data):
        return data.replace(eq_active=data.eq_active.at[self.lock_eq].set(self.latched(data)))

    def hinge_angle(self, data: mjx.Data) -> jax.Array:
        return data.qpos[self.hinge_qpos]

    def handle_angle(self, data: mjx.Data) -> jax.Array:
        return data.qpos[self.latch_qpos]

    def success(self, data):
        return self.hinge_angle(data) > self.success_angle

    def reward_terms(self, data):
        dist = jnp.linalg.norm(data.site_xpos[self.handle_site] - data.site_xpos[self.eef_site])
        return {"reach": 0.25 * reach_reward(dist),
                "turn": jnp.clip(0.25 * jnp.abs(self.handle_angle(data) / (jnp.pi / 2)), -0.25, 0.25)}

    def object_state(self, data):
        # robosuite Door's names and signs (X_to_eef_pos = X - eef); handle_qpos as robosuite's latched door adds.
        door, handle = data.xpos[self.door_body], data.site_xpos[self.handle_site]
        eef = data.site_xpos[self.eef_site]
        return {"door_pos": door, "handle_pos": handle, "door_to_eef_pos": door - eef,
                "handle_to_eef_pos": handle - eef, "hinge_qpos": self.hinge_angle(data)[None],
                "handle_qpos": self.handle_angle(data)[None]}


class TactileLift(Env):
    """Grasp and lift a cube whose surface carries random low-friction protrusions.

    Each episode: cube half-size in [0.020, 0.022], placed x, y in [-0.03, 0.03] with a
    uniform yaw; LIFT_N_PROTRUSIONS spheres at random places on its five upper faces
    (never the bottom face, so the cube rests flat). Action: 6-D pose delta + gripper
    (-1 open, +1 closed, mapped to the finger position targets).
    reward = 1 on success, else ((1 - tanh(10 d_eef,cube)) + 0.25 grasp) / 2.25
    success = cube centre z > table top + 0.04.
    """

    name = "tactile_lift"
    end_effector = "gripper"
    action_size = 7
    pad_names = ("left_pad", "right_pad")
    object_body_names = ("cube",)
    xy_range = (-0.03, 0.03)
    lift_height = 0.04

    def _build_model(self) -> mujoco.MjModel:
        return mujoco.MjModel.from_xml_string(scenes.tactile_lift_xml())

    def _setup(self) -> None:
        m = self.mj_model
        self.cube_body = _id(m, _BODY, "cube")
        self.cube_geom = _id(m, _GEOM, "cube")
        self.bump_geoms = tuple(_id(m, _GEOM, f"protrusion{i}") for i in range(scenes.LIFT_N_PROTRUSIONS))
        self.cube_qpos = int(m.jnt_qposadr[_id(m, _JOINT, "cube")])
        self.eef_site = _id(m, _SITE, "eef")
        self.finger_qpos = tuple(int(m.jnt_qposadr[_id(m, _JOINT, f"{s}_finger_joint")]) for s in ("left", "right"))
        self.finger_dof = tuple(int(m.jnt_dofadr[_id(m, _JOINT, f"{s}_finger_joint")]) for s in ("left", "right"))
        self.left_geoms = (_id(m, _GEOM, "left_finger"), _id(m, _GEOM, "left_pad"))
        self.right_geoms = (_id(m, _GEOM, "right_finger"), _id(m, _GEOM, "right_pad"))

    def _reset_task(self, key, data, sys):
        m = self.mj_model
        k_size, k_xy, k_yaw, k_face, k_uv = jax.random.split(key, 5)
        lo, hi = scenes.LIFT_CUBE_HALF_RANGE
        s = jax.random.uniform(k_size, (), minval=lo, maxval=hi)
        scale = s / lo
        r = scenes.LIFT_PROTRUSION_RADIUS
        n = scenes.LIFT_N_PROTRUSIONS
        # Faces +x, -x, +y, -y, +z as (normal axis, sign); a bump's centre sits on the face.
        face = jax.random.randint(k_face, (n,), 0, 5)
        axis = jnp.array([0, 0, 1, 1, 2])[face]
        sign = jnp.array([1.0, -1.0, 1.0, -1.0, 1.0])[face]
        uv = jax.random.uniform(k_uv, (n, 3), minval=-(s - r), maxval=s - r)
        onehot = jax.nn.one_hot(axis, 3)
        bump_pos = uv * (1 - onehot) + onehot * (sign * s)[:, None]

        sys = dict(sys)
        geom_size = jnp.asarray(sys.get("geom_size", m.geom_size), jnp.float32)
        sys["geom_size"] = geom_size.at[self.cube_geom].set(jnp.full(3, s))
        geom_pos = jnp.asarray(sys.get("geom_pos", m.geom_pos), jnp.float32)
        sys["geom_pos"] = geom_pos.at[jnp.array(self.bump_geoms)].set(bump_pos)
        rbound = jnp.asarray(sys.get("geom_rbound", m.geom_rbound), jnp.float32)
        sys["geom_rbound"] = rbound.at[self.cube_geom].set(s * jnp.sqrt(3.0))
        body_mass = jnp.asarray(sys.get("body_mass", m.body_mass), jnp.float32)
        body_inertia = jnp.asarray(sys.get("body_inertia", m.body_inertia), jnp.float32)
        sys["body_mass"] = body_mass.at[self.cube_body].multiply(scale ** 3)
        sys["body_inertia"] = body_inertia.at[self.cube_body].multiply(scale ** 5)

        xy = jax.random.uniform(k_xy, (2,), minval=self.xy_range[0], maxval=self.xy_range[1])
        yaw = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)
        pose = jnp.concatenate([xy, jnp.array([scenes.TABLE_TOP + s]), yaw_quat(yaw)])
        qpos = data.qpos.at[self.cube_qpos:self.cube_qpos + 7].set(pose)
        qpos = qpos.at[jnp.array(self.finger_qpos)].set(panda.GRIPPER_OPEN)
        data = data.replace(qpos=qpos, ctrl=data.ctrl.at[7:].set(panda.GRIPPER_OPEN))
        return data, sys

    def _gripper_ctrl(self, action):
        a = jnp.clip(action[6:7], -1.0, 1.0)
        width = panda.GRIPPER_OPEN * (1.0 - a) / 2.0
        return jnp.concatenate([width, width])

    def _proprio(self, data):
        base = super()._proprio(data)
        fq = data.qpos[jnp.array(self.finger_qpos)]
        fv = data.qvel[jnp.array(self.finger_dof)]
        return jnp.concatenate([base, fq, fv]).astype(jnp.float32)

    def cube_pos(self, data: mjx.Data) -> jax.Array:
        return data.xpos[self.cube_body]

    def grasped(self, data: mjx.Data) -> jax.Array:
        cube = (self.cube_geom,) + self.bump_geoms
        return self.geom_contact(data, self.left_geoms, cube) & self.geom_contact(data, self.right_geoms, cube)

    def success(self, data: mjx.Data) -> jax.Array:
        return self.cube_pos(data)[2] > scenes.TABLE_TOP + self.lift_height

    def reward_terms(self, data):
        """Below the success height: reach + grasp terms, scaled by 1/2.25."""
        dist = jnp.linalg.norm(data.site_xpos[self.eef_site] - self.cube_pos(data))
        return {"reach": reach_reward(dist) / 2.25, "grasp": 0.25 * self.grasped(data).astype(jnp.float32) / 2.25}

    def object_state(self, data):
        # robosuite Lift's names, signs (gripper_to_cube_pos = eef - cube) and quaternion order (x, y, z, w).
        cube = self.cube_pos(data)
        return {"cube_pos": cube, "cube_quat": jnp.roll(data.xquat[self.cube_body], -1),
                "gripper_to_cube_pos": data.site_xpos[self.eef_site] - cube}


TASK_CLASSES: dict[str, type[Env]] = {"tactile_reach": TactileReach, "door": Door, "tactile_lift": TactileLift}
