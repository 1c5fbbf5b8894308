"""Replay: stacks and n-step returns against hand-computed episodes and an episode-list
reference, across resets and the ring's wrap-around."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vtjax.agents import frame_stack, replay

SPEC = {
    "camera": jax.ShapeDtypeStruct((1, 1, 1), jnp.uint8),
    "proprio": jax.ShapeDtypeStruct((1,), jnp.float32),
    "contact": jax.ShapeDtypeStruct((), jnp.bool_),
}
GAMMA = 0.5


def frame(values):
    """A batch of frames, one per env, every field holding the env's frame id."""
    values = jnp.asarray(values)
    return {
        "camera": values.astype(jnp.uint8).reshape(-1, 1, 1, 1),
        "proprio": values.astype(jnp.float32).reshape(-1, 1),
        "contact": values % 3 == 0,
    }


@pytest.fixture(scope="module")
def jit_add():
    return jax.jit(replay.add)


def run_steps(buffer, jit_add, steps):
    """steps: per call, a list over envs of (next_id, action, reward, done, final_id)."""
    for call in steps:
        next_id, action, reward, done, final_id = (np.array(x) for x in zip(*call))
        buffer = jit_add(
            buffer, frame(next_id), jnp.asarray(action, jnp.float32)[:, None], jnp.asarray(reward, jnp.float32),
            jnp.asarray(done), frame(final_id),
        )
    return buffer


def transition(buffer, env, slot):
    out = replay.gather(buffer, jnp.array([env]), jnp.array([slot]))
    return {
        "obs": np.asarray(out["obs"]["proprio"][0]).tolist(),
        "camera": np.asarray(out["obs"]["camera"][0, 0, 0]).tolist(),
        "contact": bool(out["obs"]["contact"][0]),
        "action": float(out["action"][0, 0]),
        "reward": float(out["reward"][0]),
        "discount": float(out["discount"][0]),
        "next_obs": np.asarray(out["next_obs"]["proprio"][0]).tolist(),
    }


def valid_slots(buffer, env=0):
    return set(np.flatnonzero(np.asarray(replay.valid_starts(buffer))[env]).tolist())


# One env, 8 slots, stack 3, 2-step returns, discount 0.5. Episode A: frames 10 11 12 13 (13
# final, after a time-out); episode B: frames 20 21 ...; step k has action k and reward k.
EPISODE_A = [(11, 1, 1, False, 11), (12, 2, 2, False, 12), (20, 3, 3, True, 13)]
EPISODE_B = [(21, 4, 4, False, 21), (22, 5, 5, False, 22)]


@pytest.fixture(scope="module")
def across_reset(jit_add):
    buffer = replay.init(SPEC, 1, num_envs=1, capacity=8, frame_stack=3, nstep=2, discount=GAMMA)
    buffer = replay.add_first(buffer, frame([10]))
    return run_steps(buffer, jit_add, [[s] for s in EPISODE_A + EPISODE_B])


def test_final_frame_is_stored_and_the_next_episode_starts_in_the_following_slot(across_reset):
    np.testing.assert_array_equal(across_reset.frames["proprio"][0, :7, 0], [10, 11, 12, 13, 20, 21, 22])
    np.testing.assert_array_equal(across_reset.first[0, :7], [1, 0, 0, 0, 1, 0, 0])
    assert int(across_reset.written[0]) == 7


def test_no_n_step_window_crosses_the_reset(across_reset):
    # Slots 2 and 3 would need frame 20 (the next episode) inside their 2-step window.
    assert valid_slots(across_reset) == {0, 1, 4}


def test_stacks_and_returns_match_the_hand_computed_episode(across_reset):
    assert transition(across_reset, 0, 0) == {
        "obs": [10, 10, 10], "camera": [10, 10, 10], "contact": False, "action": 1.0,
        "reward": 1 + 0.5 * 2, "discount": 0.25, "next_obs": [10, 11, 12],
    }
    # The last transition of episode A bootstraps from its final frame 13, not from 20.
    assert transition(across_reset, 0, 1) == {
        "obs": [10, 10, 11], "camera": [10, 10, 11], "contact": False, "action": 2.0,
        "reward": 2 + 0.5 * 3, "discount": 0.25, "next_obs": [11, 12, 13],
    }
    # Episode B's stack repeats its first frame 20 and never reaches back into episode A.
    assert transition(across_reset, 0, 4) == {
        "obs": [20, 20, 20], "camera": [20, 20, 20], "contact": False, "action": 4.0,
        "reward": 4 + 0.5 * 5, "discount": 0.25, "next_obs": [20, 21, 22],
    }


def test_replay_stacks_equal_the_stacks_the_agent_acted_on(across_reset):
    stack = frame_stack.init(frame([10]), 3)
    acted = [frame_stack.stack_frames(stack)]
    for next_id, _, _, done, _ in EPISODE_A + EPISODE_B:
        stack = frame_stack.push(stack, frame([next_id]), jnp.array([done]))
        acted.append(frame_stack.stack_frames(stack))
    slots = jnp.array([0, 1, 2, 4, 5, 6])  # the frames acted on (slot 3 holds A's final frame)
    stored = replay.gather(across_reset, jnp.zeros_like(slots), slots)["obs"]
    for i, obs in enumerate(acted):
        for key, value in obs.items():
            np.testing.assert_array_equal(stored[key][i], value[0])


@pytest.fixture(scope="module")
def wrapped(across_reset, jit_add):
    # Frames 23..26 go to logical slots 7..10, i.e. physical 7, 0, 1, 2: the ring wraps.
    return run_steps(across_reset, jit_add, [[(v, v - 17, v - 17, False, v)] for v in (23, 24, 25, 26)])


def test_wrap_around_keeps_the_last_capacity_minus_one_frames(wrapped):
    # Physical slot 3 (logical 11) is the scratch slot; logical 3 (frame 13) is overwritten.
    np.testing.assert_array_equal(np.asarray(wrapped.frames["proprio"][0, :, 0])[[4, 5, 6, 7, 0, 1, 2]], [20, 21, 22, 23, 24, 25, 26])
    assert valid_slots(wrapped) == {4, 5, 6, 7, 0}


def test_stacks_and_returns_across_the_wrap_around(wrapped):
    assert transition(wrapped, 0, 7) == {
        "obs": [21, 22, 23], "camera": [21, 22, 23], "contact": True, "action": 7.0,
        "reward": 7 + 0.5 * 8, "discount": 0.25, "next_obs": [23, 24, 25],
    }
    assert transition(wrapped, 0, 0) == {
        "obs": [22, 23, 24], "camera": [22, 23, 24], "contact": True, "action": 8.0,
        "reward": 8 + 0.5 * 9, "discount": 0.25, "next_obs": [24, 25, 26],
    }


def test_stacks_never_reach_overwritten_frames(wrapped, jit_add):
    # Two more frames evict logical 4 and 5 (frames 20, 21): starts at logical 6 and 7 would
    # need them for their stacks, so the oldest start is logical 8 (physical 0).
    buffer = run_steps(wrapped, jit_add, [[(v, v - 17, v - 17, False, v)] for v in (27, 28)])
    assert valid_slots(buffer) == {0, 1, 2}
    assert transition(buffer, 0, 0)["obs"] == [22, 23, 24]


def reference_transitions(episodes, written, capacity, stack, nstep, gamma):
    """Every valid transition by DrQ-v2's episode rule, from per-env episode lists.

    episodes[env]: list of (first_logical_slot, frames, actions, rewards) with len(frames) =
    len(actions) + 1. A transition is valid when its whole window is still in the ring.
    """
    out = {}
    for env, env_episodes in enumerate(episodes):
        oldest = max(0, written[env] - (capacity - 1))
        for start, frames, actions, rewards in env_episodes:
            for t in range(len(actions) - nstep + 1):
                stack_first = max(0, t - stack + 1)
                if start + stack_first < oldest:
                    continue
                out[(env, (start + t) % capacity)] = {
                    "obs": [frames[max(0, t - k)] for k in reversed(range(stack))],
                    "action": actions[t],
                    "reward": sum(gamma**i * rewards[t + i] for i in range(nstep)),
                    "next_obs": [frames[max(0, t + nstep - k)] for k in reversed(range(stack))],
                }
    return out


@pytest.mark.parametrize("stack, nstep", [(3, 3), (3, 1), (1, 2)])  # DrQ-v2, DrTD3, no stacking
def test_parallel_envs_with_different_episode_lengths_match_the_episode_reference(jit_add, stack, nstep):
    capacity, gamma = 13, 0.9
    lengths = [[4, 3, 5, 6, 2, 7, 9], [6, 5, 3, 4, 5, 3, 9]]  # each ring wraps twice
    buffer = replay.init(SPEC, 1, num_envs=2, capacity=2 * capacity, frame_stack=stack, nstep=nstep, discount=gamma)
    rng = np.random.default_rng(0)
    next_id = [10, 130]  # frame ids, kept below 256 for the uint8 camera
    episodes = [[], []]
    written = [0, 0]
    current = [None, None]
    buffer = replay.add_first(buffer, frame(next_id))
    for env in range(2):
        current[env] = (0, [next_id[env]], [], [])
        written[env] = 1
    steps_left = [lengths[0].pop(0), lengths[1].pop(0)]
    for _ in range(26):
        call = []
        for env in range(2):
            action, reward = float(rng.integers(-9, 9)), float(rng.integers(0, 9))
            next_id[env] += 1
            steps_left[env] -= 1
            _, frames, actions, rewards = current[env]
            frames.append(next_id[env])
            actions.append(action)
            rewards.append(reward)
            written[env] += 1
            done = steps_left[env] == 0
            final = next_id[env]
            if done:
                episodes[env].append(current[env])
                next_id[env] += 10
                current[env] = (written[env], [next_id[env]], [], [])
                written[env] += 1
                steps_left[env] = lengths[env].pop(0)
            call.append((next_id[env], action, reward, done, final))
        buffer = run_steps(buffer, jit_add, [call])
    episodes = [e + [c] for e, c in zip(episodes, current)]
    assert np.asarray(buffer.written).tolist() == written

    expected = reference_transitions(episodes, written, capacity, stack, nstep, gamma)
    valid = np.asarray(replay.valid_starts(buffer))
    assert {(int(e), int(s)) for e, s in zip(*np.nonzero(valid))} == set(expected)
    for (env, slot), want in expected.items():
        got = transition(buffer, env, slot)
        assert (got["obs"], got["action"], got["next_obs"]) == (want["obs"], want["action"], want["next_obs"])
        assert got["reward"] == pytest.approx(want["reward"], rel=1e-6)
        assert got["discount"] == pytest.approx(gamma**nstep, rel=1e-6)


def test_sample_draws_uniformly_from_the_valid_transitions(wrapped):
    batch = jax.jit(replay.sample, static_argnames="batch_size")(wrapped, jax.random.key(0), batch_size=5000)
    last_obs = np.asarray(batch["obs"]["proprio"][:, -1])
    # Valid starts hold frames 20, 21, 22, 23, 24 (slots 4, 5, 6, 7, 0).
    values, counts = np.unique(last_obs, return_counts=True)
    assert values.tolist() == [20, 21, 22, 23, 24]
    assert counts.min() > 900 and counts.max() < 1100
    np.testing.assert_array_equal(np.asarray(batch["next_obs"]["proprio"][:, -1]), last_obs + 2)


def test_bytes_per_transition_counts_a_single_frame():
    spec = {
        "camera": jax.ShapeDtypeStruct((84, 84, 3), jnp.uint8),
        "tactile": jax.ShapeDtypeStruct((84, 84, 1), jnp.uint8),
        "proprio": jax.ShapeDtypeStruct((14,), jnp.float32),
        "contact": jax.ShapeDtypeStruct((), jnp.bool_),
    }
    frame_bytes = 84 * 84 * 3 + 84 * 84 + 14 * 4 + 1
    assert replay.bytes_per_transition(spec, 7) == frame_bytes + 7 * 4 + 4 + 1
    buffer = jax.eval_shape(lambda: replay.init(spec, 7, num_envs=4, capacity=1000))
    per_slot = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(buffer)) - 4 * 4  # minus written[N]
    assert per_slot == 1000 * replay.bytes_per_transition(spec, 7)


def test_a_resized_ring_samples_what_a_ring_of_that_size_does(jit_add):
    # Two envs with different episode lengths, 9 steps: 12 and 11 slots written, so a 16-slot
    # ring, a 13-slot one resized to 16 (grown) and a 24-slot one resized to 16 (shrunk) agree.
    steps = [[(100 + t, t, t, t % 4 == 3, 90 + t), (200 + t, -t, 2 * t, t % 5 == 4, 190 + t)] for t in range(9)]

    def ring(slots):
        buffer = replay.init(SPEC, 1, num_envs=2, capacity=2 * slots, frame_stack=3, nstep=2, discount=GAMMA)
        return run_steps(replay.add_first(buffer, frame([10, 20])), jit_add, steps)

    want = ring(16)
    assert np.asarray(want.written).tolist() == [12, 11]
    for got in (replay.resize(ring(13), 16), replay.resize(ring(24), 16)):
        assert got.capacity_per_env == 16
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(replay.valid_starts(got)), np.asarray(replay.valid_starts(want)))
        key = jax.random.key(3)
        for a, b in zip(jax.tree.leaves(replay.sample(got, key, 64)), jax.tree.leaves(replay.sample(want, key, 64))):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
