"""How well a *warp of the frame's car* could do at 64 px, with everything else exact: the
rescaling warp of `jaxpix.quality` (the reference car's pixels resampled from where the frame
shows the car, the rest of the reference and the background exact), drawn toward the car's
centre by SNAP, scored by the control metric's no-feedforward equilibrium against the
oracle's (generalized error, worst case per split). No network is involved in these columns.

python docs/ablation/warp_reference.py [OUT_MD]   (default docs/ablation/warp_reference.md)
"""

import sys
from pathlib import Path

import numpy as np

import jaxpix as jp
from jaxpix.analysis import openloop
from jaxpix.quality import control_curves, control_metrics

SNAPS = (1.0, 0.85, 0.7, 0.5, 0.4, 0.3, 0.2)
SPLITS = ("train street, trained position", "held-out street", "held-out street and colour")
SBARS = (10.0, 15.0, 20.0, 25.0)

out = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/ablation/warp_reference.md")
synth = jp.load_synthesizer()  # its curves are not used here, only the exact and warp ones
cases = [c for c in openloop.control_cases() if c.split in SPLITS]
table = {}
for snap in SNAPS:
    curves = control_curves(synth, cases, SBARS, warp_snap=snap, progress=True)
    rows = [r for r in control_metrics(curves) if r["kind"] == "generalized"]
    for split in SPLITS:
        for sbar in SBARS:
            sel = [r for r in rows if r["split"] == split and r["sbar_m"] == sbar]
            table[split, sbar, snap] = (
                openloop.worst_noff(sel, "eq_noff_warp_rel_error"),
                sum(r["eq_noff_oracle_m"] is not None for r in sel),
                len(sel),
            )


def pct(v):
    if np.isnan(v):
        return "oracle: none"
    return "no root" if not np.isfinite(v) else f"{100 * v:.1f} %"


lines = [
    "Worst no-feedforward equilibrium error of the rescaling warp against the oracle's",
    "(generalized error; cases where the oracle has one, of all), by how far the sampled",
    "points are drawn toward the car's centre (snap 1: the geometric warp). Written by",
    "`python docs/ablation/warp_reference.py`.",
    "",
    "| cases | s̄ (m) | oracle has one | " + " | ".join(f"snap {s:g}" for s in SNAPS) + " |",
    "|---|---|---|" + "---|" * len(SNAPS),
]
for split in SPLITS:
    for sbar in SBARS:
        _, roots, n = table[split, sbar, SNAPS[0]]
        vals = " | ".join(pct(table[split, sbar, s][0]) for s in SNAPS)
        lines.append(f"| {split} | {sbar:g} | {roots} of {n} | {vals} |")
out.write_text("\n".join(lines) + "\n")
print("\n".join(lines))
