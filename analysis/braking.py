"""Braking sweeps: the leader cruises, then brakes to a stop at several decelerations, while
the pixel loop (oracle and learned reference) runs from a grid of initial conditions.

    python -m jaxpix.analysis.braking [-o docs/braking] [--decels 1,2,3,4,6,8] [--grid 7x7]

The road plant, no feedforward (the pixel error alone drives the throttle, as in the seed's
runs), generalized error, the paper's gain, s̄ = 20 m; the proportional controller (``P``) and
the same with a derivative term on the frame-to-frame change of the error image (``PD``,
``kd = 3 s x K``), whose pixel derivative carries the closing speed. Both cars start at cruise
speed (follower speed offset over the grid's x3), the leader brakes at ``--at`` seconds. Per
deceleration, reference and controller: collision rate, the smallest and the median of each
run's minimum spacing, as ``braking.json`` and ``braking.png``.

The controller has no feedforward of the leader's braking: it reacts only to what the camera
shows. Each collision is classed by the state at the moment the leader starts braking: an
ideal follower that braked with all its force (and drag) at that instant, from its speed then,
needs a gap of ``kinematic_floor`` (plus s_min) to stop short of the leader; a collision from a
smaller gap is the plant's (no controller with this engine avoids it), from a larger one the
sensing loop's; a collision before the brake is the start's.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

import jaxpix as jp
from jaxpix.closedloop import check_inputs
from jaxpix.files import atomic_write, figure, json_ready, save_figure


def stopping_distance(v: float, decel: float, drag: float) -> float:
    """Distance (m) to stop from ``v`` m/s under ``dv/dt = -(decel + drag v)`` (m/s^2, 1/s):
    ``v/k - (a/k^2) ln(1 + k v / a)``, or ``v^2 / 2a`` without drag; inf if it never stops."""
    if v <= 0:
        return 0.0
    if decel <= 0:
        return v / drag if drag > 0 else math.inf
    if drag <= 1e-12:
        return v * v / (2 * decel)
    return v / drag - decel / drag**2 * math.log1p(drag * v / decel)


def _position(t, v, decel: float, drag: float):
    """Distance (m) covered by time ``t`` (s) from ``v`` m/s under ``dv/dt = -(decel + drag
    v)``, standing still once stopped."""
    if v <= 0:
        return np.zeros_like(t)
    if drag <= 1e-12:
        stop = v / decel if decel > 0 else math.inf
        tt = np.minimum(t, stop)
        return v * tt - 0.5 * decel * tt**2
    c = decel / drag
    stop = math.log1p(drag * v / decel) / drag if decel > 0 else math.inf
    tt = np.minimum(t, stop)
    return (v + c) * -np.expm1(-drag * tt) / drag - c * tt


def kinematic_floor(dyn: jp.CarFollowing, v_follower: float, decel: float, v_leader=None):
    """The smallest gap (m) at which a follower at ``v_follower`` m/s, braking with all its
    force and its drag from the moment the leader (at ``v_leader``, default the same speed)
    starts braking at ``decel`` m/s^2 (plus drag), never reaches it: the largest lead the
    follower gains at any time, not only where both have stopped (a faster follower that
    brakes harder can come closest on the way); 0 when it never gains."""
    v_leader = v_follower if v_leader is None else v_leader
    a_f, k_f = float(dyn.force_max / dyn.m2), float(dyn.alpha2 / dyn.m2)
    k_l = float(dyn.alpha1 / dyn.m1)
    v = max(v_follower, 0.0)
    t_stop = math.log1p(k_f * v / a_f) / k_f if k_f > 1e-12 else v / a_f
    # the follower's lead only shrinks once it stands still: its largest lead is before then
    t = np.linspace(0.0, t_stop, 4001) if t_stop > 0 else np.zeros(1)
    lead = _position(t, v_follower, a_f, k_f) - _position(t, v_leader, decel, k_l)
    return max(0.0, float(lead.max()))


@functools.partial(jax.jit, static_argnames=("cfg", "k_brake"))
def _runs(scene, dyn, ctrl, ref, inits, *, cfg, k_brake):
    """Per run: minimum spacing, collision flag and time, and spacing, leader and follower
    speed at frame ``k_brake`` (the brake's onset)."""

    def one(init):
        tr = jp.simulate(scene, dyn, ctrl, init, reference=ref, config=cfg)
        k = k_brake
        return (jnp.min(tr.spacing), tr.collided, tr.t_collision, tr.spacing[k], tr.v1[k],
                tr.v2[k])  # fmt: skip

    return jax.vmap(one)(inits)


def classify(dyn, runs: dict, decel: float, at: float, s_min: float) -> tuple[dict, dict]:
    """One sweep's row from its runs (``runs``: per run, the minimum spacing, collision flag
    and time, and the gap and both speeds at the brake's onset): its collision rate and each
    collision's class (before braking, plant-bound: from a gap below ``kinematic_floor`` +
    ``s_min``, loop-bound otherwise). Returns the row and the runs with their floors."""
    col = np.asarray(runs["collided"], bool)
    t_col, s_b = np.asarray(runs["t_collision_s"], float), np.asarray(runs["gap_at_brake_m"])
    smin = np.asarray(runs["min_spacing_m"], float)
    v1_b, v2_b = runs["leader_speed_at_brake_mps"], runs["follower_speed_at_brake_mps"]
    floor = np.array([kinematic_floor(dyn, v2, decel, v1) + s_min
                      for v1, v2 in zip(v1_b, v2_b, strict=True)])  # fmt: skip
    before = col & (t_col < at)
    plant_bound = col & ~before & (s_b < floor)
    loop_bound = col & ~before & ~plant_bound
    row = {
        "decel_mps2": decel, "runs": int(col.size), "collision_rate": float(col.mean()),
        "collisions_before_braking": int(before.sum()),
        "collisions_plant_bound": int(plant_bound.sum()),
        "collisions_loop_bound": int(loop_bound.sum()),
        "min_spacing_m": float(smin.min()), "median_min_spacing_m": float(np.median(smin)),
        "median_gap_at_brake_m": float(np.median(s_b)),
        "median_floor_at_brake_m": float(np.median(floor)),
    }  # fmt: skip
    return row, {**runs, "kinematic_floor_m": floor}


def run(
    out_dir,
    *,
    decels=(0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0),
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
        "PD": jp.PDController(jp.PAPER_GAIN, 3.0 * jp.PAPER_GAIN, "generalized"),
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
    k_brake = int(round(at * fps))
    for ref_name, ctrl_name, d in tqdm(jobs, desc="braking", unit="sweep", disable=not progress):
        dyn = base.replace(profile=jp.LeaderProfile.braking(at, d))
        cfg_d = dataclasses.replace(cfg, substeps=dyn.min_substeps(cfg.dt))
        check_inputs(scene, dyn, ctrls[ctrl_name], inits, cfg_d, refs[ref_name])
        arrays = _runs(scene, dyn, ctrls[ctrl_name], refs[ref_name], inits, cfg=cfg_d,
                    k_brake=k_brake)  # fmt: skip
        smin, col, t_col, s_b, v1_b, v2_b = (np.asarray(a, np.float64) for a in arrays)
        run_d = {
            "min_spacing_m": smin, "collided": col.astype(bool), "t_collision_s": t_col,
            "gap_at_brake_m": s_b, "leader_speed_at_brake_mps": v1_b,
            "follower_speed_at_brake_mps": v2_b,
        }  # fmt: skip
        row, run_d = classify(base, run_d, d, at, cfg.s_min)
        rows.append({"reference": ref_name, "controller": ctrl_name, **row})
        per_run[f"{ref_name}/{ctrl_name}@{d:g}"] = run_d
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
    fig, axes = figure(2, ncol, figsize=(4.6 * ncol, 7.6), squeeze=False)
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
    order = np.argsort(s0)  # initial_grid runs x2 upwards, so spacings downwards
    s0 = s0[order]
    v0 = np.asarray(inits.follower_speed).reshape(n2, n3)[0]
    step = (s0[-1] - s0[0]) / max(1, n2 - 1) / 2
    for k, (ref, ctrl) in enumerate(pairs):
        ax = axes[k % 2, 1 + k // 2]
        m = np.array([result["runs"][f"{ref}/{ctrl}@{d:g}"]["min_spacing_m"].reshape(n2, n3)
                      .min(1)[order] for d in decels])  # fmt: skip
        im = ax.imshow(m, origin="lower", aspect="auto", cmap="RdYlGn", vmin=0, vmax=s0.max(),
                       extent=(s0[0] - step, s0[-1] + step, -0.5, len(decels) - 0.5))  # fmt: skip
        ax.set_yticks(range(len(decels)), [f"{d:g}" for d in decels])
        ax.set_xlabel("initial spacing (m)")
        ax.set_ylabel("leader deceleration (m/s²)")
        ax.set_title(f"{ref}, {ctrl}: worst min spacing, follower at "
                     f"{v0.min():.1f}–{v0.max():.1f} m/s", fontsize=8)  # fmt: skip
        fig.colorbar(im, ax=ax, label="minimum spacing (m); 1 m = collision")
    fig.tight_layout()
    save_figure(path, fig)


def markdown(rows) -> str:
    lines = [
        "| reference | controller | deceleration (m/s²) | collision rate | of which: before "
        "braking / plant-bound / loop-bound | min spacing (m) | median min spacing (m) | "
        "median gap at brake onset (m) | median floor at onset (m) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        split = (f"{r['collisions_before_braking']} / {r['collisions_plant_bound']} / "
                 f"{r['collisions_loop_bound']}")  # fmt: skip
        lines.append(f"| {r['reference']} | {r['controller']} | {r['decel_mps2']:g} | "
                     f"{r['collision_rate']:.2f} | {split} | {r['min_spacing_m']:.2f} | "
                     f"{r['median_min_spacing_m']:.2f} | {r['median_gap_at_brake_m']:.1f} | "
                     f"{r['median_floor_at_brake_m']:.1f} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="docs/braking")
    ap.add_argument(
        "--decels", default="0,1,2,3,4,6,8", help="m/s^2 (0: off the throttle, coasting, no brake)"
    )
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
    from jaxpix.cli import module_entry

    module_entry(main, "python -m jaxpix.analysis.braking")
