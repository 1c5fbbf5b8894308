"""DR Visual: per-episode randomisation of lights, cameras and geom colours from a PRNG key.

Pure functions: ``randomize_visual(key, defaults, config)`` returns a new :class:`VisualParams`
that the camera consumes; nothing about the physics (``mjx.Model`` / ``mjx.Data``) is
touched. Batch over environments with
``jax.vmap(lambda k: randomize_visual(k, defaults, config))(keys)`` (the config is static).
'DR off' is ``default_visual_params(model)`` through the same renderer; a config with
every ``randomize_*`` False returns the defaults unchanged (bit-identical images).

Defaults are robosuite 1.x ``DomainRandomizationWrapper``'s (SPEC section 3):
- lighting (``LightingModder``): position += U(-0.1, 0.1) m per axis (body frame);
  direction rotated by a random axis-angle, axis uniform on the sphere, angle U(0, 0.35)
  rad; ambient / diffuse / specular += U(-0.1, 0.1) per channel (clipped to [0, 1] here);
  each light on or off with probability 1/2 (``randomize_active``). MuJoCo's headlight is
  not a model light and is left alone, as in robosuite. A light switched off here loses
  its diffuse and specular light but keeps its ambient (``light_off_keeps_ambient``):
  robosuite's arena lights carry no ambient, so its switch removes direct light only, while
  the vtjax scenes keep most of their ambient in the "sun", which a whole switch would take
  with it (experiments/results/dr_visual/README.md measures both).
  ``light_off_keeps_ambient=False`` switches lights off whole, as ``model.light_active`` does.
- camera (``CameraModder``): position += U(-0.01, 0.01) m per axis, orientation rotated by
  a random axis-angle with angle U(0, 0.087) rad, fovy += U(-5, 5) degrees. robosuite
  perturbs the camera's body-frame pose; here both perturbations are applied in the camera
  frame (same rotation distribution; the position box is rotated, at 1 cm it is immaterial).
- colours (``TextureModder`` with ``randomize_local=True``, ``local_rgb_interpolation=0.2``,
  ``randomize_material=True``, ``local_material_interpolation=0.3``):
  ``rgb = 0.8 rgb + 0.2 U(0, 1)^3``, specular and shininess ``0.7 x + 0.3 U(0, 1)``.
  ``color_interpolation=1`` gives fully random colours. The renderer has no textures, so
  robosuite's checker / noise / gradient texture variations and skybox have no counterpart.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from vtjax.render.camera import VisualParams

__all__ = ["VisualDRConfig", "random_rotation", "randomize_visual"]


@dataclasses.dataclass(frozen=True)
class VisualDRConfig:
    """What DR Visual perturbs and by how much (robosuite defaults).

    ``color_groups``: optional per-geom group index (length ngeom); geoms of one group get
    the same random colour draw (e.g. tactile features that must keep the colour of the
    object they sit on). None: every geom draws its own.
    """

    randomize_lights: bool = True
    light_position_m: float = 0.1
    light_direction_rad: float = 0.35
    light_ambient: float = 0.1
    light_diffuse: float = 0.1
    light_specular: float = 0.1
    randomize_light_active: bool = True
    light_off_keeps_ambient: bool = True
    randomize_camera: bool = True
    camera_position_m: float = 0.01
    camera_rotation_rad: float = 0.087
    camera_fovy_deg: float = 5.0
    randomize_colors: bool = True
    color_interpolation: float = 0.2
    randomize_material: bool = True
    material_interpolation: float = 0.3
    color_groups: tuple[int, ...] | None = None


NO_DR = VisualDRConfig(randomize_lights=False, randomize_camera=False, randomize_colors=False)


def random_rotation(key, n: int, max_angle_rad: float):
    """``[n, 3, 3]`` rotations about uniform random axes by angles U(0, max_angle_rad)."""
    k_axis, k_angle = jax.random.split(key)
    axis = jax.random.normal(k_axis, (n, 3))
    axis = axis / jnp.maximum(jnp.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
    angle = jax.random.uniform(k_angle, (n, 1, 1), maxval=max_angle_rad)
    x, y, z = axis[:, 0], axis[:, 1], axis[:, 2]
    zero = jnp.zeros_like(x)
    skew = jnp.stack([jnp.stack([zero, -z, y], -1), jnp.stack([z, zero, -x], -1),
                      jnp.stack([-y, x, zero], -1)], axis=-2)
    # Rodrigues: R = I + sin(a) K + (1 - cos(a)) K^2.
    return jnp.eye(3) + jnp.sin(angle) * skew + (1.0 - jnp.cos(angle)) * (skew @ skew)


def _jitter(key, value, size):
    return jnp.clip(value + jax.random.uniform(key, value.shape, minval=-size, maxval=size), 0.0, 1.0)


def randomize_visual(key, defaults: VisualParams, config: VisualDRConfig = VisualDRConfig()) -> VisualParams:
    """One episode's randomised :class:`VisualParams` around ``defaults``."""
    keys = jax.random.split(key, 10)
    p = defaults
    if config.randomize_lights and p.light_pos.shape[0] > 0:
        nl = p.light_pos.shape[0]
        light_pos = p.light_pos + jax.random.uniform(keys[0], p.light_pos.shape, minval=-config.light_position_m,
                                                     maxval=config.light_position_m)
        light_dir = jnp.einsum("lij,lj->li", random_rotation(keys[1], nl, config.light_direction_rad), p.light_dir)
        active = p.light_active
        ambient = _jitter(keys[3], p.light_ambient, config.light_ambient)
        diffuse = _jitter(keys[4], p.light_diffuse, config.light_diffuse)
        specular = _jitter(keys[5], p.light_specular, config.light_specular)
        if config.randomize_light_active:
            on = jax.random.bernoulli(keys[2], 0.5, (nl,))
            if config.light_off_keeps_ambient:
                diffuse, specular = (jnp.where(on[:, None], x, 0.0) for x in (diffuse, specular))
            else:
                active = on.astype(p.light_active.dtype)
        p = p.replace(light_pos=light_pos, light_dir=light_dir, light_ambient=ambient, light_diffuse=diffuse,
                      light_specular=specular, light_active=active)
    if config.randomize_camera and p.cam_fovy.shape[0] > 0:
        nc = p.cam_fovy.shape[0]
        p = p.replace(
            cam_pos_offset=p.cam_pos_offset + jax.random.uniform(
                keys[6], (nc, 3), minval=-config.camera_position_m, maxval=config.camera_position_m),
            cam_rot=random_rotation(keys[7], nc, config.camera_rotation_rad) @ p.cam_rot,
            cam_fovy=p.cam_fovy + jax.random.uniform(
                keys[8], (nc,), minval=-config.camera_fovy_deg, maxval=config.camera_fovy_deg),
        )
    if config.randomize_colors:
        ngeom = p.geom_rgb.shape[0]
        groups = jnp.arange(ngeom) if config.color_groups is None else jnp.asarray(config.color_groups)
        k_rgb, k_spec, k_shin = jax.random.split(keys[9], 3)
        draw = jax.random.uniform(k_rgb, (ngeom, 3))[groups]
        a = config.color_interpolation
        p = p.replace(geom_rgb=(1.0 - a) * p.geom_rgb + a * draw)
        if config.randomize_material:
            b = config.material_interpolation
            p = p.replace(
                geom_specular=(1.0 - b) * p.geom_specular + b * jax.random.uniform(k_spec, (ngeom,))[groups],
                geom_shininess=(1.0 - b) * p.geom_shininess + b * jax.random.uniform(k_shin, (ngeom,))[groups],
            )
    return p
