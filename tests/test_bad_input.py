"""Every numeric and enumerated flag of every subcommand, at its boundaries, through the CLI in
this process: exit status 2, one line on stderr naming the flag, no traceback, nothing written.

The flags come from the parser itself, so a flag added later is covered (and one added without
a checked type fails ``test_every_flag_has_a_checked_type``). The bad values are generated from
each flag's declared range: the fixed boundary set (0, negative, NaN, inf, empty, huge, wrong
type) and, with hypothesis, values drawn outside the range.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import tempfile
from pathlib import Path

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxpix import cli
from jaxpix.camera import MAX_SIDE

FIXED = ("0", "-1", "nan", "inf", "-inf", "", " ", "1e400", "1e30", "-1e30", "abc", "1.5", "0x10",
         "1" * 400)  # fmt: skip
CHECKED = (cli._Number, cli._List, cli._Names)


def _flags() -> list[tuple[str, argparse.Action]]:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    out = []
    for name, p in sub.choices.items():
        for a in p._actions:
            if a.option_strings and a.dest not in ("help", "output") and a.nargs != 0:
                out.append((name, a))
    return out


FLAGS = _flags()
CHECKABLE = [(c, a) for c, a in FLAGS if isinstance(a.type, CHECKED) or a.choices
             or a.type in (cli._grid, cli._address)]  # fmt: skip


def _bad(action: argparse.Action, text: str) -> bool:
    """Whether ``text`` is outside what the flag accepts (by the flag's own declaration)."""
    t = action.type
    if action.choices:
        v = t(text) if callable(t) else text
        return v not in action.choices
    try:
        t(text)
    except argparse.ArgumentTypeError:
        return True
    return False


def _run(command: str, action: argparse.Action, text: str) -> None:
    """The case: ``jaxpix COMMAND FLAG TEXT -o DIR`` in an empty directory."""
    flag = action.option_strings[-1]
    if isinstance(action.nargs, int):  # each value on its own: the type sees every one
        args = [flag, *[text] * action.nargs]
    else:  # FLAG=VALUE, so that a value starting with "-" is not read as an option
        args = [f"{flag}={text}"]
    with tempfile.TemporaryDirectory() as tmp:
        cwd = os.getcwd()
        os.chdir(tmp)
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                rc = cli.main([command, *args, "-o", str(Path(tmp) / "out")])
        finally:
            os.chdir(cwd)
        left = os.listdir(tmp)
    msg = err.getvalue().strip()
    case = f"jaxpix {command} {action.option_strings[-1]} {text!r}"
    assert rc == 2, case
    assert msg and "\n" not in msg and "Traceback" not in msg, (case, msg)
    assert any(o in msg for o in action.option_strings), (case, msg)
    if not text.lstrip().startswith("-"):  # argparse reads "-inf" alone as an option
        assert "expected" not in msg, (case, msg)  # refused by the flag's own check
    assert left == [], (case, left)


def test_every_flag_has_a_checked_type():
    """No numeric or enumerated flag escapes: each is a range, a list, a set of names or a
    choice. The only free-text flags are paths and the leader-profile spec (its own parser)."""
    free = {"checkpoint", "gain_file", "json", "sheet", "leader_profile"}
    for command, a in FLAGS:
        assert (command, a) in CHECKABLE or a.dest in free, (command, a.option_strings)
    assert len(CHECKABLE) > 80


@pytest.mark.parametrize("command, action", CHECKABLE,
                         ids=[f"{c}{a.option_strings[-1]}" for c, a in CHECKABLE])  # fmt: skip
def test_boundary_values_are_refused_in_one_line(command, action):
    cases = [v for v in (*FIXED, "bogus", "NONE", "1x", "0x5", "5x0", "1e9x2") if _bad(action, v)]
    assert len(cases) >= 5, (command, action.option_strings)
    for text in cases:
        _run(command, action, text)


def _outside(action: argparse.Action):
    t = action.type
    if isinstance(t, cli._Number):
        floats = st.floats(allow_nan=True, allow_infinity=True).map(repr)
        ints = st.integers(min_value=-(10**12), max_value=10**12).map(str)
        return st.one_of(floats, ints).filter(lambda s: _bad(action, s))
    return st.text(max_size=12).filter(lambda s: "\x00" not in s and _bad(action, s))


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_generated_bad_values_are_refused_in_one_line(data):
    command, action = data.draw(st.sampled_from(CHECKABLE), label="flag")
    text = data.draw(_outside(action), label="value")
    _run(command, action, text)


def test_the_ranges_admit_the_defaults():
    """Every default passes its own flag's check (a range that refused its default would make
    the flag unusable, and the test above would still pass)."""
    for command, a in CHECKABLE:
        if a.default is None or isinstance(a.default, list | tuple) and a.nargs == 2:
            continue
        text = (",".join(map(str, a.default)) if isinstance(a.default, list)
                else "x".join(map(str, a.default)) if isinstance(a.default, tuple)
                else str(a.default))  # fmt: skip
        assert not _bad(a, text), (command, a.option_strings, text)


def test_an_image_too_large_to_render_is_refused_by_the_api_too():
    import jaxpix as jp

    for side in (MAX_SIDE + 1, 100_000):
        with pytest.raises(jp.JaxpixError, match=f"at most {MAX_SIDE} pixels") as info:
            jp.Camera(width=side, height=64)
        assert "\n" not in str(info.value)
    assert jp.Camera(width=MAX_SIDE, height=8).width == MAX_SIDE


# ---------------------------------------------------------------------------------------------
# Options that are each in range but wrong together, or outputs of the wrong kind: refused in
# one line before any work (the data set, a render, a loop), with nothing left behind.

_SPACINGS = ",".join(str(5 + i) for i in range(64))
MISUSED = [
    (["export", "ck", "-o", "afile"], "is a file, not a directory"),
    (["export", "ck", "-o", "ck"], "is the checkpoint exported"),
    (["average", "ck", "ck", "-o", "soup"], "are the same checkpoint"),
    (["average", "ck", "ck2", "-o", "afile"], "is a file, not a directory"),
    (["train", "--config", "tiny", "-o", "afile"], "is a file, not a directory"),
    (["train", "--config", "tiny", "-o", "ck"], "holds a run with settings"),
    (["train", "--config", "tiny", "--batch", "4096", "-o", "run"], "larger than the data set"),
    (["tune", "-o", "afile"], "is a file, not a directory"),
    (["tune", "--size", "32", "-o", "run"], "is for the oracle reference"),
    (["tune", "--param", "pixelmap", "--autodiff", "forward", "-o", "run"], "one tangent per"),
    (["tune", "--reference", "oracle", "--checkpoint", "ck", "-o", "run"], "--reference learned"),
    (["simulate", "--checkpoint", "ck", "-o", "run"], "--reference learned"),
    (["sweep", "--checkpoint", "ck", "-o", "run"], "--reference learned"),
    (["simulate", "--duration", "3600", "--fps", "1000", "-o", "run"], "3600000 frames"),
    (["simulate", "--fps", "0.001", "-o", "run"], "less than one frame"),
    (["simulate", "--duration", "1", "--fps", "0.6", "-o", "run"], "less than one frame"),
    (["tune", "--duration", "3600", "--fps", "1000", "-o", "run"], "3600000 frames"),
    (["analyze", "--duration", "3600", "--fps", "1000", "-o", "run"], "3600000 frames"),
    (["simulate", "--gain-file", "nowhere", "-o", "run"], "jaxpix tune -o DIR"),
    (["simulate", "--gain-file", "ck/4000", "-o", "run"], "give that directory"),
    (["simulate", "--gain-file", "tuned", "-o", "run"], "tuned/gain', where `jaxpix tune`"),
    (["synth", "--checkpoint", "ck_newer", "-o", "x.png"], "ck_newer' is empty; restore"),
    (["render", "-o", "v.png", "--json", "v.png"], "are the same file"),
    (["render", "--leader", "none", "--spacing", "10", "-o", "v.png"], "--leader none"),
    (["synth", "-o", "s.png", "--sheet", "./s.png"], "are the same file"),
    (["gallery", "--spacings", _SPACINGS, "--width", "200", "-o", "g"], "over 8192 a side"),
]


@pytest.fixture(scope="module")
def misuse_dir(tmp_path_factory):
    import shutil

    from jaxpix.pretrained import DEFAULT_CHECKPOINT

    d = tmp_path_factory.mktemp("misuse")
    (d / "afile").write_text("not a directory\n")
    for name in ("ck", "ck2", "ck_newer"):
        shutil.copytree(DEFAULT_CHECKPOINT, d / name)
    (d / "ck_newer" / "5000").mkdir()  # a newer step that a save never filled
    import jaxpix as jp
    from jaxpix.gains import save_gain

    # a tuning run's directory: its gain is in tuned/gain
    save_gain(d / "tuned" / "gain", jp.ScalarGain(1.0), jp.Camera(width=64, height=64), 0, {})
    return d


@pytest.mark.parametrize("argv, says", MISUSED, ids=[" ".join(a)[:40] for a, _ in MISUSED])
def test_misused_options_are_refused_before_any_work(argv, says, misuse_dir, monkeypatch):
    import importlib
    import pkgutil

    import jaxpix
    from jaxpix import closedloop, renderer
    from jaxpix.train import loop

    # every module imported first: one imported under the patches below would bind no_work
    # for good (``from jaxpix.renderer import render_background``) and break later tests
    for mod in pkgutil.walk_packages(jaxpix.__path__, "jaxpix."):
        importlib.import_module(mod.name)

    def no_work(*args, **kwargs):  # reaching the work means the check came too late
        raise AssertionError(f"jaxpix {' '.join(argv)} started work before refusing")

    monkeypatch.setattr(loop, "make_dataset", no_work)
    monkeypatch.setattr(closedloop, "_run", no_work)
    monkeypatch.setattr(renderer, "render_background", no_work)
    if argv[0] in ("export", "average"):  # refused before a checkpoint is read
        from jaxpix import pretrained

        monkeypatch.setattr(pretrained, "_load", no_work)
    before = sorted(p.name for p in misuse_dir.iterdir())
    monkeypatch.chdir(misuse_dir)
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = cli.main(argv)
    msg = err.getvalue().strip()
    assert rc == 2, (argv, msg)
    assert msg and "\n" not in msg and "Traceback" not in msg, (argv, msg)
    assert says in msg, (argv, msg)
    assert sorted(p.name for p in misuse_dir.iterdir()) == before, argv
    assert (misuse_dir / "afile").read_text() == "not a directory\n"


def test_a_workflow_module_refuses_in_one_line(tmp_path):
    """``python -m jaxpix.analysis.fig9`` (and the other workflow modules) say a JaxpixError
    in one line with status 2, as the ``jaxpix`` command does, and write nothing."""
    import subprocess
    import sys

    out = tmp_path / "fig9"
    argv = [sys.executable, "-m", "jaxpix.analysis.fig9", "-o", str(out), "--references", "warps"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    msg = proc.stderr.strip()
    assert proc.returncode == 2, msg
    assert msg == ("python -m jaxpix.analysis.fig9: error: unknown reference 'warps'; use "
                   "oracle, learned or warp")  # fmt: skip
    assert not out.exists()


def test_sigterm_ends_the_command_while_its_computation_runs(tmp_path):
    """``jaxpix`` killed with SIGTERM mid-computation exits at once, its staged output removed
    (the interpreter's shutdown would otherwise wait minutes for the dispatched XLA work)."""
    import signal
    import subprocess
    import sys
    import time

    argv = [sys.executable, "-c", "from jaxpix.cli import entry; entry()", "simulate",
            "--duration", "2000", "--fps", "100", "-o", str(tmp_path / "run")]  # fmt: skip
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not list(tmp_path.glob(".run.partial-*")):  # the stage: the command has begun
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.2)
        time.sleep(4.0)  # into the loop's compilation or run, 200,000 frames: many minutes
        assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 128 + signal.SIGTERM
    assert list(tmp_path.iterdir()) == []


def _api_cases():
    """(what, call, expected words) for the library's boundary, each a mistake a new user
    makes (from a reviewer's probe of the API): each must be a one-line JaxpixError."""
    import jax.numpy as jnp
    import numpy as np

    import jaxpix as jp
    from jaxpix.analysis import fig9
    from jaxpix.renderer import draw_leader, render_background
    from jaxpix.tuning import CostConfig

    cam = jp.Camera(width=16, height=16)
    st, ld = jp.get_street("downtown"), jp.get_leader("red")
    scene, dyn = jp.Scene(cam, st, ld), jp.plant("road")
    ctrl, one = jp.PixelController(jp.PAPER_GAIN, "generalized"), jp.InitialState(12.0, 13.3, 13.3)
    sim = jp.SimConfig(duration=1.0, fps=10.0)
    synth = jp.load_synthesizer()
    y = jnp.full((64, 64, 3), 0.5)
    bg = render_background(cam, st, 0.0)
    key = jax.random.key(0)
    nan = float("nan")
    return [
        ("NaN linear gains", lambda: jp.LinearFeedback((nan, 0.0, 0.0)).check(cam),
         "linear feedback gain must be finite"),
        ("NaN s̄ to the synthesizer", lambda: synth(y, nan), "sbar must lie in (0"),
        ("negative s̄", lambda: synth(y, -5.0), "sbar must lie in (0"),
        ("a 0-255 image", lambda: synth(y * 255, 10.0), "give RGB values in [0, 1]"),
        ("four channels", lambda: synth(jnp.zeros((64, 64, 4)), 10.0), "images of shape"),
        ("NaN position", lambda: render_background(cam, st, nan), "position must be finite"),
        ("NaN spacing", lambda: draw_leader(cam, ld, nan, bg), "spacing must lie in (0"),
        ("NaN s̄ episodes", lambda: jp.make_episodes(["downtown"], ["red"], [nan], 2, key,
                                                     dyn=dyn), "sbars must lie in (0"),
        ("NaN x2 range", lambda: jp.make_episodes(["downtown"], ["red"], [10.0], 2, key,
                                                  x2_range=(nan, 1.0), dyn=dyn),
         "x2_range must be finite"),
        ("NaN cost weight", lambda: CostConfig(lam=nan), "cost lam must lie in [0"),
        ("negative cost weight", lambda: CostConfig(rho=-1.0), "cost rho must lie in [0"),
        ("negative s0", lambda: jp.LearnedReference(synth, s0=-5.0).check(jp.Camera()),
         "s0 must lie in (0"),
        ("no leader", lambda: jp.simulate(jp.Scene(cam, st, None), dyn, ctrl, one, config=sim),
         "needs a leading car"),
        ("a tuple scene", lambda: jp.simulate((cam, st, ld), dyn, ctrl, one, config=sim),
         "scene must be a jaxpix.Scene"),
        ("a plant by name", lambda: jp.simulate(scene, "road", ctrl, one, config=sim),
         "dynamics must be a jaxpix.CarFollowing"),
        ("a batch to simulate", lambda: jp.simulate(scene, dyn, ctrl,
                                                    jp.InitialState(np.array([12.0, 14.0]),
                                                                    13.3, 13.3), config=sim),
         "simulate runs one initial state"),
        ("mismatched lengths", lambda: jp.InitialState(np.ones(3) * 12, np.ones(2), 0.0).check(),
         "do not broadcast together"),
        ("an empty sweep", lambda: jp.sweep(scene, dyn, ctrl, jp.InitialState(np.zeros(0), 0, 0),
                                            config=sim, progress=False), "empty batch"),
        ("a text duration", lambda: jp.SimConfig("1", 10.0), "must be one number"),
        ("an array fps", lambda: jp.SimConfig(1.0, np.array([10.0, 20.0])), "must be one number"),
        ("a billion frames", lambda: jp.SimConfig(1e8, 10.0), "over the 10,000,000"),
        ("infinite s_min", lambda: jp.SimConfig(s_min=float("inf")), "s_min must be > 0"),
        ("one path to average", lambda: jp.average_synthesizers("some/dir"), "give a list"),
        ("a fractional step count", lambda: jp.TuneOptions(steps=2.5), "steps must be a whole"),
        ("a chunk of True", lambda: jp.sweep(scene, dyn, ctrl, jp.InitialState(np.full(2, 12.0),
                                                                                13.3, 13.3),
                                             config=sim, chunk=True), "chunk must be an integer"),
        ("a negative tolerance", lambda: jp.solve_sof(60.0, 1500.0, 60.0, 1500.0, 0.9, tol=-1.0),
         "tol must be a positive number"),
        ("a colour name for a leader", lambda: jp.render(cam, st, "red", 10.0),
         "leader must be a jaxpix.Leader"),
        ("a camera by name", lambda: jp.render("cam", st, ld, 10.0), "camera must be a"),
        ("text for a number", lambda: jp.InitialState("14", 0.0, 0.0).check(),
         "must be a real number, got '14'"),
        ("a plant by name to initial_grid", lambda: jp.initial_grid("road", (-1, 1), (0, 1)),
         "dynamics must be a jaxpix.CarFollowing"),
        ("a fractional grid", lambda: jp.initial_grid(dyn, (-1, 1), (0, 1), grid=(3.0, 3)),
         "grid must be two whole numbers"),
        ("text to solve_sof", lambda: jp.solve_sof("60", 1500.0, 60.0, 1500.0, 0.9),
         "alpha1 must be one real number, got '60'"),
        ("a matrix to closed_form", lambda: jp.closed_form(np.ones((2, 2)), 1500.0, 60.0,
                                                           1500.0, 0.9),
         "alpha1 must be one real number, got an array of shape (2, 2)"),
        ("text to theorem2", lambda: jp.theorem2("abc", [1.0], 3.0, m2=1500.0, alpha2=60.0),
         "x2 must be a 1-D array of numbers"),
        ("a 2-D x2 to theorem2", lambda: jp.theorem2(np.ones((3, 3)), np.ones((3, 3)), 3.0,
                                                     m2=1500.0, alpha2=60.0),
         "x2 must be a 1-D array of numbers, got shape (3, 3)"),
        ("text eps2", lambda: jp.theorem2(np.linspace(-2, 2, 9), np.linspace(-2, 2, 9), "1",
                                          m2=1500.0, alpha2=60.0), "eps2 must be one real"),
        ("a zero tolerance", lambda: jp.bound_scale(np.linspace(-2, 2, 9), np.linspace(-2, 2, 9),
                                                    1.0, m2=1500.0, alpha2=60.0, tol=0.0),
         "tol must be in (0, 1), got 0.0"),
        ("text eps2 to scale", lambda: jp.bound_scale(np.linspace(-2, 2, 9),
                                                      np.linspace(-2, 2, 9), "abc",
                                                      m2=1500.0, alpha2=60.0),
         "eps2 must be one real number, got 'abc'"),
        ("an infinite envelope", lambda: jp.theorem2(np.linspace(-2, 2, 9), np.linspace(-2, 2, 9),
                                                     np.r_[np.ones(8), np.inf],
                                                     m2=1500.0, alpha2=60.0),
         "eps2 must be finite and >= 0 N, got inf"),
        ("a warp snap above 1", lambda: jp.WarpReference(snap=1.5).check(cam), "snap must lie"),
        ("a warp reference from a frame alone", lambda: jp.WarpReference()(scene, y, 10.0, 0.0),
         "WarpReference needs the true spacing"),
        ("a warp grid by a wrong name", lambda: jp.WarpReference(grid="linear"), "sampler grid"),
        ("an unknown Fig. 9 reference", lambda: fig9.run("fig9-unwritten", references=("warps",)),
         "unknown reference 'warps'; use oracle, learned or warp"),
        ("a warp snap without the warp", lambda: fig9.run("fig9-unwritten", warp_snap=0.5),
         "warp_snap is read only by the warp reference"),
        ("a reversing leader", lambda: jp.plant("road", vbar=-5.0).check(), "vbar must lie in (0"),
        ("no trajectory", lambda: jp.summarize(None, 10.0), "summarize needs a jaxpix.Trajectory"),
        ("mixed pytrees", lambda: jp.stack([one, ld]), "stack needs items of one kind"),
        ("cameras of two sizes", lambda: jp.stack([cam, jp.Camera(width=32, height=32)]),
         "stack needs items of one structure and shape"),
        ("images of two sizes", lambda: jp.error_image("plain", jnp.zeros((8, 8, 3)), y, y),
         "do not broadcast"),
        ("a gain of another size", lambda: jp.force_error(4000.0, jnp.ones((4, 4, 3)), y),
         "force_error's gain and e have shapes 4x4x3, 64x64x3"),
        # the third reviewer's probe: silent NaN or wrong results first
        ("a zero field of view", lambda: render_background(jp.Camera(16, 16, fov_deg=0.0), st),
         "camera fov_deg must lie in (0, 180)"),
        ("a 0-255 background", lambda: draw_leader(cam, ld, 10.0, bg * 255), "background must"),
        ("a background of another size", lambda: draw_leader(cam, ld, 10.0, y), "background must"),
        ("reversed x2 range", lambda: jp.make_episodes(["downtown"], ["red"], [10.0], 2, key,
                                                       x2_range=(4.0, -6.0), dyn=dyn),
         "x2_range must be (low, high)"),
        ("a start within 1.5 m", lambda: jp.make_episodes(["downtown"], ["red"], [3.0], 2, key,
                                                          dyn=dyn), "within 1.5 m"),
        ("a float32 overflow", lambda: jp.PixelController(1e39).check(cam), "past float32"),
        ("a fractional street seed", lambda: jp.make_street(1.5), "a street seed must be a whole"),
        ("a gain's kind in extra", lambda: jp.save_gain("unused", jp.initial_gain("scalar", cam),
                                                        cam, extra={"kind": "x"}),
         "extra may not set kind"),
        ("feedforward as text", lambda: jp.plant("road", feedforward="no"), "feedforward must be"),
        ("an int for a key", lambda: jp.make_episodes(["downtown"], ["red"], [10.0], 2, 0,
                                                      dyn=dyn), "key must be a PRNG key"),
        ("one s̄ for a list", lambda: jp.make_episodes(["downtown"], ["red"], 10.0, 2, key,
                                                      dyn=dyn), "sbars must be a non-empty list"),
        ("a path for a reference", lambda: jp.simulate(scene, dyn, ctrl, one, config=sim,
                                                       reference=jp.LearnedReference("ck")),
         "LearnedReference takes a Synthesizer"),
        ("a Synthesizer for a checkpoint", lambda: jp.make_reference("learned", synth),
         "not a Synthesizer"),
        ("a number for a path", lambda: jp.load_synthesizer(123), "must be a path"),
        ("a step that is not there", lambda: jp.verify_checkpoint(jp.DEFAULT_CHECKPOINT, 999),
         "no checkpoint step 999"),
        ("a fractional step", lambda: jp.verify_checkpoint(jp.DEFAULT_CHECKPOINT, 1.7),
         "a checkpoint step must be a whole number"),
        ("a number for a gain", lambda: jp.tune(983.0, cam, None, None, sim=sim,
                                                reference=jp.OracleReference()),
         "gain must be a jaxpix gain"),
        ("text inside a gain", lambda: jp.save_gain("unused", jp.ScalarGain("983"), cam),
         "the ScalarGain's k must be numbers, got '983'"),
        ("text inside a gain's controller", lambda: jp.PDGain(983.0, "1").controller(cam),
         "the PDGain's kd must be numbers, got '1'"),
        ("a size for a gain's camera", lambda: jp.SmoothGain.constant().controller(64),
         "camera must be a jaxpix.Camera"),
        ("no episodes to tune", lambda: jp.tune(jp.initial_gain("scalar", cam), cam, None, None,
                                                 reference=None, sim=sim),
         "episodes must be jaxpix.Episodes"),
        ("a batch of plants", lambda: jp.simulate(scene, jp.plant("road", sbar=np.ones(2) * 10),
                                                  ctrl, one, config=sim),
         "the plant's sbar must be one number here"),
        ("a misspelt override", lambda: jp.plant("road", s_bar=5.0),
         "plant has no parameter 's_bar'"),
        ("a mass float32 rounds to 0", lambda: jp.plant("road", m1=1e-46).check(),
         "below float32's range: it rounds to 0"),
        ("one s̄ for a batch", lambda: synth.batch(jnp.stack([y, y]), 10.0),
         "sbar must have one value per image, shape (2,)"),
        ("an int key to init", lambda: jp.Synthesizer.init(jp.SynthConfig(size=8), 0),
         "key must be a PRNG key"),
        ("a float size", lambda: jp.SynthConfig(size=64.0), "size must be a whole number"),
        ("spacings to render", lambda: jp.render(cam, st, ld, jnp.array([10.0, 12.0])),
         "spacing must be one number"),
        ("an InitialState to observe", lambda: jp.observe(scene, dyn, jp.OracleReference(), one,
                                                          0.0, 0.1), "x must be the error state"),
        ("no profile spec", lambda: jp.dynamics.parse_profile(None), "must be text"),
        ("a text learning rate", lambda: jp.TuneOptions(lr="0.1"), "learning rate must be"),
        ("one number for a grid", lambda: jp.initial_grid(dyn, (-1, 1), (0, 1), grid=21),
         "grid must be two whole numbers"),
        ("an unknown car part", lambda: jp.get_leader("red", wheels=4), "a leader has no 'wheels'"),
        ("an int to differentiate", lambda: jp.forward_value_and_grad(lambda v: v * v, 3),
         "floating-point leaves"),
        ("lists for images", lambda: jp.error_image("plain", [0.5], [0.5], [0.5]),
         "must be arrays, got a list"),
        ("a throttle of 2", lambda: jp.LeaderProfile.cruise(2.0), "throttle must lie in [0, 1]"),
    ]  # fmt: skip


def test_api_misuse_is_refused_in_one_line():
    import jax.numpy as jnp

    import jaxpix as jp

    for what, call, says in _api_cases():
        with pytest.raises(jp.JaxpixError) as info:
            call()
        msg = str(info.value)
        assert says in msg and "\n" not in msg, (what, msg)
    # a JAX scalar where a float goes is fine (made a float: the config stays hashable)
    cfg = jp.SimConfig(jnp.float32(1.0), 10)
    assert isinstance(cfg.duration, float) and isinstance(cfg.fps, float) and hash(cfg)
    # numpy scalars where Python numbers go are fine (made Python numbers: static, JSON-ready)
    assert jp.Camera(16, 16, near=np.float32(0.5)).near == 0.5
    sc = jp.SynthConfig(size=np.int64(8), max_width=np.int64(8), flow_deadzone=np.float32(0.01))
    assert type(sc.size) is int and type(sc.max_width) is int and hash(sc)
    assert type(sc.flow_deadzone) is float and json.dumps(sc.to_meta())


def test_a_checkpoint_description_that_is_not_json_is_refused_before_saving(tmp_path):
    import jaxpix as jp

    out = tmp_path / "export"
    with pytest.raises(jp.JaxpixError, match="must be JSON-ready") as info:
        jp.export_synthesizer(jp.DEFAULT_CHECKPOINT, out, data={"x": np.float32(1.0)})
    assert "\n" not in str(info.value)
    assert not out.exists() or not any(out.iterdir())
