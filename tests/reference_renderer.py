"""The renderer's background in its plain form: the reference that ``jaxpix.renderer`` must
equal (outputs and gradients).

A copy of the functions that ``jaxpix.renderer`` rewrote for speed: channel-last colour
arithmetic (the renderer uses (3, H, W) planes), full (H, W) pixel grids (the renderer keeps
per-row and per-column quantities in their own shapes), facade blocks gathered from a
cumulative table (the renderer sums each block's share), lane lines and furniture as einsums.
The geometry and the box-filter primitives are shared.
"""

import jax
import jax.numpy as jnp

from jaxpix.renderer import (
    _above_line,
    _facade_hit,
    _footprint,
    _furniture,
    _ground_hit,
    _pulse,
    _stripe,
)


def _sky(street, dx, dy, dz):
    elev = dy / jnp.sqrt(dx**2 + dy**2 + dz**2)
    t = jnp.clip(elev * 2.0, 0.0, 1.0)[..., None]
    return street.sky_horizon * (1.0 - t) + street.sky_top * t


def _haze(colour, street, distance):
    k = (1.0 - jnp.exp(-distance / street.haze_distance))[..., None]
    return colour * (1.0 - k) + street.haze_colour * k


def _ground(camera, street, position, u, v):
    x, z, t = _ground_hit(camera, u, v)
    wx, wz = _footprint(lambda uu, vv: _ground_hit(camera, uu, vv)[:2], u, v)
    zw = z + position
    rl, rr, cw, sw = street.road_left, street.road_right, street.curb_width, street.sidewalk_width
    w_road = _stripe(x, wx, rl, rr)
    w_curb = _stripe(x, wx, rl - cw, rl) + _stripe(x, wx, rr, rr + cw)
    w_side = _stripe(x, wx, rl - cw - sw, rl - cw) + _stripe(x, wx, rr + cw, rr + cw + sw)
    w_verge = jnp.clip(1.0 - w_road - w_curb - w_side, 0.0, 1.0)
    # Asphalt patches and paving joints give the ground texture that moves past the camera.
    patches = _pulse(zw, wz, 7.3, 0.0, 2.1) * _stripe(x, wx, rl, rr)
    road = street.road_colour * (1.0 - 0.07 * patches)[..., None]
    lines = jax.vmap(
        lambda lx, lw, dash, per: (
            _stripe(x, wx, lx - lw / 2, lx + lw / 2) * _pulse(zw, wz, per, 0.0, dash)
        )
    )(street.line_x, street.line_width, street.line_dash, street.line_period)
    paint = jnp.sum(lines[..., None] * street.line_colour[:, None, None, :], axis=0)
    road = road * (1.0 - jnp.sum(lines, 0))[..., None] + paint
    joints = _pulse(zw, wz, street.tile_period, 0.0, 0.05)
    side = street.sidewalk_colour * (1.0 - 0.3 * joints)[..., None]
    colour = (
        w_road[..., None] * road
        + w_curb[..., None] * street.curb_colour
        + w_side[..., None] * side
        + w_verge[..., None] * street.verge_colour
    )
    dist = t * jnp.sqrt(sum(c**2 for c in camera.rays(u, v)))
    return _haze(colour, street, dist)


def _facade(camera, street, position, u, v):
    """Colour of the facade each pixel's ray meets, its coverage (facade rather than sky) and
    the coverage of the ground in front of it."""
    y, z, t, left = _facade_hit(camera, street, u, v)
    wall_x = jnp.where(left, -street.facade_x[0], street.facade_x[1])
    wy, wz = _footprint(lambda uu, vv: _facade_hit(camera, street, uu, vv)[:2], u, v)
    zw = z + position
    offset = jnp.where(left, street.block_offset[0], street.block_offset[1])
    # Each side's blocks, with colour and height, box-filtered over the footprint: (H, W, 4).
    table = jnp.concatenate([street.block_colour, street.block_height[..., None]], axis=-1)
    attrs = _blocks(zw, wz, offset, street.block_length, table, jnp.where(left, 0, 1))
    base, height = attrs[..., :3], attrs[..., 3]
    top = jnp.clip(0.5 - _above_line(camera, u, v, wall_x, height), 0.0, 1.0)
    allowed = _stripe(y, wy, street.ground_floor, height - 1.2)
    win = (
        _pulse(zw, wz, street.window_period, offset, street.window_width)
        * _pulse(y, wy, street.floor_height, street.ground_floor, street.window_height)
        * allowed
    )
    gap = _pulse(zw, wz, street.block_length, offset - 0.25, 0.5)
    colour = base * (1.0 - win)[..., None] + street.window_colour * win[..., None]
    colour = colour * (1.0 - 0.45 * gap)[..., None]
    dist = t * jnp.sqrt(sum(c**2 for c in camera.rays(u, v)))
    ground = 1.0 - jnp.clip(0.5 + _above_line(camera, u, v, wall_x, 0.0), 0.0, 1.0)
    return _haze(colour, street, dist), top, ground


def _blocks(z, w, offset, length, table, side):
    """Box filter over [z - w/2, z + w/2] of the piecewise-constant attribute that takes value
    ``table[side, k]`` on block k = floor((z - offset) / length) mod N. Exact for any footprint
    (an integral of a periodic step function, differenced), continuous in z. ``table`` is
    (2, N, C) and ``side`` selects the row per pixel; returns (..., C)."""
    n_blocks = table.shape[1]
    cum = jnp.concatenate([jnp.zeros_like(table[:, :1]), jnp.cumsum(table, axis=1)], axis=1)
    total = cum[:, -1]  # (2, C)

    def integral(zz):  # in units of block lengths, up to the cycle count
        q = (zz - offset) / length
        n = jnp.floor(q)
        cycle = jnp.floor(n / n_blocks)
        k = (n - cycle * n_blocks).astype(jnp.int32)
        part = cum[side, k] + table[side, k] * (q - n)[..., None]
        return cycle, part

    c_hi, p_hi = integral(z + w / 2)
    c_lo, p_lo = integral(z - w / 2)
    # Differencing the cycle counts first keeps float32 exact far down the street.
    return ((c_hi - c_lo)[..., None] * total[side] + p_hi - p_lo) * (length / w)[..., None]


def _draw_boxes(image, rows, cols, weight, colour):
    """Draw separable layers that overlap only where they share a colour (posts touch only
    their own arm, crowns are built of overlapping boxes): coverage adds up (clipped to 1) and
    colours mix by coverage. Small matrix products instead of ~100 full-image layers."""
    wrows = rows * weight[:, None]
    alpha = wrows.T @ cols  # (H, W): sum_k weight_k row_k col_k
    paint = jnp.einsum("kh,kw,kc->hwc", wrows, cols, colour)
    mean = paint / jnp.maximum(alpha, 1e-6)[..., None]
    a = jnp.clip(alpha, 0.0, 1.0)[..., None]
    return image * (1.0 - a) + mean * a


def render_background(camera, street, position=0.0):
    """The street without the leading car (the paper's y0), seen from ``position`` metres
    along it."""
    u, v = camera.pixel_centres()
    dx, dy, dz = camera.rays(u, v)
    sky = _sky(street, dx, dy, dz)
    facade, top, ground_cover = _facade(camera, street, position, u, v)
    image = sky * (1.0 - top)[..., None] + facade * top[..., None]
    ground = _ground(camera, street, position, u, v)
    image = image * (1.0 - ground_cover)[..., None] + ground * ground_cover[..., None]
    return _draw_boxes(image, *_furniture(camera, street, position))


# ---------------------------------------------------------------------------------------------
# The camera model


def draw_leader(camera, leader, spacing, background):
    """The car drawn over ``background`` in its plain form: layer by layer, back to front,
    each layer's parts mixed by coverage and laid "over" the image so far (the renderer
    folds the layers into one premultiplied colour and a transmittance instead)."""
    from jaxpix.renderer import quad_coverage
    from jaxpix.scene import LEADER_LAYERS, leader_quads

    quads = leader_quads(leader, jnp.maximum(spacing, camera.near))
    cover = [quad_coverage(camera, quads.geom[p]) for p in range(len(LEADER_LAYERS))]
    image, keep = background, jnp.ones(background.shape[:2])
    for layer in sorted(set(LEADER_LAYERS)):
        parts = [p for p, lay in enumerate(LEADER_LAYERS) if lay == layer]
        total = sum(cover[p] for p in parts)
        colour = (
            sum(cover[p][..., None] * quads.colour[p] for p in parts)
            / jnp.maximum(total, 1e-6)[..., None]
        )
        a = jnp.minimum(total, 1.0)
        opacity = jnp.max(jnp.asarray([quads.opacity[p] for p in parts]))
        solid = jnp.max(jnp.asarray([quads.solid[p] for p in parts]))
        alpha = (a * opacity)[..., None]
        image = image * (1.0 - alpha) + alpha * colour
        keep = keep * (1.0 - a * solid)
    return jnp.clip(image, 0.0, 1.0), 1.0 - keep
