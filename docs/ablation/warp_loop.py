"""Does appearance flow's own construction carry the closed loop? The learned Fig. 9 of the
ablation table (both scenarios, s̄ = 10 and 20 m, its four cases, no feedforward) run with
`jaxpix.WarpReference` in place of the network: the reference car's pixels resampled from the
frame by the rescaling warp (the true spacing read, the sampled points drawn toward the car's
centre by SNAP), everything else exact. Scored as the table scores a row: the 95th percentile
over the run of |s_warp(t) - s_oracle(t)| against the oracle loop, worst case per s̄.

python docs/ablation/warp_loop.py [OUT_MD] [--size PX] [--snaps 1,0.85,0.5]
(runs in runs/warp_loop/; default docs/ablation/warp_loop.md at 64 px)
"""

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxpix as jp
from jaxpix.analysis import fig9
from jaxpix.renderer import draw_leader, render_background

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("out", nargs="?", default="docs/ablation/warp_loop.md")
ap.add_argument("--size", type=int, default=64, help="image size (px); 64: the shipped model's")
ap.add_argument("--snaps", default="1,0.85,0.5")
ap.add_argument("--runs", default="runs/warp_loop", help="where the loops' outputs go")
args = ap.parse_args()
snaps = tuple(float(v) for v in args.snaps.split(","))
runs = Path(args.runs)
seconds = []  # each run set's own time, also when read back


def loops(d: Path, references, snap=None):
    """The run set's rows and spacing curves by (reference, error, street, colour, s̄)."""
    if not (d / "fig9.json").exists():  # a killed run resumes where it stopped
        t = time.time()
        fig9.run(d, scenario=fig9.SCENARIOS[d.name.split("_")[0]], references=references,
                 size=args.size, warp_snap=snap)  # fmt: skip
        (d / "seconds.txt").write_text(f"{time.time() - t:.1f}\n")
    seconds.append(float((d / "seconds.txt").read_text()))
    rows = json.loads((d / "fig9.json").read_text())
    spacing = np.load(d / "fig9_spacing.npz")["spacing"]
    key = lambda r: (r["reference"], r["controller"], r["street"], r["colour"], r["sbar_m"])  # noqa: E731
    return {key(r): (r, spacing[i]) for i, r in enumerate(rows)}


results = {}  # (scenario, snap) -> the warp's rows, each with its p95 against the oracle
reach = {}  # (scenario, s̄) -> the oracle's largest spacing per case (generalized), m
for sc in ("seed", "road"):
    oracle = loops(runs / f"{sc}_{args.size}px_oracle", ("oracle",))
    for sbar in (10.0, 20.0):
        reach[sc, sbar] = [s.max() for (_, k, *_, sb), (_, s) in oracle.items()
                           if k == "generalized" and sb == sbar]  # fmt: skip
    for snap in snaps:
        warp = loops(runs / f"{sc}_{args.size}px_snap{snap:g}", ("warp",), snap)
        rows = []
        for (ref, *case), (r, s) in warp.items():
            if ref == "warp":
                o = oracle["oracle", *case][1]
                rows.append({**r, "p95_vs_oracle_m": float(np.percentile(np.abs(s - o), 95))})
        results[sc, snap] = rows
minutes = sum(seconds) / 60


def cell(rows, sbar, kind):
    sel = [r for r in rows if r["controller"] == kind and r["sbar_m"] == sbar]
    p95 = [r["p95_vs_oracle_m"] for r in sel]
    worst = max(p95) if all(np.isfinite(p95)) else float("inf")
    far = sum(r["final_spacing_m"] > 3 * sbar for r in sel)
    hits = sum(r["collided"] for r in sel)
    per = ", ".join(f"{v:.2f}" for v in p95)
    return f"{worst:.2f} ({per}){f'; {far} end past 3 s̄' if far else ''}" + (
        f"; {hits} collide" if hits else ""
    )


cases = ", ".join(f"{st}/{co}" for st, co in fig9.CASES)
lines = [
    f"The ablation's Fig. 9 with the rescaling warp as the reference ({args.size} x "
    f"{args.size} px): the 95th percentile over the run of |s_warp(t) - s_oracle(t)| (m),",
    f"worst case, then per case ({cases}); 'end past 3 s̄': runs away or settles far out. The",
    "table's targets: 1 m at s̄ = 10 m and 2 m at s̄ = 20 m. Written by",
    f"`{' '.join(['python', 'docs/ablation/warp_loop.py', *sys.argv[1:]])}`; the run sets took",
    f"{minutes:.1f} min (kept in {runs}, and read back, not run again, by a second call).",
    "",
    "| scenario | error | snap | s̄ = 10 m | s̄ = 20 m |",
    "|---|---|---|---|---|",
]
for sc in ("seed", "road"):
    for kind in ("generalized", "plain"):
        for snap in snaps:
            rows = results[sc, snap]
            lines.append(f"| {sc} | {kind} | {snap:g} | {cell(rows, 10.0, kind)} | "
                         f"{cell(rows, 20.0, kind)} |")  # fmt: skip
lines += ["", "The oracle loop's largest spacing over the run (generalized, per case, m), the"
          " spacings the warp has to match it through:", ""]  # fmt: skip
lines += [f"- {sc}, s̄ = {sb:g} m: " + ", ".join(f"{v:.1f}" for v in reach[sc, sb])
          for sc in ("seed", "road") for sb in (10.0, 20.0)]  # fmt: skip

# What the frame offers a resampling: a bilinear sample is a convex mix of frame pixels, so
# no sample is more car than the frame's most-covered pixel.
cam = jp.Camera(width=args.size, height=args.size)
leader = jp.get_leader("red")
bg = render_background(cam, jp.get_street("harbour"), 0.0)
cover = jax.jit(jax.vmap(lambda s: draw_leader(cam, leader, s, bg)[1]))
spacings = (10.0, 20.0, 25.0, 30.0, 40.0, 60.0, 80.0)
sil = np.asarray(cover(jnp.asarray(spacings)))
lines += [
    "",
    "The car in the frame (harbour/red, camera at 0 m): its area in pixels (the sum of its",
    "coverage), its fully covered pixels (coverage > 0.99) and its largest coverage, the most",
    "car any bilinear sample of the frame can hold:",
    "",
    "| s (m) | " + " | ".join(f"{v:g}" for v in spacings) + " |",
    "|---|" + "---|" * len(spacings),
    "| area (px) | " + " | ".join(f"{a.sum():.1f}" for a in sil) + " |",
    "| full pixels | " + " | ".join(f"{int((a > 0.99).sum())}" for a in sil) + " |",
    "| largest coverage | " + " | ".join(f"{a.max():.2f}" for a in sil) + " |",
]
Path(args.out).write_text("\n".join(lines) + "\n")
print("\n".join(lines))
