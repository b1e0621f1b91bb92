"""XLA's CPU fusion emitters: each program lowered once and compiled twice in one process,
with XLA's default (MLIR) fusion emitters and with the older elemental ones
(``xla_cpu_use_fusion_emitters=False``, what the ``jaxpix`` command sets:
``jaxpix.cli.XLA_CPU_FLAGS``), then both run alternately (median of repeats after a first
call). Prints the compile times (the elemental build compiled first, so any one-off cost
left falls on it) and the run-time ratio elemental / default.

    python benchmarks/bench_xla_emitters.py [--repeats 5] [--batch 64] [--frames 30]

Run it without ``XLA_FLAGS`` naming the option (the ``jaxpix`` command's, or the tests'),
so that the default side is XLA's default.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

import jaxpix as jp
from jaxpix.train.trainer import init_state, l1_loss

OPTION = {"xla_cpu_use_fusion_emitters": False}


def _compare(name: str, fn, args, repeats: int) -> None:
    lowered = jax.jit(fn).trace(*args).lower()
    t = time.perf_counter()
    elemental = lowered.compile(compiler_options=OPTION)
    c_elemental = time.perf_counter() - t
    t = time.perf_counter()
    default = lowered.compile()
    c_default = time.perf_counter() - t
    for prog in (default, elemental):  # a first call's one-off costs stay out of the median
        jax.block_until_ready(prog(*args))
    times = {"default": [], "elemental": []}
    for _ in range(repeats):
        for key, prog in (("default", default), ("elemental", elemental)):
            t = time.perf_counter()
            jax.block_until_ready(prog(*args))
            times[key].append(time.perf_counter() - t)
    d, e = (float(np.median(times[k])) for k in ("default", "elemental"))
    print(f"| {name} | {c_default:.1f} -> {c_elemental:.1f} s | {d * 1e3:.0f} -> {e * 1e3:.0f} ms "
          f"| {e / d:.3f} |", flush=True)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--frames", type=int, default=30)
    args = ap.parse_args()
    if "xla_cpu_use_fusion_emitters" in os.environ.get("XLA_FLAGS", ""):
        raise SystemExit("XLA_FLAGS sets the fusion emitters: unset it to time XLA's default")
    # every compile timed here must compile: no persistent cache
    jax.config.update("jax_enable_compilation_cache", False)
    n, reps = args.batch, args.repeats
    # the process's one-off costs (the backend, the first compile) on neither side
    jax.jit(lambda x: x + 1).lower(1.0).compile()
    cam = jp.Camera(width=64, height=64)
    learned = jp.LearnedReference(jp.load_synthesizer(), s0=40.0)
    dyn = jp.CarFollowing(sbar=20.0)
    scene = jp.Scene(cam, jp.get_street("downtown"), jp.get_leader("red"))
    sim = jp.SimConfig(duration=args.frames / 10.0, fps=10.0)
    init = jp.InitialState(jnp.linspace(12.0, 30.0, n), 0.0, 0.0).broadcast()
    k = jnp.float32(jp.PAPER_GAIN)

    def cost(gain, ref):
        ctrl = jp.PixelController(gain, "generalized")
        runs = jax.vmap(lambda i: jp.simulate(scene, dyn, ctrl, i, reference=ref, config=sim))
        return jnp.mean(runs(init).x[:, :, 1] ** 2)

    forward = learned.with_autodiff(jp.Autodiff.FORWARD)
    loop = f"{n} runs x {args.frames} frames, 64 px"
    print("| program | compile, default -> elemental | run, default -> elemental | ratio |")
    print("|---|---|---|---|")
    _compare(f"oracle loop, {loop}", lambda g: cost(g, jp.OracleReference()), (k,), reps)
    _compare(f"learned loop, {loop}", lambda g: cost(g, learned), (k,), reps)
    _compare(f"learned loop's gradient, reverse mode, {loop}",
             jax.grad(lambda g: cost(g, learned)), (k,), max(1, reps // 2))  # fmt: skip
    _compare(f"learned loop's gradient, forward mode, {loop}",
             lambda g: jax.jvp(lambda h: cost(h, forward), (g,), (jnp.ones_like(g),))[1], (k,),
             max(1, reps // 2))  # fmt: skip
    cfg = jp.SynthConfig()
    params = init_state(cfg, optax.adam(1e-3), jax.random.key(0)).params
    rng = np.random.default_rng(0)
    img, tgt = (jnp.asarray(rng.uniform(0, 1, (n, 64, 64, 3)), jnp.float32) for _ in range(2))
    sbar = jnp.asarray(rng.uniform(10, 30, n), jnp.float32)
    _compare(f"synthesizer's L1 gradient, batch {n}",
             jax.grad(lambda p: l1_loss(cfg, p, sbar, img, tgt)), (params,), reps)  # fmt: skip
    _compare(f"synthesizer forward, batch {n}",
             lambda p: jp.Synthesizer(cfg, p).batch(img, sbar), (params,), reps)  # fmt: skip


if __name__ == "__main__":
    main()
