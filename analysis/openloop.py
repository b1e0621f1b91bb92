"""Open-loop quality of a synthesizer (issue 4): how close ŷ̄ = I_Syn(s̄, I_Cam(s)) is to the
true view I_Cam(s̄), and where the pixel control changes sign.

For each (street, colour, camera position) case and each s̄, over observation spacings s:

* per-pixel L1 and PSNR (dB, peak 1) of ŷ̄ against the true render, and the same for the
  untouched camera image y (the "copy" baseline the network must beat);
* the equilibrium spacing: where u(s) = mean(K (ŷ̄(s) - y(s))) changes sign (plain error), and
  likewise for the generalized error |y - y0| - |ŷ̄ - y0| with the rendered background y0.
  With a scalar K its sign does not matter; the distance from s̄ is the loop's steady-state
  error when the feedforward holds the cruise force.

    python -m jaxpix.analysis.openloop [--checkpoint DIR] [-o DIR]

writes ``openloop.json``, ``openloop.md`` and the figures ``views_fixed_sbar.png`` (the paper's
Figs. 5-6: camera and synthesized views for one s̄ across streets), ``views_across_sbar.png``
(Figs. 7-8: one view for s̄ = 10, 20, 30) and ``control_curves.png`` (u(s) with its roots).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

import jaxpix as jp
from jaxpix.files import atomic_write, figure, json_ready, save_figure, write_json
from jaxpix.images import contact_sheet, psnr
from jaxpix.quality import (
    KINDS,
    Case,
    ControlCurves,
    control_curves,
    control_metrics,
    epsilon2,
)
from jaxpix.utils import nearest_root

SBARS = (10.0, 15.0, 20.0, 25.0, 30.0)
TRAINED_SBARS = (10.0, 20.0, 30.0)  # the paper's data set's


def is_trained_sbar(sbar: float, info: dict | None) -> bool:
    """Whether the synthesizer described by ``info`` (``checkpoint_info``) was trained for s̄
    (m): inside its stream's range once fine-tuned on rendered batches, else one of its data
    set's s̄ (the paper's three when ``info`` says neither)."""
    info = info or {}
    stream = info.get("stream") or {}
    if stream.get("sbar_range"):
        lo, hi = stream["sbar_range"]
        return lo <= sbar <= hi
    sbars = (info.get("data") or {}).get("sbars") or TRAINED_SBARS
    return any(abs(sbar - s) < 1e-6 for s in sbars)


HELDOUT_COLOURS = ("white", "black")
NEW_POSITIONS = (137.0, 333.0)  # camera positions no training set draws exactly


def default_cases(quick: bool = False) -> list[dict]:
    """The evaluation cases: training streets at the trained and at new camera positions,
    held-out streets with training colours, held-out streets with held-out colours."""
    tr, ho = jp.TRAIN_STREETS, jp.HELDOUT_STREETS
    if quick:
        tr, ho = tr[:1], ho[:1]
    cases = []
    for split, streets, colours, positions in (
        ("train street, trained position", tr, jp.TRAIN_COLOURS, (0.0,)),
        ("train street, new position", tr, jp.TRAIN_COLOURS, NEW_POSITIONS[: 1 if quick else 2]),
        ("held-out street", ho, jp.TRAIN_COLOURS, (0.0,)),
        ("held-out street and colour", ho, HELDOUT_COLOURS, (0.0,)),
    ):
        for street in streets:
            for colour in colours[: 1 if quick else None]:
                for position in positions:
                    cases.append(
                        {"split": split, "street": street, "colour": colour, "position": position}
                    )
    return cases


def _views(camera, synth: jp.Synthesizer):
    """One jitted program per case: renders at all spacings and s̄, the synthesized views."""

    @jax.jit
    def run(street, leader, position, spacings, sbars):
        bg = jp.render_background(camera, street, position)
        draw = jax.vmap(lambda s: jp.draw_leader(camera, leader, s, bg)[0])
        y, ybar = draw(spacings), draw(sbars)  # (S, H, W, 3), (B, H, W, 3)
        n_s, n_b = spacings.shape[0], sbars.shape[0]
        obs = jnp.broadcast_to(y, (n_b, *y.shape)).reshape(-1, *y.shape[1:])
        hat = synth.batch(obs, jnp.repeat(sbars, n_s)).reshape(n_b, n_s, *y.shape[1:])
        return y, ybar, bg, hat

    return run


def evaluate(
    synth: jp.Synthesizer,
    *,
    cases: list[dict] | None = None,
    sbars=SBARS,
    s_grid=None,
    info: dict | None = None,
    progress: bool = True,
) -> tuple[list[dict], dict]:
    """Rows (one per case and s̄) of L1, PSNR and equilibrium spacings, and the raw curves
    of the last case for plotting. ``info``: the synthesizer's ``checkpoint_info``, for which
    s̄ it was trained at. The generalized error's equilibrium here uses the exactly rendered
    background (y0 = the street without the car), isolating ŷ̄'s error; the loops and the
    control-space report (``jaxpix.quality``) synthesize y0 = I_Syn(40 m, y) as well."""
    cases = default_cases() if cases is None else cases
    s_grid = np.arange(5.5, 40.0 + 1e-9, 0.25) if s_grid is None else np.asarray(s_grid)
    size = synth.config.size
    camera = jp.Camera(width=size, height=size)
    run = _views(camera, synth)
    sb = np.asarray(sbars, np.float32)
    rows, curves = [], {}
    for case in tqdm(cases, desc="open loop", unit="case", disable=not progress):
        street, leader = jp.get_street(case["street"]), jp.get_leader(case["colour"])
        y, ybar, bg, hat = (
            np.asarray(a)
            for a in run(street, leader, case["position"], jnp.asarray(s_grid, jnp.float32), sb)
        )
        for b, sbar in enumerate(sb):
            err = hat[b] - ybar[b]
            copy = y - ybar[b]
            u_plain, u_gen = (
                np.asarray(jp.error_image(kind, hat[b], y, bg)).mean(axis=(1, 2, 3))
                for kind in (jp.ErrorKind.PLAIN, jp.ErrorKind.GENERALIZED)
            )
            eq_p = nearest_root(s_grid, u_plain, float(sbar))
            eq_g = nearest_root(s_grid, u_gen, float(sbar))
            rows.append(
                {
                    **case,
                    "sbar_m": float(sbar),
                    "trained_sbar": is_trained_sbar(float(sbar), info),
                    "l1": float(np.abs(err).mean()),
                    "psnr_db": float(psnr(hat[b], ybar[b][None], axis=(1, 2, 3)).mean()),
                    "copy_l1": float(np.abs(copy).mean()),
                    "copy_psnr_db": float(psnr(y, ybar[b][None], axis=(1, 2, 3)).mean()),
                    "equilibrium_plain_m": eq_p,
                    "equilibrium_generalized_m": eq_g,
                    "rel_error_plain": None if eq_p is None else abs(eq_p - sbar) / sbar,
                    "rel_error_generalized": None if eq_g is None else abs(eq_g - sbar) / sbar,
                }
            )
            curves[(case["street"], case["colour"], float(sbar))] = (u_plain, u_gen)
    return rows, {"s_grid": s_grid, "curves": curves}


def summarize_rows(rows: list[dict]) -> list[dict]:
    """Per (split, s̄): mean L1 / PSNR, and the worst relative equilibrium error (a missing
    root counts as infinitely wrong)."""
    out = []
    for split in dict.fromkeys(r["split"] for r in rows):
        for sbar in sorted({r["sbar_m"] for r in rows if r["split"] == split}):
            sel = [r for r in rows if r["split"] == split and r["sbar_m"] == sbar]

            def worst(key, sel=sel, how=np.max):
                vals = [np.inf if r[key] is None else r[key] for r in sel]
                return float(how(vals))

            out.append(
                {
                    "split": split,
                    "sbar_m": sbar,
                    "cases": len(sel),
                    "l1": float(np.mean([r["l1"] for r in sel])),
                    "copy_l1": float(np.mean([r["copy_l1"] for r in sel])),
                    "psnr_db": float(np.mean([r["psnr_db"] for r in sel])),
                    "copy_psnr_db": float(np.mean([r["copy_psnr_db"] for r in sel])),
                    "worst_rel_plain": worst("rel_error_plain"),
                    "worst_rel_generalized": worst("rel_error_generalized"),
                    "median_rel_plain": worst("rel_error_plain", how=np.median),
                    "median_rel_generalized": worst("rel_error_generalized", how=np.median),
                }
            )
    return out


def markdown_table(summary: list[dict]) -> str:
    head = (
        "| cases | s̄ (m) | L1 | L1 copy | PSNR (dB) | PSNR copy | eq. error plain, median / "
        "worst | eq. error generalized, median / worst |\n|---|---|---|---|---|---|---|---|\n"
    )
    pct = lambda v: "no root" if v is None or not np.isfinite(v) else f"{100 * v:.1f} %"  # noqa: E731
    lines = [
        f"| {r['split']} ({r['cases']}) | {r['sbar_m']:g} | {r['l1']:.4f} | {r['copy_l1']:.4f} "
        f"| {r['psnr_db']:.1f} | {r['copy_psnr_db']:.1f} "
        f"| {pct(r['median_rel_plain'])} / {pct(r['worst_rel_plain'])} "
        f"| {pct(r['median_rel_generalized'])} / {pct(r['worst_rel_generalized'])} |"
        for r in summary
    ]
    return head + "\n".join(lines) + "\n"


def figures(
    synth: jp.Synthesizer, out: Path, *, spacing: float = 25.0, scale: int = 2
) -> list[Path]:
    """The paper's Figs. 5-8 in one style: camera views y (at ``spacing``), synthesized ŷ̄
    and true ȳ; rows are streets (train, then held-out)."""
    size = synth.config.size
    camera = jp.Camera(width=size, height=size)
    run = _views(camera, synth)
    streets = (*jp.TRAIN_STREETS, *jp.HELDOUT_STREETS)
    labels = [f"{s} ({'train' if s in jp.TRAIN_STREETS else 'held-out'})" for s in streets]
    sb = np.asarray((10.0, 20.0, 30.0), np.float32)
    paths = []
    tiles_fixed, tiles_across = [], []
    for name in streets:
        y, ybar, _, hat = run(
            jp.get_street(name),
            jp.get_leader("red"),
            0.0,
            jnp.asarray([spacing], jnp.float32),
            jnp.asarray(sb),
        )
        y, ybar, hat = np.asarray(y), np.asarray(ybar), np.asarray(hat)
        err = np.clip(4.0 * np.abs(hat[0, 0] - ybar[0]), 0.0, 1.0)
        tiles_fixed.append([y[0], hat[0, 0], ybar[0], err])
        tiles_across.append([y[0], *hat[:, 0], *ybar])
    big = lambda t: np.asarray(t).repeat(scale, 2).repeat(scale, 3)  # noqa: E731
    sheet = contact_sheet(
        big(tiles_fixed),
        labels,
        ["camera y", "synthesized", "true", "|error| x4"],
        title=f"sbar = 10 m, camera at s = {spacing:g} m",
    )
    paths.append(out / "views_fixed_sbar.png")
    atomic_write(paths[-1], lambda tmp: sheet.save(tmp, format="PNG"))
    sheet = contact_sheet(
        big(tiles_across),
        labels,
        ["camera", "syn 10", "syn 20", "syn 30", "true 10", "true 20", "true 30"],
        title=f"camera at s = {spacing:g} m; synthesized, then true views at sbar = 10, 20, 30 m",
    )
    paths.append(out / "views_across_sbar.png")
    atomic_write(paths[-1], lambda tmp: sheet.save(tmp, format="PNG"))
    return paths


def plot_curves(raw: dict, path: Path, keys) -> Path:
    fig, axes = figure(1, 2, figsize=(11, 4), sharex=True)
    for key in keys:
        if key not in raw["curves"]:
            continue
        u_p, u_g = raw["curves"][key]
        lbl = f"{key[0]} {key[1]} s̄={key[2]:g}"
        for ax, u in zip(axes, (u_p, u_g), strict=True):
            (line,) = ax.plot(raw["s_grid"], u, label=lbl)
            ax.axvline(key[2], color=line.get_color(), ls=":", lw=1)
    for ax, t in zip(axes, ("plain error", "generalized error"), strict=True):
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_title(f"mean pixel error, {t} (sign change = equilibrium)")
        ax.set_xlabel("spacing s (m)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    save_figure(path, fig, dpi=110)
    return path


# ---------------------------------------------------------------------------------------------
# Control-space quality (the headline metric: what the loop consumes)

SIGN_MARGIN = 1.0  # m: the sign is judged at spacings at least this far from s̄
EPS2_REGION = (-6.0, 4.0)  # x2 (m): the region `jaxpix analyze` sweeps, for ε2 at s̄ = 10 m
EPS2_CASE = ("harbour", "red")  # the street and colour `jaxpix analyze` measures by default


def control_cases(quick: bool = False) -> list[Case]:
    return [Case(c["street"], c["colour"], c["position"], c["split"]) for c in default_cases(quick)]


def worst(values, default: float | None = None) -> float:
    """The largest of ``values`` (a metric over cases). None, a missing root, counts as
    infinitely wrong, and so does a NaN (a case that left the floats), which Python's ``max``
    would pass over or not depending on the order. ``default``: the result for no values
    (else an error)."""
    vals = [np.inf if v is None or np.isnan(v) else float(v) for v in values]
    if not vals and default is not None:
        return default
    return float(np.max(vals))


def worst_noff(rows: list[dict], key: str = "eq_noff_rel_error") -> float:
    """The worst no-feedforward equilibrium error (``key``: the learned one's, or the
    rescaling warp's) over the cases where the oracle has one (a curve without it counts as
    infinitely wrong); NaN where no case's oracle has one: the target is then undefined, the
    exact pixel force never reaching the cruise force over the grid, not missed."""
    has = [r for r in rows if r["eq_noff_oracle_m"] is not None]
    if not has:
        return float("nan")
    return worst(r[key] for r in has)


def _smallest(rows, key):
    """The smallest ``key`` over ``rows``; None where any row has None (or lacks it)."""
    vals = [r.get(key) for r in rows]
    return None if not vals or any(v is None for v in vals) else min(vals)


def summarize_control(rows: list[dict]) -> list[dict]:
    """Per (split, s̄, kind): the worst case of each metric (a missing root counts as
    infinitely wrong; for the no-feedforward equilibrium, only where the oracle has one) and
    whether the sign is right in every case."""
    out = []
    for split in dict.fromkeys(r["split"] for r in rows):
        for kind in KINDS:
            for sbar in sorted({r["sbar_m"] for r in rows if r["split"] == split}):
                key = (split, sbar, kind)
                sel = [r for r in rows if (r["split"], r["sbar_m"], r["kind"]) == key]
                worst_of = lambda k, sel=sel: worst(r[k] for r in sel)  # noqa: E731
                out.append({
                    "split": split, "kind": kind, "sbar_m": sbar, "cases": len(sel),
                    "max_du_N": worst_of("max_du_N"),
                    "max_du_saturated_N": worst_of("max_du_saturated_N"),
                    "rms_du_N": float(np.sqrt(np.mean([r["rms_du_N"] ** 2 for r in sel]))),
                    "worst_eq_ff_rel": worst_of("eq_ff_rel_error"),
                    "worst_eq_noff_rel": worst_noff(sel),
                    "noff_oracle_roots": sum(r["eq_noff_oracle_m"] is not None for r in sel),
                    "min_noff_tolerance_N": min((r["noff_tolerance_N"] for r in sel
                                                 if r["noff_tolerance_N"] is not None),
                                                default=float("nan")),
                    "worst_du_over_noff_tolerance": worst(
                        (r["du_over_noff_tolerance"] for r in sel
                         if r.get("du_over_noff_tolerance") is not None),
                        default=float("nan")),
                    # None where the curves came without the split and the warp
                    "max_du_outside_car_N": worst_of("max_du_outside_car_N")
                    if all("max_du_outside_car_N" in r for r in sel) else None,
                    "worst_eq_noff_warp_rel": worst_noff(sel, "eq_noff_warp_rel_error")
                    if all("eq_noff_warp_rel_error" in r for r in sel) else None,
                    # None where a case has no equilibrium without feedforward to pull in to
                    "min_pull_in_to_m": _smallest(sel, "pull_in_to_m"),
                    "min_pull_in_to_oracle_m": _smallest(sel, "pull_in_to_oracle_m"),
                    "sign_ok": all(r["sign_ok"] for r in sel),
                    "sign_ok_where_oracle": all(r["sign_ok_where_oracle"] for r in sel),
                    "oracle_sign_ok": all(r["oracle_sign_ok"] for r in sel),
                })  # fmt: skip
    return out


def control_targets(rows: list[dict], eps2: float, eps2_today: float = 2342.0) -> list[dict]:
    """Issue 13's control-space targets, each with its measured worst value and a verdict
    (generalized error; held-out streets with the red and blue leaders, and with held-out
    colours)."""
    gen = [r for r in rows if r["kind"] == "generalized"]
    held = [r for r in gen if r["split"] == "held-out street"]
    held_col = [r for r in gen if r["split"] == "held-out street and colour"]
    worst_of = lambda sel, k: worst(r[k] for r in sel)  # noqa: E731
    checks = [
        ("equilibrium with feedforward within 5 % of s̄, held-out streets",
         worst_of(held, "eq_ff_rel_error"), 0.05),
        ("equilibrium without feedforward within 5 % of the oracle's, held-out streets",
         worst_noff(held), 0.05),
        ("equilibrium with feedforward within 10 % of s̄, held-out colours",
         worst_of(held_col, "eq_ff_rel_error"), 0.10),
        ("equilibrium without feedforward within 10 % of the oracle's, held-out colours",
         worst_noff(held_col), 0.10),
        ("cases with a wrong-sign spacing (>= 1 m from s̄), all splits",
         float(sum(not r["sign_ok"] for r in gen)), 0.0),
        ("... of them where the oracle's own sign is right",
         float(sum(not r["sign_ok_where_oracle"] for r in gen)), 0.0),
        ("ε2 (N) at s̄ = 10 m over the analysed region, at most a fifth of today's",
         eps2, eps2_today / 5),
    ]  # fmt: skip
    # NaN: no case has what the target compares against (the oracle's equilibrium): undefined
    return [{"target": t, "value": v, "limit": lim, "met": None if np.isnan(v) else bool(v <= lim)}
            for t, v, lim in checks]  # fmt: skip


def pull_in_label(v: float | None, grid_end: float, unit: str = "") -> str:
    """A pull-in limit (m) as the reports print it: "none" without an equilibrium, a lower
    bound at the grid's last spacing ``grid_end`` (the band may go further)."""
    if v is None:
        return "none"
    return f"≥ {v:.0f}{unit}" if v >= grid_end else f"{v:.1f}{unit}"


def control_markdown(summary: list[dict], targets: list[dict], grid_end: float = 80.0) -> str:
    """control.md: the summary per split and the targets; ``grid_end``: the curves' last
    spacing (m), where a pull-in limit is shown as a lower bound."""

    def pct(v):
        if np.isnan(v):
            return "oracle: none"  # the target is undefined there, not missed
        return "no root" if not np.isfinite(v) else f"{100 * v:.1f} %"

    num = lambda v, f: "–" if np.isnan(v) else format(v, f)  # noqa: E731
    yes = lambda b: "yes" if b else "**no**"  # noqa: E731
    opt = lambda v, f: "–" if v is None else f(v)  # noqa: E731
    lines = [
        "| cases | error | s̄ (m) | max abs(u - u*) (N) | saturated | RMS (N) | eq. error with "
        "ff, worst | without ff vs oracle, worst | oracle has one (cases) | 5 % of it in "
        "force, smallest (N) | abs(u - u*) there over that 5 %, worst case | sign right | "
        "where the oracle's is | oracle's sign | max abs(u - u*) from pixels away from the "
        "car (N) | rescaling warp: without ff vs oracle, worst | pulls in without ff up to "
        "(m), smallest (none: a case has no equilibrium): learned / oracle |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['split']} ({r['cases']}) | {r['kind']} | {r['sbar_m']:g} | {r['max_du_N']:.0f} "
        f"| {r['max_du_saturated_N']:.0f} | {r['rms_du_N']:.0f} | {pct(r['worst_eq_ff_rel'])} "
        f"| {pct(r['worst_eq_noff_rel'])} | {r['noff_oracle_roots']} "
        f"| {num(r['min_noff_tolerance_N'], '.0f')} "
        f"| {num(r['worst_du_over_noff_tolerance'], '.2g')} "
        f"| {yes(r['sign_ok'])} | {yes(r['sign_ok_where_oracle'])} | {yes(r['oracle_sign_ok'])} "
        f"| {opt(r['max_du_outside_car_N'], lambda v: f'{v:.0f}')} "
        f"| {opt(r['worst_eq_noff_warp_rel'], pct)} "
        f"| {pull_in_label(r['min_pull_in_to_m'], grid_end)} "
        f"/ {pull_in_label(r['min_pull_in_to_oracle_m'], grid_end)} |"
        for r in summary
    ]
    lines += ["", "| target | measured | limit | met |", "|---|---|---|---|"]
    lines += [f"| {t['target']} | {t['value']:.3g} | {t['limit']:.3g} "
              f"| {'undefined' if t['met'] is None else yes(t['met'])} |"
              for t in targets]  # fmt: skip
    return "\n".join(lines) + "\n"


def plot_control(curves: ControlCurves, path: Path, picks, fbar2: float | None = None) -> Path:
    """-u(s) (the follower force the controller asks for, N): learned (solid) against exact
    (dotted), generalized error, one panel per s̄, for the cases in ``picks``; grey, the
    cruise force ``fbar2`` (default: the road plant's), which -u must beat for a
    no-feedforward follower to gain on a leader at cruise."""
    if fbar2 is None:
        dyn = jp.CarFollowing()
        fbar2 = float(dyn.alpha2 * dyn.vbar)
    n = len(curves.sbars)
    fig, axes = figure(1, n, figsize=(3.4 * n, 3.4), sharey=True, squeeze=False)
    for j, sbar in enumerate(curves.sbars):
        ax = axes[0, j]
        for c, i in enumerate(picks):
            case = curves.cases[i]
            col = f"C{c}"
            ax.plot(curves.s, -curves.star["generalized"][i, j], ":", color=col, lw=1.2)
            ax.plot(curves.s, -curves.hat["generalized"][i, j], "-", color=col, lw=1.0,
                    label=f"{case.street} {case.colour} at {case.position:g} m")  # fmt: skip
        ax.axhline(0, color="k", lw=0.6)
        ax.axhline(fbar2, color="grey", lw=0.8)
        ax.axvline(sbar, color="k", ls="--", lw=0.6)
        ax.set_ylim(-4000, 4000)
        ax.set_title(f"s̄ = {sbar:g} m", fontsize=9)
        ax.set_xlabel("spacing s (m)")
    axes[0, 0].set_ylabel("follower force -u (N); dotted: exact; grey: cruise")
    axes[0, -1].legend(fontsize=7)
    fig.tight_layout()
    save_figure(path, fig)
    return path


def eps2_s10(curves, reference: str = "hat") -> float:
    """ε2 (N) as `jaxpix analyze` measures it: the generalized error on ``EPS2_CASE`` at its
    trained position, s̄ = 10 m, over ``EPS2_REGION``; NaN where the curves lack that case or
    s̄. ``reference``: "hat" (the learned reference) or "warp" (the rescaling warp's)."""
    if reference not in ("hat", "warp"):
        raise jp.JaxpixError(f"reference must be 'hat' or 'warp', got {reference!r}")
    pick = [i for i, c in enumerate(curves.cases)
            if (c.street, c.colour) == EPS2_CASE and not c.position]  # fmt: skip
    if not pick or curves.sbars[0] != 10.0:
        return float("nan")
    sub = dataclasses.replace(
        curves,
        cases=tuple(curves.cases[i] for i in pick),
        sbars=curves.sbars[:1],
        star={k: v[pick][:, :1] for k, v in curves.star.items()},
        hat={k: v[pick][:, :1] for k, v in getattr(curves, reference).items()},
        outside={},
        warp={},
    )
    return epsilon2(sub, "generalized", EPS2_REGION)


def control_report(synth: jp.Synthesizer, out: Path, *, quick: bool = False,
                   progress: bool = True) -> dict:  # fmt: skip
    """Control curves over s in [4, 80] m for every case and s̄ in ``SBARS``: ``control.json``
    (rows, summary, targets, ε2), ``control.md`` and ``control_curves_learned.png``."""
    cases = control_cases(quick)
    step = 2.0 if quick else 0.5
    curves = control_curves(synth, cases, SBARS, np.arange(4.0, 80.0 + 1e-9, step),
                            progress=progress)  # fmt: skip
    rows = control_metrics(curves, margin=SIGN_MARGIN)
    eps2 = eps2_s10(curves)
    summary = summarize_control(rows)
    targets = control_targets(rows, eps2)
    firsts = list(dict.fromkeys(c.split for c in cases))
    picks = [next(i for i, c in enumerate(cases) if c.split == sp) for sp in firsts]
    plot_control(curves, out / "control_curves_learned.png", picks)
    report = json_ready({"eps2_s10_N": eps2, "eps2_region_x2_m": EPS2_REGION,
                         "summary": summary, "targets": targets, "rows": rows})  # fmt: skip
    write_json(out / "control.json", report, indent=1)
    md = control_markdown(summary, targets, float(curves.s[-1]))
    atomic_write(out / "control.md", lambda t: Path(t).write_text(md))
    return report


def run(out_dir, *, checkpoint=None, quick: bool = False, progress: bool = True) -> dict:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    synth = jp.load_synthesizer(checkpoint)
    rows, raw = evaluate(
        synth,
        cases=default_cases(quick),
        s_grid=np.arange(5.5, 40.0 + 1e-9, 1.0 if quick else 0.25),
        info=jp.checkpoint_info(checkpoint),
        progress=progress,
    )
    summary = summarize_rows(rows)
    table = markdown_table(summary)
    street = jp.HELDOUT_STREETS[0]
    plot_curves(raw, out / "control_curves.png", [(street, "white", s) for s in SBARS])
    figures(synth, out)
    control = control_report(synth, out, quick=quick, progress=progress)
    report = json_ready(
        {"checkpoint": jp.checkpoint_info(checkpoint), "summary": summary, "rows": rows,
         "control": {k: control[k] for k in ("eps2_s10_N", "summary", "targets")}}
    )  # fmt: skip
    write_json(out / "openloop.json", report, indent=1)
    atomic_write(out / "openloop.md", lambda t: Path(t).write_text(table))
    return report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", help="synthesizer directory (default: the shipped one)")
    ap.add_argument("-o", "--output", default="openloop")
    ap.add_argument("--quick", action="store_true", help="one street per split, 1 m grid")
    args = ap.parse_args()
    report = run(args.output, checkpoint=args.checkpoint, quick=args.quick)
    print(markdown_table(report["summary"]))
    print(Path(args.output, "control.md").read_text())


if __name__ == "__main__":
    from jaxpix.cli import module_entry

    module_entry(main, "python -m jaxpix.analysis.openloop")
