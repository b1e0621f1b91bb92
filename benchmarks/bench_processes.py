"""A learned sweep in one process on all of this machine's cores, against the same sweep split
over several processes on the same machine, each pinned to its own cores (CPU affinity set
before JAX starts, so XLA sizes its thread pool to them). Does one process keep the cores
busy, or do independent processes get more frames through?

    python -m benchmarks.bench_processes [--runs 128] [--workers 2] [--duration 5] [--rounds 2]

Every worker compiles first, then all start timing together (a file barrier), so compilation
is not in the times; a round runs the single process, then the split one; ``--rounds`` rounds
alternate them (this machine's speed drifts). Prints frames per second of each and their
ratio, and the largest difference between the two runs' per-run results (the split is a
partition of the same initial conditions). Run it with the command's XLA options:
``XLA_FLAGS="$(python -c 'import jaxpix.cli as c; print(" ".join(c.XLA_CPU_FLAGS))')"``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _worker(args) -> None:
    os.sched_setaffinity(0, {int(c) for c in args.cores.split(",")})
    import jax

    import jaxpix as jp
    from benchmarks.suite import BenchSettings, make_problem

    p = make_problem(BenchSettings(duration=args.duration))
    x0s = jax.tree_util.tree_map(lambda a: a[args.start : args.stop], p.inits(args.runs))

    def run(x):
        return jp.sweep(p.scene, p.dyn, p.ctrl, x, reference=p.ref, config=p.sim, chunk=64,
                        progress=False)  # fmt: skip

    run(jax.tree_util.tree_map(lambda a: a[:64], x0s))  # compile
    bar = Path(args.barrier)
    (bar / f"ready{args.start}").touch()
    while not (bar / "go").exists():
        time.sleep(0.01)
    times = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        summ = run(x0s)
        jax.block_until_ready(summ)
        times.append(time.perf_counter() - t)
    out = {"times": times, "frames": (args.stop - args.start) * p.sim.n_frames,
           "bound": np.asarray(summ.ultimate_bound_state).tolist(),
           "threads": len(os.sched_getaffinity(0))}  # fmt: skip
    Path(args.out).write_text(json.dumps(out))


def _launch(shares, cores, args) -> dict:
    """Run one worker per (start, stop) share on its cores; wall time of the timed part."""
    with tempfile.TemporaryDirectory() as d:
        procs, outs = [], []
        for (start, stop), c in zip(shares, cores, strict=True):
            out = Path(d) / f"out{start}.json"
            cmd = [sys.executable, "-m", "benchmarks.bench_processes", "--worker",
                   "--cores", c, "--start", str(start), "--stop", str(stop),
                   "--runs", str(args.runs), "--duration", str(args.duration),
                   "--repeats", str(args.repeats), "--barrier", d, "--out", str(out)]  # fmt: skip
            procs.append(subprocess.Popen(cmd))
            outs.append(out)
        while not all((Path(d) / f"ready{s}").exists() for s, _ in shares):
            if any(pr.poll() not in (None, 0) for pr in procs):
                raise SystemExit("a worker failed")
            time.sleep(0.05)
        (Path(d) / "go").touch()
        for pr in procs:
            if pr.wait() != 0:
                raise SystemExit("a worker failed")
        res = [json.loads(o.read_text()) for o in outs]
    # the runs overlap in time: the slowest worker's time is the split sweep's
    per_repeat = np.max([r["times"] for r in res], axis=0)
    frames = sum(r["frames"] for r in res)
    return {"s": float(np.median(per_repeat)), "fps": frames / float(np.median(per_repeat)),
            "bound": np.concatenate([r["bound"] for r in res])}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=128)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=2)
    for name in ("--cores", "--barrier", "--out"):
        ap.add_argument(name, help=argparse.SUPPRESS)
    for name in ("--start", "--stop"):
        ap.add_argument(name, type=int, help=argparse.SUPPRESS)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return _worker(args)
    cores = sorted(os.sched_getaffinity(0))
    if args.runs % (64 * args.workers) or len(cores) % args.workers:
        raise SystemExit("--runs must be a multiple of 64 x --workers, and the cores divisible")
    k = len(cores) // args.workers
    groups = [",".join(map(str, cores[i * k : (i + 1) * k])) for i in range(args.workers)]
    step = args.runs // args.workers
    split_shares = [(i * step, (i + 1) * step) for i in range(args.workers)]
    print(f"{args.runs} runs x {args.duration:g} s, {len(cores)} cores; "
          f"split: {args.workers} processes on cores {groups}")  # fmt: skip
    ratios = []
    for r in range(args.rounds):
        one = _launch([(0, args.runs)], [",".join(map(str, cores))], args)
        split = _launch(split_shares, groups, args)
        ratios.append(split["fps"] / one["fps"])
        diff = float(np.max(np.abs(one["bound"] - split["bound"])))
        print(f"round {r + 1}: one process {one['fps']:.0f} frames/s ({one['s']:.2f} s), "
              f"{args.workers} processes {split['fps']:.0f} frames/s ({split['s']:.2f} s): "
              f"throughput ratio {ratios[-1]:.3f}; largest difference in the runs' ultimate "
              f"bound {diff:.2g}")  # fmt: skip
    print(f"throughput ratio, split / one process: {', '.join(f'{x:.3f}' for x in ratios)}")


if __name__ == "__main__":
    main()
