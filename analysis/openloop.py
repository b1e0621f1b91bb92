"""Open-loop quality of a synthesizer (issue 4): how close ŷ̄ = I_Syn(s̄, I_Cam(s)) is to the
true view I_Cam(s̄), and where the pixel control changes sign.

For each (street, colour, camera position) case and each s̄, over observation spacings s:

* per-pixel L1 and PSNR (dB, peak 1) of ŷ̄ against the true render, and the same for the
  untouched camera image y (the "copy" baseline the network must beat);
* the equilibrium spacing: where u(s) = mean(K (ŷ̄(s) - y(s))) changes sign (plain error), and
  likewise for the generalized error |y - y0| - |ŷ̄ - y0| with the rendered background y0.
  With a scalar K its sign does not matter; the distance from s̄ is the loop's steady-state
  error when the feedforward holds the cruise force.

    python -m analysis.openloop [--checkpoint DIR] [-o DIR]

writes ``openloop.json``, ``openloop.md`` and the figures ``views_fixed_sbar.png`` (the paper's
Figs. 5-6: camera and synthesized views for one s̄ across streets), ``views_across_sbar.png``
(Figs. 7-8: one view for s̄ = 10, 20, 30) and ``control_curves.png`` (u(s) with its roots).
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
from tqdm.auto import tqdm  # noqa: E402

import jaxpix as jp  # noqa: E402
from analysis.runs import json_ready  # noqa: E402
from jaxpix.images import atomic_write, contact_sheet  # noqa: E402
from jaxpix.stability import nearest_root  # noqa: E402

SBARS = (10.0, 15.0, 20.0, 25.0, 30.0)
TRAINED_SBARS = (10.0, 20.0, 30.0)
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


def _psnr(mse):
    return 10.0 * np.log10(1.0 / np.maximum(mse, 1e-12))


def evaluate(
    synth: jp.Synthesizer,
    *,
    cases: list[dict] | None = None,
    sbars=SBARS,
    s_grid=None,
    progress: bool = True,
) -> tuple[list[dict], dict]:
    """Rows (one per case and s̄) of L1, PSNR and equilibrium spacings, and the raw curves
    of the last case for plotting."""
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
            u_plain = (hat[b] - y).mean(axis=(1, 2, 3))
            u_gen = (np.abs(y - bg) - np.abs(hat[b] - bg)).mean(axis=(1, 2, 3))
            eq_p = nearest_root(s_grid, u_plain, float(sbar))
            eq_g = nearest_root(s_grid, u_gen, float(sbar))
            rows.append(
                {
                    **case,
                    "sbar_m": float(sbar),
                    "trained_sbar": bool(float(sbar) in TRAINED_SBARS),
                    "l1": float(np.abs(err).mean()),
                    "psnr_db": float(_psnr((err**2).mean(axis=(1, 2, 3))).mean()),
                    "copy_l1": float(np.abs(copy).mean()),
                    "copy_psnr_db": float(_psnr((copy**2).mean(axis=(1, 2, 3))).mean()),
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
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharex=True)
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
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)
    return path


def run(out_dir, *, checkpoint=None, quick: bool = False, progress: bool = True) -> dict:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    synth = jp.load_synthesizer(checkpoint)
    rows, raw = evaluate(
        synth,
        cases=default_cases(quick),
        s_grid=np.arange(5.5, 40.0 + 1e-9, 1.0 if quick else 0.25),
        progress=progress,
    )
    summary = summarize_rows(rows)
    table = markdown_table(summary)
    street = jp.HELDOUT_STREETS[0]
    plot_curves(raw, out / "control_curves.png", [(street, "white", s) for s in SBARS])
    figures(synth, out)
    report = json_ready(
        {"checkpoint": jp.checkpoint_info(checkpoint), "summary": summary, "rows": rows}
    )
    atomic_write(out / "openloop.json", lambda t: Path(t).write_text(json.dumps(report, indent=1)))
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


if __name__ == "__main__":
    main()
