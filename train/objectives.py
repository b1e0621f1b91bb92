"""Training objectives for the reference view synthesizer, on a rendered ``ViewBatch``.

* the paper's: L1 between the synthesized and the true reference view, ŷ̄ = I_Syn(s̄, y)
  against ȳ = I_Cam(s̄);
* control-aware: the same L1 plus the error in what the loop consumes, the force error
  u = force_max mean(K e), for both error images, scaled by force_max so it is in throttle:

      L = L1 + λ mean_batch [ w ρ(K mean(e_plain(ŷ̄)) - K mean(e_plain(ȳ)))
                              + ρ(K mean(e_gen(ŷ̄, ŷ0)) - K mean(e_gen(ȳ, y0))) ] / (1 + w)

  with ρ the squared or Huber penalty (``Penalty``), e_plain(r) = r - y,
  e_gen(r, b) = |y - b| - |r - b|, ŷ0 = I_Syn(s0, y) the learned background the loop uses
  and y0 the rendered one; optionally + β L1(ŷ0, y0), the learned background against the
  rendered one (``LossConfig.background``). It is differentiable through the network
  and the sampler, and trains the synthesizer for the few pixels where the car is, which the
  image L1 (dominated by background the network only has to copy) barely weighs;
* optionally two terms over the car's pixels alone, each per sample a sum over the pixels
  where the car makes a difference divided by their number (so a far car's few pixels weigh
  as much as a near car's many): ``LossConfig.car``, the L1 of ŷ̄ against ȳ where ȳ differs
  from y and of ŷ0 against y0 where y differs from y0; and ``LossConfig.error_image``, the
  L1 of the generalized error image itself, |e_gen(ŷ̄, ŷ0) - e_gen(ȳ, y0)| summed over all
  pixels and divided by the same count. The force term compares only the error image's
  mean, so a network can meet it with error drawn anywhere (lane markings warped so that
  they count as car); the error image's L1 bounds that mean and charges for every pixel;
* optionally ``LossConfig.flow``, supervision of the flow itself from the renderer's geometry
  (mean |error| per flow component, in pixels): on the reference car's pixels (where ȳ
  differs from y0), toward where the frame shows the car, the rescaling about the principal
  point by s̄ / s of ``jaxpix.quality.rescaling_flow`` (a rear-plane approximation), drawn
  toward the car's centre by ``flow_snap`` (1: no pull, which blurs a far car a pixel or two
  wide into the street; below 1 the car is sampled from its inner, purer pixels); on the pixels that
  neither car touches, toward zero flow (an exact copy), in both passes. The image losses
  only see a flow through the 2 x 2 pixels it samples, so a network that looks for a far car
  in the wrong place gets no gradient toward it; this term tells it where.
"""

from __future__ import annotations

import dataclasses
import enum

import jax
import jax.numpy as jnp
import optax

from jaxpix.control import PAPER_GAIN, ErrorKind, error_image, force_error
from jaxpix.dataset import ViewBatch
from jaxpix.errors import JaxpixError
from jaxpix.quality import rescaling_flow
from jaxpix.synthesizer import SamplerGrid, Synthesizer, identity_grid


class Penalty(enum.StrEnum):
    """How the control error Δu (throttle) is penalised: ``squared`` Δu², or ``huber``
    (quadratic within ``huber_delta``, linear beyond: near s̄, where u is small and its zero
    crossing is the equilibrium, small errors weigh as much as the large ones far away)."""

    SQUARED = "squared"
    HUBER = "huber"


@dataclasses.dataclass(frozen=True)
class LossConfig:
    """Weights of the objective (static). ``control = 0`` is the paper's objective.
    ``gain``: K in throttle per unit mean pixel error; ``s0``: the learned background's
    spacing (m), as ``LearnedReference``; ``clip``: both forces clipped to ±clip throttle
    before they are compared (past full throttle only the sign reaches the car; None: no
    clipping). ``plain``: the plain error's share of the control term against the
    generalized one's 1 (the generalized error is the one whose sign holds for any car
    colour, so the one the loop should rely on). ``background``: weight of
    L1(I_Syn(s0, y), y0), teaching the network that the query s0 means the car-free street:
    with a 40 m car in ŷ0 instead, the learned generalized error cannot see a leader far
    beyond s0 (|y - ŷ0| then grows with the distance instead of shrinking). ``car`` and
    ``error_image``: weights of the two car-pixel terms; ``flow``: weight of the flow's
    supervision (per pixel of mean flow error), ``flow_snap`` its pull toward the car's centre
    (module docstring; weights 0: off)."""

    control: float = 0.1
    plain: float = 1.0
    background: float = 0.0
    gain: float = PAPER_GAIN
    s0: float = 40.0
    penalty: Penalty = Penalty.SQUARED
    huber_delta: float = 0.02
    clip: float | None = None
    car: float = 0.0
    error_image: float = 0.0
    flow: float = 0.0
    flow_snap: float = 0.7

    def __post_init__(self):
        weights = (self.control, self.background, self.plain, self.car, self.error_image,
                   self.flow)  # fmt: skip
        if not all(w >= 0 for w in weights):
            raise JaxpixError(
                "the control, background, car, error-image and flow weights and the plain "
                f"share must be >= 0, got {weights!r}"
            )
        if not self.gain > 0:
            raise JaxpixError(f"the gain must be > 0, got {self.gain!r}")
        if not isinstance(self.penalty, Penalty):
            raise JaxpixError(f"penalty must be a Penalty, got {self.penalty!r}")
        if not self.huber_delta > 0 or (self.clip is not None and not self.clip > 0):
            raise JaxpixError("huber_delta and clip must be > 0 (clip may be None)")
        if not 0 < self.flow_snap <= 1:
            raise JaxpixError(f"flow_snap must be in (0, 1] (1: the geometric flow), got "
                              f"{self.flow_snap!r}")  # fmt: skip

    def to_dict(self) -> dict:
        """The settings a checkpoint records; the car-pixel weights only when set, so runs
        written before they existed still resume."""
        d = {**dataclasses.asdict(self), "penalty": self.penalty.value}
        for k in ("car", "error_image", "flow"):
            if d[k] == 0:
                del d[k]
        if self.flow == 0:
            del d["flow_snap"]
        return d

    @property
    def needs_background(self) -> bool:
        """Whether a term reads the learned background ŷ0 (a second network pass)."""
        return any(w > 0 for w in (self.control, self.background, self.car, self.error_image,
                                   self.flow))  # fmt: skip


# A pixel value this far from another's differs (values in [0, 1]: a quarter of an 8-bit
# level); below it, the renderer's float noise.
CHANGED = 1e-3


def changed(a, b):
    """(N, H, W, 1): 1 where any channel of ``a`` and ``b`` differs by more than ``CHANGED``."""
    return (jnp.max(jnp.abs(a - b), axis=-1, keepdims=True) > CHANGED).astype(a.dtype)


def region_mean(x, mask):
    """Per sample, the sum of ``x`` (N, H, W, C) over all pixels divided by the mask's pixel
    count times C (at least one pixel); then the batch mean."""
    count = jnp.maximum(jnp.sum(mask, axis=(1, 2, 3)), 1.0) * x.shape[-1]
    return jnp.mean(jnp.sum(x, axis=(1, 2, 3)) / count)


def control_errors(gain, y, ybar_hat, y0_hat, ybar, y0, clip=None):
    """Per sample: (Δu_plain, Δu_generalized) in throttle, learned minus exact (each force
    clipped to ±``clip`` first, if given)."""
    c = (lambda u: u) if clip is None else (lambda u: jnp.clip(u, -clip, clip))

    def delta(kind):  # throttle: force_error with force_max = 1
        u = lambda yb, bg: force_error(1.0, gain, error_image(kind, yb, y, bg), axis=(1, 2, 3))  # noqa: E731
        return c(u(ybar_hat, y0_hat)) - c(u(ybar, y0))

    return delta(ErrorKind.PLAIN), delta(ErrorKind.GENERALIZED)


def penalty(config: LossConfig, d):
    if config.penalty is Penalty.SQUARED:
        return d**2
    # optax's Huber is 0.5 d² inside delta; divided by delta it reads |d| - delta / 2 outside
    return optax.huber_loss(d, delta=config.huber_delta) / config.huber_delta


def loss_terms(synth: Synthesizer, batch: ViewBatch, config: LossConfig) -> dict:
    """``{"l1", "control", "background", "loss"}`` for one batch, and ``"car"``,
    ``"error_image"``, ``"flow"`` where their weights are set (jittable, differentiable in
    ``synth``)."""
    hat, flow_bar = synth.batch_and_flow(batch.y, batch.sbar)
    l1 = jnp.mean(jnp.abs(hat - batch.ybar))
    zero = jnp.zeros(())
    if not config.needs_background:  # every other term is off
        return {"l1": l1, "control": zero, "background": zero, "loss": l1}
    extra = {}  # the car-pixel and flow terms, where their weights are set
    y, ybar, y0 = batch.y, batch.ybar, batch.y0
    y0_hat, flow_0 = synth.batch_and_flow(y, jnp.full_like(batch.sbar, config.s0))
    bg = jnp.mean(jnp.abs(y0_hat - y0))
    d_plain, d_gen = control_errors(config.gain, y, hat, y0_hat, ybar, y0, config.clip)
    control = jnp.mean(config.plain * penalty(config, d_plain) + penalty(config, d_gen))
    control = control / (1.0 + config.plain)
    loss = l1 + config.control * control + config.background * bg
    if config.flow > 0:
        m_car, m_obs = changed(ybar, y0), changed(y, y0)  # the reference's car, the frame's
        still = 1.0 - jnp.maximum(m_car, m_obs)
        px = hat.shape[1] / 2  # pixels per normalised unit
        zero_flow = -identity_grid(*hat.shape[1:3], synth.config.grid)  # the identity
        zero_flow = zero_flow + identity_grid(*hat.shape[1:3], SamplerGrid.PIXEL_CENTRES)
        target = jax.vmap(
            lambda m, s, sb: rescaling_flow(m[..., 0], s, sb, synth.config.grid, config.flow_snap)
        )(m_car, batch.spacing, batch.sbar)
        extra["flow"] = px * (
            region_mean(m_car * jnp.abs(flow_bar - target), m_car)
            + 0.5 * region_mean(still * jnp.abs(flow_bar - zero_flow), still)
            + 0.5 * region_mean(still * jnp.abs(flow_0 - zero_flow), still)
        )
        loss = loss + config.flow * extra["flow"]
    if config.car > 0 or config.error_image > 0:
        m_ref, m_bg = changed(ybar, y), changed(y, y0)
        extra["car"] = 0.5 * (
            region_mean(m_ref * jnp.abs(hat - ybar), m_ref)
            + region_mean(m_bg * jnp.abs(y0_hat - y0), m_bg)
        )
        gen = lambda r, b: error_image(ErrorKind.GENERALIZED, r, y, b)  # noqa: E731
        extra["error_image"] = region_mean(
            jnp.abs(gen(hat, y0_hat) - gen(ybar, y0)), jnp.maximum(m_ref, m_bg)
        )
        loss = loss + config.car * extra["car"] + config.error_image * extra["error_image"]
    return {"l1": l1, "control": control, "background": bg, **extra, "loss": loss}
