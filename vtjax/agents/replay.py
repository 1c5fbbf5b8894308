"""Replay buffer on device: a pure ring of single frames, stacks and n-step returns at sample time.

Layout. Every array is ``[N, C, ...]``: N parallel envs, each with its own ring of C =
capacity // N slots and its own write position (`written[N]`, slots written so far). A slot
holds one frame, DrQ-v2's time-step convention: the frame's fields (uint8 images, float
proprio, bool contact), the action that led to it and that action's reward (zeros on an
episode's first frame), and a `first` flag. An episode of T steps fills T + 1 slots: the
reset frame, then one frame per step, the last being the final (time-limit) frame, so the
last transitions bootstrap from the real final observation. Because envs auto-reset, a step
that ends an episode writes two slots (the final frame, then the next episode's first frame),
which is why each env keeps its own write position.

Sampling is uniform over valid transitions. A start slot s is valid when the frames s + 1 ..
s + n are in s's episode (no n-step window crosses a reset, as in DrQ-v2, which only samples
full n-step windows), s + n is written, and the frame stack of s is either complete or
stops at its episode's first frame. Stacks repeat an episode's first frame, like DrQ-v2's
FrameStack at reset. The slot at each env's write position is scratch (it takes the
speculative next-first frame), so a full ring holds C - 1 valid frames.

Time limits are truncations: the n-step discount is always discount**n (DrQ-v2 keeps the
discount 1 at a time-out); no termination flag is stored because the tasks have none.

`add` and `sample` are pure and jit-able; jit `add` with the buffer donated
(``jax.jit(add, donate_argnums=0)``) or run it inside a `lax.scan`, so XLA updates the ring in
place instead of copying it.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vtjax.agents import frame_stack


@struct.dataclass
class ReplayBuffer:
    frames: dict  # key -> [N, C, *frame_shape], dtype of the frame field
    action: jax.Array  # float32[N, C, A]: the action that led to the slot's frame
    reward: jax.Array  # float32[N, C]: that action's reward
    first: jax.Array  # bool[N, C]: the slot's frame starts an episode
    written: jax.Array  # int32[N]: slots written per env (next write at written % C)
    frame_stack: int = struct.field(pytree_node=False, default=3)
    nstep: int = struct.field(pytree_node=False, default=3)
    discount: float = struct.field(pytree_node=False, default=0.99)

    @property
    def num_envs(self) -> int:
        return self.reward.shape[0]

    @property
    def capacity_per_env(self) -> int:
        return self.reward.shape[1]


def init(
    obs_spec: dict,
    action_size: int,
    num_envs: int,
    capacity: int = 600_000,
    frame_stack: int = 3,
    nstep: int = 3,
    discount: float = 0.99,
) -> ReplayBuffer:
    """An empty ring of `capacity` frames in all (capacity // num_envs per env).

    `obs_spec` maps each frame field to one env's shape and dtype (anything with `.shape`
    and `.dtype`, e.g. `jax.ShapeDtypeStruct`), e.g. camera (84, 84, 3) uint8, tactile
    (84, 84, 1) uint8, proprio (P,) float32, contact () bool.
    """
    per_env = capacity // num_envs
    if per_env <= frame_stack + nstep:
        raise ValueError(f"capacity {capacity} leaves {per_env} slots per env; need more than frame_stack + nstep")
    return ReplayBuffer(
        frames={k: jnp.zeros((num_envs, per_env) + tuple(s.shape), s.dtype) for k, s in obs_spec.items()},
        action=jnp.zeros((num_envs, per_env, action_size), jnp.float32),
        reward=jnp.zeros((num_envs, per_env), jnp.float32),
        first=jnp.zeros((num_envs, per_env), bool),
        written=jnp.zeros((num_envs,), jnp.int32),
        frame_stack=frame_stack,
        nstep=nstep,
        discount=discount,
    )


def resize(buffer: ReplayBuffer, capacity_per_env: int) -> ReplayBuffer:
    """The ring with `capacity_per_env` slots per env, unwritten slots added or dropped at the end.

    Only for a ring that has not wrapped and whose written slots (and the scratch slot) fit the
    new size, i.e. ``max(written) < min(old, new)``: every slot keeps its position, so validity
    and sampling are unchanged. The caller checks that (`written` is data, not a shape).
    """
    def fit(x):
        have = x.shape[1]
        if capacity_per_env <= have:
            return x[:, :capacity_per_env]
        return jnp.pad(x, [(0, 0), (0, capacity_per_env - have)] + [(0, 0)] * (x.ndim - 2))
    return buffer.replace(frames={k: fit(v) for k, v in buffer.frames.items()}, action=fit(buffer.action),
                          reward=fit(buffer.reward), first=fit(buffer.first))


def bytes_per_transition(obs_spec: dict, action_size: int) -> int:
    """Bytes of one slot (one transition): frame fields + action + reward + first flag."""
    frame = sum(math.prod(s.shape) * np.dtype(s.dtype).itemsize for s in obs_spec.values())
    return frame + 4 * action_size + 4 + 1


def _write(buffer: ReplayBuffer, logical, frame, action, reward, first) -> ReplayBuffer:
    envs = jnp.arange(buffer.num_envs)
    slots = logical % buffer.capacity_per_env
    return buffer.replace(
        frames={k: v.at[envs, slots].set(frame[k].astype(v.dtype)) for k, v in buffer.frames.items()},
        action=buffer.action.at[envs, slots].set(action),
        reward=buffer.reward.at[envs, slots].set(reward),
        first=buffer.first.at[envs, slots].set(first),
    )


def add_first(buffer: ReplayBuffer, frame: dict) -> ReplayBuffer:
    """Writes each env's first frame after `env.reset`: frame fields with leading axis N."""
    n = buffer.num_envs
    buffer = _write(
        buffer, buffer.written, frame, jnp.zeros_like(buffer.action[:, 0]), jnp.zeros((n,)), jnp.ones((n,), bool)
    )
    return buffer.replace(written=buffer.written + 1)


def add(
    buffer: ReplayBuffer, frame: dict, action: jax.Array, reward: jax.Array, done: jax.Array, final_frame: dict
) -> ReplayBuffer:
    """Writes one env step of all N envs.

    `frame` is the frame after the step (after an auto-reset: the next episode's first
    frame), `action[N, A]` and `reward[N]` the step's, `done[N]` whether it ended the episode
    and `final_frame` the episode's final frame there (env ``info["final_obs"]``; read only
    where done). Where done, the final frame is stored as the step's frame and `frame` in the
    next slot as a first frame.
    """
    stored = jax.tree.map(
        lambda final, new: jnp.where(done.reshape((-1,) + (1,) * (new.ndim - 1)), final, new), final_frame, frame
    )
    n = buffer.num_envs
    buffer = _write(buffer, buffer.written, stored, action, reward, jnp.zeros((n,), bool))
    # Always written, kept only where done: elsewhere this slot is the scratch slot that the
    # next step overwrites, so no per-env branch is needed.
    buffer = _write(
        buffer, buffer.written + 1, frame, jnp.zeros_like(action), jnp.zeros((n,)), jnp.ones((n,), bool)
    )
    return buffer.replace(written=buffer.written + 1 + done.astype(jnp.int32))


def valid_starts(buffer: ReplayBuffer) -> jax.Array:
    """bool[N, C]: slots that start a sampleable transition (see the module docstring)."""
    size = buffer.capacity_per_env
    written = buffer.written[:, None]
    slot = jnp.arange(size)[None]
    logical = written - size + (slot - written) % size  # the logical index each slot holds
    oldest = jnp.maximum(0, written - size + 1)
    valid = (logical >= oldest) & (logical + buffer.nstep <= written - 1)
    for j in range(1, buffer.nstep + 1):
        valid &= ~jnp.roll(buffer.first, -j, axis=1)
    stack_stopped = buffer.first
    for k in range(1, buffer.frame_stack):
        valid &= stack_stopped | (logical - k >= oldest)
        stack_stopped = stack_stopped | jnp.roll(buffer.first, k, axis=1)
    return valid


def _stack_slots(buffer: ReplayBuffer, env: jax.Array, last: jax.Array) -> jax.Array:
    """[B] newest slots -> [B, S] slots of their frame stacks, oldest first, stopped at firsts."""
    slots = [last]
    for _ in range(buffer.frame_stack - 1):
        prev = slots[-1]
        slots.append(jnp.where(buffer.first[env, prev], prev, (prev - 1) % buffer.capacity_per_env))
    return jnp.stack(slots[::-1], axis=1)


def _stacked_obs(buffer: ReplayBuffer, env: jax.Array, last: jax.Array) -> dict:
    slots = _stack_slots(buffer, env, last)
    return frame_stack.stack_frames({k: v[env[:, None], slots] for k, v in buffer.frames.items()})


def gather(buffer: ReplayBuffer, env: jax.Array, slot: jax.Array) -> dict:
    """The n-step transitions that start at (env[B], slot[B]), which must be valid starts.

    Returns ``obs`` and ``next_obs`` (stacked observations, see `frame_stack`), ``action[B,
    A]``, ``reward[B]`` (sum of discount**i * r_i over the n steps) and ``discount[B]``
    (discount**n).
    """
    size = buffer.capacity_per_env
    steps = (slot[:, None] + jnp.arange(1, buffer.nstep + 1)) % size
    weights = buffer.discount ** jnp.arange(buffer.nstep, dtype=jnp.float32)
    return {
        "obs": _stacked_obs(buffer, env, slot),
        "action": buffer.action[env, steps[:, 0]],
        "reward": jnp.sum(buffer.reward[env[:, None], steps] * weights, axis=1),
        "discount": jnp.full(slot.shape, buffer.discount**buffer.nstep, jnp.float32),
        "next_obs": _stacked_obs(buffer, env, steps[:, -1]),
    }


def start_counts(buffer: ReplayBuffer) -> jax.Array:
    """int32[N * C]: running count of valid starts over the flattened ring (`sample`'s index)."""
    return jnp.cumsum(valid_starts(buffer).reshape(-1).astype(jnp.int32))


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int, counts: jax.Array | None = None) -> dict:
    """`batch_size` transitions drawn uniformly, with replacement, from the valid starts.

    The buffer must hold at least one valid transition (the training loop samples only after
    its seed frames). `batch_size` is static: jit with ``static_argnames="batch_size"``.
    `counts` is `start_counts(buffer)`, passed by callers that sample one buffer many times
    (it scans the whole ring, so the training loop computes it once per update round).
    """
    if counts is None:
        counts = start_counts(buffer)
    draws = jax.random.randint(key, (batch_size,), 0, counts[-1])
    flat = jnp.searchsorted(counts, draws, side="right")
    return gather(buffer, flat // buffer.capacity_per_env, flat % buffer.capacity_per_env)
