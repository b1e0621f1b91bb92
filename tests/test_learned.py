"""A trained synthesizer as a pytree: export and load, the learned reference in the closed
loop, ``jaxpix synth``, the open-loop quality measures."""

import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpix as jp
from jaxpix import cli
from jaxpix.checkpoints import save_checkpoint
from jaxpix.dataset import DataConfig
from jaxpix.synthesizer import FlowNet
from jaxpix.utils import nearest_root

TINY = jp.SynthConfig(size=16, width_mult=0.25, name="tiny")
CAM = jp.Camera(width=16, height=16)


def _synth(zero_head=True, seed=0):
    x = jnp.zeros((1, 16, 16, 3))
    params = FlowNet(TINY, zero_head=zero_head).init(jax.random.key(seed), x, jnp.zeros((1,)))
    return jp.Synthesizer(TINY, params)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A random-flow tiny network saved as an exported (params-only) checkpoint."""
    out = tmp_path_factory.mktemp("synth")
    synth = _synth(zero_head=False)
    meta = {"config": "tiny", "size": 16, "width_mult": 0.25, "name": "tiny", "kind": "params"}
    save_checkpoint(out, 7, synth.params, meta)
    return out, synth


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny training directory (params and optimizer state), two steps."""
    from jaxpix.train.loop import train

    data = DataConfig(
        streets=("downtown",), colours=("red",), sbars=(10.0,), s_first=8.0, s_last=12.0,
        s_step=2.0, size=16,
    )  # fmt: skip
    out = tmp_path_factory.mktemp("run")
    train(out, config="tiny", steps=2, batch=2, data=data, progress=False)
    return out


def test_load_exported_and_training_checkpoints(exported, trained, tmp_path):
    out, synth = exported
    loaded = jp.load_synthesizer(out)
    assert loaded.config == TINY and jp.checkpoint_info(out)["step"] == 7
    img = jax.random.uniform(jax.random.key(3), (16, 16, 3))
    f = jax.jit(lambda s, x: s(x, 15.0))
    np.testing.assert_array_equal(f(loaded, img), f(synth, img))
    # a training directory (params + optimizer state) loads, and exports to the same network
    net = jp.load_synthesizer(trained)
    jp.export_synthesizer(trained, tmp_path / "export")
    again = jp.load_synthesizer(tmp_path / "export")
    assert jp.checkpoint_info(tmp_path / "export")["kind"] == "params"
    np.testing.assert_array_equal(f(net, img), f(again, img))


def test_load_errors(tmp_path, exported):
    with pytest.raises(jp.JaxpixError, match="no checkpoint"):
        jp.load_synthesizer(tmp_path / "nowhere")
    # parameters that do not fit the config they claim
    bad = tmp_path / "bad"
    meta = {"config": "x", "size": 32, "width_mult": 0.25, "name": "x", "kind": "params"}
    save_checkpoint(bad, 1, exported[1].params, meta)
    with pytest.raises(jp.JaxpixError, match="do not fit"):
        jp.load_synthesizer(bad)
    # a checkpoint that is not a synthesizer's
    other = tmp_path / "other"
    save_checkpoint(other, 1, {"a": jnp.zeros(3)}, {"gain": 1.0})
    with pytest.raises(jp.JaxpixError, match="not a synthesizer"):
        jp.load_synthesizer(other)
    # image size mismatch between the network and the camera
    with pytest.raises(jp.JaxpixError, match="16x16 images"):
        _synth().check(jp.Camera(width=32, height=32))


def test_shipped_checkpoint_loads_and_synthesizes():
    synth = jp.load_synthesizer()
    info = jp.checkpoint_info()
    assert info["kind"] == "params" and synth.config.size == info["size"]
    size_mb = sum(f.stat().st_size for f in jp.DEFAULT_CHECKPOINT.rglob("*") if f.is_file()) / 1e6
    assert size_mb <= 20.0
    cam = jp.Camera(width=synth.config.size, height=synth.config.size)
    y = jax.jit(jp.render)(cam, jp.get_street("harbour"), jp.get_leader(), 15.0)
    hat = jax.jit(lambda s, y: s(y, 15.0))(synth, y)
    # at s = sbar the reference is the camera image itself; the network must nearly copy it
    assert hat.shape == y.shape and float(jnp.abs(hat - y).mean()) < 0.01
    # off s̄ it must beat copying the camera image, on a training and a held-out street
    from jaxpix.analysis.openloop import evaluate

    cases = [
        {"split": "held-out", "street": "harbour", "colour": "blue", "position": 37.0},
        {"split": "train", "street": "downtown", "colour": "red", "position": 0.0},
    ]
    s_grid = np.array([6.0, 14.0, 30.0, 40.0])
    rows, _ = evaluate(synth, cases=cases, sbars=(10.0, 20.0), s_grid=s_grid, progress=False)
    assert len(rows) == 4
    for r in rows:
        assert r["l1"] < 0.9 * r["copy_l1"] and r["psnr_db"] > r["copy_psnr_db"] + 1.5, r


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="counts XLA CPU convolution ops")
def test_learned_reference_runs_the_encoder_once():
    # ybar = I_Syn(sbar, y) and y0 = I_Syn(s0, y) read the same frame and differ only after
    # the bottleneck, where the spacing joins: the compiled reference, and the observation
    # the loop runs, hold one encoder and two decoders
    synth = _synth(zero_head=False)
    ref = jp.LearnedReference(synth, s0=40.0)
    scene = jp.Scene(CAM, jp.get_street("downtown"), jp.get_leader("red"))
    y = jax.random.uniform(jax.random.key(1), (16, 16, 3))

    def convolutions(f, *args):
        return jax.jit(f).lower(*args).compile().as_text().count(" convolution(")

    one = convolutions(lambda a: synth(a, 10.0), y)
    apart = convolutions(lambda a, b: (synth(a, 10.0), synth(b, 40.0)), y, y)
    both = convolutions(lambda a: ref(scene, a, 10.0, 0.0), y)
    seen = convolutions(lambda s: ref.observe(scene, s, 10.0, 0.0), 12.0)
    assert one > 0 and apart == 2 * one
    assert one < both < apart and seen == both  # the encoder's convolutions once, not twice


def test_learned_generalized_force_derivatives_match_finite_differences():
    """With the learned background y0 = I_Syn(s0, y), y - y0 is at rounding level over much of
    the image. The force's derivatives (what the closed-loop gradient and gain tuning use) must
    still be the slope of the force: the exact |.|'s derivative there was rounding noise
    (+4224 N/m against a slope of -1078 at position 37 m); ``control.pixel_abs``."""
    synth = jp.load_synthesizer()
    size = synth.config.size
    cam = jp.Camera(width=size, height=size)
    scene = jp.Scene(cam, jp.get_street("downtown"), jp.get_leader("red"))
    ref = jp.LearnedReference(synth, background="synth")
    ctrl = jp.PixelController(jp.PAPER_GAIN, "generalized")

    def u(s, q):
        y, ybar, y0 = ref.observe(scene, s, 10.0, q)
        return ctrl.force(4000.0, ybar, y, y0)

    # one compiled program for the derivatives and the shifted values: the points, then the
    # spacing +-1 cm, then the position +-1 mm (the moving textures give the force real
    # structure at a centimetre)
    s, q, h, k = np.array([12.0, 18.0, 12.0, 25.0]), np.array([37.0, 80.0, 123.0, 60.0]), 1e-2, 1e-3
    ss = np.concatenate([s, s + h, s - h, s, s]).astype(np.float32)
    qs = np.concatenate([q, q, q, q + k, q - k]).astype(np.float32)
    vals, (ds, dq) = jax.jit(jax.vmap(jax.value_and_grad(u, argnums=(0, 1))))(ss, qs)
    v = np.asarray(vals, np.float64).reshape(5, len(s))
    ds, dq = ds[: len(s)], dq[: len(s)]
    fd_s = (v[1] - v[2]) / (2 * h)
    fd_q = (v[3] - v[4]) / (2 * k)
    np.testing.assert_allclose(ds, fd_s, rtol=0.02)
    np.testing.assert_allclose(dq, fd_q, rtol=0.05, atol=10.0)


@pytest.mark.slow
def test_learned_loop_gain_gradient_matches_finite_differences():
    """The closed-loop gradient of the learned loop (generalized error, moving background, the
    shipped synthesizer), the one gain tuning follows. With the exact |.|'s derivative it was
    9.8 % off central differences here, and changed when a frame was recomputed. Forward
    mode (the synthesizer built for it, ``Autodiff.FORWARD``) gives the same derivative."""
    synth = jp.load_synthesizer()
    cam = jp.Camera(width=synth.config.size, height=synth.config.size)
    scene = jp.Scene(cam, jp.get_street("downtown"), jp.get_leader("red"))
    ref = jp.LearnedReference(synth, background="synth")
    dyn = jp.CarFollowing(sbar=10.0, feedforward=True)
    cfg = jp.SimConfig(duration=2.0, fps=10.0)
    v = float(dyn.vbar)
    x0s = jp.InitialState(np.linspace(6.0, 16.0, 8), v, v + np.linspace(2.0, -2.0, 8),
                          np.linspace(0.0, 200.0, 8)).broadcast()  # fmt: skip

    def cost(gain, ref=ref):
        ctrl = jp.PixelController(gain, "generalized")
        run = lambda x: jp.simulate(scene, dyn, ctrl, x, reference=ref, config=cfg)  # noqa: E731
        return jnp.mean(jax.vmap(run)(x0s).x[..., 1] ** 2)

    k = jnp.float32(jp.PAPER_GAIN)
    g = float(jax.jit(jax.grad(cost))(k))
    c = jax.jit(cost)
    fd = (float(c(k + 2.0)) - float(c(k - 2.0))) / 4.0
    assert g == pytest.approx(fd, rel=2e-3)
    fref = ref.with_autodiff(jp.Autodiff.FORWARD)
    t = jax.jit(lambda k: jax.jvp(lambda kk: cost(kk, fref), (k,), (jnp.ones_like(k),))[1])(k)
    assert float(t) == pytest.approx(g, rel=1e-4)


def test_identity_synthesizer_gives_zero_plain_control():
    """With a zero flow, ŷ̄ = y: the plain error vanishes, so the learned loop must equal the
    uncontrolled car-following dynamics (LinearFeedback with zero gain)."""
    scene = jp.Scene(CAM, jp.get_street("downtown"), jp.get_leader("red"))
    dyn = jp.CarFollowing(sbar=10.0, feedforward=True)
    x0 = jp.InitialState(14.0, 2.0, 0.0)
    cfg = jp.SimConfig(duration=1.0, fps=10.0)
    ref = jp.LearnedReference(_synth(), background="render")
    traj = jp.simulate(scene, dyn, jp.PixelController(jp.PAPER_GAIN), x0, reference=ref, config=cfg)
    free = jp.simulate(scene, dyn, jp.LinearFeedback((0.0, 0.0, 0.0)), x0, config=cfg)
    np.testing.assert_allclose(traj.u, 0.0, atol=1e-6)
    np.testing.assert_allclose(traj.x, free.x, atol=1e-5)


def test_learned_loop_vmaps_and_differentiates():
    scene = jp.Scene(CAM, jp.get_street("dusk"), jp.get_leader("blue"))
    dyn = jp.CarFollowing(sbar=10.0)
    cfg = jp.SimConfig(duration=0.5, fps=10.0)
    ref = jp.LearnedReference(_synth(zero_head=False), s0=40.0, background="synth")
    ctrl = jp.PixelController(jp.PAPER_GAIN, "generalized")

    def final_spacing(gain, x0):
        c = jp.PixelController(gain, "generalized")
        return jp.simulate(scene, dyn, c, x0, reference=ref, config=cfg).spacing[-1]

    x0s = [jp.InitialState(s) for s in (8.0, 12.0)]
    one = jax.jit(final_spacing)
    batch = jax.jit(jax.vmap(final_spacing, in_axes=(None, 0)))(ctrl.gain, jp.stack(x0s))
    np.testing.assert_allclose(batch, [one(ctrl.gain, x) for x in x0s], rtol=1e-5)
    # the gain's derivative against central differences (forward mode through this loop:
    # tests/test_tuning.py, in the slow set). A small gain keeps the force inside its limits
    # (a clipped force has zero gradient).
    k, x0 = jnp.float32(5.0), x0s[1]
    g = float(jax.jit(jax.grad(final_spacing))(k, x0))
    fd = {h: (float(one(k + h, x0)) - float(one(k - h, x0))) / (2 * h) for h in (0.25, 0.5)}
    assert abs(g) > 1e-4 and fd[0.25] == pytest.approx(fd[0.5], rel=0.02), fd
    assert g == pytest.approx(fd[0.25], rel=0.03), (g, fd)
    # the learned reference's checks run at the API boundary
    with pytest.raises(jp.JaxpixError, match="background source"):
        jp.simulate(
            scene, dyn, ctrl, x0s[0], reference=jp.LearnedReference(_synth(), background="x")
        )
    with pytest.raises(jp.JaxpixError, match="16x16 images"):
        big = jp.Scene(jp.Camera(width=32, height=32), scene.street, scene.leader)
        jp.simulate(big, dyn, ctrl, x0s[0], reference=ref)


def test_nearest_root_against_analytic():
    s = np.linspace(0.0, 10.0, 41)
    r = (s - 3.1) * (s - 7.3)
    assert nearest_root(s, r, 8.0) == pytest.approx(7.3, abs=0.02)
    assert nearest_root(s, r, 2.0) == pytest.approx(3.1, abs=0.02)
    assert nearest_root(s, r + 100.0, 5.0) is None
    assert nearest_root(s, s - 2.5, 0.0) == 2.5  # exact zero on the grid


def test_openloop_identity_equals_copy_baseline():
    from jaxpix.analysis.openloop import evaluate

    case = {"split": "t", "street": "downtown", "colour": "red", "position": 0.0}
    rows, _ = evaluate(
        _synth(), cases=[case], sbars=(10.0,), s_grid=np.arange(6.0, 16.0, 2.0), progress=False
    )
    (row,) = rows
    # equal to the sampler's rounding (which moves with XLA's fused multiply-adds: 1e-5 of
    # the value at the tests' optimization level); any real warp differs by far more
    assert row["l1"] == pytest.approx(row["copy_l1"], rel=1e-4) and row["l1"] > 0
    assert row["psnr_db"] == pytest.approx(row["copy_psnr_db"], rel=1e-5)


def test_cli_synth_and_export(tmp_path, exported, trained, capsys):
    out, _ = exported
    view, sheet = tmp_path / "v.png", tmp_path / "s.png"
    argv = ["synth", "--checkpoint", str(out), "--spacing", "20", "--sbar", "10"]
    assert cli.main([*argv, "-o", str(view), "--sheet", str(sheet), "--scale", "1"]) == 0
    from PIL import Image

    assert Image.open(view).size == (16, 16) and Image.open(sheet).size[0] > 64
    assert "PSNR" in capsys.readouterr().out
    # a reference spacing the network was not trained for: drawn, with a one-line warning
    assert cli.main([*argv[:5], "--sbar", "100", "-o", str(view)]) == 0
    err = capsys.readouterr().err.strip()
    assert "100 m is 70 m above the trained range [10, 30] m" in err and "\n" not in err
    assert cli.main([*argv[:3], "--sbar", "-1", "-o", str(view)]) == 2
    assert "argument --sbar: must be a number in (0, 1000]" in capsys.readouterr().err
    assert cli.main(["synth", "--checkpoint", str(tmp_path / "none")]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    # export: the parameters alone, the same network, smaller than the training directory
    assert cli.main(["export", str(trained), "-o", str(tmp_path / "e")]) == 0
    assert "wrote" in capsys.readouterr().out
    a, b = jp.load_synthesizer(trained), jp.load_synthesizer(tmp_path / "e")
    for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    size = lambda d: sum(f.stat().st_size for f in d.rglob("*") if f.is_file())  # noqa: E731
    assert size(tmp_path / "e") < 0.8 * size(trained)  # no optimizer state
    assert jp.checkpoint_info(tmp_path / "e")["kind"] == "params"
    # again into the same directory (a rerun): replaced, not refused
    assert cli.main(["export", str(trained), "-o", str(tmp_path / "e")]) == 0
    assert [p.name for p in (tmp_path / "e").iterdir()] == [
        str(jp.checkpoint_info(trained)["step"])
    ]
    # never over a training run: its optimizer state would be lost
    assert cli.main(["export", str(tmp_path / "e"), "-o", str(trained)]) == 2
    assert "another kind of checkpoint" in capsys.readouterr().err
    assert cli.main(["export", str(tmp_path / "nowhere"), "-o", str(tmp_path / "f")]) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_average_is_the_weighted_mean_of_the_parameters(tmp_path, exported, capsys):
    out, a = exported
    b = _synth(zero_head=False, seed=1)
    meta = {"size": 16, "width_mult": 0.25, "name": "another label", "kind": "params"}
    save_checkpoint(tmp_path / "b", 3, b.params, meta)
    avg = jp.average_synthesizers([out, tmp_path / "b"], weights=[1.0, 3.0])
    leaves = zip(*(jax.tree.leaves(s.params) for s in (a, b, avg)), strict=True)
    for x, y, m in leaves:  # against numpy's weighted mean, leaf by leaf
        ref = np.average(np.stack([x, y]).astype(np.float64), axis=0, weights=[1, 3])
        np.testing.assert_allclose(np.asarray(m), ref, rtol=1e-6, atol=1e-7)
    pairs = zip(jax.tree.leaves(a.params), jax.tree.leaves(avg.params), strict=True)
    assert any(not np.allclose(m, x) for x, m in pairs)  # not a copy of the first
    # averaging a network with a copy of itself gives it back; the default weights are
    # uniform; one directory twice is refused (a weight says that)
    shutil.copytree(out, tmp_path / "copy")
    same = jp.average_synthesizers([out, tmp_path / "copy"])
    with pytest.raises(jp.JaxpixError, match="are the same checkpoint"):
        jp.average_synthesizers([out, tmp_path / "b", tmp_path / ".." / tmp_path.name / "b"])
    for x, m in zip(jax.tree.leaves(a.params), jax.tree.leaves(same.params), strict=True):
        np.testing.assert_allclose(np.asarray(m), np.asarray(x), rtol=1e-6, atol=1e-7)
    # the command writes a loadable params checkpoint that records its sources and weights
    dst = tmp_path / "soup"
    argv = ["average", str(out), str(tmp_path / "b"), "-o", str(dst)]
    assert cli.main([*argv, "--weights", "1", "3"]) == 0
    info = jp.checkpoint_info(dst)
    assert info["kind"] == "params" and [s["weight"] for s in info["average"]] == [0.25, 0.75]
    assert [s["step"] for s in info["average"]] == [7, 3]
    img = jax.random.uniform(jax.random.key(3), (16, 16, 3))
    f = jax.jit(lambda s, x: s(x, 15.0))
    np.testing.assert_allclose(f(jp.load_synthesizer(dst), img), f(avg, img), atol=1e-6)
    capsys.readouterr()
    for bad in (["a", "b"], [1.0, -2.0], [1.0, float("nan")]):
        with pytest.raises(jp.JaxpixError, match="weights must be 2 finite numbers"):
            jp.average_synthesizers([out, tmp_path / "b"], weights=bad)
    big = jp.average_synthesizers(
        [out, tmp_path / "b"], weights=[0.5e308, 1.5e308]
    )  # sum overflows
    for x, y in zip(jax.tree.leaves(big.params), jax.tree.leaves(avg.params), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-7)
    # a training stream the sources share is kept (the analyses read the trained s̄ from it)
    stream = {"sbar_range": [8.0, 32.0]}
    for name, net in (("s1", a), ("s2", b)):
        save_checkpoint(tmp_path / name, 1, net.params, {**meta, "stream": stream})
    jp.export_average([tmp_path / "s1", tmp_path / "s2"], tmp_path / "s12")
    assert jp.checkpoint_info(tmp_path / "s12")["stream"] == stream
    # bad input: one line, status 2, nothing written
    other = tmp_path / "wide"
    wide = jp.Synthesizer.init(jp.SynthConfig(size=16, width_mult=0.5), jax.random.key(0))
    save_checkpoint(other, 1, wide.params, {"size": 16, "width_mult": 0.5, "kind": "params"})
    for bad, msg in [
        (["average", str(out), "-o", str(tmp_path / "x")], "at least two checkpoints"),
        ([*argv[:3], "-o", str(tmp_path / "x"), "--weights", "1"], "weights must be 2"),
        ([*argv[:3], "-o", str(tmp_path / "x"), "--weights=-2"], "argument --weights: must be"),
        (["average", str(out), str(other), "-o", str(tmp_path / "x")], "one architecture"),
        (["average", str(out), str(tmp_path / "b"), "-o", str(out)], "is one of the checkpoints"),
        (
            ["average", str(out), str(tmp_path / "b"), "-o", str(tmp_path / "b" / ".." / "b")],
            "is one of the checkpoints",
        ),
    ]:
        assert cli.main(bad) == 2, bad
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "x").exists()
    assert jp.checkpoint_info(tmp_path / "b")["step"] == 3  # the sources are untouched
    kept = jp.load_synthesizer(tmp_path / "b").params
    for x, y in zip(jax.tree.leaves(b.params), jax.tree.leaves(kept), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow
def test_analyze_report_has_every_number_and_no_nan(tmp_path, exported):
    import json
    import warnings

    from jaxpix.analysis.analyze import AnalyzeSettings, analyze

    out, _ = exported
    settings = AnalyzeSettings(
        sbar=35.0, street="dusk", leader="white", streets=("downtown", "dusk"), s_step=1.0,
        grid=(2, 2), duration=1.0, fps=5.0, checkpoint=str(out),
    )  # fmt: skip
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = analyze(tmp_path / "a", settings, progress=False)
    assert any("5 m above the trained range" in str(w.message) for w in caught)
    text = (tmp_path / "a" / "report.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    saved = json.loads(text)
    names = [a["name"][:2] for a in saved["assumptions"]]
    assert names == ["A1", "A2", "A3", "A3", "A4", "A5", "A6"]
    lemma = saved["lemma1"]
    assert lemma["numerical"]["riccati_residual"] < 1e-6 and lemma["numerical"]["psd"]
    assert saved["theorem2"]["eps2_N"] >= 0 and saved["empirical"]["runs"] == 4
    # Theorem 2 is evaluated where ε2 was measured, the swept x2 range, not the whole grid
    lo, hi = saved["theorem2"]["x2_domain_m"]
    assert -6.0 <= lo < 0 < hi <= 4.0 and saved["theorem2"]["domain_radius"] <= 4.0
    # with the actuator's limit, on the same domain: no larger an ε2
    lim = saved["theorem2"]["actuator_limited"]
    assert 0 <= lim["eps2_N"] <= saved["theorem2"]["eps2_N"] * (1 + 1e-6)
    assert "With the actuator's limit" in (tmp_path / "a" / "report.md").read_text()
    # ε2 pointwise: the same maximum, and at the equilibrium no larger a floor on |x3|
    for part in (saved["theorem2"], lim):
        pw = part["pointwise"]
        assert pw["eps2_pointwise"] and pw["eps2_N"] == pytest.approx(part["eps2_N"], rel=1e-6)
        assert pw["x3_floor_mps"] <= part["x3_floor_mps"] * (1 + 1e-6)
        f, fp = part["bound_scale"], pw["bound_scale"]
        assert f is None or fp >= f  # the pointwise envelope is never above the maximum
    assert "With ε2 pointwise" in (tmp_path / "a" / "report.md").read_text()
    assert report["comparison"] and (tmp_path / "a" / "report.md").stat().st_size > 500
    # the control-space section: both error images, the metric's numbers for this case
    assert [c["kind"] for c in saved["control"]] == ["plain", "generalized"]
    assert all(c["max_du_N"] >= c["rms_du_N"] >= 0 for c in saved["control"])
    assert "Control quality" in (tmp_path / "a" / "report.md").read_text()
    for fig in ("assumptions.png", "uub.png", "control_curve.png"):
        assert (tmp_path / "a" / fig).stat().st_size > 1000


@pytest.mark.slow
def test_analyze_every_run_collides(tmp_path, exported):
    from jaxpix.analysis.analyze import AnalyzeSettings, analyze

    settings = AnalyzeSettings(
        sbar=10.0, streets=("harbour",), s_step=1.0, grid=(2, 1), x2_range=(8.0, 8.5),
        x3_range=(-12.0, -12.0), duration=2.0, fps=5.0, checkpoint=str(exported[0]),
    )  # fmt: skip
    report = analyze(tmp_path / "c", settings, progress=False)
    assert report["empirical"]["collisions"] == 2
    lo, hi = report["theorem2"]["x2_domain_m"]  # widened to hold the equilibrium
    assert lo < 0 and 8.0 <= hi <= 8.5
    assert report["empirical"]["ultimate_bound"] is None
    assert "every run collided" in report["empirical"]["message"]
    assert "NaN" not in (tmp_path / "c" / "report.json").read_text()


@pytest.mark.slow
def test_demo_quick_writes_everything(tmp_path, exported, capsys):
    import json

    argv = ["demo", "--quick", "--checkpoint", str(exported[0]), "-o", str(tmp_path / "d")]
    assert cli.main(argv) == 0
    assert "report.md" in capsys.readouterr().out
    summary = json.loads((tmp_path / "d" / "demo.json").read_text())
    for name in ("report.md", "demo.json", "fig9.png", "sweep.png", "loop.gif",
                 "analysis/report.md"):  # fmt: skip
        assert (tmp_path / "d" / name).stat().st_size > 100, name
    from PIL import Image

    assert Image.open(tmp_path / "d" / "loop.gif").n_frames > 5
    assert len(summary["fig9"]) == 4  # 2 references x 1 controller x 1 case x 2 sbar
