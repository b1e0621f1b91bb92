"""The paper's Fig. 9 experiment: the follower starts at rest 10 m behind a leader at rest, with
s̄ = 10 m and 20 m, plain and generalized pixel controllers with the paper's gain and no
feedforward, on training and held-out streets and colours, with the exact (oracle, Problem 1)
and the learned (synthesizer, Problem 2) reference side by side.

Two scenarios (``SCENARIOS``):

* ``seed``: as the seed paper's CARLA runs went. The seed plant (``jaxpix.Plant.SEED``, fitted
  to the leader's logged speed), the leader at rest for 1.5 s, then on throttle 0.2 at walking
  pace, braked to a stop at 148 s; 200 s at 40 frames per second;
* ``road``: the road-speed plant, the leader on its cruise throttle from t = 0 to 13.3 m/s;
  60 s at 40 frames per second.

    python -m jaxpix.analysis.fig9 [-o DIR] [--scenario seed|road]
        [--references oracle,learned,warp] [--warp-snap S] [--size PX]

Writes ``fig9.json``, ``fig9.md`` (table) and ``fig9.png`` (spacing against time). Each
(reference, controller) pair is one vmapped, jitted run over all cases. Per run, over the
cruise window (10 s to the leader's stop, or to the end): mean spacing, its offset from s̄,
standard deviation, 95th percentile of |s - s̄|, crossings of s̄, fraction of frames with the
throttle saturated; the spacing where the follower parks after the leader stops (the mean over
the last 10 s); and each setting's equilibrium spacing, where the controller's force holds the
follower at the leader's cruise speed (the standing offset a pure pixel controller needs).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxpix as jp
from jaxpix.closedloop import check_inputs
from jaxpix.files import atomic_write, figure, save_figure, write_json
from jaxpix.utils import nearest_root


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A Fig. 9 experiment: plant, leader profile, horizon (s), frame rate, start (both cars
    at rest ``s0`` metres apart) and the window (s) the statistics are taken over."""

    name: str
    plant: jp.Plant
    profile: str  # jaxpix.LeaderProfile.parse
    duration: float
    fps: float
    s0: float = 10.0
    window: tuple[float, float | None] = (10.0, None)  # None: to the end of the run
    stop: float | None = None  # when the leader brakes to a stop, s

    def dynamics(self, sbar: float) -> jp.CarFollowing:
        profile = jp.LeaderProfile.parse(self.profile)
        return jp.plant(self.plant, sbar=sbar, feedforward=False, profile=profile)

    def replace(self, **kw) -> Scenario:
        return dataclasses.replace(self, **kw)


SCENARIOS = {
    "seed": Scenario("seed", jp.Plant.SEED, "seed:148", 200.0, 40.0, window=(10.0, 148.0),
                     stop=148.0),
    "road": Scenario("road", jp.Plant.ROAD, "cruise", 60.0, 40.0),
}  # fmt: skip


@jax.jit
def _residuals(scene, dyn, ctrl, ref, s_grid):
    """applied(u(s)) with both cars at cruise speed, at each spacing of ``s_grid``."""

    def residual(s):
        x = dyn.error_state(jp.InitialState(s, dyn.vbar, dyn.vbar))
        return dyn.applied(ctrl(jp.observe(scene, dyn, ref, x, 0.0, 1.0)))

    return jax.vmap(residual)(s_grid)


def equilibrium_spacing(scene, dyn, ctrl, s_grid, reference=None) -> float | None:
    """Spacing at which the controller's force error holds the follower at cruise speed:
    ``applied(u(s)) = 0`` with both cars at ``vbar``; None if no crossing on ``s_grid``."""
    ref = jp.OracleReference() if reference is None else reference
    r = np.asarray(_residuals(scene, dyn, ctrl, ref, jnp.asarray(s_grid, jnp.float32)))
    return nearest_root(s_grid, r, float(dyn.sbar))


def window_stats(t, s, u, sbar, force_max, window, stop=None, v2=None) -> dict:
    """Statistics of one run (numpy): spacing ``s`` (m) and force error ``u`` (N) at times
    ``t`` (s), over ``window = (t0, t1)`` (t1 None: to the end). The follower's throttle is
    ``-u / force_max`` (no feedforward), saturated at |throttle| >= 1. ``park_spacing_m`` is
    the mean spacing over the last 10 s when the leader stopped at ``stop`` s and the
    follower's speed ``v2`` (m/s) stayed under 0.05 m/s there (parked, not still rolling);
    else None."""
    t, s, u = (np.asarray(a, np.float64) for a in (t, s, u))
    t1 = t[-1] if window[1] is None else window[1]
    w = (t >= window[0]) & (t <= t1)
    if not w.any():
        raise jp.JaxpixError(
            f"the statistics window {window[0]:g}-{t1:g} s holds no frame of a {t[-1]:g} s run; "
            "run longer or give an earlier window"
        )
    sw, dev = s[w], s[w] - sbar
    side = np.sign(dev[dev != 0])
    park = final_speed = None
    if v2 is not None:
        v2 = np.asarray(v2, np.float64)
        final_speed = float(v2[-1])
    if stop is not None and t[-1] > stop + 10.0:
        last = t >= t[-1] - 10.0
        if v2 is None or np.max(np.abs(v2[last])) < 0.05:
            park = float(np.mean(s[last]))
    return {
        "mean_spacing_m": float(sw.mean()),
        "offset_m": float(sw.mean() - sbar),
        "std_m": float(sw.std()),
        "p95_abs_error_m": float(np.percentile(np.abs(dev), 95)),
        "crossings": int(np.count_nonzero(side[1:] != side[:-1])),
        "saturated_fraction": float(np.mean(np.abs(u[w]) >= force_max * (1 - 1e-6))),
        "min_spacing_m": float(s.min()),
        "final_spacing_m": float(s[-1]),
        "final_follower_speed_mps": final_speed,
        "park_spacing_m": park,
    }


CASES = (("downtown", "red"), ("suburb", "blue"), ("harbour", "red"), ("dusk", "white"))


def _split(street, colour):
    st = "train" if street in jp.TRAIN_STREETS else "held-out"
    co = "train" if colour in jp.TRAIN_COLOURS else "held-out"
    return f"{st} street, {co} colour"


def run(
    out_dir,
    *,
    scenario: Scenario = SCENARIOS["seed"],
    cases=CASES,
    sbars=(10.0, 20.0),
    references=("oracle", "learned"),
    controllers=("plain", "generalized"),
    checkpoint=None,
    size=None,
    warp_snap: float | None = None,
    progress=True,
) -> list[dict]:
    """Run every (reference, controller) over cases x sbars; write the table and figure.
    ``references``: any of ``oracle``, ``learned`` and ``warp`` (``jaxpix.WarpReference``
    with ``warp_snap``, default 0.85: appearance flow's construction with the true spacing, a
    diagnostic; its sampler grid the synthesizer's where one is loaded, else pixel centres)."""
    from tqdm.auto import tqdm

    out = Path(out_dir)
    if scenario.window[0] > scenario.duration:
        raise jp.JaxpixError(
            f"the statistics window starts at {scenario.window[0]:g} s, after the "
            f"{scenario.duration:g} s run ends; run longer or give an earlier window"
        )
    unknown = sorted(set(references) - {"oracle", "learned", "warp"})
    if unknown:
        raise jp.JaxpixError(f"unknown reference {unknown[0]!r}; use oracle, learned or warp")
    if warp_snap is not None and "warp" not in references:
        raise jp.JaxpixError("warp_snap is read only by the warp reference; add 'warp' to the "
                             "references (--references oracle,warp) or drop it")  # fmt: skip
    synth = jp.load_synthesizer(checkpoint) if "learned" in references else None
    size = size or (synth.config.size if synth is not None else 64)
    camera = jp.Camera(width=size, height=size)
    cfg = jp.SimConfig(duration=scenario.duration, fps=scenario.fps)
    cfg = dataclasses.replace(cfg, substeps=scenario.dynamics(sbars[0]).min_substeps(cfg.dt))
    combos = [(st, co, sb) for st, co in cases for sb in sbars]
    scenes = jp.Scene(
        camera,
        jp.stack([jp.get_street(st) for st, _, _ in combos]),
        jp.stack([jp.get_leader(co) for _, co, _ in combos]),
    )
    dyns = jp.stack([scenario.dynamics(sb) for _, _, sb in combos])
    init = jp.InitialState(jnp.full(len(combos), scenario.s0))  # both at rest, s0 apart
    refs = {"oracle": jp.OracleReference()}
    if synth is not None:
        refs["learned"] = jp.LearnedReference(synth.check(camera), background="synth")
    if "warp" in references:
        grid = synth.config.grid if synth is not None else jp.SamplerGrid.PIXEL_CENTRES
        snap = 0.85 if warp_snap is None else warp_snap
        refs["warp"] = jp.WarpReference(snap=snap, grid=grid).check(camera)
    rows, curves = [], []
    jobs = [(r, k) for r in references for k in controllers]
    batch = (scenes, dyns, init, combos)
    for ref_name, kind in tqdm(jobs, desc=f"fig9 {scenario.name}", unit="run set",
                               disable=not progress):  # fmt: skip
        r, c = _run_set(scenario, camera, cfg, batch, cases, sbars, ref_name, refs[ref_name], kind)
        rows += r
        curves += c
    _compare_to_oracle(rows, curves)
    _write(out, rows, curves, sbars, controllers, scenario)
    return rows


def _run_set(scenario, camera, cfg, batch, cases, sbars, ref_name, ref, kind):
    """Every case at every s̄ with one reference and one error image, vmapped as one program:
    the table rows and the spacing curves."""
    scenes, dyns, init, combos = batch
    ctrl = jp.PixelController(jp.PAPER_GAIN, kind)
    check_inputs(  # once, on concrete values, outside jit
        jp.Scene(camera, jp.get_street(cases[0][0]), jp.get_leader(cases[0][1])),
        scenario.dynamics(sbars[0]), ctrl, jp.InitialState(scenario.s0), cfg, ref,
    )  # fmt: skip

    def one(scene, dyn, x):
        return jp.simulate(scene, dyn, ctrl, x, reference=ref, config=cfg)

    axes = (jp.Scene(None, 0, 0), 0, 0)  # one camera for all cases
    trajs = jax.jit(jax.vmap(one, in_axes=axes))(scenes, dyns, init.broadcast())
    rows, curves = [], []
    for i, (street, colour, sbar) in enumerate(combos):
        scene_i = jp.Scene(camera, jp.get_street(street), jp.get_leader(colour))
        dyn_i = scenario.dynamics(sbar)
        s_eq = equilibrium_spacing(scene_i, dyn_i, ctrl, np.linspace(4.0, 80.0, 305), ref)
        t, s = np.asarray(trajs.t[i]), np.asarray(trajs.spacing[i])
        stats = window_stats(t, s, trajs.u[i], sbar, float(dyn_i.force_max),
                             scenario.window, scenario.stop, v2=trajs.v2[i])  # fmt: skip
        rows.append({
            "scenario": scenario.name, "reference": ref_name, "controller": kind,
            "street": street, "colour": colour, "split": _split(street, colour), "sbar_m": sbar,
            **stats,
            "equilibrium_spacing_m": s_eq,
            "collided": bool(trajs.collided[i]),
            "t_collision_s": float(trajs.t_collision[i]),
            # a run whose state left the floats never "collides" (NaN < s_min is false)
            "finite": bool(np.all(np.isfinite(np.asarray(trajs.x[i])))),
        })  # fmt: skip
        curves.append((ref_name, kind, street, colour, sbar, t, s))
    return rows, curves


def _write(out: Path, rows, curves, sbars, controllers, scenario) -> None:
    """fig9.png, fig9.json, fig9.md and the spacing curves (fig9_spacing.npz)."""
    out.mkdir(parents=True, exist_ok=True)
    _plot(curves, out / "fig9.png", sbars, controllers, scenario)
    write_json(out / "fig9.json", rows, indent=2)
    # the spacing curves themselves, one row per table row, at the frame times
    curves_s = np.stack([c[6] for c in curves]).astype(np.float32)
    atomic_write(out / "fig9_spacing.npz",
                 lambda f: np.savez_compressed(f, t=curves[0][5], spacing=curves_s))  # fmt: skip
    table = markdown(rows)
    atomic_write(out / "fig9.md", lambda t: Path(t).write_text(table))


def _compare_to_oracle(rows, curves) -> None:
    """Add ``p95_vs_oracle_m`` to each row but the oracle's: the 95th percentile over the
    whole run of |s(t) - s_oracle(t)| for the same controller, street, colour and s̄."""
    by_key = {c[:5]: c[6] for c in curves}
    for row, c in zip(rows, curves, strict=True):
        oracle = by_key.get(("oracle", *c[1:5]))
        row["p95_vs_oracle_m"] = (
            float(np.percentile(np.abs(c[6] - oracle), 95))
            if c[0] != "oracle" and oracle is not None
            else None
        )


def _plot(curves, path, sbars, controllers, scenario):
    fig, axes = figure(
        len(controllers), len(sbars), figsize=(5.5 * len(sbars), 3.6 * len(controllers)),
        sharex=True, squeeze=False,
    )  # fmt: skip
    cases = list(dict.fromkeys((c[2], c[3]) for c in curves))
    for ref, kind, street, colour, sbar, t, s in curves:
        ax = axes[controllers.index(kind), sbars.index(sbar)]
        ax.plot(
            t,
            s,
            ls={"learned": "-", "warp": "-."}.get(ref, ":"),
            lw=1.2,
            label=f"{ref} {street} {colour}",
            color=("C0", "C1", "C2", "C3", "C4", "C5")[cases.index((street, colour)) % 6],
        )
        ax.axhline(sbar, color="k", ls="--", lw=0.8)
        if scenario.stop is not None:
            ax.axvline(scenario.stop, color="grey", lw=0.8)
        ax.set_title(f"{kind} error, s̄ = {sbar:g} m ({scenario.name} scenario)", fontsize=9)
        top = max(3 * sbar, 40.0)
        ax.set_ylim(0, top)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)" + ("; grey: leader stops" if scenario.stop else ""))
    for ax in axes[:, 0]:
        ax.set_ylabel("spacing (m)")
    axes[0, -1].legend(fontsize=7, loc="best")
    fig.tight_layout()
    save_figure(path, fig)


KEYS = (
    ("reference", "ref"),
    ("controller", "error"),
    ("street", "street"),
    ("colour", "colour"),
    ("sbar_m", "s̄ (m)"),
    ("mean_spacing_m", "mean s (m)"),
    ("offset_m", "offset (m)"),
    ("std_m", "std (m)"),
    ("p95_abs_error_m", "p95 abs(s - s̄) (m)"),
    ("crossings", "crossings of s̄"),
    ("saturated_fraction", "saturated"),
    ("park_spacing_m", "parks at (m)"),
    ("equilibrium_spacing_m", "equilibrium s (m)"),
    ("p95_vs_oracle_m", "p95 vs oracle (m)"),
    ("collided", "collision"),
)


def markdown(rows) -> str:
    def fmt(v):
        if v is None:
            return "–"
        if isinstance(v, bool):
            return "yes" if v else "no"
        if isinstance(v, float):
            return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
        return str(v)

    lines = ["| " + " | ".join(h for _, h in KEYS) + " |", "|" + "---|" * len(KEYS)]
    lines += ["| " + " | ".join(fmt(r[k]) for k, _ in KEYS) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="fig9")
    ap.add_argument("--scenario", choices=sorted(SCENARIOS), default="seed")
    ap.add_argument("--references", default="oracle,learned", help="of oracle, learned, warp")
    ap.add_argument("--warp-snap", type=float, help="the warp reference's snap (default 0.85)")
    ap.add_argument("--size", type=int, help="image size (px; default: the synthesizer's, or 64)")
    ap.add_argument("--checkpoint", help="synthesizer directory (default: the shipped one)")
    ap.add_argument("--duration", type=float, help="seconds (default: the scenario's)")
    ap.add_argument("--fps", type=float, help="frames per second (default: the scenario's)")
    args = ap.parse_args()
    sc = SCENARIOS[args.scenario]
    sc = sc.replace(duration=args.duration or sc.duration, fps=args.fps or sc.fps)
    rows = run(
        args.output,
        scenario=sc,
        references=tuple(args.references.split(",")),
        checkpoint=args.checkpoint,
        size=args.size,
        warp_snap=args.warp_snap,
    )
    print(markdown(rows))


if __name__ == "__main__":
    from jaxpix.cli import module_entry

    module_entry(main, "python -m jaxpix.analysis.fig9")
