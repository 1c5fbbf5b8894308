"""Many devices: the training and evaluation functions of a `Trainer` spread over a device mesh.

    import vtjax
    from vtjax import sharding
    from vtjax.train import make_train

    trainer = sharding.shard_trainer(make_train(cfg))    # envs split over all local devices
    ts = trainer.init(jax.random.key(0))                 # created sharded, on every device
    ts, summary = trainer.train_chunk(ts)                # same results as one device
    result = trainer.evaluate(ts.agent, key)             # evaluation episodes split too

    runs = sharding.shard_seeds(make_train(cfg), seeds=8)  # 8 independent runs, a block per device
    ts = runs.init(jax.random.split(jax.random.key(0), 8))
    ts, summary = runs.train_chunk(ts)                      # every leaf [8, ...]

One `jax.sharding.Mesh` with axis names ("seed", "env"):

* env (`shard_trainer`): everything batched over the N training envs (the env states, their
    frame stacks and the replay ring, laid out [N, C, ...]) is split along N with a
    `NamedSharding`; the agent, key and counters are replicated. The chunk is compiled once
    for the whole mesh by XLA's SPMD partitioner: each device steps and renders its N / D envs,
    and the replay sample gathers its batch from all of them, so the update sees the batch it
    would on one device and the results equal one device's (up to the order of float sums
    across devices). N must be a multiple of the mesh's env size. Evaluation splits its
    episodes the same way (the partitioner propagates the split from its outputs back
    through the rollout).
* seed (`shard_seeds`): S independent runs of one config, every state leaf with a leading
    seed axis (the layout of `vtjax.train`'s multi-seed trainer), a block of S / D seeds per
    device (`jax.shard_map`): no communication, each seed the run `trainer` alone gives its key
    (integers exact, floats within float rounding). Within a device its seeds run one after
    another in place (`vtjax.train.seed_map`); seeds are not vmapped (see
    `vtjax.train.make_multi_seed` for why).

Several hosts: call ``jax.distributed.initialize()`` at the start of every process, before
any other JAX call (coordinator address, number of processes and process id as arguments,
or read from the cluster's environment under SLURM, Open MPI or on Cloud TPU), then pass
``devices=jax.devices()``, all hosts' devices (the default here is ``jax.local_devices()``).
Every process runs the same script: `init` builds the global sharded state under `jit` (no
host data to scatter), each host holding its devices' shards; step counters and the chunk
summary are replicated, so every host can read and log them; let ``jax.process_index() == 0``
write files. Saving a multi-host state needs orbax's multi-process setup, which
`vtjax.runs.checkpoint` does not do.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, Callable, NamedTuple, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from vtjax._checks import check_positive_int
from vtjax.train import evaluate_seeds, init_seeds, seed_map

AXES = ("seed", "env")
# TrainState fields batched over the N training envs (leading axis N, after any seed axis).
ENV_FIELDS = ("buffer", "env_state", "frames")


def make_mesh(num_envs: int | None = None, seeds: int | None = None,
              devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A ("seed", "env") mesh over `devices` (default: all local devices).

    The seed axis takes gcd(seeds, D) devices (1 without seeds), the env axis gcd(num_envs, the
    rest) (all the rest without num_envs). Devices left over when the counts don't divide are
    not used, with a warning.
    """
    devices = list(jax.local_devices() if devices is None else devices)
    d = len(devices)
    seed_size = math.gcd(seeds, d) if seeds else 1
    env_size = math.gcd(num_envs, d // seed_size) if num_envs else d // seed_size
    used = seed_size * env_size
    if used < d:
        warnings.warn(f"using {used} of {d} devices: {seeds or 1} seed(s) and {num_envs} env(s) do not split "
                      f"evenly over {d}; use multiples of the device count", stacklevel=2)
    return Mesh(np.array(devices[:used], dtype=object).reshape(seed_size, env_size), AXES)


def _leaf_spec(leaf, num_envs: int, seed_axis: bool, env_field: bool) -> P:
    lead = ("seed",) if seed_axis else ()
    axis = len(lead)
    if env_field and getattr(leaf, "ndim", 0) > axis and leaf.shape[axis] == num_envs:
        return P(*lead, "env")
    return P(*lead)


def state_sharding(state, mesh: Mesh, num_envs: int, seed_axis: bool = False):
    """NamedShardings of a TrainState (or its `jax.eval_shape`), a pytree of the same structure.

    Leaves of the env fields (`ENV_FIELDS`) whose env axis has length `num_envs` are split on
    "env"; everything else is replicated. With `seed_axis`, every leaf's leading axis is split
    on "seed" as well.
    """
    fields = {}
    for name in state.__dataclass_fields__:
        value = getattr(state, name)
        env_field = name in ENV_FIELDS
        fields[name] = jax.tree.map(
            lambda x, e=env_field: NamedSharding(mesh, _leaf_spec(x, num_envs, seed_axis, e)), value)
    return state.replace(**fields)


def shard_state(state, mesh: Mesh, num_envs: int, seed_axis: bool = False):
    """`state` moved onto `mesh` as `state_sharding` lays it out (e.g. a restored checkpoint)."""
    return jax.device_put(state, state_sharding(state, mesh, num_envs, seed_axis))


def shard_trainer(trainer, mesh: Mesh | None = None, devices: Sequence[jax.Device] | None = None):
    """`trainer` (a `vtjax.train.Trainer`) with its env batch split over the mesh's "env" axis.

    Returns a Trainer with the same fields and call signatures: `init` returns the state
    already sharded, `train_chunk` keeps it so (donated, as before) and moves a state from
    elsewhere (a checkpoint) onto the mesh first, `evaluate` splits its episodes over the env
    axis when they divide evenly. Results equal `trainer`'s on one device.

    A multi-seed trainer (anything with `trainer` and `seeds` attributes, such as
    `vtjax.train`'s) goes to `shard_seeds` instead.
    """
    if all(hasattr(trainer, a) for a in ("trainer", "seeds")):
        return shard_seeds(trainer.trainer, trainer.seeds, mesh=mesh, devices=devices)
    cfg = trainer.config
    n = cfg.num_envs
    mesh = mesh or make_mesh(num_envs=n, devices=devices)
    env_size = mesh.shape["env"]
    if n % env_size:
        raise ValueError(f"num_envs ({n}) must be a multiple of the mesh's env axis ({env_size} devices)")
    shardings = state_sharding(jax.eval_shape(trainer.init, jax.random.key(0)), mesh, n)
    replicated = NamedSharding(mesh, P())
    init = jax.jit(trainer.init, out_shardings=shardings)
    chunk = jax.jit(trainer.train_chunk, in_shardings=(shardings,), out_shardings=(shardings, replicated),
                    donate_argnums=0)
    episodes = NamedSharding(mesh, P("env") if cfg.eval_episodes % env_size == 0 else P())
    evaluate = jax.jit(trainer.evaluate, out_shardings=episodes)
    return trainer._replace(init=init, train_chunk=_OnMesh(chunk, shardings), evaluate=evaluate)


class _OnMesh:
    """A jitted function of a state that first moves the state onto its shardings (a no-op when
    it is there already, so donation still applies); `lower` as the jitted function's."""

    def __init__(self, jitted, shardings):
        self.jitted, self.shardings = jitted, shardings

    def __call__(self, state, *args):
        return self.jitted(jax.device_put(state, self.shardings), *args)

    def lower(self, state, *args):
        return self.jitted.lower(state, *args)


class SeedShardedTrainer(NamedTuple):
    """S runs of `trainer.config`: init(keys[S]) -> TrainState[S]; train_chunk(TrainState[S]) ->
    (TrainState[S], summary[S]); evaluate(agent[S], keys[S]) -> per-episode arrays [S, episodes]."""

    trainer: Any
    seeds: int
    mesh: Mesh
    init: Callable
    train_chunk: Callable
    evaluate: Callable


def shard_seeds(trainer, seeds: int, mesh: Mesh | None = None,
                devices: Sequence[jax.Device] | None = None) -> SeedShardedTrainer:
    """`seeds` independent runs of `trainer` (a `vtjax.train.Trainer`), a block per device.

    The mesh's seed axis must divide `seeds` (default mesh: gcd(seeds, devices) devices on the
    seed axis, env axis 1). Each device runs its block with `trainer`'s own functions, so seed
    i equals ``trainer.init(keys[i])`` trained alone (up to float rounding where init and
    evaluate are batched over seeds).
    """
    check_positive_int(seeds, "seeds")
    mesh = mesh or make_mesh(num_envs=1, seeds=seeds, devices=devices)
    if seeds % mesh.shape["seed"]:
        raise ValueError(f"seeds ({seeds}) must be a multiple of the mesh's seed axis ({mesh.shape['seed']})")
    if mesh.shape["env"] != 1:
        raise ValueError("shard_seeds splits seeds only: give it a mesh whose env axis has size 1")
    spec = P("seed")

    def per_device(fn):
        return jax.shard_map(fn, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)

    # Each device's block of seeds (keys[seeds // devices]): the single-seed functions per seed.
    init = jax.jit(per_device(lambda keys: init_seeds(trainer, keys)))
    train_chunk = jax.jit(per_device(lambda ts: seed_map(trainer.train_chunk, ts)), donate_argnums=0)
    evaluate = jax.jit(per_device(lambda agents, keys: evaluate_seeds(trainer, agents, keys)))
    return SeedShardedTrainer(trainer=trainer, seeds=seeds, mesh=mesh, init=init,
                              train_chunk=train_chunk, evaluate=evaluate)
