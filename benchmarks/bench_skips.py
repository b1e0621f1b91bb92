"""What U-Net skip connections (``SynthConfig.skips``) cost: the shipped synthesizer against
the same network with skips added (``add_skips``: the same function), in one process,
timed alternately. The synthesizer alone (``jax.jit(synth.batch)``) at a few batch sizes,
then the vmapped learned closed loop (render, two synthesizer passes, generalized error, ODE).
Prints the median times and the ratio skips / plain (above 1: skips are slower).

    python benchmarks/bench_skips.py [--batches 1 8 64] [--loop-batch 64] [--frames 50]
        [--repeats 7]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from bench_against_commit import loop_problem  # a sibling script: run this one by its path

import jaxpix as jp
from jaxpix.synthesizer import add_skips


def _alternate(fs, args, repeats: int) -> list[float]:
    """Median seconds per call of each function in ``fs``, called in turn (compiled first)."""
    for f in fs:
        jax.block_until_ready(f(*args))
    times = [[] for _ in fs]
    for _ in range(repeats):
        for i, f in enumerate(fs):
            t0 = time.perf_counter()
            jax.block_until_ready(f(*args))
            times[i].append(time.perf_counter() - t0)
    return [float(np.median(t)) for t in times]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 8, 64])
    ap.add_argument("--loop-batch", type=int, default=64)
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    plain = jp.load_synthesizer()
    skips = add_skips(plain)
    size = plain.config.size
    print(f"shipped synthesizer ({size} px) without and with skips, {jax.devices()[0].platform}, "
          f"median of {args.repeats} alternated calls")  # fmt: skip
    print("| what | plain | skips | skips / plain |")
    print("|---|---|---|---|")
    for n in args.batches:
        imgs = jax.random.uniform(jax.random.key(n), (n, size, size, 3))
        sbar = jnp.linspace(10.0, 30.0, n)
        t = _alternate([jax.jit(plain.batch), jax.jit(skips.batch)], (imgs, sbar), args.repeats)
        print(f"| synthesizer, batch {n} | {t[0] * 1e3:.2f} ms | {t[1] * 1e3:.2f} ms | "
              f"{t[1] / t[0]:.2f} |")  # fmt: skip
    scene, dyn, ctrl, sim, x0s = loop_problem(size, args.loop_batch, args.frames)
    n = args.loop_batch

    def loop(synth):
        ref = jp.LearnedReference(synth)
        run = lambda x: jp.simulate(scene, dyn, ctrl, x, reference=ref, config=sim)  # noqa: E731
        return jax.jit(jax.vmap(run))

    fs = [loop(plain), loop(skips)]
    a, b = (f(x0s) for f in fs)
    diff = float(jnp.max(jnp.abs(a.spacing - b.spacing)))
    t = _alternate(fs, (x0s,), args.repeats)
    per = [x / (n * sim.n_frames) * 1e3 for x in t]
    print(f"| learned loop frame, batch {n}, {sim.n_frames} frames | {per[0]:.3f} ms | "
          f"{per[1]:.3f} ms | {per[1] / per[0]:.2f} |")  # fmt: skip
    print(f"largest spacing difference between the two loops (the same function): {diff:.1e} m")


if __name__ == "__main__":
    main()
