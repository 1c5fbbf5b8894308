"""robosuite Lift frames with and without its DomainRandomizationWrapper's visual randomisation.

Runs inside robosuite's own virtual environment (robosuite 1.5.2 with mujoco 3.3.7, which
`experiments/tools/benchmark.py` creates), never in vtjax's; `experiments/tools/dr_compare.py` calls it and
reads the .npz it writes:

    MUJOCO_GL=osmesa ~/.cache/vtjax/robosuite-venv/bin/python experiments/tools/robosuite_dr_frames.py \\
        --episodes 64 --out /tmp/robosuite_dr.npz

Per episode it does what the wrapper does on `reset` (restore the saved domain, reset the env,
save its domain, randomise), with the wrapper's default arguments read from robosuite's own
source, and renders the same physics state, 84 px "agentview", before and after:

- ``reference``: the state as the env made it, no randomisation;
- ``full``: colour, camera and lighting modders together, in the wrapper's order;
- ``lighting``, ``color``, ``camera``: each modder alone, with the same draws as in ``full``.

Each modder draws from its own stream per episode (the wrapper shares one stream among them;
the draws have the same distribution), so a part alone is exactly that part of ``full``.
The dynamics modder (on in the wrapper's defaults) is left off: it is DR Dynamics, not what
the paper calls DR Visual. What the wrapper cannot do on robosuite 1.5.2 with mujoco 3.3.7 is
patched around, without changing what is drawn: the wrapper asserts mujoco 3.1.1 before it
builds its TextureModder (so the modders are built here, with the same arguments), and the
modder reads ``model.tex_rgb`` and a single ``mat_texid`` per material, which mujoco >= 3.2
stores as ``tex_data`` and one texture per role. robosuite 1.5.2 uploads a changed texture only
when no offscreen context exists, which with a camera observation is never, so its texture
draws never reach the image; ``--upload-textures`` uploads them (what the wrapper means to do).

The camera pose of each frame (``data.cam_xpos``, ``data.cam_xmat``, ``model.cam_fovy``) and
the cube's world position are saved, so the caller can project the cube with either pose.
"""

from __future__ import annotations

import argparse
import ast
import pathlib
import sys

import numpy as np

PARTS = ("lighting", "color", "camera")
WRAPPER_ORDER = ("color", "camera", "lighting")  # the order the wrapper builds and runs its modders


def wrapper_defaults() -> dict[str, dict]:
    """The wrapper's DEFAULT_*_ARGS, read from robosuite's source (importing robosuite.wrappers
    needs h5py, which this venv does not have)."""
    import robosuite

    src = pathlib.Path(robosuite.__file__).parent / "wrappers" / "domain_randomization_wrapper.py"
    out = {}
    for node in ast.parse(src.read_text()).body:
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name):
            name = node.targets[0].id
            if name.startswith("DEFAULT_") and name.endswith("_ARGS"):
                out[name] = ast.literal_eval(node.value)
    return out


def texture_modder_class():
    """robosuite's TextureModder with mujoco >= 3.2's texture layout: pixels in
    ``model.tex_data`` with ``tex_nchannel`` channels, ``mat_texid[mat, role]`` per texture role.
    What it draws and how it blends is robosuite's."""
    import mujoco
    from robosuite.utils import mjmod

    rgb_role = int(mujoco.mjtTextureRole.mjTEXROLE_RGB)

    class Texture(mjmod.Texture):
        __slots__ = ("nchannel",)

        def __init__(self, model, tex_id):
            self.id = tex_id
            self.type = mjmod.MJT_TEXTURE_ENUM[model.tex_type[tex_id]]
            self.height = model.tex_height[tex_id]
            self.width = model.tex_width[tex_id]
            self.tex_adr = model.tex_adr[tex_id]
            self.tex_rgb = model.tex_data
            self.nchannel = model.tex_nchannel[tex_id]

        @property
        def bitmap(self):
            size = self.height * self.width * self.nchannel
            data = self.tex_rgb[self.tex_adr:self.tex_adr + size]
            return data.reshape((self.height, self.width, self.nchannel))[..., :3]

    mjmod.Texture = Texture

    class TextureModder(mjmod.TextureModder):
        def _texid(self, name):
            mat_id = self.model.geom_matid[self.model.geom_name2id(name)]
            return -1 if mat_id < 0 else int(self.model.mat_texid[mat_id][rgb_role])

        def _check_geom_for_texture(self, name):
            return self._texid(name) >= 0

        def _name_to_tex_id(self, name):
            if name == "skybox":
                return super()._name_to_tex_id(name)
            assert self._check_geom_for_texture(name)
            return self._texid(name)

    return TextureModder


def make_modders(sim, random_state, upload_textures: bool) -> dict:
    from robosuite.utils.mjmod import CameraModder, LightingModder

    defaults = wrapper_defaults()
    modders = {
        "color": texture_modder_class()(sim=sim, random_state=random_state, **defaults["DEFAULT_COLOR_ARGS"]),
        "camera": CameraModder(sim=sim, random_state=random_state, **defaults["DEFAULT_CAMERA_ARGS"]),
        "lighting": LightingModder(sim=sim, random_state=random_state, **defaults["DEFAULT_LIGHTING_ARGS"]),
    }
    if upload_textures:
        tex = modders["color"]

        def upload(name, device_id=0):
            ctx = tex.sim._render_context_offscreen
            if ctx is not None:
                ctx.upload_texture(tex.get_texture(name).id)

        tex.upload_texture = upload
    return modders


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=64, help="episodes (resets), one frame set each (default 64)")
    p.add_argument("--size", type=int, default=84, help="camera height and width (default 84)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--upload-textures", action="store_true",
                   help="upload randomised textures to the offscreen context (robosuite 1.5.2 does not)")
    p.add_argument("--out", required=True, help="where to write the .npz")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.size < 8:
        print("--episodes must be >= 1 and --size >= 8", file=sys.stderr)
        return 2

    import mujoco
    import robosuite

    np.random.seed(args.seed)  # robosuite's placement sampler draws from the global state
    env = robosuite.make("Lift", robots="Panda", has_renderer=False, has_offscreen_renderer=True,
                         use_camera_obs=True, camera_names="agentview", camera_heights=args.size,
                         camera_widths=args.size, reward_shaping=True, hard_reset=False)
    env.reset()
    # The modders need a state to be built; randomize() gives each draw its own (seed, episode, part) state.
    modders = make_modders(env.sim, np.random.RandomState(args.seed), args.upload_textures)
    names = ("reference", "full", *PARTS)
    frames = {n: [] for n in names}
    cams = {n: {"pos": [], "mat": [], "fovy": []} for n in names}
    cube = []

    def render(name):
        env.sim.forward()  # camera and light poses follow the model only after kinematics
        frames[name].append(env.sim.render(camera_name="agentview", width=args.size, height=args.size)[::-1])
        cid = env.sim.model.camera_name2id("agentview")
        cams[name]["pos"].append(np.array(env.sim.data.cam_xpos[cid]))
        cams[name]["mat"].append(np.array(env.sim.data.cam_xmat[cid]).reshape(3, 3))
        cams[name]["fovy"].append(float(env.sim.model.cam_fovy[cid]))

    def restore():
        for m in modders.values():
            m.restore_defaults()

    def randomize(name, episode):
        m = modders[name]
        m.random_state = np.random.RandomState([args.seed, episode, WRAPPER_ORDER.index(name)])
        m.randomize()

    for episode in range(args.episodes):
        restore()
        env.reset()
        for m in modders.values():
            m.update_sim(env.sim)
            m.save_defaults()
        render("reference")
        cube.append(np.array(env.sim.data.body_xpos[env.cube_body_id]))
        for name in WRAPPER_ORDER:
            randomize(name, episode)
        render("full")
        for name in PARTS:
            restore()
            randomize(name, episode)
            render(name)
        restore()

    out = {f"frames_{n}": np.stack(frames[n]).astype(np.uint8) for n in names}
    for n in names:
        out[f"cam_pos_{n}"] = np.stack(cams[n]["pos"])
        out[f"cam_mat_{n}"] = np.stack(cams[n]["mat"])
        out[f"cam_fovy_{n}"] = np.asarray(cams[n]["fovy"])
    out["point"] = np.stack(cube)
    out["versions"] = np.asarray([robosuite.__version__, mujoco.__version__])
    out["upload_textures"] = np.asarray(args.upload_textures)
    np.savez_compressed(args.out, **out)
    print(f"wrote {args.out}: {args.episodes} episodes, robosuite {robosuite.__version__}, mujoco {mujoco.__version__}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
