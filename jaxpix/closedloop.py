"""The closed loop from pixels: camera -> reference -> pixel controller -> car-following ODE.

One jittable function, ``simulate``, integrates the loop with diffrax in one of two
measurement modes:

* ``"sampled"``: the camera takes a frame every ``1/fps`` seconds and the force is held between
  frames (zero-order hold), as a real system runs; each inter-frame interval is one diffrax
  solve (Tsit5), inside a ``lax.scan`` whose step is rematerialized on the backward pass, so
  reverse-mode memory grows with the number of frames by a few floats only;
* ``"continuous"``: the camera is evaluated inside the vector field, as in the paper's
  continuous-time analysis: one diffrax solve over the horizon.

A spacing below ``s_min`` is a collision: a diffrax event ends the integration there, and the
trajectory reports the flag and the time; states after it stay at the collision state.
``jax.vmap`` over initial states, streets and leaders gives a batch; ``jax.grad`` through it
is exact reverse mode.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import diffrax
import jax
import jax.numpy as jnp
from flax import struct
from jaxtyping import Array, Bool, Float

from jaxpix.control import OracleReference, PixelController, Scene
from jaxpix.dynamics import CarFollowing, InitialState, check_initial
from jaxpix.errors import JaxpixError

MODES = ("sampled", "continuous")
BACKGROUNDS = ("moving", "frozen")


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static settings of a run (hashable: pass as a static argument to jit).

    duration: seconds; fps: camera frames per second (the paper's runs: about 40);
    mode: ``"sampled"`` or ``"continuous"``; background: ``"moving"`` (the camera advances with
    the follower) or ``"frozen"`` (the camera stays at its initial position); s_min: metres,
    a collision below; substeps: ODE steps per frame interval.
    """

    duration: float = 20.0
    fps: float = 40.0
    mode: str = "sampled"
    background: str = "moving"
    s_min: float = 1.0
    substeps: int = 1

    def __post_init__(self):
        if self.mode not in MODES:
            raise JaxpixError(f"unknown mode {self.mode!r}; use one of {', '.join(MODES)}")
        if self.background not in BACKGROUNDS:
            raise JaxpixError(
                f"unknown background {self.background!r}; use one of {', '.join(BACKGROUNDS)}"
            )
        if not (self.fps > 0 and math.isfinite(self.fps)):
            raise JaxpixError(f"frame rate must be > 0 frames per second, got {self.fps!r}")
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise JaxpixError(f"duration must be > 0 seconds, got {self.duration!r}")
        if not self.s_min > 0:
            raise JaxpixError(f"s_min must be > 0 metres, got {self.s_min!r}")
        if int(self.substeps) < 1:
            raise JaxpixError(f"substeps must be >= 1, got {self.substeps!r}")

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


def _output(scene, dynamics, controller, reference, x, p0, config):
    p = x[3] if config.background == "moving" else p0
    return controller.output(scene, dynamics, reference, x, p)


def _has_memory(controller) -> bool:
    return getattr(controller, "kd", None) is not None


def _output_mem(scene, dynamics, controller, reference, x, p0, config, e_prev):
    p = x[3] if config.background == "moving" else p0
    return controller.output_with_memory(scene, dynamics, reference, x, p, e_prev, config.dt)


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


def _simulate_sampled(scene, dynamics, controller, reference, x0, config):
    dt, n = config.dt, config.n_frames
    term = diffrax.ODETerm(lambda t, x, u: dynamics.vector_field(t, x, u))
    solver = diffrax.Tsit5()
    event = _collision_event(dynamics, config.s_min)
    p0 = x0[3]

    memory = _has_memory(controller)

    @jax.checkpoint
    def frame(carry, k):
        x, alive, t_hit, e_prev = carry
        if memory:
            u, e_prev = _output_mem(scene, dynamics, controller, reference, x, p0, config, e_prev)
        else:
            u = _output(scene, dynamics, controller, reference, x, p0, config)
        u = jnp.where(alive, u, 0.0)
        t0 = k * dt
        sol = diffrax.diffeqsolve(
            term,
            solver,
            t0,
            t0 + dt,
            dt / config.substeps,
            x,
            args=u,
            event=event,
            max_steps=config.substeps + 8,
            saveat=diffrax.SaveAt(t0=True, t1=True),
        )
        hit = alive & sol.event_mask
        t_c, x_c = _interpolate_hit(
            dynamics, config.s_min, sol.ts[0], sol.ys[0], sol.ts[-1], sol.ys[-1]
        )
        x_next = jnp.where(hit, x_c, jnp.where(alive, sol.ys[-1], x))
        t_hit = jnp.where(hit, t_c, t_hit)
        return (x_next, alive & ~hit, t_hit, e_prev), (x_next, u)

    e0 = jnp.zeros((), x0.dtype)
    if memory:  # the first frame's own error: no derivative kick at t = 0
        _, e0 = _output_mem(scene, dynamics, controller, reference, x0, p0, config, None)
    init = (x0, jnp.asarray(True), jnp.asarray(jnp.inf, x0.dtype), e0)
    (x_end, alive, t_hit, e_end), (xs, us) = jax.lax.scan(
        frame, init, jnp.arange(n, dtype=x0.dtype)
    )
    xs = jnp.concatenate([x0[None], xs])
    if memory:
        u_last, _ = _output_mem(scene, dynamics, controller, reference, x_end, p0, config, e_end)
    else:
        u_last = _output(scene, dynamics, controller, reference, x_end, p0, config)
    us = jnp.concatenate([us, jnp.where(alive, u_last, 0.0)[None]])
    return xs, us, ~alive, t_hit


def _simulate_continuous(scene, dynamics, controller, reference, x0, config):
    dt, n = config.dt, config.n_frames
    p0 = x0[3]

    def vf(t, x, args):
        u = _output(scene, dynamics, controller, reference, x, p0, config)
        return dynamics.vector_field(t, x, u)

    ts = jnp.arange(n + 1, dtype=x0.dtype) * dt
    saveat = diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)])
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vf),
        diffrax.Tsit5(),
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
    us = jax.vmap(lambda x: _output(scene, dynamics, controller, reference, x, p0, config))(xs)
    us = jnp.where(finite, us, 0.0)
    return xs, us, hit, jnp.where(hit, t_c, jnp.inf)


def simulate(
    scene: Scene,
    dynamics: CarFollowing,
    controller: PixelController,
    init: InitialState,
    *,
    reference=None,
    config: SimConfig | None = None,
) -> Trajectory:
    """Run the closed loop from the physical initial conditions ``init`` (spacing, speeds and
    position; converted to this run's error coordinates with ``dynamics``, so the same
    ``InitialState`` means the same start under any ``sbar``).

    ``reference`` maps ``(scene, y, sbar, position)`` to ``(ybar, y0)``; the default is
    ``OracleReference()`` (Problem 1). The leader follows ``dynamics.profile``. Concrete inputs
    are checked here, then the run is one jitted program (``config`` static). Under an outer
    ``jit``/``vmap``/``grad`` the checks are skipped and the run inlines; it vmaps over
    ``init``, scene and dynamics leaves (the leader profile included) and the controller's
    gain, and is differentiable.
    """
    reference = OracleReference() if reference is None else reference
    config = SimConfig() if config is None else config
    check_inputs(scene, dynamics, controller, init, config, reference)
    return _run(scene, dynamics, controller, init, reference, config)


@functools.partial(jax.jit, static_argnames="config")
def _run(scene, dynamics, controller, init, reference, config):
    x0 = dynamics.error_state(init)
    if config.mode == "sampled":
        xs, us, collided, t_hit = _simulate_sampled(
            scene, dynamics, controller, reference, x0, config
        )
    else:
        xs, us, collided, t_hit = _simulate_continuous(
            scene, dynamics, controller, reference, x0, config
        )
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


def check_inputs(scene, dynamics, controller, init, config, reference=None):
    if not isinstance(config, SimConfig):
        raise JaxpixError(f"config must be a SimConfig, got {type(config).__name__}")
    if _has_memory(controller) and config.mode != "sampled":
        raise JaxpixError("a derivative gain (kd) needs frames: use SimConfig(mode='sampled')")
    scene.camera.check()
    scene.leader.check()
    dynamics.check()
    controller.check(scene.camera)
    if hasattr(reference, "check"):
        reference.check(scene.camera)
    check_initial(init).check(config.s_min)
    need = dynamics.min_substeps(config.dt)
    if config.substeps < need:
        raise JaxpixError(
            f"the leader's brake is too stiff for {config.substeps} ODE step(s) per frame at "
            f"{config.fps:g} fps (it would creep or oscillate when stopped); use "
            f"SimConfig(substeps={need}) or a larger profile v_stop"
        )
