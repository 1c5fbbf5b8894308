"""A new task on vtjax's public API: touch a block on the table with the palm's tactile pad.

    from touch_block import TouchBlock
    env = Episodes(TouchBlock(sensors=("camera", "tactile", "proprio"), image_size=84))
    state = env.reset(jax.random.key(0))        # vmap and batch_step as for vtjax.make's envs

docs/adding-a-task.md walks through it; tests/envs/test_example_task.py checks it against C MuJoCo.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from vtjax.envs import scenes
from vtjax.envs.base import PAD_CONTACT_DEPTH, Env
from vtjax.envs.tasks import reach_reward, sample_placement, yaw_quat

BLOCK_HALF = 0.025  # m: a 5 cm cube


def _id(m: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(m, kind, name)
    if i < 0:
        raise ValueError(f"no {kind.name} named {name!r} in the scene")
    return i


class TouchBlock(Env):
    """Touch a block placed at random on the table with the palm's tactile pad.

    reward = 1 on success, else (1 - tanh(10 d)) / 2.25, d = |palm pad - top of the block|.
    success = the pad presses into the block (contact deeper than 0.1 mm).
    """

    name = "touch_block"
    end_effector = "palm"  # the Panda with the palm and its 40 x 40 mm pad
    pad_names = ("palm_pad",)  # the pads the "tactile" image and the contact flag read
    object_body_names = ("block",)  # what DR dynamics may perturb
    x_range, y_range = (-0.08, 0.08), (-0.12, 0.12)  # placement on the table (m)

    def _build_model(self) -> mujoco.MjModel:
        # A mocap body: fixed where the reset puts it; only the end-effector collides with it.
        objects = f"""
    <body name="block" mocap="true" pos="0 0 {scenes.TABLE_TOP + BLOCK_HALF}">
      <geom name="block" type="box" size="{BLOCK_HALF} {BLOCK_HALF} {BLOCK_HALF}" rgba="0.2 0.45 0.8 1"
            contype="4" conaffinity="2"/>
      <site name="block_top" pos="0 0 {BLOCK_HALF}" size="0.003" group="4"/>
    </body>"""
        return mujoco.MjModel.from_xml_string(scenes.scene_xml(self.name, self.end_effector, (0.4, 0.4), objects))

    def _setup(self) -> None:
        m = self.mj_model
        self.mocap_id = int(m.body_mocapid[_id(m, mujoco.mjtObj.mjOBJ_BODY, "block")])
        self.block_geom = _id(m, mujoco.mjtObj.mjOBJ_GEOM, "block")
        self.top_site = _id(m, mujoco.mjtObj.mjOBJ_SITE, "block_top")
        self.pad_site = _id(m, mujoco.mjtObj.mjOBJ_SITE, "palm_pad")

    def _reset_task(self, key: jax.Array, data: mjx.Data, sys: dict):
        x, y, yaw = sample_placement(key, self.x_range, self.y_range, (-jnp.pi, jnp.pi))
        pos = jnp.array([x, y, scenes.TABLE_TOP + BLOCK_HALF])
        data = data.replace(mocap_pos=data.mocap_pos.at[self.mocap_id].set(pos),
                            mocap_quat=data.mocap_quat.at[self.mocap_id].set(yaw_quat(yaw)))
        return data, sys

    def reward_terms(self, data: mjx.Data) -> dict:
        d = jnp.linalg.norm(data.site_xpos[self.pad_site] - data.site_xpos[self.top_site])
        return {"reach": reach_reward(d) / 2.25}

    def success(self, data: mjx.Data) -> jax.Array:
        return self.geom_contact(data, self.pad_geoms, (self.block_geom,), PAD_CONTACT_DEPTH)

    def object_state(self, data: mjx.Data) -> dict:
        top = data.site_xpos[self.top_site]
        return {"block_pos": top, "block_to_eef_pos": top - data.site_xpos[self.pad_site]}
