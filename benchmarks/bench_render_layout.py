"""The background renderer's channel-first colour arithmetic against the plain channel-last
form it replaced (``tests/reference_renderer.py``), timed alternately in this process: the
closed loop's case (one street, a vmapped batch of positions) and the training stream's
(a batch of streets and positions). Prints the time per frame and the ratio plain / new.

    python benchmarks/bench_render_layout.py [--size 64] [--batch 64] [--repeats 7]
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxpix as jp
from jaxpix import renderer


def _plain():
    path = Path(__file__).resolve().parents[1] / "tests" / "reference_renderer.py"
    spec = importlib.util.spec_from_file_location("reference_renderer", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _seconds(f, *args) -> float:
    t0 = time.perf_counter()
    jax.block_until_ready(f(*args))
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    plain, cam = _plain(), jp.Camera(width=args.size, height=args.size)
    names = list(jp.STREETS)
    streets = jp.stack([jp.get_street(names[i % len(names)]) for i in range(args.batch)])
    one = jp.get_street("downtown")
    pos = jnp.linspace(0.0, 300.0, args.batch)
    cases = {
        "one street, batch of positions (a sweep)": (
            lambda m: jax.jit(jax.vmap(lambda p: m.render_background(cam, one, p))), (pos,)),
        "batch of streets and positions (training)": (
            lambda m: jax.jit(jax.vmap(lambda s, p: m.render_background(cam, s, p))),
            (streets, pos)),
    }  # fmt: skip
    print(f"background render, {args.size}x{args.size}, batch {args.batch}, "
          f"{jax.devices()[0].platform}, median of {args.repeats} alternated calls")  # fmt: skip
    print("| case | channel-last (plain) | channel-first | plain / new |")
    print("|---|---|---|---|")
    for name, (make, a) in cases.items():
        f_new, f_old = make(renderer), make(plain)
        np.testing.assert_allclose(f_new(*a), f_old(*a), atol=2e-6)  # also compiles both
        t_new, t_old = [], []
        for _ in range(args.repeats):
            t_old.append(_seconds(f_old, *a))
            t_new.append(_seconds(f_new, *a))
        old, new = (float(np.median(t)) / args.batch for t in (t_old, t_new))
        print(f"| {name} | {old * 1e3:.3f} ms | {new * 1e3:.3f} ms | {old / new:.2f} |")


if __name__ == "__main__":
    main()
