"""Where a vmapped learned closed loop's time goes, from XLA's own profile: the per-fusion
times of the compiled program (``jax.profiler`` trace), per frame, each with its output shape
and the JAX operation it came from (the HLO metadata). Timing parts alone (the bench's "where
a frame goes") cannot see what XLA does once they are fused into one loop.

    python -m benchmarks.profile_loop [--batch 64] [--frames 20] [--top 30] [--gradient]

``--gradient`` profiles the reverse-mode gradient of a closed-loop cost (mean squared x1)
with respect to the gain instead. Run it as the ``jaxpix`` command runs, with its XLA options:
``XLA_FLAGS="$(python -c 'import jaxpix.cli as c; print(" ".join(c.XLA_CPU_FLAGS))')"``.
Times from one trace of ``--repeats`` calls; on a noisy machine, compare fusions within one run.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import re
import tempfile

import jax
import jax.numpy as jnp

import jaxpix as jp
from benchmarks.suite import BenchSettings, make_problem


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--gradient", action="store_true")
    args = ap.parse_args()
    p = make_problem(BenchSettings(duration=args.frames / 10.0))
    x0 = p.inits(args.batch)

    def cost(gain):
        ctrl = p.ctrl.replace(gain=gain)
        sim = lambda x: jp.simulate(p.scene, p.dyn, ctrl, x, reference=p.ref, config=p.sim)  # noqa: E731
        return jnp.mean(jax.vmap(sim)(x0).x[:, :, 1] ** 2)

    fn = jax.jit(jax.grad(cost) if args.gradient else cost)
    k = jnp.float32(jp.PAPER_GAIN)
    compiled = fn.lower(k).compile()
    jax.block_until_ready(compiled(k))  # one call outside the trace
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            for _ in range(args.repeats):
                jax.block_until_ready(compiled(k))
        (path,) = glob.glob(f"{d}/**/*.trace.json.gz", recursive=True)
        events = json.load(gzip.open(path))["traceEvents"]
    total, count = collections.Counter(), collections.Counter()
    for e in events:
        if e.get("ph") == "X" and "dur" in e:
            total[e["name"]] += e["dur"]
            count[e["name"]] += 1
    meta = {}
    for line in compiled.as_text().splitlines():
        m = re.match(r"\s+%(\S+) = (\S+) .*op_name=\"([^\"]+)\"", line)
        if m:
            meta[m.group(1)] = (m.group(2).split("{")[0], "/".join(m.group(3).split("/")[-3:]))
    per = args.repeats * p.sim.n_frames * 1e3  # microseconds -> ms per frame
    what = "gradient" if args.gradient else "forward loop"
    wall = total["ThunkExecutor::Execute (wait for completion)"] / per
    print(f"{what}, {args.batch} runs x {p.sim.n_frames} frames: {wall:.2f} ms per frame")
    print("| ms per frame | calls per frame | fusion | output | from |")
    print("|---|---|---|---|---|")
    shown = 0
    for name, us in total.most_common():
        if name.startswith("$") or "Thunk" in name or name not in meta:
            continue
        shape, origin = meta[name]
        print(f"| {us / per:.3f} | {count[name] / (args.repeats * p.sim.n_frames):.1f} | {name} "
              f"| {shape} | {origin} |")  # fmt: skip
        shown += 1
        if shown == args.top:
            break


if __name__ == "__main__":
    main()
