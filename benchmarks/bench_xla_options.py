"""XLA's CPU options, one set against another: each program lowered once and compiled twice
in one process (``compiler_options``), then both run alternately (median of repeats after a
first call). Prints the compile times (the candidate compiled first, so any one-off cost left
falls on it) and the run-time ratio candidate / base.

    python benchmarks/bench_xla_options.py --compare emitters   # XLA's default -> elemental
    python benchmarks/bench_xla_options.py --compare scheduler  # elemental -> + the scheduler
    python benchmarks/bench_xla_options.py --compare ynn        # elemental -> + fewer YNN kinds
    python benchmarks/bench_xla_options.py --compare command    # elemental -> the command's set

Presets (``COMPARISONS``): ``emitters``, XLA's default MLIR fusion emitters against the older
elemental ones (``xla_cpu_use_fusion_emitters=False``); the others start from the elemental
emitters and add XLA's plain scheduler in place of its concurrency-optimized one
(``scheduler``), YNNPACK for dot products only, not for convolutions and reductions
(``ynn``), or both (``command``: ``jaxpix.cli.XLA_CPU_FLAGS``). Options given here override
the process's ``XLA_FLAGS`` per compile; run it without ``XLA_FLAGS`` naming them.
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

_ELEMENTAL = {"xla_cpu_use_fusion_emitters": False}
_SCHEDULER = {"xla_cpu_enable_concurrency_optimized_scheduler": False}
# overwrite mode: the one kind kept (the flag's "-reduce,-individual_convolution")
_YNN = {"xla_cpu_experimental_ynn_fusion_type": "LIBRARY_FUSION_TYPE_INDIVIDUAL_DOT"}
COMPARISONS = {  # name: (base options, candidate options)
    "emitters": ({}, _ELEMENTAL),
    "scheduler": (_ELEMENTAL, {**_ELEMENTAL, **_SCHEDULER}),
    "ynn": (_ELEMENTAL, {**_ELEMENTAL, **_YNN}),
    "command": (_ELEMENTAL, {**_ELEMENTAL, **_SCHEDULER, **_YNN}),
}


def _compare(name: str, fn, args, repeats: int, base: dict, candidate: dict) -> None:
    lowered = jax.jit(fn).trace(*args).lower()
    t = time.perf_counter()
    cand = lowered.compile(compiler_options=candidate)
    c_cand = time.perf_counter() - t
    t = time.perf_counter()
    ref = lowered.compile(compiler_options=base)
    c_ref = time.perf_counter() - t
    for prog in (ref, cand):  # a first call's one-off costs stay out of the median
        jax.block_until_ready(prog(*args))
    times = {"base": [], "candidate": []}
    for _ in range(repeats):
        for key, prog in (("base", ref), ("candidate", cand)):
            t = time.perf_counter()
            jax.block_until_ready(prog(*args))
            times[key].append(time.perf_counter() - t)
    d, e = (float(np.median(times[k])) for k in ("base", "candidate"))
    print(f"| {name} | {c_ref:.1f} -> {c_cand:.1f} s | {d * 1e3:.0f} -> {e * 1e3:.0f} ms "
          f"| {e / d:.3f} |", flush=True)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--compare", choices=sorted(COMPARISONS), default="command")
    args = ap.parse_args()
    base, candidate = COMPARISONS[args.compare]
    named = [k for k in {**base, **candidate} if k in os.environ.get("XLA_FLAGS", "")]
    if named:
        raise SystemExit(f"XLA_FLAGS sets {', '.join(named)}: unset it to time the comparison")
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
    print(f"{args.compare}: {base} -> {candidate}")
    print("| program | compile, base -> candidate | run, base -> candidate | ratio |")
    print("|---|---|---|---|")
    opts = (base, candidate)
    _compare(f"oracle loop, {loop}", lambda g: cost(g, jp.OracleReference()), (k,), reps, *opts)
    _compare(f"learned loop, {loop}", lambda g: cost(g, learned), (k,), reps, *opts)
    _compare(f"learned loop's gradient, reverse mode, {loop}",
             jax.grad(lambda g: cost(g, learned)), (k,), max(1, reps // 2), *opts)  # fmt: skip
    _compare(f"learned loop's gradient, forward mode, {loop}",
             lambda g: jax.jvp(lambda h: cost(h, forward), (g,), (jnp.ones_like(g),))[1], (k,),
             max(1, reps // 2), *opts)  # fmt: skip
    cfg = jp.SynthConfig()
    params = init_state(cfg, optax.adam(1e-3), jax.random.key(0)).params
    rng = np.random.default_rng(0)
    img, tgt = (jnp.asarray(rng.uniform(0, 1, (n, 64, 64, 3)), jnp.float32) for _ in range(2))
    sbar = jnp.asarray(rng.uniform(10, 30, n), jnp.float32)
    l1_grad = jax.grad(lambda p: l1_loss(cfg, p, sbar, img, tgt))
    _compare(f"synthesizer's L1 gradient, batch {n}", l1_grad, (params,), reps, *opts)
    _compare(f"synthesizer forward, batch {n}",
             lambda p: jp.Synthesizer(cfg, p).batch(img, sbar), (params,), reps, *opts)  # fmt: skip


if __name__ == "__main__":
    main()
