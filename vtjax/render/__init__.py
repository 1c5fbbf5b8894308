"""Jitted, vmap-able JAX ray casting: camera images and tactile imprints of an MJX scene.

    from vtjax import render
    scene = render.scene_from_model(model)            # static: visible geoms by type
    lights = render.lights_from_model(model)
    params = render.default_visual_params(model)      # DR Visual: render.randomize_visual(key, params)
    img = render.render(scene, lights, params, data, camera=0, height=84, width=84)
    pad = render.tactile_sensor(model, "palm_pad", exclude_geoms=render.subtree_geoms(model, "link0"))
    tac = render.imprint(pad, data.geom_xpos, data.geom_xmat)   # [84, 84] metres
    touching = render.contact_signal(tac)
    frame = render.notebook_frame(obs["camera"], obs["tactile"], contact)   # NumPy: camera | imprint | flag
"""

from vtjax.render.camera import (
    CameraImage,
    Lights,
    VisualParams,
    camera_pose,
    default_visual_params,
    lights_from_model,
    project,
    render,
    render_camera,
)
from vtjax.render.dr_visual import NO_DR, VisualDRConfig, randomize_visual
from vtjax.render.layout import notebook_frame
from vtjax.render.raycast import Hit, cast
from vtjax.render.scene import Scene, collision_geoms, scene_from_model, subtree_geoms, visible_geoms
from vtjax.render.tactile import (
    DEFAULT_CONTACT_THRESHOLD_M,
    DEFAULT_RESOLUTION,
    TactileSensor,
    contact_signal,
    imprint,
    tactile_sensor,
    to_uint8,
)

__all__ = [
    "DEFAULT_CONTACT_THRESHOLD_M",
    "DEFAULT_RESOLUTION",
    "NO_DR",
    "CameraImage",
    "Hit",
    "Lights",
    "Scene",
    "TactileSensor",
    "VisualDRConfig",
    "VisualParams",
    "camera_pose",
    "cast",
    "collision_geoms",
    "contact_signal",
    "default_visual_params",
    "imprint",
    "lights_from_model",
    "notebook_frame",
    "project",
    "randomize_visual",
    "render",
    "render_camera",
    "scene_from_model",
    "subtree_geoms",
    "tactile_sensor",
    "to_uint8",
    "visible_geoms",
]
