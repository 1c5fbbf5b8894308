import jax.numpy as jnp
import numpy as np

from vtjax.agents import frame_stack


def frame(value, contact=False, n=1):
    """A frame whose every field holds `value` (camera 2x2 RGB, proprio of 2)."""
    return {
        "camera": jnp.full((n, 2, 2, 3), value, jnp.uint8),
        "proprio": jnp.full((n, 2), value, jnp.float32),
        "contact": jnp.full((n,), contact),
    }


def test_stack_puts_frames_oldest_first_on_the_channel_axis():
    frames = {
        "camera": jnp.stack([jnp.full((2, 2, 3), v, jnp.uint8) for v in (1, 2, 3)])[None],
        "proprio": jnp.array([[[1.0, 10.0], [2.0, 20.0], [3.0, 30.0]]]),
        "contact": jnp.array([[False, True, False]]),
    }
    obs = frame_stack.stack_frames(frames)
    assert obs["camera"].shape == (1, 2, 2, 9)
    np.testing.assert_array_equal(obs["camera"][0, 0, 0], [1, 1, 1, 2, 2, 2, 3, 3, 3])
    np.testing.assert_array_equal(obs["proprio"][0], [1, 10, 2, 20, 3, 30])
    np.testing.assert_array_equal(obs["contact"], [True])  # any frame of the stack in contact


def test_init_repeats_the_first_frame():
    obs = frame_stack.stack_frames(frame_stack.init(frame(5), 3))
    np.testing.assert_array_equal(obs["proprio"][0], [5] * 6)


def test_push_drops_the_oldest_frame_and_restarts_at_an_episode_start():
    stack = frame_stack.init(frame(1, n=2), 3)
    stack = frame_stack.push(stack, frame(2, n=2), jnp.array([False, False]))
    stack = frame_stack.push(stack, frame(3, n=2), jnp.array([False, True]))
    stack = frame_stack.push(stack, frame(4, n=2), jnp.array([False, False]))
    proprio = frame_stack.stack_frames(stack)["proprio"][:, ::2]
    np.testing.assert_array_equal(proprio, [[2, 3, 4], [3, 3, 4]])
