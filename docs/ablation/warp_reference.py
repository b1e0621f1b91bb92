"""How well a *warp of the frame's car* could do at 64 px, with everything else exact: the
rescaling warp of `jaxpix.quality` (the reference car's pixels resampled from where the frame
shows the car, the rest of the reference and the background exact), drawn toward the car's
centre by SNAP, scored by the control metric's no-feedforward equilibrium against the
oracle's (generalized error, worst case per split). No network is involved in these columns.

python docs/ablation/warp_reference.py [OUT_MD] [--size PX] [--snaps 1,0.7,...]
(default docs/ablation/warp_reference.md at 64 px; --size 128, the paper's resolution, was
docs/ablation/warp_reference_128.md)
"""

import argparse
import sys
from pathlib import Path

import jax
import numpy as np

import jaxpix as jp
from jaxpix.analysis import openloop
from jaxpix.quality import control_curves, control_metrics

SPLITS = ("train street, trained position", "held-out street", "held-out street and colour")
SBARS = (10.0, 15.0, 20.0, 25.0)

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("out", nargs="?", default="docs/ablation/warp_reference.md")
ap.add_argument("--size", type=int, default=64, help="image size (px); 64: the shipped model's")
ap.add_argument("--snaps", default="1,0.85,0.7,0.5,0.4,0.3,0.2")
args = ap.parse_args()
SNAPS = tuple(float(v) for v in args.snaps.split(","))
out = Path(args.out)
# The synthesizer's curves are not used here, only the exact and warp ones; it sets the size.
NOTE = "; the network only sets the size, its curves are not used"
if args.size == 64:
    synth = jp.load_synthesizer()
else:
    synth = jp.Synthesizer.init(jp.SynthConfig(size=args.size), jax.random.key(0))
cases = [c for c in openloop.control_cases() if c.split in SPLITS]
table, ff, eps2 = {}, {}, {}
for snap in SNAPS:
    curves = control_curves(synth, cases, SBARS, warp_snap=snap, progress=True)
    eps2[snap] = openloop.eps2_s10(curves, "warp")
    rows = [r for r in control_metrics(curves) if r["kind"] == "generalized"]
    for split in SPLITS:
        for sbar in SBARS:
            sel = [r for r in rows if r["split"] == split and r["sbar_m"] == sbar]
            table[split, sbar, snap] = (
                openloop.worst_noff(sel, "eq_noff_warp_rel_error"),
                sum(r["eq_noff_oracle_m"] is not None for r in sel),
                len(sel),
            )
            ff[split, sbar, snap] = openloop.worst(r["eq_ff_warp_rel_error"] for r in sel)


def pct(v):
    if np.isnan(v):
        return "oracle: none"
    return "no root" if not np.isfinite(v) else f"{100 * v:.1f} %"


lines = [
    "Worst no-feedforward equilibrium error of the rescaling warp against the oracle's",
    "(generalized error; cases where the oracle has one, of all), by how far the sampled",
    "points are drawn toward the car's centre (snap 1: the geometric warp). Written by",
    f"`{' '.join(['python', 'docs/ablation/warp_reference.py', *sys.argv[1:]])}`"
    f" ({args.size} x {args.size} px{'' if args.size == 64 else NOTE}).",
    "",
    "| cases | s̄ (m) | oracle has one | " + " | ".join(f"snap {s:g}" for s in SNAPS) + " |",
    "|---|---|---|" + "---|" * len(SNAPS),
]
for split in SPLITS:
    for sbar in SBARS:
        _, roots, n = table[split, sbar, SNAPS[0]]
        vals = " | ".join(pct(table[split, sbar, s][0]) for s in SNAPS)
        lines.append(f"| {split} | {sbar:g} | {roots} of {n} | {vals} |")
lines += [
    "",
    "The same warp's worst equilibrium error *with* feedforward (u = 0) against s̄ (the target:",
    "5 %), and its ε2 as `jaxpix analyze` measures the learned one's (generalized error,",
    f"{openloop.EPS2_CASE[0]}/{openloop.EPS2_CASE[1]}, s̄ = 10 m, x2 in "
    f"[{openloop.EPS2_REGION[0]:g}, {openloop.EPS2_REGION[1]:g}] m;"
    " the target: 468 N):",
    "",
    "| cases | s̄ (m) | " + " | ".join(f"snap {s:g}" for s in SNAPS) + " |",
    "|---|---|" + "---|" * len(SNAPS),
]
for split in SPLITS:
    for sbar in SBARS:
        vals = " | ".join(pct(ff[split, sbar, s]) for s in SNAPS)
        lines.append(f"| {split} | {sbar:g} | {vals} |")
lines.append("| ε2 (N) | 10 | " + " | ".join(f"{eps2[s]:.0f}" for s in SNAPS) + " |")
out.write_text("\n".join(lines) + "\n")
print("\n".join(lines))
