"""The main job, ``jaxpix demo``: the paper end to end from the shipped synthesizer in a few
minutes on a laptop CPU.

1. Fig. 9 in the seed paper's scenario (the seed plant, from rest 10 m apart, the leader at
   walking pace and braked to a stop at 148 s, 200 s at the demo's frame rate): s̄ = 10 and
   20 m with the paper's gain, oracle and learned reference, on a training and a held-out
   street (``fig9.png``, ``fig9.md``);
2. the theory for s̄ = 10 m: assumptions A1-A6, Lemma 1, Theorem 2 against a vmapped sweep
   of the learned loop (``analysis/report.md``, figures);
3. a heatmap of the sweep's steady-state error (``sweep.png``);
4. an animation of the learned loop: camera, synthesized reference, error image
   (``loop.gif``);
5. ``report.md`` tying them together, and ``demo.json``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import jaxpix as jp
from jaxpix.analysis import fig9
from jaxpix.analysis.analyze import AnalyzeSettings, analyze
from jaxpix.analysis.animation import animate_run
from jaxpix.files import (
    atomic_write,
    cell_extent,
    figure,
    json_ready,
    save_figure,
    write_json,
)

DEMO_CASES = (("downtown", "red"), ("harbour", "blue"))


def demo(
    out_dir,
    *,
    checkpoint=None,
    duration: float = 40.0,
    fps: float = 20.0,
    grid=(7, 7),
    quick: bool = False,
    progress: bool = True,
) -> dict:
    """Run the demo into ``out_dir``; ``quick`` shrinks every horizon and grid (for tests)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    timings = {}
    cases, controllers = DEMO_CASES, ("plain", "generalized")
    # the seed's scenario whole (200 s, leader stop at 148 s) at the demo's frame rate
    scenario = fig9.SCENARIOS["seed"].replace(fps=fps)
    if quick:  # a smoke run: the fewest compilations that still touch every step
        duration, fps, grid = 2.0, 5.0, (2, 2)
        cases, controllers = DEMO_CASES[:1], ("generalized",)
        scenario = scenario.replace(duration=duration, fps=fps, window=(0.0, None), stop=None)

    # 1. Fig. 9
    t = time.perf_counter()
    rows = fig9.run(out, scenario=scenario, cases=cases, checkpoint=checkpoint,
                    controllers=controllers, progress=progress)  # fmt: skip
    timings["fig9_s"] = time.perf_counter() - t

    # 2. the theory, with its sweep
    t = time.perf_counter()
    settings = AnalyzeSettings(
        sbar=10.0, street="harbour", leader="red", grid=grid,
        duration=duration / 2, fps=fps / 2, checkpoint=checkpoint,
        s_step=1.0 if quick else 0.25,
    )  # fmt: skip
    report = analyze(out / "analysis", settings, progress=progress)
    timings["analyze_s"] = time.perf_counter() - t

    # 3. the sweep heatmap comes from analyze's sweep (re-plotted from report.json's grid)
    _sweep_heatmap(out / "analysis" / "sweep.npz", out / "sweep.png", settings)

    # 4. the animation of one learned run (s̄ = 10 m, held-out street)
    t = time.perf_counter()
    synth = jp.load_synthesizer(checkpoint)
    camera = jp.Camera(width=synth.config.size, height=synth.config.size)
    scene = jp.Scene(camera, jp.get_street("harbour"), jp.get_leader("blue"))
    dyn = jp.CarFollowing(sbar=10.0)
    ctrl = jp.PixelController(jp.PAPER_GAIN, "generalized")
    ref = jp.LearnedReference(synth, background="synth")
    traj = jp.simulate(scene, dyn, ctrl, jp.InitialState(10.0), reference=ref,
                       config=jp.SimConfig(duration=duration, fps=fps))  # fmt: skip
    animate_run(scene, dyn, ctrl, ref, traj, out / "loop.gif")
    timings["animation_s"] = time.perf_counter() - t
    timings["total_s"] = time.perf_counter() - t0

    summary = {"fig9": rows, "analysis": report, "timings": timings}
    summary = json_ready(summary)
    write_json(out / "demo.json", summary, indent=1)
    atomic_write(out / "report.md", lambda p: Path(p).write_text(_markdown(summary, duration)))
    return summary


def _sweep_heatmap(npz: Path, path: Path, settings: AnalyzeSettings) -> None:
    d = np.load(npz)
    n2, n3 = settings.grid
    err = np.where(d["collided"], np.nan, d["steady_state_error_m"]).reshape(n2, n3)
    fig, ax = figure(figsize=(6, 4.5))
    im = ax.imshow(
        err.T, origin="lower", aspect="auto", cmap="coolwarm",
        extent=cell_extent(settings.x2_range, n2, settings.x3_range, n3),
    )  # fmt: skip
    fig.colorbar(im, label="steady-state spacing error (m); blank = collision")
    ax.set_xlabel("initial x2 = s̄ - s (m)")
    ax.set_ylabel("initial x3 = v̄ - v2 (m/s)")
    ax.set_title(f"learned loop, s̄ = {settings.sbar:g} m, {settings.street}", fontsize=9)
    fig.tight_layout()
    save_figure(path, fig)


def _markdown(s: dict, duration: float) -> str:
    a = s["analysis"]
    lines = [
        "# jaxpix demo: feedback from pixels",
        "",
        f"Ran in {s['timings']['total_s']:.0f} s "
        + "(" + ", ".join(f"{k[:-2]} {v:.0f} s" for k, v in s["timings"].items()
                          if k != "total_s") + ").",
        "",
        "## Fig. 9: closed loop from pixels (the seed's scenario, paper's gain)",
        "",
        fig9.markdown(s["fig9"]),
        "![Fig. 9](fig9.png)",
        "",
        "## The theory, s̄ = 10 m (details: [analysis/report.md](analysis/report.md))",
        "",
        "| assumption | value | threshold | verdict |",
        "|---|---|---|---|",
    ]  # fmt: skip
    for r in a["assumptions"]:
        v = "pass" if r["passed"] else "**fail**"
        lines.append(f"| {r['name']} | {r['value']:.4g} | {r['threshold']:.4g} | {v} |")
    lem, th, em = a["lemma1"], a["theorem2"], a["empirical"]
    if "numerical" in lem:
        n = lem["numerical"]
        lines += [
            "",
            f"Lemma 1: c = {lem['c_per_m']:.4g}; static output feedback u = "
            f"{n['gain_N_per_m']:.4g} x2, Riccati residual {n['riccati_residual']:.1e}, "
            f"P >= 0: {n['psd']}, closed loop stable: {n['stable']}.",
        ]
    fmt = lambda v: "not established" if v is None else f"{v:.3g}"  # noqa: E731
    lines += [
        "",
        f"Theorem 2: ε2 = {th['eps2_N']:.4g} N, r = {fmt(th['radius'])}, theoretical ultimate "
        f"bound {fmt(th['ultimate_bound'])}; empirical bound {fmt(em['ultimate_bound'])} over "
        f"{em['runs']} runs ({em['collisions']} collisions). {a['comparison']}.",
        "",
        "![Theorem 2](analysis/uub.png)",
        "",
        "![sweep](sweep.png)",
        "",
        "## The learned loop, frame by frame",
        "",
        "![loop](loop.gif)",
        "",
    ]
    return "\n".join(lines)
