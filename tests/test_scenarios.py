"""Physical initial conditions, leader manoeuvres, the seed plant and the Fig. 9 statistics."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate

import jaxpix as jp
from jaxpix.analysis import braking, fig9, seed_plant

CAM = jp.Camera(width=12, height=12)
SCENE = jp.Scene(CAM, jp.get_street("downtown"), jp.get_leader("red"))
FREE = jp.LinearFeedback((0.0, 0.0, 0.0))  # no control, no camera work: the plant alone


def test_one_initial_state_means_one_start_under_any_sbar():
    """The Fig. 9 bug: an error-coordinate state built under s̄ = 10 m and run under s̄ = 20 m
    started at 20 m. A physical InitialState starts at its spacing whatever the dynamics."""
    cfg = jp.SimConfig(duration=0.5, fps=10.0)
    init = jp.InitialState(10.0)  # both at rest, 10 m apart
    for sbar in (10.0, 20.0):
        traj = jp.simulate(SCENE, jp.CarFollowing(sbar=sbar), FREE, init, config=cfg)
        assert float(traj.spacing[0]) == pytest.approx(10.0)
        assert float(traj.v1[0]) == 0.0 and float(traj.v2[0]) == 0.0
    # an error-coordinate array is refused, with the fix in one line
    x0 = jnp.array([jp.CarFollowing().vbar, 0.0, jp.CarFollowing().vbar, 0.0])
    with pytest.raises(jp.JaxpixError, match="InitialState") as info:
        jp.simulate(SCENE, jp.CarFollowing(sbar=20.0), FREE, x0, config=cfg)
    assert "\n" not in str(info.value)
    # a grid built under one s̄ and swept under another keeps its physical spacings
    grid = jp.initial_grid(jp.CarFollowing(sbar=10.0), (-2.0, 2.0), (0.0, 0.0), (3, 1))
    np.testing.assert_allclose(grid.spacing, [12.0, 10.0, 8.0])
    out = jp.sweep(SCENE, jp.CarFollowing(sbar=20.0), FREE, grid, config=cfg, progress=False)
    # uncontrolled, the follower stays at rest while the leader pulls away: the closest is
    # the start, the grid's physical spacing, not a spacing shifted by 10 m
    np.testing.assert_allclose(out.min_spacing_m, grid.spacing, atol=1e-4)


def test_tuning_episodes_are_physical_for_their_plant():
    from jaxpix.tuning import make_episodes

    seed = jp.plant("seed")
    ep = make_episodes(("downtown",), ("red",), (10.0, 20.0), 6, jax.random.key(1),
                       x2_range=(-1.0, 1.0), x3_range=(0.0, 0.0), dyn=seed)  # fmt: skip
    np.testing.assert_allclose(ep.init.follower_speed, float(seed.vbar), rtol=1e-6)
    np.testing.assert_allclose(ep.init.leader_speed, float(seed.vbar), rtol=1e-6)  # x1 = 0
    assert np.all(np.abs(np.asarray(ep.init.spacing) - np.asarray(ep.sbar)) <= 1.0 + 1e-6)
    # episodes drawn for the seed plant do not run on the road plant
    from jaxpix.gains import ScalarGain
    from jaxpix.tuning import CostConfig, evaluate

    with pytest.raises(jp.JaxpixError, match="drawn for a plant cruising at 1.157"):
        evaluate(ScalarGain(1.0), CAM, ep, reference=jp.OracleReference(),
                 sim=jp.SimConfig(1.0, 5.0), cost=CostConfig(), dyn=jp.CarFollowing())  # fmt: skip


def _leader_reference(dyn, profile, v0, ts):
    """scipy's leader speed under the same pedals: m1 dv/dt = f1(t, v) - alpha1 v."""
    m1, a1, fmax = (float(v) for v in (dyn.m1, dyn.alpha1, dyn.leader_force_max))
    t_k, thr, brk = (np.asarray(a, float) for a in (profile.times, profile.throttle, profile.brake))
    vs = float(profile.v_stop)

    def rhs(t, v):
        f = np.interp(t, t_k, thr) * fmax - m1 * np.interp(t, t_k, brk) * np.tanh(v[0] / vs)
        return [(f - a1 * v[0]) / m1]

    sol = scipy.integrate.solve_ivp(rhs, (ts[0], ts[-1]), [v0], t_eval=ts, rtol=1e-9,
                                    atol=1e-9, max_step=0.05)  # fmt: skip
    return sol.y[0]


@pytest.mark.parametrize(
    "plant_kind, profile, v0",
    [
        ("road", jp.LeaderProfile.braking(2.0, 4.0), None),
        ("road", jp.LeaderProfile.stop_and_go(1.0, 6.0, 2.0), None),
        ("seed", jp.LeaderProfile.seed(start=1.0, stop=5.0), 0.0),
    ],
)
def test_leader_follows_its_profile_like_scipy(plant_kind, profile, v0):
    dyn = jp.plant(plant_kind, profile=profile)
    v0 = float(dyn.vbar) if v0 is None else v0
    cfg = jp.SimConfig(duration=8.0, fps=20.0, substeps=4)
    traj = jp.simulate(SCENE, dyn, FREE, jp.InitialState(200.0, v0, v0), config=cfg)
    want = _leader_reference(dyn, profile, v0, np.asarray(traj.t, float))
    np.testing.assert_allclose(np.asarray(traj.v1), want, atol=2e-3 * max(1.0, v0))
    assert float(traj.v1.min()) > -1e-3  # brakes stop the car, never reverse it


def test_cruise_profile_is_eq1_exactly_and_profiles_vmap_and_differentiate():
    cfg = jp.SimConfig(duration=3.0, fps=10.0)
    init = jp.InitialState(30.0, 0.0, 0.0)
    none = jp.simulate(SCENE, jp.CarFollowing(), FREE, init, config=cfg)
    cruise = jp.simulate(SCENE, jp.CarFollowing(profile=jp.LeaderProfile.cruise()), FREE, init,
                         config=cfg)  # fmt: skip
    np.testing.assert_allclose(cruise.x, none.x, atol=1e-4)

    def final_spacing(decel):
        dyn = jp.CarFollowing(profile=jp.LeaderProfile.braking(0.5, decel))
        v = dyn.vbar
        init = jp.InitialState(30.0, v, v)
        return jp.simulate(SCENE, dyn, FREE, init, config=cfg).spacing[-1]

    decels = jnp.array([1.0, 3.0])
    batch = jax.jit(jax.vmap(final_spacing))(decels)
    one = jax.jit(final_spacing)
    np.testing.assert_allclose(batch, [one(d) for d in decels], rtol=1e-5)
    assert float(batch[1]) < float(batch[0])  # harder braking closes the gap more
    g = float(jax.jit(jax.grad(final_spacing))(2.0))
    fd = float(one(2.05) - one(1.95)) / 0.1
    assert g < 0 and abs(g - fd) <= 0.02 * abs(fd), (g, fd)

    # ... and in its times: braking later leaves a larger gap
    def spacing_at_end(at):
        dyn = jp.CarFollowing(profile=jp.LeaderProfile.braking(at, 3.0))
        init = jp.InitialState(30.0, dyn.vbar, dyn.vbar)
        return jp.simulate(SCENE, dyn, FREE, init, config=cfg).spacing[-1]

    # (off the step grid: a knot exactly on a solver stage has one-sided derivatives)
    gt = float(jax.jit(jax.grad(spacing_at_end))(1.07))
    late = jax.jit(spacing_at_end)
    fdt = float(late(1.08) - late(1.06)) / 0.02
    assert gt > 0 and abs(gt - fdt) <= 0.02 * abs(fdt), (gt, fdt)


def test_a_stopped_leader_stays_stopped_at_the_cli_frame_rates():
    """Near a stop the brake is stiff (brake / v_stop per second): too few ODE steps per frame
    would let the stopped car creep or oscillate; simulate refuses them, min_substeps gives
    enough."""
    dyn = jp.CarFollowing(profile=jp.LeaderProfile.braking(0.5, 6.0))
    v = dyn.vbar
    init = jp.InitialState(100.0, v, v)
    few = jp.SimConfig(duration=6.0, fps=10.0)
    with pytest.raises(jp.JaxpixError, match="substeps=3"):
        jp.simulate(SCENE, dyn, FREE, init, config=few)
    cfg = jp.SimConfig(duration=6.0, fps=10.0, substeps=dyn.min_substeps(few.dt))
    traj = jp.simulate(SCENE, dyn, FREE, init, config=cfg)
    stopped = np.asarray(traj.v1)[np.asarray(traj.t) > 3.5]  # 13.3 m/s at 6 m/s^2: ~2.3 s
    assert np.all(np.abs(stopped) < 0.01), stopped


@pytest.mark.parametrize(
    "spec, words",
    [
        ("-1,0.2,0;2,0.2,0", "negative"),
        ("0,0.2,0;0,0.2,0", "strictly increasing"),
        ("0,0.2,0;3,0.1,0;2,0,0", "strictly increasing"),
        ("nan,0,0", "finite"),
        ("0,nan,0", "holding nan"),
        ("0,inf,0;1,0,0", "holding inf"),
        ("0,1.5,0", "throttle"),
        ("0,0.2,-1", "brake"),
        ("brake:3", "cannot read"),
        ("brake:-1:3", "negative"),
        ("zoom", "cannot read"),
    ],
)
def test_bad_profiles_are_one_line_errors(spec, words):
    with pytest.raises(jp.JaxpixError) as info:
        jp.LeaderProfile.parse(spec)
    msg = str(info.value)
    assert "\n" not in msg and (words in msg or words.replace("negative", "[0") in msg), msg


def test_profile_presets_and_knots():
    p = jp.LeaderProfile.parse("brake:5:4")
    thr, brk = p.at(jnp.array([0.0, 4.9, 5.1, 30.0]))
    np.testing.assert_allclose(thr, [0.2, 0.2, 0.1, 0.0], atol=1e-6)
    np.testing.assert_allclose(brk, [0.0, 0.0, 2.0, 4.0], atol=1e-6)
    k = jp.LeaderProfile.parse("0,0,0; 2,0.5,0")
    np.testing.assert_allclose(k.at(1.0)[0], 0.25)
    at0 = jp.LeaderProfile.parse("brake:0:4")  # braking from the start
    np.testing.assert_allclose(at0.at(0.0)[0], 0.2)
    np.testing.assert_allclose(at0.at(1.0)[1], 4.0)
    seed = jp.LeaderProfile.parse("seed:120")
    assert float(seed.at(60.0)[0]) == pytest.approx(0.2) and float(seed.at(121.0)[1]) > 0


def test_seed_plant_is_the_fit_of_the_logged_leader():
    fit = seed_plant.fit()
    from jaxpix.dynamics import SEED_TAU, SEED_VBAR

    assert fit["vbar_mps"] == pytest.approx(SEED_VBAR, abs=1e-3)
    assert fit["tau_s"] == pytest.approx(SEED_TAU, abs=1e-3)
    assert fit["rms_residual_mps"] < 0.07  # a first-order model misses the slow creep
    dyn = jp.plant("seed")
    assert float(dyn.m1 / dyn.alpha1) == pytest.approx(SEED_TAU, rel=1e-6)
    # throttle 0.2 holds the cruise speed: the leader's force balances drag at vbar
    assert float(0.2 * dyn.leader_force_max) == pytest.approx(float(dyn.alpha1 * dyn.vbar))
    with pytest.raises(jp.JaxpixError, match="unknown plant"):
        jp.plant("moon")


def test_window_stats_on_a_hand_built_run():
    t = np.arange(0.0, 30.0, 1.0)
    s = 20.0 + np.where(np.arange(30) % 2 == 0, 1.0, -1.0)  # crosses s̄ every frame
    s[25:] = 12.0  # parked after the stop at 15 s
    u = np.zeros(30)
    u[10:13] = 5000.0  # three saturated frames in the window (force_max 4000)
    st = fig9.window_stats(t, s, u, 20.0, 4000.0, (10.0, 15.0), stop=20.0)
    assert st["mean_spacing_m"] == pytest.approx(np.mean(s[10:16]))
    assert st["crossings"] == 5 and st["saturated_fraction"] == pytest.approx(0.5)
    assert st["p95_abs_error_m"] == pytest.approx(1.0)
    assert st["park_spacing_m"] is None  # the run ends only 9 s after the stop
    st = fig9.window_stats(t, s, u, 20.0, 4000.0, (10.0, 15.0), stop=5.0)
    assert st["park_spacing_m"] == pytest.approx(np.mean(s[t >= 19.0]))
    assert st["min_spacing_m"] == 12.0
    # a follower still rolling at the end has not parked
    v2 = np.zeros(30)
    v2[-3:] = 0.3
    st = fig9.window_stats(t, s, u, 20.0, 4000.0, (10.0, 15.0), stop=5.0, v2=v2)
    assert st["park_spacing_m"] is None and st["final_follower_speed_mps"] == pytest.approx(0.3)
    with pytest.raises(jp.JaxpixError, match="holds no frame"):
        fig9.window_stats(t, s, u, 20.0, 4000.0, (40.0, None))


def test_kinematic_floor_without_drag_is_the_stopping_distance_difference():
    dyn = jp.CarFollowing(alpha1=1e-9, alpha2=1e-9, force_max=3000.0)  # a_f = 2 m/s^2
    assert braking.kinematic_floor(dyn, 10.0, 1.0) == 0.0
    want = 100.0 / 2 * (1 / 2.0 - 1 / 8.0)
    assert braking.kinematic_floor(dyn, 10.0, 8.0) == pytest.approx(want, rel=1e-6)
    # with drag, against scipy's integration of dv/dt = -(a + k v)
    a, k, v0 = 3.0, 0.04, 13.0
    sol = scipy.integrate.solve_ivp(lambda t, y: [y[1], -(a + k * y[1])], (0, 10), [0.0, v0],
                                    events=lambda t, y: y[1], rtol=1e-10, atol=1e-10)  # fmt: skip
    assert braking.stopping_distance(v0, a, k) == pytest.approx(sol.y_events[0][0][0], rel=1e-6)
    assert braking.stopping_distance(v0, 0.0, 0.0) == float("inf")  # never stops


def test_kinematic_floor_is_the_largest_lead_on_the_way_not_only_at_the_stop():
    """A faster follower that brakes harder than the leader comes closest mid-manoeuvre: both
    stopped, it is behind, but at t = dv / da it has gained dv^2 / (2 da)."""
    dyn = jp.CarFollowing(alpha1=1e-9, alpha2=1e-9, force_max=3000.0)  # a_f = 2 m/s^2
    assert braking.kinematic_floor(dyn, 15.3, 1.0, v_leader=13.3) == pytest.approx(2.0, rel=1e-5)
    # with drag (the road plant), against scipy's integration of both cars
    road = jp.plant(jp.Plant.ROAD, sbar=20.0)
    a_f, k_f = float(road.force_max / road.m2), float(road.alpha2 / road.m2)
    k_l, d, v_l, v_f = float(road.alpha1 / road.m1), 1.0, 13.3, 15.3

    def cars(t, y):
        return [y[1], -(a_f + k_f * y[1]) if y[1] > 0 else 0.0,
                y[3], -(d + k_l * y[3]) if y[3] > 0 else 0.0]  # fmt: skip

    sol = scipy.integrate.solve_ivp(cars, (0, 30), [0.0, v_f, 0.0, v_l], max_step=1e-3,
                                    rtol=1e-10, atol=1e-10)  # fmt: skip
    want = max(0.0, float(np.max(sol.y[0] - sol.y[2])))
    assert want > 0.5
    got = braking.kinematic_floor(road, v_f, d, v_leader=v_l)
    assert got == pytest.approx(want, rel=1e-3)


def test_fig9_runs_start_from_rest_ten_metres_apart_at_both_sbar(tmp_path):
    sc = fig9.SCENARIOS["seed"].replace(duration=3.0, fps=5.0, window=(0.0, None), stop=None)
    rows = fig9.run(tmp_path, scenario=sc, cases=(("downtown", "red"),), references=("oracle",),
                    controllers=("generalized",), size=12, progress=False)  # fmt: skip
    assert [r["sbar_m"] for r in rows] == [10.0, 20.0]
    for r in rows:  # from 10 m, whatever s̄ (the old code started the s̄ = 20 m run at 20 m)
        assert r["min_spacing_m"] == pytest.approx(10.0, abs=0.05), r
    # the leader waits 1.5 s: at s̄ = 10 m the follower holds; at 20 m it must open the gap
    # itself, in reverse, as the seed's follower could
    assert abs(rows[0]["final_spacing_m"] - 10.0) < 1.0
    assert rows[1]["final_spacing_m"] > 14.0
    assert (tmp_path / "fig9.png").exists() and (tmp_path / "fig9.md").exists()
