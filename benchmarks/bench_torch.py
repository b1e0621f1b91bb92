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
    """The authors' encoder-decoder in PyTorch, widths from ``config``; returns a module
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


def _layers(config: jp.SynthConfig) -> list[tuple[str, str, int, int, int]]:
    """The network's layers in order: (name, kind, input size, in channels, out channels),
    kind one of conv3 (3 x 3, stride 1), down (4 x 4, stride 2), up (transposed 4 x 4,
    stride 2), as FlowNet builds them."""
    w, s = config.widths(), config.size
    out = [("enc0", "conv3", s, 3, w[0])]
    for i in range(config.depth):
        out.append((f"enc{i + 1}", "down", s >> i, w[i], w[i + 1]))
    cin = w[-1] + 1  # the spacing joins the code as one more channel
    for i in reversed(range(config.depth)):
        out.append((f"dec{i}", "up", s >> (i + 1), cin, w[i]))
        cin = w[i]
    out.append(("head", "conv3", s, w[0], 2))
    return out


def alternating(jf, tf, repeats: int) -> tuple[float, float]:
    """Medians (seconds) of ``jf`` and ``tf``, called alternately after a warm-up each."""
    jf(), tf()
    tj, tt = [], []
    for _ in range(repeats):
        tj.append(median_seconds(jf, 1))
        tt.append(median_seconds(tf, 1))
    return float(np.median(tj)), float(np.median(tt))


def _profile_layer(name, kind, h, cin, cout, batch, rng, repeats) -> dict:
    import torch
    from torch import nn

    from jaxpix import synthesizer as syn
    from jaxpix.layers import conv

    k = 3 if kind == "conv3" else 4
    x = rng.uniform(0, 1, (batch, h, h, cin)).astype(np.float32)
    w = (rng.normal(size=(k, k, cin, cout)) / np.sqrt(k * k * cin)).astype(np.float32)
    b = np.zeros(cout, np.float32)
    act, tact = (jnp.tanh, nn.Tanh()) if name == "head" else (jax.nn.relu, nn.ReLU())
    if kind == "conv3":
        layer, tmod, ho = lambda x, w, b: conv(x, w, b, 1, 1), nn.Conv2d(cin, cout, 3, 1, 1), h
    elif kind == "down":
        layer, tmod, ho = syn.down_layer, nn.Conv2d(cin, cout, 4, 2, 1), h // 2
    else:
        layer, tmod, ho = syn.up_layer, nn.ConvTranspose2d(cin, cout, 4, 2, 1), 2 * h
    macs = batch * (ho * ho * k * k if kind != "up" else h * h * 16) * cin * cout
    g = rng.normal(size=(batch, ho, ho, cout)).astype(np.float32)
    xj, wj, bj, gj = map(jnp.asarray, (x, w, b, g))
    first = name == "enc0"  # the image needs no cotangent in training

    def f(x, w, b):
        return act(layer(x, w, b))

    def cotangents(x, w, b, g):  # and the output, which PyTorch's backward pass has too
        if first:
            y, vjp = jax.vjp(lambda w, b: f(x, w, b), w, b)
        else:
            y, vjp = jax.vjp(f, x, w, b)
        return y, vjp(g)

    fwd, bwd = jax.jit(f), jax.jit(cotangents)
    net = nn.Sequential(tmod, tact)
    tx = torch.from_numpy(x).permute(0, 3, 1, 2).contiguous().requires_grad_(not first)
    tg = torch.from_numpy(g).permute(0, 3, 1, 2).contiguous()

    def t_fwd():
        with torch.no_grad():
            net(tx)

    def t_bwd():
        net.zero_grad(set_to_none=True)
        tx.grad = None
        net(tx).backward(tg)

    jf, tf = alternating(lambda: jax.block_until_ready(fwd(xj, wj, bj)), t_fwd, repeats)
    jb, tb = alternating(lambda: jax.block_until_ready(bwd(xj, wj, bj, gj)), t_bwd, repeats)
    return {"layer": name, "shape": f"{h}x{h}x{cin} -> {ho}x{ho}x{cout}",
            "gflop": 2 * macs / 1e9, "jaxpix_fwd_s": jf, "torch_fwd_s": tf,
            "jaxpix_fwd_bwd_s": jb, "torch_fwd_bwd_s": tb}  # fmt: skip


def _profile_sampler(cfg, batch, rng, repeats) -> dict:
    import torch
    from torch import nn

    from jaxpix import synthesizer as syn

    s = cfg.size
    img = rng.uniform(0, 1, (batch, s, s, 3)).astype(np.float32)
    flow = rng.uniform(-0.05, 0.05, (batch, s, s, 2)).astype(np.float32)
    g = rng.normal(size=(batch, s, s, 3)).astype(np.float32)
    ij, fj, gj = map(jnp.asarray, (img, flow, g))
    warp = jax.vmap(lambda i, fl: syn.warp(i, fl, cfg.grid))
    fwd = jax.jit(warp)

    def cotangent(i, fl, g):  # and the warped image, as PyTorch's backward pass has it
        y, vjp = jax.vjp(lambda fl: warp(i, fl), fl)
        return y, vjp(g)

    bwd = jax.jit(cotangent)
    base = torch.from_numpy(np.array(syn.identity_grid(s, s, cfg.grid)))[None]
    ti = torch.from_numpy(img).permute(0, 3, 1, 2).contiguous()
    tfl = torch.from_numpy(flow).requires_grad_(True)
    tg = torch.from_numpy(g).permute(0, 3, 1, 2).contiguous()

    def sample(fl):
        return nn.functional.grid_sample(
            ti, base + fl, mode="bilinear", padding_mode="zeros", align_corners=False
        )

    def t_fwd():
        with torch.no_grad():
            sample(tfl)

    def t_bwd():
        tfl.grad = None
        sample(tfl).backward(tg)

    jf, tf = alternating(lambda: jax.block_until_ready(fwd(ij, fj)), t_fwd, repeats)
    jb, tb = alternating(lambda: jax.block_until_ready(bwd(ij, fj, gj)), t_bwd, repeats)
    return {"layer": "sampler", "shape": f"{s}x{s}x3, flow {s}x{s}x2", "gflop": None,
            "jaxpix_fwd_s": jf, "torch_fwd_s": tf, "jaxpix_fwd_bwd_s": jb,
            "torch_fwd_bwd_s": tb}  # fmt: skip


def layer_profile(config_name: str, batch: int, repeats: int = 5) -> list[dict]:
    """Each layer of the synthesizer (activation included) and its sampler alone: jaxpix's
    form (as FlowNet runs it) against the PyTorch module, forward and forward + backward (the
    train step's cotangents: the weights', and the input's except at the first layer; the
    sampler's for the flow), timed alternately, medians in seconds. ``gflop``: the layer's
    nominal multiply-adds x 2 / 1e9."""
    import torch

    torch.set_num_threads(os.cpu_count() or 1)
    cfg = CONFIGS[config_name]
    rng = np.random.default_rng(0)
    rows = [_profile_layer(*layer, batch, rng, repeats) for layer in _layers(cfg)]
    return rows + [_profile_sampler(cfg, batch, rng, repeats)]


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
