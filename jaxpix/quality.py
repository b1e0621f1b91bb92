"""Control-space quality of a view synthesizer: what the loop consumes, not the image.

The loop uses one number per frame, the force error ``u = force_max mean(K e)`` (N). For each
case (street, leader colour, camera position) and desired spacing s̄, ``control_curves``
renders the camera frame y(s) over a grid of spacings s and computes u(s) with the exact
reference (u*, the oracle: ȳ and the rendered background y0) and with the learned one (û:
ŷ̄ = I_Syn(s̄, y) and the learned background I_Syn(s0, y)), for the plain and the generalized
error, in one jitted, vmapped program per case. ``control_metrics`` reduces a curve to:

* ``max_du_N``, ``rms_du_N``: max and RMS of |û - u*| over the grid; the max is Theorem 2's ε2
  over the grid (``epsilon2`` takes it over any region of x2 = s̄ - s); ``max_du_saturated_N``
  the same after both forces are clipped to ±force_max, what the actuator can apply without
  feedforward;
* ``eq_ff_m``: the equilibrium spacing with feedforward, where û = 0 (the root nearest s̄,
  whichever way û crosses: an unstable crossing counts too) (the loop's steady
  state when the feedforward holds the cruise force); ``eq_noff_m``: without feedforward,
  where the pixel force alone holds cruise, -û = fbar2 = α2 v̄; both with the oracle's beside
  them (a pure pixel controller needs a standing error: the oracle's own ``eq_noff``);
* ``noff_slope_N_per_m``: |du*/ds| at the oracle's ``eq_noff`` (None where it has none), and
  ``noff_tolerance_N`` = slope x ``NOFF_TOLERANCE`` x eq_noff, the force error that moves the
  no-feedforward equilibrium by that fraction (to first order): where the exact force curve
  flattens near the cruise force, a small force error is a large spacing error;
  ``du_at_noff_N``: |û - u*| there, the force error the learned reference makes, and
  ``du_over_noff_tolerance`` the two's ratio (below 1: the target holds, to first order);
* ``max_du_outside_car_N``, ``rms_du_outside_car_N``: the part of û - u* made by pixels more
  than ``CAR_MARGIN`` from either car (the frame's, the reference's). Where the exact error
  is zero, a network that warps lane markings or windows can still move the mean: force that
  does not come from the car, and does not carry over to streets it was not trained on;
* ``max_du_warp_N``, ``eq_ff_warp_rel_error``, ``eq_noff_warp_rel_error``: the same for the
  *rescaling warp*: the reference car's pixels resampled from where the frame shows them
  (``rescaling_flow``, a rear-plane approximation), every other pixel the exact reference's,
  and the rendered background as y0. One reference warp, not a bound: what resampling the
  frame's car costs at this resolution when all else is perfect (a far car is a pixel or
  two wide, and resampling it blurs it into the street);
* ``pull_in_to_m``: from the no-feedforward equilibrium outward, the spacing up to which the
  pixel force alone still holds the cruise force, -û > fbar2 (``pull_in_limit``: short of it
  by at most ``PULL_IN_SLACK`` of it; the grid's last spacing where it holds to the end; None
  without an equilibrium): with both cars at cruise, a follower farther than this loses
  ground until the force recovers, if it does, so a no-feedforward loop whose transient
  swings past it settles far out or runs away. ``pull_in_to_oracle_m`` is the oracle's
  (``pull_in_to_warp_m`` the warp's);
* ``sign_ok``: whether û pushes the right way, û (s - s̄) < 0 (follower force -û accelerates
  when too far), at every grid spacing at least ``margin`` m from s̄; ``wrong_sign_m``: the
  spacings where it does not. At 64 x 64 the exact generalized curve itself wiggles through
  zero a few metres past s̄ = 30 m (the car is two pixels wide there, and its coverage sums
  are not monotone), so ``sign_ok_where_oracle`` judges only the spacings where the oracle's
  sign is right, and ``oracle_sign_ok`` says whether it is.

Sign convention as ``CarFollowing``: the follower's force is ``f2 = feedforward - u``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxpix.camera import Camera
from jaxpix.control import PAPER_GAIN, ErrorKind, error_image, force_error
from jaxpix.dynamics import CarFollowing
from jaxpix.errors import JaxpixError, as_enum
from jaxpix.layers import Autodiff, materialize
from jaxpix.renderer import draw_leader, render_background
from jaxpix.scene import get_leader, get_street
from jaxpix.synthesizer import SamplerGrid, Synthesizer, identity_grid, warp
from jaxpix.utils import nearest_root

KINDS = tuple(k.value for k in ErrorKind)  # the curves' keys


@dataclasses.dataclass(frozen=True)
class Case:
    """One evaluation case: street and leader colour (names), camera position (m along the
    street), and a label for the split it belongs to."""

    street: str
    colour: str
    position: float = 0.0
    split: str = ""


@dataclasses.dataclass(frozen=True)
class ControlCurves:
    """u (N) per case (axis 0), s̄ (axis 1) and spacing (axis 2): ``star[kind]`` exact,
    ``hat[kind]`` learned, for kind in ``KINDS``; ``outside[kind]``: the part of û - u* that
    pixels away from the car make (``CAR_MARGIN``); ``warp[kind]``: u with the rescaling
    warp's reference (the module docstring) and the rendered background. The last two are
    empty where a caller built the curves without them."""

    cases: tuple
    sbars: np.ndarray
    s: np.ndarray
    star: dict
    hat: dict
    outside: dict = dataclasses.field(default_factory=dict)
    warp: dict = dataclasses.field(default_factory=dict)


# Pixels within this many of either car's silhouette (the frame's or the reference's) count as
# the car's when the force error is split: the sampler's bilinear footprint and the renderer's
# antialiasing reach a pixel or two past the silhouette.
CAR_MARGIN = 2


def car_footprint(sil_y, sil_ref, margin: int = CAR_MARGIN):
    """(..., H, W) bool: pixels within ``margin`` (pixels, Chebyshev distance) of where either
    silhouette is > 0."""
    if not (isinstance(margin, int) and margin >= 0):
        raise JaxpixError(f"margin must be a whole number of pixels >= 0, got {margin!r}")
    both = jnp.maximum(sil_y, sil_ref) > 0
    k = 2 * margin + 1
    dims = (1,) * (both.ndim - 2) + (k, k)
    return jax.lax.reduce_window(both, False, jax.lax.bitwise_or, dims, (1,) * both.ndim, "SAME")


def rescaling_flow(sil_ref, spacing, sbar, grid=None, snap: float = 1.0):
    """The appearance flow of a rear-plane warp of the car (normalised coordinates, (H, W, 2);
    ``spacing`` s and ``sbar`` s̄ in metres): on the reference car's pixels (``sil_ref``
    (H, W) > 0), the point of the frame where the same point is seen *if it lay on the car's
    rear face*, for a pitch-0 pinhole whose principal point is the image centre: pixel
    centre x (s̄ / s); zero flow (a copy) elsewhere. The cabin and roof lie 1.5 m and more
    behind the rear face, where the exact ratio is (s̄ + dz) / (s + dz): the approximation is
    good for a far car (dz << s) and off for the cabin of a near one. ``snap`` < 1 draws the
    sampled points toward the car's centre c (the mean of its pixel centres, weighted by
    ``sil_ref``): (c + snap (p - c)) s̄ / s, sampling a far car from its inner, purer pixels
    (snap 0: every pixel of the reference car from the frame's car centre, its purest colour).
    Not a bound on what a network can do; the force that resampling the frame's car gives at
    this resolution, where a far car is a pixel or two."""
    h, w = sil_ref.shape
    centres = identity_grid(h, w, SamplerGrid.PIXEL_CENTRES)
    ident = identity_grid(h, w, SamplerGrid.PIXEL_CENTRES if grid is None else grid)
    on = sil_ref > 0
    weight = jnp.where(on, sil_ref, 0.0)[..., None]
    c = jnp.sum(centres * weight, axis=(0, 1)) / jnp.maximum(jnp.sum(weight), 1e-12)
    target = jnp.where(on[..., None], (c + snap * (centres - c)) * (sbar / spacing), centres)
    return target - ident


def warp_car(
    y,
    ybar,
    sil_ref,
    spacing,
    sbar,
    grid=SamplerGrid.PIXEL_CENTRES,
    snap=1.0,
    autodiff: Autodiff = Autodiff.REVERSE,
):
    """The rescaling warp's reference (H, W, 3): ``ybar``, the exact reference at ``sbar``
    with its car's silhouette ``sil_ref``, except on that car's pixels, which are the frame
    ``y`` (at ``spacing`` metres) resampled by ``rescaling_flow``; every other pixel exact
    (the street behind a car the frame shows elsewhere included): what the warp of the car
    alone costs."""
    flow = rescaling_flow(sil_ref, spacing, sbar, grid, snap)
    return jnp.where((sil_ref > 0)[..., None], warp(y, flow, grid, autodiff), ybar)


def _program(camera: Camera, gain, s0: float, force_max: float, snap: float = 1.0):
    @jax.jit
    def run(synth, street, leader, position, spacings, sbars):
        bg = render_background(camera, street, position)
        draw = jax.vmap(lambda s: draw_leader(camera, leader, s, bg))
        # y once in memory: the network and the error images read the same values
        (y, sil), (ybar, sil_bar) = draw(spacings), draw(sbars)  # (S, H, W, 3), (B, H, W, 3)
        y = materialize(y)
        y0_hat = synth.batch(y, jnp.full(y.shape[0], s0, y.dtype))
        grid = synth.config.grid

        def per_sbar(sb, yb, sb_sil):
            hat = synth.batch(y, jnp.full(y.shape[0], sb, y.dtype))
            warped = jax.vmap(lambda i, s: warp_car(i, yb, sb_sil, s, sb, grid, snap))(y, spacings)
            away = ~car_footprint(sil, sb_sil[None])[..., None]
            force = lambda e: force_error(force_max, gain, e, axis=(1, 2, 3))  # noqa: E731
            out = {}
            for k in ErrorKind:
                e_star = error_image(k, yb, y, bg)
                e_hat = error_image(k, hat, y, y0_hat)
                out[f"star_{k.value}"] = force(e_star)
                out[f"hat_{k.value}"] = force(e_hat)
                out[f"outside_{k.value}"] = force(jnp.where(away, e_hat - e_star, 0.0))
                out[f"warp_{k.value}"] = force(error_image(k, warped, y, bg))
            return out

        return jax.lax.map(lambda a: per_sbar(*a), (sbars, ybar, sil_bar))

    return run


def control_curves(
    synth: Synthesizer,
    cases,
    sbars=(10.0, 15.0, 20.0, 25.0, 30.0),
    s_grid=None,
    *,
    gain: float = PAPER_GAIN,
    s0: float = 40.0,
    dynamics: CarFollowing | None = None,
    warp_snap: float = 1.0,
    progress: bool = False,
) -> ControlCurves:
    """The exact and learned control curves u(s) (N) for every case and s̄ (see the module
    docstring). ``s_grid``: spacings (m), default 4 to 80 every 0.5 m; ``dynamics`` gives
    force_max (default: the road plant); ``warp_snap``: the rescaling warp's ``snap``
    (``rescaling_flow``)."""
    from tqdm.auto import tqdm

    cases = tuple(cases)
    if not cases:
        raise JaxpixError("control_curves needs at least one case")
    s_grid = np.arange(4.0, 80.0 + 1e-9, 0.5) if s_grid is None else np.asarray(s_grid, float)
    if (s_grid.ndim != 1 or s_grid.size < 3 or not np.all(np.isfinite(s_grid))
            or not np.all(s_grid > 0) or not np.all(np.diff(s_grid) > 0)):  # fmt: skip
        raise JaxpixError(
            "s_grid must be a 1-D increasing grid of at least 3 finite positive spacings (metres)"
        )
    sbars = np.asarray(sbars, float)
    if sbars.ndim != 1 or sbars.size == 0 or not np.all(np.isfinite(sbars) & (sbars > 0)):
        raise JaxpixError("sbars must be a non-empty 1-D list of desired spacings > 0 metres")
    camera = Camera(width=synth.config.size, height=synth.config.size)
    dyn = CarFollowing() if dynamics is None else dynamics
    if not 0 <= warp_snap <= 1:
        raise JaxpixError(f"warp_snap must be in [0, 1] (1: the geometric warp), got {warp_snap!r}")
    run = _program(camera, gain, float(s0), float(dyn.force_max), float(warp_snap))
    out = []
    for case in tqdm(cases, desc="control curves", unit="case", disable=not progress):
        res = run(synth, get_street(case.street), get_leader(case.colour), case.position,
                  jnp.asarray(s_grid, jnp.float32), jnp.asarray(sbars, jnp.float32))  # fmt: skip
        out.append({k: np.asarray(v, np.float64) for k, v in res.items()})
    pick = lambda key: np.stack([o[key] for o in out])  # noqa: E731
    return ControlCurves(
        cases=cases,
        sbars=sbars,
        s=s_grid,
        star={k: pick(f"star_{k}") for k in KINDS},
        hat={k: pick(f"hat_{k}") for k in KINDS},
        outside={k: pick(f"outside_{k}") for k in KINDS},
        warp={k: pick(f"warp_{k}") for k in KINDS},
    )


NOFF_TOLERANCE = 0.05  # issue 13: within 5 % of the oracle's own equilibrium


def _at(s, v, x: float) -> float:
    return float(np.interp(x, s, v))


def equilibria(s, u, sbar: float, fbar2: float, near_noff: float | None = None):
    """(with feedforward, without): the spacing nearest s̄ where u = 0, and the one nearest
    ``near_noff`` (default s̄) where -u = fbar2; None where the curve has no such root."""
    s, u = np.asarray(s, float), np.asarray(u, float)
    eq_ff = nearest_root(s, u, sbar)
    eq_noff = nearest_root(s, u + fbar2, sbar if near_noff is None else near_noff)
    return eq_ff, eq_noff


PULL_IN_SLACK = 0.05  # of the cruise force: a shortfall this small does not end the band


def pull_in_limit(s, u, fbar2: float, eq_noff: float | None, slack: float | None = None):
    """The spacing (m) up to which, from the no-feedforward equilibrium ``eq_noff`` outward,
    -u holds the cruise force ``fbar2`` (N): where u + fbar2 first rises above ``slack`` N
    (default ``PULL_IN_SLACK`` x fbar2, so that a dip of a few newtons under the cruise force,
    which a follower loses next to nothing in, does not end the band), linearly
    interpolated; ``inf`` where it never does on the grid (also for an equilibrium at the
    grid's end: nothing past it is known); None where there is no equilibrium."""
    if eq_noff is None:
        return None
    slack = PULL_IN_SLACK * fbar2 if slack is None else float(slack)
    s, r = np.asarray(s, float), np.asarray(u, float) + fbar2 - slack
    above = s > eq_noff
    if not above.any():
        return float("inf")
    i0 = int(np.argmax(above))  # the first grid spacing past the equilibrium
    up = np.nonzero(r[i0:] >= 0)[0]
    if up.size == 0:
        return float("inf")
    k = i0 + int(up[0])
    if k == i0:  # short by more than the slack within one grid step: no band to speak of
        return float(eq_noff)
    return float(np.interp(0.0, [r[k - 1], r[k]], [s[k - 1], s[k]]))


def wrong_sign(s, u, sbar: float, margin: float = 1.0) -> np.ndarray:
    """Spacings at least ``margin`` m from s̄ where u does not push toward s̄."""
    s, u = np.asarray(s, float), np.asarray(u, float)
    far = np.abs(s - sbar) >= margin
    return s[far & ~(u * (s - sbar) < 0)]


def epsilon2(curves: ControlCurves, kind: str, x2_range=None) -> float:
    """ε2 = max |û - u*| (N) over every case and s̄, and over x2 = s̄ - s in ``x2_range``
    (m; None: the whole grid)."""
    kind = as_enum(ErrorKind, kind, "error kind").value
    du = np.abs(curves.hat[kind] - curves.star[kind])
    if x2_range is not None:
        x2 = curves.sbars[:, None] - curves.s[None, :]
        sel = (x2 >= x2_range[0]) & (x2 <= x2_range[1])
        if not sel.any():
            raise JaxpixError(f"no grid spacing has x2 in {x2_range}; widen the range or grid")
        du = np.where(sel[None], du, 0.0)
    if not np.all(np.isfinite(du)):
        raise JaxpixError("the control curves have non-finite forces: ε2 is undefined; check "
                          "the synthesizer checkpoint")  # fmt: skip
    return float(du.max())


def control_metrics(
    curves: ControlCurves, *, dynamics: CarFollowing | None = None, margin: float = 1.0
) -> list[dict]:
    """One row per (case, s̄, kind) of the module docstring's metrics."""
    dyn = CarFollowing() if dynamics is None else dynamics
    fbar2 = float(dyn.alpha2 * dyn.vbar)
    sat = lambda u: np.clip(u, -float(dyn.force_max), float(dyn.force_max))  # noqa: E731

    def pull_in(u, eq):  # capped at the grid's end: JSON has no infinity
        v = pull_in_limit(curves.s, u, fbar2, eq)
        return None if v is None else min(v, float(curves.s[-1]))

    rows = []
    for i, case in enumerate(curves.cases):
        for j, sbar in enumerate(curves.sbars):
            for kind in KINDS:
                star, hat = curves.star[kind][i, j], curves.hat[kind][i, j]
                du = hat - star
                o_ff, o_noff = equilibria(curves.s, star, sbar, fbar2)
                h_ff, h_noff = equilibria(curves.s, hat, sbar, fbar2, near_noff=o_noff)
                bad = wrong_sign(curves.s, hat, sbar, margin)
                bad_star = wrong_sign(curves.s, star, sbar, margin)
                rel = lambda a, b: None if a is None or b is None else abs(a - b) / b  # noqa: E731
                slope = tol = du_noff = None
                if o_noff is not None:
                    slope = abs(_at(curves.s, np.gradient(star, curves.s), o_noff))
                    tol, du_noff = slope * NOFF_TOLERANCE * o_noff, abs(_at(curves.s, du, o_noff))
                extra = {}
                if curves.outside:
                    away = curves.outside[kind][i, j]
                    extra["max_du_outside_car_N"] = float(np.abs(away).max())
                    extra["rms_du_outside_car_N"] = float(np.sqrt(np.mean(away**2)))
                if curves.warp:
                    w = curves.warp[kind][i, j]
                    w_ff, w_noff = equilibria(curves.s, w, sbar, fbar2, near_noff=o_noff)
                    extra["max_du_warp_N"] = float(np.abs(w - star).max())
                    extra["eq_ff_warp_rel_error"] = rel(w_ff, float(sbar))
                    extra["eq_noff_warp_rel_error"] = rel(w_noff, o_noff)
                    extra["pull_in_to_warp_m"] = pull_in(w, w_noff)
                rows.append({
                    **dataclasses.asdict(case),
                    "sbar_m": float(sbar),
                    "kind": kind,
                    "max_du_N": float(np.abs(du).max()),
                    "rms_du_N": float(np.sqrt(np.mean(du**2))),
                    "max_du_saturated_N": float(np.abs(sat(hat) - sat(star)).max()),
                    "eq_ff_m": h_ff,
                    "eq_ff_oracle_m": o_ff,
                    "eq_noff_m": h_noff,
                    "eq_noff_oracle_m": o_noff,
                    "eq_ff_rel_error": rel(h_ff, float(sbar)),
                    "eq_noff_rel_error": rel(h_noff, o_noff),
                    "noff_slope_N_per_m": slope,
                    "noff_tolerance_N": tol,
                    "du_at_noff_N": du_noff,
                    "du_over_noff_tolerance": du_noff / tol if tol else None,
                    "pull_in_to_m": pull_in(hat, h_noff),
                    "pull_in_to_oracle_m": pull_in(star, o_noff),
                    "sign_ok": bool(bad.size == 0),
                    "wrong_sign_m": [float(v) for v in bad[:20]],
                    "sign_ok_where_oracle": bool(np.setdiff1d(bad, bad_star).size == 0),
                    "oracle_sign_ok": bool(bad_star.size == 0),
                    **extra,
                })  # fmt: skip
    return rows
