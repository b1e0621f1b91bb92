"""Car-following error dynamics, the paper's eq. (1), with an actuator that saturates.

Error coordinates (the paper's Fig. 1): ``x1 = vbar - v1`` (leader speed error, m/s),
``x2 = sbar - s`` (spacing error, m), ``x3 = vbar - v2`` (follower speed error, m/s), and the
force error ``u = fbar2 - f2`` (N), where ``fbar2 = alpha2 * vbar`` is the force that holds the
follower at the leader's cruise speed ``vbar``:

    dx1/dt = -(alpha1/m1) x1
    dx2/dt = x1 - x3
    dx3/dt = -(alpha2/m2) x3 + u_applied / m2

A fourth state, the follower's travelled distance ``p`` (m), moves the camera along the
street: dp/dt = v2 = vbar - x3. It does not enter eq. (1).

The controller's output is a force error ``u``. The engine applies
``f2 = clip(feedforward - u, -force_max, force_max)`` with ``feedforward = fbar2`` when the
steady-state force is fed forward (the paper's error coordinates assume it) or 0 (its CARLA
experiment drove the throttle from the pixel error alone, so the follower needs a standing
pixel error, hence a spacing offset, to hold cruise speed). ``u_applied = fbar2 - f2``.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct
from jaxtyping import Array, Float

from jaxpix.errors import JaxpixError, check_finite, check_range


@struct.dataclass
class CarFollowing:
    """Vehicle and regulation parameters (pytree leaves; ``feedforward`` is static).

    Defaults: two 1500 kg cars with linear drag 60 N s/m (a 25 s coast-down time constant), an
    engine of 4000 N at full throttle (about 2.7 m/s^2; reverse alike, as the paper's runs let
    the car reverse), and a leader that cruises at 13.3 m/s on the constant throttle 0.2 of the
    paper's experiment (0.2 * 4000 N / 60 N s/m). Desired spacing 10 m.
    """

    m1: Float[Array, ""] | float = 1500.0  # leader mass, kg
    m2: Float[Array, ""] | float = 1500.0  # follower mass, kg
    alpha1: Float[Array, ""] | float = 60.0  # leader drag, N s/m
    alpha2: Float[Array, ""] | float = 60.0  # follower drag, N s/m
    vbar: Float[Array, ""] | float = 800.0 / 60.0  # leader cruise speed, m/s
    sbar: Float[Array, ""] | float = 10.0  # desired spacing, m
    force_max: Float[Array, ""] | float = 4000.0  # |f2| limit (full throttle), N
    feedforward: bool = struct.field(pytree_node=False, default=False)

    def check(self) -> CarFollowing:
        """Raise ``JaxpixError`` if a concrete leaf is out of range; return self."""
        for name, unit in (("m1", "kg"), ("m2", "kg"), ("alpha1", "N s/m"), ("alpha2", "N s/m")):
            check_range(
                name, getattr(self, name), 0.0, lo_open=True, fix=f"give a positive value in {unit}"
            )
        check_range("sbar", self.sbar, 0.0, lo_open=True, fix="give the desired spacing in metres")
        check_finite("vbar", self.vbar, "give the leader's cruise speed in m/s")
        check_range("force_max", self.force_max, 0.0, lo_open=True, fix="give newtons > 0")
        return self

    @property
    def fbar2(self):
        """Steady-state follower force alpha2 * vbar, N."""
        return self.alpha2 * self.vbar

    def applied(self, u):
        """The force error the follower actually gets, after feedforward and saturation."""
        ff = self.fbar2 if self.feedforward else 0.0
        f2 = jnp.clip(ff - u, -self.force_max, self.force_max)
        return self.fbar2 - f2

    def vector_field(self, x: Float[Array, "4"], u) -> Float[Array, "4"]:
        """d/dt of (x1, x2, x3, p) under the controller's force error ``u``."""
        x1, _, x3, _ = x
        ua = self.applied(u)
        return jnp.stack(
            [
                -(self.alpha1 / self.m1) * x1,
                x1 - x3,
                -(self.alpha2 / self.m2) * x3 + ua / self.m2,
                self.vbar - x3,
            ]
        ).astype(x.dtype)

    # -- physical quantities ------------------------------------------------------------------
    def spacing(self, x):
        return self.sbar - x[..., 1]

    def leader_speed(self, x):
        return self.vbar - x[..., 0]

    def follower_speed(self, x):
        return self.vbar - x[..., 2]

    def state(self, spacing, leader_speed=0.0, follower_speed=0.0, position=0.0):
        """Error state (x1, x2, x3, p) from physical spacing (m), speeds (m/s), position (m)."""
        return jnp.stack(
            jnp.broadcast_arrays(
                *(
                    jnp.asarray(a, dtype=float)  # float32, or float64 under x64
                    for a in (
                        self.vbar - leader_speed,
                        self.sbar - spacing,
                        self.vbar - follower_speed,
                        position,
                    )
                )
            ),
            axis=-1,
        )

    def linear_matrices(self):
        """(A, B) of eq. (1) on (x1, x2, x3), for the linear analysis: dx/dt = A x + B u."""
        a = jnp.array(
            [
                [-self.alpha1 / self.m1, 0.0, 0.0],
                [1.0, 0.0, -1.0],
                [0.0, 0.0, -self.alpha2 / self.m2],
            ]
        )
        b = jnp.array([0.0, 0.0, 1.0 / self.m2])
        return a, b


def check_state(x0) -> None:
    """Initial states must be finite arrays with a last axis of 4 (x1, x2, x3, p)."""
    shape = jnp.shape(x0)
    if shape[-1:] != (4,):
        raise JaxpixError(
            f"initial state must have a last axis of 4 (x1, x2, x3, position), got shape {shape}; "
            "build it with CarFollowing.state(...)"
        )
    check_finite("initial state", x0, "give finite speeds, spacing and position")
