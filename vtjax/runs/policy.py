"""A trained agent outside its training run: the agent of a run folder's checkpoint (or, without
one, its policy file) with its config and trainer, and the policy file (policy.npz: encoder and
actor only).

    loaded = load_agent("runs/mine", seed=1)                       # config, trainer, agent, step
    result = loaded.trainer.evaluate(loaded.agent, jax.random.key(0))
    save_policy(run_dir / POLICY_FILE, agent, step)
    agent, step = load_policy(run_dir / POLICY_FILE, jax.eval_shape(trainer.init, key).agent)
    teacher, record = load_teacher("experiments/results/door/state")  # its best seed's policy

Failures to find or read either raise `vtjax.runs.checkpoint.CheckpointError`, naming the file.
"""

from __future__ import annotations

import hashlib
import pathlib
import zipfile
import zlib
from typing import Any, NamedTuple

import jax
import numpy as np

from vtjax.agents.drqv2 import policy_only
from vtjax.distill import Teacher
from vtjax.runs.checkpoint import CheckpointError, Checkpoints, leaf_name
from vtjax.runs.folders import CHECKPOINT_DIR, POLICY_FILE, best_final_seed, seed_dir
from vtjax.runs.record import read_record
from vtjax.train import make_train


class LoadedAgent(NamedTuple):
    config: Any  # TrainConfig
    trainer: Any  # vtjax.train.Trainer: .evaluate(agent, key), .env
    agent: Any  # drqv2.AgentState
    step: int


def load_agent(run_dir: str | pathlib.Path, step: int | None = None, seed: int | None = None) -> LoadedAgent:
    """The agent of a run folder's `seed` (needed only when the run has several seeds), with its
    config and a trainer: from its newest checkpoint (or `step`'s), or, for a run that keeps no
    checkpoints (run.py --checkpoint-every 0), from the policy.npz of its newest evaluation.

        loaded = load_agent("runs/tactile_reach-mp_drqv2-20250101-120000")
        result = loaded.trainer.evaluate(loaded.agent, jax.random.key(0))   # per-episode arrays

    Only the agent is read, not the replay.
    """
    run_dir = pathlib.Path(run_dir)
    rec = read_record(run_dir)
    if seed is None and len(rec.seeds) > 1:
        raise CheckpointError(f"{run_dir} holds seeds {list(rec.seeds)}; pass seed= one of them")
    seed = rec.seeds[0] if seed is None else seed
    cfg = rec.seed_config(seed)
    trainer = make_train(cfg)
    template = jax.eval_shape(trainer.init, jax.random.key(cfg.seed)).agent
    agent, step = seed_agent(seed_dir(run_dir, seed), template, step)
    return LoadedAgent(config=cfg, trainer=trainer, agent=agent, step=step)


def has_agent(folder: str | pathlib.Path) -> bool:
    """Whether a seed folder holds an agent to load: a complete checkpoint or a policy.npz."""
    folder = pathlib.Path(folder)
    return (folder / POLICY_FILE).is_file() or _checkpointed(folder)


def seed_agent(folder: str | pathlib.Path, template, step: int | None = None) -> tuple[Any, int]:
    """(agent, step) of a seed folder: its newest complete checkpoint (or `step`'s); without a
    checkpoint (and no `step` asked for), its policy.npz. CheckpointError, naming the files,
    when neither is there or readable."""
    folder = pathlib.Path(folder)
    policy_file = folder / POLICY_FILE
    if step is not None or (folder / CHECKPOINT_DIR).is_dir():
        with Checkpoints(folder / CHECKPOINT_DIR, create=False) as ckpts:
            if step is not None or ckpts.latest_step() is not None or not policy_file.is_file():
                agent, meta = ckpts.restore_agent(template, step)
                return agent, int(meta["step"])
    if not policy_file.is_file():
        raise CheckpointError(f"no agent in {folder}: neither {CHECKPOINT_DIR}/ nor {POLICY_FILE}")
    return load_policy(policy_file, template)


def _checkpointed(folder: pathlib.Path) -> bool:
    if not (folder / CHECKPOINT_DIR).is_dir():
        return False
    with Checkpoints(folder / CHECKPOINT_DIR, create=False) as ckpts:
        return ckpts.latest_step() is not None


def save_policy(path: str | pathlib.Path, agent, step: int) -> None:
    """Writes what evaluation needs of `agent` (its encoder and actor variables) and `step` to
    one .npz file, atomically: a crash mid-write leaves the previous file, never a partial one.

    A fraction of a whole checkpoint (no critic, target or Adam states), for runs that keep no
    checkpoints (run.py --checkpoint-every 0). `load_policy` reads it back.
    """
    path = pathlib.Path(path)
    arrays = {"step": np.asarray(int(step), np.int64)}
    for leaf_path, x in jax.tree_util.tree_leaves_with_path(jax.device_get(policy_only(agent).params)):
        arrays[leaf_name(leaf_path)] = np.asarray(x)  # "encoder/params/...", "actor/params/..."
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
    tmp.replace(path)


def load_policy(path: str | pathlib.Path, template_agent) -> tuple[Any, int]:
    """(agent, step) from a `save_policy` file: `drqv2.policy_only` of an agent, i.e. only the
    encoder and actor variables (no critic, target or optimiser state), enough for `drqv2.act`
    and `vtjax.train.evaluate`. `template_agent` gives the structure, shapes and dtypes, e.g.
    ``jax.eval_shape(trainer.init, key).agent``. CheckpointError when the file is missing,
    damaged (zip CRC), or does not fit the template (another variant, sensors or image size).
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise CheckpointError(f"no policy file {path}")
    template = policy_only(template_agent)

    def leaf(leaf_path, t):
        name = leaf_name(leaf_path)
        if name not in arrays:
            raise ValueError(f"it has no array {name}; was it saved for another variant?")
        x = arrays[name]
        if x.shape != tuple(t.shape) or x.dtype != t.dtype:
            raise ValueError(f"{name} is {x.dtype}{list(x.shape)}, the config needs "
                             f"{t.dtype}{list(t.shape)} (another variant, sensors or image size?)")
        # Committed, as a trained agent's arrays are: the same lowered evaluation program.
        return jax.device_put(x, jax.sharding.SingleDeviceSharding(jax.devices()[0]))

    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}  # reads every member, checking its CRC
        params = jax.tree_util.tree_map_with_path(leaf, template.params)
        step = int(arrays["step"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as e:
        raise CheckpointError(f"cannot read policy file {path}: {type(e).__name__}: {e}") from None
    return template.replace(params=params), step


def load_teacher(run_dir: str | pathlib.Path, seed: int | None = None) -> tuple[Teacher, dict]:
    """A distillation teacher from a run folder: its config and the policy.npz of `seed` (default:
    the seed with the best final evaluation return, `folders.best_final_seed`), with the record
    a student's config.json keeps of it: {"run", "seed", "step", "policy_sha256", "config"}.

    CheckpointError, naming the file, when the folder, its config.json or the policy file is
    missing or damaged, or `seed` is not one of its seeds.
    """
    run_dir = pathlib.Path(run_dir)
    rec = read_record(run_dir)
    if seed is None:
        seed = best_final_seed(run_dir, rec.seeds)
    cfg = rec.seed_config(seed)
    path = seed_dir(run_dir, seed) / POLICY_FILE
    template = jax.eval_shape(make_train(cfg).init, jax.random.key(0)).agent
    agent, step = load_policy(path, template)
    record = {"run": str(run_dir), "seed": seed, "step": step,
              "policy_sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "config": rec.data["config"]}
    return Teacher(config=cfg, agent=agent), record


__all__ = ["POLICY_FILE", "LoadedAgent", "has_agent", "load_agent", "load_policy", "load_teacher", "save_policy",
           "seed_agent"]
