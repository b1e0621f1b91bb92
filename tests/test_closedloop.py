"""The closed loop: independent checks of the integration, collisions, batching, gradients."""

import os
import subprocess
import sys
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from flax import struct

import jaxpix as jp
from jaxpix.closedloop import SimConfig, simulate
from jaxpix.control import PAPER_GAIN, LinearFeedback, OracleReference, PixelController, Scene
from jaxpix.dynamics import CarFollowing
from jaxpix.stability import initial_grid, summarize, sweep

CAM = jp.Camera(width=24, height=18)
SCENE = Scene(CAM, jp.get_street("downtown"), jp.get_leader("red"))
sim = simulate  # checks its inputs, then runs one jitted program
INIT = jp.InitialState(10.0)


def _linear_reference(dyn, k, x0, ts, sampled):
    a, b = (np.asarray(m, np.float64) for m in dyn.linear_matrices())
    k = np.asarray(k, np.float64)
    if sampled:  # zero-order hold, exact: x+ = e^{A dt} x + int_0^dt e^{As} ds B u
        dt = ts[1] - ts[0]
        m = scipy.linalg.expm(np.block([[a, b[:, None]], [np.zeros((1, 4))]]) * dt)
        phi, gam = m[:3, :3], m[:3, 3]
        xs = [x0]
        for _ in ts[1:]:
            xs.append(phi @ xs[-1] + gam * (-k @ xs[-1]))
        return np.array(xs)
    sol = scipy.integrate.solve_ivp(
        lambda t, x: a @ x + b * (-k @ x), (ts[0], ts[-1]), x0, t_eval=ts, rtol=1e-12, atol=1e-12
    )
    return sol.y.T


@pytest.mark.parametrize("mode", ["sampled", "continuous"])
def test_linear_feedback_matches_scipy(mode):
    with jax.enable_x64(True):
        dyn = CarFollowing(feedforward=True, force_max=1e9)  # linear: no saturation
        k = jnp.array([0.0, -300.0, 900.0], jnp.float64)
        x0 = jnp.array([2.0, -4.0, 1.5, 0.0], jnp.float64)  # error coordinates of dyn
        cfg = SimConfig(duration=6.0, fps=10.0, mode=mode, substeps=4)
        traj = sim(SCENE, dyn, LinearFeedback(k), dyn.initial(x0), config=cfg)
        want = _linear_reference(dyn, k, np.asarray(x0[:3]), np.asarray(traj.t), mode == "sampled")
        np.testing.assert_allclose(np.asarray(traj.x[:, :3]), want, atol=1e-6, rtol=0)
        assert not bool(traj.collided)


def test_generalized_loop_regulates_spacing_for_any_colour():
    dyn = CarFollowing(sbar=14.0, feedforward=True)
    x0 = jp.InitialState(10.0, dyn.vbar, dyn.vbar)  # both cruising, 4 m too close
    ctrl = PixelController(PAPER_GAIN, "generalized")
    for colour in ("red", "white", "black"):
        scene = Scene(CAM, SCENE.street, jp.get_leader(colour))
        traj = sim(scene, dyn, ctrl, x0, config=SimConfig(15.0, 10.0))
        s = np.asarray(traj.spacing)
        assert np.isfinite(s).all() and not bool(traj.collided)
        assert abs(s[-1] - 14.0) < abs(s[0] - 14.0) / 2, (colour, s[::10])  # towards sbar
        assert np.asarray(traj.u)[0] > 0  # too close: positive force error (brake)


def test_plain_error_sign_depends_on_colour_generalized_does_not():
    """The paper's 3x3 example, on rendered images: with the car too close (x2 > 0) the plain
    error's sum has opposite signs for a dark and a bright car; the generalized one does not."""
    dyn = CarFollowing(sbar=14.0)
    x = dyn.error_state(jp.InitialState(10.0))
    signs = {}
    for kind in ("plain", "generalized"):
        ctrl = PixelController(1.0, kind)
        out = jax.jit(lambda sc, c=ctrl: c(jp.observe(sc, dyn, OracleReference(), x, 0.0, 0.1)))
        for colour in ("black", "white"):
            u = out(Scene(CAM, SCENE.street, jp.get_leader(colour)))
            signs[colour, kind] = np.sign(float(u))
    assert signs["black", "plain"] == -signs["white", "plain"]
    assert signs["black", "generalized"] == signs["white", "generalized"] == 1.0


def test_pixel_abs_is_exact_and_its_derivative_ignores_rounding_level_differences():
    from jaxpix.control import KINK_WIDTH, pixel_abs

    vals = [-0.3, -1e-3, -3e-7, 0.0, 2e-8, 5e-6, 1e-2, 0.7]
    for dtype in (jnp.float32, jnp.float64, jnp.float16):
        with jax.enable_x64(dtype == jnp.float64):
            x = jnp.array(vals, dtype)
            np.testing.assert_array_equal(pixel_abs(x), jnp.abs(x))
            d = jax.jit(jax.vmap(jax.grad(pixel_abs)))(x)
            assert d.dtype == dtype and bool(jnp.all(jnp.isfinite(d)))
            # the slope of sqrt(x^2 + w^2), written out in float64: sign(x) many widths out,
            # fading to 0 at the kink instead of the +-1 rounding would pick
            xd = np.asarray(vals, np.float64)
            want = xd / np.sqrt(xd**2 + KINK_WIDTH**2)
            tol = 1e-3 if dtype == jnp.float16 else 1e-6
            np.testing.assert_allclose(np.asarray(d, np.float64), want, rtol=tol, atol=tol)
    # the value of the generalized error is the paper's, exactly
    rng = np.random.default_rng(0)
    yb, y, y0 = (jnp.asarray(rng.uniform(0, 1, (4, 5, 3)), jnp.float32) for _ in range(3))
    np.testing.assert_array_equal(
        jp.error_image("generalized", yb, y, y0), jnp.abs(y - y0) - jnp.abs(yb - y0)
    )


def test_pure_pixel_control_leaves_offset_that_feedforward_removes():
    ends = {}
    for ff in (False, True):
        dyn = CarFollowing(sbar=12.0, feedforward=ff)
        x0 = jp.InitialState(12.0, dyn.vbar, dyn.vbar)
        traj = sim(
            SCENE, dyn, PixelController(PAPER_GAIN, "generalized"), x0, config=SimConfig(20.0, 10.0)
        )
        ends[ff] = float(traj.spacing[-1]) - 12.0
    # without the steady-state force the follower needs a standing error to keep up: it drops back
    assert ends[False] > 0.2 and abs(ends[True]) < 0.05


@pytest.mark.parametrize("mode", ["sampled", "continuous"])
def test_collision_ends_the_run(mode):
    dyn = CarFollowing(sbar=10.0)
    x0 = jp.InitialState(6.0, 0.0, 15.0)  # closing at 15 m/s, no control
    cfg = SimConfig(duration=3.0, fps=10.0, mode=mode)
    traj = sim(SCENE, dyn, PixelController(0.0), x0, config=cfg)
    assert bool(traj.collided)
    t_c = float(traj.t_collision)
    assert 0.2 < t_c < 0.6  # about 5 m at 15 m/s, slowed by drag
    s = np.asarray(traj.spacing)
    assert np.isfinite(np.asarray(traj.x)).all() and np.isfinite(np.asarray(traj.u)).all()
    after = np.asarray(traj.t) > t_c + 1e-6
    assert abs(s[after][0] - cfg.s_min) < 0.05 and np.all(s[after] == s[after][0])


@pytest.mark.parametrize("mode", ["sampled", "continuous"])
def test_collision_time_against_scipy(mode):
    """The crossing is located within the ODE step: with 8 steps per frame the collision time
    is within 2 ms of scipy's event on the same vector field, closer than with 1, in both
    modes; the force is zero from the collision on. (No control: the camera's frames are
    dead code, so the check costs the ODE alone.)"""
    dyn, x0 = CarFollowing(sbar=10.0), jp.InitialState(6.0, 0.0, 15.0)

    def rhs(t, x):
        with jax.enable_x64(True):
            return np.asarray(dyn.vector_field(t, jnp.asarray(x, jnp.float64), 0.0))

    def hit(t, x):
        return dyn.sbar - x[1] - 1.0

    hit.terminal = True
    x_start = np.asarray(dyn.error_state(x0), np.float64)
    ref = scipy.integrate.solve_ivp(rhs, (0.0, 3.0), x_start, events=hit, rtol=1e-10, atol=1e-10)
    t_ref = float(ref.t_events[0][0])
    errs = []
    for n in (1, 8):
        cfg = SimConfig(3.0, 10.0, substeps=n, mode=mode)
        traj = sim(SCENE, dyn, LinearFeedback((0.0, 0.0, 0.0)), x0, config=cfg)
        errs.append(abs(float(traj.t_collision) - t_ref))
    assert errs[1] < 2e-3 and errs[1] <= errs[0] + 1e-6, errs
    # with a force acting before the collision, none after it
    traj = sim(
        SCENE, dyn, LinearFeedback((0.0, 50.0, 0.0)), x0, config=SimConfig(3.0, 10.0, mode=mode)
    )
    after = np.asarray(traj.t) > float(traj.t_collision)
    u = np.asarray(traj.u)
    assert bool(traj.collided) and after.any() and np.all(u[~after] != 0) and np.all(u[after] == 0)


def test_collision_time_is_differentiable():
    """Starting farther back, the car hits later: d t_collision / d s0 against central
    differences. (No control: the frames are dead code, so this compiles the ODE alone; the
    renderer's derivatives through the loop are checked with the gain-map gradient below.)"""
    dyn, cfg = CarFollowing(sbar=10.0), SimConfig(3.0, 10.0)

    def t_of(s0):
        init = jp.InitialState(s0, 0.0, 15.0)
        ctrl = LinearFeedback((0.0, 0.0, 0.0))
        return simulate(SCENE, dyn, ctrl, init, config=cfg).t_collision

    g = float(jax.jit(jax.grad(t_of))(6.0))
    fd = (float(t_of(6.05)) - float(t_of(5.95))) / 0.1
    assert np.isfinite(g) and g > 0 and g == pytest.approx(fd, rel=0.05)


def test_vmap_over_initial_states_equals_loop():
    dyn = CarFollowing(sbar=12.0)
    x0s = jp.InitialState(jnp.array([9.0, 12.0, 16.0]), 10.0, 11.0).broadcast()
    cfg = SimConfig(duration=3.0, fps=10.0)
    ctrl = PixelController(PAPER_GAIN, "generalized")
    batch = jax.jit(jax.vmap(lambda x: simulate(SCENE, dyn, ctrl, x, config=cfg)))(x0s)
    for i in range(3):
        one = sim(SCENE, dyn, ctrl, jax.tree_util.tree_map(lambda a, i=i: a[i], x0s), config=cfg)
        np.testing.assert_allclose(batch.x[i], one.x, atol=1e-4)


def _cost(gain, kind="plain"):
    dyn = CarFollowing(sbar=12.0, feedforward=True)
    x0 = jp.InitialState(9.0, dyn.vbar, dyn.vbar)
    traj = simulate(SCENE, dyn, PixelController(gain, kind), x0, config=SimConfig(3.0, 10.0))
    return jnp.mean(traj.x[:, 1] ** 2 + traj.x[:, 2] ** 2)


def test_gradient_wrt_gain_map_matches_finite_differences():
    """Two directions, the uniform one (a change of the scalar K, as the map K * 1) and a
    random one: reverse mode (one gradient), forward mode (one tangent per direction, the
    default solver's stage loop included) and central differences agree. (The scalar leaf's
    own gradient: tests/test_learned.py.)"""
    with jax.enable_x64(True):
        k = jnp.full(CAM.shape, PAPER_GAIN, jnp.float64)
        g = jax.jit(jax.grad(_cost))(k)
        assert g.shape == CAM.shape and bool(jnp.all(jnp.isfinite(g)))
        cost = jax.jit(_cost)
        ones = jnp.ones(CAM.shape, jnp.float64)
        direction = jax.random.uniform(jax.random.key(0), CAM.shape, jnp.float64)
        tangents = jax.jit(jax.vmap(lambda d: jax.jvp(_cost, (k,), (d,))[1]))(
            jnp.stack([ones, direction])
        )
        for d, h, t in ((ones, 1.0, tangents[0]), (direction, 2.0, tangents[1])):
            fd = float((cost(k + h * d) - cost(k - h * d)) / (2 * h))
            dd = float(jnp.sum(g * d))
            assert abs(fd) > 0 and abs(dd - fd) <= 0.05 * abs(fd), (dd, fd)
            assert float(t) == pytest.approx(dd, rel=1e-5)  # float32 scene: not exact


def test_sweep_summaries():
    dyn = CarFollowing(sbar=12.0)
    x0s = initial_grid(dyn, (-3.0, 3.0), (-1.0, 1.0), (3, 2), x1=0.0)
    cfg = SimConfig(duration=3.0, fps=10.0)
    out = sweep(
        SCENE,
        dyn,
        PixelController(PAPER_GAIN, "generalized"),
        x0s,
        config=cfg,
        chunk=4,
        progress=False,
    )
    assert out.ultimate_bound_m.shape == (6,)
    # every run, in its place (chunks of 4: one full, one padded), equals its own simulation
    for i in range(6):
        one = summarize(
            sim(
                SCENE,
                dyn,
                PixelController(PAPER_GAIN, "generalized"),
                jax.tree_util.tree_map(lambda a, i=i: a[i], x0s),
                config=cfg,
            ),
            12.0,
        )
        for f in ("ultimate_bound_m", "steady_state_error_m", "collided"):
            np.testing.assert_allclose(getattr(out, f)[i], getattr(one, f), atol=1e-4, err_msg=f)
    assert len(set(np.round(np.asarray(out.steady_state_error_m), 4))) > 1  # runs differ


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: CarFollowing(m2=-1.0).check(), "m2"),
        (lambda: CarFollowing(alpha1=0.0).check(), "alpha1"),
        (lambda: CarFollowing(sbar=0.0).check(), "sbar"),
        (
            lambda: sim(SCENE, CarFollowing(), PixelController(), jp.InitialState(10, 0, jnp.nan)),
            "finite",
        ),
        (
            lambda: sim(SCENE, CarFollowing(), PixelController(jnp.ones((3, 3, 3))), INIT),
            "gain",
        ),
        (
            lambda: sim(SCENE, CarFollowing(), PixelController(kind="fuzzy"), INIT),
            "controller",
        ),
        (lambda: SimConfig(mode="euler"), "mode"),
        (lambda: SimConfig(fps=0.0), "frame rate"),
        (lambda: SimConfig(background="wavy"), "background"),
        (lambda: SimConfig(substeps=1.5), "whole number"),
        (lambda: SimConfig(substeps=0), "substeps"),
        (lambda: summarize(_hand_trajectory([10.0] * 4), 10.0, tail=1.5), "tail"),
        (lambda: summarize(_hand_trajectory([10.0] * 4), 10.0, band=0.0), "band"),
        (lambda: sim(SCENE, CarFollowing(), PixelController(), jnp.zeros(4)), "InitialState"),
        (lambda: sim(SCENE, CarFollowing(), PixelController(), jp.InitialState(0.5)), "s_min"),
        (lambda: CarFollowing().state(10.0), "InitialState"),
    ],
)
def test_bad_input(make, match):
    with pytest.raises(jp.JaxpixError, match=match) as info:
        make()
    assert "\n" not in str(info.value)


_SHARDED = """
import jax, numpy as np, jax.numpy as jnp
import jaxpix as jp
from jaxpix.closedloop import SimConfig, simulate
from jaxpix.control import PAPER_GAIN, PixelController, Scene
from jaxpix.dynamics import CarFollowing
from jaxpix.stability import initial_grid, summarize, sweep
assert len(jax.devices()) == 4, jax.devices()
scene = Scene(jp.Camera(width=16, height=12), jp.get_street("suburb"), jp.get_leader("blue"))
dyn = CarFollowing(sbar=12.0)
ctrl = PixelController(PAPER_GAIN, "generalized")
cfg = SimConfig(duration=2.0, fps=10.0)
x0s = initial_grid(dyn, (-3.0, 3.0), (-1.0, 1.0), (5, 1))  # 5 runs: not a multiple of 4
sharded = sweep(scene, dyn, ctrl, x0s, config=cfg, chunk=1, progress=False)
single = jax.jit(jax.vmap(lambda x: summarize(simulate(scene, dyn, ctrl, x, config=cfg), 12.0)),
                 device=jax.devices()[0])(x0s)
for name in ("ultimate_bound_m", "steady_state_error_m", "overshoot_m"):
    np.testing.assert_allclose(getattr(sharded, name), np.asarray(getattr(single, name)), atol=1e-5)
print("sharded ok", sharded.ultimate_bound_m.shape)
"""


@pytest.mark.slow
def test_sweep_sharded_over_four_devices_equals_single_device():
    flags = " ".join([os.environ.get("XLA_FLAGS", ""), "--xla_force_host_platform_device_count=4"])
    env = dict(os.environ, XLA_FLAGS=flags.strip(), JAX_PLATFORMS="cpu")
    out = subprocess.run(
        [sys.executable, "-c", _SHARDED], env=env, capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "sharded ok (5,)" in out.stdout


def test_equilibrium_spacing():
    from jaxpix.analysis.fig9 import equilibrium_spacing

    grid = np.linspace(6.0, 30.0, 49)
    ctrl = PixelController(PAPER_GAIN, "generalized")
    # fed forward, the force balances where the error image vanishes: at sbar
    with_ff = equilibrium_spacing(SCENE, CarFollowing(sbar=14.0, feedforward=True), ctrl, grid)
    assert abs(with_ff - 14.0) < 0.3
    # pure pixel control needs a standing error to hold cruise speed: it settles further back
    dyn = CarFollowing(sbar=14.0)
    pure = equilibrium_spacing(SCENE, dyn, ctrl, grid)
    assert pure is not None and 14.3 < pure < 20.0
    # independently: at that spacing, with both cars at cruise, the pixel force is the drag
    x = dyn.error_state(jp.InitialState(pure, dyn.vbar, dyn.vbar))
    u = float(jax.jit(lambda x: ctrl(jp.observe(SCENE, dyn, OracleReference(), x, 0.0, 1.0)))(x))
    drag = dyn.alpha2 * dyn.vbar
    assert abs(-u - drag) < 0.05 * drag, (u, drag)


def test_vmap_over_streets_and_leaders():
    dyn = CarFollowing(sbar=12.0, feedforward=True)
    x0 = jp.InitialState(10.0, dyn.vbar, dyn.vbar)
    cfg = SimConfig(duration=2.0, fps=10.0)
    ctrl = PixelController(PAPER_GAIN, "generalized")
    names, colours = ("downtown", "dusk"), ("red", "blue")
    streets = jp.stack([jp.get_street(n) for n in names])
    leaders = jp.stack([jp.get_leader(c) for c in colours])
    batch = jax.jit(
        jax.vmap(lambda st, ld: simulate(Scene(CAM, st, ld), dyn, ctrl, x0, config=cfg))
    )(streets, leaders)
    for i in range(2):
        scene = Scene(CAM, jp.get_street(names[i]), jp.get_leader(colours[i]))
        np.testing.assert_allclose(batch.x[i], sim(scene, dyn, ctrl, x0, config=cfg).x, atol=1e-4)


def test_frozen_background_keeps_the_camera_still():
    dyn = CarFollowing(sbar=12.0, feedforward=True)
    x0 = jp.InitialState(9.0, dyn.vbar, dyn.vbar)
    ctrl = PixelController(PAPER_GAIN, "generalized")
    runs = {
        bg: sim(SCENE, dyn, ctrl, x0, config=SimConfig(4.0, 10.0, background=bg))
        for bg in ("moving", "frozen")
    }
    # the follower drives 50 m either way; only the moving camera sees new background, which
    # changes the pixels the car uncovers, hence the control
    for traj in runs.values():
        assert float(traj.x[-1, 3]) > 40.0
    du = np.abs(np.asarray(runs["moving"].u) - np.asarray(runs["frozen"].u)).max()
    assert du > 1e-3
    # ... while both still regulate towards sbar
    for traj in runs.values():
        assert abs(float(traj.spacing[-1]) - 12.0) < 3.0


def _hand_trajectory(spacing, x3=None, collided=False):
    s = np.asarray(spacing, np.float32)
    n = len(s)
    x = np.zeros((n, 4), np.float32)
    x[:, 1] = s - 10.0
    x[:, 2] = 0.0 if x3 is None else x3
    return jp.Trajectory(t=np.arange(n, dtype=np.float32), x=x, u=np.zeros(n, np.float32),
                         spacing=s, v1=np.zeros(n), v2=np.zeros(n), collided=np.bool_(collided),
                         t_collision=np.float32(np.inf))  # fmt: skip


def test_summarize_on_hand_computed_trajectories():
    # from behind s̄ = 10 m: the spacing dips to 8.5 m (1.5 m past s̄, away from the start),
    # is last outside the 0.5 m band around its final value (10.0) at t = 3 s, so it settles
    # at t = 4 s; the tail (the last quarter: frames 6..9) has |x2| <= 0.1 m
    s = [14.0, 12.0, 9.0, 8.5, 9.6, 10.3, 10.1, 9.9, 10.0, 10.0]
    x3 = [0, 0, 0, 0, 0, 0, 0.3, -0.4, 0, 0]
    out = summarize(_hand_trajectory(s, x3), 10.0)
    assert float(out.overshoot_m) == pytest.approx(1.5)
    assert float(out.settling_time_s) == pytest.approx(4.0)
    assert float(out.steady_state_error_m) == pytest.approx(0.0, abs=1e-6)
    assert float(out.ultimate_bound_m) == pytest.approx(0.1, abs=1e-6)
    assert float(out.ultimate_bound_state) == pytest.approx(np.hypot(0.1, 0.4), abs=1e-6)
    assert float(out.min_spacing_m) == pytest.approx(8.5)
    # from too close: overshoot is the excursion beyond s̄ on the far side (11.2 - 10)
    out = summarize(_hand_trajectory([6.0, 8.0, 11.2, 10.6, 10.2, 10.0, 10.0, 10.0, 10.0]), 10.0)
    assert float(out.overshoot_m) == pytest.approx(1.2, abs=1e-6)
    assert float(out.settling_time_s) == pytest.approx(4.0)  # last outside at t = 3 s (10.6 m)
    # never settling and a collision both give an infinite settling time
    out = summarize(_hand_trajectory([10.0, 13.0] * 5), 10.0)
    assert not np.isfinite(float(out.settling_time_s))
    out = summarize(_hand_trajectory([10.0] * 8, collided=True), 10.0)
    assert not np.isfinite(float(out.settling_time_s)) and float(out.overshoot_m) == 0.0
    assert bool(out.finite)
    # a run whose state became NaN is flagged
    out = summarize(_hand_trajectory([10.0, 9.0, np.nan, np.nan]), 10.0)
    assert not bool(out.finite)


def test_a_sweep_flags_and_warns_about_runs_that_leave_the_floats():
    """A NaN force (here a controller that computes one from the state: a NaN gain is refused
    at the boundary, a NaN made inside the loop cannot be) makes NaN states, whose spacing is
    never below s_min: without the flag they would read as collision-free runs."""
    dyn = CarFollowing(sbar=12.0)
    x0s = initial_grid(dyn, (-1.0, 1.0), (0.0, 0.0), (2, 1))
    cfg = SimConfig(duration=1.0, fps=10.0)
    good = sweep(SCENE, dyn, jp.LinearFeedback(), x0s, config=cfg, progress=False)
    assert np.asarray(good.finite).all()
    with pytest.warns(RuntimeWarning, match="2 of 2 sweep runs left the floats"):
        bad = sweep(SCENE, dyn, _NaNForce(), x0s, config=cfg, progress=False)
    assert not np.asarray(bad.finite).any() and not np.asarray(bad.collided).any()


@struct.dataclass
class _NaNForce(jp.AbstractController):
    """A force of sqrt(-1 - x2^2): NaN at every frame."""

    def step(self, state, obs):
        return jnp.sqrt(-1.0 - obs.x[1] ** 2), state


@struct.dataclass
class _LowPass(jp.AbstractController):
    """A pixel controller whose force is low-passed frame to frame: a new controller is one
    class with its own memory, and the loop needs no change."""

    stateful: ClassVar[bool] = True
    inner: PixelController = PixelController(PAPER_GAIN, "generalized")
    a: float = 0.5

    def init(self, obs):
        return jnp.zeros((), obs.x.dtype)

    def step(self, state, obs):
        u = self.a * state + (1.0 - self.a) * self.inner(obs)
        return u, u


def test_a_new_controller_is_one_class():
    dyn, cfg = CarFollowing(sbar=12.0), SimConfig(duration=2.0, fps=10.0)
    plain = simulate(SCENE, dyn, _LowPass().inner, INIT, config=cfg)
    np.testing.assert_allclose(simulate(SCENE, dyn, _LowPass(a=0.0), INIT, config=cfg).x, plain.x)
    low = simulate(SCENE, dyn, _LowPass(a=0.5), INIT, config=cfg)
    assert float(low.u[0]) == pytest.approx(0.5 * float(plain.u[0]), rel=1e-6)

    # u_k = 0.5 u_{k-1} + 0.5 u_raw(x_k), checked against the raw force at the run's own states
    def raw_force(x):
        return _LowPass().inner(jp.observe(SCENE, dyn, OracleReference(), x, x[3], cfg.dt))

    raw = jax.jit(jax.vmap(raw_force))(low.x)
    np.testing.assert_allclose(low.u[1:], 0.5 * low.u[:-1] + 0.5 * raw[1:], rtol=1e-5, atol=1e-3)
    with pytest.raises(jp.JaxpixError, match="carries memory between frames"):
        simulate(SCENE, dyn, _LowPass(), INIT, config=SimConfig(2.0, 10.0, mode="continuous"))
    with pytest.raises(jp.JaxpixError, match="must be an AbstractController"):
        simulate(SCENE, dyn, lambda obs: 0.0, INIT, config=cfg)


def test_simulate_takes_any_diffrax_solver():
    import diffrax
    import equinox as eqx

    dyn, x0 = CarFollowing(sbar=12.0), jp.InitialState(10.0, 5.0, 4.0)
    ctrl = LinearFeedback((0.0, -300.0, 900.0))
    cfg = SimConfig(duration=2.0, fps=10.0, substeps=1)
    tsit5 = simulate(SCENE, dyn, ctrl, x0, config=cfg)
    euler = simulate(SCENE, dyn, ctrl, x0, config=SimConfig(2.0, 10.0, substeps=64),
                     solver=diffrax.Euler())  # fmt: skip
    heun = simulate(SCENE, dyn, ctrl, x0, config=SimConfig(2.0, 10.0, substeps=8),
                    solver=diffrax.Heun())  # fmt: skip
    # Euler's first-order error shrinks with the step; Heun's second-order one is smaller still
    e_euler = float(jnp.max(jnp.abs(euler.x - tsit5.x)))
    e_heun = float(jnp.max(jnp.abs(heun.x - tsit5.x)))
    assert 0 < e_heun < e_euler < 0.05
    # a solver with settings that are not arrays (static in the jitted run), same arithmetic
    lax = simulate(SCENE, dyn, ctrl, x0, config=cfg, solver=diffrax.Tsit5(scan_kind="lax"))
    np.testing.assert_allclose(lax.x, tsit5.x, rtol=1e-6, atol=1e-6)
    with pytest.raises(jp.JaxpixError, match="must be a diffrax solver"):
        simulate(SCENE, dyn, ctrl, x0, config=cfg, solver="tsit5")

    class ListSolver(diffrax.Euler):  # a setting that cannot be a static argument
        options: list = eqx.field(default_factory=lambda: [1])

    with pytest.raises(jp.JaxpixError, match="hashable"):
        simulate(SCENE, dyn, ctrl, x0, config=cfg, solver=ListSolver())
