"""The synthesizer's linear maps, each in a plain form (the reference, in tests) and a fast
one for XLA's CPU backend: small-channel convolutions as fused shifted multiply-adds with
their own VJPs, transposed convolutions as sub-pixel or phase-stacked convolutions, and the
1x1-spatial bottleneck layers as dense matrix products. Same parameters, same function
(tests/test_synthesizer.py); timings in benchmarks/bench_synth_layers.py. Layout NHWC, weights
HWIO. The custom VJPs serve reverse mode; ``Autodiff.FORWARD`` builds the same forms without
them, for forward mode.
"""

from __future__ import annotations

import enum
import functools

import jax
import jax.numpy as jnp

from jaxpix.errors import as_enum

# Below this many channel products (in x out) a convolution runs as unrolled shifted
# multiply-adds that XLA fuses into one pass over the image: XLA's CPU convolution is 3-4x
# slower at 2-4 channels (the full-resolution first and last layers, half the default
# network's forward time; benchmarks/bench_synth_layers.py). At 32 products and more the
# unrolled form is slower than XLA's.
SMALL_CONV = 16
# From this input size up, a transposed convolution runs phase-stacked, below it sub-pixel.
PHASES_FROM = 16
# From this many output pixels (and 4 output channels) up, a stride-1 layer's kernel
# cotangent is one matrix product per tap instead of XLA's convolution VJP.
TAPS_GRAD_FROM = 256


class Autodiff(enum.StrEnum):
    """The automatic differentiation the fast forms are built for (the value is the same).

    ``reverse`` (the default): the fast forms carry their own VJPs, fast backward passes for
    ``grad`` and ``vjp``; JAX refuses ``jvp`` through them. ``forward``: the same forms with
    JAX's own derivatives, for ``jvp`` and ``jacfwd``: a gain of a few parameters tuned in
    forward mode costs one tangent pass per parameter, no backward sweep and no stored
    frames (reverse mode works too, slower)."""

    REVERSE = "reverse"
    FORWARD = "forward"


def _xla_conv(x, w, stride: int, pads):
    return jax.lax.conv_general_dilated(
        x, w, (stride, stride), pads, dimension_numbers=("NHWC", "HWIO", "NHWC")
    )


def _taps_conv(x, w, stride: int, pads):
    """The same cross-correlation as ``_xla_conv``, as a sum over kernel taps and input
    channels of strided input slices times scalar weights."""
    kh, kw, cin, _ = w.shape
    (plo, phi), (qlo, qhi) = pads
    xp = jnp.pad(x, ((0, 0), (plo, phi), (qlo, qhi), (0, 0)))
    ho = (xp.shape[1] - kh) // stride + 1
    wo = (xp.shape[2] - kw) // stride + 1
    out = 0.0
    for i in range(kh):
        for j in range(kw):
            patch = xp[
                :, i : i + stride * (ho - 1) + 1 : stride, j : j + stride * (wo - 1) + 1 : stride
            ]
            for c in range(cin):
                out = out + patch[..., c : c + 1] * w[i, j, c]
    return out


def _input_grad(x, g, w, pads):
    """The input cotangent of a stride-1 cross-correlation: the same kind of correlation of
    ``g`` with the kernel flipped and its in and out swapped, in HWIO, so it takes the same
    fast path as a forward layer (XLA's own VJP runs it with the kernel as OIHW, a slow
    CPU convolution: 30-60 ms per closed-loop frame's transposed layer at batch 64)."""
    kh, kw = w.shape[:2]
    (plo, phi), (qlo, qhi) = pads
    back = ((kh - 1 - plo, kh - 1 - phi), (kw - 1 - qlo, kw - 1 - qhi))
    if min(min(p) for p in back) < 0:  # padded wider than the kernel: XLA's own VJP
        return jax.vjp(lambda a: _xla_conv(a, w, 1, pads), x)[1](g)[0]
    return conv2d(g, jnp.swapaxes(w[::-1, ::-1], 2, 3), 1, back)


def _kernel_grad_taps(x, g, w, pads):
    """The kernel cotangent of a stride-1 cross-correlation (pads >= 0): at each kernel tap,
    the input window (N H W, in) transposed times ``g`` (N H W, out), one matrix product per
    tap."""
    kh, kw, cin, cout = w.shape
    ho, wo = g.shape[1:3]
    xp = jnp.pad(x, ((0, 0), *pads, (0, 0)))
    g2 = g.reshape(-1, cout)
    taps = [[xp[:, i : i + ho, j : j + wo].reshape(-1, cin).T @ g2 for j in range(kw)]
            for i in range(kh)]  # fmt: skip
    return jnp.stack([jnp.stack(row) for row in taps]).astype(w.dtype)


def _kernel_grad(x, g, w, pads):
    """The kernel cotangent of a stride-1 cross-correlation. XLA's own VJP runs it as a
    convolution over the batch and the image, which its CPU backend does slowly at high
    resolution and few channels; from ``TAPS_GRAD_FROM`` output pixels and 4 output channels
    it is ``_kernel_grad_taps`` instead: 0.4-0.6x XLA's time at the first layer and at the
    16 x 16 transposed layer, level at the 32 x 32 one; at the head's 2 channels the per-tap
    form is 2-2.5x slower than XLA's (``benchmarks/bench_synth_layers.py``)."""
    cout = w.shape[-1]
    ho, wo = g.shape[1:3]
    if cout < 4 or ho * wo < TAPS_GRAD_FROM or min(min(p) for p in pads) < 0:
        return jax.vjp(lambda k: _xla_conv(x, k, 1, pads), w)[1](g)[0]
    return _kernel_grad_taps(x, g, w, pads)


def _conv_vjp(x, w, stride, pads, g):
    """Both cotangents of ``_xla_conv(x, w, stride, pads)``: at stride 1 the input's through
    ``_input_grad`` and the kernel's through ``_kernel_grad``, else XLA's (the kernel's is
    dropped by XLA where nothing asks for it, as for a gain tuned through a fixed network)."""
    if stride != 1:
        return jax.vjp(lambda a, b: _xla_conv(a, b, stride, pads), x, w)[1](g)
    return _input_grad(x, g, w, pads), _kernel_grad(x, g, w, pads)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def _small_conv(x, w, stride, pads):
    # each of the kh x kw x cin taps reads x: computed once, not once per tap
    return _taps_conv(materialize(x), w, stride, pads)


def _small_conv_fwd(x, w, stride, pads):
    return _small_conv(x, w, stride, pads), (x, w)


def _small_conv_bwd(stride, pads, res, g):
    # the same linear map, so its VJP is a convolution VJP (the unrolled form's own backward
    # pass is a hundred separate reductions, several times slower)
    return _conv_vjp(*res, stride, pads, g)


_small_conv.defvjp(_small_conv_fwd, _small_conv_bwd)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def _conv_s1(x, w, pads):
    return _xla_conv(x, w, 1, pads)


def _conv_s1_fwd(x, w, pads):
    return _conv_s1(x, w, pads), (x, w)


def _conv_s1_bwd(pads, res, g):
    return _conv_vjp(*res, 1, pads, g)


_conv_s1.defvjp(_conv_s1_fwd, _conv_s1_bwd)


def conv2d(x, w, stride: int, pads, fast: bool = True, autodiff: Autodiff = Autodiff.REVERSE):
    """Cross-correlation, NHWC, weights (kh, kw, in, out), ``pads`` ((top, bottom), (left,
    right)); with ``fast``, few channels take the fused multiply-add form, and (for
    ``Autodiff.REVERSE``) stride-1 layers back-propagate through a forward-layout
    convolution (``_input_grad``)."""
    pads = tuple((int(a), int(b)) for a, b in pads)
    reverse = as_enum(Autodiff, autodiff, "autodiff mode") is Autodiff.REVERSE
    if fast and w.shape[2] * w.shape[3] <= SMALL_CONV:
        if not reverse:
            return _taps_conv(materialize(x), w, stride, pads)
        return _small_conv(x, w, stride, pads)
    if fast and stride == 1 and reverse:
        return _conv_s1(x, w, pads)
    return _xla_conv(x, w, stride, pads)


def conv(x, w, b, stride: int, padding: int, fast: bool = True,
         autodiff: Autodiff = Autodiff.REVERSE):  # fmt: skip
    """Cross-correlation, NHWC, weights (kh, kw, in, out) (PyTorch Conv2d semantics)."""
    # the fast backward form gives a (2 h, 2 w) cotangent for an (h, w) output: even sizes only
    h, w_ = x.shape[1], x.shape[2]
    even = h >= 4 and w_ >= 4 and h % 2 == 0 and w_ % 2 == 0
    down = stride == 2 and padding == 1 and w.shape[:2] == (4, 4) and even
    if fast and down and as_enum(Autodiff, autodiff, "autodiff mode") is Autodiff.REVERSE:
        return _down_conv(x, w) + b
    return conv2d(x, w, stride, [(padding, padding)] * 2, fast, autodiff) + b


@jax.custom_vjp
def _down_conv(x, w):
    """The encoder's stride-2, kernel-4, padding-1 convolution (even input sizes)."""
    return _xla_conv(x, w, 2, ((1, 1), (1, 1)))


def _down_conv_fwd(x, w):
    return _down_conv(x, w), (x, w)


def _down_conv_bwd(res, g):
    # The input cotangent of this convolution is the transposed convolution of g with the
    # same kernel, in and out swapped: XLA runs it as a slow dilated convolution, the
    # phase-stacked and sub-pixel forms run it fast. The kernel's cotangent stays XLA's.
    x, w = res
    wt = jnp.swapaxes(w, 2, 3)
    gx = conv_transpose_fast(g, wt, jnp.zeros((), g.dtype))
    gw = jax.vjp(lambda k: _xla_conv(x, k, 2, ((1, 1), (1, 1))), w)[1](g)[0]
    return gx, gw


_down_conv.defvjp(_down_conv_fwd, _down_conv_bwd)


def conv_transpose_plain(x, w, b):
    """PyTorch ConvTranspose2d(kernel 4, stride 2, padding 1), NHWC, weights (4, 4, in, out):
    out[2i - 1 + k] += x[i] w[k]. As a convolution of the 2x-dilated input with the flipped
    kernel (the textbook form XLA runs as ConvTranspose)."""
    y = jax.lax.conv_general_dilated(
        x,
        w[::-1, ::-1],
        (1, 1),
        [(2, 2), (2, 2)],
        lhs_dilation=(2, 2),
        dimension_numbers=("NHWC", "HWIO", "NHWC"),
    )
    return y + b


def conv_transpose_subpixel(x, w, b, autodiff: Autodiff = Autodiff.REVERSE):
    """The same map as ``conv_transpose_plain`` as four 2 x 2 convolutions, one per output
    phase. Output row 2m takes input rows m-1, m with kernel rows 3, 1; row 2m+1 takes rows
    m, m+1 with kernel rows 2, 0 (likewise for columns)."""
    n, h, wd, _ = x.shape
    taps = {0: ((3, 1), (1, 0)), 1: ((2, 0), (0, 1))}  # phase -> (kernel taps, (pad lo, hi))
    phases = []
    for py in (0, 1):
        row = []
        for px in (0, 1):
            (ky, pad_y), (kx, pad_x) = taps[py], taps[px]
            k = w[jnp.array(ky)][:, jnp.array(kx)]  # (2, 2, in, out)
            y = conv2d(x, k, 1, [pad_y, pad_x], True, autodiff)
            row.append(y)
        phases.append(row)
    # interleave: out[:, 2m + py, 2l + px] = phases[py][px][:, m, l]
    y = jnp.stack([jnp.stack(r, axis=3) for r in phases], axis=2)  # (n, h, 2, w, 2, c)
    return y.reshape(n, 2 * h, 2 * wd, -1) + b


def conv_transpose_phases(x, w, b, autodiff: Autodiff = Autodiff.REVERSE):
    """The same map as ``conv_transpose_plain`` as one 3 x 3 convolution with four output
    phases stacked along the channels, then depth-to-space: one XLA convolution with 4x the
    output channels, faster than the four 2 x 2 ones at high resolution (an input of 16 x 16
    and more at batch 64; ``benchmarks/bench_synth_layers.py``). Window offset 0, 1, 2 is
    input row m - 1, m, m + 1; phase 0 takes offsets 0, 1 with kernel rows 3, 1, phase 1
    offsets 1, 2 with kernel rows 2, 0."""
    n, h, wd, cin = x.shape
    cout = w.shape[-1]
    taps = {0: {0: 3, 1: 1}, 1: {1: 2, 2: 0}}
    zero = jnp.zeros((cin, cout), w.dtype)
    rows = []
    for a in range(3):
        cols = []
        for c in range(3):
            blocks = [w[taps[py][a], taps[px][c]] if a in taps[py] and c in taps[px] else zero
                      for py in (0, 1) for px in (0, 1)]  # fmt: skip
            cols.append(jnp.concatenate(blocks, axis=-1))  # (in, 4 out), phase-major
        rows.append(jnp.stack(cols))
    k = jnp.stack(rows)  # (3, 3, in, 4 out)
    y = conv2d(x, k, 1, [(1, 1), (1, 1)], True, autodiff)
    y = y.reshape(n, h, wd, 2, 2, cout).transpose(0, 1, 3, 2, 4, 5)
    return y.reshape(n, 2 * h, 2 * wd, cout) + b


def conv_transpose_fast(x, w, b, autodiff: Autodiff = Autodiff.REVERSE):
    """``conv_transpose_plain`` in whichever fast form suits the input size."""
    if x.shape[1] >= PHASES_FROM:
        return conv_transpose_phases(x, w, b, autodiff)
    return conv_transpose_subpixel(x, w, b, autodiff)


def bottleneck_conv_dense(x, w, b):
    """The encoder's last layer, 4x4 kernel, stride 2, padding 1, on a 2 x 2 map -> 1 x 1:
    only kernel taps 1..2 x 1..2 meet the input, so it is one dense product."""
    n = x.shape[0]
    return (x.reshape(n, -1) @ w[1:3, 1:3].reshape(-1, w.shape[-1]) + b).reshape(n, 1, 1, -1)


def first_deconv_dense(x, w, b):
    """The decoder's first layer, 1 x 1 -> 2 x 2: out[o] = x w[o + 1], a dense product."""
    n = x.shape[0]
    k = w[1:3, 1:3]  # (2, 2, in, out)
    y = jnp.einsum("nc,hwco->nhwo", x.reshape(n, -1), k)
    return y + b


def materialize(x):
    """``x`` itself, computed once into memory: an identity matrix product over rows of 16 of
    its flattened values (or its last axis), so each finite value comes back exactly (times 1,
    plus zeros; -0.0 comes back as 0.0, and an inf or a NaN makes its whole row NaN).

    XLA's CPU fusion copies an elementwise producer into each consumer, and the synthesizer
    reads its input image about forty times (the sampler's gathers, the first layer's
    shifted taps): inside the closed loop every read recomputed the camera image from the
    background and the car's coverage, 0.6 ms of a 1.7 ms frame. XLA does not fuse through
    a product, and its CPU pipeline drops optimization barriers."""
    if x.ndim == 0:
        return x
    # rows of 16 values where the size allows: XLA's CPU product is slow on 3-wide rows
    k = 16 if x.size % 16 == 0 else x.shape[-1]
    eye = jnp.eye(k, dtype=x.dtype)
    flat = jnp.matmul(x.reshape(-1, k), eye, precision=jax.lax.Precision.HIGHEST)
    return flat.reshape(x.shape)
