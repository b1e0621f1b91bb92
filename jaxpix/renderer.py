"""The camera model y = I_Cam(s, Theta, Omega): a differentiable rasterizer of a street scene.

Every edge is antialiased by exact box-filter area coverage, so the image is a continuous,
piecewise-smooth function of the spacing, the follower's position and the leader's parameters:

* the car is quads with two edges parallel to the image rows; a pixel's coverage is (rows
  it overlaps) x (columns it overlaps at that row), which for an axis-aligned rectangle is
  its exact area inside the pixel; lamp posts and trees are upright boxes, drawn as sums of
  separable row x column profiles;
* the road, sidewalks and facades are ray-cast per pixel, and their textures (lane dashes,
  paving joints, windows, block boundaries) are periodic pulses integrated in closed form over
  the pixel's footprint on the surface, so they slide continuously as the camera moves;
* layers are composited back to front with the "over" operator.

Units: metres for the scene, pixels for the image. Images are ``(H, W, 3)``, RGB in [0, 1],
float32 (float64 if float64 inputs are given with x64 enabled). Inside, colour images are
channel-first ``(3, H, W)`` planes, moved to ``(H, W, 3)`` once at the end: XLA's CPU code
vectorizes an elementwise op along its innermost axis, and an innermost axis of 3 channels
made the background's colour arithmetic 5-8x slower (``tests/reference_renderer.py`` keeps
the channel-last form as the reference, ``tests/test_render.py`` holds them equal).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from jaxpix.camera import Camera
from jaxpix.errors import JaxpixError, check_finite, check_range, check_type, concrete
from jaxpix.layers import materialize
from jaxpix.scene import LEADER_LAYERS, Leader, Street, leader_quads

_EPS = 1e-4  # smallest ray slope towards a surface; keeps distances finite at the horizon
_T_MAX = 4000.0  # metres; beyond this everything is haze
_Z_MIN = 0.5  # metres; street furniture nearer than this is not drawn (it is out of view)
_N_POLES = 7  # lamp posts per side in view (about 150 m)
_N_TREES = 9  # trees per side in view (about 110 m)

Image = Float[Array, "H W 3"]


# ---------------------------------------------------------------------------------------------
# Box-filter primitives


def _overlap(a, b, lo, hi):
    """Length of [a, b] intersected with [lo, hi] (0 if disjoint)."""
    return jnp.maximum(jnp.minimum(b, hi) - jnp.maximum(a, lo), 0.0)


def _stripe(x, w, a, b):
    """Fraction of the footprint [x - w/2, x + w/2] inside the interval [a, b]."""
    return _overlap(x - w / 2, x + w / 2, a, b) / w


def _pulse_integral(z, period, offset, length):
    """Integral from -inf (up to a constant) of the periodic indicator of
    [offset, offset + length) + k * period."""
    q = z - offset
    n = jnp.floor(q / period)
    return n * length + jnp.clip(q - n * period, 0.0, length)


def _pulse(z, w, period, offset, length):
    """Fraction of the footprint [z - w/2, z + w/2] inside the periodic pulses: exact for any
    footprint, continuous in z (the pattern slides smoothly as z changes)."""
    hi = _pulse_integral(z + w / 2, period, offset, length)
    lo = _pulse_integral(z - w / 2, period, offset, length)
    return (hi - lo) / w


# ---------------------------------------------------------------------------------------------
# Screen-space primitives


def quad_coverage(camera: Camera, geom: Float[Array, "8"]) -> Float[Array, "H W"]:
    """Area coverage in [0, 1] of each pixel by one quad (see ``scene.Quads`` for ``geom``).

    Both x-parallel edges project to image rows (the camera only pitches about its x axis), so
    the quad is a trapezoid between two rows with straight sides. Per pixel row: the overlap of
    the row with the trapezoid's rows, times the overlap of each pixel's columns with the
    trapezoid's span at the centre of that overlap. Exact for rectangles."""
    x0a, x1a, ya, za, x0b, x1b, yb, zb = geom
    ua0, va = camera.project(x0a, ya, za)
    ua1, _ = camera.project(x1a, ya, za)
    ub0, vb = camera.project(x0b, yb, zb)
    ub1, _ = camera.project(x1b, yb, zb)
    rows = jnp.arange(camera.height, dtype=jnp.float32)
    vmin, vmax = jnp.minimum(va, vb), jnp.maximum(va, vb)
    lo, hi = jnp.maximum(rows, vmin), jnp.minimum(rows + 1.0, vmax)
    cov_v = jnp.maximum(hi - lo, 0.0)
    vc = jnp.clip(0.5 * (lo + hi), vmin, vmax)
    dv = vb - va
    flat = jnp.abs(dv) < 1e-6
    t = jnp.where(flat, 0.5, (vc - va) / jnp.where(flat, 1.0, dv))
    ul, ur = ua0 + t * (ub0 - ua0), ua1 + t * (ub1 - ua1)
    return _row_spans(cov_v, jnp.minimum(ul, ur), jnp.maximum(ul, ur), camera.width)


@functools.partial(jax.custom_jvp, nondiff_argnums=(3,))
def _row_spans(cov_v, left, right, width: int):
    """Coverage (H, W) of rows covered ``cov_v`` (H,) between columns ``left`` and ``right``
    (H,): ``cov_v`` times each of the ``width`` pixels' overlap with [left, right].

    Its derivative is written out (a pixel contributes its two edge indicators): with JAX's
    own, XLA's reverse pass recomputed the row's geometry at every pixel. This and the split
    in ``draw_leader``, with the background's change: a learned loop's gradient 1.21x faster,
    the oracle's 2.9x (docs/speed.md)."""
    cols = jnp.arange(width, dtype=cov_v.dtype)
    return cov_v[:, None] * _overlap(left[:, None], right[:, None], cols[None, :], cols + 1.0)


@_row_spans.defjvp
def _row_spans_jvp(width, primals, tangents):
    cov_v, left, right = primals
    t_v, t_l, t_r = tangents
    cols = jnp.arange(width, dtype=cov_v.dtype)
    lo, hi = cols[None, :], cols[None, :] + 1.0
    a, b = left[:, None], right[:, None]
    ov = jnp.minimum(b, hi) - jnp.maximum(a, lo)
    span = jnp.maximum(ov, 0.0)
    inside = (ov > 0).astype(span.dtype)
    # d span = [span > 0] ([right <= hi] d right - [left >= lo] d left): an edge on a pixel
    # boundary moves the pixel it closes, so a row's total moves with its edges there too
    d_r = inside * (b <= hi).astype(span.dtype)
    d_l = inside * (a >= lo).astype(span.dtype)
    out = cov_v[:, None] * span
    t_out = t_v[:, None] * span + cov_v[:, None] * (d_r * t_r[:, None] - d_l * t_l[:, None])
    return out, t_out


# ---------------------------------------------------------------------------------------------
# Background: road, sidewalks, facades, sky, lamp posts and trees


def _planes(colour):
    """A colour (3,) as channel-first planes (3, 1, 1), broadcasting against (3, H, W)."""
    return colour[:, None, None]


def _sky(street: Street, dx, dy, dz):
    elev = dy / jnp.sqrt(dx**2 + dy**2 + dz**2)
    t = jnp.clip(elev * 2.0, 0.0, 1.0)[None]
    return _planes(street.sky_horizon) * (1.0 - t) + _planes(street.sky_top) * t


def _haze(colour, street: Street, distance):
    """Colours (..., 3) at ``distance`` (...) m, faded into the haze."""
    k = (1.0 - jnp.exp(-distance / street.haze_distance))[..., None]
    return colour * (1.0 - k) + street.haze_colour * k


def _haze_planes(colour, street: Street, distance):
    """``_haze`` for a channel-first image (3, H, W) at ``distance`` (H, W) m."""
    k = (1.0 - jnp.exp(-distance / street.haze_distance))[None]
    return colour * (1.0 - k) + _planes(street.haze_colour) * k


def _ground_hit(camera: Camera, u, v):
    dx, dy, dz = camera.rays(u, v)
    t = jnp.minimum(camera.mount_height / jnp.maximum(-dy, _EPS), _T_MAX)
    return dx * t, dz * t, t


def _facade_hit(camera: Camera, street: Street, u, v):
    dx, dy, dz = camera.rays(u, v)
    left = dx < 0
    wall = jnp.where(left, street.facade_x[0], street.facade_x[1])
    t = jnp.minimum(wall / jnp.maximum(jnp.abs(dx), _EPS), _T_MAX)
    return camera.mount_height + dy * t, dz * t, t, left


def _above_line(camera: Camera, u, v, x, y):
    """Signed distance in pixels from pixel centre (u, v) to the image of the street-long line
    {(x, y, z): z > 0}, positive on the side of points above it. The image lines of a facade's
    base and roof-line all run through the vanishing point."""
    f = camera.focal_px()
    cx, cy = camera.principal_point()
    vp_u, vp_v = cx, cy - f * jnp.tan(jnp.deg2rad(camera.pitch_deg))
    p_u, p_v = camera.project(x, y, 10.0)
    q_u, q_v = camera.project(x, y + 1.0, 10.0)  # a point above the line
    du, dv = p_u - vp_u, p_v - vp_v
    norm = jnp.sqrt(du**2 + dv**2 + 1e-12)
    side = lambda a, b: (b - vp_v) * du - (a - vp_u) * dv  # noqa: E731  cross product
    return side(u, v) / norm * jnp.sign(side(q_u, q_v))


def _footprint(fn, u, v):
    """Extent of one pixel's footprint on a surface, per surface coordinate: the sum of the
    coordinate's change across the pixel in u and in v (a conservative axis-aligned box)."""
    du = [jnp.abs(a - b) for a, b in zip(fn(u + 0.5, v), fn(u - 0.5, v), strict=True)]
    dv = [jnp.abs(a - b) for a, b in zip(fn(u, v + 0.5), fn(u, v - 0.5), strict=True)]
    return [jnp.maximum(a + b, 1e-4) for a, b in zip(du, dv, strict=True)]


def _ground(camera: Camera, street: Street, position, u, v):
    x, z, t = _ground_hit(camera, u, v)
    wx, wz = _footprint(lambda uu, vv: _ground_hit(camera, uu, vv)[:2], u, v)
    zw = z + position
    rl, rr, cw, sw = street.road_left, street.road_right, street.curb_width, street.sidewalk_width
    w_road = _stripe(x, wx, rl, rr)
    w_curb = _stripe(x, wx, rl - cw, rl) + _stripe(x, wx, rr, rr + cw)
    w_side = _stripe(x, wx, rl - cw - sw, rl - cw) + _stripe(x, wx, rr + cw, rr + cw + sw)
    w_verge = jnp.clip(1.0 - w_road - w_curb - w_side, 0.0, 1.0)
    # Asphalt patches and paving joints give the ground texture that moves past the camera.
    patches = _pulse(zw, wz, 7.3, 0.0, 2.1) * w_road
    road = _planes(street.road_colour) * (1.0 - 0.07 * patches)[None]
    lines = jax.vmap(
        lambda lx, lw, dash, per: (
            _stripe(x, wx, lx - lw / 2, lx + lw / 2) * _pulse(zw, wz, per, 0.0, dash)
        )
    )(street.line_x, street.line_width, street.line_dash, street.line_period)
    # a static handful of lines: a fused sum (as a contraction over 3 it was a matrix
    # product with transposes around it)
    paint = sum(_planes(street.line_colour[i]) * lines[i][None] for i in range(lines.shape[0]))
    road = road * (1.0 - jnp.sum(lines, 0))[None] + paint
    joints = _pulse(zw, wz, street.tile_period, 0.0, 0.05)
    side = _planes(street.sidewalk_colour) * (1.0 - 0.3 * joints)[None]
    colour = (
        w_road[None] * road
        + w_curb[None] * _planes(street.curb_colour)
        + w_side[None] * side
        + w_verge[None] * _planes(street.verge_colour)
    )
    dist = t * jnp.sqrt(sum(c**2 for c in camera.rays(u, v)))
    return _haze_planes(colour, street, dist)


def _facade(camera: Camera, street: Street, position, u, v):
    """Colour of the facade each pixel's ray meets, its coverage (facade rather than sky) and
    the coverage of the ground in front of it."""
    y, z, t, left = _facade_hit(camera, street, u, v)
    wall_x = jnp.where(left, -street.facade_x[0], street.facade_x[1])
    wy, wz = _footprint(lambda uu, vv: _facade_hit(camera, street, uu, vv)[:2], u, v)
    zw = z + position
    offset = jnp.where(left, street.block_offset[0], street.block_offset[1])
    # Each side's blocks, with colour and height, box-filtered over the footprint: (4, H, W).
    table = jnp.concatenate([street.block_colour, street.block_height[..., None]], axis=-1)
    attrs = _blocks(zw, wz, offset, street.block_length, table, left)
    base, height = attrs[:3], attrs[3]
    top = jnp.clip(0.5 - _above_line(camera, u, v, wall_x, height), 0.0, 1.0)
    allowed = _stripe(y, wy, street.ground_floor, height - 1.2)
    win = (
        _pulse(zw, wz, street.window_period, offset, street.window_width)
        * _pulse(y, wy, street.floor_height, street.ground_floor, street.window_height)
        * allowed
    )
    gap = _pulse(zw, wz, street.block_length, offset - 0.25, 0.5)
    colour = base * (1.0 - win)[None] + _planes(street.window_colour) * win[None]
    colour = colour * (1.0 - 0.45 * gap)[None]
    dist = t * jnp.sqrt(sum(c**2 for c in camera.rays(u, v)))
    ground = 1.0 - jnp.clip(0.5 + _above_line(camera, u, v, wall_x, 0.0), 0.0, 1.0)
    return _haze_planes(colour, street, dist), top, ground


def _blocks(z, w, offset, length, table, left):
    """Box filter over [z - w/2, z + w/2] of the piecewise-constant attribute that takes value
    ``table[side, k]`` on block k = floor((z - offset) / length) mod N, side 0 where ``left``.
    Exact for any footprint (an integral of a periodic step function, differenced), continuous
    in z. ``table`` is (2, N, C); returns (C, ...), channel first.

    Within a cycle the integral is sum_k table[k] * clip(r - k, 0, 1) at r = q mod N: a fixed
    sum over the N blocks that XLA fuses, where indexing the cumulative table per pixel was
    a gather, a third of a frame's render time."""
    n_blocks = table.shape[1]
    # each block's attributes on the side each pixel sees: (C, N, ...), camera and street only
    side = [jnp.moveaxis(table[i], -1, 0).reshape(table.shape[2], n_blocks, *(1,) * left.ndim)
            for i in (0, 1)]  # fmt: skip
    tab = jnp.where(left, side[0], side[1])
    total = jnp.sum(tab, axis=1)

    def integral(zz):  # in units of block lengths, up to the cycle count
        q = (zz - offset) / length
        cycle = jnp.floor(q / n_blocks)
        r = q - cycle * n_blocks
        part = sum(tab[:, k] * jnp.clip(r - k, 0.0, 1.0)[None] for k in range(n_blocks))
        return cycle, part

    c_hi, p_hi = integral(z + w / 2)
    c_lo, p_lo = integral(z - w / 2)
    # Differencing the cycle counts first keeps float32 exact far down the street.
    return ((c_hi - c_lo)[None] * total + p_hi - p_lo) * (length / w)[None]


def _box_profiles(camera: Camera, x0, x1, y0, y1, z):
    """Row and column coverage profiles, (..., H) and (..., W), of upright boxes
    [x0, x1] x [y0, y1] at depth z. A box's pixel coverage is their outer product: exact for a
    level camera; with pitch, furniture stays upright in the image (its vertical edges do not
    converge), an approximation of the background only."""
    u0, v0 = camera.project(x0, y0, z)
    u1, v1 = camera.project(x1, y1, z)
    rows = jnp.arange(camera.height, dtype=jnp.float32)
    cols = jnp.arange(camera.width, dtype=jnp.float32)
    lo_v, hi_v = jnp.minimum(v0, v1)[..., None], jnp.maximum(v0, v1)[..., None]
    lo_u, hi_u = jnp.minimum(u0, u1)[..., None], jnp.maximum(u0, u1)[..., None]
    return _overlap(lo_v, hi_v, rows, rows + 1.0), _overlap(lo_u, hi_u, cols, cols + 1.0)


def _furniture(camera: Camera, street: Street, position):
    """Row profiles (K, H), column profiles (K, W), signed weights (K,) and colours (K, 3) of
    the boxes that draw every lamp post, lamp arm, tree trunk and crown in view, both sides.
    A crown is an octagon: the union of a wide and a tall box, as wide + tall - their overlap
    (coverage is linear in area, so inclusion-exclusion is exact)."""

    def row(period, offset, n):  # (2, n) depths ahead of the camera, and their fade
        first = jnp.ceil((position + _Z_MIN - offset) / period)
        z = (first[:, None] + jnp.arange(n, dtype=jnp.float32)) * period + offset[:, None]
        z = z - position
        # Fade in over the first metre (out of view for fields of view up to ~125 degrees)
        # and out over the last period, so posts entering and leaving the set are continuous.
        fade = jnp.clip(z - _Z_MIN, 0.0, 1.0) * jnp.clip((_Z_MIN + n * period - z) / period, 0, 1)
        return z, fade

    zp, fade_p = row(street.pole_period, street.pole_offset, _N_POLES)
    xp, r, hp = street.pole_x[:, None], street.pole_radius, street.pole_height
    arm = xp + jnp.array([[1.3], [-1.3]])  # lamp arms reach over the road
    zt, fade_t = row(street.tree_period, street.tree_offset, _N_TREES)
    xt, rt, ht = street.tree_x[:, None], street.trunk_radius, street.trunk_height
    rc = street.canopy_radius
    yc = ht + rc  # crown centre; the trunk stops at the crown, so they never overlap
    k = 0.62  # the octagon's narrow side, as a fraction of its diameter
    pole_a, tree_a = street.pole_opacity * fade_p, street.tree_opacity * fade_t
    boxes = [  # (x0, x1, y0, y1, z, weight, colour)
        (xp - r, xp + r, 0.0, hp, zp, pole_a, street.pole_colour),
        (jnp.minimum(xp, arm), jnp.maximum(xp, arm), hp - 0.18, hp, zp, pole_a, street.pole_colour),
        (xt - rt, xt + rt, 0.0, ht, zt, tree_a, street.trunk_colour),
        (xt - rc, xt + rc, yc - k * rc, yc + k * rc, zt, tree_a, street.canopy_colour),
        (xt - k * rc, xt + k * rc, yc - rc, yc + rc, zt, tree_a, street.canopy_colour),
        (xt - k * rc, xt + k * rc, yc - k * rc, yc + k * rc, zt, -tree_a, street.canopy_colour),
    ]
    rows, cols, weights, colours = [], [], [], []
    for x0, x1, y0, y1, z, w, c in boxes:
        x0, x1, y0, y1, z, w = (a.reshape(-1) for a in jnp.broadcast_arrays(x0, x1, y0, y1, z, w))
        pr, pc = _box_profiles(camera, x0, x1, y0, y1, z)
        rows.append(pr)
        cols.append(pc)
        weights.append(w)
        colours.append(_haze(jnp.broadcast_to(c, (z.shape[0], 3)), street, z))
    cat = jnp.concatenate
    return cat(rows), cat(cols), cat(weights), cat(colours)


def _draw_boxes(image, rows, cols, weight, colour):
    """Draw separable layers over a channel-first ``image`` (3, H, W) that overlap only where
    they share a colour (posts touch only their own arm, crowns are built of overlapping
    boxes): coverage adds up (clipped to 1) and colours mix by coverage. Small matrix products
    instead of ~100 full-image layers."""
    wrows = rows * weight[:, None]
    # one product gives the colours and the coverage, sum_k weight_k row_k col_k, together
    lhs = jnp.concatenate([colour.T[:, :, None] * wrows[None], wrows[None]])  # (4, K, H)
    out = jnp.einsum("ckh,kw->chw", lhs, cols)
    paint, alpha = out[:3], out[3]
    mean = paint / jnp.maximum(alpha, 1e-6)[None]
    a = jnp.clip(alpha, 0.0, 1.0)[None]
    return image * (1.0 - a) + mean * a


def render_background(camera: Camera, street: Street, position=0.0) -> Image:
    """The street without the leading car (the paper's y0), seen from ``position`` metres
    along it."""
    _check_camera(camera)
    _check_street(street)
    _check_number("position", position, "vmap render_background over several positions")
    check_finite("position", position, "give the follower's travelled distance in metres")
    # A row vector of columns and a column vector of rows: every per-pixel quantity keeps
    # only the axes it depends on (the ground's depth and its textures are per row), and
    # broadcasting fills the image where two meet.
    u = jnp.arange(camera.width, dtype=jnp.float32)[None, :] + 0.5
    v = jnp.arange(camera.height, dtype=jnp.float32)[:, None] + 0.5
    dx, dy, dz = camera.rays(u, v)
    sky = _sky(street, dx, dy, dz)
    facade, top, ground_cover = _facade(camera, street, position, u, v)
    image = sky * (1.0 - top)[None] + facade * top[None]
    ground = _ground(camera, street, position, u, v)
    image = image * (1.0 - ground_cover)[None] + ground * ground_cover[None]
    image = _draw_boxes(image, *_furniture(camera, street, position))
    # Computed once into memory: XLA's CPU fusion evaluates each output value on its own, so
    # left to fuse into its consumers (the frame, the oracle's reference and background, the
    # error image) the background was shaded again in each. The oracle loop's frame: 2.0-2.2x
    # faster (benchmarks/bench_against_commit.py, the same trajectories to the last bit); the
    # learned loop, whose frame is computed into memory anyway, 0.96-1.35x in three runs.
    return jnp.moveaxis(materialize(image), 0, -1)


# ---------------------------------------------------------------------------------------------
# The camera model


def leader_coverage(camera: Camera, leader: Leader, spacing) -> Float[Array, "P H W"]:
    """Coverage of every part of the car (``scene.LEADER_PARTS`` order), each on its own."""
    spacing = jnp.maximum(spacing, camera.near)
    quads = leader_quads(leader, spacing)
    return jax.vmap(lambda g: quad_coverage(camera, g))(quads.geom)


def _check_camera(camera) -> None:
    check_type("camera", camera, Camera, "a jaxpix.Camera, e.g. jaxpix.Camera()")
    camera.check()


def _check_street(street) -> None:
    check_type("street", street, Street, "a jaxpix.Street (see jaxpix.get_street)")


def _check_leader(leader, none_ok: bool = True) -> None:
    if leader is None and none_ok:
        return
    if not isinstance(leader, Leader):
        raise JaxpixError(
            "leader must be a jaxpix.Leader (jaxpix.get_leader('red'))"
            f"{' or None' if none_ok else ''}, got {type(leader).__name__}"
        )
    leader.check()


def _check_number(name: str, x, fix: str) -> None:
    if np.ndim(x) != 0:  # static: holds under jit, where a vmapped value is one number too
        raise JaxpixError(f"{name} must be one number, got shape {np.shape(x)}; {fix}")


def _check(camera, street, leader, spacing, position):
    _check_camera(camera)
    _check_leader(leader)
    _check_street(street)
    _check_number("position", position, "vmap render over several positions")
    if leader is not None:  # without a car the spacing is unused (None, from the CLI's "none")
        _check_number("spacing", spacing, "vmap render over several spacings")
        check_range(
            "spacing",
            spacing,
            0.0,
            lo_open=True,
            fix="give the distance to the leader's rear in metres, or leader=None for no car",
        )
    check_finite("position", position, "give the follower's travelled distance in metres")


def draw_leader(
    camera: Camera, leader: Leader, spacing, background: Image
) -> tuple[Image, Float[Array, "H W"]]:
    """The car at ``spacing`` drawn over a rendered ``background``: ``(image, silhouette)``.
    One background serves several spacings (the camera image and the oracle reference at the
    same position differ only by where the car is)."""
    _check_camera(camera)
    _check_leader(leader, none_ok=False)
    _check_number("spacing", spacing, "vmap draw_leader over several spacings")
    check_range("spacing", spacing, 0.0, lo_open=True, fix="give the distance to the leader's "
                "rear in metres")  # fmt: skip
    if np.shape(background) != camera.shape:
        raise JaxpixError(
            f"background must be the camera's image, shape {camera.shape}, got "
            f"{np.shape(background)}; render it with render_background(camera, street)"
        )
    bg = concrete(background)  # a margin: the renderer's own sums may pass 1 by a rounding
    if bg is not None and bg.size and not (bg.min() >= -1e-3 and bg.max() <= 1.0 + 1e-3):
        raise JaxpixError(
            f"background must hold RGB values in [0, 1], got [{bg.min():g}, {bg.max():g}]; "
            "give an image as render_background makes it (not 0-255)"
        )
    return _draw_leader(camera, leader, spacing, background)


def _draw_leader(camera, leader, spacing, background):
    """``draw_leader`` without its checks, for a background this module just rendered (the
    checks would copy it to the host in an eager call)."""
    quads = leader_quads(leader, jnp.maximum(spacing, camera.near))
    stack = jax.vmap(lambda g: quad_coverage(camera, g))(quads.geom)
    # one split, not an index per use: the reverse pass of each index was a pad to the whole
    # (P, H, W) stack, 16 of them summed per frame; a split's is one concatenation
    cover = [c[0] for c in jnp.split(stack, stack.shape[0])]
    # The layers are static and few: an unrolled "over" that XLA fuses, instead of segment
    # sums and a scan over layers (0.6-1.0 ms against 0.06 ms per 64 x 64 frame, vmapped).
    # Parts of one layer add their coverage and mix their colours by coverage; a one-part
    # layer keeps its single colour. "Over" is associative: the car alone gives a
    # premultiplied colour P and a transmittance T, and the image is background * T + P.
    shape, dtype = stack.shape[1:], stack.dtype
    paint_all = jnp.zeros(shape + (3,), dtype)
    trans = jnp.ones(shape, dtype)
    keep = jnp.ones(shape, dtype)  # 1 - silhouette so far
    for layer in range(LEADER_LAYERS[-1] + 1):
        parts = [p for p, lay in enumerate(LEADER_LAYERS) if lay == layer]
        a = sum(cover[p] for p in parts)
        if len(parts) == 1:
            colour = quads.colour[parts[0]]
        else:
            paint = sum(cover[p][..., None] * quads.colour[p] for p in parts)
            colour = paint / jnp.maximum(a, 1e-6)[..., None]
        a = jnp.minimum(a, 1.0)
        opacity = jnp.max(jnp.stack([quads.opacity[p] for p in parts]))
        solid = jnp.max(jnp.stack([quads.solid[p] for p in parts]))
        paint_all = paint_all * (1.0 - a * opacity)[..., None] + (a * opacity)[..., None] * colour
        trans = trans * (1.0 - a * opacity)
        keep = keep * (1.0 - a * solid)
    silhouette = 1.0 - keep
    image = background * trans[..., None] + paint_all
    return jnp.clip(image, 0.0, 1.0), silhouette


def render_layers(
    camera: Camera, street: Street, leader: Leader | None, spacing, position=0.0
) -> tuple[Image, Image, Float[Array, "H W"]]:
    """``(image, background, alpha)``: the camera image, the same view without the car, and the
    car's silhouette coverage in [0, 1] (its shadow excluded). See ``render``."""
    _check(camera, street, leader, spacing, position)
    background = render_background(camera, street, position)
    if leader is None:
        return background, background, jnp.zeros(background.shape[:2], background.dtype)
    image, silhouette = _draw_leader(camera, leader, spacing, background)  # checked by _check
    return image, background, silhouette


def render(camera: Camera, street: Street, leader: Leader | None, spacing, position=0.0) -> Image:
    """The follower's camera image: I_Cam(spacing, leader, street) at ``position``.

    Args:
      camera: the pinhole camera (sizes static).
      street: background parameters Omega (``get_street``).
      leader: the car, Theta (``get_leader``); ``None`` renders the background only (y0).
      spacing: metres from the camera to the leader's rear face. Outside jit it must be
        finite and > 0; inside jit values below ``camera.near`` are clamped to it (the car then
        stops growing, and the gradient with respect to spacing is zero).
      position: metres the follower has travelled along the street; the background (lane
        dashes, facades, posts) moves past as it grows, continuously.

    Returns:
      ``(H, W, 3)`` image, RGB in [0, 1]. Jittable; vmappable over spacing, position, street,
      leader and camera leaves; differentiable with respect to all of them.
    """
    return render_layers(camera, street, leader, spacing, position)[0]


_MOVED = {"composite": "removed (it had no users)"}


def __getattr__(name: str):  # names that moved, with where they went
    if name in _MOVED:
        raise AttributeError(f"{__name__}.{name} is gone: {_MOVED[name]}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
