"""The paper's assumptions A1-A6 (Section 2 and 3.2), measured on rendered pixels.

``error_curves`` renders, for a leader, a desired spacing s̄ and a set of streets, the error
images over a grid of spacings s (x2 = s̄ - s): the exact ones ``h = vec(ȳ - y)`` and
``|y - y0| - |ȳ - y0|`` and, with a synthesizer, the learned ones ``ŷ̄ - y``, all in one jitted,
vmapped program, and keeps per (street, s) the sums and norms the checks need (the images
themselves are not stored). ``check_assumptions`` turns them into one number and a verdict per
assumption; the thresholds are stated with each and are arguments.

Pixel values are in [0, 1]; norms are over all H x W x 3 values (so they grow with the image
size: compare numbers at one resolution). Forces u are newtons, ``u = force_max mean(K e)``.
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
from jaxpix.renderer import draw_leader, render_background
from jaxpix.scene import Leader, Street, stack


@dataclasses.dataclass(frozen=True)
class ErrorCurves:
    """Per street (axis 0) and spacing (axis 1). ``sum_*``: 1^T h; ``norm_*``: ||h||_2;
    ``dev``: ||h_street - mean over streets of h|| (A1); ``eps1``: ||ȳ - ŷ̄||_2 (A6);
    ``u_*``: force (N) of the plain / generalized controller with gain K, exact (``star``)
    and learned (``hat``). Learned entries are None without a synthesizer."""

    s: np.ndarray
    sbar: float
    streets: tuple
    sum_plain: np.ndarray
    sum_gen: np.ndarray
    norm_plain: np.ndarray
    norm_gen: np.ndarray
    dev: np.ndarray
    u_star_plain: np.ndarray
    u_star_gen: np.ndarray
    eps1: np.ndarray | None = None
    u_hat_plain: np.ndarray | None = None
    u_hat_gen: np.ndarray | None = None
    sum_hat_plain: np.ndarray | None = None
    sum_hat_gen: np.ndarray | None = None

    @property
    def x2(self) -> np.ndarray:
        return self.sbar - self.s


def error_curves(
    camera: Camera,
    streets: dict[str, Street],
    leader: Leader,
    sbar: float,
    s_grid,
    *,
    synth=None,
    s0: float = 40.0,
    gain: float = PAPER_GAIN,
    position: float = 0.0,
    dynamics: CarFollowing | None = None,
) -> ErrorCurves:
    """Render and reduce the error images (see the module docstring). ``synth``: a
    ``Synthesizer`` for the learned curves; its generalized error uses ``y0 = I_Syn(s0, y)``."""
    if not streets:
        raise JaxpixError("error_curves needs at least one street")
    s_grid = np.asarray(s_grid, np.float32)
    if s_grid.ndim != 1 or s_grid.size < 3 or not np.all(s_grid > 0):
        raise JaxpixError("s_grid must be a 1-D grid of at least 3 positive spacings (metres)")
    if synth is not None:
        synth.check(camera)
    fmax = (dynamics or CarFollowing()).force_max
    names = tuple(streets)
    st = stack([streets[n] for n in names])

    @jax.jit
    def run(st, leader, synth):
        def per_street(street):
            bg = render_background(camera, street, position)
            ybar = draw_leader(camera, leader, sbar, bg)[0]
            ys = jax.vmap(lambda s: draw_leader(camera, leader, s, bg)[0])(jnp.asarray(s_grid))
            h = error_image(ErrorKind.PLAIN, ybar, ys, bg)
            hg = error_image(ErrorKind.GENERALIZED, ybar, ys, bg)
            out = {"h": h, "hg": hg}
            if synth is not None:
                hat = synth.batch(ys, jnp.full(ys.shape[0], sbar, ys.dtype))
                y0 = synth.batch(ys, jnp.full(ys.shape[0], s0, ys.dtype))
                out["hat"] = error_image(ErrorKind.PLAIN, hat, ys, y0)
                out["hatg"] = error_image(ErrorKind.GENERALIZED, hat, ys, y0)
                out["eps1"] = jnp.sqrt(jnp.sum((ybar - hat) ** 2, axis=(1, 2, 3)))
            return out

        o = jax.lax.map(per_street, st)
        mean_h = jnp.mean(o["h"], axis=0)
        axes = (2, 3, 4)
        u = lambda e: force_error(fmax, gain, e, axis=axes)  # noqa: E731
        res = {
            "sum_plain": jnp.sum(o["h"], axis=axes),
            "sum_gen": jnp.sum(o["hg"], axis=axes),
            "norm_plain": jnp.sqrt(jnp.sum(o["h"] ** 2, axis=axes)),
            "norm_gen": jnp.sqrt(jnp.sum(o["hg"] ** 2, axis=axes)),
            "dev": jnp.sqrt(jnp.sum((o["h"] - mean_h) ** 2, axis=axes)),
            "u_star_plain": u(o["h"]),
            "u_star_gen": u(o["hg"]),
        }
        if synth is not None:
            res |= {
                "eps1": o["eps1"],
                "u_hat_plain": u(o["hat"]),
                "u_hat_gen": u(o["hatg"]),
                "sum_hat_plain": jnp.sum(o["hat"], axis=axes),
                "sum_hat_gen": jnp.sum(o["hatg"], axis=axes),
            }
        return res

    res = {k: np.asarray(v, np.float64) for k, v in run(st, leader, synth).items()}
    return ErrorCurves(s=s_grid.astype(np.float64), sbar=float(sbar), streets=names, **res)


def _sign_match(x2, sums, delta):
    """Fraction of spacings with |x2| >= delta where sign(1^T h) = sign(x2)."""
    far = np.abs(x2) >= delta
    return float(np.mean(np.sign(sums[..., far]) == np.sign(x2[far])))


def _monotone(x2, norms):
    """Fraction of steps away from x2 = 0 (each side) along which ||h||^2 does not decrease."""
    ok = []
    for side in (x2 >= 0, x2 <= 0):
        idx = np.nonzero(side)[0]
        idx = idx[np.argsort(np.abs(x2[idx]))]
        if idx.size > 1:
            ok.append(np.diff(norms[..., idx] ** 2, axis=-1) >= -1e-9)
    return float(np.mean(np.concatenate([o.ravel() for o in ok]))) if ok else float("nan")


def locally_quadratic(x2, norms, local: float) -> tuple[float, float]:
    """Fit ||h||^2 = c^2 x2^2 for |x2| <= local (least squares through the origin, all streets
    pooled): returns (c, R^2)."""
    sel = np.abs(x2) <= local
    if sel.sum() < 3:
        raise JaxpixError(
            f"fewer than 3 spacings within {local:g} m of sbar; widen the local domain or refine "
            "the spacing grid"
        )
    xs = np.broadcast_to(x2[sel] ** 2, norms[..., sel].shape).ravel()
    ys = (norms[..., sel] ** 2).ravel()
    c2 = float(np.sum(xs * ys) / np.sum(xs * xs))
    ss_res = float(np.sum((ys - c2 * xs) ** 2))
    ss_tot = float(np.sum((ys - ys.mean()) ** 2))
    return float(np.sqrt(max(c2, 0.0))), 1.0 - ss_res / ss_tot if ss_tot > 0 else float("nan")


@dataclasses.dataclass(frozen=True)
class Thresholds:
    """Verdict thresholds. a1: max relative variation across streets; a2: min ||h|| (as a
    fraction of max ||h||) for |x2| >= delta; a3 / a4: min fractions; a5: min R^2; a6: max
    ε1 as a fraction of max ||h||, both over the spacings in ``a6_range`` (m: where the
    synthesizer was trained). ``delta`` (m): the null-space margin; ``local`` (m): A5's
    local domain."""

    a1: float = 0.5
    a2: float = 0.01
    a3: float = 0.99
    a4: float = 0.95
    a5: float = 0.9
    a6: float = 0.5
    delta: float = 0.5
    local: float = 3.0
    a6_range: tuple = (5.5, 40.0)


def check_assumptions(curves: ErrorCurves, thresholds: Thresholds | None = None) -> list[dict]:
    """One row per assumption: ``id`` ("A1" ... "A6"), ``name``, ``value``, ``threshold``,
    ``passed``, ``detail`` (A5's row also carries ``c``, per metre)."""
    t = thresholds or Thresholds()
    x2 = curves.x2
    far = np.abs(x2) >= t.delta
    if not far.any():
        raise JaxpixError(f"no spacing on the grid lies {t.delta:g} m or more from sbar")
    hmax = float(curves.norm_plain.max())
    rel_dev = float(np.mean(curves.dev[:, far]) / np.mean(np.abs(curves.norm_plain[:, far])))
    a2 = float(curves.norm_plain[:, far].min())
    a3p = _sign_match(x2, curves.sum_plain, t.delta)
    a3g = _sign_match(x2, curves.sum_gen, t.delta)
    a4 = _monotone(x2, curves.norm_plain)
    c, r2 = locally_quadratic(x2, curves.norm_plain, t.local)
    rows = [
        _row("A1", "background invariance", rel_dev, t.a1, rel_dev <= t.a1,
             "mean ||h_street - mean h|| / mean ||h|| over |x2| >= delta"),
        _row("A2", "null space", a2, t.a2 * hmax, a2 >= t.a2 * hmax,
             f"min ||h(x2)|| over |x2| >= {t.delta:g} m (threshold: {t.a2:g} max ||h||)"),
        _row("A3", "error direction (plain)", a3p, t.a3, a3p >= t.a3,
             "fraction of spacings with sign(1^T h) = sign(x2)"),
        _row("A3", "error direction (generalized)", a3g, t.a3, a3g >= t.a3,
             "the same for |y - y0| - |ȳ - y0|"),
        _row("A4", "monotonic", a4, t.a4, a4 >= t.a4,
             "fraction of steps away from x2 = 0 where ||h||^2 does not decrease"),
        _row("A5", "locally quadratic", r2, t.a5, r2 >= t.a5,
             f"R^2 of ||h||^2 = c^2 x2^2 over |x2| <= {t.local:g} m; c = {c:.4g} per m",
             c=c),
    ]  # fmt: skip
    sel = (curves.s >= t.a6_range[0]) & (curves.s <= t.a6_range[1])
    if curves.eps1 is not None and sel.any():
        e1 = float(curves.eps1[:, sel].max())
        h6 = float(curves.norm_plain[:, sel].max())
        rows.append(
            _row("A6", "view-synthesis error", e1, t.a6 * h6, e1 <= t.a6 * h6,
                 f"ε1 = sup ||ȳ - ŷ̄||_2 for s in [{t.a6_range[0]:g}, {t.a6_range[1]:g}] m "
                 f"(threshold: {t.a6:g} max ||h|| there)")
        )  # fmt: skip
    return rows


def _row(aid, name, value, threshold, passed, detail, **extra) -> dict:
    return {
        "id": aid,
        "name": f"{aid} {name}",
        "value": float(value),
        "threshold": float(threshold),
        "passed": bool(passed),
        "detail": detail,
        **extra,
    }


def epsilon2(curves: ErrorCurves, kind: ErrorKind = ErrorKind.PLAIN) -> float:
    """ε2 = sup |u - u*| (N), learned against exact control, over the streets and spacings."""
    if curves.u_hat_plain is None:
        raise JaxpixError("ε2 needs learned curves: pass a synthesizer to error_curves")
    plain = as_enum(ErrorKind, kind, "error kind") is ErrorKind.PLAIN
    hat = curves.u_hat_plain if plain else curves.u_hat_gen
    star = curves.u_star_plain if plain else curves.u_star_gen
    return float(np.max(np.abs(hat - star)))
