"""How far out the no-feedforward loop still pulls in: `quality.pull_in_limit` (the spacing up
to which the pixel force beats the cruise force, from the equilibrium outward) for the exact
reference, the shipped network and the rescaling warps, on the Fig. 9 cases (camera at 0 m),
generalized error, road plant, s from 4 to 100 m. A road-speed loop whose transient swings
past its pull-in limit loses ground and runs away.

python docs/ablation/pull_in.py [OUT_MD] [--snaps 0.85,0.5,0]
(default docs/ablation/pull_in.md, with pull_in.png beside it)
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import jaxpix as jp
from jaxpix.analysis import fig9
from jaxpix.files import figure, save_figure
from jaxpix.quality import PULL_IN_SLACK, Case, control_curves, equilibria, pull_in_limit

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("out", nargs="?", default="docs/ablation/pull_in.md")
ap.add_argument("--snaps", default="0.85,0.5,0")
args = ap.parse_args()
snaps = tuple(float(v) for v in args.snaps.split(","))
t0 = time.time()
synth = jp.load_synthesizer()
cases = tuple(Case(st, co) for st, co in fig9.CASES)
sbars = (10.0, 20.0)
dyn = jp.CarFollowing()
fbar2 = float(dyn.alpha2 * dyn.vbar)
s = np.arange(4.0, 100.0 + 1e-9, 0.5)
curves = {snap: control_curves(synth, cases, sbars, s, warp_snap=snap) for snap in snaps}
first = curves[snaps[0]]
k = "generalized"


def limit(u, sbar, near=None):
    _, eq = equilibria(s, u, sbar, fbar2, near_noff=near)
    v = pull_in_limit(s, u, fbar2, eq)
    if v is None:
        return "no equilibrium"
    return f"{eq:.1f} → " + ("≥ 100" if np.isinf(v) else f"{v:.1f}")


heads = ["exact", "B3g (shipped)"] + [f"warp, snap {v:g}" for v in snaps]
lines = [
    "No-feedforward equilibrium → pull-in limit (m): from the equilibrium outward, the spacing",
    f"up to which -u holds the cruise force ({fbar2:.0f} N, road plant; short of it by at most",
    f"{100 * PULL_IN_SLACK:g} % of it, `quality.PULL_IN_SLACK`), generalized error, camera at 0 m",
    "(≥ 100: to the grid's end),",
    f"64 x 64 px. Written by `{' '.join(['python', 'docs/ablation/pull_in.py', *sys.argv[1:]])}`",
    f"in {(time.time() - t0) / 60:.1f} min.",
    "",
    "| case | s̄ (m) | " + " | ".join(heads) + " |",
    "|---|---|" + "---|" * len(heads),
]
for i, case in enumerate(cases):
    for j, sbar in enumerate(sbars):
        star = first.star[k][i, j]
        _, o_eq = equilibria(s, star, sbar, fbar2)
        vals = [limit(star, sbar), limit(first.hat[k][i, j], sbar, o_eq)]
        vals += [limit(curves[v].warp[k][i, j], sbar, o_eq) for v in snaps]
        lines.append(f"| {case.street}/{case.colour} | {sbar:g} | " + " | ".join(vals) + " |")
Path(args.out).write_text("\n".join(lines) + "\n")
print("\n".join(lines))

fig, axes = figure(1, len(cases), figsize=(3.3 * len(cases), 3.3), sharey=True, squeeze=False)
for i, case in enumerate(cases):
    ax = axes[0, i]
    j = sbars.index(20.0)
    ax.plot(s, -first.star[k][i, j], "k:", lw=1.4, label="exact")
    ax.plot(s, -first.hat[k][i, j], "C0-", lw=1.2, label="B3g (shipped)")
    for c, v in enumerate(snaps):
        ax.plot(s, -curves[v].warp[k][i, j], f"C{c + 1}-", lw=0.9, label=f"warp, snap {v:g}")
    ax.axhline(fbar2, color="grey", lw=0.8)
    ax.axvline(20.0, color="k", ls="--", lw=0.6)
    ax.set_ylim(-500, 3000)
    ax.set_title(f"{case.street}/{case.colour}, s̄ = 20 m", fontsize=9)
    ax.set_xlabel("spacing s (m)")
axes[0, 0].set_ylabel("follower force -u (N); grey: cruise")
axes[0, -1].legend(fontsize=7)
fig.tight_layout()
save_figure(Path(args.out).with_suffix(".png"), fig)
