"""Static output feedback on pixels (the paper's Figs. 3 and 4), and the reference views.

Gain convention. ``K`` is in throttle per unit *mean* pixel error, so it means the same at any
resolution: the force error is ``u = force_max * mean(K * e)`` newtons, the mean over all
H x W x 3 values. The paper's experiment used ``throttle = sum(e) / 50`` on 128 x 128 RGB
images in [0, 1], that is ``K = 128 * 128 * 3 / 50 = 983.04`` (``PAPER_GAIN``) here.

Error images:
* plain (Fig. 3): ``e = ybar - y``;
* generalized (Fig. 4): ``e = |y - y0| - |ybar - y0|`` with ``y0`` the background without the
  car, whose sign no longer depends on whether the car is darker or brighter than the street
  (the paper's 3x3 example).

A reference supplies ``ybar`` (and ``y0``) from the current frame. ``OracleReference`` renders
them exactly (the paper's Problem 1); ``LearnedReference`` synthesizes them from the frame with
the trained network (Problem 2).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float

from jaxpix.camera import Camera
from jaxpix.errors import JaxpixError, check_finite
from jaxpix.renderer import draw_leader, render_background
from jaxpix.scene import Leader, Street
from jaxpix.synthesizer import Synthesizer

BACKGROUND_SOURCES = ("render", "synth")

PAPER_GAIN = 128 * 128 * 3 / 50  # = 983.04: the paper's K = (1/50) 1 on 128 x 128 x 3
CONTROLLERS = ("plain", "generalized")


@struct.dataclass
class Scene:
    """What the follower's camera sees: camera (sizes static), street Omega and leader Theta."""

    camera: Camera
    street: Street
    leader: Leader


@struct.dataclass
class OracleReference:
    """The exact reference of Problem 1: ``ybar = I_Cam(sbar, Theta, Omega)`` and the
    background ``y0``, both rendered at the camera's current position.

    A reference has ``__call__(scene, y, sbar, position) -> (ybar, y0)`` (from the frame
    alone, as a learned synthesizer works) and ``observe(scene, spacing, sbar, position) ->
    (y, ybar, y0)`` (the frame and both references; here one background render serves all
    three)."""

    def __call__(self, scene: Scene, y, sbar, position):
        y0 = render_background(scene.camera, scene.street, position)
        ybar, _ = draw_leader(scene.camera, scene.leader, sbar, y0)
        return ybar, y0

    def observe(self, scene: Scene, spacing, sbar, position):
        y0 = render_background(scene.camera, scene.street, position)
        y, _ = draw_leader(scene.camera, scene.leader, spacing, y0)
        ybar, _ = draw_leader(scene.camera, scene.leader, sbar, y0)
        return y, ybar, y0


@struct.dataclass
class LearnedReference:
    """The reference of Problem 2: ``ybar = I_Syn(sbar, y)`` synthesized from the current
    frame by the trained network, every frame, inside the loop's graph.

    The generalized error's background ``y0`` is ``"synth"``, ``I_Syn(s0, y)`` with a large
    ``s0`` (metres), the car pushed far away as the paper suggests, or ``"render"``, the street
    rendered without the car (static)."""

    synth: Synthesizer
    s0: float | Float[Array, ""] = 40.0
    background: str = struct.field(pytree_node=False, default="synth")

    def check(self, camera: Camera) -> LearnedReference:
        if self.background not in BACKGROUND_SOURCES:
            raise JaxpixError(f"unknown background source {self.background!r}; use render or synth")
        check_finite("s0", self.s0, "give the background spacing in metres")
        self.synth.check(camera)
        return self

    def _y0(self, y, rendered):
        return rendered() if self.background == "render" else self.synth(y, self.s0)

    def __call__(self, scene: Scene, y, sbar, position):
        bg = lambda: render_background(scene.camera, scene.street, position)  # noqa: E731
        return self.synth(y, sbar), self._y0(y, bg)

    def observe(self, scene: Scene, spacing, sbar, position):
        bg = render_background(scene.camera, scene.street, position)
        y, _ = draw_leader(scene.camera, scene.leader, spacing, bg)
        return y, self.synth(y, sbar), self._y0(y, lambda: bg)


@struct.dataclass
class PixelController:
    """``u = force_max * mean(K * e)``; ``gain`` is a scalar or an (H, W, 3) map (a leaf, so it
    can be differentiated and vmapped); ``kind`` is ``"plain"`` or ``"generalized"`` (static).

    ``kd`` (throttle seconds, optional) adds a derivative term on the frame-to-frame change of
    the error image, ``force_max * mean(kd * (e_k - e_{k-1}) / dt)``: the sampled loop then
    carries the previous error image (``None``: no derivative term, no memory)."""

    gain: Float[Array, "..."] | float = PAPER_GAIN
    kind: str = struct.field(pytree_node=False, default="plain")
    kd: Float[Array, ""] | None = None

    def check(self, camera: Camera) -> PixelController:
        if self.kind not in CONTROLLERS:
            raise JaxpixError(
                f"unknown controller {self.kind!r}; use one of {', '.join(CONTROLLERS)}"
            )
        shape = np.shape(self.gain)
        if shape not in ((), camera.shape):
            raise JaxpixError(
                f"gain must be a scalar or an array of the image shape {camera.shape}, "
                f"got shape {shape}"
            )
        check_finite("gain", self.gain, "give finite throttle per unit mean pixel error")
        if self.kd is not None:
            if np.shape(self.kd) != ():
                raise JaxpixError(f"kd must be a scalar, got shape {np.shape(self.kd)}")
            check_finite("kd", self.kd, "give a finite derivative gain in throttle seconds")
        return self

    def error(self, ybar, y, y0):
        """The error image e."""
        if self.kind == "plain":
            return ybar - y
        return jnp.abs(y - y0) - jnp.abs(ybar - y0)

    def __call__(self, force_max, ybar, y, y0):
        """Force error u (N)."""
        return force_max * jnp.mean(self.gain * self.error(ybar, y, y0))

    def output(self, scene: Scene, dynamics, reference, x, position):
        """Force error (N) at error state ``x``, the camera at ``position``: render, reference,
        error image, gain (the proportional part only)."""
        y, ybar, y0 = reference.observe(scene, dynamics.spacing(x), dynamics.sbar, position)
        return self(dynamics.force_max, ybar, y, y0)

    def output_with_memory(self, scene: Scene, dynamics, reference, x, position, e_prev, dt):
        """``(u, e)``: the force error with the derivative term against the previous frame's
        error image ``e_prev`` (None on the first frame: no derivative), and this frame's e."""
        y, ybar, y0 = reference.observe(scene, dynamics.spacing(x), dynamics.sbar, position)
        e = self.error(ybar, y, y0)
        u = dynamics.force_max * jnp.mean(self.gain * e)
        if e_prev is not None:
            u = u + dynamics.force_max * jnp.mean(self.kd * (e - e_prev)) / dt
        return u, e


@struct.dataclass
class LinearFeedback:
    """``u = -gain . (x1, x2, x3)`` (N): the camera replaced by a linear measurement of the
    state, for checking the integration against linear-systems references."""

    gain: Float[Array, "3"] = (0.0, -500.0, 1000.0)

    def __post_init__(self):
        if isinstance(self.gain, tuple | list):
            object.__setattr__(self, "gain", jnp.asarray(self.gain, jnp.float32))

    def check(self, camera: Camera) -> LinearFeedback:
        if np.shape(self.gain) != (3,):
            raise JaxpixError(
                f"linear feedback gain must have 3 entries, got {np.shape(self.gain)}"
            )
        return self

    def output(self, scene, dynamics, reference, x, position):
        return -jnp.dot(self.gain, x[:3])
