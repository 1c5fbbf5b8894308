"""The environment API: a pure `reset(key)` / `step(state, action)` pair over an explicit State.

An `Env` holds only constants (the compiled MuJoCo model, its MJX copy, static indices);
every method is a pure function of its arguments, so `jax.jit(env.step)` and
`jax.vmap(env.reset)` work directly. Per-episode randomness (object placement, the task's
random geometry, domain randomisation) is drawn from a key in `reset` and kept in
`state.info["sys"]`: a small dict of model fields that `step` writes into the MJX model, so
that each environment of a vmapped batch has its own physics.

An `Env` is one episode: its `step` sets `done` at the horizon and stops there. Running totals
and the auto-reset are the `vtjax.envs.wrappers.Episodes` wrapper's (what `vtjax.make` returns).
"""

from __future__ import annotations

import abc
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
from flax import struct
from mujoco import mjx
from mujoco.mjx._src import smooth

from vtjax import render
from vtjax.envs import dr as dr_lib
from vtjax.envs import osc, panda, scenes


@struct.dataclass
class State:
    """One environment's state. Under vmap every leaf gains a leading batch axis.

    data:    mjx.Data of the current physics state
    obs:     dict of observations, one entry per selected sensor
    reward:  float32[] reward of the last step
    done:    bool[] the last step ended the episode (under `Episodes`: the state already holds
             the next episode's start)
    metrics: dict of float32[] (see Env.step and wrappers.Episodes)
    info:    dict of bookkeeping (step counter, reset key, per-episode model fields)
    """

    data: mjx.Data
    obs: dict[str, jax.Array]
    reward: jax.Array
    done: jax.Array
    metrics: dict[str, jax.Array]
    info: dict[str, Any]


def _term_metrics(terms: dict[str, jax.Array]) -> dict[str, jax.Array]:
    return {f"reward/{k}": jnp.asarray(v, jnp.float32) for k, v in terms.items()}


# Contact penetration (m) past which a pad counts as touching: 0.1 mm, well above solver
# noise (1e-6 m) and well below the imprint of a deliberate press (1-3 mm).
PAD_CONTACT_DEPTH = 1e-4


def mass_matrix_layout(backend: str | None = None) -> mujoco.mjtJacobian:
    """The mass-matrix layout the env's model uses on `backend` (default: JAX's default backend).

    Sparse on CPU, dense elsewhere (MJX's own choice for small models on GPU). Why: with the
    dense layout MJX factors with jaxlib 0.10's CPU LAPACK Cholesky, which blocks inside XLA's
    intra-op pool, so two independent factorisations running at once can deadlock a 2-thread
    pool; the sparse layout leaves one chain of LAPACK calls. Same physics either way (the C
    MuJoCo oracle tests); BENCHMARKS.md ("Physics settings and why") has the measurements.
    """
    backend = backend or jax.default_backend()
    return mujoco.mjtJacobian.mjJAC_SPARSE if backend == "cpu" else mujoco.mjtJacobian.mjJAC_DENSE


# mjx.fwd_position's steps without its collision and constraint rows (MJX has no public call for that).
_POSITION_WITHOUT_CONTACTS = (smooth.kinematics, smooth.com_pos, smooth.camlight, smooth.tendon, smooth.crb,
                              smooth.tendon_armature, smooth.factor_m, smooth.transmission)


def reset_forward(m: mjx.Model, data: mjx.Data) -> mjx.Data:
    """`mjx.forward` up to the velocities, without collision: poses, mass matrix and bias forces,
    which is all that an observation, a reward and the OSC read of a fresh state. No pad touches
    anything at a reset, so its contact flag and reward terms are those of a full forward; the
    contact list stays make_data's (no contact) until the first step. The contacts, actuation,
    accelerations and constraint solve are skipped: the next `mjx.step` computes them again and,
    with warm-start off, reads none of them, so the trajectory is the same and the reset compiles
    without a copy of the collision or the solver."""
    for fn in _POSITION_WITHOUT_CONTACTS:
        data = fn(m, data)
    return mjx.fwd_velocity(m, data)


def _id(m: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(m, kind, name)
    if i < 0:
        raise KeyError(f"{kind.name} {name!r} not in model {m.names[:20]!r}")
    return i


class Env(abc.ABC):
    """Base class of the three tasks: physics, reward and observations of one episode.
    Subclasses set the scene and the task's pure hooks: the abstract ones (the model, the
    reward terms, success, the object state) must be defined, the others have defaults."""

    name: str = ""
    end_effector: str = "palm"
    pad_names: tuple[str, ...] = ("palm_pad",)
    object_body_names: tuple[str, ...] = ()  # roots of the bodies that DR dynamics may change

    def __init__(self, sensors: tuple[str, ...] = ("proprio",), dr: tuple[str, ...] = (), horizon: int = 500,
                 image_size: int = 84, camera: str = "agentview"):
        self.sensors = tuple(sensors)
        self.dr = tuple(dr)
        self.horizon = int(horizon)
        self.image_size = int(image_size)
        self.camera = camera
        self.mj_model = self._build_model()
        self.mj_model.opt.jacobian = mass_matrix_layout()
        self.mjx_model = mjx.put_model(self.mj_model)
        m = self.mj_model
        joints = tuple(_id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in panda.ARM_JOINTS)
        site = _id(m, mujoco.mjtObj.mjOBJ_SITE, "eef")
        self.arm = osc.ArmIndex(
            dof=tuple(int(m.jnt_dofadr[j]) for j in joints),
            qpos=tuple(int(m.jnt_qposadr[j]) for j in joints),
            joint=joints,
            site=site,
        )
        self.pad_geoms = tuple(_id(m, mujoco.mjtObj.mjOBJ_GEOM, p) for p in self.pad_names)
        self.robot_bodies = self._subtree(_id(m, mujoco.mjtObj.mjOBJ_BODY, "mount"))
        self.robot_geoms = tuple(g for g in range(m.ngeom) if m.geom_bodyid[g] in self.robot_bodies)
        self.object_bodies = tuple(
            b for name in self.object_body_names for b in self._subtree(_id(m, mujoco.mjtObj.mjOBJ_BODY, name)))
        self.n_substeps = scenes.N_SUBSTEPS
        self._setup()
        self._setup_rendering(camera)

    def _setup_rendering(self, camera: str) -> None:
        """Static renderer data: the visible scene, lights, default looks, one sensor per pad."""
        m = self.mj_model
        self.camera_id = _id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        self.render_scene = render.scene_from_model(m)
        self.lights = render.lights_from_model(m)
        self.visual_defaults = render.default_visual_params(m)
        self.tactile_sensors = tuple(
            render.tactile_sensor(m, g, exclude_geoms=self.robot_geoms, resolution=self.image_size)
            for g in self.pad_geoms)

    @property
    def unwrapped(self) -> "Env":
        """The task env itself (as a wrapper's `unwrapped`)."""
        return self

    @property
    def task_kwargs(self) -> dict:
        """The task options this env was made with (the `**task_kwargs` of `vtjax.make`)."""
        return {}

    def with_dr(self, dr) -> "Env":
        """The same task, sensors, horizon, image size and camera under another randomisation."""
        from vtjax.envs import make

        return make(self.name, sensors=self.sensors, dr=dr, horizon=self.horizon, image_size=self.image_size,
                    camera=self.camera, **self.task_kwargs)

    # ------------------------------------------------------------------ hooks
    @abc.abstractmethod
    def _build_model(self) -> mujoco.MjModel:
        """The task's scene as a MuJoCo model."""

    def _setup(self) -> None:
        """Looks up the task's static indices once the model exists."""

    def _reset_task(self, key: jax.Array, data: mjx.Data, sys: dict[str, jax.Array]):
        """Places the task's objects; returns (data, sys)."""
        return data, sys

    def _pre_substep(self, m: mjx.Model, data: mjx.Data) -> mjx.Data:
        """Task logic that acts on the physics each substep (Door's latch)."""
        return data

    def _gripper_ctrl(self, action: jax.Array) -> jax.Array:
        return jnp.zeros((0,), jnp.float32)

    @abc.abstractmethod
    def reward_terms(self, data: mjx.Data) -> dict[str, jax.Array]:
        """The task's shaped reward terms by name (float32[] each) of a physics state; their sum
        is the reward short of success."""

    @abc.abstractmethod
    def success(self, data: mjx.Data) -> jax.Array:
        """bool[]: the task is solved in this physics state."""

    def reward(self, data: mjx.Data, terms: dict[str, jax.Array] | None = None) -> tuple[jax.Array, jax.Array]:
        """(reward float32[], success bool[]) of a physics state (after mjx.forward): 1 on
        success, else the sum of the reward terms (robosuite's shaped rewards)."""
        terms = self.reward_terms(data) if terms is None else terms
        success = self.success(data)
        return jnp.where(success, 1.0, sum(terms.values())).astype(jnp.float32), success

    @abc.abstractmethod
    def object_state(self, data: mjx.Data) -> dict[str, jax.Array]:
        """The task's privileged object quantities by name (robosuite's "object-state" group),
        float32[k] each, in the order the "object" observation concatenates them."""

    def _object(self, data: mjx.Data) -> jax.Array:
        parts = [jnp.reshape(v, (-1,)) for v in self.object_state(data).values()]
        return jnp.concatenate(parts).astype(jnp.float32)

    def _proprio(self, data: mjx.Data) -> jax.Array:
        q = jnp.array(self.arm.qpos)
        v = jnp.array(self.arm.dof)
        return jnp.concatenate([data.qpos[q], data.qvel[v]]).astype(jnp.float32)

    # ------------------------------------------------------------------ helpers
    def _subtree(self, root: int) -> tuple[int, ...]:
        m = self.mj_model
        out = [root]
        for b in range(root + 1, m.nbody):
            if m.body_parentid[b] in out:
                out.append(b)
        return tuple(out)

    action_size: int = 6  # pose delta; TactileLift adds the gripper

    @property
    def observation_spec(self) -> dict[str, jax.ShapeDtypeStruct]:
        out = jax.eval_shape(lambda k: self.reset(k).obs, jax.random.key(0))
        return dict(out)

    def geom_contact(self, data: mjx.Data, geoms_a, geoms_b, depth: float = 0.0) -> jax.Array:
        """bool[]: some contact between a geom of `geoms_a` and one of `geoms_b` penetrates > depth."""
        c = data._impl.contact
        if c.dist.shape[0] == 0:
            return jnp.zeros((), bool)
        a = jnp.isin(c.geom1, jnp.array(geoms_a)) & jnp.isin(c.geom2, jnp.array(geoms_b))
        b = jnp.isin(c.geom2, jnp.array(geoms_a)) & jnp.isin(c.geom1, jnp.array(geoms_b))
        return jnp.any((a | b) & (c.dist < -depth))

    def pad_contact(self, data: mjx.Data) -> jax.Array:
        """bool[]: a tactile pad presses into something that is not the robot."""
        c = data._impl.contact
        if c.dist.shape[0] == 0:
            return jnp.zeros((), bool)
        pads = jnp.array(self.pad_geoms)
        robot = jnp.array(self.robot_geoms)
        g1_pad, g2_pad = jnp.isin(c.geom1, pads), jnp.isin(c.geom2, pads)
        other = jnp.where(g1_pad, c.geom2, c.geom1)
        hit = (g1_pad | g2_pad) & ~jnp.isin(other, robot) & (c.dist < -PAD_CONTACT_DEPTH)
        return jnp.any(hit)

    # ------------------------------------------------------------------ API
    def model_with(self, sys: dict[str, jax.Array]) -> mjx.Model:
        """The MJX model with this episode's randomised fields written in."""
        return self.mjx_model.replace(**sys) if sys else self.mjx_model

    def _reset_physics(self, key: jax.Array):
        """(data, sys, q_home, visual) of a fresh episode: placement, DR, physics forward."""
        k_q, k_task, k_dr, k_vis = jax.random.split(key, 4)
        sys = dr_lib.dr_dynamics(k_dr, self.mj_model, self.object_bodies) if "dynamics" in self.dr else {}
        visual = self.visual_params(k_vis)
        data = mjx.make_data(self.mjx_model)
        q0 = jnp.asarray(panda.INIT_QPOS, jnp.float32) + 0.02 * jax.random.normal(k_q, (7,))
        data = data.replace(qpos=data.qpos.at[jnp.array(self.arm.qpos)].set(q0))
        data, sys = self._reset_task(k_task, data, sys)
        m = self.model_with(sys)
        return reset_forward(m, data), sys, q0, visual

    def visual_params(self, key: jax.Array):
        """This episode's looks: DR Visual draws them from `key`; without it, the model's own.
        Only envs that render a camera carry them ({} otherwise)."""
        if "camera" not in self.sensors and "visual" not in self.dr:
            return {}
        if "visual" not in self.dr:
            return self.visual_defaults
        return render.randomize_visual(key, self.visual_defaults, self.visual_dr_config())

    def visual_dr_config(self) -> render.VisualDRConfig:
        """What DR Visual draws for this task: robosuite's magnitudes, the task's colour groups."""
        return render.VisualDRConfig(color_groups=self.colour_groups())

    def colour_groups(self) -> tuple[int, ...] | None:
        """Geoms that DR Visual recolours together (one group id per geom); None: each alone."""
        return None

    def reset(self, key: jax.Array) -> State:
        """A fresh episode from `key` (a jax PRNG key). Pure; vmap over keys for a batch.

        The state's own key (`info["key"]`) is the one the next episode resets from
        (`vtjax.envs.wrappers.Episodes`)."""
        return self.observe(self.reset_unobserved(key))

    def reset_unobserved(self, key: jax.Array) -> State:
        """`reset` up to the observations: obs is {} and info["contact"] the physics' pad
        contact until `observe` renders them."""
        key, sub = jax.random.split(key)
        data, sys, q_home, visual = self._reset_physics(sub)
        info = {"step": jnp.zeros((), jnp.int32), "key": key, "sys": sys, "q_home": q_home, "visual": visual,
                "contact": self.pad_contact(data)}
        metrics = {"success": jnp.zeros((), jnp.float32), **_term_metrics(self.reward_terms(data))}
        return State(data=data, obs={}, reward=jnp.zeros((), jnp.float32), done=jnp.zeros((), bool),
                     metrics=metrics, info=info)

    def physics_step(self, sys: dict[str, jax.Array], data: mjx.Data, action: jax.Array,
                     q_home: jax.Array) -> tuple[mjx.Data, jax.Array]:
        """One 20 Hz control step: the OSC goal from `action`, then the substeps.

        Returns the new data and ctrl[n_substeps, nu], the controls applied at each substep
        (what C MuJoCo needs to replay the same trajectory).
        """
        m = self.model_with(sys)
        goal = osc.set_goal(data, self.arm, action[:6])
        grip = self._gripper_ctrl(action)

        def substep(d, _):
            d = self._pre_substep(m, d)
            tau = osc.torques(m, d, self.arm, goal, q_home)
            ctrl = jnp.concatenate([tau, grip]).astype(d.ctrl.dtype)
            d = mjx.step(m, d.replace(ctrl=ctrl))
            return d, ctrl

        data, ctrls = jax.lax.scan(substep, data, None, length=self.n_substeps)
        return data, ctrls

    def step(self, state: State, action: jax.Array) -> State:
        """One control step (action float32[action_size] in [-1, 1]), without an auto-reset:
        `done` is set at the horizon or on a non-finite physics state (reward 0 there).

        metrics: success (this step) and reward/<term> for each of the task's reward terms
        (this step's value, before the success override; `reward_terms`). Keys a wrapper put
        in `metrics` or `info` are carried through.
        """
        return self.observe(self.step_unobserved(state, action))

    def step_unobserved(self, state: State, action: jax.Array) -> State:
        """`step` up to the observations (see `reset_unobserved`)."""
        action = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        info = state.info
        data, _ = self.physics_step(info["sys"], state.data, action, info["q_home"])
        terms = self.reward_terms(data)
        reward, success = self.reward(data, terms)
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        reward = jnp.where(finite, reward, 0.0).astype(jnp.float32)
        step = info["step"] + 1
        done = (step >= self.horizon) | ~finite
        metrics = dict(state.metrics, success=success.astype(jnp.float32))
        metrics.update(_term_metrics({k: jnp.where(finite, v, 0.0) for k, v in terms.items()}))
        return State(data=data, obs={}, reward=reward, done=done, metrics=metrics,
                     info=dict(info, step=step, contact=self.pad_contact(data)))

    def observe(self, state: State) -> State:
        """The state with its observations (`obs`) and tactile contact flag (`info["contact"]`)
        rendered from its physics, its episode's model fields and looks."""
        obs, contact = self._observe(state.data, state.info["sys"], state.info["visual"])
        return state.replace(obs=obs, info=dict(state.info, contact=contact))

    def _with_sizes(self, scene, sys: dict[str, jax.Array]):
        """The render scene with this episode's geom sizes (TactileLift's cube)."""
        if "geom_size" not in sys:
            return scene
        return scene.replace(geom_size=sys["geom_size"], geom_rbound=sys.get("geom_rbound", scene.geom_rbound))

    def imprints(self, data: mjx.Data, sys: dict[str, jax.Array] | None = None) -> jax.Array:
        """imprint_m[n_pads, res, res] in [0, h] (m) of every tactile pad."""
        sys = sys or {}
        return jnp.stack([
            render.imprint(s.replace(scene=self._with_sizes(s.scene, sys)), data.geom_xpos, data.geom_xmat)
            for s in self.tactile_sensors])

    def render(self, state: State, camera: str | int = "agentview", height: int | None = None,
               width: int | None = None) -> dict[str, jax.Array]:
        """{"rgb": uint8[h, w, 3], "depth": float32[h, w] z-depth (m)} of any named camera.

        Uses the episode's DR Visual looks when the env has them. Defaults to image_size.
        """
        cam = camera if isinstance(camera, int) else _id(self.mj_model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        visual = state.info.get("visual") or self.visual_defaults
        img = render.render(self._with_sizes(self.render_scene, state.info["sys"]), self.lights, visual, state.data,
                            cam, height or self.image_size, width or self.image_size)
        return {"rgb": img.rgb, "depth": img.depth_m}

    def _observe(self, data: mjx.Data, sys: dict[str, jax.Array], visual) -> tuple[dict[str, jax.Array], jax.Array]:
        """(observations of the selected sensors, tactile contact flag bool[]).

        With the tactile sensor the flag is the renderer's contact signal (some imprint pixel
        deeper than render.DEFAULT_CONTACT_THRESHOLD_M); without it, the physics' own: a pad
        contact deeper than PAD_CONTACT_DEPTH.
        """
        obs = {}
        contact = self.pad_contact(data)
        if "camera" in self.sensors:
            img = render.render(self._with_sizes(self.render_scene, sys), self.lights, visual, data, self.camera_id,
                                self.image_size, self.image_size)
            obs["camera"] = img.rgb
        if "tactile" in self.sensors:
            imp = self.imprints(data, sys)
            obs["tactile"] = jnp.moveaxis(render.to_uint8(imp, panda.MEMBRANE_H), 0, -1)
            contact = jnp.any(render.contact_signal(imp))
        if "proprio" in self.sensors:
            obs["proprio"] = self._proprio(data)
        if "object" in self.sensors:
            obs["object"] = self._object(data)
        return obs, contact
