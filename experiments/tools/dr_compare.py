"""DR Visual side by side: what robosuite's DomainRandomizationWrapper and vtjax's dr="visual"
do to the same kind of frame (Lift / TactileLift, 84 px "agentview", a fresh episode's state).

    python experiments/tools/dr_compare.py                  # 64 episodes each, about 10 minutes on 2 cores
    python experiments/tools/dr_compare.py --episodes 256 --out experiments/results/dr_visual

Each stack renders every episode's state twice, as the env made it and randomised, so each
frame is measured against itself without randomisation (vtjax.render.frame_change): mean
absolute pixel change, near-black frames, the change of mean brightness and of the colour
histogram, and the pixel shift of the task object's centre (Lift, TactileLift: the cube)
between the nominal and the perturbed camera. Each part (lighting, colour, camera) is also drawn alone.

robosuite runs in its own venv (created on first use as `experiments/tools/benchmark.py --robosuite`
does) through `experiments/tools/robosuite_dr_frames.py`, twice: as robosuite 1.5.2 renders it (its
texture draws never reach the offscreen context) and with the textures uploaded (what the
wrapper intends). vtjax's frames come from TactileLift's env with its own DR Visual config and
with each part alone; --vtjax-config adds rows for other magnitudes (FIELD=VALUE of
vtjax.render.VisualDRConfig), e.g. to try a correction before making it the default.

Writes OUT/results.json (every summary, the settings), OUT/frames.png (sample frames) and
OUT/table.md (the side-by-side tables); prints the tables. Exit status: 0 done, 2 bad input
(nothing written), 1 a stack failed.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys
import tempfile

import vtjax  # sets CPU XLA flags before jax starts
import jax
import numpy as np

from vtjax import render
from vtjax.cli import Parser, UsageError, count, script_main
from vtjax.config import MIN_IMAGE_SIZE, coerce, field_types
from vtjax.render import frame_change
from vtjax.runs.files import enable_compilation_cache, write_atomic, write_json

from bench import robosuite as robosuite_venv  # the robosuite venv lives there

PROG = "dr_compare.py"
ROOT = pathlib.Path(__file__).resolve().parents[2]
DEFAULT_OUT = ROOT / "experiments" / "results" / "dr_visual"
PARTS = ("lighting", "color", "camera")
ROBOSUITE_STACKS = {"robosuite": ["--upload-textures"], "robosuite_as_is": []}
MEASURES = {  # name: (label, scale for the table)
    "mean_abs_change": ("mean abs. pixel change (0-255)", 1.0),
    "near_black": ("near-black frames (%)", 100.0),
    "brightness_change": ("mean brightness change (0-255)", 1.0),
    "relative_brightness_change": ("mean brightness change (% of the reference's)", 100.0),
    "histogram_change": ("colour histogram change (TV distance, %)", 100.0),
    "histogram_shift": ("colour histogram shift (EMD, levels)", 1.0),
    "pixel_shift": ("object pixel shift (px)", 1.0),
    "point_out_of_view": ("object out of view (%)", 100.0),
}


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=count(1), default=64, help="episodes (frames) per stack (default: 64)")
    p.add_argument("--size", type=count(MIN_IMAGE_SIZE), default=84, help="camera height and width in pixels (default: 84)")
    p.add_argument("--seed", type=count(0), default=0, help="seed of both stacks' draws (default: 0)")
    p.add_argument("--task", choices=vtjax.TASKS, default="tactile_lift", metavar="TASK",
                   help=f"vtjax task, one of {', '.join(vtjax.TASKS)}; robosuite's side is always Lift "
                        "(default: tactile_lift)")
    p.add_argument("--out", type=pathlib.Path, default=DEFAULT_OUT,
                   help="folder for results.json, frames.png, table.md (default: experiments/results/dr_visual)")
    p.add_argument("--no-robosuite", action="store_true",
                   help="vtjax only, no robosuite venv needed (default: both stacks)")
    p.add_argument("--vtjax-config", action="append", default=[], metavar="NAME:FIELD=VALUE,...",
                   help="an extra vtjax row: VisualDRConfig fields over the task's own, e.g. "
                        "'no_off:randomize_light_active=False' (repeatable) (default: none)")
    p.add_argument("--sample-rows", type=count(1), default=6, help="episodes shown in frames.png (default: 6)")
    return p


def parse_configs(items: list[str]) -> dict[str, dict]:
    """{row name: {VisualDRConfig field: value}} of the --vtjax-config items."""
    types_ = {k: v for k, v in field_types(render.VisualDRConfig).items() if k != "color_groups"}
    out = {}
    for item in items:
        name, sep, body = item.partition(":")
        if not sep or not name or not body:
            raise UsageError(f"--vtjax-config {item!r}: expected NAME:FIELD=VALUE[,FIELD=VALUE]")
        if name in ("full", "reference", *PARTS) or name in out:
            raise UsageError(f"--vtjax-config {item!r}: row name {name!r} is taken")
        changes = {}
        for pair in body.split(","):
            key, eq, value = (x.strip() for x in pair.partition("="))
            if not eq or key not in types_:
                raise UsageError(f"--vtjax-config {item!r}: {pair!r} is not FIELD=VALUE with FIELD one of "
                                 f"{', '.join(types_)}")
            try:
                changes[key] = coerce(value, types_[key], key)
            except ValueError as e:
                raise UsageError(f"--vtjax-config {item!r}: {e}") from None
        out[name] = changes
    return out


def part_configs(base: render.VisualDRConfig) -> dict[str, render.VisualDRConfig]:
    """`base` with everything but one part switched off, for each part."""
    off = dict(randomize_lights=False, randomize_camera=False, randomize_colors=False)
    key = {"lighting": "randomize_lights", "color": "randomize_colors", "camera": "randomize_camera"}
    return {part: dataclasses.replace(base, **{**off, key[part]: getattr(base, key[part])}) for part in PARTS}


def vtjax_frames(task_name: str, episodes: int, size: int, seed: int,
                 configs: dict[str, render.VisualDRConfig | None], batch: int = 16) -> dict[str, np.ndarray]:
    """Fresh-episode frames under each config (None: no randomisation), the camera pose of
    each and the task object's root body position (TactileLift: the cube's centre), in
    robosuite_dr_frames.py's .npz layout."""
    env = vtjax.make(task_name, sensors=("camera",), image_size=size)
    task = env.unwrapped
    keys = jax.random.split(jax.random.key(seed), episodes)
    reset = jax.jit(jax.vmap(task.reset_unobserved))
    draw = jax.jit(jax.vmap(render.randomize_visual, in_axes=(0, None, None)), static_argnums=2)

    def shoot_one(state, params):
        rgb = task.render(state.replace(info=dict(state.info, visual=params)))["rgb"]
        pos, mat = render.camera_pose(params, state.data.cam_xpos, state.data.cam_xmat, task.camera_id)
        return rgb, pos, mat, params.cam_fovy[task.camera_id]

    shoot = jax.jit(jax.vmap(shoot_one))
    out = {name: [] for name in configs}
    points = []
    for start in range(0, episodes, batch):
        k = keys[start:start + batch]
        k_reset, k_vis = jax.vmap(jax.random.split)(k).swapaxes(0, 1)
        state = reset(k_reset)
        points.append(np.asarray(state.data.xpos[:, task.object_bodies[0]]))
        for name, config in configs.items():
            params = draw(k_vis, task.visual_defaults, config) if config is not None else jax.tree.map(
                lambda x: np.broadcast_to(x, (len(k), *x.shape)), task.visual_defaults)
            out[name].append(jax.device_get(shoot(state, params)))
    result = {"point": np.concatenate(points)}
    for name, chunks in out.items():
        rgb, pos, mat, fovy = (np.concatenate(x) for x in zip(*chunks))
        result.update({f"frames_{name}": rgb, f"cam_pos_{name}": pos, f"cam_mat_{name}": mat, f"cam_fovy_{name}": fovy})
    return result


def robosuite_frames(py: pathlib.Path, episodes: int, size: int, seed: int, extra: list[str]) -> dict[str, np.ndarray]:
    """robosuite_dr_frames.py's .npz, run in robosuite's venv (EGL, else OSMesa)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "frames.npz"
        cmd = [str(py), str(ROOT / "experiments" / "tools" / "robosuite_dr_frames.py"), "--episodes", str(episodes),
               "--size", str(size), "--seed", str(seed), "--out", str(path), *extra]
        _, gl = robosuite_venv.run_in_venv(cmd, "robosuite_dr_frames.py")
        with np.load(path) as data:
            out = {k: data[k] for k in data.files}
    out["gl"] = np.asarray(gl)
    return out


def measure(frames: dict[str, np.ndarray], name: str) -> dict[str, np.ndarray]:
    """Per-frame measures of row `name` against the reference row."""
    pose = lambda n: (frames[f"cam_pos_{n}"], frames[f"cam_mat_{n}"], frames[f"cam_fovy_{n}"])  # noqa: E731
    return frame_change.frame_changes(frames["frames_reference"], frames[f"frames_{name}"], frames["point"],
                                      pose("reference"), pose(name))


def summaries(stacks: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, dict[str, dict[str, float]]]]:
    """{stack: {row: {measure: summary}}} for every randomised row of every stack."""
    out = {}
    for stack, frames in stacks.items():
        rows = [k[len("frames_"):] for k in frames if k.startswith("frames_") and k != "frames_reference"]
        out[stack] = {row: {m: frame_change.summarize(v) for m, v in measure(frames, row).items()} for row in rows}
        ref = frames["frames_reference"]
        out[stack]["reference"] = {"brightness": frame_change.summarize(frame_change.brightness(ref)),
                                   "near_black": frame_change.summarize(frame_change.near_black(ref)),
                                   "shift_sensitivity": frame_change.summarize(frame_change.shift_sensitivity(ref))}
    return out


def _cell(s: dict[str, float], scale: float) -> str:
    return f"{s['mean'] * scale:.1f} [{s['p10'] * scale:.1f}, {s['p90'] * scale:.1f}]"


def tables(summary: dict) -> str:
    """Markdown: the full randomisation of every stack side by side, then each part alone."""
    lines = []
    for title, row_of in (("DR Visual, all parts", lambda stack, rows: [r for r in rows if r not in (*PARTS, "reference")]),
                          *[(f"{part} alone", lambda stack, rows, part=part: [part]) for part in PARTS]):
        cols = [(stack, row) for stack, rows in summary.items() for row in row_of(stack, rows) if row in rows]
        header = [f"{stack}" + ("" if row == "full" or row in PARTS else f" ({row})") for stack, row in cols]
        lines += [f"### {title}", "", "| measure: mean [p10, p90] | " + " | ".join(header) + " |",
                  "|---|" + "---|" * len(cols)]
        for m, (label, scale) in MEASURES.items():
            if m in ("near_black", "point_out_of_view"):
                cells = [f"{summary[s][r][m]['mean'] * scale:.1f}" for s, r in cols]
            else:
                cells = [_cell(summary[s][r][m], scale) for s, r in cols]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        lines.append("")
    stacks = list(summary)
    lines += ["### reference frames (no randomisation)", "", "| measure: mean [p10, p90] | " + " | ".join(stacks) + " |",
              "|---|" + "---|" * len(stacks),
              "| brightness (0-255) | " + " | ".join(_cell(summary[s]["reference"]["brightness"], 1.0) for s in stacks) + " |",
              "| near-black frames (%) | " + " | ".join(f"{100 * summary[s]['reference']['near_black']['mean']:.1f}"
                                                     for s in stacks) + " |",
              "| change under a 1 px move (0-255) | " + " | ".join(
                  _cell(summary[s]["reference"]["shift_sensitivity"], 1.0) for s in stacks) + " |", ""]
    return "\n".join(lines)


def sample_grid(stacks: dict[str, dict[str, np.ndarray]], rows: int, path: pathlib.Path, zoom: int = 2) -> None:
    """frames.png: per episode, each stack's reference, full randomisation and each part alone."""
    from PIL import Image

    blocks = []
    for stack in stacks.values():
        names = ["reference", "full", *PARTS]
        n = min(rows, len(stack["frames_reference"]))
        col = np.concatenate([np.concatenate([stack[f"frames_{k}"][i] for k in names], axis=1) for i in range(n)], 0)
        blocks.append(col)
    height = max(b.shape[0] for b in blocks)
    gap = np.full((height, 6, 3), 255, np.uint8)
    padded = [np.pad(b, ((0, height - b.shape[0]), (0, 0), (0, 0)), constant_values=255) for b in blocks]
    grid = np.concatenate([x for b in padded for x in (b, gap)][:-1], axis=1)
    Image.fromarray(grid).resize((grid.shape[1] * zoom, grid.shape[0] * zoom), Image.NEAREST).save(path)


def run(argv=None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    extra = parse_configs(args.vtjax_config)
    task_config = vtjax.make(args.task, sensors=("camera",), image_size=args.size).unwrapped.visual_dr_config()
    enable_compilation_cache()
    stacks = {}
    try:
        if not args.no_robosuite:
            py = robosuite_venv.ensure_robosuite_venv(log=lambda m: print(m, file=sys.stderr))
            for stack, flags in ROBOSUITE_STACKS.items():
                print(f"{stack}: {args.episodes} episodes ...", file=sys.stderr, flush=True)
                stacks[stack] = robosuite_frames(py, args.episodes, args.size, args.seed, flags)
        print(f"vtjax: {args.episodes} episodes ...", file=sys.stderr, flush=True)
        configs = {"reference": None, "full": task_config, **part_configs(task_config),
                   **{name: dataclasses.replace(task_config, **changes) for name, changes in extra.items()}}
        stacks["vtjax"] = vtjax_frames(args.task, args.episodes, args.size, args.seed, configs)
    except RuntimeError as e:
        print(f"{PROG}: {e}", file=sys.stderr)
        return 1
    summary = summaries(stacks)
    text = tables(summary)
    args.out.mkdir(parents=True, exist_ok=True)
    sample_grid({k: v for k, v in stacks.items() if k != "robosuite_as_is"}, args.sample_rows, args.out / "frames.png")
    settings = {"episodes": args.episodes, "size": args.size, "seed": args.seed, "vtjax_task": args.task,
                "vtjax_configs": {k: dataclasses.asdict(v) for k, v in configs.items() if v is not None},
                "near_black_level": frame_change.NEAR_BLACK_LEVEL, "histogram_bins": frame_change.HISTOGRAM_BINS}
    for stack in ROBOSUITE_STACKS:
        if stack in stacks:
            versions = stacks[stack]["versions"]
            settings[stack] = {"robosuite": str(versions[0]), "mujoco": str(versions[1]),
                               "upload_textures": bool(stacks[stack]["upload_textures"]), "gl": str(stacks[stack]["gl"])}
    write_json(args.out / "results.json", {"settings": settings, "summary": summary})
    write_atomic(args.out / "table.md", text)
    print(text)
    return 0


def main(argv=None) -> int:
    return script_main(PROG, run, argv)


if __name__ == "__main__":
    sys.exit(main())
