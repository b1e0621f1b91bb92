"""Lemma 1 and Appendix A made computable: static output feedback for car-following.

The linearised error dynamics ``dx/dt = A x + B u`` on ``x = (x1, x2, x3)`` with the pixel
output locally ``h(x)^T h(x) = c^2 x2^2`` (assumption A5), ``C = [0, c, 0]``. Lemma 1 asks for
``P = P^T >= 0`` and a row ``G`` with

    0 = A^T P + P A - P B B^T P + C^T C + G^T G          (the Riccati equation)
    0 = N (A^T P + P A) N,   N = I - C^T (C C^T)^-1 C     (the kernel condition)

and the policy ``u = (G - B^T P) x`` then depends on ``x2`` alone: a static output feedback.

Counting: 6 Riccati + 3 kernel equations in 6 + 3 unknowns, but with the kernel structure the
(1,1), (1,3) and (3,3) Riccati entries force ``G1 = b p13``, ``G3 = b p33`` (b = 1/m2) and the
rest leave a one-parameter family, labelled by ``G2`` (``G2^2 = b^2 p23^2 - c^2``). The
appendix's closed form is the member with ``G2 = 0``; ``solve_sof`` finds it numerically
(optimistix's trust-region dogleg on the residuals of all the equations plus ``G2 = 0``), from
a generic start, in float64, says whether it converged, and reports the residual, ``P >= 0``
and the closed-loop eigenvalues.

The appendix as printed has a typo in ``p11``: its numerator's last term reads
``|c|^2 (m1/a1)(m2/a2) / (m1/a1 + m1/a1)``; the equations give ``/ (m1/a1 + m2/a2)``
(``= |c|^2 / (a1/m1 + a2/m2)``). Both agree when ``a1/m1 = a2/m2``. ``closed_form(...,
printed=True)`` evaluates the printed formula, to show where it stops solving the equations.
"""

from __future__ import annotations

import dataclasses
import math
import numbers

import numpy as np

from jaxpix.errors import JaxpixError, real


@dataclasses.dataclass(frozen=True)
class SOFResult:
    """A solution of Lemma 1's equations. ``gain``: the static output-feedback force per metre
    of spacing error, ``u = gain * x2`` (N/m) (``gain / c`` per unit of the output ``c x2``)."""

    P: np.ndarray  # (3, 3)
    G: np.ndarray  # (3,)
    gain: float
    eigenvalues: np.ndarray  # of A + B K, K = G - B^T P
    riccati_residual: float  # max abs entry
    kernel_residual: float
    structure_residual: float  # |K1| + |K3|: how far u is from depending on x2 alone
    min_eigenvalue_P: float
    converged: bool = True  # the numerical solve succeeded (a closed form: always)
    steps: int = 0  # solver steps taken (0: a closed form)

    @property
    def psd(self) -> bool:
        return self.min_eigenvalue_P >= -1e-9 * max(1.0, float(np.abs(self.P).max()))

    @property
    def stable(self) -> bool:
        return bool(np.all(self.eigenvalues.real < 0))

    def to_dict(self) -> dict:
        return {
            "P": self.P.tolist(),
            "G": self.G.tolist(),
            "gain_N_per_m": self.gain,
            "eigenvalues": [[float(e.real), float(e.imag)] for e in self.eigenvalues],
            "riccati_residual": self.riccati_residual,
            "kernel_residual": self.kernel_residual,
            "structure_residual": self.structure_residual,
            "min_eigenvalue_P": self.min_eigenvalue_P,
            "psd": self.psd,
            "stable": self.stable,
            "converged": self.converged,
            "steps": self.steps,
        }


def matrices(alpha1: float, m1: float, alpha2: float, m2: float, c: float):
    """(A, B, C) of the appendix, float64."""
    alpha1, m1, alpha2, m2 = (
        real(name, v, "give N s/m or kg")
        for name, v in (("alpha1", alpha1), ("m1", m1), ("alpha2", alpha2), ("m2", m2))
    )
    c = real("c", c, "the error's output scale (assumption A5)")
    for name, v in (("alpha1", alpha1), ("m1", m1), ("alpha2", alpha2), ("m2", m2)):
        if not (np.isfinite(v) and v > 0):
            raise JaxpixError(f"{name} must be a positive finite number, got {v}")
    if not (np.isfinite(c) and c != 0):
        raise JaxpixError(
            f"c must be a nonzero finite number (assumption A5), got {c}; "
            "fit it from the error images with assumptions.locally_quadratic"
        )
    A = np.array([[-alpha1 / m1, 0.0, 0.0], [1.0, 0.0, -1.0], [0.0, 0.0, -alpha2 / m2]])
    B = np.array([[0.0], [0.0], [1.0 / m2]])
    C = np.array([[0.0, c, 0.0]])
    return A, B, C


def residuals(P, G, A, B, C) -> tuple[np.ndarray, np.ndarray]:
    """The Riccati matrix and the kernel-condition matrix at (P, G)."""
    G = np.reshape(G, (1, 3))
    M = A.T @ P + P @ A
    ric = M - P @ B @ B.T @ P + C.T @ C + G.T @ G
    N = np.eye(3) - C.T @ np.linalg.inv(C @ C.T) @ C
    return ric, N @ M @ N


def _result(P, G, A, B, C, *, converged: bool = True, steps: int = 0) -> SOFResult:
    ric, ker = residuals(P, G, A, B, C)
    K = (np.reshape(G, (1, 3)) - B.T @ P)[0]
    return SOFResult(
        P=P,
        G=np.reshape(G, 3),
        gain=float(K[1]),
        eigenvalues=np.linalg.eigvals(A + B @ K[None]),
        riccati_residual=float(np.abs(ric).max()),
        kernel_residual=float(np.abs(ker).max()),
        structure_residual=float(abs(K[0]) + abs(K[2])),
        min_eigenvalue_P=float(np.linalg.eigvalsh((P + P.T) / 2).min()),
        converged=converged,
        steps=steps,
    )


def closed_form(
    alpha1: float, m1: float, alpha2: float, m2: float, c: float, *, printed: bool = False
) -> SOFResult:
    """Appendix A's P and G (eqs. for p11, p22, p33, G1..G3 and the kernel-structured P).
    ``printed=True`` uses p11 exactly as printed (with its ``m1/a1 + m1/a1`` typo)."""
    A, B, C = matrices(alpha1, m1, alpha2, m2, c)
    a1, a2, ac = alpha1 / m1, alpha2 / m2, abs(c)
    r1, r2 = m1 / alpha1, m2 / alpha2
    tail = r1 * r2 / (r1 + r1) if printed else r1 * r2 / (r1 + r2)
    p22 = ac * alpha2 + ac**2 * m2 / alpha2
    p33 = ac * m2**2 / alpha2
    p11 = (ac * alpha2 + ac**2 * m2 / alpha2 - ac**2 * tail) / (
        ac * alpha1 / (alpha1 * m2 + alpha2 * m1) + a1**2
    )
    p12, p23 = a1 * p11, -a2 * p33
    p13 = -(a1 * p11 + a2 * p33) / (a1 + a2)
    P = np.array([[p11, p12, p13], [p12, p22, p23], [p13, p23, p33]])
    G = np.array(
        [-(alpha1 * m2 * p11 + alpha2 * m1 * p33) / (alpha1 * m2**2 + alpha2 * m1 * m2), 0.0,
         ac * m2 / alpha2]
    )  # fmt: skip
    return _result(P, G, A, B, C)


def _unpack(z, xp=np):
    P = xp.stack([xp.stack([z[0], z[1], z[2]]), xp.stack([z[1], z[3], z[4]]),
                  xp.stack([z[2], z[4], z[5]])])  # fmt: skip
    return P, z[6:9]


def solve_sof(
    alpha1: float,
    m1: float,
    alpha2: float,
    m2: float,
    c: float,
    *,
    g2: float = 0.0,
    tol: float = 1e-9,
    max_steps: int = 500,
    throw: bool = True,
) -> SOFResult:
    """Solve Lemma 1's coupled equations numerically for the member with ``G2 = g2`` of the
    solution family: optimistix's trust-region dogleg on the stacked residuals (Riccati,
    kernel condition, ``u`` independent of x1 and x3, ``G2 = g2``) with an exact Jacobian, in
    float64 and in variables scaled by the closed form's magnitudes, from a generic start.

    The result's ``converged`` says whether the solver succeeded, every scaled residual is
    below ``tol`` and P >= 0; if not, ``throw=True`` raises, ``throw=False`` returns it
    flagged."""
    import jax
    import jax.numpy as jnp
    import optimistix as optx

    if not (isinstance(tol, numbers.Real) and tol > 0 and math.isfinite(tol)):
        raise JaxpixError(f"tol must be a positive number (a residual bound), got {tol!r}")
    A, B, C = matrices(alpha1, m1, alpha2, m2, c)
    g2 = real("g2", g2, "give the solution family's G2 member")
    # a generic start: the right signs and orders of magnitude, not the solution
    scale_p = abs(c) * m2**2 / alpha2 + abs(c) * alpha2 + 1.0
    scale_g = abs(c) * m2 / alpha2 + 1.0
    weight = 1.0 / max(1.0, c**2)
    iu = np.triu_indices(3)

    with jax.enable_x64(True):
        scale = jnp.asarray([scale_p] * 6 + [scale_g] * 3)
        Aj, Bj, Cj = (jnp.asarray(m) for m in (A, B, C))
        Nj = jnp.eye(3) - Cj.T @ jnp.linalg.inv(Cj @ Cj.T) @ Cj

        def fn(zs, args):
            P, G = _unpack(zs * scale, jnp)
            M = Aj.T @ P + P @ Aj
            ric = M - P @ Bj @ Bj.T @ P + Cj.T @ Cj + jnp.outer(G, G)
            K = G - (Bj.T @ P)[0]
            return jnp.concatenate([weight * ric[iu], weight * (Nj @ M @ Nj)[iu],
                                    jnp.stack([K[0], K[2], G[1] - g2]) / scale_g])  # fmt: skip

        z0 = jnp.asarray([1.0, 0.3, -0.5, 1.0, -0.5, 1.0, -0.5, 0.0, 1.0])
        # dogleg: on these residuals it converged in 10-30 steps where Levenberg-Marquardt
        # needed hundreds or stalled (measured over the test cases)
        solver = optx.Dogleg(rtol=tol * 1e-3, atol=tol * 1e-3)
        sol = optx.least_squares(fn, solver, z0, max_steps=max_steps, throw=False)
        z = np.asarray(sol.value * scale)
        worst = float(jnp.max(jnp.abs(fn(sol.value, None))))
    solved = bool(sol.result == optx.RESULTS.successful) and worst < tol
    P, G = _unpack(z)
    res = _result(P, G, A, B, C, steps=int(sol.stats["num_steps"]))
    res = dataclasses.replace(res, converged=solved and res.psd)
    if not res.converged and throw:
        if solved:
            raise JaxpixError(
                f"the Riccati solve found a P that is not positive semidefinite (smallest "
                f"eigenvalue {res.min_eigenvalue_P:.3g}), not a solution of Lemma 1; use "
                "closed_form(...) where g2 = 0, or throw=False to inspect it"
            )
        why = "did not converge" if sol.result != optx.RESULTS.successful else "stalled"
        raise JaxpixError(
            f"the Riccati solve {why} (scaled residual {worst:.2g} after "
            f"{res.steps} steps): the equations may have no solution with G2 = {g2:g} for "
            "these parameters; use closed_form(...) where g2 = 0, or throw=False to inspect it"
        )
    return res
