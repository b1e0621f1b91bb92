"""The command line: outputs, and bad input as exit status 2 with one line and no traceback."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

import jaxpix as jp
from jaxpix.cli import main


def test_render_writes_png_and_json(tmp_path):
    png, meta = tmp_path / "view.png", tmp_path / "meta.json"
    rc = main(
        [
            "render",
            "--street",
            "brick",
            "--leader",
            "blue",
            "--spacing",
            "12",
            "--position",
            "3",
            "--width",
            "40",
            "--height",
            "30",
            "-o",
            str(png),
            "--json",
            str(meta),
        ]
    )
    assert rc == 0
    img = np.asarray(Image.open(png))
    assert img.shape == (30, 40, 3) and img.std() > 5
    data = json.loads(meta.read_text())
    assert data["focal_px"] == pytest.approx(20.0)  # 40 px wide, 90 degrees
    assert data["spacing_m"] == 12.0 and data["leader"]["name"] == "blue"
    assert data["camera"]["width"] == 40 and data["camera"]["height"] == 30


def test_render_background_only(tmp_path):
    car, bg = tmp_path / "car.png", tmp_path / "bg.png"
    common = ["--width", "32", "--height", "24", "--street", "7"]
    assert main(["render", *common, "--spacing", "6", "-o", str(car)]) == 0
    assert main(["render", *common, "--spacing", "none", "-o", str(bg)]) == 0
    a, b = (np.asarray(Image.open(p)).astype(int) for p in (car, bg))
    assert np.abs(a - b).sum() > 0  # the car is there in one and not the other


def test_gallery(tmp_path):
    rc = main(
        [
            "gallery",
            "-o",
            str(tmp_path),
            "--streets",
            "downtown,dusk",
            "--colours",
            "red,blue",
            "--spacings",
            "5,20",
            "--width",
            "24",
            "--height",
            "18",
        ]
    )
    assert rc == 0
    sheet = Image.open(tmp_path / "gallery.png")
    assert sheet.width > 4 * 24 and sheet.height > 2 * 18
    meta = json.loads((tmp_path / "gallery.json").read_text())
    assert meta["streets"] == {"downtown": "train", "dusk": "held-out"}


@pytest.mark.parametrize(
    "args, words",
    [
        (["render", "--spacing", "0"], "spacing"),
        (["render", "--spacing", "nan"], "spacing"),
        (["render", "--street", "atlantis"], "unknown street"),
        (["render", "--street", "-5"], "unknown street '-5'"),
        (["render", "--leader", "mauve"], "argument --leader: invalid choice: 'mauve'"),
        (["simulate", "--leader", "none"], "argument --leader: invalid choice: 'none'"),
        (["simulate", "--mode", "fuzzy"], "argument --mode: invalid choice"),
        (["tune", "--param", "nope"], "argument --param: invalid choice"),
        (["render", "--width", "ten"], "argument --width: must be"),
        (["render", "--width", "0"], "width"),
        (["render", "--fov", "180"], "fov"),
        (
            ["render", "-o", "/no/such/dir/view.png", "--width", "8", "--height", "8"],
            "does not exist",
        ),
        (["gallery", "--colours", "none", "--width", "8", "--height", "8"], "colour"),
    ],
)
def test_bad_input_exits_2(tmp_path, capsys, args, words):
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err and "Traceback" not in err


@pytest.mark.parametrize(
    "args, words",
    [
        (["train", "--lr", "nan"], "argument --lr: must be"),
        (["train", "--lr", "0"], "argument --lr: must be"),
        (["train", "--lr", "-1"], "argument --lr: must be"),
        (["train", "--eval-every", "0"], "argument --eval-every: must be"),
        (["train", "--checkpoint-every", "0"], "argument --checkpoint-every"),
        (["sweep", "--chunk", "0"], "argument --chunk: must be"),
        (["sweep", "--chunk", "-1"], "argument --chunk"),
        (["sweep", "--x2-range", "3", "3"], "--x2-range must run from low to high"),
        (["sweep", "--x3-range", "1", "inf"], "argument --x3-range: must be"),
        (["render", "--position", "nan"], "argument --position: must be"),
        (["render", "--scale", "0"], "argument --scale: must be"),
        (["render", "--scale", "-2"], "argument --scale"),
        (["tune", "--size", "0"], "argument --size: must be"),
        (["tune", "--lr", "0"], "argument --lr: must be"),
        (["simulate", "--fps", "0"], "argument --fps: must be"),
        (["simulate", "--gain", "inf"], "argument --gain: must be"),
        (["bench", "--repeats", "0"], "argument --repeats"),
    ],
)
def test_bad_numbers_are_refused_before_any_work(tmp_path, capsys, args, words):
    out = tmp_path / "out"
    assert main([*args, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err and "Traceback" not in err
    assert not out.exists()


def test_streets_lists_presets_and_colours(capsys):
    assert main(["streets"]) == 0
    *rows, colours = capsys.readouterr().out.splitlines()
    split = dict(row.split() for row in rows)
    assert split == {**dict.fromkeys(jp.TRAIN_STREETS, "train"),
                     **dict.fromkeys(jp.HELDOUT_STREETS, "held-out")}  # fmt: skip
    assert colours == "colours: " + ", ".join(jp.LEADER_COLOURS)


def test_subprocess_exit_status_and_help():
    bad = subprocess.run(
        [sys.executable, "-m", "jaxpix.cli", "render", "--spacing", "-4"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2
    assert "Traceback" not in bad.stderr and bad.stderr.count("\n") == 1
    usage = subprocess.run(
        [sys.executable, "-m", "jaxpix.cli", "--help"], capture_output=True, text=True, timeout=300
    )
    assert usage.returncode == 0
    for command in ("render", "gallery", "streets"):
        assert command in usage.stdout


def test_the_command_adds_its_xla_options_only_where_the_user_left_them():
    from jaxpix.cli import XLA_CPU_FLAGS, command_xla_flags

    flags = " ".join(XLA_CPU_FLAGS)
    assert len(XLA_CPU_FLAGS) >= 2 and all(f.startswith("--xla_cpu_") for f in XLA_CPU_FLAGS)
    assert command_xla_flags({}, "0.10.2") == flags
    mine = {"XLA_FLAGS": "--xla_dump_to=/d"}
    assert command_xla_flags(mine, "0.10.2") == f"--xla_dump_to=/d {flags}"
    options = [f.split("=")[0] for f in XLA_CPU_FLAGS]
    every = {"XLA_FLAGS": " ".join(f"{o}=1" for o in options)}
    assert command_xla_flags(every, "0.10.2") is None  # the user set them all
    # the user's setting of one option wins; the others are still added
    first = {"XLA_FLAGS": f"{options[0]}=true"}
    assert command_xla_flags(first, "0.10.2") == " ".join(
        [f"{options[0]}=true", *XLA_CPU_FLAGS[1:]]
    )
    assert command_xla_flags({"JAXPIX_XLA_DEFAULTS": "1"}, "0.10.2") is None
    assert command_xla_flags({}, "0.11.0") is None  # not measured there: an unknown flag aborts
    longer = {"XLA_FLAGS": f"{options[0]}_extra=1"}  # another flag sharing the name's prefix
    assert command_xla_flags(longer, "0.10.2") == f"{options[0]}_extra=1 {flags}"


def test_the_console_script_sets_the_xla_options_then_runs_main(monkeypatch):
    import tomllib
    from pathlib import Path

    from jaxpix import cli

    project = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert project["project"]["scripts"]["jaxpix"] == "jaxpix.cli:entry"
    seen = {}

    def fake_main():
        seen["flags"] = os.environ["XLA_FLAGS"]
        return 0

    monkeypatch.delenv("JAXPIX_XLA_DEFAULTS", raising=False)
    monkeypatch.setenv("XLA_FLAGS", "--xla_dump_to=/nowhere")
    monkeypatch.setattr(cli, "main", fake_main)
    monkeypatch.setattr("jaxlib.__version__", "0.10.2")
    with pytest.raises(SystemExit) as stop:
        cli.entry()
    assert stop.value.code == 0
    assert seen["flags"] == " ".join(["--xla_dump_to=/nowhere", *cli.XLA_CPU_FLAGS])
    # the flags reach XLA only if importing the command did not start JAX's backend (an
    # array built at import time anywhere in the package would)
    probe = ("import jaxpix.cli; from jax._src import xla_bridge as xb; "
             "print(xb.backends_are_initialized())")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "False", out.stderr[-500:]


def test_simulate_writes_csv_plot_summary(tmp_path):
    rc = main(
        [
            "simulate",
            "--sbar",
            "12",
            "--s0",
            "10",
            "--duration",
            "2",
            "--fps",
            "10",
            "--width",
            "16",
            "--height",
            "12",
            "--controller",
            "generalized",
            "-o",
            str(tmp_path),
        ]
    )
    assert rc == 0
    rows = (tmp_path / "trajectory.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,spacing_m") and len(rows) == 1 + 21
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in (
        "steady_state_error_m",
        "overshoot_m",
        "settling_time_s",
        "ultimate_bound_m",
        "collided",
    ):
        assert key in summary
    assert summary["collided"] is False
    assert Image.open(tmp_path / "trajectory.png").width > 100


def test_sweep_writes_json_and_heatmap(tmp_path):
    rc = main(
        [
            "sweep",
            "--grid",
            "3x2",
            "--x2-range",
            "-2",
            "2",
            "--x3-range",
            "-1",
            "1",
            "--sbar",
            "12",
            "--duration",
            "1",
            "--fps",
            "10",
            "--width",
            "16",
            "--height",
            "12",
            "--chunk",
            "4",
            "--plant",
            "seed",
            "--leader-profile",
            "brake:0.5:3",
            "-o",
            str(tmp_path),
        ]
    )
    assert rc == 0
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert data["aggregate"]["runs"] == 6 and len(data["runs"]["ultimate_bound_m"]) == 6
    assert data["settings"]["leader_profile"] == "brake:0.5:3"
    assert data["settings"]["plant"] == "seed"
    # physical starts: s̄ - x2 for x2 in -2..2 at s̄ = 12 m, follower at the seed's v̄ - x3
    assert sorted(set(data["initial_states"]["spacing"])) == pytest.approx([10.0, 12.0, 14.0])
    assert min(data["initial_states"]["follower_speed"]) == pytest.approx(1.157 - 1.0, abs=1e-3)
    mins = data["runs"]["min_spacing_m"]
    assert data["aggregate"]["min_spacing_m"] == pytest.approx(min(mins))
    assert Image.open(tmp_path / "sweep.png").width > 100


@pytest.mark.parametrize(
    "args, words",
    [
        (["simulate", "--sbar", "0"], "sbar"),
        (["simulate", "--controller", "fuzzy"], "controller"),
        (["simulate", "--mode", "euler"], "mode"),
        (["simulate", "--fps", "0"], "argument --fps: must be"),
        (["simulate", "--s0", "0.5"], "s_min"),
        (["sweep", "--x2-range", "-5", "30", "--sbar", "20"], "x2 range"),
        (["simulate", "--leader-profile=-1,0.2,0;3,0,2"], "leader profile times"),
        (["sweep", "--leader-profile", "0,0.2,0;0,0,4"], "strictly increasing"),
        (["simulate", "--leader-profile", "0,nan,0"], "throttle"),
        (["sweep", "--leader-profile", "brake:x:2"], "cannot read leader profile"),
    ],
)
def test_loop_bad_input_exits_2(tmp_path, capsys, args, words):
    out = tmp_path / "out"
    common = ["--width", "8", "--height", "8", "--duration", "1", "--fps", "5", "-o", str(out)]
    assert main([args[0], *common, *args[1:]]) == 2  # the later option wins
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err
    assert not out.exists()  # nothing left behind


def test_tune_bad_leader_profile_exits_2(tmp_path, capsys):
    out = tmp_path / "tune"
    assert main(["tune", "--leader-profile", "0,0,inf", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "leader profile brake" in err and "\n" not in err and not out.exists()


def test_train_bad_config_exits_2(tmp_path, capsys):
    assert main(["train", "--config", "huge", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "argument --config: invalid choice: 'huge'" in err and "\n" not in err


def test_simulate_with_a_braking_leader_on_the_seed_plant(tmp_path):
    args = ["simulate", "--plant", "seed", "--leader-profile", "brake:0.2:4", "--s0", "10",
            "--v1", "1.157", "--v2", "1.157", "--duration", "1.5", "--fps", "10", "--width", "8",
            "--height", "8", "-o", str(tmp_path)]  # fmt: skip
    assert main(args) == 0
    rows = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",", skiprows=1)
    v1 = rows[:, 2]
    assert v1[0] == pytest.approx(1.157, abs=1e-3)  # physical start on the seed plant
    assert abs(v1[-1]) < 0.01  # braked at 0.2 s with 4 m/s^2: stopped, and stays so
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["settings"]["leader_profile"] == "brake:0.2:4"


@pytest.mark.slow  # two rounds of two subprocesses, 50 s: CI runs it (-m slow)
def test_concurrent_simulate_runs_into_one_directory_leave_one_whole_run(tmp_path):
    """Two runs into the same -o, differing only in --v1: the directory ends with the summary
    and the trajectory of one run, never one file from each (issue 16 saw a mix in 1 of 5)."""
    out = tmp_path / "out"
    base = [sys.executable, "-m", "jaxpix.cli", "simulate", "-o", str(out), "--width", "8",
            "--height", "8", "--duration", "1", "--fps", "5"]  # fmt: skip
    for _ in range(2):
        procs = [subprocess.Popen([*base, "--v1", v], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE) for v in ("0.5", "1.5")]  # fmt: skip
        for p in procs:
            assert p.wait(timeout=300) == 0, p.stderr.read()
        summary = json.loads((out / "summary.json").read_text())
        first = (out / "trajectory.csv").read_text().splitlines()[1].split(",")
        assert float(first[2]) == pytest.approx(summary["settings"]["v1_0_mps"])  # v1 at t = 0
        assert sorted(p.name for p in out.iterdir()) == [
            "summary.json", "trajectory.csv", "trajectory.png"]  # fmt: skip


def test_a_failed_run_leaves_nothing_and_errors_name_the_path_given(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    (tmp_path / "dir").mkdir()
    cases = [
        (["simulate", "-o", "file", "--width", "8", "--height", "8"], "'file' is a file"),
        (["render", "-o", "dir", "--width", "8", "--height", "8"], "'dir' is a directory"),
        (["render", "-o", "v.png", "--json", "missing/m.json"], "'missing' of 'missing/m.json'"),
        (["synth", "-o", "v.png", "--sheet", "missing/s.png"], "'missing' of 'missing/s.png'"),
        (["simulate", "-o", "new/deep", "--street", "1", "--leader-profile", "brake:x:2"],
         "leader profile"),
    ]  # fmt: skip
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        for args, words in cases:
            assert main(args) == 2, args
            err = capsys.readouterr().err.strip()
            assert words in err and "\n" not in err and ".partial" not in err, err
            assert sorted(p.name for p in tmp_path.iterdir()) == ["dir", "file"], args
    finally:
        os.chdir(cwd)


def test_a_merge_that_would_clash_moves_nothing(tmp_path, capsys):
    """Into an existing -o where a file the run writes is a directory: refused in one line
    naming it, and none of the run's other files appear."""
    out = tmp_path / "out"
    (out / "trajectory.csv").mkdir(parents=True)
    args = ["simulate", "-o", str(out), "--width", "8", "--height", "8", "--duration", "1",
            "--fps", "5"]  # fmt: skip
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "trajectory.csv" in err and "is a directory" in err and "\n" not in err, err
    assert ".partial" not in err
    assert sorted(p.name for p in out.iterdir()) == ["trajectory.csv"]


def test_sigterm_during_a_merge_waits_until_every_output_is_in_place(tmp_path, monkeypatch):
    """A SIGTERM that arrives between two of a merge's moves ends the command only once the
    whole new set is in the directory (no mix of two runs, no subdirectory moved aside)."""
    import signal

    from jaxpix import cli
    from jaxpix.files import staged_directory

    out = tmp_path / "out"
    (out / "sub").mkdir(parents=True)
    for name in ("a.txt", "b.txt", "sub/old.txt"):
        (out / name).write_text("old")
    real_replace, sent = os.replace, []

    def replace(src, dst):  # the signal lands after the first move
        real_replace(src, dst)
        if not sent:
            sent.append(os.kill(os.getpid(), signal.SIGTERM))

    monkeypatch.setattr(os, "replace", replace)
    previous = signal.signal(signal.SIGTERM, cli._terminate)
    try:
        with pytest.raises(SystemExit):
            with staged_directory(out) as stage:
                for name in ("a.txt", "b.txt", "sub/new.txt"):
                    (stage / name).parent.mkdir(exist_ok=True)
                    (stage / name).write_text("new")
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert sent
    assert [(out / n).read_text() for n in ("a.txt", "b.txt")] == ["new", "new"]
    assert sorted(p.name for p in (out / "sub").iterdir()) == ["new.txt"]  # replaced whole
    assert sorted(p.name for p in out.iterdir()) == ["a.txt", "b.txt", "sub"]  # no .old-*


@pytest.mark.slow
def test_train_refused_for_its_data_leaves_no_directory(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["train", "--config", "tiny", "--batch", "4096", "--steps", "1", "-o", str(out)]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "larger than the data set" in err and "\n" not in err and not out.exists()


def test_warnings_are_one_line_and_lists_skip_empty_items(capsys):
    import warnings

    from jaxpix import cli

    def run(args):  # a stand-in command that warns
        warnings.warn("step 9 was not sealed; resuming from step 8", stacklevel=1)
        return 0

    parser = cli.build_parser()
    args = parser.parse_args(["streets"])
    args.run = run
    real = cli.build_parser
    try:
        cli.build_parser = lambda: type("P", (), {"parse_args": lambda self, a: args})()
        assert main(["streets"]) == 0
    finally:
        cli.build_parser = real
    err = capsys.readouterr().err.strip()
    assert err == "jaxpix streets: warning: step 9 was not sealed; resuming from step 8"
    names = cli._Names(cli._streets, "street", seeds=True, many=True)
    assert names("downtown, 12,") == ["downtown", "12"]


def test_heatmap_cells_are_centred_on_their_grid_points():
    from jaxpix.files import cell_extent

    x0, x1, y0, y1 = cell_extent((-8.0, 8.0), 21, (-2.0, 2.0), 5)
    assert (x0, x1) == (-8.4, 8.4) and (y0, y1) == (-2.5, 2.5)
    # cell i's centre is grid point i
    width = (x1 - x0) / 21
    assert x0 + width * 0.5 == -8.0 and abs(x0 + width * 20.5 - 8.0) < 1e-12
    assert cell_extent((1.0, 1.0), 1, (0.0, 2.0), 2) == (0.5, 1.5, -1.0, 3.0)
