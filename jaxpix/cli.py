"""The ``jaxpix`` command: a thin layer over the library and the workflows in ``analysis/``.

Bad input exits with status 2 and a one-line message, never a traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

from jaxpix.camera import MAX_SIDE
from jaxpix.errors import JaxpixError


class _UsageError(Exception):
    """A command line argparse refuses: reported as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    # argparse prints the whole usage and exits; one line naming the flag is what a script
    # reading stderr wants (``jaxpix COMMAND --help`` still shows the usage)
    def error(self, message):
        raise _UsageError(f"{self.prog}: error: {message}")


@dataclasses.dataclass(frozen=True)
class _Number:
    """An argparse type: a whole number (``whole``) or a finite number in [lo, hi] (ends
    excluded with ``open_lo`` / ``open_hi``). Every numeric flag has one: text, NaN, inf or a
    value outside its range is one line naming the flag, before any work, and no value is so
    large that it reaches the library as a crash (a 100000 px image, a year of frames)."""

    lo: float
    hi: float
    whole: bool = False
    open_lo: bool = False
    open_hi: bool = False
    none: bool = False  # 'none' is a value too (render --spacing)

    @property
    def __name__(self) -> str:  # argparse names a type by it
        return "whole number" if self.whole else "number"

    def describe(self) -> str:
        a, b = (f"{int(x)}" if float(x).is_integer() else f"{x:g}" for x in (self.lo, self.hi))
        if self.whole:
            return f"a whole number from {a} to {b}"
        lo, hi = ("(" if self.open_lo else "["), (")" if self.open_hi else "]")
        extra = " or 'none'" if self.none else ""
        return f"a number in {lo}{a}, {b}{hi}{extra}"

    def contains(self, v: float) -> bool:
        above = v > self.lo if self.open_lo else v >= self.lo
        below = v < self.hi if self.open_hi else v <= self.hi
        return above and below and math.isfinite(v)  # the range first: a huge int overflows

    def __call__(self, text: str):
        if self.none and text.strip().lower() == "none":
            return None
        try:
            v = int(text) if self.whole else float(text)
        except ValueError:
            v = math.nan
        if not self.contains(v):
            raise argparse.ArgumentTypeError(f"must be {self.describe()}, got {text!r}")
        return v


_SIDE = _Number(1, MAX_SIDE, whole=True)  # pixels a side
_SCALE = _Number(1, 16, whole=True)
_COUNT = _Number(1, 1_000_000, whole=True)  # runs, steps, periods, chunks, episodes
_BATCH = _Number(1, 4096, whole=True)
_METRES = _Number(0, 1000, open_lo=True)  # spacings, s̄
_POSITION = _Number(-1e6, 1e6)  # metres along the street
_SPEED = _Number(-100, 100)  # m/s
_STATE = _Number(-1000, 1000)  # error coordinates (m/s, m)
_GAIN = _Number(-1e6, 1e6)  # throttle per unit mean pixel error
_SECONDS = _Number(0, 3600, open_lo=True)
_FPS = _Number(0, 1000, open_lo=True)
_LR = _Number(0, 10, open_lo=True)
_FOV = _Number(0, 180, open_lo=True, open_hi=True)  # degrees
_HEIGHT = _Number(0, 100, open_lo=True)  # metres
_PITCH = _Number(-60, 60)  # degrees
_GRID_SIDE = _Number(1, 1000, whole=True)


class _List:
    """An argparse type: comma-separated numbers, each of ``item``, at most ``most`` of them."""

    __name__ = "list"

    def __init__(self, item: _Number, most: int = 64):
        self.item, self.most = item, most

    def __call__(self, text: str) -> list[float]:
        parts = [t for t in text.split(",") if t.strip()]
        if not parts or len(parts) > self.most:
            raise argparse.ArgumentTypeError(
                f"must be 1 to {self.most} comma-separated numbers, got {text!r}"
            )
        try:
            return [self.item(t) for t in parts]
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(
                f"must be comma-separated numbers, each {self.item.describe()}, got {text!r}"
            ) from None


def _values(enum_cls) -> list[str]:
    """An enum's values, for ``choices=``: argparse then refuses anything else (status 2)."""
    return [m.value for m in enum_cls]


def _colours() -> list[str]:
    from jaxpix.scene import LEADER_COLOURS

    return list(LEADER_COLOURS)


class _Names:
    """An argparse type: one name (``many=False``) or a comma-separated list of them, each in
    ``allowed()`` (case-insensitive) or, with ``seeds``, an integer seed. Returns the text (or
    the list), checked: an unknown name is one line naming the flag."""

    __name__ = "name"

    def __init__(self, allowed, what: str, *, seeds: bool = False, many: bool = False):
        self.allowed, self.what, self.seeds, self.many = allowed, what, seeds, many

    def _ok(self, name: str) -> bool:
        if name.lower() in self.allowed():
            return True
        return self.seeds and name.isascii() and name.isdigit() and int(name) < 2**31

    def __call__(self, text: str):
        # a list skips empty items ("downtown," is one street), as it always did
        names = [t.strip() for t in text.split(",") if t.strip()] if self.many else [text.strip()]
        bad = [n for n in names if not self._ok(n)] if names and all(names) else [text]
        if bad:
            seeds = " or integer seeds" if self.seeds else ""
            many = ", comma-separated" if self.many else ""
            raise argparse.ArgumentTypeError(
                f"unknown {self.what} {bad[0]!r}; use {', '.join(self.allowed())}{seeds}{many}"
            )
        return [n.lower() if n.lower() in self.allowed() else n for n in names] if self.many \
            else names[0]  # fmt: skip


def _streets() -> list[str]:
    from jaxpix.scene import STREETS

    return list(STREETS)


_STREET = _Names(_streets, "street", seeds=True)


def _add_camera(p: argparse.ArgumentParser, width: int, height: int) -> None:
    g = p.add_argument_group("camera")
    g.add_argument("--width", type=_SIDE, default=width, help=f"pixels (default {width})")
    g.add_argument("--height", type=_SIDE, default=height, help=f"pixels (default {height})")
    g.add_argument("--fov", type=_FOV, default=90.0, help="horizontal field of view, degrees")
    g.add_argument("--camera-height", type=_HEIGHT, default=2.4, help="metres above the road")
    g.add_argument("--pitch", type=_PITCH, default=0.0, help="degrees, positive looks down")


def _camera(args):
    from jaxpix.camera import Camera

    return Camera(
        width=args.width,
        height=args.height,
        fov_deg=args.fov,
        mount_height=args.camera_height,
        pitch_deg=args.pitch,
    ).check()


def _check_png_side(side: int) -> None:
    if side > 2 * _SIDE.hi:
        raise JaxpixError(
            f"the PNG would be {side} px wide, over {2 * int(_SIDE.hi)}; lower --scale or the size"
        )


def _cmd_render(args) -> int:
    import jax

    from jaxpix.files import check_distinct_outputs, check_output_file, write_json
    from jaxpix.images import save_png
    from jaxpix.renderer import render
    from jaxpix.scene import get_leader, get_street

    check_output_file(args.output)
    if args.json:
        check_output_file(args.json)
    check_distinct_outputs(args.output, args.json)
    _check_png_side(max(args.width, args.height) * args.scale)
    camera = _camera(args)
    street = get_street(args.street)
    leader = None if args.spacing is None else get_leader(args.leader)
    if args.spacing is not None and leader is None:
        raise JaxpixError("--spacing places the leading car, and --leader none draws none; drop "
                          "--spacing for the empty street, or name a colour")  # fmt: skip
    if leader is not None:
        leader.check()
    image = jax.jit(render)(camera, street, leader, args.spacing, args.position)
    path = save_png(image, args.output, scale=args.scale)
    print(f"wrote {path}")
    if args.json:
        meta = {
            "camera": camera.to_dict(),
            "focal_px": camera.to_dict()["focal_px"],
            "street": str(args.street),
            "leader": None
            if leader is None
            else {
                "name": str(args.leader),
                "colour": [float(c) for c in leader.colour],
                "width_m": float(leader.width),
                "height_m": float(leader.height),
                "length_m": float(leader.length),
            },
            "spacing_m": args.spacing,
            "position_m": args.position,
            "image": str(path),
        }
        write_json(args.json, meta, indent=2)
        print(f"wrote {args.json}")
    return 0


def _cmd_gallery(args) -> int:
    from jaxpix.analysis.gallery import gallery
    from jaxpix.scene import LEADER_COLOURS, STREETS

    png = gallery(
        args.output,
        streets=args.streets or tuple(STREETS),
        colours=args.colours or tuple(LEADER_COLOURS),
        spacings=args.spacings,
        width=args.width,
        height=args.height,
        position=args.position,
    )
    print(f"wrote {Path(args.target) / Path(png).relative_to(args.output)}")
    return 0


def _loop_settings(args):
    from jaxpix.analysis.runs import LoopSettings

    names = [f.name for f in dataclasses.fields(LoopSettings)]
    return LoopSettings(**{n: getattr(args, n) for n in names})


def _cmd_simulate(args) -> int:
    from jaxpix.analysis.runs import simulate_run

    summary = simulate_run(
        args.output, _loop_settings(args), s0=args.s0, v1_0=args.v1, v2_0=args.v2
    )
    keys = (
        "steady_state_error_m",
        "overshoot_m",
        "settling_time_s",
        "ultimate_bound_m",
        "collided",
    )
    print(" ".join(f"{k}={summary[k]}" for k in keys))
    print(f"wrote {args.target}/trajectory.csv, trajectory.png, summary.json")
    return 0


def _address(text: str) -> str:
    from jaxpix.distributed import check_address

    try:
        return check_address(text)
    except JaxpixError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _distributed(args) -> bool:
    """Join the distributed run the flags describe (all three or none); True if one."""
    given = [args.coordinator is not None, args.processes is not None, args.process_id is not None]
    if not any(given):
        return False
    if not all(given):
        raise JaxpixError("a distributed sweep needs --coordinator, --processes and --process-id")
    from jaxpix.distributed import initialize  # checks the id against the count

    initialize(args.coordinator, args.processes, args.process_id)
    return True


def _cmd_sweep(args) -> int:
    from jaxpix.analysis.runs import sweep_run

    distributed = _distributed(args)
    for flag, (a, b), n in (("--x2-range", args.x2_range, args.grid[0]),
                            ("--x3-range", args.x3_range, args.grid[1])):  # fmt: skip
        if not a < b and n > 1:
            raise JaxpixError(f"{flag} must run from low to high, got {a:g} {b:g}; or grid 1 there")

    agg = sweep_run(
        args.output,
        _loop_settings(args),
        grid=args.grid,
        x2_range=tuple(args.x2_range),
        x3_range=tuple(args.x3_range),
        x1=args.x1,
        chunk=args.chunk,
    )
    print(" ".join(f"{k}={v}" for k, v in agg.items()))
    if not distributed or args.process_id == 0:
        print(f"wrote {args.target}/sweep.json, sweep.png")
    return 0


def _grid(text: str) -> tuple[int, int]:
    try:
        a, b = text.lower().split("x")
        return _GRID_SIDE(a), _GRID_SIDE(b)
    except (ValueError, argparse.ArgumentTypeError):
        raise argparse.ArgumentTypeError(
            f"must look like 21x21, each side {_GRID_SIDE.describe()}, got {text!r}"
        ) from None


def _add_loop(p: argparse.ArgumentParser, *, sbar, duration, fps, controller) -> None:
    from jaxpix.closedloop import CameraMotion, Mode
    from jaxpix.control import PAPER_GAIN, ErrorKind
    from jaxpix.reference import ReferenceKind

    p.add_argument("--sbar", type=_METRES, default=sbar, help=f"desired spacing, m ({sbar:g})")
    p.add_argument("--duration", type=_SECONDS, default=duration, help=f"seconds ({duration:g})")
    p.add_argument("--fps", type=_FPS, default=fps, help=f"camera frames per second ({fps:g})")
    p.add_argument("--mode", default="sampled", choices=_values(Mode), help="(sampled)")
    p.add_argument(
        "--background", default="moving", choices=_values(CameraMotion), help="camera (moving)"
    )
    p.add_argument(
        "--controller", default=controller, choices=_values(ErrorKind), help=f"({controller})"
    )
    p.add_argument(
        "--gain",
        type=_GAIN,
        default=PAPER_GAIN,
        help=f"K, throttle per unit mean pixel error (paper: {PAPER_GAIN:g})",
    )
    p.add_argument("--feedforward", action="store_true", help="feed the steady force forward")
    p.add_argument("--street", type=_STREET, default="downtown", help="preset name or integer seed")
    p.add_argument(
        "--leader", default="red", type=str.lower, choices=_colours(), help="leader colour"
    )
    p.add_argument("-o", "--output", default="out", help="output directory")
    p.add_argument("--width", type=_SIDE, default=64, help="camera pixels (64)")
    p.add_argument("--height", type=_SIDE, default=64, help="camera pixels (64)")
    p.add_argument("--gain-file", help="a tuned gain directory (jaxpix tune -o DIR: DIR/gain)")
    p.add_argument("--reference", default="oracle", choices=_values(ReferenceKind))
    p.add_argument("--checkpoint", help="synthesizer for --reference learned (default: shipped)")
    _add_plant(p)


def _add_plant(p: argparse.ArgumentParser) -> None:
    from jaxpix.dynamics import Plant

    p.add_argument(
        "--plant",
        choices=[k.value for k in Plant],
        default="road",
        help="road (13.3 m/s cruise, default) or seed (fitted to the seed paper's leader)",
    )
    p.add_argument(
        "--leader-profile",
        default="cruise",
        help="the leader's pedals: cruise (default), seed[:STOP_S], brake:T:D (brake at T s "
        "with D m/s^2), stopgo:T:D:H, or knots 't,throttle,brake;...'",
    )


def _cmd_tune(args) -> int:
    from jaxpix.analysis.tune import TuneSettings, markdown, run_tune

    settings = TuneSettings(
        param=args.param,
        steps=args.steps,
        lr=args.lr,
        reference=args.reference,
        duration=args.duration,
        fps=args.fps,
        n_train=args.n_train,
        n_val=args.n_val,
        n_test=args.n_test,
        checkpoint=args.checkpoint,
        size=args.size,
        grid=args.grid_points,
        plant=args.plant,
        leader_profile=args.leader_profile,
        autodiff=args.autodiff,
    )
    settings.dynamics()  # a bad plant or profile fails here, before the output directory
    report = run_tune(args.output, settings)
    print(markdown(report))
    print(f"{report['stopped']}; held-out cost {100 * report['improvement_over_grid']:.1f} % "
          f"below the best grid scalar; wrote {args.output}/gain, tune.json, *.png")  # fmt: skip
    return 0


def _benchmarks():
    """The repository's benchmarks/ package: not in the wheel, so run from a clone's root."""
    root = Path.cwd()
    if not (root / "benchmarks" / "suite.py").is_file():
        raise JaxpixError(
            "jaxpix bench runs the benchmarks/ scripts of a source checkout, which the installed "
            "package does not ship; run it from the root of a clone of the repository"
        )
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    from benchmarks import suite

    return suite


def _cmd_bench(args) -> int:
    suite = _benchmarks()
    BenchSettings, run_bench = suite.BenchSettings, suite.run_bench

    cfg = BenchSettings.smoke() if args.quick else BenchSettings()
    if args.repeats is not None:
        cfg = dataclasses.replace(cfg, repeats=args.repeats)
    report = run_bench(args.output, cfg)
    missed = [c["comparison"] for c in report["comparisons"] if c.get("met") is False]
    print(Path(args.output, "BENCHMARKS.md").read_text())
    print(f"{len(missed)} target(s) missed" + (": " + "; ".join(missed) if missed else ""))
    return 0


def _cmd_train(args) -> int:
    from jaxpix.dataset import DataConfig
    from jaxpix.train.loop import get_config, train

    data = DataConfig(size=get_config(args.config).size, n_random_positions=args.random_positions)
    out = train(
        args.output,
        config=args.config,
        steps=args.steps,
        batch=args.batch,
        lr=args.lr,
        eval_every=args.eval_every,
        checkpoint_every=args.checkpoint_every,
        data=data,
        schedule=args.schedule,
    )
    print(" ".join(f"{k}={v}" for k, v in out.items()))
    return 0


def _cmd_synth(args) -> int:
    import warnings

    import jax
    import numpy as np

    from jaxpix.camera import Camera
    from jaxpix.files import atomic_write, check_distinct_outputs, check_output_file
    from jaxpix.images import contact_sheet, psnr, save_png
    from jaxpix.pretrained import load_synthesizer
    from jaxpix.renderer import draw_leader, render_background
    from jaxpix.scene import get_leader, get_street

    for path in (args.output, args.sheet):
        if path:
            check_output_file(path)
    check_distinct_outputs(args.output, args.sheet)
    synth = load_synthesizer(args.checkpoint)
    from jaxpix.analysis.analyze import trained_sbar_warning
    from jaxpix.pretrained import checkpoint_info

    warn = trained_sbar_warning(args.sbar, checkpoint_info(args.checkpoint))
    if warn:
        warnings.warn(warn + "; the synthesizer extrapolates there", stacklevel=2)
    size = synth.config.size
    _check_png_side(size * args.scale * 4)  # the sheet is four views wide
    camera = Camera(width=size, height=size)
    street, leader = get_street(args.street), get_leader(args.leader)
    if leader is None:
        raise JaxpixError("--leader must name a car colour; run `jaxpix streets` for the list")
    leader.check()

    @jax.jit
    def views(synth, street, leader):
        bg = render_background(camera, street, args.position)
        y = draw_leader(camera, leader, args.spacing, bg)[0]
        return y, synth(y, args.sbar), draw_leader(camera, leader, args.sbar, bg)[0]

    y, hat, true = (np.asarray(a) for a in views(synth, street, leader))
    path = save_png(hat, args.output, scale=args.scale)
    l1 = float(np.abs(hat - true).mean())
    db = float(psnr(hat, true))
    print(f"wrote {path}: synthesized view at sbar={args.sbar:g} m from s={args.spacing:g} m; ")
    print(f"against the true render: L1 {l1:.4f}, PSNR {db:.1f} dB")
    if args.sheet:
        err = np.clip(4 * np.abs(hat - true), 0, 1)
        sheet = contact_sheet(
            np.asarray([[y, hat, true, err]]).repeat(args.scale, 2).repeat(args.scale, 3),
            [str(args.street)],
            [f"camera s={args.spacing:g}", f"synth sbar={args.sbar:g}", "true", "|err| x4"],
        )
        atomic_write(args.sheet, lambda tmp: sheet.save(tmp, format="PNG"))
        print(f"wrote {args.sheet}")
    return 0


def _cmd_analyze(args) -> int:
    import warnings

    from jaxpix.analysis.analyze import AnalyzeSettings, analyze

    settings = AnalyzeSettings(
        gain_file=args.gain_file,
        sbar=args.sbar,
        street=args.street,
        leader=args.leader,
        controller=args.controller,
        gain=args.gain,
        grid=args.grid,
        duration=args.duration,
        fps=args.fps,
        checkpoint=args.checkpoint,
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = analyze(args.output, settings)
    for w in caught:
        print(f"jaxpix analyze: warning: {w.message}", file=sys.stderr)
    print(f"wrote {Path(args.target) / 'report.md'} and report.json")
    print(report["comparison"])
    return 0


def _cmd_demo(args) -> int:
    from jaxpix.analysis.demo import demo

    summary = demo(args.output, checkpoint=args.checkpoint, quick=args.quick)
    t = summary["timings"]["total_s"]
    print(f"wrote {Path(args.target) / 'report.md'} (and figures, loop.gif) in {t:.0f} s")
    return 0


def _cmd_export(args) -> int:
    from jaxpix.pretrained import export_synthesizer

    out = export_synthesizer(args.checkpoint, args.output)
    print(f"wrote {out}")
    return 0


def _cmd_average(args) -> int:
    from jaxpix.pretrained import export_average

    out = export_average(args.checkpoints, args.output, args.weights)
    print(f"wrote {out} (the average of {len(args.checkpoints)} checkpoints)")
    return 0


def _cmd_streets(args) -> int:
    from jaxpix.scene import HELDOUT_STREETS, LEADER_COLOURS, STREETS, TRAIN_STREETS

    for name in STREETS:
        split = "train" if name in TRAIN_STREETS else "held-out" if name in HELDOUT_STREETS else ""
        print(f"{name:12s} {split}")
    print("colours: " + ", ".join(LEADER_COLOURS))
    return 0


def _add_render(sub) -> None:
    p = sub.add_parser("render", help="render one camera frame to PNG")
    p.add_argument("--street", type=_STREET, default="downtown", help="preset name or integer seed")
    p.add_argument("--leader", default="red", type=str.lower, choices=[*_colours(), "none"],
                   help="leader colour, or none for the background only")  # fmt: skip
    p.add_argument(
        "--spacing",
        type=_Number(0, 1000, open_lo=True, none=True),
        default=10.0,
        help="metres to the leader, or 'none'",
    )
    p.add_argument(
        "--position", type=_POSITION, default=0.0, help="metres travelled along the street"
    )
    p.add_argument("--scale", type=_SCALE, default=1, help="enlarge the PNG by this factor")
    p.add_argument("-o", "--output", default="view.png", help="PNG path (default view.png)")
    p.add_argument("--json", help="also write the camera, leader and spacing as JSON here")
    _add_camera(p, 128, 128)
    p.set_defaults(run=_cmd_render)


def _add_gallery(sub) -> None:
    p = sub.add_parser("gallery", help="contact sheet of every street x colour x spacing")
    p.add_argument("-o", "--output", default="gallery", help="output directory")
    p.add_argument("--streets", type=_Names(_streets, "street", seeds=True, many=True),
                   help="comma-separated (default: all presets)")  # fmt: skip
    p.add_argument("--colours", type=_Names(_colours, "colour", many=True),
                   help="comma-separated (default: all named)")  # fmt: skip
    p.add_argument(
        "--spacings", type=_List(_METRES), default=[5.0, 10.0, 20.0, 30.0, 40.0], help="metres"
    )
    p.add_argument("--position", type=_POSITION, default=0.0, help="metres travelled")
    _add_camera(p, 96, 72)
    p.set_defaults(run=_cmd_gallery)


def _add_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="one closed-loop run: CSV, plot, summary.json")
    _add_loop(p, sbar=20.0, duration=60.0, fps=40.0, controller="plain")
    p.add_argument("--s0", type=_METRES, default=10.0, help="initial spacing, m (10)")
    p.add_argument("--v1", type=_SPEED, default=0.0, help="initial leader speed, m/s (0)")
    p.add_argument("--v2", type=_SPEED, default=0.0, help="initial follower speed, m/s (0)")
    p.set_defaults(run=_cmd_simulate)


def _add_sweep(sub) -> None:
    p = sub.add_parser("sweep", help="grid of initial conditions: sweep.json, heatmap")
    _add_loop(p, sbar=20.0, duration=20.0, fps=20.0, controller="generalized")
    p.add_argument("--grid", type=_grid, default=(21, 21), help="N2xN3 (21x21)")
    p.add_argument("--x2-range", type=_STATE, nargs=2, default=[-8.0, 8.0], metavar=("A", "B"))
    p.add_argument("--x3-range", type=_STATE, nargs=2, default=[-4.0, 4.0], metavar=("C", "D"))
    p.add_argument("--x1", type=_STATE, default=0.0, help="initial leader speed error, m/s")
    p.add_argument("--chunk", type=_COUNT, default=64, help="runs per device per call")
    g = p.add_argument_group("several processes or hosts (jax.distributed; see docs/cli.md)")
    g.add_argument("--coordinator", type=_address, help="host:port of process 0")
    g.add_argument("--processes", type=_Number(1, 4096, whole=True), help="how many in all")
    g.add_argument("--process-id", type=_Number(0, 4095, whole=True), help="this one's, from 0")
    p.set_defaults(run=_cmd_sweep)


def _add_train(sub) -> None:
    from jaxpix.train.loop import CONFIGS, Schedule

    p = sub.add_parser("train", help="train the view synthesizer (resumes from -o DIR)")
    p.add_argument("--config", default="default", choices=list(CONFIGS), help="network (default)")
    p.add_argument("-o", "--output", default="checkpoints/synth", help="checkpoint directory")
    p.add_argument("--steps", type=_COUNT, default=2000, help="total updates (2000)")
    p.add_argument("--batch", type=_BATCH, default=64, help="batch size (64, the paper's)")
    p.add_argument("--lr", type=_LR, default=1e-3, help="Adam learning rate (1e-3)")
    p.add_argument("--eval-every", type=_COUNT, default=200, help="held-out evaluation period")
    p.add_argument("--checkpoint-every", type=_COUNT, default=200, help="checkpoint period")
    p.add_argument(
        "--random-positions",
        type=_Number(0, 100_000, whole=True),
        default=0,
        help="camera positions per street beyond the paper's one (0)",
    )
    p.add_argument(
        "--schedule", choices=_values(Schedule), default="constant", help="learning rate"
    )
    p.set_defaults(run=_cmd_train)


def _add_synth(sub) -> None:
    p = sub.add_parser("synth", help="synthesize the reference view from one camera frame")
    p.add_argument("--checkpoint", help="synthesizer directory (default: the shipped one)")
    p.add_argument("--street", type=_STREET, default="downtown", help="preset name or integer seed")
    p.add_argument(
        "--leader", default="red", type=str.lower, choices=_colours(), help="leader colour"
    )
    p.add_argument("--spacing", type=_METRES, default=25.0, help="camera frame's spacing, m (25)")
    p.add_argument("--sbar", type=_METRES, default=10.0, help="desired spacing, m (10)")
    p.add_argument(
        "--position", type=_POSITION, default=0.0, help="metres travelled along the street"
    )
    p.add_argument("--scale", type=_SCALE, default=2, help="enlarge the PNGs by this factor (2)")
    p.add_argument("-o", "--output", default="view.png", help="PNG of the synthesized view")
    p.add_argument("--sheet", help="also write camera | synthesized | true | error here")
    p.set_defaults(run=_cmd_synth)


def _add_analyze(sub) -> None:
    from jaxpix.control import PAPER_GAIN, ErrorKind

    p = sub.add_parser("analyze", help="assumptions, Lemma 1 and Theorem 2: report.md/json")
    p.add_argument("--sbar", type=_METRES, default=10.0, help="desired spacing, m (10)")
    p.add_argument(
        "--street", type=_STREET, default="harbour", help="street of the sweep and Theorem 2"
    )
    p.add_argument(
        "--leader", default="red", type=str.lower, choices=_colours(), help="leader colour"
    )
    p.add_argument("--controller", choices=_values(ErrorKind), default="generalized")
    p.add_argument(
        "--gain", type=_GAIN, default=PAPER_GAIN, help=f"K ({PAPER_GAIN:g}, the paper's)"
    )
    p.add_argument("--gain-file", help="a tuned scalar or map gain (jaxpix tune -o DIR: DIR/gain)")
    p.add_argument("--grid", type=_grid, default=(9, 9), help="sweep N2xN3 (9x9)")
    p.add_argument("--duration", type=_SECONDS, default=30.0, help="sweep horizon, s (30)")
    p.add_argument("--fps", type=_FPS, default=20.0, help="camera frames per second (20)")
    p.add_argument("--checkpoint", help="synthesizer directory (default: the shipped one)")
    p.add_argument("-o", "--output", default="analysis-out", help="output directory")
    p.set_defaults(run=_cmd_analyze)


def _add_demo(sub) -> None:
    p = sub.add_parser("demo", help="the paper end to end: Fig. 9, theory, sweep, animation")
    p.add_argument("-o", "--output", default="demo", help="output directory (demo)")
    p.add_argument("--checkpoint", help="synthesizer directory (default: the shipped one)")
    p.add_argument("--quick", action="store_true", help="tiny horizons and grids (a smoke run)")
    p.set_defaults(run=_cmd_demo)


def _add_export(sub) -> None:
    p = sub.add_parser("export", help="keep only the parameters of a training checkpoint")
    p.add_argument("checkpoint", help="training directory (jaxpix train -o DIR)")
    p.add_argument("-o", "--output", required=True, help="directory for the parameters")
    p.set_defaults(run=_cmd_export)


def _add_average(sub) -> None:
    p = sub.add_parser("average", help="average the parameters of synthesizers (a model soup)")
    p.add_argument("checkpoints", nargs="+", help="synthesizer directories, one architecture")
    p.add_argument("-o", "--output", required=True, help="directory for the averaged parameters")
    p.add_argument("--weights", type=_Number(0.0, 1e6, open_lo=True), nargs="+",
                   help="one weight in (0, 1e6] per checkpoint (default: uniform)")  # fmt: skip
    p.set_defaults(run=_cmd_average)


def _add_tune(sub) -> None:
    from jaxpix.gains import GainKind
    from jaxpix.layers import Autodiff
    from jaxpix.reference import ReferenceKind
    from jaxpix.tuning import FORWARD_MAX_PARAMS

    p = sub.add_parser("tune", help="tune the pixel gain by gradient through the closed loop")
    p.add_argument("--param", choices=_values(GainKind), default="scalar")
    p.add_argument("--steps", type=_COUNT, default=30, help="Adam steps (30)")
    p.add_argument("--lr", type=_LR, default=0.05, help="step size in scaled units (0.05)")
    p.add_argument("--reference", choices=_values(ReferenceKind), default="learned")
    p.add_argument("--duration", type=_SECONDS, default=15.0, help="episode seconds (15)")
    p.add_argument("--fps", type=_FPS, default=10.0, help="camera frames per second (10)")
    p.add_argument("--n-train", type=_COUNT, default=8, help="tuning episodes (8)")
    p.add_argument("--n-val", type=_COUNT, default=8, help="validation episodes (8)")
    p.add_argument("--n-test", type=_COUNT, default=16, help="held-out test episodes (16)")
    p.add_argument("--size", type=_SIDE, help="image size with --reference oracle (64)")
    p.add_argument("--grid-points", type=_COUNT, default=9, help="scalar grid-search points (9)")
    p.add_argument("--autodiff", choices=_values(Autodiff),
                   help="the gradient's mode (default: forward for at most "
                        f"{FORWARD_MAX_PARAMS} parameters, else reverse)")  # fmt: skip
    _add_plant(p)
    p.add_argument("--checkpoint", help="synthesizer directory (default: the shipped one)")
    p.add_argument("-o", "--output", default="tune-out", help="output directory")
    p.set_defaults(run=_cmd_tune)


def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="benchmark jaxpix against its peers; write BENCHMARKS.md")
    p.add_argument("--quick", action="store_true", help="a smoke run: tiny sizes, one repeat")
    p.add_argument("--repeats", type=_COUNT, help="timed repeats per measurement (5)")
    p.add_argument("-o", "--output", default=".", help="directory for BENCHMARKS.md, bench.json")
    p.set_defaults(run=_cmd_bench)


def _add_streets(sub) -> None:
    p = sub.add_parser("streets", help="list the street presets and leader colours")
    p.set_defaults(run=_cmd_streets)


_COMMANDS = (
    _add_render,
    _add_gallery,
    _add_simulate,
    _add_sweep,
    _add_train,
    _add_synth,
    _add_analyze,
    _add_demo,
    _add_export,
    _add_average,
    _add_tune,
    _add_bench,
    _add_streets,
)


def build_parser() -> argparse.ArgumentParser:
    from jaxpix import __version__

    parser = _Parser(
        prog="jaxpix",
        description="Feedback control from pixels in JAX: a differentiable street camera, "
        "view synthesis and car-following dynamics in one graph.",
    )
    parser.add_argument("--version", action="version", version=f"jaxpix {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in _COMMANDS:
        add(sub)
    return parser


# commands whose -o directory is a set of reports: written into a hidden directory beside it
# and moved into place together when the command succeeds, so a failure or a bad input leaves
# nothing and concurrent runs never mix (train and tune resume from their -o, so they write in
# place; each of their files and checkpoints is atomic on its own)
_STAGED = frozenset({"gallery", "simulate", "sweep", "analyze", "demo", "bench"})


def _run(args) -> int:
    args.target = getattr(args, "output", None)
    if args.command not in _STAGED:
        return args.run(args)
    from jaxpix.files import staged_directory

    with staged_directory(args.target) as stage:
        args.output = str(stage)
        return args.run(args)


class _Terminated(SystemExit):
    """SIGTERM's exit: raised in the main thread, it unwinds the command like any failure."""


def _terminate(signum, frame):
    # SIGTERM (kill, timeout, a cluster's scheduler) ends the run through SystemExit, so a
    # staged output directory is removed like after any other failure
    raise _Terminated(128 + signum)


def main(argv: list[str] | None = None) -> int:
    import logging
    import signal
    import threading

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if main_thread else None
    # orbax's warnings (through absl's logger) would add lines to a refusal that already says
    # what is wrong; its errors stay visible
    absl = logging.getLogger("absl")
    level = absl.level
    absl.setLevel(max(level, logging.ERROR))
    try:
        return _main(argv)
    finally:
        absl.setLevel(level)
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


def _main(argv) -> int:
    try:
        args = build_parser().parse_args(argv)
    except _UsageError as e:
        print(e, file=sys.stderr)
        return 2
    import warnings

    def one_line(message, category, filename, lineno, file=None, line=None):
        print(f"jaxpix {args.command}: warning: {message}", file=sys.stderr)

    try:
        with warnings.catch_warnings():  # a warning is one line too (a resume past a cut save)
            warnings.showwarning = one_line
            return _run(args)
    except JaxpixError as e:
        print(f"jaxpix {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"jaxpix {args.command}: error: {e.strerror or e}: {e.filename}", file=sys.stderr)
        return 2


# XLA's CPU options the command runs with (docs/speed.md, benchmarks/bench_xla_options.py), on
# this project's CPU: the older elemental fusion emitters compile the closed loops and their
# gradients 1.2-1.9x faster and run them as fast or a few per cent faster; XLA's plain
# scheduler, in place of the one that runs independent operations concurrently, and YNNPACK
# for dot products only (XLA's own convolutions and reductions) take 23-30 % less time for the
# learned loop (the synthesizer's forward pass 16 %, its training gradient 12 %) and 2-8 % more
# for the oracle loop; compile times move by -16 to +30 %.
XLA_CPU_FLAGS = (
    "--xla_cpu_use_fusion_emitters=false",
    "--xla_cpu_enable_concurrency_optimized_scheduler=false",
    "--xla_cpu_experimental_ynn_fusion_type=individual_dot",
)


def command_xla_flags(env, jaxlib_version: str) -> str | None:
    """The ``XLA_FLAGS`` the command runs with, or None to leave the environment alone: the
    user's flags plus each of ``XLA_CPU_FLAGS`` whose option the user did not set, none
    where ``JAXPIX_XLA_DEFAULTS=1`` or jaxlib is a version they were not measured on (XLA
    aborts the process on a flag it does not know)."""
    if env.get("JAXPIX_XLA_DEFAULTS") == "1" or not jaxlib_version.startswith("0.10."):
        return None
    flags = env.get("XLA_FLAGS", "")
    named = {f.split("=", 1)[0] for f in flags.split()}
    extra = [f for f in XLA_CPU_FLAGS if f.split("=", 1)[0] not in named]
    return " ".join([flags, *extra]).strip() if extra else None


def module_entry(main, name: str) -> None:
    """A workflow module's ``python -m`` entry (``jaxpix.analysis.fig9`` and the like): runs
    ``main()`` and exits with its status, a ``JaxpixError`` or ``OSError`` said in one line on
    stderr with status 2, as the ``jaxpix`` command says them."""
    try:
        code = main()
    except JaxpixError as e:
        print(f"{name}: error: {e}", file=sys.stderr)
        sys.exit(2)
    except OSError as e:
        print(f"{name}: error: {e.strerror or e}: {e.filename}", file=sys.stderr)
        sys.exit(2)
    sys.exit(code or 0)


def entry() -> None:
    """The console script: ``main`` with the command's XLA options, set before JAX starts
    its backend (``main`` itself, called from Python, changes no setting)."""
    import os

    import jaxlib

    flags = command_xla_flags(os.environ, jaxlib.__version__)
    if flags is not None:
        os.environ["XLA_FLAGS"] = flags
    try:
        code = main()
    except _Terminated as e:
        # the command has unwound (its staged output removed); an XLA computation already
        # dispatched would keep the interpreter's shutdown waiting for it, minutes of CPU
        # after the kill, so the process ends here
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # a closed pipe: nothing more to say there
                pass
        os._exit(e.code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
