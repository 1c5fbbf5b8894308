import itertools

import jax
import jax.numpy as jnp
import numpy as np

from vtjax.agents.augment import camera_dropout, random_shift

PAD = 4


def numpy_shift(image, dy, dx, pad=PAD):
    """The straightforward reference: replicate-pad, crop at offset (dy, dx) in [-pad, pad]."""
    h, w = image.shape[:2]
    padded = np.pad(image, ((pad, pad), (pad, pad), (0, 0)), mode="edge")
    return padded[pad + dy : pad + dy + h, pad + dx : pad + dx + w]


def numpy_drqv2_grid_sample(image, dy, dx, pad=PAD):
    """DrQ-v2's RandomShiftsAug written out: bilinear grid_sample (align_corners=False, zero
    padding) of the replicate-padded image on DrQ-v2's base grid plus the shift."""
    h = image.shape[0]
    padded = np.pad(image.astype(np.float64), ((pad, pad), (pad, pad), (0, 0)), mode="edge")
    size = h + 2 * pad
    eps = 1.0 / size
    arange = np.linspace(-1.0 + eps, 1.0 - eps, size)[:h]
    gx = arange[None, :] + (dx + pad) * 2.0 / size
    gy = arange[:, None] + (dy + pad) * 2.0 / size
    ix, iy = ((gx + 1) * size - 1) / 2, ((gy + 1) * size - 1) / 2
    ix, iy = np.broadcast_to(ix, (h, h)), np.broadcast_to(iy, (h, h))
    x0, y0 = np.floor(ix).astype(int), np.floor(iy).astype(int)
    out = np.zeros(image.shape)
    for yy, xx in itertools.product((0, 1), (0, 1)):
        x, y = x0 + xx, y0 + yy
        weight = (1 - np.abs(ix - x)) * (1 - np.abs(iy - y))
        inside = (x >= 0) & (x < size) & (y >= 0) & (y < size)
        out += np.where(inside, weight, 0.0)[..., None] * padded[np.clip(y, 0, size - 1), np.clip(x, 0, size - 1)]
    return out


def test_random_shift_is_an_integer_shift_of_the_replicate_padded_image_for_all_channels():
    images = np.asarray(jax.random.randint(jax.random.key(0), (16, 12, 12, 6), 0, 256), np.uint8)
    shifted = np.asarray(random_shift(jax.random.key(1), jnp.asarray(images)))
    assert shifted.dtype == np.uint8 and shifted.shape == images.shape
    for image, out in zip(images, shifted):
        matches = [
            (dy, dx) for dy in range(-PAD, PAD + 1) for dx in range(-PAD, PAD + 1)
            if np.array_equal(out, numpy_shift(image, dy, dx))
        ]
        assert len(matches) == 1


def test_integer_crop_equals_drqv2_grid_sample():
    image = np.asarray(jax.random.randint(jax.random.key(2), (10, 10, 3), 0, 256), np.uint8)
    for dy, dx in [(-4, -4), (-4, 3), (0, 0), (2, -1), (4, 4)]:
        np.testing.assert_allclose(numpy_drqv2_grid_sample(image, dy, dx), numpy_shift(image, dy, dx), atol=1e-9)


def test_shifts_are_independent_per_sample_and_uniform_over_the_81_offsets():
    image = (9 * np.arange(9)[:, None] + np.arange(9)[None, :]).astype(np.uint8)[..., None]
    batch = jnp.broadcast_to(jnp.asarray(image), (4000, 9, 9, 1))
    centre = np.asarray(random_shift(jax.random.key(3), batch))[:, 4, 4, 0]  # = image[4 + dy, 4 + dx]
    counts = np.bincount(centre, minlength=81)
    assert counts.shape == (81,) and counts.min() >= 20 and counts.max() <= 90  # mean 49.4


def test_camera_dropout_zeroes_whole_samples_at_rate_p():
    camera = jnp.full((4000, 2, 2, 3), 7, jnp.uint8)
    dropped = np.asarray(camera_dropout(jax.random.key(4), camera, 0.3))
    zeroed = np.all(dropped == 0, axis=(1, 2, 3))
    assert np.all(zeroed | np.all(dropped == 7, axis=(1, 2, 3)))
    assert abs(zeroed.mean() - 0.3) < 0.03


def test_camera_dropout_with_p_zero_keeps_the_camera():
    camera = jnp.full((64, 2, 2, 3), 7, jnp.uint8)
    np.testing.assert_array_equal(camera_dropout(jax.random.key(5), camera, 0.0), camera)
