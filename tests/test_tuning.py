"""Gain parametrizations and tuning by gradient (oracle loop, 16 x 16, short horizons)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpix as jp
from jaxpix import cli
from jaxpix.gains import PDGain, SmoothGain, initial_gain, load_gain, save_gain
from jaxpix.tuning import (
    TERMS,
    CostConfig,
    TuneOptions,
    closed_loop_cost,
    evaluate,
    make_episodes,
    tune,
)

CAM = jp.Camera(width=16, height=16)
SIM = jp.SimConfig(duration=1.5, fps=10.0)
DYN = jp.CarFollowing(feedforward=True)


def _episodes(n=2, seed=0):
    key = jax.random.key(seed)
    return make_episodes(
        ("downtown", "dusk"), ("red", "blue"), (10.0, 12.0), n, key,
        x2_range=(-3.0, 2.0), x3_range=(-1.0, 1.0), dyn=DYN,
    )  # fmt: skip


# scalar and (H, W, 3) map gradients through the loop: tests/test_closedloop.py
@pytest.mark.slow
@pytest.mark.parametrize("name", ["smooth", "pd"])
def test_gradient_matches_finite_differences(name):
    with jax.enable_x64(True):
        ep = _episodes()
        ep = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), ep)
        gain = initial_gain(name, CAM, k=300.0)
        gain = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), gain)
        if name == "smooth":
            gain = gain.replace(w=0.1 * jnp.ones_like(gain.w))
        if name == "pd":
            gain = gain.replace(kd=jnp.float64(5.0))
        ref = jp.OracleReference()

        def f(g):
            return closed_loop_cost(g, CAM, ep, ref, SIM, CostConfig(), DYN)

        g = jax.jit(jax.grad(f))(gain)
        leaves = jax.tree_util.tree_leaves(g)
        assert all(bool(jnp.all(jnp.isfinite(v))) for v in leaves)
        # a random direction, scaled per leaf to the leaf's size
        keys = jax.random.split(jax.random.key(1), len(leaves))
        treedef = jax.tree_util.tree_structure(gain)
        d = jax.tree_util.tree_unflatten(
            treedef,
            [jax.random.normal(k, jnp.shape(v), jnp.float64) * (1e-3 * (1 + jnp.abs(v)))
             for k, v in zip(keys, jax.tree_util.tree_leaves(gain), strict=True)],
        )  # fmt: skip
        plus = jax.tree_util.tree_map(lambda a, b: a + b, gain, d)
        minus = jax.tree_util.tree_map(lambda a, b: a - b, gain, d)
        cost = jax.jit(f)
        fd = float(cost(plus) - cost(minus)) / 2
        dd = sum(float(jnp.sum(a * b)) for a, b in zip(leaves, jax.tree_util.tree_leaves(d),
                                                          strict=True))  # fmt: skip
        assert abs(fd) > 0 and abs(dd - fd) <= 0.03 * abs(fd), (dd, fd)


def test_pd_controller_equals_a_plain_loop():
    """kd = 0 gives the proportional loop; kd != 0 adds exactly the frame difference term."""
    scene = jp.Scene(CAM, jp.get_street("downtown"), jp.get_leader("red"))
    dyn = jp.CarFollowing(sbar=10.0, feedforward=True)
    x0 = jp.InitialState(12.0, dyn.vbar, dyn.vbar - 1.0)
    p_only = jp.simulate(scene, dyn, jp.PixelController(300.0, "generalized"), x0, config=SIM)
    pd0 = jp.simulate(scene, dyn, PDGain(300.0, 0.0).controller(CAM), x0, config=SIM)
    np.testing.assert_allclose(pd0.x, p_only.x, atol=1e-5)
    kd = 20.0
    pd = jp.simulate(scene, dyn, PDGain(300.0, kd).controller(CAM), x0, config=SIM)
    ref, ctrl = jp.OracleReference(), jp.PixelController(300.0, "generalized")

    @jax.jit
    def error(x):
        y, ybar, y0 = ref.observe(scene, dyn.spacing(x), dyn.sbar, x[3])
        return ctrl.error(ybar, y, y0)

    errs = np.asarray([error(x) for x in pd.x])
    fmax = dyn.force_max
    u_ref = fmax * 300.0 * errs.mean(axis=(1, 2, 3))
    u_ref[1:] += fmax * kd * (errs[1:] - errs[:-1]).mean(axis=(1, 2, 3)) * SIM.fps
    np.testing.assert_allclose(pd.u, u_ref, rtol=1e-3, atol=1e-2)
    assert not np.allclose(pd.x, p_only.x, atol=1e-3)  # the derivative term acts
    with pytest.raises(jp.JaxpixError, match="needs frames"):
        jp.simulate(scene, dyn, PDGain(300.0, kd).controller(CAM), x0,
                    config=jp.SimConfig(duration=1.0, mode="continuous"))  # fmt: skip


def test_smooth_gain_map_is_smooth_and_constant_at_start():
    g = SmoothGain.constant(500.0)
    np.testing.assert_allclose(g.gain_map(CAM), 500.0)
    g = g.replace(w=g.w.at[1, 2].set(0.3))
    k = np.asarray(g.gain_map(CAM))
    assert k.shape == (16, 16, 3) and np.abs(np.diff(k, axis=0)).max() < 0.1 * 500.0
    # the formula, by a plain loop, on an oblong camera (rows and columns cannot swap)
    rng = np.random.default_rng(0)
    w, col = rng.normal(size=(4, 4)) * 0.2, rng.uniform(0.5, 2.0, 3)
    g = SmoothGain(jnp.float32(500.0), jnp.asarray(w, jnp.float32), jnp.asarray(col, jnp.float32))
    cam = jp.Camera(width=12, height=8)
    want = np.zeros((8, 12, 3))
    for i in range(8):
        for j in range(12):
            shape = 1.0 + sum(w[p, q] * np.cos(p * np.pi * (i + 0.5) / 8)
                              * np.cos(q * np.pi * (j + 0.5) / 12)
                              for p in range(4) for q in range(4))  # fmt: skip
            want[i, j] = 500.0 * shape * col
    np.testing.assert_allclose(np.asarray(g.gain_map(cam)), want, rtol=1e-5)


def test_gain_save_load_and_errors(tmp_path):
    g = SmoothGain.constant(700.0).replace(g=jnp.array([1.0, 0.5, 2.0]))
    save_gain(tmp_path / "g", g, CAM, 3)
    back = load_gain(tmp_path / "g", CAM)
    np.testing.assert_allclose(back.gain_map(CAM), g.gain_map(CAM))
    with pytest.raises(jp.JaxpixError, match="tuned for 16x16"):
        load_gain(tmp_path / "g", jp.Camera(width=32, height=32))
    with pytest.raises(jp.JaxpixError, match="no checkpoint"):
        load_gain(tmp_path / "none", CAM)
    with pytest.raises(jp.JaxpixError, match="unknown gain"):
        initial_gain("banana", CAM)


def _numpy_cost(xs, us, sbar, cost, force_max):
    """The cost's definition on one run's frames (T + 1, 4) and forces (T + 1,)."""
    s = sbar - xs[:, 1]
    return np.array([
        np.mean(xs[:, 1] ** 2),
        cost.lam * np.mean(xs[:, 2] ** 2),
        cost.rho * np.mean((us / force_max) ** 2),
        cost.collision_weight * np.mean(np.maximum(cost.s_safe - s, 0.0) ** 2),
    ])  # fmt: skip


def test_closed_loop_cost_against_scipy_and_per_episode_runs():
    """The tuning cost, term by term, against two references over three episodes, one of
    which collides (closing at 12 m/s from 6 m). With K = 0 the force is zero, so each run is
    the plant's ODE alone: scipy integrates the plant's vector field (independent of the
    loop's integrator and its collision handling), stops at the collision and holds the state
    there, and the four terms are computed in NumPy. With the paper's K, each episode is
    simulated on its own (no vmap) and costed in NumPy, the effort term included."""
    import scipy.integrate

    dyn, ref, v = DYN, jp.OracleReference(), float(DYN.vbar)
    eps = jp.Episodes(
        street=jp.stack([jp.get_street(n) for n in ("downtown", "dusk", "downtown")]),
        leader=jp.stack([jp.get_leader(n) for n in ("red", "blue", "red")]),
        sbar=jnp.array([10.0, 12.0, 10.0]),
        init=jp.InitialState(
            jnp.array([12.0, 10.5, 6.0]), v, jnp.array([v - 1.0, v + 0.5, v + 12.0]),
            jnp.array([0.0, 40.0, 100.0]),
        ).broadcast(),
        vbar=jnp.float32(v),
    )  # fmt: skip
    cost, fmax = CostConfig(), float(dyn.force_max)
    s_min, ts = SIM.s_min, np.arange(SIM.n_frames + 1) / SIM.fps

    def scipy_run(i):
        d = dyn.replace(sbar=eps.sbar[i])
        init = jax.tree_util.tree_map(lambda a: a[i], eps.init)

        def rhs(t, x):
            with jax.enable_x64(True):
                return np.asarray(d.vector_field(t, jnp.asarray(x, jnp.float64), 0.0))

        def hit(t, x):
            return float(d.sbar) - x[1] - s_min

        hit.terminal = True
        x0 = np.asarray(d.error_state(init), np.float64)
        sol = scipy.integrate.solve_ivp(rhs, (0.0, ts[-1]), x0, events=hit, dense_output=True,
                                        rtol=1e-10, atol=1e-10)  # fmt: skip
        t_c = sol.t_events[0][0] if sol.t_events[0].size else np.inf
        return np.stack([sol.sol(min(t, t_c)) for t in ts]), t_c

    def one_run(gain, i):
        street, leader, init = jax.tree_util.tree_map(
            lambda a: a[i], (eps.street, eps.leader, eps.init)
        )
        scene = jp.Scene(CAM, street, leader)
        return jp.simulate(scene, dyn.replace(sbar=eps.sbar[i]), gain.controller(CAM), init,
                           reference=ref, config=SIM)  # fmt: skip

    def terms(got):
        return np.array([got[f"cost_{n}"] for n in TERMS])

    zero, paper = jp.ScalarGain(jnp.float32(0.0)), jp.ScalarGain(jnp.float32(jp.PAPER_GAIN))
    runs = [scipy_run(i) for i in range(3)]
    assert [np.isfinite(t_c) for _, t_c in runs] == [False, False, True]
    assert float(one_run(zero, 2).t_collision) == pytest.approx(runs[2][1], abs=1e-3)
    want = np.mean([_numpy_cost(xs, np.zeros(len(ts)), float(eps.sbar[i]), cost, fmax)
                    for i, (xs, _) in enumerate(runs)], axis=0)  # fmt: skip
    assert want[3] > 0.1 * want.sum()  # the collision term is in play
    got = evaluate(zero, CAM, eps, reference=ref, sim=SIM, cost=cost, dyn=dyn)
    np.testing.assert_allclose(terms(got), want, rtol=1e-5, atol=1e-9)
    assert got["collisions"] == 1

    trajs = [one_run(paper, i) for i in range(3)]
    assert [bool(t.collided) for t in trajs] == [False, False, True]
    want = np.mean([_numpy_cost(np.asarray(t.x), np.asarray(t.u), float(eps.sbar[i]), cost, fmax)
                    for i, t in enumerate(trajs)], axis=0)  # fmt: skip
    assert want[2] > 0.1 * want.sum()  # the effort term is in play
    got = evaluate(paper, CAM, eps, reference=ref, sim=SIM, cost=cost, dyn=dyn)
    np.testing.assert_allclose(terms(got), want, rtol=1e-5)
    # and the sum tune minimizes
    total = float(closed_loop_cost(paper, CAM, eps, ref, SIM, cost, dyn))
    assert total == pytest.approx(float(want.sum()), rel=1e-5)


# the same shapes and static settings as the CLI test below, so the two share one compilation
def test_tune_lowers_the_validation_cost_and_keeps_the_best(tmp_path):
    # the mechanics: descent must show on the same batch. Seed 1: starts far enough off s̄
    # for 1.5 s to favour a stronger gain under either threefry mode (seed 0's cost moved by
    # 0.2 %, and under the classic mode its tuned k went negative)
    train = val = _episodes(2, 1)
    saved = []
    start = SmoothGain.constant(100.0)  # far too weak: the gradient must raise it
    res = tune(start, CAM, train, val, reference=jp.OracleReference(), sim=SIM, dyn=DYN,
               options=TuneOptions(6, 0.1, 2), on_improve=lambda g, s: saved.append(s),
               progress=False)  # fmt: skip
    v0 = res.history[0]["val_cost"]
    assert res.best_val < 0.95 * v0 and float(res.gain.k) > 100.0 and saved
    ev = evaluate(res.gain, CAM, val, reference=jp.OracleReference(), sim=SIM, dyn=DYN)
    with pytest.raises(jp.JaxpixError, match="learning rate"):
        TuneOptions(lr=-1.0)
    with pytest.raises(jp.JaxpixError, match=r"moved into options=TuneOptions\(steps="):
        tune(start, CAM, train, val, reference=jp.OracleReference(), sim=SIM, steps=3)
    assert ev["cost"] == pytest.approx(res.best_val, rel=1e-4) and ev["runs"] == 2


def test_cli_tune_with_a_missing_checkpoint_leaves_nothing(tmp_path, capsys):
    out = tmp_path / "t"
    assert cli.main(["tune", "--checkpoint", str(tmp_path / "none"), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "no checkpoint" in err and "\n" not in err and not out.exists()


@pytest.mark.slow
def test_cli_tune_and_gain_file(tmp_path, capsys):
    out = tmp_path / "t"
    argv = ["tune", "--param", "smooth", "--steps", "2", "--reference", "oracle", "--size",
            "16", "--duration", "1.5", "--fps", "10", "--n-train", "2", "--n-val", "2",
            "--n-test", "2", "--grid-points", "2", "-o", str(out)]  # fmt: skip
    assert cli.main(argv) == 0
    for name in ("tune.json", "learning_curve.png", "gain_map.png"):
        assert (out / name).stat().st_size > 100
    import json

    report = json.loads((out / "tune.json").read_text())
    assert set(report["table"]) >= {"paper K", "tuned smooth"} and "improvement_over_grid" in report
    sim_dir = tmp_path / "s"
    assert cli.main(["simulate", "--gain-file", str(out / "gain"), "--width", "16", "--height",
                     "16", "--duration", "1", "--fps", "5", "-o", str(sim_dir)]) == 0  # fmt: skip
    assert (sim_dir / "summary.json").exists()
    capsys.readouterr()
    assert cli.main(["simulate", "--gain-file", str(out / "gain"), "-o", str(sim_dir)]) == 2
    assert "tuned for 16x16" in capsys.readouterr().err


def test_tune_resumes_where_it_stopped(tmp_path):
    """A scalar gain: ``tune``'s default path for it, forward mode, end to end."""
    train = val = _episodes(2, 0)
    kw = dict(reference=jp.OracleReference(), sim=SIM, dyn=DYN,
              progress=False)  # fmt: skip
    start = jp.ScalarGain(jnp.float32(100.0))
    opts = lambda steps, lr=0.1: TuneOptions(steps, lr, eval_every=2)  # noqa: E731
    whole = tune(start, CAM, train, val, options=opts(4), **kw)
    first = tune(start, CAM, train, val, options=opts(2), state_dir=tmp_path / "s", **kw)
    assert first.steps_run == 2
    again = tune(start, CAM, train, val, options=opts(4), state_dir=tmp_path / "s", **kw)
    assert again.steps_run == 2  # steps 3 and 4 only
    for a, b in zip(jax.tree_util.tree_leaves(again.gain), jax.tree_util.tree_leaves(whole.gain),
                    strict=True):  # fmt: skip
        np.testing.assert_allclose(a, b, rtol=1e-5)
    assert [h["step"] for h in again.history] == [h["step"] for h in whole.history]
    np.testing.assert_allclose(again.best_val, whole.best_val, rtol=1e-5)
    with pytest.raises(jp.JaxpixError, match="holds a tuning run with settings"):
        tune(start, CAM, train, val, options=opts(6, 0.2), state_dir=tmp_path / "s", **kw)


def test_tune_stops_early_when_the_validation_cost_stalls():
    train = val = _episodes(2, 0)
    # steps of 1e-12 scaled units leave float32 parameters (about 0.1, 0 and 1) unchanged, so
    # the validation cost cannot improve: two validations without gain stop a patience-2 run
    opts = TuneOptions(steps=20, lr=1e-12, eval_every=1, patience=2)
    res = tune(SmoothGain.constant(100.0), CAM, train, val, reference=jp.OracleReference(),
               sim=SIM, dyn=DYN, options=opts, progress=False)  # fmt: skip
    assert res.stopped == "early stop at step 2: no validation gain in 2 checks"
    assert res.steps_run == 2 and [h["step"] for h in res.history] == [0, 1, 2]
    assert res.best_val == res.history[0]["val_cost"] == res.history[2]["val_cost"]


def test_a_diverging_run_keeps_its_last_good_gain():
    train = val = _episodes(2, 0)
    start = SmoothGain.constant(100.0)
    # one Adam step of 1e30 scaled units sends the gain to about 1e32: the cost is not finite,
    # and the validation right after that step says so first
    res = tune(start, CAM, train, val, reference=jp.OracleReference(), sim=SIM, dyn=DYN,
               options=TuneOptions(3, 1e30, 1), progress=False)  # fmt: skip
    assert res.stopped.startswith("validation cost not finite at step 1")
    assert "kept the last good gain" in res.stopped
    assert float(res.gain.k) == pytest.approx(100.0) and res.steps_run == 1
    # validated less often, the next training step's cost is what diverges
    res = tune(start, CAM, train, val, reference=jp.OracleReference(), sim=SIM, dyn=DYN,
               options=TuneOptions(3, 1e30, 5), progress=False)  # fmt: skip
    assert "diverged at step 2" in res.stopped and "kept the last good gain" in res.stopped
    assert all(bool(jnp.all(jnp.isfinite(v))) for v in jax.tree_util.tree_leaves(res.gain))
    assert float(res.gain.k) == pytest.approx(100.0) and res.steps_run <= 1


# after the tuning tests above, whose compiled step (same shapes, settings and gain) it reuses
def test_diagnose_names_the_terms_with_a_non_finite_gradient():
    from jaxpix.tuning import diagnose

    ep = _episodes(2, 0)
    bad = SmoothGain.constant(100.0).replace(w=jnp.full((4, 4), jnp.nan, jnp.float32))
    msg = diagnose(bad, CAM, ep, jp.OracleReference(), SIM, CostConfig(), DYN)
    assert msg.startswith("the ") and "tracking" in msg and msg.endswith(" term")
    good = diagnose(SmoothGain.constant(100.0), CAM, ep, jp.OracleReference(), SIM, CostConfig(),
                    DYN)  # fmt: skip
    assert good == "the combined term"


def _random_synth(size=16, seed=0):
    """A tiny synthesizer with random weights, drawn in NumPy from the parameter shapes (no
    compilation; its flow is far from the identity, so both passes matter)."""
    cfg = jp.SynthConfig(size=size, width_mult=0.25)
    x = jnp.zeros((1, size, size, 3))
    shapes = jax.eval_shape(jp.FlowNet(cfg).init, jax.random.key(0), x, jnp.zeros((1,)))
    rng = np.random.default_rng(seed)
    params = jax.tree.map(
        lambda a: (rng.uniform(-1, 1, a.shape) / np.sqrt(np.prod(a.shape[:-1]))).astype(np.float32),
        shapes,
    )
    return jp.Synthesizer(cfg, params)


def test_forward_value_and_grad_equals_value_and_grad_and_modes_by_default():
    """Forward mode over a gain pytree (one tangent per parameter, vmapped) against reverse
    mode on a function with a known gradient; the mode each gain gets by default. (Forward
    mode through the loop: tests/test_closedloop.py, and the learned tuning step below.)"""
    from jaxpix.tuning import autodiff_for

    gain = SmoothGain(jnp.float32(2.0), jnp.arange(4.0).reshape(2, 2), jnp.array([1.0, -1.0, 3.0]))

    def f(g):
        return g.k**3 + jnp.sum(jnp.sin(g.w) * g.k) + jnp.sum(g.g**2 * jnp.sum(g.w))

    value, grads = jp.forward_value_and_grad(f, gain)
    ref_value, ref_grads = jax.value_and_grad(f)(gain)
    assert float(value) == pytest.approx(float(ref_value), rel=1e-6)
    assert float(grads.k) == pytest.approx(3 * 4.0 + float(jnp.sum(jnp.sin(gain.w))), rel=1e-5)
    for a, b in zip(jax.tree.leaves(grads), jax.tree.leaves(ref_grads), strict=True):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-5)
    gain2 = PDGain(jnp.float32(300.0), jnp.float32(5.0))
    assert autodiff_for(gain2) is jp.Autodiff.FORWARD
    assert autodiff_for(initial_gain("scalar", CAM)) is jp.Autodiff.FORWARD
    assert autodiff_for(SmoothGain.constant()) is jp.Autodiff.REVERSE
    assert autodiff_for(gain2, "reverse") is jp.Autodiff.REVERSE
    with pytest.raises(jp.JaxpixError, match="unknown autodiff mode 'sideways'"):
        TuneOptions(autodiff="sideways")
    with pytest.raises(jp.JaxpixError, match="unknown autodiff mode"):
        jp.OracleReference().with_autodiff("sideways")
    with pytest.raises(jp.JaxpixError, match="needs a scalar function"):
        jp.forward_value_and_grad(lambda g: jnp.stack([g.k, g.k]), gain)
    # the continuous mode's diffrax solve takes reverse mode only
    cont = jp.SimConfig(duration=1.0, mode="continuous")
    assert autodiff_for(gain2, None, cont) is jp.Autodiff.REVERSE
    with pytest.raises(jp.JaxpixError, match="forward mode needs the sampled"):
        autodiff_for(gain2, "forward", cont)
    # asked for by name, forward mode takes a few dozen parameters, not a pixel map's
    assert autodiff_for(SmoothGain.constant(), "forward") is jp.Autodiff.FORWARD
    pixels = initial_gain("pixelmap", CAM)
    n = sum(leaf.size for leaf in jax.tree.leaves(pixels))
    assert n > 64
    with pytest.raises(jp.JaxpixError, match=f"one tangent per parameter, {n} for this gain"):
        autodiff_for(pixels, "forward")
    from jaxpix.analysis.tune import TuneSettings

    with pytest.raises(jp.JaxpixError, match="unknown autodiff mode"):
        TuneSettings(autodiff="sideways")


@pytest.mark.slow  # the learned loop in both modes compiles for over a minute
def test_forward_mode_tuning_step_equals_reverse_mode_through_the_learned_loop():
    """The tuning step's gradient in forward mode (one tangent per parameter; the network's
    forms without their custom VJPs) against reverse mode (the custom VJPs), for a PD gain
    (two parameters) through the learned loop: moving background, generalized error."""
    from jaxpix.tuning import TERMS, _loss_and_grad, scales

    ref = jp.LearnedReference(_random_synth(), s0=40.0)
    gain = PDGain(jnp.float32(300.0), jnp.float32(5.0))
    scale = scales(gain)
    theta = jax.tree_util.tree_map(lambda g, s: g / s, gain, scale)
    args = (theta, scale, CAM, _episodes(2, 0), ref, DYN, jnp.ones(len(TERMS)))
    sim = jp.SimConfig(duration=1.0, fps=10.0)
    out = {
        mode: _loss_and_grad(*args, sim=sim, cost=CostConfig(), autodiff=mode)
        for mode in (jp.Autodiff.FORWARD, jp.Autodiff.REVERSE)
    }
    (v_f, g_f), (v_r, g_r) = out[jp.Autodiff.FORWARD], out[jp.Autodiff.REVERSE]
    np.testing.assert_allclose(v_f, v_r, rtol=1e-6)
    for name in ("kp", "kd"):
        a, b = float(getattr(g_f, name)), float(getattr(g_r, name))
        assert abs(b) > 1e-6 and a == pytest.approx(b, rel=2e-4), (name, a, b)


def test_a_non_finite_validation_cost_stops_the_run_and_keeps_the_best():
    from jaxpix.tuning import _Progress, _validate

    run = _Progress(1.0, None, 0.5, 2.0, 0, 3.0, 4, [])
    seen = []
    entry = {"step": 4}
    assert not _validate(run, entry, lambda th: float("nan"), seen.append, lambda t: t)
    assert run.best == 0.5 and run.best_val == 2.0 and run.bad == 0 and not seen
    assert _validate(run, {"step": 5}, lambda th: 1.0, lambda g, s: seen.append(g), lambda t: t)
    assert run.best == 1.0 and run.best_val == 1.0 and seen == [1.0]


def test_compare_runs_refuses_runs_over_other_test_episodes(tmp_path):
    import json

    from jaxpix.analysis.tune import compare_runs

    keys = ("cost", "abs_steady_state_error_m", "settling_time_s", "settled_fraction",
            "overshoot_m", "ultimate_bound_m", "collisions")  # fmt: skip

    def report(d, param, cost, **settings):
        row = lambda c: dict.fromkeys(keys, 1.0) | {"cost": c}  # noqa: E731
        table = {"paper K": row(10.0), "best scalar": row(8.0), f"tuned {param}": row(cost)}
        s = {"param": param, "steps": 20, "seed": 0, "n_test": 16, "plant": "road"} | settings
        (tmp_path / d).mkdir()
        (tmp_path / d / "tune.json").write_text(json.dumps({"settings": s, "table": table}))
        return tmp_path / d

    a, b = report("a", "pd", 4.0), report("b", "pixelmap", 6.0, steps=30)
    text = compare_runs([a, b])
    assert "| tuned pd |" in text and "| tuned pixelmap |" in text and "-50 %" in text
    c = report("c", "pd", 5.0, seed=1)
    with pytest.raises(jp.JaxpixError, match="tuned with other seed"):
        compare_runs([a, c])
