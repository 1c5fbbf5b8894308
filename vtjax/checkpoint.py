"""Checkpoints of a whole TrainState, and the run folder's config, with orbax.

    ckpts = Checkpoints(run_dir / "checkpoints", keep=3)
    ckpts.save(int(ts.step), ts, meta={"wall_s": 12.0})
    template = jax.eval_shape(trainer.init, jax.random.key(0))
    ts, meta = ckpts.restore(template)                 # the newest complete step
    loaded = load_agent(run_dir)                       # config, trainer, agent, step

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
import types
import typing
import zlib
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from vtjax.agents import replay
from vtjax.agents.config import VARIANTS, AgentConfig
from vtjax._checks import field_types, is_int
from vtjax.runfolders import CHECKPOINT_DIR, CONFIG_FILE, POLICY_FILE, seed_dir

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


def _leaf_name(path) -> str:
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

    return {_leaf_name(path): crc(x) for path, x in jax.tree_util.tree_leaves_with_path(tree)}


def _verify(restored, expected: dict) -> None:
    """ValueError naming the first leaf whose restored bytes do not match the saved CRC-32."""
    got = _checksums(restored)
    for name, crc in expected.items():
        if name not in got:
            raise ValueError(f"leaf {name} was saved but is not in the restored tree")
        if got[name] != crc:
            raise ValueError(f"checksum mismatch in leaf {name}: the saved bytes changed after the commit")


def _abstract(tree):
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
        if not is_int(keep, 1):
            raise ValueError(f"keep must be a positive integer, got {keep!r}")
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
        args = {name: ocp.args.StandardRestore(_abstract(t)) for name, t in templates.items()}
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


# ---------------------------------------------------------------------- run configs

def config_to_dict(cfg) -> dict:
    """A TrainConfig as JSON-ready dict; the agent's fields under "agent"."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def _type_name(tp) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def coerce(value, tp, name: str):
    """`value` (a JSON value, or a string from the command line) as a field of type `tp`.

    Raises ValueError naming the field, the expected type and the value.
    """
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    bad = ValueError(f"{name}: expected {_type_name(tp)}, got {value!r}")
    if origin in (types.UnionType, typing.Union):
        if type(None) in args and (value is None or (isinstance(value, str) and value.lower() in ("none", "null"))):
            return None
        for arg in args:
            if arg is not type(None):
                try:
                    return coerce(value, arg, name)
                except ValueError:
                    pass
        raise bad
    if origin is tuple:
        if isinstance(value, str):
            text = value.strip()
            if text.startswith("["):
                try:
                    value = json.loads(text)
                except json.JSONDecodeError:
                    raise bad from None
            else:
                value = [v.strip() for v in text.strip("()").split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise bad
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(v, args[0], name) for v in value)
        if len(value) != len(args):
            raise ValueError(f"{name}: expected {len(args)} values ({_type_name(tp)}), got {value!r}")
        return tuple(coerce(v, a, name) for v, a in zip(value, args))
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "yes", "no", "on", "off", "1", "0"):
            return value.lower() in ("true", "yes", "on", "1")
        raise bad
    if tp is int:
        if isinstance(value, bool):
            raise bad
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            try:
                return int(value)
            except ValueError:
                try:
                    f = float(value)
                except ValueError:
                    raise bad from None
                if math.isfinite(f) and f.is_integer():
                    return int(f)
        raise bad
    if tp is float:
        if isinstance(value, bool):
            raise bad
        if isinstance(value, (int, float)):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                raise bad from None
        raise bad
    if tp is str:
        if isinstance(value, str):
            return value
        raise bad
    raise ValueError(f"{name}: fields of type {_type_name(tp)} cannot be set")


def agent_from_dict(d: dict, base: AgentConfig | None = None) -> AgentConfig:
    """An AgentConfig from `d`'s fields over `base` (default: the variant named in `d`)."""
    if not isinstance(d, dict):
        raise ValueError(f"agent config must be a JSON object, got {d!r}")
    types_ = field_types(AgentConfig)
    unknown = sorted(set(d) - set(types_))
    if unknown:
        raise ValueError(f"unknown agent config fields {unknown}; valid fields: {', '.join(types_)}")
    if base is None:
        variant = d.get("variant", "mp_drqv2")
        if variant not in VARIANTS:
            raise ValueError(f"unknown agent variant {variant!r}; valid variants: {', '.join(VARIANTS)}")
        base = VARIANTS[variant]
    return dataclasses.replace(base, **{k: coerce(v, types_[k], f"agent.{k}") for k, v in d.items()})


def config_from_dict(d: dict):
    """A TrainConfig from a dict of its fields (as `config_to_dict` writes); missing ones default."""
    from vtjax.train import TrainConfig

    if not isinstance(d, dict):
        raise ValueError(f"train config must be a JSON object, got {d!r}")
    types_ = field_types(TrainConfig)
    unknown = sorted(set(d) - set(types_))
    if unknown:
        raise ValueError(f"unknown train config fields {unknown}; valid fields: {', '.join(types_)}")
    fields = {k: coerce(v, types_[k], k) for k, v in d.items() if k != "agent"}
    if "agent" in d:
        fields["agent"] = agent_from_dict(d["agent"])
    return TrainConfig(**fields)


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


class LoadedAgent(NamedTuple):
    config: Any  # TrainConfig
    trainer: Any  # vtjax.train.Trainer: .evaluate(agent, key), .env
    agent: Any  # drqv2.AgentState
    step: int


def load_agent(run_dir: str | pathlib.Path, step: int | None = None, seed: int | None = None) -> LoadedAgent:
    """The agent of a run folder's newest checkpoint (or `step`) of `seed` (needed only when the
    run has several seeds), with its config and a trainer.

        loaded = load_agent("runs/tactile_reach-mp_drqv2-20250101-120000")
        result = loaded.trainer.evaluate(loaded.agent, jax.random.key(0))   # per-episode arrays

    Only the agent is read, not the replay.
    """
    from vtjax.train import make_train

    run_dir = pathlib.Path(run_dir)
    data = read_run_config(run_dir)
    try:
        cfg = config_from_dict(data["config"])
    except (ValueError, TypeError) as e:
        raise CheckpointError(f"{run_dir / CONFIG_FILE}: {e}") from None
    seeds = data.get("seeds") or [cfg.seed]
    if seed is None and len(seeds) > 1:
        raise CheckpointError(f"{run_dir} holds seeds {seeds}; pass seed= one of them")
    seed = seeds[0] if seed is None else seed
    if seed not in seeds:
        raise CheckpointError(f"{run_dir} has no seed {seed}; its seeds: {seeds}")
    cfg = dataclasses.replace(cfg, seed=seed)
    trainer = make_train(cfg)
    template = jax.eval_shape(trainer.init, jax.random.key(cfg.seed)).agent
    with Checkpoints(seed_dir(run_dir, seed) / CHECKPOINT_DIR, create=False) as ckpts:
        agent, meta = ckpts.restore_agent(template, step)
    return LoadedAgent(config=cfg, trainer=trainer, agent=agent, step=int(meta["step"]))


def save_policy(path: str | pathlib.Path, agent, step: int) -> None:
    """Writes what evaluation needs of `agent` (its encoder and actor variables) and `step` to
    one .npz file, atomically: a crash mid-write leaves the previous file, never a partial one.

    A fraction of a whole checkpoint (TactileReach, camera + tactile: 19 MiB against 152 MiB for
    the agent with its critic and Adam states), for runs that keep no checkpoints
    (run.py --checkpoint-every 0). `load_policy` reads it back.
    """
    from vtjax.agents.drqv2 import policy_only

    path = pathlib.Path(path)
    arrays = {"step": np.asarray(int(step), np.int64)}
    for leaf_path, x in jax.tree_util.tree_leaves_with_path(jax.device_get(policy_only(agent).params)):
        arrays[_leaf_name(leaf_path)] = np.asarray(x)  # "encoder/params/...", "actor/params/..."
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
    import zipfile

    from vtjax.agents.drqv2 import policy_only

    path = pathlib.Path(path)
    if not path.is_file():
        raise CheckpointError(f"no policy file {path}")
    template = policy_only(template_agent)

    def leaf(leaf_path, t):
        name = _leaf_name(leaf_path)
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


__all__ = ["CHECKPOINT_DIR", "CONFIG_FILE", "POLICY_FILE", "CheckpointError", "Checkpoints", "LoadedAgent",
           "agent_from_dict", "coerce", "config_from_dict", "config_to_dict", "field_types", "load_agent",
           "load_policy", "read_run_config", "save_policy"]
