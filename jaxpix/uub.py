"""Theorem 2 made computable: the ultimate bound of the learned loop from a measured ε2.

On the decoupled subsystem (x2, x3) (the leader at its cruise speed, the steady force fed
forward) with ``u = vec(K)^T vec(ŷ̄ - y)`` and ``u*(x2) = vec(K)^T vec(H(x2))``, the proof uses

    V = w1 x2^2 + w2 x2 x3 + w3 x3^2 + w4 ∫_0^x2 u*(z) dz,
    w2 = -2 (m2/α2) w1,  w4 = 2 w3 / m2,  w3 > (m2/α2)^2 w1,

and bounds, with |u - u*| <= ε2,

    dV/dt <= Φ = -|x3| ((2 (α2/m2) w3 - 2 (m2/α2) w1) |x3| - 2 (w3/m2) ε2)
                 - 2 (w1/α2) |x2| (|u*(x2)| - ε2).

The proof bounds the error terms pointwise, state by state, so it holds as written with ε2
replaced by any envelope ε2(x2) >= |u - u*| at every state of spacing error x2 (the learned
control sees the spacing through the image, so its error is a function of x2 and of what else
the image shows, the street and the leader, not of x3): ``eps2`` may be one force or one per
x2, and the pointwise form's floor on |x3| at x2 = 0 is ε2(0)/α2, where the scalar form's
is max ε2 / α2.

``theorem2`` evaluates Φ on a grid over the measured x2 range and ``|x3| <= x3_max``: the
radius r outside which Φ <= 0, the level ``max V`` over the ball of radius r, and the ultimate
bound, the largest ||(x2, x3)|| on that level set (scanning w3/w1 for the smallest). Every
quantity is on the grid, so a bound is only as good as the grid's resolution; where the sets
reach the grid's edge, the bound is reported as not established (None) rather than guessed.
V scales with w1, so w1 = 1.
"""

from __future__ import annotations

import numpy as np

from jaxpix.errors import JaxpixError, real, reals


def _cumint(x, f):
    """∫_0^x f on a sorted grid containing values on both sides of 0 (trapezoids)."""
    F = np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(x))])
    return F - np.interp(0.0, x, F)


def bound_terms(x2g, u_star, eps2, m2, alpha2, w3):
    """Φ and V on the grid (x2 along axis 1 of the inputs' meshgrid), w1 = 1; ``eps2`` one
    force or one per x2 (N)."""
    X2, X3 = x2g
    eps2 = np.asarray(eps2, float)  # one per x2 broadcasts along the grid's last axis
    a = alpha2 / m2
    ax3 = np.abs(X3)
    phi = -ax3 * ((2 * a * w3 - 2 / a) * ax3 - 2 * (w3 / m2) * eps2)
    phi = phi - 2 / alpha2 * np.abs(X2) * (np.abs(u_star)[None] - eps2)
    w2, w4 = -2 / a, 2 * w3 / m2
    integral = _cumint(X2[0], u_star)
    V = X2**2 + w2 * X2 * X3 + w3 * X3**2 + w4 * integral[None]
    return phi, V


def _eps2(eps2):
    """(ε2 as a float or a float64 array, whether it is one per x2)."""
    if np.ndim(eps2) == 1:
        return reals("eps2", eps2, 1, "give one force (N), or one per x2"), True
    return real("eps2", eps2, "give one force (N), or one per x2"), False


def error_envelope(x2, du) -> np.ndarray:
    """A pointwise ε2(x2) for ``theorem2`` from |u - u*| (N) measured at ``x2`` (m): each
    sample raised to the larger of its neighbours' on the sorted grid, since between two
    samples the error is not measured (a margin against a peak between them, not a proof)."""
    x2 = reals("x2", x2, 1, "give the spacing errors (m) the forces were sampled at")
    du = reals("du", du, 1, "give one force error (N) per x2")
    if x2.size < 2:
        raise JaxpixError(f"x2 must hold at least 2 spacing errors (m), got {x2.size}")
    if du.shape != x2.shape:
        raise JaxpixError(f"du has shape {du.shape} but x2 has {x2.shape}: give one per x2")
    order = np.argsort(x2)
    d = np.abs(du[order])
    env = np.maximum(d, np.maximum(np.r_[d[1:], d[-1]], np.r_[d[0], d[:-1]]))
    out = np.empty_like(env)
    out[order] = env
    return out


def _floor(d, big) -> float | None:
    """The distance (m) from which |u*| >= ε2 holds at every grid point further out, on one
    side of x2 = 0 (``d``: the side's |x2|; ``big``: |u*| >= ε2 there); None when the
    outermost point is below ε2. Not the first crossing: u* need not be monotone (A4)."""
    order = np.argsort(d)
    d, big = d[order], big[order]
    if d.size == 0 or not big[-1]:
        return None
    small = np.flatnonzero(~big)
    return float(d[small[-1] + 1] if small.size else d[0])


def theorem2(
    x2,
    u_star,
    eps2,
    *,
    m2: float,
    alpha2: float,
    x3_max: float = 15.0,
    n3: int = 301,
    kappas=None,
) -> dict:
    """Theoretical radius and ultimate bound (metres, m/s combined as ||(x2, x3)||) from the
    exact control ``u_star`` (N) sampled at ``x2`` (m) and ``eps2`` (N): one bound on
    |u - u*|, or one per x2 (the module docstring). ``kappas``: the values of w3 / (m2/α2)^2
    scanned (all > 1)."""
    x2 = reals("x2", x2, 1, "give the spacing errors (m) the forces were sampled at")
    u_star = reals("u_star", u_star, 1, "give one force (N) per x2")
    eps2, pointwise = _eps2(eps2)
    m2, alpha2, x3_max = (
        real(n, v) for n, v in (("m2", m2), ("alpha2", alpha2), ("x3_max", x3_max))
    )
    if u_star.shape != x2.shape:
        raise JaxpixError(
            f"u_star has shape {u_star.shape} but x2 has {x2.shape}: give one force (N) per x2"
        )
    for name, v in (("m2", m2), ("alpha2", alpha2), ("x3_max", x3_max)):
        if not (np.isfinite(v) and v > 0):
            raise JaxpixError(f"{name} must be finite and > 0, got {v!r}")
    if not (isinstance(n3, int) and n3 >= 3):
        raise JaxpixError(f"n3 must be a whole number of x3 grid points >= 3, got {n3!r}")
    if pointwise and eps2.shape != x2.shape:
        raise JaxpixError(
            f"eps2 has shape {eps2.shape} but x2 has {x2.shape}: give one force (N), or one per x2"
        )
    order = np.argsort(x2)
    x2, u_star = x2[order], u_star[order]
    eps2 = eps2[order] if pointwise else eps2
    if x2.ndim != 1 or x2.size < 5 or not (x2[0] < 0 < x2[-1]):
        raise JaxpixError("x2 must be a grid of at least 5 values on both sides of 0 (metres)")
    bad = ~(np.isfinite(eps2) & (eps2 >= 0))
    if np.any(bad):
        raise JaxpixError(
            f"eps2 must be finite and >= 0 N, got {np.atleast_1d(eps2)[np.atleast_1d(bad)][0]}; "
            "give one bound on |u - u*| (N), or one per x2"
        )
    if not np.all(np.isfinite(u_star)):
        raise JaxpixError("u_star has non-finite values; check the error curves")
    kappas = np.geomspace(1.05, 400.0, 40) if kappas is None else reals("kappas", kappas, 1)
    if kappas.ndim != 1 or kappas.size == 0 or not np.all(np.isfinite(kappas)):
        raise JaxpixError("kappas must be a non-empty 1-D list of finite values > 1")
    if np.any(kappas <= 1):
        raise JaxpixError("every kappa = w3 / (m2/α2)^2 must exceed 1 (Theorem 2's condition)")
    x3 = np.linspace(-x3_max, x3_max, n3)
    X2, X3 = np.meshgrid(x2, x3)
    R = np.hypot(X2, X3)
    # the largest ball inside the grid (the domain where the bound is evaluated)
    r_dom = min(-x2[0], x2[-1], x3_max)
    entries = []
    for kappa in kappas:
        w3 = kappa * (m2 / alpha2) ** 2
        phi, V = bound_terms((X2, X3), u_star, eps2, m2, alpha2, w3)
        bad = phi > 0
        r = float(R[bad].max()) if bad.any() else 0.0
        at = np.unravel_index(np.argmax(np.where(bad, R, -1.0)), R.shape)
        entry = {"kappa": float(kappa), "w3": float(w3), "r": r, "level": None, "bound": None,
                 "r_at": [float(X2[at]), float(X3[at])] if bad.any() else None}  # fmt: skip
        if r < r_dom:
            level = float(V[R <= max(r, 1e-9)].max()) if r > 0 else 0.0
            inside = V <= level
            edge = np.zeros_like(inside)
            edge[[0, -1], :] = True
            edge[:, [0, -1]] = True
            if not (inside & edge).any():  # the level set closes inside the grid
                entry["level"] = level
                entry["bound"] = float(R[inside].max()) if r > 0 else 0.0
        entries.append(entry)
    closed = [e for e in entries if e["bound"] is not None]
    best = min(closed, key=lambda e: e["bound"]) if closed else min(entries, key=lambda e: e["r"])
    a = alpha2 / m2
    w3 = best["w3"]
    # floors no choice of weights beats: at x2 = 0, |x3| >= ε2(0)/α2 (kappa -> inf), and
    # |u*(x2)| >= ε2(x2)
    big = np.abs(u_star) >= eps2
    x2_pos, x2_neg = _floor(x2[x2 > 0], big[x2 > 0]), _floor(-x2[x2 < 0], big[x2 < 0])
    eps_0 = float(np.interp(0.0, x2, eps2)) if pointwise else eps2
    return {
        "x3_floor_mps": float(eps_0 / alpha2),
        "x2_floor_m": [x2_neg, x2_pos],
        "eps2_N": float(np.max(eps2)),
        "eps2_pointwise": pointwise,
        "eps2_at_equilibrium_N": eps_0,
        "w1": 1.0,
        "w2": -2.0 / a,
        "w3": w3,
        "w4": 2.0 * w3 / m2,
        "kappa": best["kappa"],
        "radius": best["r"],
        # (x2 m, x3 m/s): the farthest point where the bound allows dV/dt > 0
        "radius_at": best["r_at"],
        "level": best["level"],
        "ultimate_bound": best["bound"],
        "domain_radius": float(r_dom),
        # dV/dt > 0 out to the grid's farthest point: the true radius may be larger
        "radius_at_grid_corner": bool(best["r"] >= float(R.max()) - 1e-9),
        "established": best["bound"] is not None,
    }


def bound_scale(
    x2, u_star, eps2, *, m2: float, alpha2: float, tol: float = 0.01, **kwargs
) -> float | None:
    """The largest factor f <= 1 (to ``tol``, in (0, 1)) by which the synthesis error ``eps2``
    (one force or one per x2, N) may be scaled for ``theorem2`` to establish a bound: how much
    smaller the error would have to be, alike at every x2. Exact by monotonicity: Φ grows with
    ε2 and V does not depend on it, so a smaller error never loses a bound. 0.0 means below
    ``tol``. None when even f = 0 gives none, which needs V's level sets to reach the grid's
    edge with Φ <= 0 everywhere: u* far from A4's shape, or a domain too small for its grid."""
    eps2, _ = _eps2(eps2)
    tol = real("tol", tol, "give the factor's tolerance, e.g. 0.01")
    if not 0 < tol < 1:
        raise JaxpixError(f"tol must be in (0, 1), got {tol!r}; e.g. 0.01")
    run = lambda f: theorem2(x2, u_star, eps2 * f, m2=m2, alpha2=alpha2,  # noqa: E731
                             **kwargs)["established"]  # fmt: skip
    if run(1.0):
        return 1.0
    if not run(0.0):
        return None
    lo, hi = 0.0, 1.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if run(mid) else (lo, mid)
    return lo
