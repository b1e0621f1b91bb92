"""The camera model: geometry, antialiasing, gradients, the moving background, batching."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpix as jp
from jaxpix import renderer, scene

CAM = jp.Camera(width=48, height=40)  # not square on purpose
RED = jp.get_leader("red")


@pytest.fixture(scope="module")
def street():
    return jp.get_street("downtown")


@pytest.fixture(scope="module")
def render():
    return jax.jit(jp.render)


def _pinhole(camera, x, y, z):
    """Independent pinhole projection (pitch 0), numpy."""
    f = (camera.width / 2) / np.tan(np.deg2rad(float(camera.fov_deg)) / 2)
    return camera.width / 2 + f * x / z, camera.height / 2 - f * (y - camera.mount_height) / z


# Big enough that the car at 50 m still spans two pixel rows, so that some row (and column)
# of its silhouette is fully covered and a row sum is its extent.
@pytest.mark.parametrize(
    "camera", [jp.Camera(width=320, height=240), jp.Camera(width=256, height=200, fov_deg=70.0)]
)
def test_pinhole_extents(camera):
    f = (camera.width / 2) / np.tan(np.deg2rad(float(camera.fov_deg)) / 2)
    parts = jax.jit(renderer.leader_coverage)
    w, h, l = float(RED.width), float(RED.height), float(RED.length)
    render = jax.jit(renderer.render_layers)
    street = jp.get_street("downtown")
    for s in np.linspace(5.0, 50.0, 10):
        cov = np.asarray(parts(camera, RED, s))
        union = np.asarray(render(camera, street, RED, s)[2])
        # As wide as the rear face, a rectangle facing the camera: f * W / s pixels.
        assert abs(union.sum(1).max() - f * w / s) < 0.5, s
        # Down the centre: from the bumper's lower edge (0.12 H) to the farther of the roof's
        # rear edge and the boot lid's far edge, projected independently.
        _, v_bottom = _pinhole(camera, 0.0, 0.12 * h, s)
        v_top = min(
            _pinhole(camera, 0.0, 0.58 * h, s + l)[1], _pinhole(camera, 0.0, h, s + 0.72 * l)[1]
        )
        centre = union[:, camera.width // 2 - 1 : camera.width // 2 + 1].sum(0).max()
        assert abs(centre - (v_bottom - v_top)) < 0.5, s
        # The rear face alone: f * (0.58 - 0.12) H / s tall where the silhouette is that face.
        rear = cov[scene.LEADER_PARTS.index("body_rear")]
        assert abs(rear.sum(0).max() - f * 0.46 * h / s) < 0.5, s


def test_quad_coverage_is_exact_area():
    rng = np.random.default_rng(0)
    cam = jp.Camera(width=32, height=24)
    f = float(cam.focal_px())
    for _ in range(20):
        z = rng.uniform(3.0, 30.0)
        x0, x1 = np.sort(rng.uniform(-0.4, 0.4, 2) * z)
        y0, y1 = np.sort(rng.uniform(2.4 - 0.3 * z, 2.4 + 0.3 * z, 2))
        geom = jnp.array([x0, x1, y0, z, x0, x1, y1, z], jnp.float32)
        cov = np.asarray(renderer.quad_coverage(cam, geom))
        area = (f * (x1 - x0) / z) * (f * (y1 - y0) / z)
        assert cov.min() >= 0 and cov.max() <= 1 + 1e-6
        np.testing.assert_allclose(cov.sum(), area, rtol=1e-4, atol=1e-3)


def test_row_spans_derivatives_match_autodiff_of_the_plain_form():
    # the coverage's written-out JVP (and the VJP JAX transposes from it) against JAX's own
    # derivatives of the same formula, at random rows that start and end inside, outside and
    # across pixels
    def plain(cov_v, left, right, cols):
        return cov_v[:, None] * jnp.maximum(
            jnp.minimum(right[:, None], cols + 1.0) - jnp.maximum(left[:, None], cols), 0.0
        )

    rng = np.random.default_rng(5)
    cols = jnp.arange(12, dtype=jnp.float32)
    cov_v = jnp.asarray(rng.uniform(0, 1, 9), jnp.float32)
    left = jnp.asarray(rng.uniform(-3, 10, 9), jnp.float32)
    right = left + jnp.asarray(rng.uniform(0, 6, 9), jnp.float32)
    args = (cov_v, left, right)
    tangents = tuple(jnp.asarray(rng.normal(size=9), jnp.float32) for _ in range(3))
    fast = lambda *a: renderer._row_spans(*a, 12)  # noqa: E731
    ref = lambda *a: plain(*a, cols)  # noqa: E731
    np.testing.assert_array_equal(fast(*args), ref(*args))
    np.testing.assert_allclose(jax.jvp(fast, args, tangents)[1], jax.jvp(ref, args, tangents)[1],
                               rtol=1e-6, atol=1e-6)  # fmt: skip
    g = jnp.asarray(rng.normal(size=(9, 12)), jnp.float32)
    for a, b in zip(jax.vjp(fast, *args)[1](g), jax.vjp(ref, *args)[1](g), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    # edges exactly on pixel boundaries (where max and min tie): a row inside the
    # image covers right - left columns, so its sum moves by cov_v (d right - d left)
    edges = (jnp.array([2.0, 3.0, 4.5, 5.0]), jnp.array([7.0, 8.0, 9.0, 5.5]))
    v = jnp.array([0.5, 1.0, 0.25, 1.0])
    d_v, d_l, d_r = jnp.array([0.3, -0.2, 0.1, 0.0]), jnp.ones(4) * 0.7, jnp.ones(4) * -1.3
    row_sum = lambda *a: jnp.sum(renderer._row_spans(*a, 12), axis=1)  # noqa: E731
    _, d_sum = jax.jvp(row_sum, (v, *edges), (d_v, d_l, d_r))
    want = d_v * (edges[1] - edges[0]) + v * (d_r - d_l)
    np.testing.assert_allclose(d_sum, want, rtol=1e-6, atol=1e-6)


def test_pulse_matches_brute_force_average():
    rng = np.random.default_rng(1)
    for _ in range(50):
        period = rng.uniform(0.5, 5.0)
        length = rng.uniform(0.0, period)
        offset = rng.uniform(-5, 5)
        z, w = rng.uniform(-20, 20), rng.uniform(0.01, 12.0)
        got = float(renderer._pulse(z, w, period, offset, length))
        zs = np.linspace(z - w / 2, z + w / 2, 200001)
        want = np.mean(np.mod(zs - offset, period) < length)
        assert abs(got - want) < 1e-3


def test_blocks_match_brute_force_average():
    rng = np.random.default_rng(2)
    table = jnp.asarray(rng.uniform(0, 1, (2, scene.N_BLOCKS, 2)), jnp.float32)
    length, offset = 7.0, 3.0
    for _ in range(30):
        z, w, side = rng.uniform(-100, 300), rng.uniform(0.05, 120.0), int(rng.integers(2))
        left = jnp.asarray(side == 0)
        got = np.asarray(
            renderer._blocks(jnp.float32(z), jnp.float32(w), offset, length, table, left)
        )
        zs = np.linspace(z - w / 2, z + w / 2, 100001)
        k = np.floor((zs - offset) / length).astype(int) % scene.N_BLOCKS
        want = np.asarray(table)[side, k].mean(0)
        np.testing.assert_allclose(got, want, atol=2e-3)


def test_image_format(street, render):
    img = render(CAM, street, RED, 12.0, 3.0)
    assert img.shape == (40, 48, 3) and img.dtype == jnp.float32
    assert float(img.min()) >= 0.0 and float(img.max()) <= 1.0
    assert np.isfinite(np.asarray(img)).all()


def _weighted(weights, spacing, position, leader, street):
    return jnp.sum(weights * jp.render(CAM, street, leader, spacing, position))


_weighted_value = jax.jit(_weighted)
_weighted_grad = jax.jit(jax.grad(_weighted, argnums=(1, 2, 3)))


def test_gradient_wrt_spacing_matches_finite_differences(street):
    with jax.enable_x64(True):
        projection = jax.random.uniform(jax.random.key(0), CAM.shape, jnp.float64)
        for name, weights in (
            ("sum", jnp.ones(CAM.shape, jnp.float64)),
            ("projection", projection),
        ):
            for spacing in (5.0, 8.0, 13.0, 21.0, 34.0, 50.0):
                s, p, h = jnp.float64(spacing), jnp.float64(2.0), 1e-4
                g = float(_weighted_grad(weights, s, p, RED, street)[0])
                hi = _weighted_value(weights, s + h, p, RED, street)
                lo = _weighted_value(weights, s - h, p, RED, street)
                fd = float((hi - lo) / (2 * h))
                assert abs(fd) > 1e-3  # the image does depend on spacing
                assert abs(g - fd) <= 0.02 * abs(fd), (name, spacing, g, fd)


def test_gradients_wrt_position_and_leader(street):
    with jax.enable_x64(True):
        weights = jax.random.uniform(jax.random.key(1), CAM.shape, jnp.float64)
        s, p, h = jnp.float64(7.0), jnp.float64(3.0), 1e-4
        _, g_pos, g_leader = _weighted_grad(weights, s, p, RED, street)
        hi = _weighted_value(weights, s, p + h, RED, street)
        lo = _weighted_value(weights, s, p - h, RED, street)
        fd = float((hi - lo) / (2 * h))
        assert abs(fd) > 1e-3
        assert abs(float(g_pos) - fd) <= 0.02 * abs(fd)
    for leaf in jax.tree_util.tree_leaves(g_leader):
        assert np.all(np.isfinite(np.asarray(leaf))) and np.any(np.asarray(leaf) != 0)


def test_continuity_in_spacing_and_position(street, render):
    for which in ("spacing", "position"):
        changes = []
        for h in (1.0, 1e-1, 1e-2, 1e-3):
            a = render(CAM, street, RED, 11.3, 4.7)
            b = (
                render(CAM, street, RED, 11.3 + h, 4.7)
                if which == "spacing"
                else render(CAM, street, RED, 11.3, 4.7 + h)
            )
            changes.append(float(jnp.abs(a - b).sum()))
        assert changes[0] > 0.5, which  # the image does move
        # L1 change goes to zero with h, at least linearly (Lipschitz)
        for h, c in zip((1.0, 1e-1, 1e-2, 1e-3), changes, strict=True):
            assert c <= 2 * changes[0] * h + 1e-3, (which, h, c, changes)


def test_frozen_background(street, render):
    a, b = render(CAM, street, RED, 8.0, 5.0), render(CAM, street, RED, 25.0, 5.0)
    parts = jax.jit(renderer.leader_coverage)
    away = (parts(CAM, RED, 8.0).sum(0) == 0) & (parts(CAM, RED, 25.0).sum(0) == 0)
    assert float(away.mean()) > 0.8
    np.testing.assert_array_equal(np.asarray(a)[away], np.asarray(b)[away])
    background = jax.jit(jp.render_background)
    bg0 = background(CAM, street, 5.0)
    # (another compiled graph: equal up to float rounding)
    np.testing.assert_allclose(np.asarray(bg0)[away], np.asarray(a)[away], atol=1e-5)
    # ... while the background itself moves with the camera
    bg1 = background(CAM, street, 12.0)
    assert float(jnp.abs(bg0 - bg1).mean()) > 0.01


def test_background_only_equals_render_without_leader(street, render):
    np.testing.assert_allclose(
        np.asarray(render(CAM, street, None, None, 3.0)),
        np.asarray(jax.jit(jp.render_background)(CAM, street, 3.0)),
        atol=1e-5,
    )


def test_vmap_equals_loop():
    streets = [jp.get_street(n) for n in ("downtown", "dusk", 1234)]
    spacings = jnp.array([6.0, 17.0, 41.0])
    positions = jnp.array([0.0, 33.0, 250.0])
    batched = jax.jit(jax.vmap(jp.render, in_axes=(None, 0, None, 0, 0)))(
        CAM, jp.stack(streets), RED, spacings, positions
    )
    for i, st in enumerate(streets):
        single = jax.jit(jp.render)(CAM, st, RED, spacings[i], positions[i])
        # equal up to float32 rounding of the street coordinate 250 m down the road
        np.testing.assert_allclose(batched[i], single, atol=1e-3)
    leaders = jp.stack([jp.get_leader(c) for c in ("red", "blue", "white")])
    over_leaders = jax.jit(jax.vmap(jp.render, in_axes=(None, None, 0, None, None)))(
        CAM, streets[0], leaders, 10.0, 0.0
    )
    single = jax.jit(jp.render)(CAM, streets[0], jp.get_leader("blue"), 10.0)
    np.testing.assert_allclose(over_leaders[1], single, atol=1e-4)


def test_near_limit_is_clamped_inside_jit(street, render):
    close = render(CAM, street, RED, 0.05, 0.0)
    at_near = render(CAM, street, RED, CAM.near, 0.0)
    assert np.isfinite(np.asarray(close)).all()
    np.testing.assert_array_equal(np.asarray(close), np.asarray(at_near))
    g = jax.grad(lambda s: render(CAM, street, RED, s, 0.0).sum())(0.05)
    assert float(g) == 0.0


def test_streets_are_distinct_and_split():
    assert len(jp.STREETS) >= 8
    assert set(jp.TRAIN_STREETS).isdisjoint(jp.HELDOUT_STREETS)
    assert len(jp.TRAIN_STREETS) == 4 and len(jp.HELDOUT_STREETS) == 4
    assert {"red", "blue"} <= set(jp.LEADER_COLOURS)
    background = jax.jit(jp.render_background)
    views = [np.asarray(background(CAM, jp.get_street(n), 0.0)) for n in jp.STREETS]
    for i in range(len(views)):
        for j in range(i):
            assert np.abs(views[i] - views[j]).mean() > 0.03, (i, j)


_STREET_HASH = (
    "import hashlib, jax, numpy as np, jaxpix as jp; print(hashlib.sha256(b''.join("
    "np.asarray(a).tobytes() for a in jax.tree.leaves(jp.make_street(77)))).hexdigest())"
)


def test_a_street_seed_gives_the_same_street_in_another_process():
    import hashlib
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONHASHSEED": "12345"}  # another string-hash seed, too
    out = subprocess.run([sys.executable, "-c", _STREET_HASH], capture_output=True, text=True,
                         timeout=300, env=env)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    leaves = jax.tree.leaves(jp.make_street(77))
    here = hashlib.sha256(b"".join(np.asarray(a).tobytes() for a in leaves)).hexdigest()
    assert out.stdout.strip() == here
    assert not np.array_equal(jp.make_street(78).block_colour, jp.make_street(77).block_colour)


def test_pitch_keeps_image_valid(street):
    cam = jp.Camera(width=32, height=24, pitch_deg=8.0)
    render = jax.jit(jp.render)
    img = render(cam, street, RED, 9.0, 1.0)
    assert np.isfinite(np.asarray(img)).all()
    level = render(jp.Camera(width=32, height=24), street, RED, 9.0, 1.0)
    # looking down shows more road and less sky: count the pixels near each colour
    img, level = np.asarray(img), np.asarray(level)

    def near(im, c):  # the fraction of pixels within 0.06 of colour c
        return float(np.mean(np.linalg.norm(im - np.asarray(c), axis=-1) < 0.06))

    def sky(im):  # the fraction of blue-dominated pixels
        return float(np.mean(im[..., 2] > im[..., 0] + 0.05))

    assert near(img, street.road_colour) > near(level, street.road_colour) + 0.03
    assert sky(img) < sky(level)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda s: jp.render(CAM, s, RED, 0.0), "spacing"),
        (lambda s: jp.render(CAM, s, RED, -3.0), "spacing"),
        (lambda s: jp.render(CAM, s, RED, float("nan")), "spacing"),
        (lambda s: jp.render(CAM, s, RED, 5.0, float("inf")), "position"),
        (lambda s: jp.Camera(width=0, height=10), "width"),
        (lambda s: jp.Camera(width=10, height=-2), "height"),
        (lambda s: jp.render(jp.Camera(fov_deg=180.0), s, RED, 5.0), "fov"),
        (lambda s: jp.render(jp.Camera(fov_deg=0.0), s, RED, 5.0), "fov"),
        (lambda s: jp.get_street("atlantis"), "unknown street"),
        (lambda s: jp.get_street(-5), "street seed must be a whole number >= 0"),
        (lambda s: jp.get_street("-5"), "street seed must be a whole number >= 0"),
        (lambda s: jp.get_leader("mauve"), "unknown leader colour"),
        (lambda s: jp.render(CAM, s, jp.Leader(colour=(2.0, 0, 0)), 5.0), "colour"),
    ],
)
def test_bad_input_is_one_line_error(street, call, match):
    with pytest.raises(jp.JaxpixError, match=match) as info:
        call(street)
    assert "\n" not in str(info.value)


def _blocks_of(fast_blocks):
    """The fast ``_blocks`` under the reference's conventions (an integer side per pixel,
    channels last)."""
    return lambda z, w, offset, length, table, side: jnp.moveaxis(
        fast_blocks(z, w, offset, length, table, side == 0), 0, -1
    )


def test_summed_facade_blocks_equal_the_gathered_ones_to_their_rounding():
    import reference_renderer as plain

    rng = np.random.default_rng(4)
    table = jnp.asarray(rng.uniform(0, 1, (2, scene.N_BLOCKS, 4)), jnp.float32)
    length, offset = 11.0, 2.5
    z = jnp.asarray(rng.uniform(-500, 3000, 2000), jnp.float32)
    w = jnp.asarray(10.0 ** rng.uniform(-2, 2, 2000), jnp.float32)
    side = jnp.asarray(rng.integers(0, 2, 2000))
    got = renderer._blocks(z, w, offset, length, table, side == 0).T
    want = plain._blocks(z, w, offset, length, table, side)
    # each form rounds the integral of the table (values <= 1) at |z| / length blocks, about
    # 300 here, to float32, and the difference is divided by the footprint w / length
    scale = 300 * np.finfo(np.float32).eps * length / np.asarray(w)[:, None]
    assert np.all(np.abs(np.asarray(got) - np.asarray(want)) <= 8 * scale + 1e-6)


def _car_both_ways(gradients: bool):
    import reference_renderer as plain

    cam = jp.Camera(width=40, height=32)
    bg = jax.jit(renderer.render_background)(cam, jp.get_street("harbour"), 12.0)
    leader = jp.get_leader("blue")
    spacings = jnp.asarray([4.0, 9.0, 25.0])

    def both(draw):
        if not gradients:
            return jax.vmap(lambda s: draw(cam, leader, s, bg))(spacings)

        def loss(s, colour):
            image, sil = draw(cam, leader.replace(colour=colour), s, bg)
            return jnp.sum(image * jnp.linspace(0.0, 1.0, 3)) + jnp.sum(sil)

        return jax.vmap(jax.grad(loss, (0, 1)), (0, None))(spacings, leader.colour)

    return bg, *jax.jit(lambda: (both(renderer.draw_leader), both(plain.draw_leader)))()


def test_the_car_equals_its_plain_layer_by_layer_reference():
    """``draw_leader``'s unrolled, premultiplied "over" (issue 15) against the plain one in
    tests/reference_renderer.py: the same image (body, windows, lights, shadow) and
    silhouette."""
    bg, got, want = _car_both_ways(gradients=False)
    np.testing.assert_allclose(got[0], want[0], atol=1e-6)
    np.testing.assert_allclose(got[1], want[1], atol=1e-6)
    assert float(jnp.abs(got[0] - bg).max(axis=(1, 2, 3)).min()) > 0.1  # the car is in view


@pytest.mark.slow
def test_the_car_has_the_gradients_of_its_plain_reference():
    """... and the same gradients in the spacing and the leader's colour."""
    _, g_fast, g_plain = _car_both_ways(gradients=True)
    for a, b in zip(g_fast, g_plain, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)
    assert np.all(np.abs(np.asarray(g_fast[0])) > 0)


def test_channel_first_background_equals_its_plain_channel_last_reference():
    """For speed (issue 15) the background's colour arithmetic runs on (3, H, W) planes,
    quantities that depend on the row or the column alone keep that shape (the ground's
    textures are per row), and each facade block's share is summed rather than gathered from
    a cumulative table. The plain form, kept in tests/reference_renderer.py, gives the same
    images and the same gradients (position, and street colours and geometry)."""
    import reference_renderer as plain

    # three streets, each seen by a level and a pitched camera, in one batch
    names = ("downtown", "harbour", "dusk") * 2
    streets = jp.stack([jp.get_street(n) for n in names])
    positions = jnp.asarray([0.0, 77.7, 431.2] * 2)
    pitched = jp.Camera(width=48, height=40, pitch_deg=7.0)
    cams = jp.stack([CAM] * 3 + [pitched] * 3)
    # a fresh function per call, so that no trace is shared across the patch below
    batch = lambda fn: jax.jit(jax.vmap(lambda *a: fn(*a)))  # noqa: E731
    fast = batch(renderer.render_background)(cams, streets, positions)
    # With the reference's facade blocks the rest is the same arithmetic, to float32
    # rounding; the two block forms are compared on their own above.
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(plain, "_blocks", _blocks_of(renderer._blocks))
        want = batch(plain.render_background)(cams, streets, positions)
        np.testing.assert_allclose(fast, want, atol=5e-6)
    # and with its own: 1e-4 (1/40 of a grey level), the two roundings of a block's share
    # divided by the pixel's footprint
    slow = batch(plain.render_background)(cams, streets, positions)
    np.testing.assert_allclose(fast, slow, atol=1e-4)
    w = jax.random.uniform(jax.random.key(0), (40, 48, 3))

    def loss(fn):
        def f(s, p):
            return jnp.sum(w * fn(CAM, s, p))

        return jax.jit(jax.grad(f, argnums=(0, 1)))

    s0 = jp.get_street("harbour")
    (gs_f, gp_f), (gs_p, gp_p) = (
        loss(renderer.render_background)(s0, 55.5),
        loss(plain.render_background)(s0, 55.5),
    )
    np.testing.assert_allclose(gp_f, gp_p, rtol=1e-4, atol=1e-4)
    for name in ("road_colour", "block_colour", "facade_x", "haze_colour", "line_colour"):
        a, b = np.asarray(getattr(gs_f, name)), np.asarray(getattr(gs_p, name))
        assert np.abs(b).max() > 0, name  # the gradient is not trivially zero
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4 * np.abs(b).max(), err_msg=name)
