"""The synthesizer network's linear maps and the sampler, against plain references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpix as jp
from jaxpix import layers
from jaxpix import synthesizer as syn


def _deconv_loop(x, w, b):
    """PyTorch ConvTranspose2d(k=4, s=2, p=1) by its definition: out[2i - 1 + k] += x[i] w[k]."""
    n, h, wd, _ = x.shape
    out = np.zeros((n, 2 * h, 2 * wd, w.shape[-1])) + b
    for i in range(h):
        for j in range(wd):
            for ky in range(4):
                for kx in range(4):
                    oy, ox = 2 * i - 1 + ky, 2 * j - 1 + kx
                    if 0 <= oy < 2 * h and 0 <= ox < 2 * wd:
                        out[:, oy, ox] += x[:, i, j] @ w[ky, kx]
    return out


def test_paper_config_has_the_authors_parameter_count():
    assert syn.count_params(syn.SynthConfig.paper()) == 89_496_242


def test_transposed_conv_forms_equal_the_definition():
    rng = np.random.default_rng(0)
    for h in (1, 2, 5):
        x = rng.normal(size=(2, h, h + 1, 3)).astype(np.float32)
        w = rng.normal(size=(4, 4, 3, 4)).astype(np.float32)
        b = rng.normal(size=(4,)).astype(np.float32)
        want = _deconv_loop(x, w, b)
        np.testing.assert_allclose(layers.conv_transpose_plain(x, w, b), want, atol=1e-4)
        np.testing.assert_allclose(layers.conv_transpose_subpixel(x, w, b), want, atol=1e-4)
        np.testing.assert_allclose(layers.conv_transpose_phases(x, w, b), want, atol=1e-4)
        if h == 1:
            np.testing.assert_allclose(
                layers.first_deconv_dense(x[:, :, :1], w, b),
                _deconv_loop(x[:, :, :1], w, b),
                atol=1e-4,
            )


def _same_value_and_gradient(layer, x, w, atol):
    """``layer(x, w, fast, autodiff)``: the fast form's value and gradient (through a
    nonlinear loss) equal the plain XLA form's, and so does its forward-mode form's
    directional derivative (``jax.jvp``; the reverse form refuses forward mode). Where the
    forward-mode form is XLA's own convolution (wide stride-1 layers) that last check
    compares it with itself; the few-channel taps and the strided layers are the cases with a
    form of their own."""
    np.testing.assert_allclose(layer(x, w, True), layer(x, w, False), atol=atol)

    def grad(fast):
        return jax.grad(lambda a, k: jnp.sum(jnp.sin(layer(a, k, fast))), argnums=(0, 1))(x, w)

    for a, b in zip(grad(True), grad(False), strict=True):
        np.testing.assert_allclose(a, b, atol=atol)
    dx, dw = jnp.cos(3.0 * x), jnp.sin(2.0 * w)  # a direction that is not the gradient's
    fwd = lambda a, k: layer(a, k, True, layers.Autodiff.FORWARD)  # noqa: E731
    value, tangent = jax.jvp(fwd, (x, w), (dx, dw))
    ref_value, ref_tangent = jax.jvp(lambda a, k: layer(a, k, False), (x, w), (dx, dw))
    np.testing.assert_allclose(value, ref_value, atol=atol)
    np.testing.assert_allclose(tangent, ref_tangent, atol=10 * atol)
    assert float(jnp.abs(ref_tangent).max()) > 0.1
    with pytest.raises(TypeError, match="custom_vjp"):
        jax.jvp(lambda a, k: layer(a, k, True), (x, w), (dx, dw))


def test_few_channel_conv_equals_xla_conv_with_its_gradient():
    rng = np.random.default_rng(2)
    for stride, k, cin, cout in ((1, 3, 3, 4), (2, 4, 2, 3), (1, 2, 4, 2)):
        x = jnp.asarray(rng.normal(size=(2, 9, 8, cin)), jnp.float32)
        w = jnp.asarray(rng.normal(size=(k, k, cin, cout)), jnp.float32)
        pads = ((1, 0), (1, 1)) if k == 2 else ((1, 1), (1, 1))
        assert cin * cout <= layers.SMALL_CONV  # the fused form is taken
        _same_value_and_gradient(
            lambda a, k, fast, ad="reverse", s=stride, p=pads: layers.conv2d(a, k, s, p, fast, ad),
            x,
            w,
            1e-4,
        )


def test_stride_one_conv_backward_equals_xla_vjp():
    """The forward-layout input gradient (``layers._input_grad``) for wide layers and for few
    channels, square and oblong kernels, the pads the network uses and wider ones (which
    fall back to XLA's VJP)."""
    rng = np.random.default_rng(5)
    cases = [((3, 3), 5, 8, ((1, 1), (1, 1))),  # the phase-stacked transposed layers
             ((2, 2), 6, 4, ((1, 0), (0, 1))),  # a sub-pixel phase
             ((3, 2), 3, 7, ((2, 0), (1, 1))),  # oblong
             ((2, 3), 2, 3, ((0, 1), (2, 2))),  # few channels, a pad wider than the kernel
             ((3, 3), 4, 2, ((1, 1), (1, 1)))]  # the head's shape  # fmt: skip
    for (kh, kw), cin, cout, pads in cases:
        x = jnp.asarray(rng.normal(size=(2, 9, 8, cin)), jnp.float32)
        w = jnp.asarray(rng.normal(size=(kh, kw, cin, cout)), jnp.float32)
        _same_value_and_gradient(
            lambda a, k, fast, ad="reverse", p=pads: layers.conv2d(a, k, 1, p, fast, ad), x, w, 1e-4
        )


def test_kernel_gradient_per_tap_equals_xla_vjp():
    """The per-tap kernel cotangent (``layers._kernel_grad_taps``) against XLA's convolution
    VJP, for the first layer's, a phase-stacked layer's, an oblong and the head's shapes and
    a small image; ``_kernel_grad``, which picks it above its thresholds, too (and XLA's VJP
    below them and for a negative pad, which the per-tap form does not take)."""
    rng = np.random.default_rng(6)
    side = int(np.sqrt(layers.TAPS_GRAD_FROM))
    cases = [((3, 3), 3, 4, side, ((1, 1), (1, 1))),  # the first layer
             ((3, 3), 5, 8, side, ((1, 1), (1, 1))),  # a phase-stacked transposed layer
             ((2, 3), 2, 6, side + 3, ((1, 0), (2, 0))),  # oblong, uneven pads
             ((3, 3), 4, 2, side, ((1, 1), (1, 1))),  # the head: XLA's
             ((3, 3), 4, 4, side // 2, ((1, 1), (1, 1))),  # small: XLA's
             ((3, 3), 3, 4, side, ((1, -1), (1, 1)))]  # a negative pad: XLA's  # fmt: skip
    for (kh, kw), cin, cout, h, pads in cases:
        x = jnp.asarray(rng.normal(size=(2, h, h + 1, cin)), jnp.float32)
        w = jnp.asarray(rng.normal(size=(kh, kw, cin, cout)), jnp.float32)
        y, vjp = jax.vjp(lambda k, x=x, p=pads: layers._xla_conv(x, k, 1, p), w)
        g = jnp.asarray(rng.normal(size=y.shape), jnp.float32)
        want = vjp(g)[0]
        got = layers._kernel_grad(x, g, w, pads)
        assert got.shape == w.shape
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-3)
        if min(min(p) for p in pads) >= 0:
            taps = layers._kernel_grad_taps(x, g, w, pads)
            np.testing.assert_allclose(taps, want, rtol=1e-4, atol=1e-3)
    # through the layer's custom VJP, at the size the per-tap form takes
    x = jnp.asarray(rng.normal(size=(2, side, side, 3)), jnp.float32)
    w = jnp.asarray(rng.normal(size=(3, 3, 3, 4)), jnp.float32)
    pads = ((1, 1), (1, 1))
    _same_value_and_gradient(
        lambda a, k, fast, ad="reverse": layers.conv2d(a, k, 1, pads, fast, ad), x, w, 1e-3
    )


def test_strided_conv_gradient_through_the_fast_transpose():
    rng = np.random.default_rng(3)
    # the sub-pixel and the phase-stacked backward forms; odd and oblong sizes (XLA's form)
    for h, wd in ((4, 4), (16, 16), (32, 32), (5, 5), (7, 7), (6, 10)):
        x = jnp.asarray(rng.normal(size=(2, h, wd, 3)), jnp.float32)
        w = jnp.asarray(rng.normal(size=(4, 4, 3, 5)), jnp.float32)
        _same_value_and_gradient(
            lambda a, k, fast, ad="reverse": layers.conv(a, k, jnp.zeros(5), 2, 1, fast, ad),
            x,
            w,
            2e-4,
        )


def test_dense_bottleneck_equals_the_strided_conv():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(3, 2, 2, 5)).astype(np.float32)
    w = rng.normal(size=(4, 4, 5, 6)).astype(np.float32)
    b = rng.normal(size=(6,)).astype(np.float32)
    np.testing.assert_allclose(
        layers.bottleneck_conv_dense(x, w, b), layers.conv(x, w, b, 2, 1), atol=1e-4
    )


def test_fast_network_equals_plain_network():
    """The fast network against the plain one in value; the synthesizer built for forward
    mode (network and sampler), its directional derivative (image and parameters together)
    against the reverse form's gradient (their custom VJPs) projected on the same direction:
    two independent routes to one number (each layer's forms are checked against the plain
    layer above)."""
    cfg = syn.SynthConfig(size=16, width_mult=0.25)
    img = jax.random.uniform(jax.random.key(0), (2, 16, 16, 3))
    sbar = jnp.array([10.0, 20.0])
    # a random head: the default zero head would make both outputs 0
    params = syn.FlowNet(cfg, zero_head=False).init(jax.random.key(1), img, sbar)
    d_img = jax.random.normal(jax.random.key(2), img.shape)
    keys = iter(jax.random.split(jax.random.key(3), 64))
    d_params = jax.tree.map(lambda a: jax.random.normal(next(keys), a.shape), params)
    cot = jax.random.normal(jax.random.key(4), (2, 16, 16, 3))

    @jax.jit
    def run(params, img, d_params, d_img):
        flow = syn.FlowNet(cfg).apply(params, img, sbar)
        plain = syn.FlowNet(cfg, fast=False).apply(params, img, sbar)
        synth = lambda ad: lambda p, i: syn.Synthesizer(cfg, p, ad).batch(i, sbar)  # noqa: E731
        view, d_view = jax.jvp(synth("forward"), (params, img), (d_params, d_img))
        y, vjp = jax.vjp(synth("reverse"), params, img)
        g_params, g_img = vjp(cot)
        pairs = zip(jax.tree.leaves(g_params), jax.tree.leaves(d_params), strict=True)
        projected = sum(jnp.vdot(g, d) for g, d in pairs) + jnp.vdot(g_img, d_img)
        return flow, plain, view, y, d_view, projected

    flow, plain, view, y, d_view, projected = run(params, img, d_params, d_img)
    assert flow.shape == (2, 16, 16, 2) and float(jnp.abs(flow).max()) <= 1.0
    assert float(jnp.abs(flow).std()) > 1e-3  # a non-trivial flow
    np.testing.assert_allclose(flow, plain, atol=1e-5)
    np.testing.assert_allclose(view, y, atol=1e-5)
    assert float(jnp.abs(d_view).max()) > 1e-2
    np.testing.assert_allclose(projected, jnp.vdot(cot, d_view), rtol=1e-4)
    with pytest.raises(jp.JaxpixError, match="unknown autodiff mode"):
        syn.Synthesizer(cfg, params, "sideways")


def _grid_sample_loop(image, grid):
    """PyTorch grid_sample(bilinear, align_corners=False, zeros), one sample at a time."""
    h, w, c = image.shape
    out = np.zeros(grid.shape[:2] + (c,))
    for a in range(grid.shape[0]):
        for b in range(grid.shape[1]):
            x = ((grid[a, b, 0] + 1) * w - 1) / 2
            y = ((grid[a, b, 1] + 1) * h - 1) / 2
            x0, y0 = int(np.floor(x)), int(np.floor(y))
            for yy in (y0, y0 + 1):
                for xx in (x0, x0 + 1):
                    if 0 <= yy < h and 0 <= xx < w:
                        out[a, b] += (1 - abs(x - xx)) * (1 - abs(y - yy)) * image[yy, xx]
    return out


def test_grid_sample_matches_loop_inside_and_outside():
    rng = np.random.default_rng(2)
    image = rng.uniform(size=(6, 7, 3)).astype(np.float32)
    grid = rng.uniform(-1.6, 1.6, size=(5, 4, 2)).astype(np.float32)  # many samples outside
    np.testing.assert_allclose(
        syn.grid_sample(image, grid), _grid_sample_loop(image, grid), atol=1e-5
    )
    # the identity grid reproduces the image
    np.testing.assert_allclose(syn.warp(image, np.zeros((6, 7, 2), np.float32)), image, atol=1e-6)


def _grid_sample_four_gathers(image, grid):
    """The plain form ``grid_sample`` replaced (issue 15): one gather per corner, clamped
    indices, weights zeroed outside."""
    h, w = image.shape[:2]
    ix = ((grid[..., 0] + 1.0) * w - 1.0) / 2.0
    iy = ((grid[..., 1] + 1.0) * h - 1.0) / 2.0
    x0, y0 = jnp.floor(ix), jnp.floor(iy)
    fx, fy = ix - x0, iy - y0
    out = 0.0
    for dy, wy in ((0, 1.0 - fy), (1, fy)):
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            xi, yi = x0 + dx, y0 + dy
            inside = (xi >= 0) & (xi <= w - 1) & (yi >= 0) & (yi <= h - 1)
            v = image[
                jnp.clip(yi, 0, h - 1).astype(jnp.int32), jnp.clip(xi, 0, w - 1).astype(jnp.int32)
            ]
            out = out + jnp.where(inside, wx * wy, 0.0)[..., None] * v
    return out


def test_packed_sampler_equals_four_gathers_in_values_and_gradients():
    """One gather of packed 2 x 2 neighbourhoods against four corner gathers, with samples
    inside, straddling the border and far outside: same values, same gradients with respect
    to the image and the grid."""
    image = jax.random.uniform(jax.random.key(6), (9, 11, 3))
    grid = jax.random.uniform(jax.random.key(7), (9, 11, 2), minval=-1.8, maxval=1.8)
    np.testing.assert_allclose(
        syn.grid_sample(image, grid), _grid_sample_four_gathers(image, grid), atol=1e-6
    )
    w = jax.random.normal(jax.random.key(8), (9, 11, 3))
    grads = [
        jax.jit(jax.grad(lambda i, g, f=fn: jnp.sum(w * f(i, g)), argnums=(0, 1)))(image, grid)
        for fn in (syn.grid_sample, _grid_sample_four_gathers)
    ]
    assert float(jnp.abs(grads[1][0]).max()) > 0 and float(jnp.abs(grads[1][1]).max()) > 0
    for a, b in zip(grads[0], grads[1], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    # forward mode (the corner mix without its custom VJP) against the four gathers' jvp
    d_img = jax.random.normal(jax.random.key(11), image.shape)
    d_grid = jax.random.normal(jax.random.key(12), grid.shape)
    fwd = lambda i, g: syn.grid_sample(i, g, "forward")  # noqa: E731
    value, tangent = jax.jvp(fwd, (image, grid), (d_img, d_grid))
    ref_value, ref_tangent = jax.jvp(_grid_sample_four_gathers, (image, grid), (d_img, d_grid))
    assert float(jnp.abs(ref_tangent).max()) > 0.1
    np.testing.assert_allclose(value, ref_value, atol=1e-6)
    np.testing.assert_allclose(tangent, ref_tangent, rtol=1e-5, atol=1e-5)
    with pytest.raises(jp.JaxpixError, match="unknown autodiff mode 'sideways'"):
        syn.grid_sample(image, grid, "sideways")


def test_materialize_is_the_exact_identity_and_so_is_its_gradient():
    from jaxpix.layers import materialize

    for shape in ((2, 8, 8, 3), (5, 3), (7,)):  # rows of 16 where the size allows, else not
        x = jax.random.normal(jax.random.key(9), shape) * 1e3
        y, vjp = jax.vjp(jax.jit(materialize), x)
        assert y.shape == x.shape and bool(jnp.all(y == x))
        g = jax.random.normal(jax.random.key(10), shape)
        assert bool(jnp.all(vjp(g)[0] == g))


def test_sampler_is_differentiable_in_flow_and_image():
    image = jax.random.uniform(jax.random.key(3), (8, 8, 3))
    flow = 0.1 * jax.random.normal(jax.random.key(4), (8, 8, 2))
    g_img, g_flow = jax.grad(lambda i, f: jnp.sum(syn.warp(i, f) ** 2), argnums=(0, 1))(image, flow)
    assert bool(jnp.all(jnp.isfinite(g_img))) and bool(jnp.all(jnp.isfinite(g_flow)))
    with jax.enable_x64(True):
        i64, f64 = image.astype(jnp.float64), flow.astype(jnp.float64)
        d = jax.random.normal(jax.random.key(5), f64.shape, jnp.float64)
        f = lambda ff: jnp.sum(syn.warp(i64, ff) ** 2)  # noqa: E731
        g = jnp.sum(jax.grad(f)(f64) * d)
        h = 1e-6
        fd = (f(f64 + h * d) - f(f64 - h * d)) / (2 * h)
        assert abs(float(g) - float(fd)) <= 1e-4 * max(1.0, abs(float(fd)))


def test_zero_head_starts_from_the_identity_warp():
    cfg = syn.SynthConfig(size=16, width_mult=0.25)
    img = jax.random.uniform(jax.random.key(0), (2, 16, 16, 3))
    params = syn.FlowNet(cfg).init(jax.random.key(1), img, jnp.array([10.0, 20.0]))
    synth = syn.Synthesizer(cfg, params)
    np.testing.assert_allclose(synth.batch(img, jnp.array([10.0, 20.0])), img, atol=1e-6)


def test_widen_keeps_the_function_and_adam_pulls_the_copies_apart(tmp_path):
    from jaxpix.checkpoints import save_checkpoint
    from jaxpix.errors import JaxpixError
    from jaxpix.pretrained import load_synthesizer

    cfg = syn.SynthConfig(size=16, width_mult=0.25)  # widths 4, 8, 16, 32, 64
    img = jax.random.uniform(jax.random.key(0), (3, 16, 16, 3))
    sbar = jnp.array([10.0, 20.0, 30.0])
    net = syn.FlowNet(cfg, fast=False)  # the plain network compiles faster
    # random weights, drawn here: flax's init compiles a forward pass (seconds)
    rng = np.random.default_rng(1)
    shapes = jax.eval_shape(net.init, jax.random.key(1), img, sbar)
    params = jax.tree.map(
        lambda a: rng.uniform(-1, 1, a.shape).astype(np.float32) / np.sqrt(16 * a.shape[-1]), shapes
    )
    small = syn.Synthesizer(cfg, params)
    big_cfg = syn.SynthConfig(size=16, width_mult=0.5, max_width=64)
    assert big_cfg.widths() == [8, 16, 32, 64, 64]
    big = syn.widen(small, big_cfg, jax.random.key(2))
    assert syn.count_params(big_cfg) == sum(x.size for x in jax.tree.leaves(big.params))
    plain = syn.FlowNet(big_cfg, fast=False)  # the fast one equals it, tested above
    want = net.apply(small.params, img, sbar)
    np.testing.assert_allclose(plain.apply(big.params, img, sbar), want, atol=2e-6)
    assert float(jnp.abs(want).max()) > 0.05  # a real, non-zero flow

    # the copies of a channel (enc1's new j copies old j % 8) get gradients that are not
    # proportional, so Adam (blind to a gradient's scale) moves them apart
    g = jax.grad(lambda p: jnp.mean((plain.apply(p, img, sbar) - 0.1) ** 2))(big.params)
    g = g["params"]["enc1_w"].reshape(-1, 16)
    live = [j for j in range(8) if float(jnp.linalg.norm(g[:, j])) > 0]
    cos = [float(g[:, j] @ g[:, j + 8] / jnp.linalg.norm(g[:, j]) / jnp.linalg.norm(g[:, j + 8]))
           for j in live]  # fmt: skip
    assert len(live) >= 4 and max(cos) < 0.9995  # a proportional split: 1

    # uncapped, the bottleneck grows too (64 -> 128 channels, s̄ still its last input)
    free_cfg = syn.SynthConfig(size=16, width_mult=0.5)
    free = syn.widen(small, free_cfg, jax.random.key(3))
    assert free.params["params"]["dec3_w"].shape[2] == 129
    got = syn.FlowNet(free_cfg, fast=False).apply(free.params, img, sbar)
    np.testing.assert_allclose(got, want, atol=2e-6)
    with pytest.raises(JaxpixError, match="PRNG key"):
        syn.widen(small, free_cfg, 0)

    # the cap is kept in the checkpoint's config and read back
    save_checkpoint(tmp_path / "w", 1, big.params, {**big_cfg.to_meta(), "kind": "params"})
    back = load_synthesizer(tmp_path / "w")
    assert back.config == big_cfg
    assert "max_width" not in cfg.to_meta()  # old checkpoints' settings are unchanged
    with pytest.raises(JaxpixError, match="only grows"):
        syn.widen(big, cfg, jax.random.key(0))
    with pytest.raises(JaxpixError, match="image size"):
        syn.widen(small, syn.SynthConfig(size=32, width_mult=0.5), jax.random.key(0))
    with pytest.raises(JaxpixError, match="max_width"):
        syn.SynthConfig(max_width=1)


def test_flow_deadzone_is_a_soft_threshold_and_copies_inside_it(tmp_path):
    from jaxpix.checkpoints import save_checkpoint
    from jaxpix.errors import JaxpixError
    from jaxpix.pretrained import load_synthesizer

    cfg = syn.SynthConfig(size=16, width_mult=0.25)
    dz = syn.SynthConfig(size=16, width_mult=0.25, flow_deadzone=0.05)
    img = jax.random.uniform(jax.random.key(0), (2, 16, 16, 3))
    sbar = jnp.array([10.0, 25.0])
    net = syn.FlowNet(cfg, fast=False)
    rng = np.random.default_rng(3)
    shapes = jax.eval_shape(net.init, jax.random.key(1), img, sbar)
    params = jax.tree.map(
        lambda a: rng.uniform(-1, 1, a.shape).astype(np.float32) / np.sqrt(16 * a.shape[-1]), shapes
    )
    params["params"]["head_b"] = np.zeros(2, np.float32)  # flows of both signs, near 0
    f = np.asarray(net.apply(params, img, sbar), np.float64)
    # some flows on each side of the threshold, so both branches are exercised
    assert 0.2 < np.mean(np.all(np.abs(f) < 0.05, axis=-1)) < 0.8
    want = np.sign(f) * np.maximum(np.abs(f) - 0.05, 0.0)  # NumPy's soft threshold
    got = syn.FlowNet(dz, fast=False).apply(params, img, sbar)
    np.testing.assert_allclose(got, want, atol=1e-6)
    # where the flow is in the zone the synthesized pixel is the camera's, exactly (the mask
    # from the network as it runs, so no pixel near the threshold can differ between forms)
    thresholded = syn.Synthesizer(dz, params)
    inside = np.all(np.asarray(thresholded.flow(img, sbar)) == 0, axis=-1)
    assert 0.2 < inside.mean() < 0.8
    out = thresholded.batch(img, sbar)
    np.testing.assert_array_equal(np.asarray(out)[inside], np.asarray(img)[inside])
    assert not np.allclose(np.asarray(out)[~inside], np.asarray(img)[~inside])
    # refused where it cannot work: a fresh network (its zero flow never leaves the zone),
    # the authors' grid (zero flow is a zoom there), widening into another zone
    with pytest.raises(JaxpixError, match="fresh network"):
        syn.Synthesizer.init(dz, jax.random.key(0))
    with pytest.raises(JaxpixError, match="pixel-centre grid"):
        syn.SynthConfig(flow_deadzone=0.05, grid="authors")
    with pytest.raises(JaxpixError, match="dead zone"):
        syn.widen(syn.Synthesizer(cfg, params), dz, jax.random.key(0))

    # kept in the checkpoint's config and read back; absent while 0, as before the option
    save_checkpoint(tmp_path / "d", 1, params, {**dz.to_meta(), "kind": "params"})
    assert load_synthesizer(tmp_path / "d").config == dz
    assert "flow_deadzone" not in cfg.to_meta()
    for bad in (-0.1, 1.0, float("nan"), "0.1"):
        with pytest.raises(JaxpixError, match="flow_deadzone"):
            syn.SynthConfig(flow_deadzone=bad)


def test_add_skips_keeps_the_function_and_its_skips_learn(tmp_path):
    """U-Net skips added to a trained network compute the same function (their weights start at
    zero), get a gradient (so they train), run the same in the fast and plain forms, and are
    kept in a checkpoint's config."""
    from jaxpix.checkpoints import save_checkpoint
    from jaxpix.errors import JaxpixError
    from jaxpix.pretrained import load_synthesizer

    cfg = syn.SynthConfig(size=16, width_mult=0.25)  # widths 4, 8, 16, 32, 64
    img = jax.random.uniform(jax.random.key(0), (2, 16, 16, 3))
    sbar = jnp.array([10.0, 25.0])
    rng = np.random.default_rng(4)
    shapes = jax.eval_shape(syn.FlowNet(cfg, fast=False).init, jax.random.key(1), img, sbar)
    params = jax.tree.map(
        lambda a: rng.uniform(-1, 1, a.shape).astype(np.float32) / np.sqrt(16 * a.shape[-1]), shapes
    )
    small = syn.Synthesizer(cfg, params)
    skipped = syn.add_skips(small)
    sk = skipped.config
    assert sk.skips and sk.to_meta()["skips"] and "skips" not in cfg.to_meta()
    # dec0..dec2 read their input and the encoder's features at its resolution (8, 16, 32)
    for i, extra in enumerate([8, 16, 32]):
        w = skipped.params["params"][f"dec{i}_w"]
        assert w.shape[2] == params["params"][f"dec{i}_w"].shape[2] + extra
    assert skipped.params["params"]["dec3_w"].shape == params["params"]["dec3_w"].shape
    assert syn.count_params(sk) == sum(x.size for x in jax.tree.leaves(skipped.params))
    plain = syn.FlowNet(sk, fast=False)
    want = syn.FlowNet(cfg, fast=False).apply(params, img, sbar)
    np.testing.assert_array_equal(plain.apply(skipped.params, img, sbar), want)
    assert float(jnp.abs(want).max()) > 0.05

    # the skip weights get a gradient; with them non-zero the fast form equals the plain one,
    # in value and in its parameter gradient
    loss = lambda net: lambda p: jnp.mean((net.apply(p, img, sbar) - 0.1) ** 2)  # noqa: E731
    g = jax.grad(loss(plain))(skipped.params)["params"]["dec0_w"][:, :, -8:]
    assert float(jnp.abs(g).max()) > 1e-6
    live = jax.tree.map(lambda a: rng.uniform(-0.3, 0.3, a.shape).astype(np.float32), params)
    live = syn.add_skips(syn.Synthesizer(cfg, live)).params
    for i in range(3):  # the skip weights themselves random, not zero
        w = live["params"][f"dec{i}_w"]
        live["params"][f"dec{i}_w"] = w.at[:, :, -w.shape[2] // 2 :].set(
            0.2 * w[:, :, : w.shape[2] // 2]
        )
    fast = syn.FlowNet(sk)
    np.testing.assert_allclose(fast.apply(live, img, sbar), plain.apply(live, img, sbar), atol=1e-5)
    g_fast, g_plain = jax.grad(loss(fast))(live), jax.grad(loss(plain))(live)
    for a, b in zip(jax.tree.leaves(g_fast), jax.tree.leaves(g_plain), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-6)

    save_checkpoint(tmp_path / "s", 1, skipped.params, {**sk.to_meta(), "kind": "params"})
    assert load_synthesizer(tmp_path / "s").config == sk
    # an average of skip networks keeps the option, so its export loads as one
    save_checkpoint(tmp_path / "t", 1, live, {**sk.to_meta(), "kind": "params"})
    avg = load_synthesizer(jp.export_average([tmp_path / "s", tmp_path / "t"], tmp_path / "a"))
    assert avg.config == sk
    np.testing.assert_allclose(
        avg.params["params"]["dec0_w"],
        (skipped.params["params"]["dec0_w"] + live["params"]["dec0_w"]) / 2,
        rtol=1e-6,
    )
    with pytest.raises(JaxpixError, match="already has skip"):
        syn.add_skips(skipped)
    with pytest.raises(JaxpixError, match="before adding skip"):
        syn.widen(skipped, syn.SynthConfig(size=16, width_mult=0.5), jax.random.key(0))
    with pytest.raises(JaxpixError, match="skips must be True or False"):
        syn.SynthConfig(skips="yes")
