"""Errors raised at jaxpix's API boundary, and the checks that raise them.

Checks run on concrete values only: inside ``jit``/``vmap``/``grad`` the values are tracers,
and each function documents what it does with out-of-range inputs there (clamping, never NaN).
"""

from __future__ import annotations

import math

import jax
import numpy as np


class JaxpixError(ValueError):
    """Bad input at the API boundary. The message is one line: the problem, then the fix."""


def concrete(x) -> np.ndarray | None:
    """``x`` as a numpy array, or None when it is traced (inside jit, vmap or grad)."""
    if isinstance(x, jax.core.Tracer):
        return None
    try:
        v = np.asarray(x)
    except (TypeError, ValueError, jax.errors.ConcretizationTypeError):
        return None
    return v if v.dtype.kind in "biuf" else None


def check_type(name: str, value, cls, what: str | None = None) -> None:
    """A one-line ``JaxpixError`` unless ``value`` is a ``cls``: "``name`` must be ``what``
    (default: a jaxpix.``cls``), got ``type(value)``"."""
    if not isinstance(value, cls):
        what = f"a jaxpix.{cls.__name__}" if what is None else what
        got = "None" if value is None else type(value).__name__
        raise JaxpixError(f"{name} must be {what}, got {got}")


def as_enum(cls, value, what: str):
    """``cls(value)``, or a one-line ``JaxpixError`` naming ``what`` and the valid values."""
    try:
        return cls(value)
    except ValueError:
        names = ", ".join(str(m.value) for m in cls)
        raise JaxpixError(f"unknown {what} {value!r}; use one of {names}") from None


def _numbers(name: str, x) -> np.ndarray | None:
    """``concrete(x)``, refusing text and other values that are plainly not numbers (which
    ``concrete`` passes over as None, so the checks would skip them)."""
    if x is None:
        raise JaxpixError(f"{name} must be a number, got None")
    v = concrete(x)
    if v is None and not isinstance(x, jax.core.Tracer):
        try:
            kind = np.asarray(x).dtype.kind
        except Exception:  # tracers inside a list, objects numpy cannot read: left to JAX
            return None
        if kind in "USc":
            raise JaxpixError(f"{name} must be a real number, got {x!r}")
    return v


def real(name: str, x, fix: str = "") -> float:
    """``x`` as a Python float when it is one real number (a JAX or numpy scalar too), else a
    one-line ``JaxpixError``: for arguments numpy would read as text or arrays."""
    v = concrete(x)
    if isinstance(x, bool) or v is None or v.shape != () or v.dtype.kind == "b":
        fix = f"; {fix}" if fix else ""
        raise JaxpixError(f"{name} must be one real number, got {_short(x)}{fix}")
    return float(v)


def reals(name: str, x, ndim: int, fix: str = "") -> np.ndarray:
    """``x`` as a float64 array of ``ndim`` axes, else a one-line ``JaxpixError``."""
    v = concrete(x)
    if v is None or v.ndim != ndim or v.dtype.kind == "b":
        what = "one number" if ndim == 0 else f"a {ndim}-D array of numbers"
        got = _short(x) if v is None else f"shape {v.shape}"
        fix = f"; {fix}" if fix else ""
        raise JaxpixError(f"{name} must be {what}, got {got}{fix}")
    return v.astype(np.float64)


def _short(x) -> str:
    if hasattr(x, "shape") and np.shape(x) != ():
        return f"an array of shape {tuple(np.shape(x))}"
    text = repr(x)
    return text if len(text) <= 40 and "\n" not in text else f"a {type(x).__name__}"


# jaxpix computes in float32: a float64 value past its range would become inf inside
F32_MAX = float(np.finfo(np.float32).max)


def _finite32(v: np.ndarray) -> np.ndarray:
    return np.isfinite(v) & (np.abs(v.astype(np.float64)) <= F32_MAX)


def check_finite(name: str, x, fix: str) -> None:
    v = _numbers(name, x)
    if v is not None and not np.all(_finite32(v)):
        past = " (past float32's range)" if np.all(np.isfinite(v)) else ""
        raise JaxpixError(f"{name} must be finite, got {_fmt(v, _finite32(v))}{past}; {fix}")


def check_range(
    name: str,
    x,
    lo: float = -math.inf,
    hi: float = math.inf,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    fix: str = "",
) -> None:
    """Raise unless every element of concrete ``x`` lies in the interval (open ends as given)."""
    v = _numbers(name, x)
    if v is None:
        return
    v = v.astype(np.float64)
    ok = _finite32(v)
    ok &= (v > lo) if lo_open else (v >= lo)
    ok &= (v < hi) if hi_open else (v <= hi)
    # a positive value that float32 rounds to 0 (a mass of 1e-46) would divide by zero inside
    under = (v > 0) & (v.astype(np.float32) == 0) if (lo_open and lo == 0) else np.zeros_like(ok)
    ok &= ~under
    if not np.all(ok):
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        fix = f"; {fix}" if fix else ""
        past = (
            " (past float32's range)" if np.all(np.isfinite(v)) and not np.all(_finite32(v)) else ""
        )
        past += " (below float32's range: it rounds to 0)" if np.any(under) else ""
        raise JaxpixError(
            f"{name} must lie in {left}{lo:g}, {hi:g}{right}, got {_fmt(v, ok)}{past}{fix}"
        )


def _fmt(v: np.ndarray, ok: np.ndarray) -> str:
    if v.ndim == 0:
        return f"{float(v):g}"
    return f"an array of shape {v.shape} holding {float(v[~ok].flat[0]):g}"
