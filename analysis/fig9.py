"""The paper's Fig. 9 scenario with the exact (oracle) reference: both cars at rest 10 m apart,
the leader pulling away on a constant throttle, s̄ = 10 m and 20 m, plain and generalized
controllers with the paper's gain, on a training and a held-out street.

    python -m analysis.fig9 [-o DIR] [--size 64] [--duration 60] [--fps 40]

Writes ``fig9.json``, ``fig9.md`` (table) and ``fig9.png`` (spacing against time). Also gives
each setting's equilibrium spacing: where the pixel controller's force holds the follower at
the leader's cruise speed (the steady-state offset a pure pixel controller leaves).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jaxpix as jp  # noqa: E402
from jaxpix.stability import summary_dict  # noqa: E402


def equilibrium_spacing(scene, dyn, ctrl, s_grid) -> float | None:
    """Spacing at which the controller's force error holds the follower at cruise speed:
    ``applied(u(s)) = 0`` with both cars at ``vbar``; None if no crossing on ``s_grid``."""
    ref = jp.OracleReference()

    def residual(s):
        x = dyn.state(s, dyn.vbar, dyn.vbar)
        return dyn.applied(ctrl.output(scene, dyn, ref, x, 0.0))

    r = np.asarray(jax.jit(jax.vmap(residual))(jnp.asarray(s_grid)))
    # roots: grid points where the residual is exactly 0, and sign changes between points
    exact = [(float(s_grid[i]), i) for i in np.nonzero(r == 0)[0]]
    change = np.nonzero(r[:-1] * r[1:] < 0)[0]
    crossings = [
        (float(s_grid[i] - r[i] * (s_grid[i + 1] - s_grid[i]) / (r[i + 1] - r[i])), i)
        for i in change
    ]
    roots = exact + crossings
    if not roots:
        return None
    return min(roots, key=lambda root: abs(root[0] - float(dyn.sbar)))[0]  # nearest sbar


def run(
    out_dir, *, size=64, duration=60.0, fps=40.0, streets=("downtown", "harbour"), feedforward=False
) -> list[dict]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    camera = jp.Camera(width=size, height=size)
    cfg = jp.SimConfig(duration=duration, fps=fps)
    rows, curves = [], []
    for street in streets:
        scene = jp.Scene(camera, jp.get_street(street), jp.get_leader("red"))
        for sbar in (10.0, 20.0):
            dyn = jp.CarFollowing(sbar=sbar, feedforward=feedforward)
            x0 = dyn.state(10.0, 0.0, 0.0)  # both at rest, 10 m apart
            for kind in ("plain", "generalized"):
                ctrl = jp.PixelController(jp.PAPER_GAIN, kind)
                traj = jp.simulate(scene, dyn, ctrl, x0, config=cfg)
                summ = summary_dict(jp.summarize(traj, sbar))
                s_eq = equilibrium_spacing(scene, dyn, ctrl, np.linspace(4.0, 60.0, 281))
                split = "train" if street in jp.TRAIN_STREETS else "held-out"
                rows.append(
                    {
                        "street": street,
                        "split": split,
                        "sbar_m": sbar,
                        "controller": kind,
                        "final_spacing_m": float(traj.spacing[-1]),
                        "equilibrium_spacing_m": s_eq,
                        **summ,
                    }
                )
                curves.append(
                    (
                        f"{street} s̄={sbar:g} {kind}",
                        np.asarray(traj.t),
                        np.asarray(traj.spacing),
                        sbar,
                    )
                )
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for label, t, s, sbar in curves:
        ax = axes[0 if sbar == 10.0 else 1]
        ax.plot(t, s, label=label.split(" s̄")[0] + " " + label.split()[-1])
        ax.axhline(sbar, color="k", ls="--", lw=1)
        ax.set_title(f"s̄ = {sbar:g} m (oracle reference, K = paper's)")
        ax.set_xlabel("time (s)")
    axes[0].set_ylabel("spacing (m)")
    axes[1].legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig9.png", dpi=110)
    plt.close(fig)
    (out / "fig9.json").write_text(json.dumps(rows, indent=2))
    keys = (
        "street",
        "split",
        "sbar_m",
        "controller",
        "final_spacing_m",
        "steady_state_error_m",
        "overshoot_m",
        "settling_time_s",
        "ultimate_bound_m",
        "equilibrium_spacing_m",
        "collided",
    )
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        lines.append(
            "| "
            + " | ".join(f"{r[k]:.2f}" if isinstance(r[k], float) else str(r[k]) for k in keys)
            + " |"
        )
    (out / "fig9.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="fig9")
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--fps", type=float, default=40.0)
    ap.add_argument("--feedforward", action="store_true")
    args = ap.parse_args()
    run(
        args.output,
        size=args.size,
        duration=args.duration,
        fps=args.fps,
        feedforward=args.feedforward,
    )


if __name__ == "__main__":
    main()
