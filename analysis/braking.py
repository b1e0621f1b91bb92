"""Braking sweeps: the leader cruises, then brakes to a stop at several decelerations, while
the pixel loop (oracle and learned reference) runs from a grid of initial conditions.

    python -m analysis.braking [-o docs/braking] [--decels 1,2,3,4,6,8] [--grid 7x7]

The road plant, no feedforward (the pixel error alone drives the throttle, as in the seed's
runs), generalized error, the paper's gain, s̄ = 20 m; the proportional controller (``P``) and
the same with a derivative term on the frame-to-frame change of the error image (``PD``,
``kd = 3 s x K``), whose pixel derivative carries the closing speed. Both cars start at cruise speed
(follower speed offset over the grid's x3), the leader brakes at ``--at`` seconds. Per
deceleration and reference: collision rate, the smallest and the median of each run's minimum
spacing, as ``braking.json`` and ``braking.png``.

The controller has no feedforward of the leader's braking: it reacts only to what the camera
shows, the gap closing. Even an ideal follower that braked at full force the instant the
leader did needs a gap of ``v^2/2 (1/a_f - 1/D)`` when the leader's deceleration ``D`` beats
its own best ``a_f`` (``force_max / m2`` plus drag); the figure draws that kinematic floor, so
a collision above it is the sensing loop's fault and one below it the plant's.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jaxpix as jp  # noqa: E402
from analysis.runs import json_ready  # noqa: E402
from jaxpix.images import atomic_write  # noqa: E402


def kinematic_floor(dyn: jp.CarFollowing, v: float, decel: float) -> float:
    """The smallest gap (m) at which a follower at ``v`` m/s, braking with all its force
    (and drag) from the moment the leader starts braking at ``decel`` m/s^2, still stops short
    of it (stopping distances integrated numerically; 0 when the follower brakes harder)."""
    dt = 1e-3

    def stop_dist(a_fn):
        x, u = 0.0, v
        while u > 0:
            x += u * dt
            u -= a_fn(u) * dt
        return x

    leader = stop_dist(lambda u: decel + float(dyn.alpha1 / dyn.m1) * u)
    follower = stop_dist(lambda u: float(dyn.force_max / dyn.m2) + float(dyn.alpha2 / dyn.m2) * u)
    return max(0.0, follower - leader)


def run(
    out_dir,
    *,
    decels=(1.0, 2.0, 3.0, 4.0, 6.0, 8.0),
    references=("oracle", "learned"),
    controllers=("P", "PD"),
    sbar=20.0,
    at=8.0,
    duration=25.0,
    fps=20.0,
    grid=(7, 7),
    x2_range=(-8.0, 8.0),
    x3_range=(-2.0, 2.0),
    street="harbour",
    colour="red",
    checkpoint=None,
    progress=True,
) -> dict:
    out = Path(out_dir)
    synth = jp.load_synthesizer(checkpoint) if "learned" in references else None
    size = synth.config.size if synth is not None else 64
    camera = jp.Camera(width=size, height=size)
    scene = jp.Scene(camera, jp.get_street(street), jp.get_leader(colour))
    ctrls = {
        "P": jp.PixelController(jp.PAPER_GAIN, "generalized"),
        "PD": jp.PixelController(jp.PAPER_GAIN, "generalized", kd=3.0 * jp.PAPER_GAIN),
    }
    cfg = jp.SimConfig(duration=duration, fps=fps)
    refs = {"oracle": jp.OracleReference()}
    if synth is not None:
        refs["learned"] = jp.LearnedReference(synth, background="synth")
    base = jp.plant(jp.Plant.ROAD, sbar=sbar, feedforward=False)
    inits = jp.initial_grid(base, x2_range, x3_range, grid)
    rows = []
    per_run = {}
    t0 = time.perf_counter()
    jobs = [(r, c, d) for r in references for c in controllers for d in decels]
    for ref_name, ctrl_name, d in jobs:
        dyn = base.replace(profile=jp.LeaderProfile.braking(at, d))
        summ = jp.sweep(scene, dyn, ctrls[ctrl_name], inits, reference=refs[ref_name],
                        config=cfg, progress=progress)  # fmt: skip
        smin = np.asarray(summ.min_spacing_m)
        col = np.asarray(summ.collided)
        rows.append({
            "reference": ref_name, "controller": ctrl_name, "decel_mps2": d,
            "runs": int(col.size),
            "collision_rate": float(col.mean()),
            "min_spacing_m": float(smin.min()),
            "median_min_spacing_m": float(np.median(smin)),
            "kinematic_floor_m": kinematic_floor(base, float(base.vbar), d),
        })  # fmt: skip
        per_run[f"{ref_name}/{ctrl_name}@{d:g}"] = {"min_spacing_m": smin, "collided": col}
    wall = time.perf_counter() - t0
    result = {
        "settings": {
            "plant": "road",
            "sbar_m": sbar,
            "brake_at_s": at,
            "duration_s": duration,
            "fps": fps,
            "grid": list(grid),
            "x2_range_m": list(x2_range),
            "x3_range_mps": list(x3_range),
            "street": street,
            "colour": colour,
            "controllers": "generalized error, paper's gain, no feedforward; PD: kd = 3 s x K",
        },  # fmt: skip
        "initial_spacing_m": np.asarray(inits.spacing),
        "initial_follower_speed_mps": np.asarray(inits.follower_speed),
        "rows": rows,
        "runs": per_run,
        "wall_time_s": wall,
    }
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(json_ready(result), indent=1)
    atomic_write(out / "braking.json", lambda p: Path(p).write_text(text))
    _plot(result, out / "braking.png", decels, [(r, c) for r in references for c in controllers],
          grid, inits)  # fmt: skip
    atomic_write(out / "braking.md", lambda p: Path(p).write_text(markdown(rows)))
    return result


def _plot(result, path, decels, pairs, grid, inits):
    ncol = 1 + (len(pairs) + 1) // 2
    fig, axes = plt.subplots(2, ncol, figsize=(4.6 * ncol, 7.6), squeeze=False)
    ax = axes[0, 0]
    for ref, ctrl in pairs:
        rs = [r for r in result["rows"] if (r["reference"], r["controller"]) == (ref, ctrl)]
        ax.plot([r["decel_mps2"] for r in rs], [r["collision_rate"] for r in rs],
                "o-" if ctrl == "P" else "s--", label=f"{ref}, {ctrl}")  # fmt: skip
    ax.set_xlabel("leader deceleration (m/s²)")
    ax.set_ylabel("fraction of runs that collide")
    ax.set_ylim(-0.03, 1.03)
    ax.legend(fontsize=8)
    axes[1, 0].axis("off")
    n2, n3 = grid
    s0 = np.asarray(inits.spacing).reshape(n2, n3)[:, 0]
    v0 = np.asarray(inits.follower_speed).reshape(n2, n3)[0]
    floors = [row["kinematic_floor_m"] for row in result["rows"][: len(decels)]]
    for k, (ref, ctrl) in enumerate(pairs):
        ax = axes[k % 2, 1 + k // 2]
        m = np.array([result["runs"][f"{ref}/{ctrl}@{d:g}"]["min_spacing_m"].reshape(n2, n3)
                      .min(1) for d in decels])  # fmt: skip
        im = ax.imshow(m, origin="lower", aspect="auto", cmap="RdYlGn", vmin=0, vmax=s0.max(),
                       extent=(s0.min(), s0.max(), -0.5, len(decels) - 0.5))  # fmt: skip
        ax.step(floors, range(len(decels)), "k--", where="mid",
                label="kinematic floor (ideal follower)")  # fmt: skip
        ax.set_xlim(0.0, s0.max() + 1.0)
        ax.set_yticks(range(len(decels)), [f"{d:g}" for d in decels])
        ax.set_xlabel("initial spacing (m)")
        ax.set_ylabel("leader deceleration (m/s²)")
        ax.set_title(f"{ref}, {ctrl}: worst min spacing, follower at "
                     f"{v0.min():.1f}–{v0.max():.1f} m/s", fontsize=8)  # fmt: skip
        ax.legend(fontsize=7, loc="upper right")
        fig.colorbar(im, ax=ax, label="minimum spacing (m); 1 m = collision")
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=100))
    plt.close(fig)


def markdown(rows) -> str:
    lines = [
        "| reference | controller | deceleration (m/s²) | collision rate | min spacing (m) | "
        "median min spacing (m) | kinematic floor (m) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['reference']} | {r['controller']} | {r['decel_mps2']:g} | "
            f"{r['collision_rate']:.2f} | {r['min_spacing_m']:.2f} | "
            f"{r['median_min_spacing_m']:.2f} | {r['kinematic_floor_m']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="docs/braking")
    ap.add_argument("--decels", default="1,2,3,4,6,8", help="m/s^2, comma-separated")
    ap.add_argument("--references", default="oracle,learned")
    ap.add_argument("--controllers", default="P,PD")
    ap.add_argument("--grid", default="7x7")
    ap.add_argument("--checkpoint")
    args = ap.parse_args()
    n2, n3 = (int(v) for v in args.grid.split("x"))
    res = run(args.output, decels=tuple(float(v) for v in args.decels.split(",")),
              references=tuple(args.references.split(",")), grid=(n2, n3),
              controllers=tuple(args.controllers.split(",")),
              checkpoint=args.checkpoint)  # fmt: skip
    print(markdown(res["rows"]))
    print(f"{res['wall_time_s']:.0f} s")


if __name__ == "__main__":
    main()
