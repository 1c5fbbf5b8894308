"""A 2-D convolution whose gradient stays on XLA CPU's fast convolution path inside loops.

Why: XLA CPU runs a convolution through its Eigen kernel only in the canonical form
(input ``b01f``, kernel ``01io``, output ``b01f``: NHWC / HWIO / NHWC). Outside a loop, XLA
rewrites the transposed convolutions of a gradient into that form. Inside a ``while`` loop
(``lax.scan``, ``fori_loop``: every training chunk) jaxlib 0.10.2 leaves the weight gradient
as ``f01b_i01o->01bf`` and the input gradient as ``b01f_01oi->b01f``, which it emits as naive
loops, so a DrQ-v2 update in a scan runs for minutes (BENCHMARKS.md, "Convolution gradients
inside loops").

`conv2d` computes the same forward convolution and writes both gradients as canonical
convolutions of explicitly transposed operands (the weight gradient as a convolution over the
batch axis, the input gradient as a full convolution with the flipped kernel), so they stay
fast inside loops. Values equal `lax.conv_general_dilated`'s
own gradient (tested). Compiled for any other platform (GPU: cuDNN) `conv2d` is
`lax.conv_general_dilated` with its own gradient, unchanged; the choice follows the platform a
computation is compiled for (`lax.platform_dependent`), not the default backend.

Its signature is `lax.conv_general_dilated`'s, so flax takes it as
``nn.Conv(..., conv_general_dilated=conv2d)``; anything but NHWC/HWIO, zero padding and no
dilation or groups goes to `lax.conv_general_dilated` unchanged.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import lax

_DN = ("NHWC", "HWIO", "NHWC")


def _valid(padding) -> bool:
    if isinstance(padding, str):
        return padding.upper() == "VALID"
    return all(tuple(p) == (0, 0) for p in padding)


def _ones(values) -> bool:
    return values is None or all(v == 1 for v in values)


def conv2d(lhs, rhs, window_strides, padding, lhs_dilation=None, rhs_dilation=None,
           dimension_numbers=None, feature_group_count=1, batch_group_count=1, precision=None,
           preferred_element_type=None):
    """`lax.conv_general_dilated` with a loop-safe gradient on CPU (see the module docstring)."""
    plain = functools.partial(
        lax.conv_general_dilated, window_strides=window_strides, padding=padding, lhs_dilation=lhs_dilation,
        rhs_dilation=rhs_dilation, dimension_numbers=dimension_numbers,
        feature_group_count=feature_group_count, batch_group_count=batch_group_count,
        precision=precision, preferred_element_type=preferred_element_type)
    if lhs.ndim != 4 or rhs.ndim != 4:
        return plain(lhs, rhs)
    nhwc = lax.conv_dimension_numbers(lhs.shape, rhs.shape, _DN)
    given = lax.conv_dimension_numbers(lhs.shape, rhs.shape, dimension_numbers or _DN)
    if (given != nhwc or not _valid(padding) or not _ones(lhs_dilation) or not _ones(rhs_dilation)
            or feature_group_count != 1 or batch_group_count != 1 or preferred_element_type is not None):
        return plain(lhs, rhs)
    # The branch is picked when the computation is lowered, for the platform it is compiled for
    # (not jax.default_backend()): a CPU computation on a GPU machine still gets the loop-safe
    # gradient, and a GPU one keeps lax's convolution and gradient.
    loop_safe = functools.partial(_conv, tuple(int(s) for s in window_strides), precision)
    return lax.platform_dependent(lhs, rhs, cpu=loop_safe, default=plain)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1))
def _conv(strides, precision, x, w):
    return lax.conv_general_dilated(x, w, strides, "VALID", dimension_numbers=_DN, precision=precision)


def _conv_fwd(strides, precision, x, w):
    return _conv(strides, precision, x, w), (x, w)


def _conv_bwd(strides, precision, residuals, dy):
    x, w = residuals
    (sh, sw), (kh, kw) = strides, w.shape[:2]
    # Weight gradient: dw[i, j, c, o] = sum_{b,y,x} x[b, i + sh*y, j + sw*x, c] dy[b, y, x, o],
    # a convolution of x (channels as batch, batch as features) with dy as a dilated kernel.
    dw = lax.conv_general_dilated(jnp.transpose(x, (3, 1, 2, 0)), jnp.transpose(dy, (1, 2, 0, 3)),
                                  (1, 1), "VALID", rhs_dilation=(sh, sw), dimension_numbers=_DN,
                                  precision=precision)
    dw = jnp.transpose(dw[:, :kh, :kw, :], (1, 2, 0, 3))
    # Input gradient: the full convolution of dy (dilated by the stride) with the flipped kernel;
    # the rows and columns of x that no window reached get zero (the extra high padding).
    rest_h = (x.shape[1] - kh) % sh
    rest_w = (x.shape[2] - kw) % sw
    flipped = jnp.transpose(w[::-1, ::-1], (0, 1, 3, 2))
    dx = lax.conv_general_dilated(dy, flipped, (1, 1), [(kh - 1, kh - 1 + rest_h), (kw - 1, kw - 1 + rest_w)],
                                  lhs_dilation=(sh, sw), dimension_numbers=_DN, precision=precision)
    return dx.astype(x.dtype), dw.astype(w.dtype)


_conv.defvjp(_conv_fwd, _conv_bwd)
