"""The paper's theory, computed from rendered pixels for one s̄, leader and street: the
assumptions A1-A6, Lemma 1 (static output feedback from the Riccati equation with the kernel
condition), Theorem 2 (the ultimate bound from the measured ε2) against an empirical bound
from a vmapped sweep of the learned closed loop.

    jaxpix analyze --sbar 10 --street harbour --leader red -o DIR

writes ``report.md`` (tables, figures, verdicts), ``report.json`` (every number) and the
figures ``assumptions.png`` and ``uub.png`` into DIR.

Conventions. The theorem is about the decoupled subsystem: the leader at cruise speed
(x1 = 0) and the steady force fed forward, so the sweep uses ``feedforward=True`` and starts
from x1 = 0; forces are newtons (``u = force_max mean(K e)``), spacings metres, speeds m/s.
The generalized error is the one whose sign assumption A3 holds for every colour (Section
3.3), so ε2 and u* are measured for the controller selected by ``controller``.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from pathlib import Path

import numpy as np

import jaxpix as jp
from jaxpix.analysis.openloop import pull_in_label
from jaxpix.analysis.runs import check_frames
from jaxpix.assumptions import Thresholds, check_assumptions, epsilon2, error_curves
from jaxpix.errors import JaxpixError, as_enum
from jaxpix.files import atomic_write, figure, json_ready, save_figure, write_json
from jaxpix.sof import closed_form, solve_sof
from jaxpix.stability import initial_grid, sweep
from jaxpix.uub import bound_scale, bound_terms, error_envelope, theorem2


@dataclasses.dataclass(frozen=True)
class AnalyzeSettings:
    sbar: float = 10.0
    street: str = "harbour"
    leader: str = "red"
    streets: tuple = (*jp.TRAIN_STREETS, *jp.HELDOUT_STREETS)  # for A1
    controller: jp.ErrorKind = jp.ErrorKind.GENERALIZED
    gain: float = jp.PAPER_GAIN
    s_step: float = 0.25  # m, the spacing grid of the error curves
    grid: tuple = (9, 9)  # sweep initial conditions, x2 x x3
    x2_range: tuple = (-6.0, 4.0)
    x3_range: tuple = (-3.0, 3.0)
    duration: float = 30.0
    fps: float = 20.0
    checkpoint: str | None = None
    gain_file: str | None = None  # a tuned gain replaces ``gain``

    def __post_init__(self):
        object.__setattr__(self, "controller", as_enum(jp.ErrorKind, self.controller, "controller"))
        check_frames(self.duration, self.fps)


def trained_sbar_warning(sbar: float, info: dict) -> str | None:
    """A message when s̄ lies outside the synthesizer's trained references."""
    stream = info.get("stream") or {}  # fine-tuned on rendered batches: s̄ in a range
    sbars = stream.get("sbar_range") or (info.get("data") or {}).get("sbars") or [10.0, 30.0]
    lo, hi = min(sbars), max(sbars)
    if sbar < lo:
        return f"sbar = {sbar:g} m is {lo - sbar:g} m below the trained range [{lo:g}, {hi:g}] m"
    if sbar > hi:
        return f"sbar = {sbar:g} m is {sbar - hi:g} m above the trained range [{lo:g}, {hi:g}] m"
    return None


def analyze(out_dir, settings: AnalyzeSettings | None = None, *, progress: bool = True) -> dict:
    """Assumptions A1-A6, Lemma 1, Theorem 2 and an empirical sweep of the learned loop for one
    street and leader; writes report.md/json, sweep.npz and figures into ``out_dir``."""
    cfg = settings or AnalyzeSettings()
    t0 = time.perf_counter()
    synth, info, warn, camera, leader, streets, dyn, gain = _setup(cfg)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # from 2 m (closer than the synthesizer's training data, which starts at 5.5 m): the
    # assumptions are judged over 2-40 m; Theorem 2 uses the swept region within it
    s_grid = np.arange(2.0, 40.0 + 1e-9, cfg.s_step)
    curves = error_curves(camera, {n: jp.get_street(n) for n in streets}, leader, cfg.sbar,
                          s_grid, synth=synth, gain=gain, dynamics=dyn)  # fmt: skip
    rows = check_assumptions(curves, Thresholds())
    c = next(r["c"] for r in rows if r["id"] == "A5")
    k = streets.index(cfg.street)
    lemma = _lemma1(dyn, c)
    theory, x2_dom, u_star, u_hat = _theorem2(curves, cfg, k, dyn)
    scene = jp.Scene(camera, jp.get_street(cfg.street), leader)
    summ, x0s, empirical = _empirical(scene, synth, cfg, dyn, gain, out, progress)
    report = {
        "settings": {**dataclasses.asdict(cfg), "streets": list(streets)},
        "gain_mean": float(np.mean(np.asarray(gain))),
        "checkpoint": info,
        "warning": warn,
        "assumptions": rows,
        "failing_assumptions": [r["name"] for r in rows if not r["passed"]],
        "lemma1": lemma,
        "theorem2": theory,
        "empirical": empirical,
        "comparison": _comparison(theory, empirical),
        "control": _control_quality(synth, cfg, dyn, gain, out / "control_curve.png"),
        "seconds": time.perf_counter() - t0,
    }
    _plot_assumptions(curves, k, out / "assumptions.png", cfg.controller)
    _plot_uub(x2_dom, u_star, u_hat, theory, x0s, summ, dyn, out / "uub.png")
    report = json_ready(report)
    write_json(out / "report.json", report, indent=1)
    atomic_write(out / "report.md", lambda t: Path(t).write_text(markdown(report)))
    return report


def _setup(cfg: AnalyzeSettings):
    """Everything checked before any output is made."""
    synth = jp.load_synthesizer(cfg.checkpoint)
    info = jp.checkpoint_info(cfg.checkpoint)
    warn = trained_sbar_warning(cfg.sbar, info)
    if warn:
        warnings.warn(warn + "; the synthesizer extrapolates there", stacklevel=3)
    camera = jp.Camera(width=synth.config.size, height=synth.config.size)
    leader = jp.get_leader(cfg.leader)
    if leader is None:
        raise JaxpixError("--leader must name a car colour")
    leader.check()
    streets = cfg.streets if cfg.street in cfg.streets else (cfg.street, *cfg.streets)
    dyn = jp.CarFollowing(sbar=cfg.sbar, feedforward=True).check()
    gain = cfg.gain
    if cfg.gain_file:
        g = jp.load_gain(cfg.gain_file, camera)
        if isinstance(g, jp.PDGain):
            raise JaxpixError("analyze takes static gains (scalar, pixelmap, smooth), not pd")
        gain = g.gain_map(camera)
    last = 2.0 + cfg.s_step * np.floor(38.0 / cfg.s_step + 1e-9)  # the s grid's last spacing
    if not 2.0 < cfg.sbar < last:
        raise JaxpixError(
            f"sbar must lie inside the measured spacings (2, {last:g}) m, got {cfg.sbar}"
        )
    return synth, info, warn, camera, leader, streets, dyn, gain


def _lemma1(dyn, c: float) -> dict:
    """Lemma 1 numerically and in closed form, at the plant's ratios and at unequal ones (a
    heavier, draggier leader, as the appendix compared); the numerical solve is flagged, not
    raised, when it does not converge, and the report says so."""
    lemma = {"c_per_m": c}
    if c <= 0:
        return lemma
    m = (dyn.alpha1, dyn.m1, dyn.alpha2, dyn.m2)
    m_uneq = (2 * dyn.alpha1, dyn.m1, dyn.alpha2, dyn.m2)
    num, num_u = solve_sof(*m, c, throw=False), solve_sof(*m_uneq, c, throw=False)
    cf, pr = closed_form(*m, c), closed_form(*m, c, printed=True)
    cf_u, pr_u = closed_form(*m_uneq, c), closed_form(*m_uneq, c, printed=True)
    rel = lambda a, b: float(np.abs(a.P - b.P).max() / np.abs(b.P).max())  # noqa: E731
    return lemma | {
        "numerical": num.to_dict(),
        "closed_form": cf.to_dict(),
        "closed_form_vs_numerical": rel(cf, num),
        "printed_vs_numerical": rel(pr, num),
        "unequal_ratios": {
            "alpha1, m1, alpha2, m2": list(m_uneq),
            "numerical": num_u.to_dict(),
            "closed_form_vs_numerical": rel(cf_u, num_u),
            "printed_vs_numerical": rel(pr_u, num_u),
            "printed_riccati_residual": pr_u.riccati_residual,
        },
    }


def _theorem2(curves, cfg: AnalyzeSettings, k: int, dyn):
    """Theorem 2's radius and bound from the exact control of street ``k`` and ε2, both over
    the swept x2 region: the proof needs |u - u*| <= ε2 wherever it evaluates Φ and V, so the
    domain is that region (holding x2 = 0), not the whole measured grid. Returns the result
    and the domain's x2 (m), exact and learned control (N)."""
    gen = cfg.controller is jp.ErrorKind.GENERALIZED
    u_star = curves.u_star_gen[k] if gen else curves.u_star_plain[k]
    u_hat = curves.u_hat_gen[k] if gen else curves.u_hat_plain[k]
    # the domain must hold the equilibrium: a swept range on one side of it is widened to
    # three grid steps past x2 = 0 (at least 5 grid points, wherever s̄ falls on the grid)
    lo, hi = min(cfg.x2_range[0], -3 * cfg.s_step), max(cfg.x2_range[1], 3 * cfg.s_step)
    region = (curves.x2 >= lo - 1e-9) & (curves.x2 <= hi + 1e-9)
    x2, u_star_r = np.asarray(curves.x2)[region], np.asarray(u_star)[region]
    eps2_street = float(np.max(np.abs(u_hat - u_star)[region]))
    theory = theorem2(x2, u_star_r, eps2_street, m2=dyn.m2, alpha2=dyn.alpha2)
    theory["x2_domain_m"] = [float(x2.min()), float(x2.max())]
    theory["eps2_all_streets_N"] = epsilon2(curves, cfg.controller)
    theory["eps2_whole_range_N"] = float(np.max(np.abs(u_hat - u_star)))
    # The plant as simulated limits the force: with the cruise force fed forward it applies
    # applied(u) = fbar2 - clip(fbar2 - u, -F, F) where the proof has u. That is the same
    # theorem for the exact law applied(u*): a function of x2 alone, zero at x2 = 0 (fbar2 < F)
    # and of u*'s sign (clip is monotone), and |applied(u) - applied(u*)| <= |u - u*| (clip
    # is 1-Lipschitz). Its ε2 ignores the part of the error the actuator never applies.
    assert dyn.feedforward, "Theorem 2's subsystem has the cruise force fed forward"
    lim_star = _applied(dyn, u_star_r)
    du, du_lim = np.abs(u_hat[region] - u_star_r), np.abs(_applied(dyn, u_hat[region]) - lim_star)
    theory["actuator_limited"] = theorem2(x2, lim_star, float(du_lim.max()), m2=dyn.m2,
                                          alpha2=dyn.alpha2)  # fmt: skip
    # The proof bounds the error state by state: the measured error at each spacing, not its
    # maximum, is what it needs (jaxpix.uub's docstring)
    kw = {"m2": dyn.m2, "alpha2": dyn.alpha2}
    for part, star, d in ((theory, u_star_r, du), (theory["actuator_limited"], lim_star, du_lim)):
        env = error_envelope(x2, d)
        part["pointwise"] = theorem2(x2, star, env, **kw)
        # how much smaller the learned error would have to be for a bound on this domain
        part["bound_scale"] = bound_scale(x2, star, part["eps2_N"], **kw)
        part["pointwise"]["bound_scale"] = bound_scale(x2, star, env, **kw)
    return theory, x2, u_star_r, u_hat[region]


def _applied(dyn, u):
    """The force error the plant applies for ``u`` (N), with the cruise force fed forward:
    ``CarFollowing.applied`` in float64."""
    fbar2, fmax = float(dyn.fbar2), float(dyn.force_max)
    return fbar2 - np.clip(fbar2 - np.asarray(u, float), -fmax, fmax)


def _empirical(scene, synth, cfg: AnalyzeSettings, dyn, gain, out: Path, progress: bool):
    """A sweep of the learned loop over the initial region: its summary, the initial error
    states (for the plots) and the empirical ultimate bound; writes sweep.npz."""
    ctrl = jp.PixelController(gain, cfg.controller).check(scene.camera)
    ref = jp.LearnedReference(synth, background=jp.BackgroundSource.SYNTH)
    inits = initial_grid(dyn, cfg.x2_range, cfg.x3_range, cfg.grid)
    x0s = np.asarray(dyn.error_state(inits))  # this plant's (x1, x2, x3, p)
    sim = jp.SimConfig(duration=cfg.duration, fps=cfg.fps)
    summ = sweep(scene, dyn, ctrl, inits, reference=ref, config=sim, progress=progress)
    collided = np.asarray(summ.collided)
    arrays = {f.name: np.asarray(getattr(summ, f.name)) for f in dataclasses.fields(summ)}
    atomic_write(out / "sweep.npz", lambda t: np.savez(t, x0s=x0s, **arrays))
    finite = np.asarray(summ.finite)
    alive = ~collided & finite
    sse = np.abs(np.asarray(summ.steady_state_error_m))
    empirical = {
        "runs": int(len(x0s)),
        "collisions": int(collided.sum()),
        "non_finite_runs": int((~finite).sum()),
        "ultimate_bound": float(np.asarray(summ.ultimate_bound_state)[alive].max())
        if alive.any()
        else None,
        "worst_steady_state_error_m": float(sse[alive].max()) if alive.any() else None,
    }
    if empirical["ultimate_bound"] is None:
        empirical["message"] = (
            "every run collided or left the floats: no ultimate bound; shrink the initial "
            "region or lower the gain"
        )
    return summ, x0s, empirical


def _where(q: dict) -> str:
    """Where a Theorem 2 result's radius lies, for the report."""
    if q["radius_at"] is None:
        return ""
    corner = ", the evaluated box corner: at least that" if q["radius_at_grid_corner"] else ""
    return f" (at x2 = {q['radius_at'][0]:.3g} m, x3 = {q['radius_at'][1]:.3g} m/s{corner})"


def _scale(f: float | None) -> str:
    """A ``bound_scale`` factor, for the report."""
    if f is None:
        return "none (not even an exact reference)"
    return "below 0.01" if f == 0 else f"{f:.2f}"


def _comparison(theory: dict, empirical: dict) -> str:
    """One sentence: the empirical bound against the theorem's."""
    theo_b, emp_b = theory["ultimate_bound"], empirical["ultimate_bound"]
    if emp_b is None:
        return "no empirical bound (every run collided or left the floats)"
    if theo_b is not None:
        return f"empirical {emp_b:.2f} {'<=' if emp_b <= theo_b else '>'} theoretical {theo_b:.2f}"
    fl = theory["x2_floor_m"]
    edge = " (the evaluated box's corner: at least that)" if theory["radius_at_grid_corner"] else ""
    return (
        f"the theorem's bound is not established inside its domain, the swept x2 range "
        f"(radius {theory['domain_radius']:.1f}): dV/dt may be positive out to r = "
        f"{theory['radius']:.1f}{edge}, because the synthesis error ε2 = {theory['eps2_N']:.0f} N "
        f"is large: the bound needs |x3| >= ε2/α2 = {theory['x3_floor_mps']:.1f} m/s for "
        f"every choice of weights, and |u*(x2)| >= ε2 only beyond x2 = "
        f"{'never' if fl[0] is None else f'-{fl[0]:.1f}'} / "
        f"{'never' if fl[1] is None else f'+{fl[1]:.1f}'} m (A6 holds as an assumption, "
        f"but its ε is too large for the bound to be informative); the empirical bound "
        f"{emp_b:.2f} lies inside it trivially"
    )


CONTROL_S_MAX = 80.0  # m: the control curve's last spacing


def _control_quality(synth, cfg: AnalyzeSettings, dyn, gain, path) -> list[dict]:
    """The control curve of the analysed street and leader over s in [4, 80] m, learned
    against exact (``jaxpix.quality``), and its plot."""
    from jaxpix.quality import Case, control_curves, control_metrics

    s_grid = np.arange(4.0, CONTROL_S_MAX + 1e-9, 0.5)
    curves = control_curves(synth, [Case(cfg.street, cfg.leader)], [cfg.sbar], s_grid,
                            gain=gain, dynamics=dyn)  # fmt: skip
    rows = control_metrics(curves, dynamics=dyn)
    fig, ax = figure(figsize=(6.5, 3.8))
    for kind, col in (("plain", "C0"), ("generalized", "C1")):
        ax.plot(s_grid, -curves.star[kind][0, 0], ":", color=col, label=f"exact, {kind}")
        ax.plot(s_grid, -curves.hat[kind][0, 0], "-", color=col, label=f"learned, {kind}")
    ax.axhline(0, color="k", lw=0.6)
    ax.axhline(float(dyn.alpha2 * dyn.vbar), color="grey", lw=0.6, ls="--",
               label="cruise force (no feedforward)")  # fmt: skip
    ax.axvline(cfg.sbar, color="k", ls="--", lw=0.6)
    ax.set_ylim(-2 * float(dyn.force_max), 2 * float(dyn.force_max))
    ax.set_xlabel("spacing s (m)")
    ax.set_ylabel("follower force -u (N)")
    ax.set_title(f"control curve, {cfg.street} {cfg.leader}, s̄ = {cfg.sbar:g} m", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(path, fig)
    return rows


def _plot_assumptions(curves, k, path, kind):
    x2 = curves.x2
    fig, ax = figure(2, 3, figsize=(13, 7))
    ax = ax.ravel()
    for i, name in enumerate(curves.streets):
        lw = 2.0 if i == k else 0.8
        ax[0].plot(x2, curves.norm_plain[i], lw=lw, label=name)
        ax[1].plot(x2, curves.dev[i] / np.maximum(curves.norm_plain[i], 1e-9), lw=lw)
        ax[2].plot(x2, np.sign(x2) * np.sign(curves.sum_gen[i]), lw=lw)
        ax[3].plot(x2, curves.norm_plain[i] ** 2, lw=lw)
        ax[4].plot(x2, curves.eps1[i], lw=lw)
    ax[2].plot(x2, np.sign(x2) * np.sign(curves.sum_plain[k]), "k:", lw=1, label="plain")
    u_star = curves.u_star_gen[k] if kind == "generalized" else curves.u_star_plain[k]
    u_hat = curves.u_hat_gen[k] if kind == "generalized" else curves.u_hat_plain[k]
    ax[5].plot(x2, u_star, label="u* (exact)")
    ax[5].plot(x2, u_hat, label="u (learned)")
    titles = [
        "A2: ||h(x2)||", "A1: ||h - mean h|| / ||h||", "A3: sign agreement (+1 = holds)",
        "A4/A5: ||h||^2", "A6: ||ȳ - ŷ̄||_2", f"control, {kind} error (N)",
    ]  # fmt: skip
    for a, t in zip(ax, titles, strict=True):
        a.set_title(t, fontsize=9)
        a.set_xlabel("x2 = s̄ - s (m)")
        a.axvline(0, color="k", lw=0.5)
    ax[0].legend(fontsize=7)
    ax[2].legend(fontsize=7)
    ax[5].legend(fontsize=7)
    fig.tight_layout()
    save_figure(path, fig)


def _plot_uub(x2, u_star, u_hat, theory, x0s, summ, dyn, path):
    """Where Φ > 0 over Theorem 2's domain (``x2`` in m, the exact and learned control
    ``u_star`` and ``u_hat`` in N there), the radii, and the empirical bound; beside it the
    learned error per x2, against |u*|, the scalar ε2 and the pointwise factor's envelope."""
    order = np.argsort(x2)
    x2, u_star, u_hat = x2[order], u_star[order], u_hat[order]
    x3 = np.linspace(-15, 15, 241)
    X2, X3 = np.meshgrid(x2, x3)
    phi, _ = bound_terms((X2, X3), u_star, theory["eps2_N"], dyn.m2, dyn.alpha2,
                         theory["w3"])  # fmt: skip
    fig, (ax, ax2) = figure(1, 2, figsize=(13, 5), gridspec_kw={"width_ratios": [7, 5]})
    ax.contourf(X2, X3, (phi > 0).astype(float), levels=[0.5, 1.5], colors=["#f4c7c3"])
    ax.contour(X2, X3, phi, levels=[0.0], colors="r", linewidths=0.8)
    t = np.linspace(0, 2 * np.pi, 200)
    circles = (
        (theory["radius"], "r--", "r (dV/dt <= 0 outside)"),
        (theory["ultimate_bound"], "b-", "theoretical ultimate bound"),
    )
    for r, style, lbl in circles:
        if r is not None:
            ax.plot(r * np.cos(t), r * np.sin(t), style, label=f"{lbl}: {r:.2f}")
    ub = np.asarray(summ.ultimate_bound_state)
    ok = ~np.asarray(summ.collided) & np.asarray(summ.finite)
    sc = ax.scatter(x0s[:, 1], x0s[:, 2], c=np.where(ok, ub, np.nan), s=18, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="empirical tail sup ||(x2, x3)|| per initial state")
    if ok.any():
        e = float(ub[ok].max())
        ax.plot(e * np.cos(t), e * np.sin(t), "g-", label=f"empirical ultimate bound: {e:.2f}")
    ax.set_xlim(x2[0], x2[-1])
    ax.set_ylim(-15, 15)
    ax.set_xlabel("x2 = s̄ - s (m)")
    ax.set_ylabel("x3 = v̄ - v2 (m/s)")
    ax.set_title("Theorem 2: shaded where the bound allows dV/dt > 0", fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    du_lim = np.abs(_applied(dyn, u_hat) - _applied(dyn, u_star))
    ax2.semilogy(x2, np.abs(u_star), "k-", label="|u*|, exact")
    ax2.semilogy(x2, np.maximum(np.abs(u_hat - u_star), 1.0), "r-", lw=3, alpha=0.5,
                 label="|û - u*|, asked")  # fmt: skip
    ax2.semilogy(x2, np.maximum(du_lim, 1.0), "b-", label="the same, applied (actuator's limit)")
    ax2.axhline(theory["eps2_N"], color="r", ls=":", label=f"scalar ε2 {theory['eps2_N']:.0f} N")
    f = theory["actuator_limited"]["pointwise"]["bound_scale"]
    if f:
        env = f * error_envelope(x2, du_lim)
        ax2.semilogy(x2, np.maximum(env, 1.0), "b--",
                     label=f"applied error x {f:.2f}: a bound is established")  # fmt: skip
    ax2.set_xlabel("x2 = s̄ - s (m)")
    ax2.set_ylabel("force (N; errors below 1 N drawn at 1)")
    ax2.set_title("The learned error per spacing (what ε2 pointwise uses)", fontsize=9)
    ax2.legend(fontsize=7)
    fig.tight_layout()
    save_figure(path, fig)


def markdown(r: dict) -> str:
    s = r["settings"]
    lines = [
        f"# jaxpix analysis: s̄ = {s['sbar']:g} m, {s['leader']} leader, {s['street']}",
        "",
        f"Synthesizer: {r['checkpoint'].get('name')} ({r['checkpoint'].get('size')} px), "
        f"controller: {s['controller']}, gain "
        + (
            f"from {s['gain_file']} (mean {r['gain_mean']:.4g})"
            if s.get("gain_file")
            else f"K = {s['gain']:g}"
        )
        + ". Generated in "
        f"{r['seconds']:.0f} s.",
        "",
    ]
    if r["warning"]:
        lines += [f"**Warning:** {r['warning']}.", ""]
    lines += ["## Assumptions", "", "| assumption | value | threshold | verdict | measure |",
              "|---|---|---|---|---|"]  # fmt: skip
    for a in r["assumptions"]:
        verdict = "pass" if a["passed"] else "**fail**"
        lines.append(
            f"| {a['name']} | {a['value']:.4g} | {a['threshold']:.4g} | {verdict} | {a['detail']} |"
        )
    lines += ["", "![assumptions](assumptions.png)", "", "## Lemma 1 (static output feedback)", ""]
    lem = r["lemma1"]
    if "numerical" in lem:
        n = lem["numerical"]
        ev = ", ".join(f"{e[0]:.4g}{e[1]:+.4g}i" for e in n["eigenvalues"])
        u = lem["unequal_ratios"]
        lines += [
            f"c = {lem['c_per_m']:.4g} per m (from A5). Numerical solution (optimistix dogleg "
            f"on the Riccati equation, the kernel condition and G2 = 0), "
            + (
                "converged"
                if n["converged"]
                else "**did not converge: the closed form below is the result to use**"
            )
            + f" in {n['steps']} steps: Riccati residual "
            f"{n['riccati_residual']:.2e}, kernel residual {n['kernel_residual']:.2e}, "
            f"P >= 0: {n['psd']} (min eigenvalue {n['min_eigenvalue_P']:.4g}).",
            "",
            f"Static output feedback u = {n['gain_N_per_m']:.4g} x2 (N per m of spacing error); "
            f"closed-loop eigenvalues {ev}; stable: {n['stable']}.",
            "",
            f"Appendix closed form vs numerical (max relative difference in P): "
            f"{lem['closed_form_vs_numerical']:.2e} at equal α/m; with α1/m1 ≠ α2/m2 "
            f"({u['alpha1, m1, alpha2, m2']}): corrected closed form "
            f"{u['closed_form_vs_numerical']:.2e}, printed formula "
            f"{u['printed_vs_numerical']:.2e} (its Riccati residual "
            f"{u['printed_riccati_residual']:.3g}: the printed p11 has m1/α1 + m1/α1 where the "
            f"equations give m1/α1 + m2/α2).",
        ]
    else:
        lines.append("A5 gave c = 0: Lemma 1 does not apply.")
    t = r["theorem2"]
    lim = t["actuator_limited"]
    e = r["empirical"]
    fmt = lambda v: "not established" if v is None else f"{v:.3g}"  # noqa: E731
    lines += [
        "",
        "## Theorem 2 (ultimate bound)",
        "",
        f"ε2 = sup |u - u*| = {t['eps2_N']:.4g} N on this street over the swept x2 range "
        f"({t['eps2_whole_range_N']:.4g} N over all spacings 2-40 m, "
        f"{t['eps2_all_streets_N']:.4g} N over all streets). Lyapunov weights w1 = 1, "
        f"w2 = {t['w2']:.4g}, w3 = {t['w3']:.4g}, w4 = {t['w4']:.4g}.",
        "",
        f"Radius r outside which dV/dt <= 0: {fmt(t['radius'])}; ultimate bound (smallest level "
        f"set of V containing that ball): {fmt(t['ultimate_bound'])} (domain: the swept x2 range "
        f"{t['x2_domain_m'][0]:g} to {t['x2_domain_m'][1]:g} m, where ε2 holds; radius "
        f"{t['domain_radius']:.3g}).",
        "",
        f"With the actuator's limit (the force the plant applies, fbar2 - clip(fbar2 - u, "
        f"±force_max), in place of u and u*, the same theorem): ε2 = {lim['eps2_N']:.4g} N, "
        f"|x3| floor {lim['x3_floor_mps']:.3g} m/s, radius {fmt(lim['radius'])}"
        f"{' (the evaluated box corner: at least that)' if lim['radius_at_grid_corner'] else ''}"
        f", ultimate bound {fmt(lim['ultimate_bound'])}.",
        "",
        "With ε2 pointwise (the proof bounds the error state by state, so the error measured at "
        "each x2, raised to its grid neighbours', may replace its maximum): "
        + "; ".join(
            f"{name}: ε2(0) = {q['eps2_at_equilibrium_N']:.4g} N, |x3| floor at x2 = 0 "
            f"{q['x3_floor_mps']:.3g} m/s, radius {fmt(q['radius'])}{_where(q)}, "
            f"ultimate bound {fmt(q['ultimate_bound'])}"
            for name, q in (("forces asked", t["pointwise"]), ("forces applied", lim["pointwise"]))
        )
        + ".",
        "",
        "The bound would be established on this domain with the learned error (with the "
        "actuator's limit: the applied force's error) scaled alike at every x2 by "
        + ", ".join(
            f"{_scale(f)} ({name})"
            for name, f in (
                ("ε2", t["bound_scale"]),
                ("ε2 pointwise", t["pointwise"]["bound_scale"]),
                ("with the actuator's limit", lim["bound_scale"]),
                ("with the actuator's limit, pointwise", lim["pointwise"]["bound_scale"]),
            )
        )
        + ".",
        "",
        f"Empirical: {e['runs']} runs of the learned loop, {e['collisions']} collisions, "
        f"ultimate bound {fmt(e['ultimate_bound'])}.",
        "",
        f"**Comparison:** {r['comparison']}.",
    ]
    if r["failing_assumptions"]:
        lines += ["", "Failing assumptions: " + ", ".join(r["failing_assumptions"]) + "."]
    lines += ["", "![Theorem 2](uub.png)", ""]
    pct = lambda v: "no root" if v is None else f"{100 * v:.1f} %"  # noqa: E731
    m = lambda v: "none" if v is None else f"{v:.2f} m"  # noqa: E731
    lines += ["## Control quality (learned against exact, s from 4 to 80 m)", "",
              "| error | max abs(u - u*) (N) | RMS (N) | equilibrium with ff (oracle) | error "
              "| without ff (oracle) | error | pulls in without ff up to (oracle) "
              "| sign right everywhere |",
              "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    reach = lambda v: pull_in_label(v, CONTROL_S_MAX, " m")  # noqa: E731
    for c in r.get("control", []):
        lines.append(
            f"| {c['kind']} | {c['max_du_N']:.0f} | {c['rms_du_N']:.0f} "
            f"| {m(c['eq_ff_m'])} ({m(c['eq_ff_oracle_m'])}) | {pct(c['eq_ff_rel_error'])} "
            f"| {m(c['eq_noff_m'])} ({m(c['eq_noff_oracle_m'])}) | {pct(c['eq_noff_rel_error'])} "
            f"| {reach(c.get('pull_in_to_m'))} ({reach(c.get('pull_in_to_oracle_m'))}) "
            f"| {'yes' if c['sign_ok'] else 'no: ' + str(c['wrong_sign_m'][:4])} |"
        )
    lines += ["", "![control curve](control_curve.png)", ""]
    return "\n".join(lines)
