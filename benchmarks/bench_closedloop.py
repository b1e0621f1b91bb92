"""Closed-loop cost: forward simulation versus its gradient with respect to the gain, time
and peak memory, for a batch of initial states (the issue's check: 20 s at 20 frames per
second, 32 initial states, 64 x 64).

    python benchmarks/bench_closedloop.py [--batch 32] [--size 64] [--duration 20] [--fps 20]

Peak memory is XLA's own figure for each compiled program (arguments + outputs + temporaries,
``compiled.memory_analysis()``) and the process's peak resident set (``ru_maxrss``) after
each run; the forward and the gradient run in the same process, forward first.
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import jax
import jax.numpy as jnp

import jaxpix as jp


def _peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def _xla_bytes(compiled) -> float:
    m = compiled.memory_analysis()
    return (m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes) / 1024**3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--fps", type=float, default=20.0)
    ap.add_argument("--json")
    args = ap.parse_args()
    camera = jp.Camera(width=args.size, height=args.size)
    scene = jp.Scene(camera, jp.get_street("downtown"), jp.get_leader("red"))
    dyn = jp.CarFollowing(sbar=15.0)
    cfg = jp.SimConfig(duration=args.duration, fps=args.fps)
    x0s = jp.InitialState(jnp.linspace(8.0, 25.0, args.batch), 10.0, 10.0).broadcast()

    def cost(gain):
        ctrl = jp.PixelController(gain, "generalized")
        traj = jax.vmap(lambda x: jp.simulate(scene, dyn, ctrl, x, config=cfg))(x0s)
        return jnp.mean(traj.x[..., 1] ** 2)

    rows = {}
    for name, fn in (("forward", jax.jit(cost)), ("gradient", jax.jit(jax.grad(cost)))):
        t = time.perf_counter()
        compiled = fn.lower(jnp.float32(jp.PAPER_GAIN)).compile()
        t_compile = time.perf_counter() - t
        t = time.perf_counter()
        out = compiled(jnp.float32(jp.PAPER_GAIN))
        jax.block_until_ready(out)
        rows[name] = {
            "compile_s": t_compile,
            "run_s": time.perf_counter() - t,
            "xla_peak_gb": _xla_bytes(compiled),
            "process_peak_rss_gb": _peak_rss_gb(),
            "value": float(out),
        }
    ratio = rows["gradient"]["run_s"] / rows["forward"]["run_s"]
    frames = cfg.n_frames * args.batch
    print(f"# closed loop, {args.batch} states x {cfg.n_frames} frames at {args.size}x{args.size}")
    print("| pass | run s | frames/s | compile s | XLA peak GB | process peak RSS GB |")
    print("|---|---|---|---|---|---|")
    for name, r in rows.items():
        print(
            f"| {name} | {r['run_s']:.1f} | {frames / r['run_s']:.0f} | {r['compile_s']:.1f}"
            f" | {r['xla_peak_gb']:.2f} | {r['process_peak_rss_gb']:.2f} |"
        )
    print(f"gradient / forward time: {ratio:.2f}; d cost / d K = {rows['gradient']['value']:.3g}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "ratio": ratio, "args": vars(args)}, f, indent=2)


if __name__ == "__main__":
    main()
