"""Lemma 1 (Riccati with the kernel condition), Theorem 2's bound, the assumption checks."""

import jax
import numpy as np
import pytest
import scipy.linalg

import jaxpix as jp
from jaxpix.assumptions import ErrorCurves, Thresholds, check_assumptions, locally_quadratic
from jaxpix.sof import closed_form, matrices, residuals, solve_sof
from jaxpix.uub import bound_scale, bound_terms, error_envelope, theorem2

EQUAL = (60.0, 1500.0, 60.0, 1500.0)  # alpha1/m1 = alpha2/m2 (the project's cars)
UNEQUAL = (120.0, 1500.0, 60.0, 1500.0)


@pytest.mark.parametrize("params", [EQUAL, UNEQUAL, (30.0, 900.0, 80.0, 2000.0)])
@pytest.mark.parametrize("c", [0.3, 2.0])
def test_numerical_sof_solves_the_equations(params, c):
    sol = solve_sof(*params, c)
    A, B, C = matrices(*params, c)
    ric, ker = residuals(sol.P, sol.G, A, B, C)
    scale = np.abs(sol.P).max()
    assert np.abs(ric).max() < 1e-7 * max(1.0, scale) and np.abs(ker).max() < 1e-7 * scale
    assert sol.psd and sol.stable and sol.structure_residual < 1e-6
    # independent reference: scipy's stabilizing ARE solution for Q = C^T C + G^T G
    Q = C.T @ C + np.outer(sol.G, sol.G)
    X = scipy.linalg.solve_continuous_are(A, B, Q, np.eye(1))
    np.testing.assert_allclose(sol.P, X, rtol=1e-6, atol=1e-6 * scale)
    # the policy u = (G - B^T P) x is u = |c| x2, and the loop's poles solve
    # s^2 + (a2/m2) s + |c|/m2 = 0 (plus -a1/m1 for the leader)
    assert sol.gain == pytest.approx(abs(c), rel=1e-6)
    a1, m1, a2, m2 = params
    poles = np.sort_complex(np.concatenate([np.roots([1, a2 / m2, abs(c) / m2]), [-a1 / m1]]))
    np.testing.assert_allclose(np.sort_complex(sol.eigenvalues), poles, atol=1e-8)


def test_closed_form_and_the_printed_typo():
    for params in (EQUAL, UNEQUAL):
        num, cf = solve_sof(*params, 0.9), closed_form(*params, 0.9)
        np.testing.assert_allclose(cf.P, num.P, rtol=1e-6, atol=1e-6)
        assert cf.riccati_residual < 1e-8
    # as printed, p11 solves the equations only when alpha1/m1 = alpha2/m2
    assert closed_form(*EQUAL, 0.9, printed=True).riccati_residual < 1e-8
    assert closed_form(*UNEQUAL, 0.9, printed=True).riccati_residual > 1e-3


def test_sof_bad_input():
    with pytest.raises(jp.JaxpixError, match="c must be a nonzero"):
        solve_sof(*EQUAL, 0.0)
    with pytest.raises(jp.JaxpixError, match="m2 must be a positive"):
        solve_sof(60.0, 1500.0, 60.0, -1.0, 1.0)


def test_theorem2_bound_dominates_the_true_derivative():
    """Φ bounds dV/dt for every state and every |u - u*| <= ε2 (the proof's inequality)."""
    m2, alpha2, eps2, k = 1500.0, 60.0, 300.0, 200.0
    x2 = np.linspace(-20, 20, 401)
    u_star = k * x2 + 30.0 * np.sin(x2)  # sign-preserving, not linear
    w3 = 3.0 * (m2 / alpha2) ** 2
    rng = np.random.default_rng(0)
    X2 = rng.choice(x2, 500)
    X3 = rng.uniform(-10, 10, 500)
    us = np.interp(X2, x2, u_star)
    u = us + rng.uniform(-eps2, eps2, 500)
    # dV/dt along dx2 = -x3, dx3 = -(a2/m2) x3 + u/m2 with V's weights (w1 = 1)
    w2, w4 = -2 * m2 / alpha2, 2 * w3 / m2
    dx2, dx3 = -X3, -(alpha2 / m2) * X3 + u / m2
    vdot = (2 * X2 + w2 * X3 + w4 * us) * dx2 + (w2 * X2 + 2 * w3 * X3) * dx3
    phi, _ = bound_terms((X2[None], X3[None]), us, eps2, m2, alpha2, w3)
    assert np.all(vdot <= phi[0] + 1e-6 * np.abs(phi[0]).max())


def test_theorem2_with_a_pointwise_eps2():
    """The proof bounds the error state by state: with |u - u*| <= ε2(x2) at each state, Φ
    built from ε2(x2) bounds dV/dt. A constant envelope gives the scalar result; a smaller
    one lowers the |x3| floor at x2 = 0 to ε2(0)/α2 and does not grow the radius."""
    m2, alpha2 = 1500.0, 60.0
    x2 = np.linspace(-20, 20, 401)
    u_star = 200.0 * x2 + 30.0 * np.sin(x2)
    env = 50.0 + 10.0 * np.abs(x2)  # N: least at the equilibrium, as the learned error
    rng = np.random.default_rng(2)
    X2, X3 = rng.choice(x2, 2000), rng.uniform(-10, 10, 2000)
    us, e = np.interp(X2, x2, u_star), np.interp(X2, x2, env)
    u = us + e * rng.choice([-1.0, 1.0], X2.size) * rng.uniform(0.9, 1.0, X2.size)
    w3 = 3.0 * (m2 / alpha2) ** 2
    w2, w4 = -2 * m2 / alpha2, 2 * w3 / m2
    dx2, dx3 = -X3, -(alpha2 / m2) * X3 + u / m2
    vdot = (2 * X2 + w2 * X3 + w4 * us) * dx2 + (w2 * X2 + 2 * w3 * X3) * dx3
    phi, _ = bound_terms((X2[None], X3[None]), us, e, m2, alpha2, w3)
    assert np.all(vdot <= phi[0] + 1e-6 * np.abs(phi[0]).max())
    # with the scalar ε2 at equilibrium (50 N) Φ would not bound it: the envelope is needed
    low, _ = bound_terms((X2[None], X3[None]), us, 50.0, m2, alpha2, w3)
    assert np.any(vdot > low[0] + 1e-6 * np.abs(low[0]).max())
    scalar = theorem2(x2, u_star, 300.0, m2=m2, alpha2=alpha2)
    const = theorem2(x2, u_star, np.full_like(x2, 300.0), m2=m2, alpha2=alpha2)
    assert not scalar["eps2_pointwise"] and const["eps2_pointwise"]
    for key in scalar:
        if key != "eps2_pointwise":
            assert const[key] == scalar[key], key
    capped = np.minimum(env, 300.0)  # at most 250 N on this grid
    point = theorem2(x2[::-1], u_star[::-1], capped[::-1], m2=m2, alpha2=alpha2)  # any order
    assert point["x3_floor_mps"] == pytest.approx(50.0 / alpha2)
    assert point["eps2_N"] == pytest.approx(250.0) and point["eps2_at_equilibrium_N"] == 50.0
    assert point["established"] and 0 < point["radius"] <= scalar["radius"]
    r_x2, r_x3 = point["radius_at"]
    assert np.hypot(r_x2, r_x3) == pytest.approx(point["radius"])
    # the envelope: each sample raised to its neighbours' on the sorted grid, in the input's order
    xs = np.array([0.0, -1.0, 2.0, 1.0, -2.0])
    du = np.array([0.0, 5.0, 0.0, 0.0, -1.0])  # sorted by x2: -1, 5, 0, 0, 0 (|du|: 1, 5, 0...)
    np.testing.assert_array_equal(error_envelope(xs, du), [5.0, 5.0, 0.0, 0.0, 5.0])
    # how much smaller an error would establish a bound: found by bisection, and tight
    f = bound_scale(x2, u_star, 2000.0, m2=m2, alpha2=alpha2, tol=1e-3)
    assert not theorem2(x2, u_star, 2000.0, m2=m2, alpha2=alpha2)["established"]
    assert theorem2(x2, u_star, 2000.0 * f, m2=m2, alpha2=alpha2)["established"]
    assert not theorem2(x2, u_star, 2000.0 * (f + 2e-3), m2=m2, alpha2=alpha2)["established"]
    assert bound_scale(x2, u_star, capped, m2=m2, alpha2=alpha2) == 1.0  # already established
    with pytest.raises(jp.JaxpixError, match="one per x2"):
        theorem2(x2, u_star, np.ones(5), m2=m2, alpha2=alpha2)
    with pytest.raises(jp.JaxpixError, match="eps2 must be finite and >= 0 N, got -250.0"):
        theorem2(x2, u_star, -capped, m2=m2, alpha2=alpha2)
    with pytest.raises(jp.JaxpixError, match="one per x2"):
        error_envelope(xs, du[:3])


def test_theorem2_holds_for_the_actuator_limited_plant():
    """With feedforward the plant applies ``applied(u)`` = fbar2 - clip(fbar2 - u, ±F) where
    the proof has u (analyze's "actuator_limited" bound): the follower's force from the
    plant's own right-hand side matches it, applied(u*) keeps u*'s zero and sign, its ε2 is
    at most the unlimited one, and Φ built from applied(u*) bounds the limited plant's
    dV/dt."""
    dyn = jp.CarFollowing(sbar=10.0, feedforward=True).check()
    m2, alpha2, fmax = float(dyn.m2), float(dyn.alpha2), float(dyn.force_max)
    x2 = np.linspace(-20, 20, 401)
    # past the applicable range [fbar2 - F, fbar2 + F] below about -3.6 m and above +5.3 m
    u_star = 900.0 * x2 + 60.0 * np.sin(x2)
    rng = np.random.default_rng(1)
    X2, X3 = rng.choice(x2, 2000), rng.uniform(-10, 10, 2000)
    us = np.interp(X2, x2, u_star)
    u = us + rng.uniform(-700.0, 700.0, X2.size)
    lim, lim_star = np.asarray(dyn.applied(u)), np.asarray(dyn.applied(us))
    fbar2 = float(dyn.fbar2)  # the plant's limit, written out (analyze's float64 form)
    np.testing.assert_allclose(lim, fbar2 - np.clip(fbar2 - u, -fmax, fmax), atol=2e-3)
    assert np.abs(lim_star).max() <= fmax + float(dyn.fbar2) + 1e-3
    assert float(np.asarray(dyn.applied(0.0))) == pytest.approx(0.0, abs=1e-3)
    assert np.all(lim_star * X2 >= -1e-6)  # the sign of u*, so V stays positive definite
    eps2, eps2_lim = np.abs(u - us).max(), np.abs(lim - lim_star).max()
    assert eps2_lim <= eps2 + 1e-3
    far = np.abs(X2) > 6.5  # both forces past the limit, on the same side: no applied error
    assert far.sum() > 100 and np.abs(lim - lim_star)[far].max() < 1e-3
    assert np.abs(u - us)[far].max() > 500  # which the unlimited ε2 counts
    # (dx2, dx3) from the plant's own right-hand side, the leader at cruise (x1 = 0)
    x = np.stack([np.zeros_like(X2), X2, X3, np.zeros_like(X2)], axis=1).astype(np.float32)
    rhs = jax.vmap(lambda xi, ui: dyn.vector_field(0.0, xi, ui))(x, u.astype(np.float32))
    dx2, dx3 = np.asarray(rhs[:, 1], float), np.asarray(rhs[:, 2], float)
    np.testing.assert_allclose(dx3, -(alpha2 / m2) * X3 + lim / m2, rtol=1e-4, atol=1e-4)
    w3 = 3.0 * (m2 / alpha2) ** 2
    w2, w4 = -2 * m2 / alpha2, 2 * w3 / m2
    vdot = (2 * X2 + w2 * X3 + w4 * lim_star) * dx2 + (w2 * X2 + 2 * w3 * X3) * dx3
    phi, _ = bound_terms((X2[None], X3[None]), lim_star, eps2_lim, m2, alpha2, w3)
    assert np.all(vdot <= phi[0] + 1e-6 * np.abs(phi[0]).max())


def test_theorem2_radius_and_bound():
    m2, alpha2 = 1500.0, 60.0
    x2 = np.linspace(-30, 30, 241)
    exact = theorem2(x2, 500.0 * x2, 0.0, m2=m2, alpha2=alpha2)
    assert exact["radius"] < 0.3 and exact["established"]  # no synthesis error: tiny ball
    b1 = theorem2(x2, 500.0 * x2, 200.0, m2=m2, alpha2=alpha2)
    b2 = theorem2(x2, 500.0 * x2, 400.0, m2=m2, alpha2=alpha2)
    assert b1["established"] and b2["established"]
    assert 0 < b1["radius"] < b2["radius"] and b1["ultimate_bound"] < b2["ultimate_bound"]
    assert b1["ultimate_bound"] >= b1["radius"]  # the level set contains the ball
    huge = theorem2(x2, 500.0 * x2, 1e6, m2=m2, alpha2=alpha2)
    assert not huge["established"] and huge["ultimate_bound"] is None
    # that radius is the grid's corner (x2 = 30 m, |x3| = 15 m/s), and says so; b1's is not
    assert huge["radius"] == pytest.approx(np.hypot(30.0, 15.0)) and huge["radius_at_grid_corner"]
    assert not b1["radius_at_grid_corner"]
    with pytest.raises(jp.JaxpixError, match="both sides of 0"):
        theorem2(np.linspace(1, 5, 9), np.ones(9), 1.0, m2=m2, alpha2=alpha2)
    for kwargs, match in (({"m2": -1.0}, "m2"), ({"kappas": []}, "kappas"), ({"n3": 2.5}, "n3")):
        with pytest.raises(jp.JaxpixError, match=match):
            theorem2(x2, 500.0 * x2, 1.0, **{"m2": m2, "alpha2": alpha2, **kwargs})
    with pytest.raises(jp.JaxpixError, match="one force"):
        theorem2(x2, np.ones(5), 1.0, m2=m2, alpha2=alpha2)


def _theorem2_closed_form(k, eps2, m2, alpha2, kappa, w1=1.0):
    """Radius and ultimate bound for a linear u* = k x2, from the proof's Φ and V as
    jaxpix/uub.py's docstring states them (w1 kept; the statement of Φ is checked against
    dV/dt above), with no (x2, x3) grid. Φ > 0 is the inside of an axis-aligned ellipse in
    (|x2|, |x3|), A (|x3| - c3)^2 + C (|x2| - c2)^2 < ρ, whose farthest point from the origin
    is taken on 100,001 points of its boundary; V is the quadratic form z' P z, so max V over
    the ball of radius r is λmax r^2 and the level set's farthest point is at
    r sqrt(λmax / λmin). Both scale with w1, so the result does not depend on it."""
    w3 = kappa * (m2 / alpha2) ** 2 * w1
    w2, w4 = -2 * (m2 / alpha2) * w1, 2 * w3 / m2
    # Φ = -|x3| ((2 (α2/m2) w3 - 2 (m2/α2) w1) |x3| - 2 (w3/m2) ε2) - 2 (w1/α2) |x2| (k|x2| - ε2)
    A, B = 2 * (alpha2 / m2) * w3 - 2 * (m2 / alpha2) * w1, 2 * (w3 / m2) * eps2
    C, D = 2 * (w1 / alpha2) * k, 2 * (w1 / alpha2) * eps2
    rho = B**2 / (4 * A) + D**2 / (4 * C)
    t = np.linspace(0.0, 2 * np.pi, 100_001)
    r = np.max(np.hypot(D / (2 * C) + np.sqrt(rho / C) * np.cos(t),
                        B / (2 * A) + np.sqrt(rho / A) * np.sin(t)))  # fmt: skip
    # V = w1 x2^2 + w2 x2 x3 + w3 x3^2 + w4 k x2^2 / 2
    lam = np.linalg.eigvalsh(np.array([[w1 + w4 * k / 2, w2 / 2], [w2 / 2, w3]]))
    return r, r * np.sqrt(lam[1] / lam[0])


def test_theorem2_radius_and_bound_against_a_closed_form():
    """The grid's radius and bound against the closed form of a linear u*, for one weight
    and for the scan over weights (the smallest bound), within the grid's resolution."""
    m2, alpha2, k, eps2 = 1500.0, 60.0, 500.0, 200.0
    x2 = np.linspace(-30, 30, 601)  # every 0.1 m; x3 every 0.05 m/s
    one = theorem2(x2, k * x2, eps2, m2=m2, alpha2=alpha2, kappas=[3.0], n3=601)
    r, bound = _theorem2_closed_form(k, eps2, m2, alpha2, 3.0)
    assert _theorem2_closed_form(k, eps2, m2, alpha2, 3.0, w1=7.0) == pytest.approx((r, bound))
    assert one["established"] and one["radius"] == pytest.approx(r, abs=0.1)
    assert one["ultimate_bound"] == pytest.approx(bound, abs=0.15)
    kappas = np.geomspace(1.05, 400.0, 12)
    scan = theorem2(x2, k * x2, eps2, m2=m2, alpha2=alpha2, kappas=kappas, n3=601)
    forms = [_theorem2_closed_form(k, eps2, m2, alpha2, c) for c in kappas]
    i = int(np.argmin([b for _, b in forms]))
    assert scan["kappa"] == pytest.approx(kappas[i])
    assert scan["radius"] == pytest.approx(forms[i][0], abs=0.1)
    assert scan["ultimate_bound"] == pytest.approx(forms[i][1], abs=0.15)


def test_theorem2_floor_is_where_u_star_stays_above_eps2():
    """|u*| >= ε2 from the floor outward, not from the first crossing: u* = 500 x2 with a dip
    below ε2 = 1000 N at 4-6 m on the positive side; beyond 2 m on the negative side."""
    x2 = np.linspace(-10, 10, 81)  # every 0.25 m
    u = 500.0 * x2
    dip = (x2 >= 4.0) & (x2 <= 6.0)
    u[dip] = 100.0
    fl = theorem2(x2, u, 1000.0, m2=1500.0, alpha2=60.0)["x2_floor_m"]
    assert fl == [pytest.approx(2.0), pytest.approx(6.25)]
    u[-1] = 0.0  # below ε2 at the edge: no floor on that side
    assert theorem2(x2, u, 1000.0, m2=1500.0, alpha2=60.0)["x2_floor_m"][1] is None


def _curves(norm_fn, sum_sign=1.0):
    s = np.arange(5.5, 30.0, 0.25)
    sbar = 15.0
    x2 = sbar - s
    norm = np.stack([norm_fn(x2), 1.1 * norm_fn(x2)])
    sums = sum_sign * np.sign(x2) * norm
    return ErrorCurves(
        s=s, sbar=sbar, streets=("a", "b"), sum_plain=sums, sum_gen=np.abs(sums) * np.sign(x2),
        norm_plain=norm, norm_gen=norm, dev=0.05 * norm, u_star_plain=sums, u_star_gen=sums,
        eps1=np.full_like(norm, 0.01),
    )  # fmt: skip


def test_assumption_checks_on_known_curves():
    rows = {r["name"]: r for r in check_assumptions(_curves(lambda x2: 0.7 * np.abs(x2)))}
    assert all(r["passed"] for r in rows.values())
    assert rows["A1 background invariance"]["value"] == pytest.approx(0.05, rel=1e-6)
    assert rows["A5 locally quadratic"]["c"] == pytest.approx(0.7 * np.sqrt(0.5 * 1.21 + 0.5), 1e-3)
    flipped = {r["name"]: r for r in check_assumptions(_curves(np.abs, sum_sign=-1.0))}
    assert flipped["A3 error direction (plain)"]["value"] == 0.0
    assert flipped["A3 error direction (generalized)"]["passed"]
    # a norm that dips away from x2 = 0 breaks A4; a linear ||h||^2 is not quadratic (A5)
    wavy = {r["name"]: r for r in check_assumptions(_curves(lambda x: np.abs(np.sin(x))))}
    assert not wavy["A4 monotonic"]["passed"]
    c, r2 = locally_quadratic(np.linspace(-3, 3, 25), np.sqrt(np.abs(np.linspace(-3, 3, 25))), 3)
    assert r2 < 0.9
    with pytest.raises(jp.JaxpixError, match="no spacing"):
        check_assumptions(_curves(np.abs), Thresholds(delta=100.0))


def test_a_solve_that_fails_says_so():
    # a tiny drag against a large c: the scaled equations are badly conditioned and the
    # solver runs out of steps; the result is flagged (or refused), the closed form solves it
    bad = (1.0, 1500.0, 0.3, 1200.0, 2.0)
    res = solve_sof(*bad, throw=False, max_steps=100)
    assert not res.converged and res.steps == 100
    assert res.to_dict()["converged"] is False
    with pytest.raises(jp.JaxpixError, match="did not converge"):
        solve_sof(*bad, max_steps=100)
    cf = closed_form(*bad)
    assert cf.converged and cf.riccati_residual < 1e-6 * np.abs(cf.P).max()
    assert cf.gain == pytest.approx(2.0, rel=1e-6)
    good = solve_sof(*EQUAL, 0.9)
    assert good.converged and 0 < good.steps < 100
