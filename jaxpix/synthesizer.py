"""The reference view synthesizer (the paper's Section 3.2): an appearance-flow encoder-decoder
and a bilinear sampler, and ``Synthesizer``, a trained network as a pytree (its parameters
are leaves, so it is jitted, vmapped and differentiated with the rest of the closed loop).

Architecture (the widths of the authors' code): conv 3x3 3 -> 16, then stride-2 4x4 convs
16 -> 32 -> ... down to 1 x 1 (seven at 128 x 128), each with ReLU; the desired spacing sbar
(metres, unnormalised) appended at the bottleneck; stride-2 4x4 transposed convs back to full
size with ReLU; conv 3x3 -> 2 and tanh: the flow (x, y) in normalised image coordinates.
``width_mult`` scales every width; ``SynthConfig.paper()`` is the authors' network,
89,496,242 parameters.

XLA-friendly forms of the same linear maps (tests check them against the plain forms):
* a stride-2, kernel-4, padding-1 transposed convolution is four 2 x 2 convolutions, one per
  output phase, interleaved ("sub-pixel"): XLA's CPU ConvTranspose is several times slower;
* at 16 x 16 and above, the four phases are one 3 x 3 convolution with 4x the channels;
* a convolution with very few channels (the full-resolution first and last layers) is a sum
  of shifted multiply-adds that XLA fuses, its input computed once (``layers.materialize``);
* a stride-1 convolution back-propagates to its input through a forward-layout convolution
  with the flipped kernel (XLA's own VJP is a slow CPU convolution layout);
* the encoder's last layer (a 4 x 4 kernel over a zero-padded 2 x 2 map) and the decoder's
  first (1 x 1 -> 2 x 2) touch only four kernel taps: dense matrix products.
These forms, and the sampler's corner mix, carry custom VJPs, so the fast network and
``grid_sample`` support reverse mode (grad, vjp) but not forward mode (jvp, jacfwd). For
forward mode, ``Autodiff.FORWARD`` (``Synthesizer.with_autodiff``) keeps the fast forms and
drops their VJPs; ``FlowNet(fast=False)`` is the plain network.
Kernels use PyTorch's layouts and semantics (weights ``(kh, kw, in, out)`` here), so the
authors' weights map one to one.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import numbers

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float

from jaxpix.errors import JaxpixError, as_enum, check_range
from jaxpix.layers import (
    Autodiff,
    bottleneck_conv_dense,
    conv,
    conv_transpose_fast,
    conv_transpose_plain,
    first_deconv_dense,
    materialize,
)

_BASE = 16


class SamplerGrid(enum.StrEnum):
    """The grid the flow is added to. ``pixel_centres`` (jaxpix's, the shipped model's):
    (2j + 1) / N - 1, the pixel centres in ``grid_sample``'s align_corners=False coordinates,
    so zero flow is the exact identity (the untrained network copies its input, and the
    control error of a copy is exactly zero). ``authors``: ``linspace(-1, 1, N)``, as the
    authors' code builds it; under align_corners=False that grid reaches half a pixel past
    the outer pixel centres, so zero flow is a zoom out by N / (N - 1) that reads zeros at
    the border, and the network must learn to undo it."""

    PIXEL_CENTRES = "pixel_centres"
    AUTHORS = "authors"


@dataclasses.dataclass(frozen=True)
class SynthConfig:
    """Static network settings: image ``size`` (a power of two, square), ``width_mult``, an
    optional cap ``max_width`` on every layer's channels (the two layers next to the 1 x 1
    bottleneck hold most parameters but little compute, so a cap widens the full-resolution
    layers for fewer parameters than an uncapped width), the sampler's identity ``grid``, and
    ``flow_deadzone``: a soft threshold on the flow, in normalised image coordinates (one
    pixel is 2 / size), ``sign(f) max(|f| - flow_deadzone, 0)``. With it the network copies
    every pixel whose flow it keeps inside the zone exactly, so the background cannot carry a
    warp too small to see in the image but large in the control error's sum (0: none, the
    paper's head). For fine-tuning a trained network: the zone's derivative is zero, so a
    fresh network (whose flow starts at zero) would never leave it; pixel-centre grid only.
    ``skips``: U-Net skip connections, each decoder layer above the bottleneck also reading
    the encoder's features at its input resolution (a deviation from the authors' network,
    whose decoder sees the image only through the 1 x 1 bottleneck; ``add_skips`` grows a
    trained network to it, computing the same function)."""

    size: int = 64
    width_mult: float = 0.25
    name: str = "custom"
    grid: SamplerGrid = SamplerGrid.PIXEL_CENTRES
    max_width: int | None = None
    flow_deadzone: float = 0.0
    skips: bool = False

    def __post_init__(self):
        object.__setattr__(self, "grid", as_enum(SamplerGrid, self.grid, "sampler grid"))
        whole = lambda v: isinstance(v, numbers.Integral) and not isinstance(v, bool)  # noqa: E731
        real = lambda v: isinstance(v, numbers.Real) and not isinstance(v, bool)  # noqa: E731
        if not whole(self.size):
            raise JaxpixError(
                f"synthesizer size must be a whole number of pixels, got {self.size!r}"
            )
        if not (real(self.width_mult) and math.isfinite(self.width_mult)):
            raise JaxpixError(f"width_mult must be a finite number > 0, got {self.width_mult!r}")
        # numpy scalars made Python numbers: the config is static and goes into JSON
        object.__setattr__(self, "size", int(self.size))
        object.__setattr__(self, "width_mult", float(self.width_mult))
        if whole(self.max_width):
            object.__setattr__(self, "max_width", int(self.max_width))
        if real(self.flow_deadzone):
            object.__setattr__(self, "flow_deadzone", float(self.flow_deadzone))
        if self.size < 4 or self.size & (self.size - 1):
            raise JaxpixError(f"synthesizer size must be a power of two >= 4, got {self.size}")
        if not 0 < self.width_mult <= 64:
            raise JaxpixError(f"width_mult must lie in (0, 64], got {self.width_mult}")
        if self.max_width is not None and not (
            isinstance(self.max_width, int) and self.max_width >= 2
        ):
            raise JaxpixError(f"max_width must be an integer >= 2 or None, got {self.max_width!r}")
        if not (isinstance(self.flow_deadzone, int | float) and 0.0 <= self.flow_deadzone < 1.0):
            raise JaxpixError(
                f"flow_deadzone must be a number in [0, 1) (normalised image coordinates; a "
                f"pixel is 2 / size), got {self.flow_deadzone!r}"
            )
        if not isinstance(self.skips, bool | np.bool_):
            raise JaxpixError(f"skips must be True or False, got {self.skips!r}")
        object.__setattr__(self, "skips", bool(self.skips))
        if self.flow_deadzone and self.grid is SamplerGrid.AUTHORS:
            raise JaxpixError(
                "flow_deadzone needs the pixel-centre grid: on the authors' grid zero flow is a "
                "zoom, not a copy; give grid='pixel_centres' or flow_deadzone=0"
            )

    def to_meta(self) -> dict:
        """The JSON description saved with a checkpoint. The grid, the width cap and the dead
        zone are left out while they have their defaults, so checkpoints written before the
        options existed still match on resume."""
        meta = dataclasses.asdict(self)
        if self.grid is SamplerGrid.PIXEL_CENTRES:
            del meta["grid"]
        if self.max_width is None:
            del meta["max_width"]
        if self.flow_deadzone == 0.0:
            del meta["flow_deadzone"]
        if not self.skips:
            del meta["skips"]
        return meta

    @classmethod
    def paper(cls) -> SynthConfig:
        return cls(size=128, width_mult=1.0, name="paper")

    @property
    def depth(self) -> int:
        return int(math.log2(self.size))

    def widths(self) -> list[int]:
        """Encoder widths after the first conv and each stride-2 layer: 16, 32, ... times
        ``width_mult``, at most ``max_width``."""
        cap = self.max_width or math.inf
        return [
            max(2, min(cap, int(round(_BASE * 2**i * self.width_mult))))
            for i in range(self.depth + 1)
        ]


# ---------------------------------------------------------------------------------------------
# The network


def down_layer(x, w, b, fast: bool = True, autodiff: Autodiff = Autodiff.REVERSE):
    """One encoder layer before its ReLU: kernel 4, stride 2, padding 1, (N, H, H, in) ->
    (N, H / 2, H / 2, out), in the form FlowNet runs it (the 2 x 2 -> 1 x 1 one dense)."""
    if fast and x.shape[1] == 2:
        return bottleneck_conv_dense(x, w, b)
    return conv(x, w, b, 2, 1, fast, autodiff)


def up_layer(x, w, b, fast: bool = True, autodiff: Autodiff = Autodiff.REVERSE):
    """One decoder layer before its ReLU: PyTorch's ConvTranspose2d(4, 2, 1), (N, H, H, in)
    -> (N, 2H, 2H, out), in the form FlowNet runs it (the 1 x 1 -> 2 x 2 one dense)."""
    if fast and x.shape[1] == 1:
        return first_deconv_dense(x, w, b)
    if fast:
        return conv_transpose_fast(x, w, b, autodiff)
    return conv_transpose_plain(x, w, b)


class FlowNet(nn.Module):
    """Image (N, S, S, 3) in [0, 1] and sbar (N,) metres -> flow (N, S, S, 2) in [-1, 1]
    (after the config's dead zone, if any).
    ``fast`` selects the sub-pixel and dense forms (same parameters, same function), and
    ``autodiff`` the derivatives they carry (``Autodiff``).
    ``zero_head`` initialises the last conv to 0: training starts from the identity flow, the
    camera image copied, instead of a random warp (PyTorch's default init everywhere else)."""

    config: SynthConfig
    fast: bool = True
    zero_head: bool = True
    autodiff: Autodiff = Autodiff.REVERSE

    def _param(self, name, kh, cin, cout):
        fan_in = kh * kh * cin
        bound = 1.0 / math.sqrt(fan_in)  # PyTorch's default init range
        if name == "head" and self.zero_head:
            bound = 0.0
        init = lambda key, shape: jax.random.uniform(key, shape, jnp.float32, -bound, bound)  # noqa: E731
        w = self.param(f"{name}_w", init, (kh, kh, cin, cout))
        b = self.param(f"{name}_b", init, (cout,))
        return w, b

    @nn.compact
    def __call__(self, image: Float[Array, "N S S 3"], sbar: Float[Array, " N"]):
        cfg = self.config
        widths = cfg.widths()
        ad = as_enum(Autodiff, self.autodiff, "autodiff mode")
        x = nn.relu(conv(image, *self._param("enc0", 3, 3, widths[0]), 1, 1, self.fast, ad))
        features = []  # features[i]: enc{i + 1}'s output, dec{i}'s input resolution (skips)
        for i in range(cfg.depth):
            w, b = self._param(f"enc{i + 1}", 4, widths[i], widths[i + 1])
            x = nn.relu(down_layer(x, w, b, self.fast, ad))
            features.append(x)
        x = jnp.concatenate([x, jnp.reshape(sbar, (-1, 1, 1, 1)).astype(x.dtype)], axis=-1)
        cin = widths[-1] + 1
        for i in reversed(range(cfg.depth)):
            if cfg.skips and i < cfg.depth - 1:  # the bottleneck's input is the encoder's own
                x = jnp.concatenate([x, features[i]], axis=-1)
                cin += widths[i + 1]
            w, b = self._param(f"dec{i}", 4, cin, widths[i])
            x = nn.relu(up_layer(x, w, b, self.fast, ad))
            cin = widths[i]
        flow = jnp.tanh(conv(x, *self._param("head", 3, widths[0], 2), 1, 1, self.fast, ad))
        if cfg.flow_deadzone:
            flow = jnp.sign(flow) * jnp.maximum(jnp.abs(flow) - cfg.flow_deadzone, 0.0)
        return flow


def count_params(config: SynthConfig) -> int:
    """Parameters of the network for ``config``, without allocating them."""
    shapes = jax.eval_shape(
        FlowNet(config).init,
        jax.random.key(0),
        jnp.zeros((1, config.size, config.size, 3)),
        jnp.zeros((1,)),
    )
    return sum(math.prod(x.shape) for x in jax.tree_util.tree_leaves(shapes))


# ---------------------------------------------------------------------------------------------
# The sampler


def grid_sample(
    image: Float[Array, "H W C"],
    grid: Float[Array, "H2 W2 2"],
    autodiff: Autodiff = Autodiff.REVERSE,
):
    """Bilinear sampling with PyTorch's ``grid_sample(align_corners=False,
    padding_mode='zeros')`` semantics: ``grid[..., 0]`` is x (columns) and ``grid[..., 1]`` is
    y (rows), both in [-1, 1] across the image's outer pixel edges; samples outside read 0.
    Differentiable with respect to the image and the grid, in the mode ``autodiff`` names.

    Each sample reads its 2 x 2 neighbourhood in one gather, from the image zero-padded by a
    pixel and packed so that entry (i, j) holds pixels (i-1..i, j-1..j): a quarter of the
    indexing of four corner gathers, which XLA's CPU gather runs one index at a time."""
    h, w, c = image.shape
    ix = ((grid[..., 0] + 1.0) * w - 1.0) / 2.0
    iy = ((grid[..., 1] + 1.0) * h - 1.0) / 2.0
    x0, y0 = jnp.floor(ix), jnp.floor(iy)
    fx, fy = ix - x0, iy - y0
    p = jnp.pad(image, ((1, 1), (1, 1), (0, 0)))
    quad = jnp.concatenate([p[:-1, :-1], p[:-1, 1:], p[1:, :-1], p[1:, 1:]], axis=-1)
    # a neighbourhood that is partly outside reads the padding's zeros; one wholly outside is
    # clamped to the border and its weights are zeroed below
    row = (jnp.clip(y0, -1, h - 1) + 1).astype(jnp.int32)
    col = (jnp.clip(x0, -1, w - 1) + 1).astype(jnp.int32)
    corners = quad[row, col]  # (..., 4 C)
    weights = []
    for dy, wy in ((0, 1.0 - fy), (1, fy)):
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            xi, yi = x0 + dx, y0 + dy
            inside = (xi >= 0) & (xi <= w - 1) & (yi >= 0) & (yi <= h - 1)
            weights.append(jnp.where(inside, wx * wy, 0.0))
    mix = _bilinear if as_enum(Autodiff, autodiff, "autodiff mode") is Autodiff.REVERSE else _mix
    return mix(jnp.stack(weights), corners)


def _mix(weights, corners):
    """sum_k weights[k] * corners[..., k C : (k + 1) C]: the four corners' mix, (..., C)."""
    c = corners.shape[-1] // 4
    return sum(weights[k][..., None] * corners[..., k * c : (k + 1) * c] for k in range(4))


_bilinear = jax.custom_vjp(_mix)


def _bilinear_fwd(weights, corners):
    return _bilinear(weights, corners), (weights, corners)


def _bilinear_bwd(res, g):
    # Written out, channel by channel: automatic differentiation turns the weights'
    # broadcast over the channels into reductions over 3 values, which XLA's CPU backend
    # runs slowly, and the corner slices into a dozen pads (2-3x this backward's time).
    weights, corners = res
    c = g.shape[-1]
    g_w = jnp.stack(
        [sum(g[..., ch] * corners[..., k * c + ch] for ch in range(c)) for k in range(4)]
    )
    g_corners = jnp.concatenate([weights[k][..., None] * g for k in range(4)], axis=-1)
    return g_w, g_corners


_bilinear.defvjp(_bilinear_fwd, _bilinear_bwd)


def identity_grid(
    height: int, width: int, grid: SamplerGrid = SamplerGrid.PIXEL_CENTRES
) -> Float[Array, "H W 2"]:
    """The sampler's base grid in normalised coordinates (``SamplerGrid``): pixel centres
    (2j + 1) / W - 1, or the authors' ``linspace(-1, 1, W)``."""
    if as_enum(SamplerGrid, grid, "sampler grid") is SamplerGrid.AUTHORS:
        xs, ys = jnp.linspace(-1.0, 1.0, width), jnp.linspace(-1.0, 1.0, height)
    else:
        xs = (2.0 * jnp.arange(width) + 1.0) / width - 1.0
        ys = (2.0 * jnp.arange(height) + 1.0) / height - 1.0
    gx, gy = jnp.meshgrid(xs, ys)
    return jnp.stack([gx, gy], axis=-1)


def warp(
    image: Float[Array, "H W 3"],
    flow: Float[Array, "H W 2"],
    grid: SamplerGrid = SamplerGrid.PIXEL_CENTRES,
    autodiff: Autodiff = Autodiff.REVERSE,
):
    """The synthesized view: ``image`` resampled at the identity grid plus ``flow``."""
    return grid_sample(image, identity_grid(*image.shape[:2], grid) + flow, autodiff)


# ---------------------------------------------------------------------------------------------
# A trained synthesizer


@struct.dataclass
class Synthesizer:
    """I_Syn: a network config (static) and its parameters (leaves). ``synth(image, sbar)``
    maps one camera image (S, S, 3) in [0, 1] and a desired spacing (metres) to the
    synthesized reference view ŷ̄ (S, S, 3); ``synth.batch`` does (N, S, S, 3), (N,).
    ``autodiff`` (static) is the differentiation mode its fast layers are built for."""

    config: SynthConfig = struct.field(pytree_node=False)
    params: dict
    autodiff: Autodiff = struct.field(pytree_node=False, default=Autodiff.REVERSE)

    def __post_init__(self):
        object.__setattr__(self, "autodiff", as_enum(Autodiff, self.autodiff, "autodiff mode"))

    @classmethod
    def init(cls, config: SynthConfig, key) -> Synthesizer:
        """A fresh, untrained synthesizer: ``FlowNet(config)``'s parameters from PRNG ``key``."""
        if not isinstance(config, SynthConfig):
            raise JaxpixError(
                f"config must be a SynthConfig (e.g. SynthConfig() or SynthConfig.paper()), got "
                f"{config!r:.40}"
            )
        if not (
            isinstance(key, jax.Array) and jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)
        ):
            if not (isinstance(key, jax.Array) and key.dtype == jnp.uint32 and key.shape == (2,)):
                raise JaxpixError(f"key must be a PRNG key, jax.random.key(seed), got {key!r:.40}")
        if config.flow_deadzone:
            raise JaxpixError(
                "a fresh network with a flow dead zone cannot train (its flow starts at zero, "
                "inside the zone, where the derivative is zero); init with flow_deadzone=0 and "
                "add the zone when fine-tuning a trained one"
            )
        x = jnp.zeros((1, config.size, config.size, 3))
        return cls(config, FlowNet(config).init(key, x, jnp.zeros((1,))))

    def with_autodiff(self, autodiff: Autodiff) -> Synthesizer:
        """The same network, its fast layers built for ``autodiff`` (``Autodiff.FORWARD``
        for ``jax.jvp`` and ``jax.jacfwd``)."""
        return self.replace(autodiff=autodiff)  # checked by __post_init__

    def flow(self, images: Float[Array, "N S S 3"], sbar: Float[Array, " N"]):
        """Appearance flow (N, S, S, 2) in normalised image coordinates."""
        return FlowNet(self.config, autodiff=self.autodiff).apply(self.params, images, sbar)

    def batch(self, images: Float[Array, "N S S 3"], sbar: Float[Array, " N"]):
        return self.batch_and_flow(images, sbar)[0]

    def _check_inputs(self, images, sbar, batched: bool) -> None:
        s = self.config.size
        want = ("N", s, s, 3) if batched else (s, s, 3)
        shape = tuple(np.shape(images))
        ok = len(shape) == len(want) and shape[-3:] == (s, s, 3)
        if not ok:
            raise JaxpixError(
                f"the synthesizer takes {'a batch of ' if batched else ''}images of shape "
                f"{want} (H x W x 3, values in [0, 1]), got {shape}"
            )
        want_sbar = shape[:1] if batched else ()
        if tuple(np.shape(sbar)) != want_sbar:
            raise JaxpixError(
                f"sbar must have one value per image, shape {want_sbar}, got {np.shape(sbar)}"
                + ("; vmap the synthesizer over several s̄" if not batched else "")
            )
        check_range("sbar", sbar, 0.0, lo_open=True, fix="give the desired spacing in metres")
        check_range("image", images, 0.0, 1.0, fix="give RGB values in [0, 1] (not 0-255)")

    def batch_and_flow(self, images: Float[Array, "N S S 3"], sbar: Float[Array, " N"]):
        """``(views, flow)``: the synthesized views (N, S, S, 3) and the flow that made them."""
        self._check_inputs(images, sbar, batched=True)
        grid, ad = self.config.grid, self.autodiff
        images = materialize(images)
        flow = self.flow(images, sbar)
        return jax.vmap(lambda i, f: warp(i, f, grid, ad))(images, flow), flow

    def __call__(self, image: Float[Array, "S S 3"], sbar) -> Float[Array, "S S 3"]:
        self._check_inputs(image, sbar, batched=False)
        sbar = jnp.reshape(jnp.asarray(sbar, image.dtype), (1,))
        return self.batch(image[None], sbar)[0]

    def check(self, camera) -> Synthesizer:
        """The camera must give the square image size the network was trained on."""
        s = self.config.size
        if (camera.height, camera.width) != (s, s):
            raise JaxpixError(
                f"the synthesizer takes {s}x{s} images but the camera gives "
                f"{camera.width}x{camera.height}; use a {s}x{s} camera or another checkpoint"
            )
        return self


def widen(synth: Synthesizer, config: SynthConfig, key) -> Synthesizer:
    """``synth``'s network grown to ``config``'s widths (Net2WiderNet, Chen et al. 2016): each
    new channel copies an old one, and the next layer's weights on the copies of a channel are
    split between them at random, elementwise, summing to the old weight. The function is the
    same (to float rounding), and the copies' outgoing weights differ, so training (Adam
    included, which is blind to a gradient's scale) pulls the copies apart. Same size, grid
    and depth; every width at least the old one."""
    old = synth.config
    if old.skips or config.skips:
        raise JaxpixError("widen a network before adding skip connections (add_skips), not after")
    if (config.size, config.grid, config.flow_deadzone) != (
        old.size, old.grid, old.flow_deadzone
    ):  # fmt: skip
        raise JaxpixError(
            f"widen keeps the image size, grid and flow dead zone ({old.size} px, {old.grid}, "
            f"{old.flow_deadzone}); got {config.size} px, {config.grid}, {config.flow_deadzone}"
        )
    w_old, w_new = old.widths(), config.widths()
    if any(n < o for o, n in zip(w_old, w_new, strict=True)):
        raise JaxpixError(f"widen only grows widths: {w_old} -> {w_new}; give a wider config")
    # parameter surgery done once, in NumPy: no compilation; the split drawn from ``key``
    typed = isinstance(key, jax.Array) and jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
    if not typed and not (isinstance(key, jax.Array) and key.dtype == jnp.uint32):
        raise JaxpixError(f"widen takes a PRNG key, jax.random.key(seed), got {key!r}")
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel().tolist())
    params = {k: np.asarray(v) for k, v in synth.params["params"].items()}
    depth = old.depth
    # the layers in the order data flows, each with the width index of its output
    chain = [(f"enc{i}", i) for i in range(depth + 1)]
    chain += [(f"dec{i}", i) for i in reversed(range(depth))] + [("head", None)]
    new, prev = {}, None  # prev: the channel map of the layer before (old index per new one)
    for name, wi in chain:
        w, b = params[f"{name}_w"], params[f"{name}_b"]
        if prev is not None:
            g = prev if name != f"dec{depth - 1}" else np.append(prev, w.shape[2] - 1)  # + s̄
            r = rng.uniform(0.5, 1.5, w.shape[:2] + (len(g),) + w.shape[3:]).astype(w.dtype)
            total = np.zeros_like(w)
            np.add.at(total, (slice(None), slice(None), g), r)
            w = w[:, :, g] * r / total[:, :, g]
        if wi is not None:
            prev = np.arange(w_new[wi]) % w_old[wi]
            w, b = w[..., prev], b[prev]
        new[f"{name}_w"], new[f"{name}_b"] = jnp.asarray(w), jnp.asarray(b)
    return Synthesizer(config, {"params": new}, synth.autodiff)


def add_skips(synth: Synthesizer) -> Synthesizer:
    """``synth``'s network with U-Net skip connections (``SynthConfig.skips``), computing the
    same function: each decoder layer's weights on the encoder features it now also reads
    start at zero, so fine-tuning starts from the trained network and learns how much of the
    encoder's fine features to use."""
    if not isinstance(synth, Synthesizer):
        raise JaxpixError(f"add_skips takes a Synthesizer, got {type(synth).__name__}")
    old = synth.config
    if old.skips:
        raise JaxpixError("this synthesizer already has skip connections; give one without")
    widths, params = old.widths(), dict(synth.params["params"])
    for i in range(old.depth - 1):
        w = np.asarray(params[f"dec{i}_w"])
        extra = np.zeros(w.shape[:2] + (widths[i + 1],) + w.shape[3:], w.dtype)
        params[f"dec{i}_w"] = jnp.asarray(np.concatenate([w, extra], axis=2))
    config = dataclasses.replace(old, skips=True)
    return Synthesizer(config, {"params": params}, synth.autodiff)


_MOVED = {
    n: f"see jaxpix.layers.{n}"
    for n in (
        "conv2d",
        "conv_transpose_subpixel",
        "conv_transpose_phases",
        "SMALL_CONV",
        "PHASES_FROM",
    )
}


def __getattr__(name: str):  # names that moved, with where they went
    if name in _MOVED:
        raise AttributeError(f"{__name__}.{name} is gone: {_MOVED[name]}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
