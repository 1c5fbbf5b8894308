"""Quickstart: vtjax's public API end to end, in a few minutes on a laptop CPU.

    python experiments/quickstart.py                 # PNGs and a run folder in a temporary folder
    python experiments/quickstart.py --out /tmp/qs --steps 3000

1. Make TactileReach with camera, tactile and proprio observations, reset and step it.
2. Render a camera frame and, after the scripted policy has pressed the palm onto the target
   feature, the tactile imprint; save both as PNGs, and the two side by side.
3. Train MP-DrQv2 with the tactile gate for a few thousand agent steps on a tiny config
   (24 px images, 25-step episodes, 2 envs, small networks) with `vtjax.runs.loop.run`, the run
   loop of run.py, into a run folder (<out>/run).
4. Load its checkpoint, evaluate it with the deterministic policy and print the results.

The returns of such a short run mean nothing: this shows the calls, not the learning. Most of
the time is compilation (cached in ~/.cache/vtjax/jax for the next run).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile
import time

import vtjax  # before jax: it sets the CPU XLA flags
import vtjax.envs.panda
import jax
import numpy as np
from PIL import Image

from vtjax.config import TrainConfig, make_config
from vtjax.envs.scripted import scripted_policy
from vtjax.runs import loop
from vtjax.runs.errors import RunError
from vtjax.runs.files import enable_compilation_cache
from vtjax.runs.folders import seed_dir
from vtjax.runs.metrics import Metrics
from vtjax.runs.policy import load_agent
from vtjax.runs.record import RunFolderExists, RunOptions, check_new_folder
from vtjax.train import chunks_needed


def save_png(path: pathlib.Path, image: np.ndarray, scale: int = 4) -> None:
    image = np.asarray(image)
    image = np.repeat(np.repeat(image, scale, axis=0), scale, axis=1)  # nearest-neighbour upscaling
    Image.fromarray(image).save(path)
    print(f"  saved {path} ({image.shape[1]}x{image.shape[0]})")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=pathlib.Path, help="folder for the PNGs (default: a new temporary folder)")
    p.add_argument("--steps", type=int, default=2000, help="agent steps to train (default: 2000)")
    args = p.parse_args(argv)
    if args.steps <= 0:
        p.error(f"--steps must be a positive integer, got {args.steps}")
    out = args.out or pathlib.Path(tempfile.mkdtemp(prefix="vtjax-quickstart-"))
    try:  # the run loop's own check of its folder, before anything is written
        check_new_folder(out / "run")
    except RunFolderExists as e:
        p.error(f"{e} (from an earlier quickstart): pass another --out")
    except RunError as e:
        p.error(str(e))
    out.mkdir(parents=True, exist_ok=True)
    enable_compilation_cache()
    t0 = time.perf_counter()

    # 1. An environment: pure reset/step functions over an explicit state.
    env = vtjax.make("tactile_reach", sensors=("camera", "tactile", "proprio"), image_size=24, horizon=100)
    state = env.reset(jax.random.key(0))
    print(f"1. env {env.name}: action size {env.action_size}, observations "
          + ", ".join(f"{k} {v.dtype}{list(v.shape)}" for k, v in state.obs.items()))
    # The scripted policy (privileged state) presses the palm onto the target feature; one
    # compiled function does policy + env.step (which auto-resets at the horizon).
    policy = scripted_policy(env)
    step = jax.jit(lambda s: env.step(s, policy(s)))
    state = step(state)
    print(f"   one scripted step: reward {float(state.reward):.3f}, contact {bool(state.info['contact'])}")

    # 2. Rendering: any camera at any size, and the tactile imprint of the palm pad.
    print("2. rendering")
    frame = jax.jit(lambda s: env.render(s, camera="frontview", height=96, width=96)["rgb"])(state)
    save_png(out / "frontview.png", frame, scale=2)
    save_png(out / "agentview_24px.png", state.obs["camera"])
    pressing = 0
    for _ in range(env.horizon - 2):  # at most one episode; press for 5 steps after the first contact
        state = step(state)
        pressing += bool(state.info["contact"])
        if pressing >= 5:
            break
    imprint_mm = np.asarray(env.imprints(state.data, state.info["sys"]))[0] * 1e3  # [24, 24] in mm
    print(f"   after {int(state.info['step'])} scripted steps: contact {bool(state.info['contact'])}, deepest imprint "
          f"{imprint_mm.max():.2f} mm of the {vtjax.envs.panda.MEMBRANE_H * 1e3:.0f} mm membrane")
    save_png(out / "tactile_obs.png", state.obs["tactile"][..., 0])  # the agent's uint8 view: 255 = 4 mm
    # The same imprint colour-mapped from 0 to its deepest pixel, to see its shape.
    from matplotlib import colormaps

    rgb = colormaps["inferno"](imprint_mm / max(imprint_mm.max(), 1e-6))[..., :3]
    save_png(out / "tactile_imprint.png", (rgb * 255).astype(np.uint8))
    save_png(out / "agentview_at_contact.png", state.obs["camera"])
    # The camera at 4x the observation's size beside the imprint, upscaled to match (the README's picture).
    side = 4 * env.image_size
    view = jax.jit(lambda s: env.render(s, camera="agentview", height=side, width=side)["rgb"])(state)
    big_imprint = np.repeat(np.repeat((rgb * 255).astype(np.uint8), 4, axis=0), 4, axis=1)
    gap = np.full((side, side // 16, 3), 255, np.uint8)
    save_png(out / "camera_and_tactile.png", np.concatenate([np.asarray(view), gap, big_imprint], axis=1), scale=2)

    # 3. Training: the library's run loop over a run folder, as run.py uses it: compiled chunks
    # of collection, replay and DrQ-v2 updates, then evaluations, metrics rows and a checkpoint.
    agent = make_config("mp_drqv2_tac_gate", num_train_steps=args.steps, num_seed_frames=500, batch_size=32,
                        hidden_dim=64, replay_capacity=5000)
    cfg = TrainConfig(task="tactile_reach", sensors=("camera", "tactile", "proprio"), agent=agent, num_envs=2,
                      horizon=25, image_size=24, chunk_steps=250, eval_every=1000, eval_episodes=4)
    run_dir = out / "run"
    print(f"3. training {cfg.agent.variant} for {cfg.steps} agent steps in {chunks_needed(cfg)} chunks of "
          f"{cfg.chunk_steps * cfg.num_envs} steps into {run_dir} (the first chunk includes compilation)")
    loop.run(cfg, run_dir, opts=RunOptions(checkpoint_every=cfg.steps, keep=1, command=["quickstart.py"]))
    num = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731  (None: no episode or update yet)
    for row in Metrics(seed_dir(run_dir, cfg.seed)).rows():
        print(f"   step {row['step']}: {row['updates']:.0f} updates, mean training episode return "
              f"{num(row['train_episode_return'], '.2f')}, critic loss {num(row['critic_loss'], '.4f')} "
              f"({row['chunk_s']:.1f} s)")

    # 4. Evaluation: the run's checkpoint, eval_episodes episodes in parallel with the mean action.
    loaded = load_agent(run_dir)
    result = jax.device_get(loaded.trainer.evaluate(loaded.agent, jax.random.key(2)))
    ret = np.asarray(result["return"])
    print(f"4. evaluation at step {loaded.step} over {ret.size} episodes: return {ret.mean():.2f} ± {ret.std():.2f}, "
          f"success rate {np.mean(result['success']):.2f}, tactile contact steps per episode "
          f"{np.mean(result['contacts']):.1f}")
    print(f"done in {time.perf_counter() - t0:.0f} s; images in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
