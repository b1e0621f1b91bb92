"""Car-following error dynamics, the paper's eq. (1), with an actuator that saturates, a leader
driven by a throttle and brake schedule, and physical initial conditions.

Error coordinates (the paper's Fig. 1): ``x1 = vbar - v1`` (leader speed error, m/s),
``x2 = sbar - s`` (spacing error, m), ``x3 = vbar - v2`` (follower speed error, m/s), and the
force error ``u = fbar2 - f2`` (N), where ``fbar2 = alpha2 * vbar`` is the force that holds the
follower at the leader's cruise speed ``vbar``:

    dx1/dt = -(alpha1/m1) x1 - w(t)
    dx2/dt = x1 - x3
    dx3/dt = -(alpha2/m2) x3 + u_applied / m2

``vbar`` is the nominal cruise speed: the steady speed of the leader on its constant cruise
throttle, ``f1 = alpha1 * vbar``. A leader manoeuvre (``LeaderProfile``: start delay, braking,
stop-and-go) enters eq. (1) as the exogenous disturbance ``w(t) = (f1(t, v1) - alpha1 vbar)/m1``
on the leader's row, m/s^2; ``w = 0`` on the cruise throttle, which is eq. (1) exactly. The
coordinates stay defined against the nominal ``vbar``, so ``v1 = vbar - x1`` at all times.

A fourth state, the follower's travelled distance ``p`` (m), moves the camera along the
street: dp/dt = v2 = vbar - x3. It does not enter eq. (1).

The controller's output is a force error ``u``. The engine applies
``f2 = clip(feedforward - u, -force_max, force_max)`` with ``feedforward = fbar2`` when the
steady-state force is fed forward (the paper's error coordinates assume it) or 0 (its CARLA
experiment drove the throttle from the pixel error alone, so the follower needs a standing
pixel error, hence a spacing offset, to hold cruise speed). ``u_applied = fbar2 - f2``.

Initial conditions are physical (``InitialState``: spacing, speeds, position), because an
error-coordinate state means something only with the ``sbar`` and ``vbar`` it was built with;
each run converts them with its own dynamics.

Two plants (``Plant``, ``plant(...)``): ``ROAD``, a road-speed car (13.3 m/s cruise, 25 s
coast-down), and ``SEED``, fitted to the leader's speed in the seed paper's CARLA runs (walking
pace, 1.16 m/s cruise, 1.34 s time constant); ``analysis/seed_plant.py`` makes the fit.
"""

from __future__ import annotations

import dataclasses
import enum
import math

import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float

from jaxpix.errors import JaxpixError, as_enum, check_finite, check_range, concrete

# ---------------------------------------------------------------------------------------------
# The leader's manoeuvre

RAMP_S = 0.2  # seconds a preset takes to move a pedal (a step is not differentiable in time)


@struct.dataclass
class LeaderProfile:
    """The leader's pedals as a schedule over time: piecewise linear between breakpoints, held
    past the last one. ``times (K,)`` seconds from the start of the run, strictly increasing,
    from 0; ``throttle (K,)`` in [0, 1], the fraction of the leader's full engine force
    (``CarFollowing.leader_force_max``); ``brake (K,)`` m/s^2, the deceleration the brakes
    demand, applied as ``-m1 * brake * tanh(v1 / v_stop)`` so the car stops and stays stopped
    (``v_stop`` m/s, the speed below which the brake force fades). Every field is a leaf: a
    batch of profiles with the same K vmaps, and the schedule differentiates in its times and
    values. Build one with the presets (``cruise``, ``seed``, ``braking``, ``stop_and_go``) or
    ``parse``.
    """

    times: Float[Array, " K"]
    throttle: Float[Array, " K"]
    brake: Float[Array, " K"]
    v_stop: Float[Array, ""] | float = 0.1

    def __post_init__(self):
        for name in ("times", "throttle", "brake"):
            v = getattr(self, name)
            if isinstance(v, tuple | list):
                object.__setattr__(self, name, jnp.asarray(v, jnp.float32))

    def check(self) -> LeaderProfile:
        """Raise ``JaxpixError`` on a concrete schedule that is not a schedule; return self."""
        t = concrete(self.times)
        if t is None:
            return self
        shapes = {np.shape(self.times), np.shape(self.throttle), np.shape(self.brake)}
        if len(shapes) != 1 or t.ndim != 1 or t.size < 1:
            raise JaxpixError(
                "leader profile times, throttle and brake must be 1-D arrays of one length, got "
                f"shapes {sorted(shapes)}; give one value of each per breakpoint"
            )
        fix = "give breakpoints as seconds from the start of the run"
        check_finite("leader profile times", t, fix)
        check_range("leader profile times", t, 0.0, fix=fix + ", none negative")
        if t.size > 1 and not np.all(np.diff(t) > 0):
            raise JaxpixError(
                "leader profile times must be strictly increasing, got "
                f"{np.round(t, 3).tolist()}; give each breakpoint a later time than the last"
            )
        check_range("leader profile throttle", self.throttle, 0.0, 1.0, fix="give [0, 1]")
        check_range("leader profile brake", self.brake, 0.0, fix="give a deceleration in m/s^2")
        check_range("leader profile v_stop", self.v_stop, 0.0, lo_open=True, fix="give m/s > 0")
        return self

    def at(self, t):
        """``(throttle, brake)`` at time ``t`` (s)."""
        return jnp.interp(t, self.times, self.throttle), jnp.interp(t, self.times, self.brake)

    # -- presets --------------------------------------------------------------------------------
    @classmethod
    def cruise(cls, throttle: float = 0.2) -> LeaderProfile:
        """The constant cruise throttle from t = 0 (eq. (1) exactly when it is the plant's)."""
        return cls((0.0,), (throttle,), (0.0,)).check()

    @classmethod
    def seed(
        cls, start: float = 1.5, stop: float = 148.0, throttle: float = 0.2, brake: float = 3.0
    ) -> LeaderProfile:
        """The seed paper's CARLA runs: at rest until ``start`` s, then the constant throttle,
        braked to a stop at ``stop`` s with ``brake`` m/s^2 (the logs give the stop, not the
        deceleration), and stopped to the end."""
        h = RAMP_S / 2  # pedal ramps centred on the logged times
        return cls.knots(
            [(0.0, 0.0, 0.0), (start - h, 0.0, 0.0), (start + h, throttle, 0.0),
             (stop - h, throttle, 0.0), (stop + h, 0.0, brake)]
        )  # fmt: skip

    @classmethod
    def braking(cls, at: float, decel: float, throttle: float = 0.2) -> LeaderProfile:
        """Cruise throttle, then at ``at`` s off the throttle and on the brakes with ``decel``
        m/s^2 to a stop, and stopped to the end."""
        head = [(0.0, throttle, 0.0)] if _after_start(at) else []
        return cls.knots([*head, (at, throttle, 0.0), (at + RAMP_S, 0.0, decel)])

    @classmethod
    def stop_and_go(
        cls, at: float, decel: float, hold: float, throttle: float = 0.2
    ) -> LeaderProfile:
        """Cruise, brake at ``at`` s with ``decel`` m/s^2, stay braked ``hold`` s after the
        brakes come on, then release them and take the cruise throttle again."""
        go = at + RAMP_S + hold
        head = [(0.0, throttle, 0.0)] if _after_start(at) else []
        return cls.knots(
            [*head, (at, throttle, 0.0), (at + RAMP_S, 0.0, decel), (go, 0.0, decel),
             (go + RAMP_S, throttle, 0.0)]
        )  # fmt: skip

    @classmethod
    def knots(cls, rows) -> LeaderProfile:
        """From ``[(time_s, throttle, brake_mps2), ...]``."""
        try:
            rows = [tuple(r) for r in rows]
        except TypeError:
            raise JaxpixError(
                "leader profile knots must be a list of (time, throttle, brake) triples, got "
                f"{rows!r:.60}"
            ) from None
        if not rows or any(len(r) != 3 for r in rows):
            raise JaxpixError(
                "leader profile knots must be (time, throttle, brake) triples, got "
                f"{[len(r) for r in rows]} values per knot"
            )
        for v in (v for r in rows for v in r):  # range checks by column follow, in check()
            if isinstance(v, str | bytes) or v is None:
                raise JaxpixError(f"leader profile knots must be numbers, got {v!r}")
        # jnp, not numpy: a knot may be traced (a deceleration under vmap or grad)
        cols = (jnp.stack([jnp.asarray(r[i], jnp.float32) for r in rows]) for i in range(3))
        return cls(*cols).check()

    @classmethod
    def parse(cls, spec: str) -> LeaderProfile:
        """From text: ``cruise``, ``seed``, ``brake:T:D`` (brake at T s with D m/s^2),
        ``stopgo:T:D:H`` (brake at T s, hold H s, go again) or explicit knots
        ``t,throttle,brake;t,throttle,brake;...``."""
        if not isinstance(spec, str):
            raise JaxpixError(
                f"a leader profile spec must be text (e.g. 'brake:20:3'), got {spec!r}"
            )
        spec = spec.strip()
        name, _, rest = spec.partition(":")
        try:
            args = [float(a) for a in rest.split(":")] if rest else []
            if name == "cruise" and len(args) <= 1:
                return cls.cruise(*args).check()
            if name == "seed" and len(args) <= 1:
                return cls.seed(*([1.5] + args if args else [])).check()
            if name == "brake" and len(args) == 2:
                return cls.braking(*args).check()
            if name == "stopgo" and len(args) == 3:
                return cls.stop_and_go(*args).check()
            if ";" in spec or "," in spec:
                rows = [[float(v) for v in row.split(",")] for row in spec.split(";") if row]
                return cls.knots(rows)
        except ValueError as exc:
            if isinstance(exc, JaxpixError):
                raise
        raise JaxpixError(
            f"cannot read leader profile {spec!r}; give cruise, seed[:STOP_S], brake:T:D, "
            "stopgo:T:D:H or knots t,throttle,brake;t,throttle,brake;..."
        )


def _after_start(at) -> bool:
    """Whether a manoeuvre at ``at`` s needs a knot at 0 before it (a traced time: yes)."""
    v = concrete(at)
    return v is None or float(v) > 0


def parse_profile(spec: str) -> LeaderProfile | None:
    """A command line's ``--leader-profile``: None for plain ``cruise`` (eq. (1) exactly, no
    schedule to evaluate), else ``LeaderProfile.parse(spec)``."""
    if not isinstance(spec, str):
        raise JaxpixError(f"a leader profile spec must be text (e.g. 'brake:20:3'), got {spec!r}")
    return None if spec.strip() == "cruise" else LeaderProfile.parse(spec)


# ---------------------------------------------------------------------------------------------
# Initial conditions


@struct.dataclass
class InitialState:
    """Physical initial conditions of a run: ``spacing`` (m, bumper to bumper as the camera
    sees it), ``leader_speed`` and ``follower_speed`` (m/s), the follower's ``position`` along
    the street (m). Leaves may carry a leading batch axis (``broadcast`` gives every leaf the
    same shape, so ``jax.vmap`` maps over all four)."""

    spacing: Float[Array, "..."] | float
    leader_speed: Float[Array, "..."] | float = 0.0
    follower_speed: Float[Array, "..."] | float = 0.0
    position: Float[Array, "..."] | float = 0.0

    def broadcast(self) -> InitialState:
        """Every leaf an array of one common shape (float32; float64 under x64)."""
        a = jnp.broadcast_arrays(
            *(jnp.asarray(v, jnp.result_type(v, jnp.float32)) for v in self._values())
        )
        return InitialState(*a)

    def _values(self):
        return self.spacing, self.leader_speed, self.follower_speed, self.position

    def __bool__(self) -> bool:
        return True

    def __len__(self) -> int:
        shape = np.broadcast_shapes(*(np.shape(v) for v in self._values()))
        if not shape:
            raise TypeError("a single InitialState has no length")
        return int(shape[0])

    def check(self, s_min: float = 0.0) -> InitialState:
        """Raise ``JaxpixError`` on non-finite values or a spacing at or below ``s_min`` m."""
        try:
            np.broadcast_shapes(*(np.shape(v) for v in self._values()))
        except ValueError:
            shapes = [np.shape(v) for v in self._values()]
            raise JaxpixError(
                f"the initial state's spacing, speeds and position have shapes {shapes}, which "
                "do not broadcast together; give scalars, or arrays of one length"
            ) from None
        for name, v in zip(
            ("spacing", "leader_speed", "follower_speed", "position"), self._values(), strict=True
        ):
            check_finite(f"initial {name}", v, "give finite metres and m/s")
        check_range(
            "initial spacing",
            self.spacing,
            s_min,
            lo_open=True,
            fix=f"start the cars more than s_min = {s_min:g} m apart",
        )
        return self


def check_initial(init) -> InitialState:
    """``init`` must be an ``InitialState``: an error-coordinate array is refused, because it
    means a different spacing under dynamics with another ``sbar``."""
    if isinstance(init, InitialState):
        return init
    raise JaxpixError(
        f"initial conditions must be a jaxpix.InitialState, got {type(init).__name__}; give "
        "physical values, InitialState(spacing=10.0, leader_speed=0.0, follower_speed=0.0), "
        "and each run converts them with its own dynamics"
    )


# ---------------------------------------------------------------------------------------------
# The plant


@struct.dataclass
class CarFollowing:
    """Vehicle and regulation parameters (pytree leaves; ``feedforward`` is static).

    Defaults (``Plant.ROAD``): two 1500 kg cars with linear drag 60 N s/m (a 25 s coast-down
    time constant), an engine of 4000 N at full throttle (about 2.7 m/s^2; reverse alike, as
    the paper's runs let the car reverse), and a leader that cruises at 13.3 m/s on the constant
    throttle 0.2 of the paper's experiment (0.2 * 4000 N / 60 N s/m). Desired spacing 10 m.
    ``cruise_throttle`` is the leader's throttle at ``vbar``, so its full engine force is
    ``alpha1 * vbar / cruise_throttle`` N; ``profile`` schedules its pedals (None: the cruise
    throttle from t = 0).
    """

    m1: Float[Array, ""] | float = 1500.0  # leader mass, kg
    m2: Float[Array, ""] | float = 1500.0  # follower mass, kg
    alpha1: Float[Array, ""] | float = 60.0  # leader drag, N s/m
    alpha2: Float[Array, ""] | float = 60.0  # follower drag, N s/m
    vbar: Float[Array, ""] | float = 800.0 / 60.0  # leader cruise speed, m/s
    sbar: Float[Array, ""] | float = 10.0  # desired spacing, m
    force_max: Float[Array, ""] | float = 4000.0  # |f2| limit (full throttle), N
    feedforward: bool = struct.field(pytree_node=False, default=False)
    cruise_throttle: Float[Array, ""] | float = 0.2  # leader throttle at vbar, in (0, 1]
    profile: LeaderProfile | None = None

    def check(self) -> CarFollowing:
        """Raise ``JaxpixError`` if a concrete leaf is out of range; return self."""
        if not isinstance(self.feedforward, bool):
            raise JaxpixError(f"feedforward must be True or False, got {self.feedforward!r}")
        for name, unit in (("m1", "kg"), ("m2", "kg"), ("alpha1", "N s/m"), ("alpha2", "N s/m")):
            check_range(
                name, getattr(self, name), 0.0, lo_open=True, fix=f"give a positive value in {unit}"
            )
        check_range("sbar", self.sbar, 0.0, lo_open=True, fix="give the desired spacing in metres")
        check_range(
            "vbar", self.vbar, 0.0, lo_open=True, fix="give the leader's cruise speed in m/s > 0"
        )
        check_range("force_max", self.force_max, 0.0, lo_open=True, fix="give newtons > 0")
        check_range(
            "cruise_throttle", self.cruise_throttle, 0.0, 1.0, lo_open=True, fix="give (0, 1]"
        )
        if self.profile is not None:
            if not isinstance(self.profile, LeaderProfile):
                raise JaxpixError(
                    f"profile must be a LeaderProfile or None, got {type(self.profile).__name__}"
                )
            self.profile.check()
        return self

    @property
    def fbar2(self):
        """Steady-state follower force alpha2 * vbar, N."""
        return self.alpha2 * self.vbar

    @property
    def leader_force_max(self):
        """The leader's engine force at full throttle, N."""
        return self.alpha1 * self.vbar / self.cruise_throttle

    def applied(self, u):
        """The force error the follower actually gets, after feedforward and saturation."""
        ff = self.fbar2 if self.feedforward else 0.0
        f2 = jnp.clip(ff - u, -self.force_max, self.force_max)
        return self.fbar2 - f2

    def min_substeps(self, dt: float) -> int:
        """The fewest ODE steps per frame interval ``dt`` (s) that keep the leader's brake
        stable: its stiffness near a stop is brake / v_stop (1/s), and one Tsit5 step of h s
        needs h * stiffness <= 2 (past that the stopped car creeps or oscillates)."""
        if self.profile is None:
            return 1
        b, v = concrete(self.profile.brake), concrete(self.profile.v_stop)
        if b is None or v is None or b.size == 0:
            return 1
        stiff = float(np.max(b) / np.min(v))
        return max(1, math.ceil(stiff * dt / 2.0 - 1e-9))

    def leader_force(self, t, v1):
        """The leader's tractive minus braking force (N) at time ``t`` (s), speed ``v1``."""
        if self.profile is None:
            return self.alpha1 * self.vbar * jnp.ones_like(v1)
        throttle, brake = self.profile.at(t)
        return throttle * self.leader_force_max - self.m1 * brake * jnp.tanh(
            v1 / self.profile.v_stop
        )

    def disturbance(self, t, x1):
        """w(t) of the x1 row, m/s^2: the profile's departure from the cruise force over m1."""
        if self.profile is None:
            return jnp.zeros_like(x1)
        f1 = self.leader_force(t, self.vbar - x1)
        return (f1 - self.alpha1 * self.vbar) / self.m1

    def vector_field(self, t, x: Float[Array, "4"], u) -> Float[Array, "4"]:
        """d/dt of (x1, x2, x3, p) at time ``t`` (s) under the controller's force error ``u``."""
        x1, _, x3, _ = x
        ua = self.applied(u)
        return jnp.stack(
            [
                -(self.alpha1 / self.m1) * x1 - self.disturbance(t, x1),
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

    def error_state(self, init: InitialState) -> Float[Array, "... 4"]:
        """This plant's error state (x1, x2, x3, p) of physical initial conditions."""
        init = check_initial(init).broadcast()
        return jnp.stack(
            [
                self.vbar - init.leader_speed,
                self.sbar - init.spacing,
                self.vbar - init.follower_speed,
                init.position,
            ],
            axis=-1,
        )

    def initial(self, x) -> InitialState:
        """Physical initial conditions of this plant's error state ``x (..., 4)``."""
        x = jnp.asarray(x)
        return InitialState(
            self.spacing(x), self.leader_speed(x), self.follower_speed(x), x[..., 3]
        )

    def state(self, *args, **kwargs):
        raise JaxpixError(
            "CarFollowing.state is gone: an error-coordinate state shifts under dynamics with "
            "another sbar; pass jaxpix.InitialState(spacing, leader_speed, follower_speed, "
            "position) to simulate, or use CarFollowing.error_state(init) for analysis"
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


# ---------------------------------------------------------------------------------------------
# Plant presets

# The seed plant: eq. (1)'s first-order class fitted by least squares to the leader's speed in
# the seed paper's CARLA runs (throttle 0.2, from its start 1.5 s into the run; the points
# of the authors' logs as the project's reference notes give them, 0.90 m/s at 2.5 s and
# 1.15 m/s at 8.5 s included):
# v(t) = vbar (1 - exp(-t / tau)) gives vbar = 1.157 m/s, tau = 1.343 s, RMS residual
# 0.063 m/s, worst 0.10 m/s (the slow creep from 1.13 m/s at 6.5 s to 1.25 m/s at 60 s is
# outside a one-time-constant model). Speed data fix only tau = m / alpha; the mass is assumed
# (1500 kg, both cars) and the follower is given the leader's model. ``analysis/seed_plant.py``
# reproduces the fit and its figure.
SEED_VBAR = 1.157  # m/s
SEED_TAU = 1.343  # s
SEED_MASS = 1500.0  # kg (assumed)


class Plant(enum.Enum):
    """The plant presets: ``ROAD`` (the defaults of ``CarFollowing``) and ``SEED``."""

    ROAD = "road"
    SEED = "seed"


def plant(kind: Plant | str = Plant.ROAD, **overrides) -> CarFollowing:
    """A preset plant with ``overrides`` (sbar, feedforward, profile, ...)."""
    kind = as_enum(Plant, kind, "plant")
    fields = [f.name for f in dataclasses.fields(CarFollowing)]
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise JaxpixError(
            f"plant has no parameter {unknown[0]!r}; override one of {', '.join(fields)}"
        )
    if not isinstance(overrides.get("feedforward", False), bool):
        raise JaxpixError(f"feedforward must be True or False, got {overrides['feedforward']!r}")
    if kind is Plant.ROAD:
        return CarFollowing(**overrides)
    alpha = SEED_MASS / SEED_TAU
    if "vbar" in overrides or "alpha1" in overrides or "alpha2" in overrides:
        raise JaxpixError(
            "the seed plant's vbar and drag are its fit; override force_max, masses, sbar, "
            "feedforward or profile, or build CarFollowing(...) for another plant"
        )
    base = dict(
        m1=SEED_MASS,
        m2=SEED_MASS,
        alpha1=alpha,
        alpha2=alpha,
        vbar=SEED_VBAR,
        force_max=alpha * SEED_VBAR / 0.2,
        cruise_throttle=0.2,
    )
    return CarFollowing(**(base | overrides))


def seed_speed(t) -> np.ndarray:
    """The seed plant's leader speed (m/s) ``t`` seconds after it starts from rest."""
    t = np.asarray(t, float)
    return SEED_VBAR * (1.0 - np.exp(-np.maximum(t, 0.0) / SEED_TAU))
