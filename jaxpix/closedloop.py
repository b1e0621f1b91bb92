"""The closed loop from pixels: camera -> reference -> pixel controller -> car-following ODE.

One jittable function, ``simulate``, integrates the loop with diffrax in one of two
measurement modes:

* ``"sampled"``: the camera takes a frame every ``1/fps`` seconds and the force is held between
  frames (zero-order hold), as a real system runs; each inter-frame interval is
  ``config.substeps`` constant steps of the diffrax solver (Tsit5 by default; any
  ``diffrax.AbstractSolver`` via ``solver=``), taken with the solver's own ``step`` inside a
  ``lax.scan`` whose frame is rematerialized on the backward pass, so reverse-mode memory
  grows with the number of frames by a few floats only;
* ``"continuous"``: the camera is evaluated inside the vector field, as in the paper's
  continuous-time analysis: one diffrax solve over the horizon.

A spacing below ``s_min`` is a collision: in the sampled mode it is found at the end of an ODE
step and located by linear interpolation within that step; in the continuous mode a diffrax
event ends the solve. The trajectory reports the flag and the time; states after it stay at
the collision state.
``jax.vmap`` over initial states, streets and leaders gives a batch; ``jax.grad`` through it
is exact reverse mode, and the sampled mode also takes forward mode (``jax.jvp``, with a
reference built for it: ``reference.with_autodiff(Autodiff.FORWARD)``).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
import numbers

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Bool, Float

from jaxpix.camera import Camera
from jaxpix.control import AbstractController, Observation
from jaxpix.dynamics import CarFollowing, InitialState, check_initial
from jaxpix.errors import JaxpixError, as_enum, check_type
from jaxpix.reference import AbstractReference, OracleReference, check_reference_type
from jaxpix.scene import Leader, Scene, Street


class Mode(enum.StrEnum):
    """How the camera enters the ODE."""

    SAMPLED = "sampled"  # a frame every 1/fps s, force held in between (zero-order hold)
    CONTINUOUS = "continuous"  # the camera inside the vector field (the paper's analysis)


class CameraMotion(enum.StrEnum):
    """Whether the camera advances with the follower."""

    MOVING = "moving"
    FROZEN = "frozen"  # the camera stays at its initial position along the street


# Frames a run may have (the trajectory alone is 40 bytes a frame; rendering one at 64 x 64
# takes about a millisecond here): ten million, a day at 100 fps.
MAX_FRAMES = 10_000_000


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static settings of a run (hashable: pass as a static argument to jit).

    duration: seconds; fps: camera frames per second (the paper's runs: about 40): the run
    has ``n_frames = round(duration * fps)`` frames, ``dt = duration / n_frames`` s apart (1/fps
    when duration x fps is whole);
    mode: ``"sampled"`` or ``"continuous"``; background: ``"moving"`` (the camera advances with
    the follower) or ``"frozen"`` (the camera stays at its initial position); s_min: metres,
    a collision below; substeps: ODE steps per frame interval.
    """

    duration: float = 20.0
    fps: float = 40.0
    mode: Mode = Mode.SAMPLED
    background: CameraMotion = CameraMotion.MOVING
    s_min: float = 1.0
    substeps: int = 1

    def __post_init__(self):
        object.__setattr__(self, "mode", as_enum(Mode, self.mode, "mode"))
        object.__setattr__(self, "background", as_enum(CameraMotion, self.background, "background"))
        # Python floats: the config is a static argument (hashable), and a numpy or JAX scalar
        # or a 1-element array would pass the comparisons below and fail at the jit boundary
        for name, unit in (("duration", "seconds"), ("fps", "frames per second"),
                           ("s_min", "metres")):  # fmt: skip
            value = getattr(self, name)
            if isinstance(value, bool | str) or np.ndim(value) != 0:
                raise JaxpixError(f"SimConfig {name} must be one number ({unit}), got {value!r}")
            try:
                object.__setattr__(self, name, float(value))
            except (TypeError, ValueError):
                raise JaxpixError(
                    f"SimConfig {name} must be one number ({unit}), got {value!r}"
                ) from None
        if not (self.fps > 0 and math.isfinite(self.fps)):
            raise JaxpixError(f"frame rate must be > 0 frames per second, got {self.fps!r}")
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise JaxpixError(f"duration must be > 0 seconds, got {self.duration!r}")
        frames = self.duration * self.fps
        if frames < 1.0 - 1e-9:
            raise JaxpixError(
                f"duration {self.duration:g} s at {self.fps:g} fps is less than one frame; give "
                f"a duration of at least one frame interval ({1 / self.fps:g} s) or a higher fps"
            )
        if frames > MAX_FRAMES:
            raise JaxpixError(
                f"duration {self.duration:g} s at {self.fps:g} fps is {frames:.3g} frames, over "
                f"the {MAX_FRAMES:,} a run may have; split the run or lower the fps"
            )
        if not (self.s_min > 0 and math.isfinite(self.s_min)):
            raise JaxpixError(f"s_min must be > 0 metres and finite, got {self.s_min!r}")
        # a whole number: the frame interval is split into that many equal steps
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, numbers.Integral):
            raise JaxpixError(f"substeps must be a whole number >= 1, got {self.substeps!r}")
        if self.substeps < 1:
            raise JaxpixError(f"substeps must be >= 1, got {self.substeps!r}")
        object.__setattr__(self, "substeps", int(self.substeps))

    @property
    def n_frames(self) -> int:
        return max(1, int(round(self.duration * self.fps)))

    @property
    def dt(self) -> float:
        return self.duration / self.n_frames


@struct.dataclass
class Trajectory:
    """A closed-loop run at the frame times. Shapes for one run (a batch adds a leading axis):
    ``t (T+1,)`` s; ``x (T+1, 4)`` the error state (x1, x2, x3, p); ``u (T+1,)`` the
    controller's force error (N) at each frame (0 after a collision); ``spacing``, ``v1``,
    ``v2`` (T+1,) in m and m/s; ``collided`` bool and ``t_collision`` s (``inf`` if none)."""

    t: Float[Array, " T"]
    x: Float[Array, "T 4"]
    u: Float[Array, " T"]
    spacing: Float[Array, " T"]
    v1: Float[Array, " T"]
    v2: Float[Array, " T"]
    collided: Bool[Array, ""]
    t_collision: Float[Array, ""]


def _check_parts(scene, dynamics) -> None:
    check_type("scene", scene, Scene, "a jaxpix.Scene(camera, street, leader)")
    check_type("dynamics", dynamics, CarFollowing, "a jaxpix.CarFollowing (jaxpix.plant('road'))")


def _check_observe(scene, dynamics, reference, x) -> None:
    _check_parts(scene, dynamics)
    check_reference_type(reference)  # observe has no default reference
    if isinstance(x, InitialState) or np.shape(x) != (4,):
        got = "an InitialState" if isinstance(x, InitialState) else f"shape {np.shape(x)}"
        raise JaxpixError(
            f"x must be the error state, shape (4,), got {got}; make it with "
            "dynamics.error_state(init)"
        )


def observe(scene: Scene, dynamics: CarFollowing, reference, x, position, dt) -> Observation:
    """The controller's observation at error state ``x`` with the camera at ``position``
    (metres): the frame, the reference's ``ybar`` and ``y0``, the state, ``force_max`` and the
    frame interval ``dt`` (s)."""
    _check_observe(scene, dynamics, reference, x)
    y, ybar, y0 = reference.observe(scene, dynamics.spacing(x), dynamics.sbar, position)
    dt = jnp.asarray(dt, x.dtype)
    return Observation(y, ybar, y0, x, jnp.asarray(dynamics.force_max, x.dtype), dt)


# A nested jit: the loop observes in up to three places (the controller's first memory, every
# frame, the last force), and autodiff and vmap trace each again. Jitted, the observation is
# traced once per shape and reused: a 16 px oracle loop's gradient traces in 2.8 s, not 8.5 s.
# XLA inlines the call; a 64-run learned sweep's run time did not move (docs/speed.md).
@functools.partial(jax.jit, static_argnames=("config",))
def _observe(scene, dynamics, reference, x, p0, config):
    p = x[3] if config.background is CameraMotion.MOVING else p0
    return observe(scene, dynamics, reference, x, p, config.dt)


def _collision_event(dynamics, s_min):
    # A boolean event: the solve stops at the end of the step where the spacing first drops
    # below s_min, and the crossing is interpolated within that step (a root finder here
    # breaks reverse mode through the event's implicit differentiation).
    def cond(t, y, args, **kwargs):
        return dynamics.spacing(y) < s_min

    return diffrax.Event(cond)


def _interpolate_hit(dynamics, s_min, t_a, x_a, t_b, x_b):
    """Time and state where the spacing crosses s_min between (t_a, x_a) and (t_b, x_b)."""
    s_a, s_b = dynamics.spacing(x_a), dynamics.spacing(x_b)
    theta = jnp.clip((s_a - s_min) / jnp.where(s_a > s_b, s_a - s_b, 1.0), 0.0, 1.0)
    return t_a + theta * (t_b - t_a), x_a + theta * (x_b - x_a)


def _integrate_frame(term, solver, dynamics, s_min, t0, x, u, h, substeps):
    """``substeps`` constant steps of ``solver`` from ``(t0, x)`` under the held force ``u``.
    Returns ``(x_end, hit, t_hit)``: a spacing below ``s_min`` at the end of a step is a
    collision, located by linear interpolation within that step, and the state is held there.

    The steps are the solver's own (``AbstractSolver.step``) in a scan rather than a
    ``diffeqsolve`` with an event: the same arithmetic, a much smaller program to compile
    and run for one frame interval."""
    state = solver.init(term, t0, t0 + h, x, u)

    def step(carry, i):
        x, state, hit, t_c, x_c = carry
        ta = t0 + i * h
        xb, _, _, state, _ = solver.step(term, ta, ta + h, x, u, state, made_jump=False)
        crossed = ~hit & (dynamics.spacing(xb) < s_min)
        t_i, x_i = _interpolate_hit(dynamics, s_min, ta, x, ta + h, xb)
        t_c, x_c = jnp.where(crossed, t_i, t_c), jnp.where(crossed, x_i, x_c)
        hit = hit | crossed
        return (jnp.where(hit, x, xb), state, hit, t_c, x_c), None

    init = (x, state, jnp.asarray(False), jnp.asarray(jnp.inf, x.dtype), x)
    (x, _, hit, t_c, x_c), _ = jax.lax.scan(step, init, jnp.arange(substeps, dtype=x.dtype))
    return jnp.where(hit, x_c, x), hit, t_c


def _simulate_sampled(scene, dynamics, controller, reference, x0, config, solver):
    dt, n = config.dt, config.n_frames
    term = diffrax.ODETerm(lambda t, x, u: dynamics.vector_field(t, x, u))
    p0 = x0[3]
    obs = functools.partial(_observe, scene, dynamics, reference, p0=p0, config=config)
    h = dt / config.substeps

    @jax.checkpoint
    def frame(carry, k):
        x, alive, t_hit, memory = carry
        u, memory = controller.step(memory, obs(x=x))
        u = jnp.where(alive, u, 0.0)
        x_end, hit, t_c = _integrate_frame(
            term, solver, dynamics, config.s_min, k * dt, x, u, h, config.substeps
        )
        hit = alive & hit
        x_next = jnp.where(alive, x_end, x)
        t_hit = jnp.where(hit, t_c, t_hit)
        return (x_next, alive & ~hit, t_hit, memory), (x_next, u)

    init = (x0, jnp.asarray(True), jnp.asarray(jnp.inf, x0.dtype), controller.init(obs(x=x0)))
    (x_end, alive, t_hit, memory), (xs, us) = jax.lax.scan(
        frame, init, jnp.arange(n, dtype=x0.dtype)
    )
    xs = jnp.concatenate([x0[None], xs])
    u_last, _ = controller.step(memory, obs(x=x_end))
    us = jnp.concatenate([us, jnp.where(alive, u_last, 0.0)[None]])
    return xs, us, ~alive, t_hit


def _simulate_continuous(scene, dynamics, controller, reference, x0, config, solver):
    dt, n = config.dt, config.n_frames
    p0 = x0[3]
    # a memoryless controller (check_inputs refuses the others): each evaluation is one frame
    force = lambda x: controller(_observe(scene, dynamics, reference, x, p0, config))  # noqa: E731

    def vf(t, x, args):
        return dynamics.vector_field(t, x, force(x))

    ts = jnp.arange(n + 1, dtype=x0.dtype) * dt
    saveat = diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)])
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vf),
        solver,
        0.0,
        config.duration,
        dt / config.substeps,
        x0,
        saveat=saveat,
        event=_collision_event(dynamics, config.s_min),
        max_steps=n * config.substeps + 16,
    )
    frames, t_end, x_end = sol.ys[0], sol.ts[1][-1], sol.ys[1][-1]
    hit = jnp.asarray(sol.event_mask)
    # After a terminating event diffrax fills the remaining saves with inf: hold the state at
    # the crossing, interpolated between the last saved frame and the end of the solve.
    # (a frame saved at the very step that crossed is past the collision too)
    finite = jnp.all(jnp.isfinite(frames), axis=-1)
    finite = finite & (jnp.where(finite, dynamics.spacing(frames), 0.0) >= config.s_min)
    last = jnp.max(jnp.where(finite, jnp.arange(n + 1), 0))
    t_c, x_c = _interpolate_hit(dynamics, config.s_min, ts[last], frames[last], t_end, x_end)
    xs = jnp.where(finite[:, None], frames, x_c)
    us = jax.vmap(force)(xs)
    us = jnp.where(finite, us, 0.0)
    return xs, us, hit, jnp.where(hit, t_c, jnp.inf)


def default_solver(mode: Mode = Mode.SAMPLED) -> diffrax.Tsit5:
    """Tsit5; in the sampled mode with its stages in equinox's bounded loop (a scan with a
    cond per stage), which takes both forward and reverse mode: diffrax's default, a
    checkpointed loop, carries a custom VJP that refuses forward mode, and its memory saving
    is nothing for a three-float state inside a frame that is rematerialized anyway. The
    continuous mode keeps diffrax's default (its solve's own loop refuses forward mode)."""
    if as_enum(Mode, mode, "simulation mode") is Mode.CONTINUOUS:
        return diffrax.Tsit5()
    return diffrax.Tsit5(scan_kind="bounded")


def simulate(
    scene: Scene,
    dynamics: CarFollowing,
    controller: AbstractController,
    init: InitialState,
    *,
    reference: AbstractReference | None = None,
    config: SimConfig | None = None,
    solver: diffrax.AbstractSolver | None = None,
) -> Trajectory:
    """Run the closed loop from the physical initial conditions ``init`` (spacing, speeds and
    position; converted to this run's error coordinates with ``dynamics``, so the same
    ``InitialState`` means the same start under any ``sbar``).

    ``reference`` maps ``(scene, y, sbar, position)`` to ``(ybar, y0)``; the default is
    ``OracleReference()`` (Problem 1). ``solver`` integrates the ODE between frames with
    ``config.substeps`` constant steps (default ``default_solver()``). The leader follows
    ``dynamics.profile``. Concrete inputs are checked here, then the run is one jitted program
    (``config`` static). Under an outer ``jit``/``vmap``/``grad`` the checks are skipped and the
    run inlines; it vmaps over ``init``, scene and dynamics leaves (the leader profile
    included) and the controller's gains, and is differentiable.
    """
    reference = OracleReference() if reference is None else reference
    config = SimConfig() if config is None else config
    solver = default_solver(config.mode) if solver is None else solver
    check_inputs(scene, dynamics, controller, init, config, reference, solver)
    shapes = {tuple(np.shape(v)) for v in init._values()}
    if shapes != {()}:
        raise JaxpixError(
            f"simulate runs one initial state, got leaves of shapes {sorted(shapes)}; for a "
            "batch use jaxpix.sweep, or jax.vmap over simulate"
        )
    # a solver's settings that are not arrays (diffrax.Tsit5(scan_kind="lax")) are static
    leaves, settings = eqx.partition(solver, eqx.is_array)
    return _run(scene, dynamics, controller, init, reference, config, leaves, settings)


@functools.partial(jax.jit, static_argnames=("config", "settings"))
def _run(scene, dynamics, controller, init, reference, config, leaves, settings):
    solver = eqx.combine(leaves, settings)
    x0 = dynamics.error_state(init)
    run = _simulate_sampled if config.mode is Mode.SAMPLED else _simulate_continuous
    xs, us, collided, t_hit = run(scene, dynamics, controller, reference, x0, config, solver)
    t = jnp.arange(config.n_frames + 1, dtype=xs.dtype) * config.dt
    return Trajectory(
        t=t,
        x=xs,
        u=us,
        spacing=dynamics.spacing(xs),
        v1=dynamics.leader_speed(xs),
        v2=dynamics.follower_speed(xs),
        collided=collided,
        t_collision=t_hit,
    )


def check_inputs(scene, dynamics, controller, init, config, reference=None, solver=None):
    """The checks ``simulate`` runs on concrete inputs (exposed for callers that jit the loop
    themselves, as the sweeps and tuning do)."""
    check_type("config", config, SimConfig)
    what = "an AbstractController (PixelController, PDController, LinearFeedback, ...)"
    check_type("controller", controller, AbstractController, what)
    _check_parts(scene, dynamics)
    if reference is not None:  # None: simulate's default, the oracle
        check_reference_type(reference)
    if solver is not None:
        what = "a diffrax solver such as diffrax.Tsit5()"
        check_type("solver", solver, diffrax.AbstractSolver, what)
        try:  # its settings that are not arrays are static arguments of the jitted run
            hash(eqx.partition(solver, eqx.is_array)[1])
        except TypeError as err:
            raise JaxpixError(
                f"the solver's settings must be arrays or hashable values ({err}); give a "
                "diffrax solver without list or dict fields"
            ) from None
    if controller.stateful and config.mode is not Mode.SAMPLED:
        raise JaxpixError(
            f"{type(controller).__name__} carries memory between frames, which needs frames: "
            "use SimConfig(mode='sampled')"
        )
    for name, value, cls in (("camera", scene.camera, Camera), ("street", scene.street, Street),
                             ("leader", scene.leader, Leader)):  # fmt: skip
        if value is None and name == "leader":
            raise JaxpixError("a closed loop needs a leading car; give the scene a leader, e.g. "
                              "jaxpix.get_leader('red')")  # fmt: skip
        check_type(f"the scene's {name}", value, cls)
    scene.camera.check()
    scene.leader.check()
    dynamics.check()
    for name in ("m1", "m2", "alpha1", "alpha2", "vbar", "sbar", "force_max", "cruise_throttle"):
        if np.ndim(getattr(dynamics, name)) != 0:  # static: a vmapped plant's leaves are scalars
            raise JaxpixError(
                f"the plant's {name} must be one number here, got shape "
                f"{np.shape(getattr(dynamics, name))}; to run several plants, jax.vmap over them"
            )
    controller.check(scene.camera)
    if reference is not None:
        reference.check(scene.camera)
    check_initial(init).check(config.s_min)
    need = dynamics.min_substeps(config.dt)
    if config.substeps < need:
        raise JaxpixError(
            f"the leader's brake is too stiff for {config.substeps} ODE step(s) per frame at "
            f"{config.fps:g} fps (it would creep or oscillate when stopped); use "
            f"SimConfig(substeps={need}) or a larger profile v_stop"
        )


_MOVED = {"MODES": "use jaxpix.closedloop.Mode", "BACKGROUNDS": "use CameraMotion"}


def __getattr__(name: str):  # names that moved, with where they went
    if name in _MOVED:
        raise AttributeError(f"{__name__}.{name} is gone: {_MOVED[name]}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
