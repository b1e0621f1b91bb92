"""The ``seed`` plant: eq. (1)'s first-order leader model fitted to the leader's speed in the
seed paper's CARLA runs (throttle 0.2, from rest; the authors' logs).

    python -m jaxpix.analysis.seed_plant [-o docs/seed_plant]

Model class: ``m1 dv1/dt = f1 - alpha1 v1`` with ``f1`` constant, the leader's row of eq. (1),
so ``v1(t) = vbar (1 - exp(-t / tau))`` from its start, ``tau = m1 / alpha1``. Least squares
(scipy) over (vbar, tau) on the logged points gives the constants in ``jaxpix.dynamics``
(``SEED_VBAR``, ``SEED_TAU``); speed alone fixes tau, not the mass (1500 kg assumed). Writes
``seed_plant.json`` (fit, residuals) and ``seed_plant.png`` (fit against the points, and the
simulated leader of ``jaxpix.plant("seed")`` on the seed profile).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

# The leader's logged speed, seconds after it starts (1.5 s into the run), m/s.
LOG_T = np.array([0.0, 0.5, 1.5, 2.5, 3.5, 6.5, 8.5, 18.0, 60.0])
LOG_V = np.array([0.0, 0.46, 0.82, 0.90, 0.98, 1.13, 1.15, 1.18, 1.25])
START_S = 1.5


def fit() -> dict:
    """Least-squares (vbar m/s, tau s) of the first-order model, with its residuals."""
    from scipy.optimize import least_squares

    def resid(p):
        return p[0] * (1.0 - np.exp(-LOG_T / p[1])) - LOG_V

    sol = least_squares(resid, [1.2, 1.0])
    if not sol.success:
        raise RuntimeError(f"the seed plant fit did not converge: {sol.message}")
    r = resid(sol.x)
    return {
        "model": "v1(t) = vbar (1 - exp(-t / tau)), t from the leader's start",
        "vbar_mps": float(sol.x[0]),
        "tau_s": float(sol.x[1]),
        "rms_residual_mps": float(np.sqrt(np.mean(r**2))),
        "max_abs_residual_mps": float(np.max(np.abs(r))),
        "points": [
            {"t_s": float(t), "v_mps": float(v), "residual_mps": float(e)}
            for t, v, e in zip(LOG_T, LOG_V, r, strict=True)
        ],
    }


def simulated_leader(duration: float = 200.0, fps: float = 20.0):
    """Times (s) and leader speeds (m/s) of ``jaxpix.plant("seed")`` on the seed profile."""
    import jaxpix as jp

    dyn = jp.plant(jp.Plant.SEED, profile=jp.LeaderProfile.seed())
    cam = jp.Camera(width=8, height=8)
    scene = jp.Scene(cam, jp.get_street("downtown"), jp.get_leader("red"))
    traj = jp.simulate(scene, dyn, jp.LinearFeedback((0.0, 0.0, 0.0)), jp.InitialState(40.0),
                       config=jp.SimConfig(duration=duration, fps=fps))  # fmt: skip
    return np.asarray(traj.t), np.asarray(traj.v1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="docs/seed_plant")
    args = ap.parse_args()
    from jaxpix.files import figure, save_figure, write_json

    out = Path(args.output)
    result = fit()
    t, v1 = simulated_leader()
    result["simulated_speed_at_log_times_mps"] = np.interp(LOG_T + START_S, t, v1).tolist()
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = figure(1, 2, figsize=(11, 3.8))
    tt = np.linspace(0, 65, 400)
    model = result["vbar_mps"] * (1 - np.exp(-tt / result["tau_s"]))
    for ax, xmax in zip(axes, (12.0, 65.0), strict=True):
        ax.plot(LOG_T, LOG_V, "ko", label="seed's CARLA leader (logged)")
        ax.plot(tt, model, "C0-", label=f"fit: vbar {result['vbar_mps']:.3f} m/s, "
                f"tau {result['tau_s']:.3f} s")  # fmt: skip
        ax.plot(t - START_S, v1, "C1--", lw=1, label="jaxpix.plant('seed'), seed profile")
        ax.set_xlim(-1.6, xmax)
        ax.set_xlabel("time since the leader starts (s)")
        ax.set_ylabel("leader speed (m/s)")
    axes[0].legend(fontsize=8, loc="lower right")
    axes[1].set_title(
        f"RMS residual {result['rms_residual_mps']:.3f} m/s, worst "
        f"{result['max_abs_residual_mps']:.3f} m/s", fontsize=9,
    )  # fmt: skip
    fig.tight_layout()
    save_figure(out / "seed_plant.png", fig)
    write_json(out / "seed_plant.json", result, indent=2)
    print(json.dumps({k: v for k, v in result.items() if k != "points"}, indent=2))


if __name__ == "__main__":
    from jaxpix.cli import module_entry

    module_entry(main, "python -m jaxpix.analysis.seed_plant")
