"""The view synthesizer in jaxpix against the same network in PyTorch (the authors'
framework): forward pass (network + grid_sample warp) and train step (forward, L1, backward,
Adam), same batch, same machine, timed alternately in one process.

    python benchmarks/bench_torch.py [--configs default,paper] [--batches 1,64] [--repeats 5]

Prints a table and JSON; each row's ``ratio`` is jaxpix time / PyTorch time (below 1: jaxpix
is faster). Needs ``pip install '.[bench]'`` (torch); PyTorch runs with the same thread count
as XLA's CPU client (all cores).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

import jaxpix as jp
from jaxpix.train.loop import CONFIGS
from jaxpix.train.trainer import init_state, make_train_step


def torch_model(config: jp.SynthConfig):
    """The encoder-decoder of REFERENCE.md in PyTorch, widths from ``config``; returns a module
    mapping (image NCHW, sbar (N,)) to the warped image NCHW."""
    import torch
    from torch import nn

    widths = config.widths()
    depth = config.depth

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            enc = [nn.Conv2d(3, widths[0], 3, 1, 1), nn.ReLU()]
            for i in range(depth):
                enc += [nn.Conv2d(widths[i], widths[i + 1], 4, 2, 1), nn.ReLU()]
            self.enc = nn.Sequential(*enc)
            dec, cin = [], widths[-1] + 1
            for i in reversed(range(depth)):
                dec += [nn.ConvTranspose2d(cin, widths[i], 4, 2, 1), nn.ReLU()]
                cin = widths[i]
            dec += [nn.Conv2d(widths[0], 2, 3, 1, 1), nn.Tanh()]
            self.dec = nn.Sequential(*dec)
            s = config.size
            xs = (2 * torch.arange(s) + 1) / s - 1
            gy, gx = torch.meshgrid(xs, xs, indexing="ij")
            self.register_buffer("grid", torch.stack([gx, gy], -1)[None])

        def forward(self, image, sbar):
            z = self.enc(image)
            z = torch.cat([z, sbar.view(-1, 1, 1, 1)], 1)
            flow = self.dec(z).permute(0, 2, 3, 1)
            return nn.functional.grid_sample(
                image, self.grid + flow, mode="bilinear", padding_mode="zeros", align_corners=False
            )

    return Net()


def median_seconds(fn, repeats: int) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls."""
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def xla_flops(jitted, *args) -> float:
    """Floating-point operations of one call, as XLA's cost analysis counts them (NaN where
    the backend does not report them)."""
    cost = jitted.lower(*args).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return float((cost or {}).get("flops", float("nan")))


def matmul_peak_gflops(n: int = 1024, repeats: int = 7) -> float:
    """The machine's attainable float32 rate here: an n x n matmul, GFLOP/s (median)."""
    a = jnp.ones((n, n), jnp.float32)
    f = jax.jit(lambda x: x @ x)
    jax.block_until_ready(f(a))
    return 2 * n**3 / median_seconds(lambda: jax.block_until_ready(f(a)), repeats) / 1e9


def compare(config_name: str, batch: int, repeats: int = 5) -> list[dict]:
    """Forward and train-step medians (seconds) of jaxpix and PyTorch, alternating."""
    import torch

    torch.set_num_threads(os.cpu_count() or 1)
    cfg = CONFIGS[config_name]
    s = cfg.size
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 1, (batch, s, s, 3)).astype(np.float32)
    ref = rng.uniform(0, 1, (batch, s, s, 3)).astype(np.float32)
    sbar = rng.uniform(10, 30, batch).astype(np.float32)

    # jaxpix
    opt = optax.adam(1e-3)
    state = init_state(cfg, opt, jax.random.key(0))
    synth = jp.Synthesizer(cfg, jax.tree.map(jnp.copy, state.params))  # the step donates
    fwd = jax.jit(lambda sy, x, b: sy.batch(x, b))
    step = make_train_step(cfg, opt)
    xi, xr, xb = jnp.asarray(img), jnp.asarray(ref), jnp.asarray(sbar)
    jax.block_until_ready(fwd(synth, xi, xb))
    state, loss = step(state, xb, xi, xr)
    jax.block_until_ready(loss)
    holder = {"state": state}

    def jax_fwd():
        jax.block_until_ready(fwd(synth, xi, xb))

    def jax_step():
        holder["state"], loss = step(holder["state"], xb, xi, xr)
        jax.block_until_ready(loss)

    # PyTorch
    net = torch_model(cfg)
    topt = torch.optim.Adam(net.parameters(), lr=1e-3)
    ti = torch.from_numpy(img).permute(0, 3, 1, 2).contiguous()
    tr = torch.from_numpy(ref).permute(0, 3, 1, 2).contiguous()
    tb = torch.from_numpy(sbar)

    def torch_fwd():
        with torch.no_grad():
            net(ti, tb)

    def torch_step():
        topt.zero_grad(set_to_none=True)
        loss = (net(ti, tb) - tr).abs().mean()
        loss.backward()
        topt.step()

    for f in (torch_fwd, torch_step, torch_step):
        f()  # warm-up (allocator, Adam state)
    flops = {"forward": xla_flops(fwd, synth, xi, xb),
             "train step": xla_flops(step, holder["state"], xb, xi, xr)}  # fmt: skip
    rows = []
    for what, jf, tf in (("forward", jax_fwd, torch_fwd), ("train step", jax_step, torch_step)):
        tj, tt = [], []
        for _ in range(repeats):  # alternate, so both see the same machine state
            tj.append(median_seconds(jf, 1))
            tt.append(median_seconds(tf, 1))
        j, t = float(np.median(tj)), float(np.median(tt))
        rows.append(
            {
                "comparison": f"synthesizer {what}",
                "config": config_name,
                "batch": batch,
                "jaxpix_s": j,
                "peer": f"PyTorch {torch.__version__}",
                "peer_s": t,
                "ratio": j / t,
                "flops": flops[what],
                "gflops_per_s": flops[what] / j / 1e9,
            }
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", default="default")
    ap.add_argument("--batches", default="1,64")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    rows = []
    for name in args.configs.split(","):
        for b in (int(v) for v in args.batches.split(",")):
            rows += compare(name, b, args.repeats)
    print("| what | config | batch | jaxpix ms | PyTorch ms | jaxpix / PyTorch |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['comparison']} | {r['config']} | {r['batch']} | {1e3 * r['jaxpix_s']:.2f} "
            f"| {1e3 * r['peer_s']:.2f} | {r['ratio']:.2f} |"
        )
    print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
