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
  image L1 (dominated by background the network only has to copy) barely weighs.
"""

from __future__ import annotations

import dataclasses
import enum

import jax.numpy as jnp
import optax

from jaxpix.control import PAPER_GAIN, ErrorKind, error_image, force_error
from jaxpix.dataset import ViewBatch
from jaxpix.errors import JaxpixError
from jaxpix.synthesizer import Synthesizer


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
    beyond s0 (|y - ŷ0| then grows with the distance instead of shrinking)."""

    control: float = 0.1
    plain: float = 1.0
    background: float = 0.0
    gain: float = PAPER_GAIN
    s0: float = 40.0
    penalty: Penalty = Penalty.SQUARED
    huber_delta: float = 0.02
    clip: float | None = None

    def __post_init__(self):
        if not self.control >= 0 or not self.background >= 0 or not self.plain >= 0:
            raise JaxpixError(
                f"the control and background weights must be >= 0, got {self.control!r}, "
                f"{self.background!r} (plain share {self.plain!r})"
            )
        if not self.gain > 0:
            raise JaxpixError(f"the gain must be > 0, got {self.gain!r}")
        if not isinstance(self.penalty, Penalty):
            raise JaxpixError(f"penalty must be a Penalty, got {self.penalty!r}")
        if not self.huber_delta > 0 or (self.clip is not None and not self.clip > 0):
            raise JaxpixError("huber_delta and clip must be > 0 (clip may be None)")

    def to_dict(self) -> dict:
        return {**dataclasses.asdict(self), "penalty": self.penalty.value}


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
    """``{"l1", "control", "loss"}`` for one batch (jittable, differentiable in ``synth``)."""
    hat = synth.batch(batch.y, batch.sbar)
    l1 = jnp.mean(jnp.abs(hat - batch.ybar))
    zero = jnp.zeros(())
    if config.control == 0 and config.background == 0:
        return {"l1": l1, "control": zero, "background": zero, "loss": l1}
    y0_hat = synth.batch(batch.y, jnp.full_like(batch.sbar, config.s0))
    bg = jnp.mean(jnp.abs(y0_hat - batch.y0))
    d_plain, d_gen = control_errors(
        config.gain, batch.y, hat, y0_hat, batch.ybar, batch.y0, config.clip
    )
    control = jnp.mean(config.plain * penalty(config, d_plain) + penalty(config, d_gen))
    control = control / (1.0 + config.plain)
    loss = l1 + config.control * control + config.background * bg
    return {"l1": l1, "control": control, "background": bg, "loss": loss}
