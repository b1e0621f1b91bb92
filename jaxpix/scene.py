"""What the camera looks at: the leading car (the paper's Theta) and the street (Omega).

Both are pytrees whose numeric fields are leaves, so a batch of streets or leaders is the same
dataclass with a leading batch axis on every leaf (``stack``), and ``jax.vmap`` maps over it.

Streets are procedural and periodic: ``N_BLOCKS`` building blocks per side of varied colour and
height repeat every ``N_BLOCKS * block_length`` metres, lamp posts and trees repeat with their own
periods, so a street is as long as any drive. Eight named presets are split 4 / 4 into
training and held-out streets, as the paper trained on four CARLA streets and tested on unseen
ones; any integer seed gives a further random street.

Colours are RGB in [0, 1] (display values, as a camera frame); lengths are metres.
"""

from __future__ import annotations

import colorsys
import dataclasses
import enum
import numbers

import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float

from jaxpix.camera import Camera
from jaxpix.errors import JaxpixError, check_range
from jaxpix.utils import stack  # noqa: F401 (re-exported: its home was here)

N_BLOCKS = 8  # building blocks per side in one period of a street (static)

# ---------------------------------------------------------------------------------------------
# The leading car


@struct.dataclass
class Leader:
    """The leading car, Theta: body colour and bounding-box size. Defaults: a mid-size saloon
    (the paper's CARLA Chevrolet Impala is 1.85 m wide, 1.5 m high, 5.1 m long)."""

    colour: Float[Array, "3"] = (0.75, 0.08, 0.08)  # body RGB in [0, 1]
    width: Float[Array, ""] | float = 1.85  # metres
    height: Float[Array, ""] | float = 1.50  # metres
    length: Float[Array, ""] | float = 5.10  # metres

    def __post_init__(self):
        # A tuple would be three pytree leaves; make it one array leaf.
        if isinstance(self.colour, tuple | list):
            object.__setattr__(self, "colour", jnp.asarray(self.colour, dtype=jnp.float32))

    def check(self) -> Leader:
        """Raise ``JaxpixError`` if a concrete leaf is out of range; return self. (Not run on
        construction: a pytree of gradients is a Leader too.)"""
        shape = np.shape(self.colour)
        if shape[-1:] != (3,):
            raise JaxpixError(f"leader colour must be RGB with a last axis of 3, got shape {shape}")
        check_range("leader colour", self.colour, 0.0, 1.0, fix="give RGB values in [0, 1]")
        for name, hint in (("width", 1.85), ("height", 1.5), ("length", 5.1)):
            check_range(
                f"leader {name}",
                getattr(self, name),
                0.0,
                20.0,
                lo_open=True,
                fix=f"give the car's {name} in metres, e.g. {hint}",
            )
        return self


LEADER_COLOURS: dict[str, tuple[float, float, float]] = {
    "red": (0.75, 0.08, 0.08),
    "blue": (0.10, 0.22, 0.70),
    "white": (0.90, 0.90, 0.88),
    "black": (0.06, 0.06, 0.07),
    "silver": (0.62, 0.64, 0.67),
    "green": (0.12, 0.50, 0.22),
    "yellow": (0.92, 0.78, 0.10),
    "orange": (0.95, 0.45, 0.08),
}
TRAIN_COLOURS = ("red", "blue")  # the paper's two leader colours


def get_leader(colour: str | Leader | None = "red", **size) -> Leader | None:
    """A ``Leader`` from a colour name (``LEADER_COLOURS``), passed through if already one.
    ``None`` (or the string ``"none"``) means no car: the background-only view y0."""
    if colour is None or isinstance(colour, Leader):
        return colour
    key = str(colour).strip().lower()
    if key == "none":
        return None
    if key not in LEADER_COLOURS:
        raise JaxpixError(
            f"unknown leader colour {colour!r}; use one of {', '.join(LEADER_COLOURS)}"
        )
    unknown = sorted(set(size) - {"width", "height", "length"})
    if unknown:
        raise JaxpixError(
            f"a leader has no {unknown[0]!r}; give width, height or length (metres), and the "
            "colour by name as the first argument"
        )
    return Leader(colour=LEADER_COLOURS[key], **size)


@dataclasses.dataclass(frozen=True)
class Quads:
    """Planar quadrilaterals whose two opposite edges run parallel to the x axis (every face of
    a car seen from behind, every pole and ground patch). Edge A is ``(x0a, x1a)`` at height
    ``ya`` and depth ``za``; edge B likewise. Shapes: ``geom (P, 8)`` as
    ``[x0a, x1a, ya, za, x0b, x1b, yb, zb]`` in metres, ``colour (P, 3)``, ``opacity (P,)``,
    ``solid (P,)`` (1 for parts of the car's silhouette, 0 for its shadow)."""

    geom: Float[Array, "P 8"]
    colour: Float[Array, "P 3"]
    opacity: Float[Array, " P"]
    solid: Float[Array, " P"]


# Part layout as fractions of (width, height, length); z is measured forward from the rear
# bumper. Painter's order: far parts first, so nearer ones are drawn over them.
_GLASS = (0.12, 0.14, 0.18)
_TYRE = (0.05, 0.05, 0.05)
_LAMP = (0.85, 0.10, 0.08)
_PLATE = (0.92, 0.92, 0.85)
_BUMPER = (0.14, 0.14, 0.15)
# name, kind ('v' vertical face at depth z0; 'h' horizontal at height y0), x0, x1, y0, y1,
# z0, z1, colour (None: the body colour times `shade`), shade, opacity, solid, layer.
# Parts sharing a layer meet along an edge without overlapping (the rear face and the boot
# lid, the cabin's back and its roof): their coverages add up before compositing, which keeps
# the background from leaking through the seam. Decals stop short of their face's outline.
_PARTS = (
    ("shadow", "h", -0.545, 0.545, 0.0, 0.0, -0.03, 1.0, (0.0, 0.0, 0.0), 1.0, 0.55, 0.0, 0),
    ("wheel_l", "v", -0.47, -0.30, 0.0, 0.22, 0.16, 0.16, _TYRE, 1.0, 1.0, 1.0, 1),
    ("wheel_r", "v", 0.30, 0.47, 0.0, 0.22, 0.16, 0.16, _TYRE, 1.0, 1.0, 1.0, 2),
    ("body_top", "h", -0.5, 0.5, 0.58, 0.58, 0.0, 1.0, None, 1.10, 1.0, 1.0, 3),
    ("body_rear", "v", -0.5, 0.5, 0.12, 0.58, 0.0, 0.0, None, 0.80, 1.0, 1.0, 3),
    ("roof", "h", -0.42, 0.42, 1.0, 1.0, 0.30, 0.72, None, 1.15, 1.0, 1.0, 4),
    ("cabin_rear", "v", -0.42, 0.42, 0.58, 1.0, 0.30, 0.30, None, 0.85, 1.0, 1.0, 4),
    ("rear_window", "v", -0.37, 0.37, 0.63, 0.95, 0.30, 0.30, _GLASS, 1.0, 1.0, 1.0, 5),
    ("bumper", "v", -0.49, 0.49, 0.13, 0.21, 0.0, 0.0, _BUMPER, 1.0, 1.0, 1.0, 6),
    ("lamp_l", "v", -0.48, -0.30, 0.42, 0.52, 0.0, 0.0, _LAMP, 1.0, 1.0, 1.0, 7),
    ("lamp_r", "v", 0.30, 0.48, 0.42, 0.52, 0.0, 0.0, _LAMP, 1.0, 1.0, 1.0, 8),
    ("plate", "v", -0.14, 0.14, 0.26, 0.34, 0.0, 0.0, _PLATE, 1.0, 1.0, 1.0, 9),
)
LEADER_PARTS = tuple(p[0] for p in _PARTS)
LEADER_LAYERS = tuple(p[12] for p in _PARTS)  # static: parts of one layer add up


def leader_quads(leader: Leader, spacing) -> Quads:
    """The car as ``Quads`` in the follower's frame, its rear bumper ``spacing`` metres ahead
    of the camera (spacing is measured from the camera's optical centre to the rear face)."""
    w, h, l = leader.width, leader.height, leader.length
    geoms, colours = [], []
    for _, kind, x0, x1, y0, y1, z0, z1, colour, shade, *_ in _PARTS:
        za, zb = spacing + z0 * l, spacing + z1 * l
        if kind == "v":  # edge A at the bottom, B at the top, one depth
            g = (x0 * w, x1 * w, y0 * h, za, x0 * w, x1 * w, y1 * h, za)
        else:  # edge A near, B far, one height
            g = (x0 * w, x1 * w, y0 * h, za, x0 * w, x1 * w, y0 * h, zb)
        geoms.append(jnp.stack(jnp.broadcast_arrays(*g)))
        c = leader.colour * shade if colour is None else jnp.asarray(colour, jnp.float32)
        colours.append(jnp.clip(c, 0.0, 1.0))
    return Quads(
        geom=jnp.stack(geoms),
        colour=jnp.stack(colours),
        opacity=jnp.asarray([p[10] for p in _PARTS], jnp.float32),
        solid=jnp.asarray([p[11] for p in _PARTS], jnp.float32),
    )


# ---------------------------------------------------------------------------------------------
# The street


@struct.dataclass
class Street:
    """A straight street, Omega. Every field is a leaf (arrays of fixed shape), so streets stack
    and vmap. ``x`` offsets are metres from the camera's lane centre (negative: left); ``z``
    offsets are metres along the street from the follower's start."""

    sky_top: Float[Array, "3"]
    sky_horizon: Float[Array, "3"]
    haze_colour: Float[Array, "3"]
    haze_distance: Float[Array, ""]  # metres; contrast falls by 1/e over this distance
    road_colour: Float[Array, "3"]
    road_left: Float[Array, ""]  # x of the road's left kerb (negative)
    road_right: Float[Array, ""]  # x of the road's right kerb (positive)
    line_x: Float[Array, "3"]  # lane-marking centre lines
    line_width: Float[Array, "3"]
    line_dash: Float[Array, "3"]  # painted length per period (== period: solid)
    line_period: Float[Array, "3"]
    line_colour: Float[Array, "3 3"]
    curb_colour: Float[Array, "3"]
    curb_width: Float[Array, ""]
    sidewalk_colour: Float[Array, "3"]
    sidewalk_width: Float[Array, ""]
    tile_period: Float[Array, ""]  # paving joints along the sidewalk
    verge_colour: Float[Array, "3"]  # ground between sidewalk and facade (lawn, forecourt)
    facade_x: Float[Array, "2"]  # distance of the left and right facades (positive)
    block_length: Float[Array, ""]
    block_offset: Float[Array, "2"]
    block_colour: Float[Array, "2 {N_BLOCKS} 3"]
    block_height: Float[Array, "2 {N_BLOCKS}"]
    window_colour: Float[Array, "3"]
    window_period: Float[Array, ""]  # along the street
    window_width: Float[Array, ""]
    floor_height: Float[Array, ""]
    window_height: Float[Array, ""]
    ground_floor: Float[Array, ""]  # height of the first row of windows' sill
    pole_period: Float[Array, ""]
    pole_offset: Float[Array, "2"]
    pole_x: Float[Array, "2"]  # lateral position of the left and right rows
    pole_height: Float[Array, ""]
    pole_radius: Float[Array, ""]
    pole_colour: Float[Array, "3"]
    pole_opacity: Float[Array, ""]  # 0: no lamp posts
    tree_period: Float[Array, ""]
    tree_offset: Float[Array, "2"]
    tree_x: Float[Array, "2"]
    trunk_height: Float[Array, ""]
    trunk_radius: Float[Array, ""]
    canopy_radius: Float[Array, ""]
    trunk_colour: Float[Array, "3"]
    canopy_colour: Float[Array, "3"]
    tree_opacity: Float[Array, ""]  # 0: no trees


def _rgb(h, s, v):
    return colorsys.hsv_to_rgb(h % 1.0, float(np.clip(s, 0, 1)), float(np.clip(v, 0, 1)))


class Lanes(enum.StrEnum):
    """Road markings and width, one layout each (``_LANE_LAYOUTS``)."""

    ONE = "one"  # a single lane each way, solid edge line on the right
    TWO = "two"  # two lanes our way, white dashes
    THREE = "three"  # boulevard: two lanes our way plus one oncoming, yellow centre
    YELLOW = "yellow"  # harbour: yellow dashes, wide right shoulder


@dataclasses.dataclass(frozen=True)
class StreetStyle:
    """The ranges a street of one style is drawn from (colours RGB in [0, 1], lengths m).

    sky: (top, horizon) colours; road: grey level; sidewalk, verge, windows: colours; facade:
    (hue, hue spread, saturation, value, value spread); heights: building height range;
    win: (period, width, floor height, window height); lanes: the layout; poles, trees:
    opacity (0 or 1: present or not); facade_x: (left, right) distance of the facades from
    the camera's lane centre; block: building block length; pole_colour: the lamp posts'."""

    sky: tuple[tuple[float, float, float], tuple[float, float, float]]
    road: float
    sidewalk: tuple[float, float, float]
    verge: tuple[float, float, float]
    facade: tuple[float, float, float, float, float]
    heights: tuple[float, float]
    windows: tuple[float, float, float]
    win: tuple[float, float, float, float]
    lanes: Lanes
    poles: float
    trees: float
    facade_x: tuple[float, float]
    block: float
    pole_colour: tuple[float, float, float] = (0.22, 0.23, 0.25)


# Each style draws a street's parameters from its own ranges; the seed picks within them.
# facade: (hue, hue spread, saturation, value, value spread); heights in metres.
_STYLES: dict[str, StreetStyle] = {
    "downtown": StreetStyle(
        sky=((0.36, 0.55, 0.85), (0.78, 0.85, 0.92)),
        road=0.24,
        sidewalk=(0.62, 0.62, 0.60),
        verge=(0.55, 0.55, 0.54),
        facade=(0.58, 0.06, 0.15, 0.55, 0.20),
        heights=(18.0, 40.0),
        windows=(0.30, 0.40, 0.52),
        win=(3.0, 1.9, 3.4, 2.0),
        lanes=Lanes.TWO,
        poles=1.0,
        trees=0.0,
        facade_x=(10.5, 9.0),
        block=32.0,
    ),
    "suburb": StreetStyle(
        sky=((0.45, 0.66, 0.92), (0.85, 0.90, 0.95)),
        road=0.33,
        sidewalk=(0.74, 0.71, 0.64),
        verge=(0.30, 0.52, 0.22),
        facade=(0.10, 0.5, 0.35, 0.85, 0.10),
        heights=(6.0, 9.0),
        windows=(0.20, 0.16, 0.12),
        win=(4.5, 1.4, 3.0, 1.4),
        lanes=Lanes.ONE,
        poles=0.0,
        trees=1.0,
        facade_x=(13.0, 11.0),
        block=24.0,
    ),
    "brick": StreetStyle(
        sky=((0.50, 0.62, 0.80), (0.82, 0.84, 0.88)),
        road=0.20,
        sidewalk=(0.55, 0.45, 0.42),
        verge=(0.50, 0.42, 0.40),
        facade=(0.02, 0.04, 0.60, 0.55, 0.12),
        heights=(10.0, 16.0),
        windows=(0.90, 0.88, 0.82),
        win=(2.6, 1.1, 3.2, 1.6),
        lanes=Lanes.TWO,
        poles=1.0,
        trees=0.0,
        facade_x=(8.5, 8.0),
        block=20.0,
    ),
    "boulevard": StreetStyle(
        sky=((0.30, 0.50, 0.86), (0.80, 0.86, 0.94)),
        road=0.28,
        sidewalk=(0.80, 0.77, 0.70),
        verge=(0.72, 0.68, 0.58),
        facade=(0.11, 0.04, 0.25, 0.85, 0.08),
        heights=(15.0, 25.0),
        windows=(0.25, 0.28, 0.32),
        win=(3.4, 1.5, 3.5, 2.0),
        lanes=Lanes.THREE,
        poles=0.0,
        trees=1.0,
        facade_x=(15.0, 12.0),
        block=40.0,
    ),
    "harbour": StreetStyle(
        sky=((0.60, 0.65, 0.72), (0.84, 0.85, 0.86)),
        road=0.35,
        sidewalk=(0.58, 0.58, 0.55),
        verge=(0.46, 0.45, 0.42),
        facade=(0.55, 0.25, 0.40, 0.55, 0.18),
        heights=(7.0, 12.0),
        windows=(0.12, 0.14, 0.16),
        win=(8.0, 2.5, 5.0, 1.6),
        lanes=Lanes.YELLOW,
        poles=1.0,
        trees=0.0,
        facade_x=(12.0, 14.0),
        block=45.0,
    ),
    "oldtown": StreetStyle(
        sky=((0.40, 0.60, 0.90), (0.88, 0.88, 0.86)),
        road=0.30,
        sidewalk=(0.42, 0.40, 0.38),
        verge=(0.42, 0.40, 0.38),
        facade=(0.07, 0.05, 0.65, 0.80, 0.12),
        heights=(9.0, 14.0),
        windows=(0.16, 0.20, 0.14),
        win=(2.4, 1.0, 3.0, 1.5),
        lanes=Lanes.ONE,
        poles=0.0,
        trees=1.0,
        facade_x=(7.0, 6.5),
        block=16.0,
    ),
    "campus": StreetStyle(
        sky=((0.25, 0.48, 0.90), (0.78, 0.86, 0.96)),
        road=0.38,
        sidewalk=(0.85, 0.85, 0.83),
        verge=(0.36, 0.60, 0.26),
        facade=(0.60, 0.02, 0.04, 0.92, 0.05),
        heights=(8.0, 20.0),
        windows=(0.22, 0.36, 0.48),
        win=(5.0, 3.6, 3.8, 2.4),
        lanes=Lanes.TWO,
        poles=0.0,
        trees=1.0,
        facade_x=(18.0, 16.0),
        block=36.0,
    ),
    "dusk": StreetStyle(
        sky=((0.22, 0.18, 0.42), (0.95, 0.55, 0.30)),
        road=0.16,
        sidewalk=(0.34, 0.32, 0.34),
        verge=(0.30, 0.28, 0.30),
        facade=(0.75, 0.15, 0.25, 0.30, 0.08),
        heights=(12.0, 30.0),
        windows=(0.98, 0.82, 0.42),
        win=(3.0, 1.6, 3.2, 1.6),
        lanes=Lanes.TWO,
        poles=1.0,
        trees=0.0,
        facade_x=(9.5, 9.5),
        block=28.0,
        pole_colour=(0.10, 0.10, 0.12),
    ),
}

# name -> (style, seed). Four streets to train on and four held out, as in the paper.
STREETS: dict[str, tuple[str, int]] = {
    "downtown": ("downtown", 11),
    "suburb": ("suburb", 12),
    "brick": ("brick", 13),
    "boulevard": ("boulevard", 14),
    "harbour": ("harbour", 21),
    "oldtown": ("oldtown", 22),
    "campus": ("campus", 23),
    "dusk": ("dusk", 24),
}
TRAIN_STREETS = ("downtown", "suburb", "brick", "boulevard")
HELDOUT_STREETS = ("harbour", "oldtown", "campus", "dusk")

_LANE_W = 3.5


# (road_left, road_right, line_x, line_width, line_dash, line_period, line colours as
# "w"hite / "y"ellow) per layout, metres
_LANE_LAYOUTS = {
    Lanes.ONE: (-1.5 * _LANE_W, 0.5 * _LANE_W + 0.6,
                (-0.5 * _LANE_W, 0.5 * _LANE_W + 0.2, -1.5 * _LANE_W + 0.25),
                (0.12, 0.12, 0.12), (3.0, 40.0, 40.0), (9.0, 40.0, 40.0), "www"),
    Lanes.TWO: (-1.5 * _LANE_W, 0.5 * _LANE_W + 0.5,
                (-0.5 * _LANE_W, 0.5 * _LANE_W, -1.5 * _LANE_W + 0.2),
                (0.12, 0.12, 0.12), (3.0, 40.0, 40.0), (10.0, 40.0, 40.0), "www"),
    Lanes.THREE: (-2.5 * _LANE_W, 0.5 * _LANE_W + 0.4,
                  (-0.5 * _LANE_W, -1.5 * _LANE_W, 0.5 * _LANE_W + 0.1),
                  (0.12, 0.15, 0.12), (3.0, 40.0, 40.0), (12.0, 40.0, 40.0), "wyw"),
    Lanes.YELLOW: (-1.5 * _LANE_W, 0.5 * _LANE_W + 2.0,
                   (-0.5 * _LANE_W, 0.5 * _LANE_W, 0.5 * _LANE_W + 1.8),
                   (0.15, 0.12, 0.12), (4.0, 40.0, 2.0), (8.0, 40.0, 6.0), "yww"),
}  # fmt: skip


def _lanes(kind: Lanes, white, yellow):
    """(road_left, road_right, line_x, line_width, line_dash, line_period, line_colour)."""
    *geometry, colours = _LANE_LAYOUTS[kind]
    return (*geometry, tuple(white if c == "w" else yellow for c in colours))


def _block_colours(rng, facade) -> np.ndarray:
    """(2, N_BLOCKS, 3): each side's building colours around the style's hue and value."""
    hue, hue_spread, sat, val, val_spread = facade
    return np.array([[_rgb(hue + rng.uniform(-hue_spread, hue_spread), sat * rng.uniform(0.7, 1.2),
                           val + rng.uniform(-val_spread, val_spread))
                      for _ in range(N_BLOCKS)] for _ in range(2)])  # fmt: skip


def make_street(seed: int, style: str | None = None) -> Street:
    """A street drawn from ``seed`` (numpy's generator, so it is the same on every machine).
    ``style`` picks one of the presets' ranges; by default the seed picks the style too."""
    if (
        isinstance(seed, bool)
        or not isinstance(seed, numbers.Integral | np.integer)
        or not 0 <= int(seed) < 2**63
    ):
        raise JaxpixError(f"a street seed must be a whole number >= 0, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    if style is not None and not isinstance(style, str):
        raise JaxpixError(f"street style must be a name, got {style!r}")
    if style is None:
        style = list(_STYLES)[int(rng.integers(len(_STYLES)))]
    if style not in _STYLES:
        raise JaxpixError(f"unknown street style {style!r}; use one of {', '.join(_STYLES)}")
    st = _STYLES[style]
    colours = _block_colours(rng, st.facade)
    lo, hi = st.heights
    heights = rng.uniform(lo, hi, size=(2, N_BLOCKS))
    sky_top, sky_horizon = (np.array(c) for c in st.sky)
    road = st.road * np.array([1.0, 1.0, 1.03]) * rng.uniform(0.92, 1.08)
    white, yellow = (0.90, 0.90, 0.88), (0.90, 0.72, 0.12)
    rl, rr, lx, lwid, ldash, lper, lcol = _lanes(st.lanes, white, yellow)
    block = st.block * rng.uniform(0.9, 1.1)
    fl, fr = st.facade_x
    win_p, win_w, floor_h, win_h = st.win
    f32 = lambda x: jnp.asarray(np.asarray(x, dtype=np.float64), dtype=jnp.float32)  # noqa: E731
    return Street(
        sky_top=f32(sky_top),
        sky_horizon=f32(sky_horizon),
        haze_colour=f32(0.75 * sky_horizon + 0.25 * np.array(st.sidewalk)),
        haze_distance=f32(rng.uniform(140.0, 220.0)),
        road_colour=f32(np.clip(road, 0, 1)),
        road_left=f32(rl),
        road_right=f32(rr),
        line_x=f32(lx),
        line_width=f32(lwid),
        line_dash=f32(ldash),
        line_period=f32(lper),
        line_colour=f32(lcol),
        curb_colour=f32(np.clip(np.array(st.sidewalk) * 1.15, 0, 1)),
        curb_width=f32(0.25),
        sidewalk_colour=f32(st.sidewalk),
        sidewalk_width=f32(rng.uniform(2.5, 3.5)),
        tile_period=f32(rng.uniform(1.2, 2.0)),
        verge_colour=f32(st.verge),
        facade_x=f32((fl, fr)),
        block_length=f32(block),
        block_offset=f32(rng.uniform(0.0, block, size=2)),
        block_colour=f32(colours),
        block_height=f32(heights),
        window_colour=f32(st.windows),
        window_period=f32(win_p),
        window_width=f32(win_w),
        floor_height=f32(floor_h),
        window_height=f32(win_h),
        ground_floor=f32(rng.uniform(0.9, 1.6)),
        pole_period=f32(rng.uniform(18.0, 26.0)),
        pole_offset=f32(rng.uniform(0.0, 20.0, size=2)),
        pole_x=f32((rl - 0.6, rr + 0.6)),
        pole_height=f32(rng.uniform(6.0, 8.0)),
        pole_radius=f32(0.09),
        pole_colour=f32(st.pole_colour),
        pole_opacity=f32(st.poles),
        tree_period=f32(rng.uniform(10.0, 15.0)),
        tree_offset=f32(rng.uniform(0.0, 10.0, size=2)),
        tree_x=f32((rl - 1.5, rr + 1.5)),
        trunk_height=f32(rng.uniform(2.2, 3.2)),
        trunk_radius=f32(0.14),
        canopy_radius=f32(rng.uniform(1.6, 2.4)),
        trunk_colour=f32((0.33, 0.24, 0.16)),
        canopy_colour=f32(_rgb(0.27 + rng.uniform(-0.03, 0.03), 0.65, 0.45)),
        tree_opacity=f32(st.trees),
    )


def get_street(street: str | int | Street) -> Street:
    """A ``Street`` from a preset name (``STREETS``), an integer seed (or its decimal string),
    passed through if already one."""
    if isinstance(street, Street):
        return street
    if isinstance(street, bool):
        raise JaxpixError(f"street must be a name or an integer seed, got {street!r}")
    if isinstance(street, int | np.integer):
        return make_street(int(street))
    key = str(street).strip().lower()
    if key in STREETS:
        style, seed = STREETS[key]
        return make_street(seed, style)
    try:
        seed = int(key)
    except ValueError:
        raise JaxpixError(
            f"unknown street {street!r}; use a name ({', '.join(STREETS)}) or an integer seed >= 0"
        ) from None
    return make_street(seed)


# ---------------------------------------------------------------------------------------------
# The view


@struct.dataclass
class Scene:
    """What the follower's camera sees: camera (sizes static), street Omega and leader Theta."""

    camera: Camera
    street: Street
    leader: Leader
