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

import diffrax
import jax
import jax.numpy as jnp
import optimistix as optx
from flax import struct
from jaxtyping import Array, Bool, Float

from jaxpix.control import OracleReference, PixelController, Scene
from jaxpix.dynamics import CarFollowing, check_state
from jaxpix.errors import JaxpixError, concrete
from jaxpix.renderer import render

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
        if not (self.fps > 0 and jnp.isfinite(self.fps)):
            raise JaxpixError(f"frame rate must be > 0 frames per second, got {self.fps!r}")
        if not (self.duration > 0 and jnp.isfinite(self.duration)):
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


def _measure(scene, dynamics, controller, reference, x, p0, config):
    """Frame and control at state x: (u, y, ybar, y0)."""
    p = x[3] if config.background == "moving" else p0
    y = render(scene.camera, scene.street, scene.leader, dynamics.spacing(x), p)
    ybar, y0 = reference(scene, y, dynamics.sbar, p)
    return controller(dynamics.force_max, ybar, y, y0), y, ybar, y0


def control_at(scene, dynamics, controller, x, *, reference=None, position0=0.0, config=None):
    """The controller's force error (N) at state ``x``, and the images it used:
    ``(u, y, ybar, y0)``."""
    reference = OracleReference() if reference is None else reference
    config = SimConfig() if config is None else config
    return _measure(scene, dynamics, controller, reference, x, position0, config)


def _collision_event(dynamics, s_min):
    def cond(t, y, args, **kwargs):
        return dynamics.spacing(y) - s_min

    return diffrax.Event(cond, root_finder=optx.Newton(rtol=1e-6, atol=1e-6))


def _simulate_sampled(scene, dynamics, controller, reference, x0, config):
    dt, n = config.dt, config.n_frames
    term = diffrax.ODETerm(lambda t, x, u: dynamics.vector_field(x, u))
    solver = diffrax.Tsit5()
    event = _collision_event(dynamics, config.s_min)
    p0 = x0[3]

    @jax.checkpoint
    def frame(carry, k):
        x, alive, t_hit = carry
        u, *_ = _measure(scene, dynamics, controller, reference, x, p0, config)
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
        )
        hit = alive & sol.event_mask
        x_next = jnp.where(alive, sol.ys[-1], x)
        t_hit = jnp.where(hit, sol.ts[-1], t_hit)
        return (x_next, alive & ~hit, t_hit), (x_next, u)

    init = (x0, jnp.asarray(True), jnp.asarray(jnp.inf, x0.dtype))
    (x_end, alive, t_hit), (xs, us) = jax.lax.scan(frame, init, jnp.arange(n, dtype=x0.dtype))
    xs = jnp.concatenate([x0[None], xs])
    u_last, *_ = _measure(scene, dynamics, controller, reference, x_end, p0, config)
    us = jnp.concatenate([us, jnp.where(alive, u_last, 0.0)[None]])
    return xs, us, ~alive, t_hit


def _simulate_continuous(scene, dynamics, controller, reference, x0, config):
    dt, n = config.dt, config.n_frames
    p0 = x0[3]

    def vf(t, x, args):
        u, *_ = _measure(scene, dynamics, controller, reference, x, p0, config)
        return dynamics.vector_field(x, u)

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
    frames, (t_end, _) = sol.ys[0], (sol.ts[1][-1], sol.ys[1][-1])
    hit = jnp.asarray(sol.event_mask)
    # After a terminating event diffrax fills the remaining saves with inf: hold the last state.
    finite = jnp.all(jnp.isfinite(frames), axis=-1)
    last = jnp.max(jnp.where(finite, jnp.arange(n + 1), 0))
    xs = jnp.where(finite[:, None], frames, sol.ys[1][-1])
    us = jax.vmap(lambda x: _measure(scene, dynamics, controller, reference, x, p0, config)[0])(xs)
    us = jnp.where(jnp.arange(n + 1) > last, 0.0, us)
    return xs, us, hit, jnp.where(hit, t_end, jnp.inf)


def simulate(
    scene: Scene,
    dynamics: CarFollowing,
    controller: PixelController,
    x0: Float[Array, "4"],
    *,
    reference=None,
    config: SimConfig = SimConfig(),
) -> Trajectory:
    """Run the closed loop from the error state ``x0 = (x1, x2, x3, p)`` (build it with
    ``dynamics.state(spacing, leader_speed, follower_speed, position)``).

    ``reference`` maps ``(scene, y, sbar, position)`` to ``(ybar, y0)``; the default is
    ``OracleReference()`` (Problem 1). Jittable with ``config`` static; vmappable over ``x0``,
    ``scene`` leaves, ``dynamics`` leaves and the controller's gain; differentiable.
    """
    reference = OracleReference() if reference is None else reference
    _check(scene, dynamics, controller, x0, config)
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


def _check(scene, dynamics, controller, x0, config):
    if not isinstance(config, SimConfig):
        raise JaxpixError(f"config must be a SimConfig, got {type(config).__name__}")
    scene.camera.check()
    scene.leader.check()
    dynamics.check()
    controller.check(scene.camera)
    check_state(x0)
    x = concrete(x0)
    s = concrete(dynamics.sbar)
    if x is not None and s is not None and (s - x[..., 1] <= config.s_min).any():
        raise JaxpixError(
            f"initial spacing must exceed s_min = {config.s_min:g} m; start the cars further apart"
        )
