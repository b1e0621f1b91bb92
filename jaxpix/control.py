"""Static output feedback on pixels (the paper's Figs. 3 and 4): error images, gains and the
controllers the closed loop runs.

Gain convention. ``K`` is in throttle per unit *mean* pixel error, so it means the same at any
resolution: the force error is ``u = force_max * mean(K * e)`` newtons (``force_error``), the
mean over all H x W x 3 values. The paper's experiment used ``throttle = sum(e) / 50`` on
128 x 128 RGB images in [0, 1], that is ``K = 128 * 128 * 3 / 50 = 983.04`` (``PAPER_GAIN``).

Error images (``error_image``):
* plain (Fig. 3): ``e = ybar - y``;
* generalized (Fig. 4): ``e = |y - y0| - |ybar - y0|`` with ``y0`` the background without the
  car, whose sign no longer depends on whether the car is darker or brighter than the street
  (the paper's 3x3 example).

A controller is declared by ``AbstractController`` and carries its memory explicitly, the optax
way: ``state = controller.init(obs)`` on the first frame, then ``u, state =
controller.step(state, obs)`` every frame. The loop knows nothing else about it, so a new
controller (filtered, delayed, ...) is one class.
"""

from __future__ import annotations

import abc
import enum
import functools
from typing import Any, ClassVar, Self

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float

from jaxpix.camera import Camera
from jaxpix.errors import JaxpixError, as_enum, check_finite

# Moved: these names live in jaxpix.scene and jaxpix.reference; kept importable from here.
from jaxpix.reference import LearnedReference, OracleReference  # noqa: F401
from jaxpix.scene import Scene  # noqa: F401

PAPER_GAIN = 128 * 128 * 3 / 50  # = 983.04: the paper's K = (1/50) 1 on 128 x 128 x 3

Image = Float[Array, "H W 3"]


class ErrorKind(enum.StrEnum):
    """Which error image a pixel controller feeds back."""

    PLAIN = "plain"  # Fig. 3: ybar - y
    GENERALIZED = "generalized"  # Fig. 4: |y - y0| - |ybar - y0|


# Pixel values within this of each other count as equal for the derivative of the generalized
# error's |.| (values in [0, 1]: a 40th of an 8-bit level). See ``pixel_abs``.
KINK_WIDTH = 1e-4


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def pixel_abs(x, width: float = KINK_WIDTH):
    """``|x|`` exactly, with the derivative ``x / sqrt(x^2 + width^2)``: sign(x) wherever
    ``|x| >> width``, and 0 at the kink instead of a sign that rounding picks.

    The generalized error's |y - y0| needs it. A learned background y0 = I_Syn(s0, y) copies
    the frame's background to a few 1e-6 (the median pixel), so there the sign of y - y0 flips
    with rounding, and the exact derivative sign(y - y0) (dy - dy0) adds up noise. For the
    shipped synthesizer at one frame, d u / d position came out +4224 N/m against a secant
    slope of -1078 N/m; through 20 frames the closed-loop gradient was 3.5-19 % off and
    changed when the loop recomputed a frame instead of storing it. With this derivative
    both agree with central finite differences of the exact force (-1079 N/m; the loop to
    0.15 % or better)."""
    return jnp.abs(x)


@pixel_abs.defjvp
def _pixel_abs_jvp(width, primals, tangents):
    (x,), (t,) = primals, tangents
    # at least float32: in float16 width^2 is 0, and the slope at 0 would be 0 / 0
    xf = x.astype(jnp.promote_types(x.dtype, jnp.float32))
    slope = xf * jax.lax.rsqrt(xf * xf + jnp.asarray(width, xf.dtype) ** 2)
    return jnp.abs(x), slope.astype(x.dtype) * t


def _broadcast(what: str, fix: str, *arrays) -> None:
    """A one-line error for arrays whose shapes (static, also under jit) cannot combine."""
    for a in arrays:
        if isinstance(a, str | bytes | list | tuple) or a is None:
            raise JaxpixError(f"{what} must be arrays, got a {type(a).__name__}; {fix}")
    shapes = [np.shape(a) for a in arrays]
    try:
        np.broadcast_shapes(*shapes)
    except ValueError:
        got = ", ".join("x".join(map(str, s)) or "scalar" for s in shapes)
        raise JaxpixError(f"{what} have shapes {got}, which do not broadcast; {fix}") from None


def error_image(kind: ErrorKind, ybar, y, y0):
    """The error image e (same shape as the images; any leading batch axes). The
    generalized one's |.| is ``pixel_abs``: exact values, a derivative that ignores
    differences below ``KINK_WIDTH``."""
    kind = as_enum(ErrorKind, kind, "error image")
    _broadcast("error_image's ybar, y and y0", "give images of one size, H x W x 3", ybar, y, y0)
    if kind is ErrorKind.PLAIN:
        return ybar - y
    return pixel_abs(y - y0) - pixel_abs(ybar - y0)


def force_error(force_max, gain, e, axis=None):
    """``force_max * mean(gain * e)`` (N): the gain convention, written once. ``axis``: the
    image axes to average over when ``e`` carries batch axes (default: all)."""
    _broadcast("force_error's gain and e", "give a gain of the image's shape or one number",
               gain, e)  # fmt: skip
    return force_max * jnp.mean(gain * e, axis=axis)


@struct.dataclass
class Observation:
    """What a controller sees at one frame: the camera frame ``y``, the reference ``ybar`` and
    background ``y0`` (H x W x 3 in [0, 1]); the error state ``x`` = (x1, x2, x3, p) (m, m,
    m/s, m), for state-feedback baselines only; the plant's ``force_max`` (N) and the frame
    interval ``dt`` (s)."""

    y: Image
    ybar: Image
    y0: Image
    x: Float[Array, "4"]
    force_max: Float[Array, ""]
    dt: Float[Array, ""]


class AbstractController(abc.ABC):
    """A feedback law from an ``Observation`` to the force error u (N).

    ``stateful``: whether ``step`` uses memory from earlier frames (then the loop needs frames:
    the sampled mode). Subclasses are pytrees (``flax.struct.dataclass``), so their gains can
    be vmapped and differentiated."""

    stateful: ClassVar[bool] = False

    def check(self, camera: Camera) -> Self:
        """Validate concrete settings against ``camera`` (outside jit); returns ``self``."""
        return self

    def init(self, obs: Observation) -> Any:
        """The memory before the first frame (a pytree; ``()`` for none)."""
        return ()

    @abc.abstractmethod
    def step(self, state: Any, obs: Observation) -> tuple[Float[Array, ""], Any]:
        """``(u, state)``: this frame's force error (N) and the memory for the next frame."""

    def __call__(self, obs: Observation) -> Float[Array, ""]:
        """The force error of a single frame, from fresh memory (N)."""
        return self.step(self.init(obs), obs)[0]


def _check_gain(name: str, gain, camera: Camera) -> None:
    shape = np.shape(gain)
    if shape not in ((), camera.shape):
        raise JaxpixError(
            f"{name} must be a scalar or an array of the image shape {camera.shape}, "
            f"got shape {shape}"
        )
    check_finite(name, gain, "give finite throttle per unit mean pixel error")


@struct.dataclass
class PixelController(AbstractController):
    """``u = force_max * mean(K * e)``; ``gain`` is a scalar or an (H, W, 3) map (a leaf, so it
    can be differentiated and vmapped); ``kind`` is an ``ErrorKind`` (static)."""

    gain: Float[Array, "..."] | float = PAPER_GAIN
    kind: ErrorKind = struct.field(pytree_node=False, default=ErrorKind.PLAIN)

    def __post_init__(self):
        object.__setattr__(self, "kind", as_enum(ErrorKind, self.kind, "controller"))

    def check(self, camera: Camera) -> PixelController:
        _check_gain("gain", self.gain, camera)
        return self

    def error(self, ybar, y, y0):
        """The error image e."""
        return error_image(self.kind, ybar, y, y0)

    def force(self, force_max, ybar, y, y0):
        """The force error u (N) from the images directly."""
        return force_error(force_max, self.gain, error_image(self.kind, ybar, y, y0))

    def step(self, state, obs: Observation):
        return self.force(obs.force_max, obs.ybar, obs.y, obs.y0), state


@struct.dataclass
class PDController(AbstractController):
    """A proportional pixel gain plus a derivative term on the frame-to-frame change of the
    error image: ``u = force_max * mean(kp e_k + kd (e_k - e_{k-1}) / dt)``, the paper's "loop
    on the speed" with one frame of memory. ``kp`` as ``PixelController.gain``; ``kd`` a scalar
    in throttle seconds. The memory is the previous frame's mean error (a scalar ``kd`` makes
    ``mean(kd (e_k - e_{k-1})) = kd (mean e_k - mean e_{k-1})``, so no image is carried); on the
    first frame it is the frame's own, so there is no derivative kick at t = 0."""

    stateful: ClassVar[bool] = True

    kp: Float[Array, "..."] | float = PAPER_GAIN
    kd: Float[Array, ""] | float = 0.0
    kind: ErrorKind = struct.field(pytree_node=False, default=ErrorKind.GENERALIZED)

    def __post_init__(self):
        object.__setattr__(self, "kind", as_enum(ErrorKind, self.kind, "controller"))

    def check(self, camera: Camera) -> PDController:
        _check_gain("kp", self.kp, camera)
        if np.shape(self.kd) != ():
            raise JaxpixError(f"kd must be a scalar, got shape {np.shape(self.kd)}")
        check_finite("kd", self.kd, "give a finite derivative gain in throttle seconds")
        return self

    def init(self, obs: Observation):
        return jnp.mean(error_image(self.kind, obs.ybar, obs.y, obs.y0))

    def step(self, state, obs: Observation):
        e = error_image(self.kind, obs.ybar, obs.y, obs.y0)
        e_mean = jnp.mean(e)
        u = (
            force_error(obs.force_max, self.kp, e)
            + obs.force_max * self.kd * (e_mean - state) / obs.dt
        )
        return u, e_mean


@struct.dataclass
class LinearFeedback(AbstractController):
    """``u = -gain . (x1, x2, x3)`` (N): the camera replaced by a linear measurement of the
    state, for checking the integration against linear-systems references (the loop's unused
    renders are dead code to XLA)."""

    gain: Float[Array, "3"] = (0.0, -500.0, 1000.0)

    def __post_init__(self):
        if isinstance(self.gain, tuple | list):
            object.__setattr__(self, "gain", jnp.asarray(self.gain, jnp.float32))

    def check(self, camera: Camera) -> LinearFeedback:
        if np.shape(self.gain) != (3,):
            raise JaxpixError(
                f"linear feedback gain must have 3 entries, got {np.shape(self.gain)}"
            )
        check_finite("linear feedback gain", self.gain, "give three finite numbers")
        return self

    def step(self, state, obs: Observation):
        return -jnp.dot(self.gain, obs.x[:3]), state


_MOVED = {
    "CONTROLLERS": "use jaxpix.control.ErrorKind",
    "BACKGROUND_SOURCES": "use jaxpix.reference.BackgroundSource",
}


def __getattr__(name: str):  # names that moved, with where they went
    if name in _MOVED:
        raise AttributeError(f"{__name__}.{name} is gone: {_MOVED[name]}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
