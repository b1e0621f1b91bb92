"""The ``jaxpix`` command: a thin layer over the library and the workflows in ``analysis/``.

Bad input exits with status 2 and a one-line message, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from jaxpix.errors import JaxpixError


def _spacing(text: str) -> float | None:
    if text.strip().lower() == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of metres or 'none': {text!r}") from None


def _floats(text: str) -> list[float]:
    try:
        return [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not a comma-separated list of numbers: {text!r}"
        ) from None


def _names(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _add_camera(p: argparse.ArgumentParser, width: int, height: int) -> None:
    g = p.add_argument_group("camera")
    g.add_argument("--width", type=int, default=width, help=f"pixels (default {width})")
    g.add_argument("--height", type=int, default=height, help=f"pixels (default {height})")
    g.add_argument("--fov", type=float, default=90.0, help="horizontal field of view, degrees")
    g.add_argument("--camera-height", type=float, default=2.4, help="metres above the road")
    g.add_argument("--pitch", type=float, default=0.0, help="degrees, positive looks down")


def _camera(args):
    from jaxpix.camera import Camera

    return Camera(
        width=args.width,
        height=args.height,
        fov_deg=args.fov,
        mount_height=args.camera_height,
        pitch_deg=args.pitch,
    ).check()


def _cmd_render(args) -> int:
    import jax

    from jaxpix.images import atomic_write, save_png
    from jaxpix.renderer import render
    from jaxpix.scene import get_leader, get_street

    camera = _camera(args)
    street = get_street(args.street)
    leader = None if args.spacing is None else get_leader(args.leader)
    if leader is not None:
        leader.check()
    if leader is not None and (not math.isfinite(args.spacing) or args.spacing <= 0):
        raise JaxpixError(
            f"spacing must be a positive number of metres, got {args.spacing:g}; "
            "or --spacing none for the background only"
        )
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
        atomic_write(args.json, lambda tmp: Path(tmp).write_text(json.dumps(meta, indent=2)))
        print(f"wrote {args.json}")
    return 0


def _cmd_gallery(args) -> int:
    from analysis.gallery import gallery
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
    print(f"wrote {png}")
    return 0


def _cmd_streets(args) -> int:
    from jaxpix.scene import HELDOUT_STREETS, LEADER_COLOURS, STREETS, TRAIN_STREETS

    for name in STREETS:
        split = "train" if name in TRAIN_STREETS else "held-out" if name in HELDOUT_STREETS else ""
        print(f"{name:12s} {split}")
    print("colours: " + ", ".join(LEADER_COLOURS))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxpix",
        description="Feedback control from pixels in JAX: a differentiable street camera, "
        "view synthesis and car-following dynamics in one graph.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("render", help="render one camera frame to PNG")
    p.add_argument("--street", default="downtown", help="preset name or integer seed")
    p.add_argument("--leader", default="red", help="leader colour name")
    p.add_argument("--spacing", type=_spacing, default=10.0, help="metres to the leader, or 'none'")
    p.add_argument("--position", type=float, default=0.0, help="metres travelled along the street")
    p.add_argument("--scale", type=int, default=1, help="enlarge the PNG by this factor")
    p.add_argument("-o", "--output", default="view.png", help="PNG path (default view.png)")
    p.add_argument("--json", help="also write the camera, leader and spacing as JSON here")
    _add_camera(p, 128, 128)
    p.set_defaults(run=_cmd_render)

    p = sub.add_parser("gallery", help="contact sheet of every street x colour x spacing")
    p.add_argument("-o", "--output", default="gallery", help="output directory")
    p.add_argument("--streets", type=_names, help="comma-separated (default: all presets)")
    p.add_argument("--colours", type=_names, help="comma-separated (default: all named)")
    p.add_argument("--spacings", type=_floats, default=[5.0, 10.0, 20.0, 30.0, 40.0], help="metres")
    p.add_argument("--position", type=float, default=0.0, help="metres travelled")
    _add_camera(p, 96, 72)
    p.set_defaults(run=_cmd_gallery)

    p = sub.add_parser("streets", help="list the street presets and leader colours")
    p.set_defaults(run=_cmd_streets)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except JaxpixError as e:
        print(f"jaxpix {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"jaxpix {args.command}: error: {e.strerror or e}: {e.filename}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
