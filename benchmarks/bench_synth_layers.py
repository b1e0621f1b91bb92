"""The synthesizer's fast forms against the plain ones they replace, and the whole network
fast against plain, timed alternately in one process (median of repeats after compile).

    python benchmarks/bench_synth_layers.py [--batch 64] [--size 64] [--mult 0.25]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxpix import layers
from jaxpix import synthesizer as syn


def _median_ms(fn, *args, repeats=7):
    jax.block_until_ready(fn(*args))
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--mult", type=float, default=0.25)
    args = ap.parse_args()
    key = jax.random.key(0)
    rows = []
    n = args.batch
    # the paper's decoder widths, then the default network's high-resolution ones, where the
    # phase-stacked form takes over from the sub-pixel one (PHASES_FROM)
    shapes = ((4, 256, 128), (8, 128, 64), (16, 64, 32), (32, 32, 16), (16, 16, 8), (32, 8, 4))
    for h, cin, cout in shapes:
        x = jax.random.normal(key, (n, h, h, cin))
        w = jax.random.normal(key, (4, 4, cin, cout)) * 0.05
        b = jnp.zeros((cout,))
        plain = _median_ms(jax.jit(layers.conv_transpose_plain), x, w, b)
        for name, form in (("sub-pixel", layers.conv_transpose_subpixel),
                           ("phases", layers.conv_transpose_phases)):  # fmt: skip
            fast = _median_ms(jax.jit(form), x, w, b)
            rows.append((f"transposed conv {h}->{2 * h}, {cin}->{cout}, {name}", plain, fast))
    for cin, cout in ((3, 4), (4, 2)):  # the full-resolution first and last layers
        x = jax.random.normal(key, (n, args.size, args.size, cin))
        w = jax.random.normal(key, (3, 3, cin, cout)) * 0.1
        b = jnp.zeros((cout,))
        xla = jax.jit(lambda x, w, b: layers.conv(x, w, b, 1, 1, fast=False))
        fused = jax.jit(lambda x, w, b: layers.conv(x, w, b, 1, 1, fast=True))
        name = f"conv 3x3 {cin}->{cout} at {args.size}px: XLA vs fused"
        rows.append((name, _median_ms(xla, x, w, b), _median_ms(fused, x, w, b)))
    for h, cin, cout in ((64, 4, 8), (32, 8, 16)):  # encoder layers, value and gradient
        x = jax.random.normal(key, (n, h, h, cin))
        w = jax.random.normal(key, (4, 4, cin, cout)) * 0.05
        b = jnp.zeros((cout,))

        def grad(fast, b=b):
            f = lambda a, k: jnp.sum(layers.conv(a, k, b, 2, 1, fast=fast) ** 2)  # noqa: E731
            return jax.jit(jax.grad(f, argnums=(0, 1)))

        rows.append((f"stride-2 conv {h}->{h // 2}, {cin}->{cout}, gradient",
                     _median_ms(grad(False), x, w), _median_ms(grad(True), x, w)))  # fmt: skip
    # stride-1 kernel cotangents: XLA's convolution VJP against one product per tap, at the
    # first layer, the two phase-stacked transposed layers (4x the channels: the phases) and
    # the head, where 2 channels keep XLA's (layers._kernel_grad)
    widths = syn.SynthConfig(size=args.size, width_mult=args.mult).widths()
    pads = ((1, 1), (1, 1))
    s = args.size
    shapes = [(s, 3, widths[0]), (s // 2, widths[1], 4 * widths[0]),
              (s // 4, widths[2], 4 * widths[1]), (s, widths[0], 2)]  # fmt: skip
    for h, cin, cout in shapes:
        x = jax.random.normal(key, (n, h, h, cin))
        w = jax.random.normal(key, (3, 3, cin, cout)) * 0.1
        g = jax.random.normal(key, (n, h, h, cout))
        xla = jax.jit(lambda x, w, g: jax.vjp(lambda k: layers._xla_conv(x, k, 1, pads), w)[1](g))
        taps = jax.jit(lambda x, w, g: layers._kernel_grad_taps(x, g, w, pads))
        rows.append((f"kernel cotangent, 3x3 {cin}->{cout} at {h}px: XLA vs per tap",
                     _median_ms(xla, x, w, g), _median_ms(taps, x, w, g)))  # fmt: skip
    x = jax.random.normal(key, (n, 2, 2, 1024))
    w = jax.random.normal(key, (4, 4, 1024, 2048)) * 0.01
    b = jnp.zeros((2048,))
    conv = jax.jit(lambda x, w, b: layers.conv(x, w, b, 2, 1))
    rows.append(
        (
            "bottleneck conv 2->1, 1024->2048",
            _median_ms(conv, x, w, b),
            _median_ms(jax.jit(layers.bottleneck_conv_dense), x, w, b),
        )
    )
    cfg = syn.SynthConfig(size=args.size, width_mult=args.mult)
    img = jax.random.uniform(key, (n, args.size, args.size, 3))
    sbar = jnp.full((n,), 10.0)
    params = syn.FlowNet(cfg).init(key, img, sbar)
    rows.append(
        (
            f"whole network {args.size}px x{args.mult:g}, forward",
            _median_ms(jax.jit(syn.FlowNet(cfg, fast=False).apply), params, img, sbar),
            _median_ms(jax.jit(syn.FlowNet(cfg, fast=True).apply), params, img, sbar),
        )
    )
    target = jax.random.uniform(key, img.shape)

    def step(fast):
        def loss(p):
            flow = syn.FlowNet(cfg, fast=fast).apply(p, img, sbar)
            return jnp.mean(jnp.abs(jax.vmap(syn.warp)(img, flow) - target))

        return jax.jit(jax.grad(loss))

    rows.append((f"whole network {args.size}px x{args.mult:g}, gradient of L1",
                 _median_ms(step(False), params), _median_ms(step(True), params)))  # fmt: skip
    # the fast network with its stride-1 kernel cotangents all XLA's (the form before
    # layers._kernel_grad) against per tap (the threshold is read when the step is traced)
    threshold, layers.TAPS_GRAD_FROM = layers.TAPS_GRAD_FROM, 2**62
    xla_grads = step(True)
    xla_grads(params)
    layers.TAPS_GRAD_FROM = threshold
    rows.append((f"whole network {args.size}px x{args.mult:g}, gradient of L1, kernel "
                 "cotangents XLA's vs per tap", _median_ms(xla_grads, params),
                 _median_ms(step(True), params)))  # fmt: skip
    print(f"# batch {n}; {jax.devices()[0].device_kind}; jax {jax.__version__}")
    print("| op | plain ms | fast ms | fast / plain |")
    print("|---|---|---|---|")
    for name, p, f in rows:
        print(f"| {name} | {p:.2f} | {f:.2f} | {f / p:.2f} |")


if __name__ == "__main__":
    main()
