"""Checkpoints of a whole TrainState with orbax, and the reading of a run folder's config.json.

    ckpts = Checkpoints(run_dir / "checkpoints", keep=3)
    ckpts.save(int(ts.step), ts, meta={"wall_s": 12.0})
    template = jax.eval_shape(trainer.init, jax.random.key(0))
    ts, meta = ckpts.restore(template)                 # the newest complete step
    record = read_run_config(run_dir)                  # config.json, parsed

An agent with its config and trainer (`load_agent`) and the policy file (`save_policy`,
`load_policy`) are `vtjax.runs.policy`'s; the config's JSON form is `vtjax.config`'s.

Atomicity is orbax's commit protocol: a step is written under a temporary name
(``<step>.orbax-checkpoint-tmp``) and renamed into place once every item is on disk, so a step
that a crash cut short is never listed, and never restored; a writer (``cleanup_tmp=True``)
deletes such leftovers when it opens the folder. Old steps are deleted only after the new one
is committed, so a crash at any moment leaves the newest complete step readable. Only the
newest `keep` steps stay on disk.

Every array's CRC-32 goes into the step's metadata and is checked on restore, so a checkpoint
whose files were damaged after the commit (a truncated copy, a bad disk) raises
`CheckpointError` instead of resuming from wrong numbers.

A step holds three items: ``agent`` (the AgentState: small, what evaluation needs),
``state`` (everything else of the TrainState: replay, env states, frame stacks, key, step)
and ``meta`` (JSON: the step, the PRNG implementation of every key leaf, caller's extras).
Typed PRNG keys (``jax.random.key``) are stored as their raw ``key_data`` and wrapped again
on restore, so a restored key draws the same numbers as the saved one.

Any failure to find or read a checkpoint raises `CheckpointError`, naming the folder.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import zlib
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from vtjax._checks import check_positive_int
from vtjax.agents import replay
from vtjax.runs.folders import CHECKPOINT_DIR, CONFIG_FILE, POLICY_FILE

_COMMITTED = "_CHECKPOINT_METADATA"  # written into a step folder before orbax renames it into place


class CheckpointError(Exception):
    """A checkpoint folder is missing, empty, incomplete, corrupted, or does not fit the template."""


def _is_key(x) -> bool:
    dtype = getattr(x, "dtype", None)
    return dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


def _placeholder(dtype) -> jax.ShapeDtypeStruct:
    """What an empty leaf is stored as: orbax cannot write zero-size arrays (mjx.Data.act of an
    actuator without activation is one), so it goes to disk as one element and comes back empty."""
    return jax.ShapeDtypeStruct((1,), dtype)


def _keys_to_data(tree):
    """(tree with key leaves replaced by key_data and empty leaves by one element,
    {leaf path: PRNG impl name})."""
    impls = {}

    def convert(path, x):
        if _is_key(x):
            impls[jax.tree_util.keystr(path)] = str(jax.random.key_impl(x))
            x = jax.random.key_data(x)
        if x.size == 0:
            return np.zeros(_placeholder(x.dtype).shape, x.dtype)
        return x

    return jax.tree_util.tree_map_with_path(convert, tree), impls


def leaf_name(path) -> str:
    """A leaf's path as "buffer/frames/camera", the same for a dataclass and for the nested
    dicts that orbax restores without a template."""
    parts = []
    for k in path:
        for attr in ("name", "key", "idx"):
            if hasattr(k, attr):
                parts.append(str(getattr(k, attr)))
                break
        else:
            parts.append(str(k))
    return "/".join(parts)


def _checksums(tree) -> dict:
    """{leaf name: CRC-32 of the leaf's bytes} of a tree of arrays (keys already as key_data)."""
    def crc(x) -> int:
        return zlib.crc32(np.ascontiguousarray(np.asarray(x)).view(np.uint8).reshape(-1))

    return {leaf_name(path): crc(x) for path, x in jax.tree_util.tree_leaves_with_path(tree)}


def _verify(restored, expected: dict) -> None:
    """ValueError naming the first leaf whose restored bytes do not match the saved CRC-32."""
    got = _checksums(restored)
    for name, crc in expected.items():
        if name not in got:
            raise ValueError(f"leaf {name} was saved but is not in the restored tree")
        if got[name] != crc:
            raise ValueError(f"checksum mismatch in leaf {name}: the saved bytes changed after the commit")


def abstract(tree):
    """ShapeDtypeStructs of `tree` (arrays or abstract values), key leaves as their key_data."""
    def leaf(x):
        if _is_key(x):
            x = jax.eval_shape(jax.random.key_data, jax.ShapeDtypeStruct(x.shape, x.dtype))
        if math.prod(x.shape) == 0:
            return _placeholder(x.dtype)
        return jax.ShapeDtypeStruct(x.shape, x.dtype)

    return jax.tree.map(leaf, tree)


def _split(state):
    """A TrainState-like pytree (with an `agent` field) as (agent, rest); others as (None, state)."""
    if dataclasses.is_dataclass(state) and hasattr(state, "agent") and hasattr(state, "replace"):
        return state.agent, state.replace(agent=None)
    return None, state


class Checkpoints:
    """The checkpoints of one run: numbered steps under `directory`, the newest `keep` kept."""

    def __init__(self, directory: str | pathlib.Path, keep: int = 3, create: bool = True, cleanup_tmp: bool = False):
        """`cleanup_tmp`: delete temporary folders of saves a crash cut short (for the writer of a
        run; readers leave the folder as it is)."""
        check_positive_int(keep, "keep")
        self.directory = pathlib.Path(directory).absolute()
        if not create and not self.directory.is_dir():
            raise CheckpointError(f"no checkpoint folder {self.directory}")
        options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=create, enable_async_checkpointing=False,
                                               cleanup_tmp_directories=cleanup_tmp)
        try:
            # Handlers named up front, so item metadata can be read before any save or restore.
            handlers = {"state": ocp.StandardCheckpointHandler(), "agent": ocp.StandardCheckpointHandler(),
                        "meta": ocp.JsonCheckpointHandler()}
            self._manager = ocp.CheckpointManager(self.directory, options=options, item_handlers=handlers)
        except Exception as e:  # orbax raises several types for unreadable folders
            raise CheckpointError(f"cannot open checkpoint folder {self.directory}: {type(e).__name__}: {e}") from e

    def steps(self) -> list[int]:
        """Complete (committed) steps on disk, oldest first.

        Orbax lists neither its temporary folders nor, here, a step folder without the
        metadata file that its commit writes (a folder copied or cut short by hand).
        """
        self._manager.reload()
        return sorted(s for s in self._manager.all_steps() if (self.directory / str(s) / _COMMITTED).is_file())

    def latest_step(self) -> int | None:
        steps = self.steps()
        return steps[-1] if steps else None

    def save(self, step: int, state, meta: dict | None = None) -> None:
        """Writes `state` (any pytree of arrays; TrainStates split off their agent) as `step`.

        Synchronous: when it returns the step is committed, so the caller may donate `state`.
        Saving a step that already exists is a no-op (the same state, after a resume).
        """
        step = int(step)
        if step in self.steps():
            return
        agent, rest = _split(state)
        agent, agent_keys = _keys_to_data(agent)
        rest, rest_keys = _keys_to_data(rest)
        sums = {"state": _checksums(rest)}
        if agent is not None:
            sums["agent"] = _checksums(agent)
        meta = {**(meta or {}), "step": step, "key_impls": {"agent": agent_keys, "state": rest_keys},
                "checksums": sums}
        json.dumps(meta)  # fail here, before anything is written, if meta is not JSON
        items = {"state": ocp.args.StandardSave(rest), "meta": ocp.args.JsonSave(meta)}
        if agent is not None:
            items["agent"] = ocp.args.StandardSave(agent)
        self._manager.save(step, args=ocp.args.Composite(**items))
        self._manager.wait_until_finished()

    def _step(self, step: int | None) -> int:
        steps = self.steps()
        if not steps:
            raise CheckpointError(f"no complete checkpoint in {self.directory}")
        if step is None:
            return steps[-1]
        if step not in steps:
            raise CheckpointError(f"no checkpoint of step {step} in {self.directory}; steps there: {steps}")
        return step

    def _unreadable(self, step: int, error: Exception) -> CheckpointError:
        older = [s for s in self.steps() if s < step]
        hint = f"; delete {self.directory / str(step)} to fall back to step {older[-1]}" if older else ""
        detail = str(error)
        detail = detail if len(detail) <= 300 else detail[:300] + " ..."
        return CheckpointError(f"checkpoint step {step} in {self.directory} is unreadable (corrupted or does not "
                               f"match this run's state): {type(error).__name__}: {detail}{hint}")

    def read_meta(self, step: int | None = None) -> dict:
        """The JSON metadata of `step` (default: the newest); cheap, reads no arrays."""
        step = self._step(step)
        try:
            meta = self._manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta
        except Exception as e:
            raise self._unreadable(step, e) from e
        if not isinstance(meta, dict) or meta.get("step") != step or "key_impls" not in meta:
            raise self._unreadable(step, ValueError(f"bad metadata {meta!r}"))
        return meta

    def check(self, step: int | None = None) -> dict:
        """Cheap integrity check of `step` (default: the newest) before anything is built: its
        metadata and the array metadata of each item parse. Returns the metadata; raises
        CheckpointError. (Array bytes are checked against their CRC-32 on restore.)"""
        step = self._step(step)
        meta = self.read_meta(step)
        try:
            items = self._manager.item_metadata(step)
            for name in ("state", *(("agent",) if "agent" in meta.get("checksums", {}) else ())):
                tree = items[name]
                if tree is None:
                    raise ValueError(f"item {name!r} has no metadata")
                leaves = jax.tree.leaves(getattr(tree, "tree", tree))
                expected = meta.get("checksums", {}).get(name)
                if expected is not None and len(leaves) != len(expected):
                    raise ValueError(f"item {name!r} lists {len(leaves)} arrays, its checksums {len(expected)}")
        except CheckpointError:
            raise
        except Exception as e:
            raise self._unreadable(step, e) from e
        return meta

    def read_arrays(self, step: int | None = None) -> dict:
        """{"agent", "state": nested dicts of numpy arrays, "meta"} of `step`, without a template
        (no trainer needed): PRNG keys as their key_data, empty leaves as one element. For
        inspecting and comparing checkpoints; CRC-32s are checked."""
        step = self._step(step)
        meta = self.read_meta(step)
        names = ["state", *(("agent",) if "agent" in meta.get("checksums", {"agent": 1}) else ())]
        try:
            present = self._manager.item_metadata(step)
            names = [n for n in names if present.get(n) is not None]
            restored = self._manager.restore(step, args=ocp.args.Composite(
                **{n: ocp.args.StandardRestore() for n in names}))
            out = {n: jax.tree.map(np.asarray, restored[n]) for n in names}
            for n in names:
                if n in meta.get("checksums", {}):
                    _verify(out[n], meta["checksums"][n])
        except Exception as e:
            raise self._unreadable(step, e) from e
        return {**out, "meta": meta}

    def restore(self, template, step: int | None = None) -> tuple[Any, dict]:
        """(state, meta) of `step` (default: the newest complete one), shaped like `template`.

        `template`: the state's structure with arrays or ShapeDtypeStructs as leaves, e.g.
        ``jax.eval_shape(trainer.init, key)``; static fields (configs) come from it. A saved
        replay of another size than the template's (a resume that changed agent.num_train_steps) is resized
        in place when its written slots fit, else CheckpointError.
        """
        step = self._step(step)
        saved, want = self._saved_replay_slots(step), _replay_slots(template)
        if saved is None or want is None or saved == want:
            return self._restore_state(template, step)
        # The run's agent.num_train_steps changed, and with it the replay's size (vtjax.train.replay_slots).
        state, meta = self._restore_state(template.replace(buffer=_with_slots(template.buffer, saved)), step)
        written = int(np.max(state.buffer.written))
        if written >= min(saved, want):
            raise CheckpointError(
                f"checkpoint step {step} in {self.directory} has a replay of {saved} slots per env, {written} "
                f"of them written; this run's replay has {want}, which cannot hold them in place: resume with "
                f"agent.num_train_steps at least as large as the run was started with")
        return state.replace(buffer=replay.resize(state.buffer, want)), meta

    def _restore_state(self, template, step: int) -> tuple[Any, dict]:
        agent_t, rest_t = _split(template)
        if agent_t is None:
            state, meta = self._restore_items(step, state=rest_t)
            return state["state"], meta
        items, meta = self._restore_items(step, agent=agent_t, state=rest_t)
        return items["state"].replace(agent=items["agent"]), meta

    def _saved_replay_slots(self, step: int) -> int | None:
        """Slots per env of the replay saved at `step` (None if its state has no replay)."""
        try:
            tree = self._manager.item_metadata(step)["state"]
            reward = getattr(tree, "tree", tree)["buffer"]["reward"]
        except Exception:  # no replay in this state, or unreadable: restore() reports the latter
            return None
        return int(reward.shape[1]) if len(reward.shape) == 2 else None

    def restore_agent(self, template_agent, step: int | None = None) -> tuple[Any, dict]:
        """(agent, meta) of `step` without reading the replay and env states."""
        items, meta = self._restore_items(step, agent=template_agent)
        return items["agent"], meta

    def _restore_items(self, step, **templates) -> tuple[dict, dict]:
        step = self._step(step)
        meta = self.read_meta(step)
        args = {name: ocp.args.StandardRestore(abstract(t)) for name, t in templates.items()}
        try:
            restored = self._manager.restore(step, args=ocp.args.Composite(**args))
            out = {}
            for name, template in templates.items():
                if name in meta.get("checksums", {}):  # checksums are optional in a step's metadata
                    _verify(restored[name], meta["checksums"][name])
                out[name] = _wrap_keys(restored[name], template, meta["key_impls"].get(name, {}))
                _check_like(out[name], template)
        except Exception as e:
            raise self._unreadable(step, e) from e
        return out, meta

    def close(self) -> None:
        self._manager.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _replay_slots(template) -> int | None:
    buffer = getattr(template, "buffer", None)
    reward = getattr(buffer, "reward", None)
    return int(reward.shape[1]) if reward is not None and len(reward.shape) == 2 else None


def _with_slots(buffer, slots: int):
    """`buffer`'s shapes (ShapeDtypeStructs) with `slots` slots per env."""
    def shape(x):
        return jax.ShapeDtypeStruct((x.shape[0], slots) + tuple(x.shape[2:]), x.dtype)
    return buffer.replace(frames={k: shape(v) for k, v in buffer.frames.items()}, action=shape(buffer.action),
                          reward=shape(buffer.reward), first=shape(buffer.first))


def _wrap_keys(restored, template, impls: dict):
    """Restored leaves as the template's: key_data wrapped as keys, placeholders emptied again."""
    def wrap(path, r, t):
        if math.prod(t.shape) == 0:
            if _is_key(t):
                data = jax.eval_shape(jax.random.key_data, jax.ShapeDtypeStruct(t.shape, t.dtype))
                empty = jax.random.wrap_key_data(jnp.zeros(data.shape, data.dtype),
                                                 impl=impls.get(jax.tree_util.keystr(path), "threefry2x32"))
            else:
                empty = jnp.zeros(t.shape, t.dtype)
            # Committed to a device like orbax's arrays: a mix of committed and uncommitted leaves
            # lowers to another program than the saved state did (a compilation cache miss).
            sharding = getattr(t, "sharding", None)
            if not isinstance(sharding, jax.sharding.Sharding):
                sharding = jax.sharding.SingleDeviceSharding(jax.devices()[0])
            return jax.device_put(empty, sharding)
        if not _is_key(t):
            return r
        name = jax.tree_util.keystr(path)
        if name not in impls:
            raise ValueError(f"leaf {name} is a PRNG key in the template but was not saved as one")
        key = jax.random.wrap_key_data(r, impl=impls[name])
        if key.dtype != t.dtype:
            raise ValueError(f"leaf {name}: saved key type {key.dtype}, template {t.dtype}")
        return key

    return jax.tree_util.tree_map_with_path(wrap, restored, template)


def _check_like(restored, template) -> None:
    def check(path, r, t):
        if r.shape != t.shape or r.dtype != t.dtype:
            raise ValueError(f"leaf {jax.tree_util.keystr(path)}: saved {r.dtype}{list(r.shape)}, "
                             f"expected {t.dtype}{list(t.shape)}")

    jax.tree_util.tree_map_with_path(check, restored, template)


# ---------------------------------------------------------------------- the run folder's config.json

def read_run_config(run_dir: str | pathlib.Path) -> dict:
    """The parsed config.json of a run folder; CheckpointError if it is missing or unreadable."""
    path = pathlib.Path(run_dir) / CONFIG_FILE
    if not path.parent.is_dir():
        raise CheckpointError(f"no run folder {path.parent}")
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{pathlib.Path(run_dir)} is not a run folder: no {CONFIG_FILE}") from None
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as e:  # JSONDecodeError is a ValueError
        raise CheckpointError(f"cannot read {path}: {type(e).__name__}: {e}") from None
    if not isinstance(data, dict) or not isinstance(data.get("config"), dict):
        raise CheckpointError(f"{path} has no \"config\" object; is it a vtjax run folder?")
    return data


__all__ = ["CHECKPOINT_DIR", "CONFIG_FILE", "POLICY_FILE", "CheckpointError", "Checkpoints", "abstract", "leaf_name",
           "read_run_config"]
