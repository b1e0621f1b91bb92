"""Renderer throughput, and its cost relative to a view-synthesizer forward pass.

Frames per second of ``jaxpix.render`` at each size, one frame per call and vmapped in
batches, next to the forward pass of the paper's encoder-decoder (the authors' widths, built
plainly with flax.linen: the peer a closed-loop frame also pays for) at the same size and
batch, timed alternately in this process. Prints a table and the ratio render / network.

    python benchmarks/bench_render.py [--sizes 64,128] [--batch 256] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

import jaxpix as jp


class PaperNet(nn.Module):
    """The paper's appearance-flow encoder-decoder, stride-2 convolutions down to 1x1 and back,
    widths 16, 32, ..., as in the authors' code; ``mult`` scales the widths."""

    size: int
    mult: float = 1.0

    @nn.compact
    def __call__(self, image, sbar):
        ch = lambda c: max(2, int(c * self.mult))  # noqa: E731
        depth = int(np.log2(self.size))
        x = nn.relu(nn.Conv(ch(16), (3, 3), padding=1)(image))
        for i in range(depth):
            x = nn.relu(nn.Conv(ch(32 * 2**i), (4, 4), strides=2, padding=1)(x))
        x = jnp.concatenate([x, jnp.broadcast_to(sbar, x.shape[:-1] + (1,))], axis=-1)
        for i in reversed(range(depth)):
            x = nn.relu(nn.ConvTranspose(ch(16 * 2**i), (4, 4), strides=(2, 2), padding="SAME")(x))
        return jnp.tanh(nn.Conv(2, (3, 3), padding=1)(x))


def _time(fn, *args, repeats: int) -> float:
    jax.block_until_ready(fn(*args))  # compile and warm up
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def run(sizes=(64, 128), batch=256, repeats=5, mult=1.0, net_batch=32) -> dict:
    street, leader = jp.get_street("downtown"), jp.get_leader("red")
    render1 = jax.jit(jp.render)
    render_b = jax.jit(jax.vmap(jp.render, in_axes=(None, None, None, 0, 0)))
    results = []
    for size in sizes:
        camera = jp.Camera(width=size, height=size)
        net = PaperNet(size=size, mult=mult)
        params = net.init(jax.random.key(0), jnp.zeros((1, size, size, 3)), jnp.zeros((1, 1, 1, 1)))
        forward = jax.jit(net.apply)
        spacings = jnp.linspace(5.0, 40.0, batch)
        positions = jnp.linspace(0.0, 100.0, batch)
        # The network's batched pass uses its own (smaller) batch: per-frame cost is what is
        # compared, and a full-width paper network at batch 256 takes minutes per pass here.
        imgs1, imgsb = jnp.zeros((1, size, size, 3)), jnp.zeros((net_batch, size, size, 3))
        s1, sb = jnp.full((1, 1, 1, 1), 10.0), jnp.full((net_batch, 1, 1, 1), 10.0)
        # alternate jaxpix and peer so that drift on a noisy machine hits both alike
        t_r1 = t_n1 = t_rb = t_nb = 0.0
        for _ in range(2):
            t_r1 += _time(render1, camera, street, leader, 10.0, 3.0, repeats=repeats) / 2
            t_n1 += _time(forward, params, imgs1, s1, repeats=repeats) / 2
            t_rb += (
                _time(render_b, camera, street, leader, spacings, positions, repeats=repeats) / 2
            )
            t_nb += _time(forward, params, imgsb, sb, repeats=repeats) / 2
        n_params = sum(x.size for x in jax.tree_util.tree_leaves(params))
        results.append(
            {
                "size": size,
                "render_ms_per_frame_batch1": 1e3 * t_r1,
                "render_fps_batch1": 1.0 / t_r1,
                f"render_ms_per_frame_batch{batch}": 1e3 * t_rb / batch,
                f"render_fps_batch{batch}": batch / t_rb,
                "network_params": int(n_params),
                "network_ms_per_frame_batch1": 1e3 * t_n1,
                "network_batch": net_batch,
                "network_ms_per_frame_batched": 1e3 * t_nb / net_batch,
                "ratio_render_over_network_batch1": t_r1 / t_n1,
                "ratio_render_over_network_batched": (t_rb / batch) / (t_nb / net_batch),
            }
        )
    return {
        "machine": f"{platform.machine()}, {jax.devices()[0].device_kind}, "
        f"{jax.local_device_count()} device(s)",
        "jax": jax.__version__,
        "network_width_mult": mult,
        "results": results,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="64,128")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--mult", type=float, default=1.0, help="network width multiplier")
    parser.add_argument("--net-batch", type=int, default=32, help="network's batched pass")
    parser.add_argument("--json", help="write the results here too")
    args = parser.parse_args()
    sizes = tuple(int(s) for s in args.sizes.split(","))
    out = run(sizes, args.batch, args.repeats, args.mult, args.net_batch)
    b = args.batch
    print(f"# renderer vs paper network (width x{args.mult:g}); {out['machine']}; jax {out['jax']}")
    nb = args.net_batch
    print(
        f"| size | render fps, 1 frame/call | render fps, vmap {b} | network ms, batch 1 "
        f"| network ms/frame, batch {nb} | render / network, batch 1 | render / network, batched |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in out["results"]:
        print(
            f"| {r['size']}x{r['size']} | {r['render_fps_batch1']:.0f}"
            f" | {r[f'render_fps_batch{b}']:.0f}"
            f" | {r['network_ms_per_frame_batch1']:.2f} | {r['network_ms_per_frame_batched']:.2f}"
            f" | {r['ratio_render_over_network_batch1']:.3f}"
            f" | {r['ratio_render_over_network_batched']:.3f} |"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
