"""`vtjax.agents.conv.conv2d`: lax's values and gradients, on XLA CPU's fast path inside loops."""

import collections
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vtjax.agents.conv import conv2d
from vtjax.agents.networks import Encoder

DN = ("NHWC", "HWIO", "NHWC")
CANONICAL = "b01f_01io->b01f"  # the only form XLA CPU runs through its Eigen convolution


def _loss(conv, stride, padding="VALID"):
    def loss(x, w):
        y = conv(x, w, (stride, stride), padding, dimension_numbers=DN)
        return jnp.sum(jnp.sin(y) * y)  # a non-trivial cotangent
    return loss


@pytest.mark.parametrize("stride,size", [(1, 9), (2, 9), (2, 10), (2, 84)])
def test_values_and_gradients_equal_lax(stride, size):
    kx, kw = jax.random.split(jax.random.key(0))
    x = jax.random.normal(kx, (3, size, size, 5))
    w = jax.random.normal(kw, (3, 3, 5, 4)) * 0.3
    np.testing.assert_array_equal(
        conv2d(x, w, (stride, stride), "VALID", dimension_numbers=DN),
        jax.lax.conv_general_dilated(x, w, (stride, stride), "VALID", dimension_numbers=DN))
    ours = jax.grad(_loss(conv2d, stride), argnums=(0, 1))(x, w)
    ref = jax.grad(_loss(jax.lax.conv_general_dilated, stride), argnums=(0, 1))(x, w)
    for name, a, b in zip(("dx", "dw"), ours, ref):
        assert a.shape == b.shape, name
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5 * float(jnp.max(jnp.abs(b))), err_msg=name)


def test_unsupported_arguments_fall_back_to_lax():
    x = jax.random.normal(jax.random.key(1), (2, 8, 8, 3))
    w = jax.random.normal(jax.random.key(2), (3, 3, 3, 4))
    for kwargs in ({"padding": "SAME"}, {"padding": "VALID", "rhs_dilation": (2, 2)}):
        padding = kwargs.pop("padding")
        f = _loss(lambda *a, **k: conv2d(*a, **k, **kwargs), 1, padding)
        g = _loss(lambda *a, **k: jax.lax.conv_general_dilated(*a, **k, **kwargs), 1, padding)
        np.testing.assert_allclose(jax.grad(f, argnums=1)(x, w), jax.grad(g, argnums=1)(x, w), rtol=1e-6)


def _conv_forms(fn, *args) -> collections.Counter:
    text = jax.jit(fn).lower(*args).compile().as_text()
    return collections.Counter(re.findall(r"convolution\(.*?dim_labels=([a-z0-9_>-]+)", text))


def _in_scan(grad_fn):
    def run(x, w):
        return jax.lax.scan(lambda c, _: (c, grad_fn(x, c)), w, None, length=2)[1]
    return run


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="XLA CPU's convolution forms")
def test_gradient_in_a_scan_stays_canonical_on_cpu():
    x = jnp.ones((4, 11, 11, 6))
    w = jnp.ones((3, 3, 6, 8))
    for stride in (1, 2):
        ours = _conv_forms(_in_scan(jax.grad(_loss(conv2d, stride), argnums=(0, 1))), x, w)
        assert set(ours) == {CANONICAL} and sum(ours.values()) == 3, (stride, ours)
        # The check can fail: lax's own gradient, in the same scan, leaves non-canonical forms.
        theirs = _conv_forms(_in_scan(jax.grad(_loss(jax.lax.conv_general_dilated, stride), argnums=(0, 1))), x, w)
        assert set(theirs) - {CANONICAL}, (stride, theirs)


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="XLA CPU's convolution forms")
def test_encoder_gradient_in_a_scan_stays_canonical_on_cpu():
    encoder = Encoder()
    images = jnp.zeros((2, 24, 24, 9), jnp.uint8)
    params = encoder.init(jax.random.key(0), images)

    def run(params):
        def body(p, _):
            g = jax.grad(lambda q: jnp.sum(encoder.apply(q, images) ** 2))(p)
            return jax.tree.map(lambda a, b: a - 1e-3 * b, p, g), None
        return jax.lax.scan(body, params, None, length=2)[0]

    forms = _conv_forms(run, params)
    # 4 forward convolutions, 4 weight gradients, 3 input gradients (none for the images).
    assert forms == {CANONICAL: 11}, forms


def _stablehlo_convs(fn, platform, *args) -> collections.Counter:
    text = jax.jit(fn).trace(*args).lower(lowering_platforms=(platform,)).as_text()
    return collections.Counter(re.findall(r"stablehlo\.convolution.*?dim_numbers = (\[[^\]]*\]x\[[^\]]*\]->\[[^\]]*\])", text))


def test_the_branch_follows_the_platform_compiled_for_not_the_default_backend():
    # Lowered here (a CPU machine) for a GPU, conv2d's gradient in a scan is lax's own: the same
    # convolutions in the same forms. Lowered for CPU it is the loop-safe one, which differs.
    x = jnp.ones((4, 11, 11, 6))
    w = jnp.ones((3, 3, 6, 8))
    ours = _in_scan(jax.grad(_loss(conv2d, 2), argnums=(0, 1)))
    theirs = _in_scan(jax.grad(_loss(jax.lax.conv_general_dilated, 2), argnums=(0, 1)))
    on_gpu = _stablehlo_convs(ours, "cuda", x, w)
    assert on_gpu == _stablehlo_convs(theirs, "cuda", x, w) and sum(on_gpu.values()) == 3, on_gpu
    assert _stablehlo_convs(ours, "cpu", x, w) != _stablehlo_convs(theirs, "cpu", x, w)
