"""Issue 13: the control-space metric, the control-aware objective, the rendered batches,
the sampler's grids and the resumable training stages."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import jaxpix as jp
from jaxpix.checkpoints import save_checkpoint
from jaxpix.control import KINK_WIDTH
from jaxpix.dataset import StreamConfig, sample_views
from jaxpix.quality import Case, ControlCurves, control_curves, control_metrics, epsilon2
from jaxpix.synthesizer import FlowNet, SamplerGrid, SynthConfig, Synthesizer, grid_sample, warp
from jaxpix.train.finetune import finetune, run_stage
from jaxpix.train.objectives import LossConfig, Penalty, control_errors, loss_terms
from jaxpix.train.trainer import TrainState

TINY = SynthConfig(size=16, width_mult=0.25, name="tiny")
STREAM = StreamConfig(extra_streets=2, size=16)


def _random_synth(seed=0, zero_head=False):
    x = jnp.zeros((1, 16, 16, 3))
    # zero_head=False: PyTorch's init in the last layer too, so the flow (and the warp) is
    # random rather than the identity
    params = FlowNet(TINY, zero_head=zero_head).init(jax.random.key(seed), x, jnp.zeros((1,)))
    return Synthesizer(TINY, params)


@pytest.fixture(scope="module")
def views():
    return jax.jit(lambda k: sample_views(k, STREAM, STREAM.street_pool(), 6))(jax.random.key(3))


# -- the rendered batches --------------------------------------------------------------------


def test_sampled_views_are_the_renders_they_claim(views):
    assert views.y.shape == (6, 16, 16, 3)
    lo, hi = STREAM.s_range
    assert np.all((views.spacing >= lo) & (views.spacing <= hi))
    assert np.all((views.sbar >= STREAM.sbar_range[0]) & (views.sbar <= STREAM.sbar_range[1]))
    assert np.all((views.y >= 0) & (views.y <= 1))
    # frame and reference differ from the car-free background by their car, and the car at
    # the nearer spacing covers more of the image
    near = np.abs(np.asarray(views.y) - np.asarray(views.y0)).sum(axis=(1, 2, 3))
    ref = np.abs(np.asarray(views.ybar) - np.asarray(views.y0)).sum(axis=(1, 2, 3))
    closer = np.asarray(views.spacing) < np.asarray(views.sbar) - 2
    assert np.all(near[closer] > ref[closer])
    # deterministic in the key
    again = jax.jit(lambda k: sample_views(k, STREAM, STREAM.street_pool(), 6))(jax.random.key(3))
    np.testing.assert_array_equal(again.y, views.y)


def test_random_colours_never_come_near_the_held_out_ones():
    from jaxpix.dataset import sample_colours

    c = np.asarray(sample_colours(jax.random.key(0), StreamConfig(p_train_colour=0.0), 4000))
    sat = (c.max(1) - c.min(1)) / np.maximum(c.max(1), 1e-9)
    assert sat.min() >= 0.35 - 1e-5 and c.max(1).min() >= 0.2 - 1e-5
    for name in ("white", "black"):
        ref = np.asarray(jp.LEADER_COLOURS[name])
        assert np.linalg.norm(c - ref, axis=1).min() > 0.1


def test_near_fraction_draws_spacings_around_sbar():
    cfg = dataclasses.replace(STREAM, near_fraction=1.0, near_width=2.0)
    v = jax.jit(lambda k: sample_views(k, cfg, cfg.street_pool(), 16))(jax.random.key(1))
    d = np.abs(np.asarray(v.spacing) - np.asarray(v.sbar))
    assert d.max() <= 2.0 + 1e-5


# -- the objective ---------------------------------------------------------------------------


def _plain_control_errors(gain, y, hat, y0_hat, ybar, y0, clip=None):
    """Per sample, with numpy loops over the pixels."""
    c = (lambda u: u) if clip is None else (lambda u: min(max(u, -clip), clip))
    out_p, out_g = [], []
    for n in range(y.shape[0]):
        sp = sg_hat = sg = 0.0
        sp_star = 0.0
        count = y[n].size
        for idx in np.ndindex(y[n].shape):
            sp += hat[n][idx] - y[n][idx]
            sp_star += ybar[n][idx] - y[n][idx]
            sg_hat += abs(y[n][idx] - y0_hat[n][idx]) - abs(hat[n][idx] - y0_hat[n][idx])
            sg += abs(y[n][idx] - y0[n][idx]) - abs(ybar[n][idx] - y0[n][idx])
        out_p.append(c(gain * sp / count) - c(gain * sp_star / count))
        out_g.append(c(gain * sg_hat / count) - c(gain * sg / count))
    return np.array(out_p), np.array(out_g)


@pytest.mark.parametrize("clip", [None, 0.5])
def test_control_errors_match_a_plain_loop(clip):
    rng = np.random.default_rng(0)
    y, hat, y0h, yb, y0 = (rng.uniform(0, 1, (2, 4, 5, 3)).astype(np.float32) for _ in range(5))
    got = control_errors(7.0, y, hat, y0h, yb, y0, clip)
    want = _plain_control_errors(7.0, *(a.astype(np.float64) for a in (y, hat, y0h, yb, y0)),
                                 clip=clip)  # fmt: skip
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("plain_share", [1.0, 0.25])
def test_control_loss_value_and_gradient_against_a_plain_reference(views, plain_share):
    synth = _random_synth()
    cfg = LossConfig(control=0.3, gain=50.0, penalty=Penalty.HUBER, huber_delta=0.05,
                     plain=plain_share, background=0.5)  # fmt: skip

    def plain(params):
        s = Synthesizer(TINY, params)
        hat = s.batch(views.y, views.sbar)
        y0h = s.batch(views.y, jnp.full_like(views.sbar, cfg.s0))
        dp = cfg.gain * jnp.mean(hat - views.ybar, axis=(1, 2, 3))
        # |x| in value, with the derivative of sqrt(x^2 + w^2) (control.pixel_abs's convention)
        w2 = KINK_WIDTH**2
        a = lambda x: jnp.sqrt(x**2 + w2) + jax.lax.stop_gradient(jnp.abs(x) - jnp.sqrt(x**2 + w2))  # noqa: E731
        e_hat = a(views.y - y0h) - a(hat - y0h)
        e_star = a(views.y - views.y0) - a(views.ybar - views.y0)
        dg = cfg.gain * jnp.mean(e_hat - e_star, axis=(1, 2, 3))
        d = cfg.huber_delta
        rho = lambda x: jnp.where(jnp.abs(x) <= d, 0.5 * x**2 / d, jnp.abs(x) - 0.5 * d)  # noqa: E731
        w = cfg.plain
        control = jnp.mean(w * rho(dp) + rho(dg)) / (1 + w)
        bg = jnp.mean(jnp.abs(y0h - views.y0))
        return jnp.mean(jnp.abs(hat - views.ybar)) + cfg.control * control + cfg.background * bg

    # jitted: op by op, the network's gradient dispatches thousands of small kernels
    f = jax.jit(lambda p: loss_terms(Synthesizer(TINY, p), views, cfg)["loss"])
    np.testing.assert_allclose(f(synth.params), jax.jit(plain)(synth.params), rtol=1e-5)
    g, g_ref = jax.jit(jax.grad(f))(synth.params), jax.jit(jax.grad(plain))(synth.params)
    for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(g_ref), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-7)
    # and the gradient is the loss's: a step against it lowers the loss
    step = jax.tree_util.tree_map(lambda p, d: p - 1e-3 * d, synth.params, g)
    assert f(step) < f(synth.params)


def test_background_term_is_the_l1_of_the_learned_background(views):
    synth = _random_synth(1)
    t = loss_terms(synth, views, LossConfig(control=0.0, background=2.0))
    y0h = synth.batch(views.y, jnp.full_like(views.sbar, 40.0))
    want = np.mean(np.abs(np.asarray(y0h) - np.asarray(views.y0)))
    np.testing.assert_allclose(t["background"], want, rtol=1e-5)
    np.testing.assert_allclose(t["loss"], t["l1"] + 2.0 * want, rtol=1e-5)


def _car_terms_by_loops(y, hat, y0_hat, ybar, y0):
    """(car, error_image) with NumPy loops over samples and pixels."""
    car, err = [], []
    for n in range(y.shape[0]):
        ref = bg = err_sum = 0.0
        n_ref = n_bg = n_any = 0
        for i, j in np.ndindex(y.shape[1:3]):
            in_ref = np.max(np.abs(ybar[n, i, j] - y[n, i, j])) > 1e-3
            in_bg = np.max(np.abs(y[n, i, j] - y0[n, i, j])) > 1e-3
            n_ref, n_bg, n_any = n_ref + in_ref, n_bg + in_bg, n_any + (in_ref or in_bg)
            for c in range(3):
                ref += in_ref * abs(hat[n, i, j, c] - ybar[n, i, j, c])
                bg += in_bg * abs(y0_hat[n, i, j, c] - y0[n, i, j, c])
                v, h, h0 = y[n, i, j, c], hat[n, i, j, c], y0_hat[n, i, j, c]
                e_hat = abs(v - h0) - abs(h - h0)
                e_star = abs(v - y0[n, i, j, c]) - abs(ybar[n, i, j, c] - y0[n, i, j, c])
                err_sum += abs(e_hat - e_star)
        car.append(0.5 * (ref / (3 * max(n_ref, 1)) + bg / (3 * max(n_bg, 1))))
        err.append(err_sum / (3 * max(n_any, 1)))
    return np.mean(car), np.mean(err)


def test_car_pixel_terms_against_loops_and_their_gradient(views):
    synth = _random_synth(2)
    cfg = LossConfig(control=0.0, car=0.7, error_image=0.3)
    t = jax.jit(lambda p: loss_terms(Synthesizer(TINY, p), views, cfg))(synth.params)
    hat = synth.batch(views.y, views.sbar)
    y0h = synth.batch(views.y, jnp.full_like(views.sbar, cfg.s0))
    arrays = (views.y, hat, y0h, views.ybar, views.y0)
    car, err = _car_terms_by_loops(*(np.asarray(a, np.float64) for a in arrays))
    assert car > 1e-3 and err > 1e-3  # a random warp: both terms are live
    np.testing.assert_allclose([t["car"], t["error_image"]], [car, err], rtol=1e-5)
    np.testing.assert_allclose(t["loss"], t["l1"] + 0.7 * car + 0.3 * err, rtol=1e-5)

    # the gradient, against the same sums written with the masks as NumPy constants
    y, yb, y0 = (np.asarray(a) for a in (views.y, views.ybar, views.y0))
    m_ref = (np.abs(yb - y).max(-1, keepdims=True) > 1e-3).astype(np.float32)
    m_bg = (np.abs(y - y0).max(-1, keepdims=True) > 1e-3).astype(np.float32)
    m_any = np.maximum(m_ref, m_bg)
    assert 0 < m_ref.mean() < 0.5 and 0 < m_bg.mean() < 0.5  # the car, not the street
    w2 = KINK_WIDTH**2
    a = lambda x: jnp.sqrt(x**2 + w2) + jax.lax.stop_gradient(jnp.abs(x) - jnp.sqrt(x**2 + w2))  # noqa: E731

    def plain(params):
        s = Synthesizer(TINY, params)
        h, h0 = s.batch(views.y, views.sbar), s.batch(views.y, jnp.full_like(views.sbar, 40.0))
        per = lambda x, m: jnp.sum(x, (1, 2, 3)) / (3 * np.maximum(m.sum((1, 2, 3)), 1))  # noqa: E731
        c = 0.5 * (per(m_ref * jnp.abs(h - yb), m_ref) + per(m_bg * jnp.abs(h0 - y0), m_bg))
        e = per(jnp.abs(a(y - h0) - a(h - h0) - a(y - y0) + a(yb - y0)), m_any)
        return jnp.mean(jnp.abs(h - yb)) + 0.7 * jnp.mean(c) + 0.3 * jnp.mean(e)

    f = jax.jit(lambda p: loss_terms(Synthesizer(TINY, p), views, cfg)["loss"])
    g, g_ref = jax.jit(jax.grad(f))(synth.params), jax.jit(jax.grad(plain))(synth.params)
    scale = max(float(jnp.abs(x).max()) for x in jax.tree.leaves(g_ref))
    for x, r in zip(jax.tree.leaves(g), jax.tree.leaves(g_ref), strict=True):
        np.testing.assert_allclose(x, r, rtol=1e-3, atol=1e-5 * scale)  # float32 sums
    # recorded only when set: runs from before the terms existed still resume
    assert "car" not in LossConfig().to_dict() and cfg.to_dict()["car"] == 0.7


def test_flow_supervision_against_loops(views):
    synth = _random_synth(3)
    cfg = LossConfig(control=0.0, flow=0.2, flow_snap=0.6)
    t = jax.jit(lambda p: loss_terms(Synthesizer(TINY, p), views, cfg))(synth.params)
    f_bar = np.asarray(synth.flow(views.y, views.sbar), np.float64)
    f_0 = np.asarray(synth.flow(views.y, jnp.full_like(views.sbar, 40.0)), np.float64)
    y, yb, y0 = (np.asarray(a, np.float64) for a in (views.y, views.ybar, views.y0))
    terms = []
    for n in range(y.shape[0]):  # loops over the pixels, NumPy
        pix = list(np.ndindex(16, 16))
        car = [(i, j) for i, j in pix if np.abs(yb[n, i, j] - y0[n, i, j]).max() > 1e-3]
        obs = {(i, j) for i, j in pix if np.abs(y[n, i, j] - y0[n, i, j]).max() > 1e-3}
        still = [p for p in pix if p not in obs and p not in car]
        centre = {p: np.array([(2 * p[1] + 1) / 16 - 1, (2 * p[0] + 1) / 16 - 1]) for p in pix}
        c = np.mean([centre[p] for p in car], axis=0)
        ratio = float(views.sbar[n]) / float(views.spacing[n])
        target = {p: (c + 0.6 * (centre[p] - c)) * ratio - centre[p] for p in car}
        err = [np.abs(f_bar[n, i, j] - target[i, j]).sum() for i, j in car]
        bar0 = [np.abs(f_bar[n, i, j]).sum() for i, j in still]
        zero0 = [np.abs(f_0[n, i, j]).sum() for i, j in still]
        assert car and still  # every sample has a car and a street around it
        terms.append(8 * (sum(err) / (2 * len(car)) + 0.5 * sum(bar0) / (2 * len(still))
                          + 0.5 * sum(zero0) / (2 * len(still))))  # fmt: skip
    np.testing.assert_allclose(t["flow"], np.mean(terms), rtol=1e-5)
    np.testing.assert_allclose(t["loss"], t["l1"] + 0.2 * t["flow"], rtol=1e-5)
    # its gradient is the loss's: a small step against it lowers the loss
    f = jax.jit(lambda p: loss_terms(Synthesizer(TINY, p), views, cfg)["loss"])
    g = jax.jit(jax.grad(f))(synth.params)
    assert f(jax.tree.map(lambda p, d: p - 1e-3 * d, synth.params, g)) < f(synth.params)
    with pytest.raises(jp.JaxpixError, match="flow_snap"):
        LossConfig(flow_snap=0.0)


def test_paper_objective_is_the_l1_alone(views):
    synth = _random_synth()
    t = loss_terms(synth, views, LossConfig(control=0.0))
    hat = synth.batch(views.y, views.sbar)
    # two float32 means over the same values, summed in different orders
    np.testing.assert_allclose(t["loss"], np.mean(np.abs(hat - views.ybar)), rtol=1e-5)
    for bad in ({"control": -1.0}, {"background": float("nan")}, {"car": -0.1},
                {"error_image": float("nan")}, {"flow": -1.0}):  # fmt: skip
        with pytest.raises(jp.JaxpixError, match="flow weights and the plain share must be >= 0"):
            LossConfig(**bad)
    with pytest.raises(jp.JaxpixError, match="penalty"):
        LossConfig(penalty="huber")


# -- the control-space metric ----------------------------------------------------------------


def test_oracle_against_itself_scores_zero():
    s = np.linspace(4.0, 40.0, 73)
    star = -80.0 * (s - 12.0)[None, None]  # pushes toward s̄ = 12 m, crosses -fbar2 at 22 m
    curves = ControlCurves((Case("downtown", "red"),), np.array([12.0]), s,
                           {"plain": star, "generalized": star},
                           {"plain": star.copy(), "generalized": star.copy()})  # fmt: skip
    dyn = jp.CarFollowing()  # fbar2 = 800 N
    for r in control_metrics(curves, dynamics=dyn):
        assert r["max_du_N"] == 0 and r["rms_du_N"] == 0
        assert r["eq_ff_m"] == pytest.approx(12.0) and r["eq_ff_rel_error"] == pytest.approx(0)
        assert r["eq_noff_oracle_m"] == pytest.approx(12.0 + 800.0 / 80.0)
        assert r["eq_noff_rel_error"] == pytest.approx(0.0)
        assert r["sign_ok"] and r["oracle_sign_ok"] and r["sign_ok_where_oracle"]
        # slope 80 N/m at 22 m: 5 % of it (1.1 m) is 88 N of force error
        assert r["noff_slope_N_per_m"] == pytest.approx(80.0)
        assert r["noff_tolerance_N"] == pytest.approx(88.0) and r["du_at_noff_N"] == 0
    assert epsilon2(curves, "generalized") == 0.0
    # a learned force off by exactly that tolerance moves the equilibrium by 5 %
    off = dataclasses.replace(curves, hat={k: v - 88.0 for k, v in curves.star.items()})
    (r, _) = control_metrics(off, dynamics=dyn)
    assert r["eq_noff_rel_error"] == pytest.approx(0.05) and r["du_at_noff_N"] == pytest.approx(88)
    assert r["du_over_noff_tolerance"] == pytest.approx(1.0)
    # where the exact force never reaches the cruise force, the target is undefined, not missed
    from jaxpix.analysis.openloop import summarize_control, worst_noff

    weak = dataclasses.replace(curves, star={k: v * 0.1 for k, v in curves.star.items()})
    rows = control_metrics(weak, dynamics=dyn)
    assert all(r["eq_noff_oracle_m"] is None and r["noff_tolerance_N"] is None for r in rows)
    assert np.isnan(worst_noff(rows)) and summarize_control(rows)[0]["noff_oracle_roots"] == 0
    # where the oracle has one and the learned curve has none: infinitely wrong
    flat = dataclasses.replace(curves, hat={k: 0 * v for k, v in curves.star.items()})
    assert worst_noff(control_metrics(flat, dynamics=dyn)) == np.inf


def test_pull_in_limit_on_curves_with_known_roots():
    # -u - fbar2 = c (s - 25)(55 - s): the no-feedforward equilibrium at 25 m, the force above
    # the cruise force from there to 55 m and below it beyond
    from jaxpix.dynamics import CarFollowing
    from jaxpix.quality import pull_in_limit

    dyn = CarFollowing()
    fbar2 = float(dyn.alpha2 * dyn.vbar)
    s = np.arange(4.0, 80.0 + 1e-9, 0.5)
    hat = -fbar2 - 2.0 * (s - 25.0) * (55.0 - s)
    star = -fbar2 - 3.0 * (s - 24.0)  # beats the cruise force to the grid's end
    assert pull_in_limit(s, hat, fbar2, 25.0, slack=0) == pytest.approx(55.0)
    assert pull_in_limit(s, star, fbar2, 24.0) == np.inf
    assert pull_in_limit(s, hat, fbar2, None) is None
    # with the default slack (5 % of the cruise force) the band ends where the force is that
    # far short: 2 (s - 25)(55 - s) = -0.05 fbar2, a little past 55 m
    edge = 40.0 + np.sqrt(15.0**2 + 0.05 * fbar2 / 2.0)
    assert pull_in_limit(s, hat, fbar2, 25.0) == pytest.approx(edge, abs=0.05)
    # a dip a few newtons under the cruise force does not end it; one past the slack does
    for depth, end in ((3.0, np.inf), (0.1 * fbar2, 40.0)):
        dip = star + np.where((s > 39.5) & (s < 41), 3.0 * (s - 24.0) + depth, 0.0)
        assert pull_in_limit(s, dip, fbar2, 24.0) == pytest.approx(end, abs=0.5)
    # off the grid points: the root between two of them, linearly interpolated
    s2 = np.arange(4.3, 80.0, 0.7)
    got = pull_in_limit(s2, -fbar2 - 2.0 * (s2 - 25.0) * (55.0 - s2), fbar2, 25.0, slack=0)
    assert abs(got - 55.0) < 0.7 and got != 55.0
    curves = ControlCurves((Case("downtown", "red"),), np.array([20.0]), s,
                           {k: star[None, None] for k in ("plain", "generalized")},
                           {k: hat[None, None] for k in ("plain", "generalized")})  # fmt: skip
    (row, _) = control_metrics(curves, dynamics=dyn)
    assert row["eq_noff_m"] == pytest.approx(25.0)
    assert row["pull_in_to_m"] == pytest.approx(edge, abs=0.05)
    assert row["pull_in_to_oracle_m"] == 80.0  # capped at the grid's end
    assert "pull_in_to_warp_m" not in row


def test_eps2_is_the_analysed_case_and_region_only():
    # jaxpix analyze's ε2: harbour/red at its trained position, s̄ = 10 m, x2 = s̄ - s in
    # [-6, 4] m; errors anywhere else (another case, position, s̄ or spacing) do not count
    from jaxpix.analysis.openloop import EPS2_REGION, eps2_s10

    s = np.arange(4.0, 30.0, 0.5)
    cases = (Case("downtown", "red"), Case("harbour", "red", 50.0), Case("harbour", "red"))
    star = np.zeros((3, 2, s.size))
    rng = np.random.default_rng(0)
    err = rng.uniform(0, 100, star.shape)
    err[:2] += 5000.0  # the other cases
    err[2, 1] += 5000.0  # s̄ = 20 m
    x2 = 10.0 - s
    outside = (x2 < EPS2_REGION[0]) | (x2 > EPS2_REGION[1])
    err[2, 0, outside] += 5000.0
    hat = {"plain": star + 7e4, "generalized": star + err}
    curves = ControlCurves(cases, np.array([10.0, 20.0]), s, {k: star for k in hat}, hat,
                           warp={k: v - 2 * err for k, v in hat.items()})  # fmt: skip
    expect = err[2, 0, ~outside].max()
    assert eps2_s10(curves) == pytest.approx(expect)
    assert eps2_s10(curves, "warp") == pytest.approx(expect)  # |-err| = err
    assert np.isnan(eps2_s10(dataclasses.replace(curves, sbars=np.array([15.0, 20.0]))))
    with pytest.raises(jp.JaxpixError, match="reference must be 'hat' or 'warp'"):
        eps2_s10(curves, "outside")


def test_a_synthesizer_that_copies_its_input_has_the_known_curve():
    # zero flow on the pixel-centre grid copies the frame: ŷ̄ = y and ŷ0 = y, so û = 0 for
    # both error images, and |û - u*| = |u*|
    synth = _random_synth(zero_head=True)
    cases = (Case("downtown", "red"), Case("dusk", "white", 50.0))
    s = np.linspace(5.0, 30.0, 11)
    curves = control_curves(synth, cases, (10.0, 20.0), s)
    for kind in ("plain", "generalized"):
        np.testing.assert_allclose(curves.hat[kind], 0.0, atol=1e-3)
    rows = control_metrics(curves)
    for r in rows:
        i = [c.street for c in cases].index(r["street"])
        j = [10.0, 20.0].index(r["sbar_m"])
        star = curves.star[r["kind"]][i, j]
        assert r["max_du_N"] == pytest.approx(np.abs(star).max(), rel=1e-4, abs=1e-2)
        assert r["eq_noff_m"] is None  # 0 + fbar2 never crosses zero
        assert not r["sign_ok"]
        # a copy's force error is -u*, and the exact error image is zero away from the cars:
        # none of it comes from pixels outside the footprint
        assert r["max_du_outside_car_N"] < 1e-3 * r["max_du_N"]
    # the rescaling warp is the exact reference where no warp is needed (s = s̄); elsewhere
    # it differs (at 16 px a car 20 m away is under a pixel)
    for kind in ("plain", "generalized"):
        w, star = curves.warp[kind][:, 0], curves.star[kind][:, 0]
        at_sbar = np.searchsorted(s, 10.0)
        np.testing.assert_allclose(w[:, at_sbar], star[:, at_sbar], atol=0.1)
        assert np.abs(w - star).max() > 100
    # the exact curve is the oracle loop's own force: u* at s̄ is 0, to float32 rounding (one
    # unit in the last place of a pixel, 6e-8, is 0.4 N of F K = 6461 N x 983; the curve
    # spans thousands of newtons)
    at = np.searchsorted(s, 10.0)
    np.testing.assert_allclose(curves.star["generalized"][:, 0, at], 0.0, atol=0.1)
    np.testing.assert_allclose(curves.star["plain"][:, 0, at], 0.0, atol=0.1)
    assert np.abs(curves.star["generalized"]).max() > 1000
    # a non-finite force makes ε2 undefined, which is said, not returned as NaN
    nan_hat = {k: np.full_like(v, np.nan) for k, v in curves.hat.items()}
    with pytest.raises(jp.JaxpixError, match="non-finite"):
        epsilon2(dataclasses.replace(curves, hat=nan_hat), "generalized")
    # bad grids are refused before anything runs (np.interp would misread a descending one)
    for bad_s, bad_sbars, match in ((s[::-1], (10.0,), "increasing"), (s, (), "sbars"),
                                    (s, (np.nan,), "sbars")):  # fmt: skip
        with pytest.raises(jp.JaxpixError, match=match):
            control_curves(synth, cases, bad_sbars, bad_s)


def test_warp_reference_in_the_loop_is_the_warp_curve():
    # the closed loop's WarpReference (observe, then the pixel controller) gives the force of
    # control_curves' warp curve, which builds the same warp in its own program
    from jaxpix.dynamics import CarFollowing

    synth = _random_synth(zero_head=True)
    case, sbar, snap = Case("harbour", "red", 50.0), 10.0, 0.7
    s = np.array([6.0, 10.0, 17.0])
    curves = control_curves(synth, (case,), (sbar,), s, warp_snap=snap)
    cam = jp.Camera(width=16, height=16)
    scene = jp.Scene(cam, jp.get_street(case.street), jp.get_leader(case.colour))
    dyn = CarFollowing(sbar=sbar)
    ref = jp.WarpReference(snap=snap).check(cam)

    @jax.jit
    def force(kind_is_plain, spacing):
        x = dyn.error_state(jp.InitialState(spacing, dyn.vbar, dyn.vbar))
        obs = jp.observe(scene, dyn, ref, x, case.position, 0.1)
        plain = jp.PixelController(jp.PAPER_GAIN, "plain")(obs)
        generalized = jp.PixelController(jp.PAPER_GAIN, "generalized")(obs)
        return jnp.where(kind_is_plain, plain, generalized)

    for kind in ("plain", "generalized"):
        got = [float(force(kind == "plain", v)) for v in s]
        np.testing.assert_allclose(got, curves.warp[kind][0, 0], rtol=1e-4, atol=0.5)
        # and not the exact curve: the warp differs from the oracle away from s̄
        assert np.abs(np.asarray(got) - curves.star[kind][0, 0]).max() > 50

    # differentiable in spacing both ways: reverse mode, and forward mode once built for it
    def gen_force(r, spacing):
        x = dyn.error_state(jp.InitialState(spacing, dyn.vbar, dyn.vbar))
        obs = jp.observe(scene, dyn, r, x, case.position, 0.1)
        return jp.PixelController(jp.PAPER_GAIN, "generalized")(obs)

    rev = jax.jit(jax.grad(gen_force, argnums=1))(ref, 12.0)
    fwd_ref = ref.with_autodiff(jp.Autodiff.FORWARD)
    _, fwd = jax.jit(lambda r: jax.jvp(lambda v: gen_force(r, v), (12.0,), (1.0,)))(fwd_ref)
    assert float(rev) != 0 and float(fwd) == pytest.approx(float(rev), rel=1e-4, abs=1e-3)
    # at s = s̄ the geometric warp's reference is the oracle's, pixel for pixel
    x = dyn.error_state(jp.InitialState(sbar, dyn.vbar, dyn.vbar))
    warp_obs = jp.observe(scene, dyn, jp.WarpReference(), x, case.position, 0.1)
    oracle_obs = jp.observe(scene, dyn, jp.OracleReference(), x, case.position, 0.1)
    np.testing.assert_allclose(warp_obs.ybar, oracle_obs.ybar, atol=1e-5)
    np.testing.assert_allclose(warp_obs.y0, oracle_obs.y0, atol=0)
    with pytest.raises(jp.JaxpixError, match="needs the true spacing"):
        ref(scene, oracle_obs.y, sbar, 0.0)
    with pytest.raises(jp.JaxpixError, match="snap"):
        jp.WarpReference(snap=-0.1).check(cam)


def test_car_footprint_is_the_pixels_within_the_margin_of_either_car():
    from jaxpix.quality import car_footprint

    rng = np.random.default_rng(4)
    a = (rng.uniform(size=(2, 12, 12)) > 0.97) * rng.uniform(size=(2, 12, 12))
    b = np.zeros((12, 12))
    b[5, 7] = 0.3  # a partly covered pixel counts
    got = np.asarray(car_footprint(jnp.asarray(a), jnp.asarray(b)[None], margin=2))
    for n in range(2):  # Chebyshev distance to the nearest silhouette pixel, by loops
        cars = [(i, j) for i, j in np.ndindex(12, 12) if a[n, i, j] > 0 or b[i, j] > 0]
        for i, j in np.ndindex(12, 12):
            near = any(max(abs(i - ci), abs(j - cj)) <= 2 for ci, cj in cars)
            assert got[n, i, j] == near, (n, i, j)
    assert 0 < got.mean() < 1
    with pytest.raises(jp.JaxpixError, match="margin"):
        car_footprint(jnp.asarray(a), jnp.asarray(b)[None], margin=-1)


def test_rescaling_flow_moves_the_car_to_the_reference_spacing():
    from jaxpix.quality import rescaling_flow
    from jaxpix.renderer import draw_leader, render_background

    cam = jp.Camera(width=64, height=64)

    @jax.jit  # one program: op by op, the renderer dispatches hundreds of small kernels
    def frames(street, leader):
        bg = render_background(cam, street)
        y, _ = draw_leader(cam, leader, 3.0, bg)  # the frame: the car near, large
        return y, *draw_leader(cam, leader, 6.0, bg)  # the reference: half its size

    y, ybar, sil = frames(jp.get_street("downtown"), jp.get_leader("red"))
    inner = np.asarray(sil) > 0.999  # whole car pixels of the reference
    assert inner.sum() > 40
    moved = warp(y, rescaling_flow(sil, 3.0, 6.0))
    err = np.abs(np.asarray(moved) - np.asarray(ybar)).max(-1)[inner]
    copy = np.abs(np.asarray(y) - np.asarray(ybar)).max(-1)[inner]
    inverse = np.abs(np.asarray(warp(y, rescaling_flow(sil, 6.0, 3.0))) - np.asarray(ybar))
    # the rear face (the car's first metre; most of its pixels here) lands where it should;
    # the cabin and roof, further back, are off (the flow's rear-plane approximation)
    assert np.mean(err < 0.02) > 0.5
    assert np.mean(copy < 0.02) == 0  # the copy shows the street there
    assert np.mean(inverse.max(-1)[inner] < 0.02) < 0.1  # s / s̄ would be wrong
    # off the car the flow is zero: the pixel is copied
    np.testing.assert_array_equal(np.asarray(moved)[np.asarray(sil) == 0],
                                  np.asarray(y)[np.asarray(sil) == 0])  # fmt: skip
    # snap: at s = s̄ the sampled point goes half way to the silhouette-weighted centre
    sil_np = np.asarray(sil, np.float64)
    jj, ii = np.meshgrid(np.arange(64), np.arange(64))
    centres = np.stack([(2 * jj + 1) / 64 - 1, (2 * ii + 1) / 64 - 1], -1)
    c = (centres * sil_np[..., None]).sum((0, 1)) / sil_np.sum()
    half = np.asarray(rescaling_flow(sil, 6.0, 6.0, snap=0.5))
    on = sil_np > 0
    np.testing.assert_allclose(half[on], 0.5 * (c - centres[on]), atol=1e-6)
    assert np.all(half[~on] == 0)


# -- the sampler's identity grid -------------------------------------------------------------


def test_authors_grid_is_linspace_and_samples_as_pytorch_would():
    g = np.asarray(jp.synthesizer.identity_grid(4, 6, SamplerGrid.AUTHORS))
    np.testing.assert_allclose(g[0, :, 0], np.linspace(-1, 1, 6), atol=1e-7)
    np.testing.assert_allclose(g[:, 0, 1], np.linspace(-1, 1, 4), atol=1e-7)
    rng = np.random.default_rng(1)
    image = rng.uniform(0, 1, (4, 6, 3)).astype(np.float32)
    out = np.asarray(warp(image, np.zeros((4, 6, 2), np.float32), SamplerGrid.AUTHORS))
    # zero flow on the authors' grid is no identity: each output pixel reads the input at
    # ((g + 1) N - 1) / 2, bilinearly, zero outside
    for i in range(4):
        for j in range(6):
            x = ((np.linspace(-1, 1, 6)[j] + 1) * 6 - 1) / 2
            yy = ((np.linspace(-1, 1, 4)[i] + 1) * 4 - 1) / 2
            acc = np.zeros(3)
            for dy in (0, 1):
                for dx in (0, 1):
                    xi, yi = int(np.floor(x)) + dx, int(np.floor(yy)) + dy
                    wgt = (1 - abs(x - xi)) * (1 - abs(yy - yi))
                    if 0 <= xi < 6 and 0 <= yi < 4:
                        acc += wgt * image[yi, xi]
            np.testing.assert_allclose(out[i, j], acc, atol=1e-5)
    assert not np.allclose(out, image, atol=1e-3)
    np.testing.assert_allclose(warp(image, np.zeros((4, 6, 2), np.float32)), image, atol=1e-6)
    # the network config carries the choice, and a bad name is refused
    cfg = SynthConfig(size=16, grid="authors")
    assert cfg.grid is SamplerGrid.AUTHORS
    flow = jnp.zeros((1, 16, 16, 2))
    img = jnp.asarray(rng.uniform(0, 1, (1, 16, 16, 3)), jnp.float32)
    np.testing.assert_allclose(
        jax.vmap(lambda i, f: warp(i, f, cfg.grid))(img, flow)[0],
        grid_sample(img[0], jp.synthesizer.identity_grid(16, 16, "authors")),
    )
    with pytest.raises(jp.JaxpixError, match="sampler grid"):
        SynthConfig(grid="corners")


# -- resumable training stages ---------------------------------------------------------------


class _Crash(Exception):
    pass


def _without_time(lines):
    return [{k: v for k, v in json.loads(x).items() if k != "seconds"} for x in lines]


def test_run_stage_resumes_after_a_crash_as_if_uninterrupted(tmp_path):
    opt = optax.adam(0.1)

    def make(crash_at=None):
        @jax.jit
        def step_jit(state, key):
            g = jax.grad(lambda p: jnp.sum((p["w"] - jax.random.normal(key, (3,))) ** 2))(
                state.params
            )
            upd, opt_state = opt.update(g, state.opt_state, state.params)
            return TrainState(optax.apply_updates(state.params, upd), opt_state,
                              state.step + 1), {"loss": jnp.sum(g["w"] ** 2)}  # fmt: skip

        def step(state, key):
            if crash_at is not None and int(state.step) == crash_at:
                raise _Crash
            return step_jit(state, key)

        return step

    p0 = {"w": jnp.zeros(3)}
    state0 = TrainState(p0, opt.init(p0), jnp.asarray(0, jnp.int32))
    ev = lambda p: {"w0": p["w"][0]}  # noqa: E731
    kw = dict(steps=6, seed=3, eval_every=2, checkpoint_every=2, desc="t", progress=False)
    run_stage(tmp_path / "a", {"k": 1}, state0, make(), ev, **kw)
    with pytest.raises(_Crash):
        run_stage(tmp_path / "b", {"k": 1}, state0, make(crash_at=5), ev, **kw)
    res = run_stage(tmp_path / "b", {"k": 1}, state0, make(), ev, **kw)
    assert res["resumed_from"] == 4
    la = (tmp_path / "a" / "log.jsonl").read_text().splitlines()
    lb = (tmp_path / "b" / "log.jsonl").read_text().splitlines()
    assert _without_time(la) == _without_time(lb)
    with pytest.raises(jp.JaxpixError, match="settings"):
        run_stage(tmp_path / "b", {"k": 2}, state0, make(), ev, **kw)


@pytest.mark.slow
def test_finetune_resumes_after_a_crash_bit_identical(tmp_path, monkeypatch):
    import jaxpix.train.finetune as ft

    init = tmp_path / "init"
    save_checkpoint(init, 0, _random_synth(2).params,
                    {"size": 16, "width_mult": 0.25, "name": "tiny", "kind": "params"})  # fmt: skip
    wide = jp.SynthConfig(size=16, width_mult=0.5, name="tiny-wide", max_width=64)
    kw = dict(init=init, steps=3, batch=2, stream=STREAM, eval_every=1, checkpoint_every=1,
              loss=LossConfig(penalty=Penalty.HUBER), progress=False,
              widen_to=wide, flow_deadzone=0.01, skips=True)  # fmt: skip  # grown, thresholded,
    # skip connections added (in that order: widen refuses a skip network): it resumes
    finetune(tmp_path / "a", **kw)
    real = ft.make_step

    def crashing(*a, **k):
        step = real(*a, **k)

        def f(state, key):
            if int(state.step) == 2:
                raise _Crash
            return step(state, key)

        return f

    monkeypatch.setattr(ft, "make_step", crashing)
    with pytest.raises(_Crash):
        finetune(tmp_path / "b", **kw)
    monkeypatch.setattr(ft, "make_step", real)
    assert finetune(tmp_path / "b", **kw)["resumed_from"] == 2
    a, b = jp.load_synthesizer(tmp_path / "a"), jp.load_synthesizer(tmp_path / "b")
    assert a.config == b.config == dataclasses.replace(wide, flow_deadzone=0.01, skips=True)
    for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params), strict=True):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(jp.JaxpixError, match="learning rate"):
        finetune(tmp_path / "c", **{**kw, "lr": float("nan")})
    assert not (tmp_path / "c").exists()


def test_recorded_loss_settings_keep_their_keys_while_the_new_terms_are_off():
    from jaxpix.train.closedloop import LoopConfig, loop_settings

    # the keys a checkpoint recorded before the car, error-image and flow terms existed: a
    # run written then must still resume (its settings are compared exactly)
    old_keys = {"control", "plain", "background", "gain", "s0", "penalty", "huber_delta", "clip"}
    assert set(loop_settings(LoopConfig())["anchor_loss"]) == old_keys
    assert set(LossConfig().to_dict()) == old_keys
    on = LossConfig(flow=0.1).to_dict()
    assert on["flow"] == 0.1 and on["flow_snap"] == 0.7 and "car" not in on


@pytest.mark.slow
def test_closed_loop_cost_gradient_matches_finite_differences():
    from jaxpix.train.closedloop import LoopConfig, loop_cost, sample_episodes

    loop = LoopConfig(episodes=2, duration=0.5, fps=10.0, s0_range=(8.0, 14.0))
    sim = jp.SimConfig(duration=loop.duration, fps=loop.fps)
    episodes = sample_episodes(jax.random.key(5), STREAM, STREAM.street_pool(), loop)
    cam = jp.Camera(width=16, height=16)
    synth = _random_synth(4)

    @jax.jit
    def cost(params):
        t = loop_cost(Synthesizer(TINY, params), cam, episodes, loop, sim)
        return t["spacing"] + t["force"]

    g = jax.jit(jax.grad(cost))(synth.params)
    norm = float(jnp.sqrt(sum(jnp.sum(a**2) for a in jax.tree.leaves(g))))
    assert np.isfinite(norm) and norm > 0
    d = jax.tree_util.tree_map(lambda a: a / norm, g)
    eps = 1e-2
    shift = lambda s: jax.tree_util.tree_map(lambda p, v: p + s * v, synth.params, d)  # noqa: E731
    fd = (float(cost(shift(eps))) - float(cost(shift(-eps)))) / (2 * eps)
    assert fd == pytest.approx(norm, rel=0.05)
    # forces compared clipped: at 0.001 throttle the force term is at most (0.002)^2
    tight = dataclasses.replace(loop, u_clip=1e-3)
    terms = jax.jit(lambda p: loop_cost(Synthesizer(TINY, p), cam, episodes, tight, sim))(
        synth.params
    )
    unclipped = float(loop_cost(synth, cam, episodes, loop, sim)["force"])
    assert float(terms["force"]) <= 4e-6 < unclipped
    with pytest.raises(jp.JaxpixError, match="u_clip"):
        LoopConfig(u_clip=0.0)


def test_ablation_refuses_bad_rows_and_mismatched_runs():
    from jaxpix.analysis import ablation

    assert ablation.parse_spec("B3=runs/b3:77:note") == ("B3", "runs/b3", 77.0, "note")
    for bad in ("B3", "=runs/b3", "B3=", "B3=runs/b3:soon"):
        with pytest.raises(jp.JaxpixError, match="row"):
            ablation.parse_spec(bad)
    rows = [{"street": "harbour", "colour": "red", "sbar_m": s, "collided": False}
            for s in (10.0, 20.0)]  # fmt: skip
    runs = {"rows": rows, "spacing": np.zeros((2, 5))}
    cols = ablation.loop_columns(runs, {"rows": rows, "spacing": np.ones((2, 5))})
    assert cols["p95_vs_oracle_10_m"] == pytest.approx(1.0) and cols["collisions"] == 0
    # a run that left the floats: its p95 is no number, so the worst is inf, not the other
    # case's, and it is counted apart from the collisions
    nan = {"rows": [rows[0], {**rows[0], "street": "dusk", "finite": False}, rows[1]],
           "spacing": np.stack([np.zeros(5), np.full(5, np.nan), np.zeros(5)])}  # fmt: skip
    oracle2 = {"rows": nan["rows"], "spacing": np.ones((3, 5))}
    cols = ablation.loop_columns(nan, oracle2)
    assert cols["p95_vs_oracle_10_m"] == np.inf and cols["non_finite_runs"] == 1
    assert cols["collisions"] == 0
    swapped = {"rows": rows[::-1], "spacing": np.ones((2, 5))}
    shorter = {"rows": rows, "spacing": np.ones((2, 4))}
    for oracle in (swapped, shorter):
        with pytest.raises(jp.JaxpixError, match="not the same cases"):
            ablation.loop_columns(runs, oracle)


def test_trained_sbar_follows_the_checkpoint():
    from jaxpix.analysis.openloop import is_trained_sbar

    streamed = {"stream": {"sbar_range": [8.0, 32.0]}, "data": {"sbars": [10.0, 20.0, 30.0]}}
    assert is_trained_sbar(15.0, streamed) and not is_trained_sbar(35.0, streamed)
    listed = {"data": {"sbars": [10.0, 20.0, 30.0]}}
    assert is_trained_sbar(20.0, listed) and not is_trained_sbar(15.0, listed)
    assert is_trained_sbar(30.0, None) and not is_trained_sbar(25.0, {})


def test_ablation_fingerprint_follows_the_checkpoint_contents(tmp_path):
    from jaxpix.analysis import ablation

    a = ablation.fingerprint(None)  # the shipped checkpoint
    assert a == ablation.fingerprint(None) and len(a) == 64
    synth = _random_synth(zero_head=True)
    for name, scale in (("x", 1.0), ("y", 2.0)):
        params = jax.tree_util.tree_map(lambda p, s=scale: p * s, synth.params)
        save_checkpoint(tmp_path / name, 1, params, {**synth.config.to_meta(), "kind": "params"})
    fx, fy = ablation.fingerprint(tmp_path / "x"), ablation.fingerprint(tmp_path / "y")
    assert fx != fy and a not in (fx, fy)
    # the learned Fig. 9 cache's record: another model saved into the same directory at the
    # same step is not the same source, so its runs are not reused
    before = ablation._fig9_source(("learned",), tmp_path / "x")
    params = jax.tree_util.tree_map(lambda p: p * 3.0, synth.params)
    meta = {**synth.config.to_meta(), "kind": "params"}
    save_checkpoint(tmp_path / "x", 1, params, meta, replace=True)
    after = ablation._fig9_source(("learned",), tmp_path / "x")
    assert before["checkpoint"]["step"] == after["checkpoint"]["step"] == 1
    assert before != after and ablation._fig9_source(("oracle",), None)["checkpoint"] is None


def test_ablation_cli_refuses_a_missing_checkpoint_in_one_line_and_writes_nothing(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "abl"
    res = subprocess.run(
        [sys.executable, "-m", "jaxpix.analysis.ablation", "-o", str(out), f"X={tmp_path}/no:1"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert res.returncode == 2 and not out.exists()
    assert res.stderr.count("\n") == 1 and "no checkpoint" in res.stderr
