"""robosuite control steps/s: the original stack's baseline for `experiments/tools/benchmark.py --robosuite`.

Runs inside robosuite's own virtual environment (robosuite 1.5.2 with mujoco 3.3.7, which
`benchmark.py` creates), never in vtjax's, and prints one JSON object on its last stdout line:

    MUJOCO_GL=egl ~/.cache/vtjax/robosuite-venv/bin/python experiments/tools/robosuite_bench.py \\
        --env Lift --camera default --size 84 --seconds 5

`--camera`: ``default`` renders one `--size` x `--size` RGB "agentview" camera per control
step with robosuite's renderer settings (shadows, reflections, 4x multisample anti-aliasing
from the model's ``offsamples``); ``tuned`` renders the same camera with shadows, reflections
and anti-aliasing off (re-applied after every reset, since robosuite's hard reset rebuilds
the simulation and its render context); ``none`` has no camera and no offscreen renderer.
Everything else is robosuite's default: Panda, its default composite controller (OSC_POSE
arm), 20 Hz control, hard resets; the horizon is vtjax's 500 and actions are uniform random.
Resets are timed with the steps, as vtjax's auto-reset is.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

from hostmem import host_peak_mb  # standard library only, as this venv has no vtjax


def tune_renderer(env) -> None:
    """Shadows, reflections and multisample anti-aliasing off in the env's offscreen context."""
    import mujoco

    ctx = env.sim._render_context_offscreen
    if ctx is None:
        return
    ctx.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    ctx.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    model = env.sim.model._model
    if model.vis.quality.offsamples != 0:
        model.vis.quality.offsamples = 0
        ctx.gl_ctx.make_current()
        ctx.con.free()
        ctx._set_mujoco_context_and_buffers()  # the offscreen buffers are sized at context creation


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="Lift", help="robosuite environment (Lift, Door, ...)")
    p.add_argument("--camera", choices=("default", "tuned", "none"), default="default")
    p.add_argument("--size", type=int, default=84, help="camera height and width (default 84)")
    p.add_argument("--seconds", type=float, default=5.0, help="minimum timed seconds (default 5)")
    p.add_argument("--horizon", type=int, default=500)
    p.add_argument("--warmup", type=int, default=5, help="untimed control steps first (default 5)")
    args = p.parse_args(argv)

    import mujoco
    import robosuite

    camera = args.camera != "none"
    t0 = time.perf_counter()
    env = robosuite.make(
        args.env,
        robots="Panda",
        has_renderer=False,
        has_offscreen_renderer=camera,
        use_camera_obs=camera,
        camera_names="agentview",
        camera_heights=args.size,
        camera_widths=args.size,
        horizon=args.horizon,
        reward_shaping=True,
    )
    env.reset()
    if args.camera == "tuned":
        tune_renderer(env)
    make_s = time.perf_counter() - t0
    low, high = env.action_spec
    rng = np.random.default_rng(0)

    def step():
        obs, _, done, _ = env.step(rng.uniform(low, high))
        if done:
            env.reset()
            if args.camera == "tuned":
                tune_renderer(env)
        return obs

    for _ in range(args.warmup):
        obs = step()
    if camera:
        image = obs["agentview_image"]
        assert image.shape == (args.size, args.size, 3), image.shape
    n, t0 = 0, time.perf_counter()
    while True:
        step()
        n += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= args.seconds:
            break
    print(json.dumps({
        "env": args.env, "camera": args.camera, "size": args.size, "steps": n, "seconds": elapsed,
        "steps_per_s": n / elapsed, "make_s": make_s, "host_mb": host_peak_mb(),
        "gl": os.environ.get("MUJOCO_GL", "") if camera else "", "robosuite": robosuite.__version__,
        "mujoco": mujoco.__version__, "python": platform.python_version(),
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
