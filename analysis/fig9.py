"""The paper's Fig. 9 scenario: both cars at rest 10 m apart, the leader pulling away towards
its cruise speed, s̄ = 10 m and 20 m, plain and generalized controllers with the paper's gain,
on training and held-out streets and colours, with the exact (oracle, Problem 1) and the
learned (synthesizer, Problem 2) reference side by side.

    python -m analysis.fig9 [-o DIR] [--references oracle,learned] [--duration 60] [--fps 40]

Writes ``fig9.json``, ``fig9.md`` (table) and ``fig9.png`` (spacing against time). Each
(reference, controller) pair is one vmapped, jitted run over all cases. Also gives each
setting's equilibrium spacing: where the controller's force holds the follower at the leader's
cruise speed (the steady-state offset a pure pixel controller leaves).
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
from analysis.runs import json_ready  # noqa: E402
from jaxpix.closedloop import check_inputs  # noqa: E402
from jaxpix.images import atomic_write  # noqa: E402
from jaxpix.stability import nearest_root, summary_dict  # noqa: E402


@jax.jit
def _residuals(scene, dyn, ctrl, ref, s_grid):
    """applied(u(s)) with both cars at cruise speed, at each spacing of ``s_grid``."""

    def residual(s):
        x = dyn.state(s, dyn.vbar, dyn.vbar)
        return dyn.applied(ctrl.output(scene, dyn, ref, x, 0.0))

    return jax.vmap(residual)(s_grid)


def equilibrium_spacing(scene, dyn, ctrl, s_grid, reference=None) -> float | None:
    """Spacing at which the controller's force error holds the follower at cruise speed:
    ``applied(u(s)) = 0`` with both cars at ``vbar``; None if no crossing on ``s_grid``."""
    ref = jp.OracleReference() if reference is None else reference
    r = np.asarray(_residuals(scene, dyn, ctrl, ref, jnp.asarray(s_grid, jnp.float32)))
    return nearest_root(s_grid, r, float(dyn.sbar))


CASES = (("downtown", "red"), ("suburb", "blue"), ("harbour", "red"), ("dusk", "white"))


def _split(street, colour):
    st = "train" if street in jp.TRAIN_STREETS else "held-out"
    co = "train" if colour in jp.TRAIN_COLOURS else "held-out"
    return f"{st} street, {co} colour"


def run(
    out_dir,
    *,
    duration=60.0,
    fps=40.0,
    cases=CASES,
    sbars=(10.0, 20.0),
    references=("oracle", "learned"),
    controllers=("plain", "generalized"),
    checkpoint=None,
    feedforward=False,
    size=None,
    progress=True,
) -> list[dict]:
    """Run every (reference, controller) over cases x sbars; write the table and figure."""
    from tqdm.auto import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    synth = jp.load_synthesizer(checkpoint) if "learned" in references else None
    size = size or (synth.config.size if synth is not None else 64)
    camera = jp.Camera(width=size, height=size)
    cfg = jp.SimConfig(duration=duration, fps=fps)
    combos = [(st, co, sb) for st, co in cases for sb in sbars]
    scenes = jp.Scene(
        camera,
        jp.stack([jp.get_street(st) for st, _, _ in combos]),
        jp.stack([jp.get_leader(co) for _, co, _ in combos]),
    )
    dyn0 = jp.CarFollowing(feedforward=feedforward)
    dyns = jax.tree_util.tree_map(
        lambda *x: jnp.stack(x),
        *[jp.CarFollowing(sbar=sb, feedforward=feedforward) for _, _, sb in combos],
    )
    x0 = jnp.stack([dyn0.state(10.0, 0.0, 0.0)] * len(combos))  # both at rest, 10 m apart
    refs = {"oracle": jp.OracleReference()}
    if synth is not None:
        refs["learned"] = jp.LearnedReference(synth.check(camera), background="synth")
    rows, curves = [], []
    jobs = [(r, k) for r in references for k in controllers]
    for ref_name, kind in tqdm(jobs, desc="fig9", unit="run set", disable=not progress):
        ref = refs[ref_name]
        ctrl = jp.PixelController(jp.PAPER_GAIN, kind)
        check_inputs(  # once, on concrete values, outside jit
            jp.Scene(camera, jp.get_street(cases[0][0]), jp.get_leader(cases[0][1])),
            dyn0, ctrl, x0[0], cfg, ref,
        )  # fmt: skip

        def one(scene, dyn, x, ref=ref, ctrl=ctrl):
            traj = jp.simulate(scene, dyn, ctrl, x, reference=ref, config=cfg)
            return traj, jp.summarize(traj, dyn.sbar)

        axes = (jp.Scene(None, 0, 0), 0, 0)  # one camera for all cases
        trajs, summ = jax.jit(jax.vmap(one, in_axes=axes))(scenes, dyns, x0)
        for i, (street, colour, sbar) in enumerate(combos):
            scene_i = jp.Scene(camera, jp.get_street(street), jp.get_leader(colour))
            dyn_i = jp.CarFollowing(sbar=sbar, feedforward=feedforward)
            s_eq = equilibrium_spacing(scene_i, dyn_i, ctrl, np.linspace(4.0, 60.0, 225), ref)
            summ_i = summary_dict(jax.tree_util.tree_map(lambda a, i=i: a[i], summ))
            rows.append(
                {
                    "reference": ref_name,
                    "controller": kind,
                    "street": street,
                    "colour": colour,
                    "split": _split(street, colour),
                    "sbar_m": sbar,
                    "final_spacing_m": float(trajs.spacing[i, -1]),
                    "equilibrium_spacing_m": s_eq,
                    **summ_i,
                }
            )
            curves.append(
                (ref_name, kind, street, colour, sbar, np.asarray(trajs.t[i]),
                 np.asarray(trajs.spacing[i]))
            )  # fmt: skip
    _plot(curves, out / "fig9.png", sbars, controllers)
    atomic_write(
        out / "fig9.json", lambda t: Path(t).write_text(json.dumps(json_ready(rows), indent=2))
    )
    table = markdown(rows)
    atomic_write(out / "fig9.md", lambda t: Path(t).write_text(table))
    return rows


def _plot(curves, path, sbars, controllers):
    fig, axes = plt.subplots(
        len(controllers), len(sbars), figsize=(5.5 * len(sbars), 3.6 * len(controllers)),
        sharex=True, squeeze=False,
    )  # fmt: skip
    for ref, kind, street, colour, sbar, t, s in curves:
        ax = axes[controllers.index(kind), sbars.index(sbar)]
        ax.plot(t, s, ls="-" if ref == "learned" else ":", lw=1.2, label=f"{ref} {street} {colour}")
        ax.axhline(sbar, color="k", ls="--", lw=0.8)
        ax.set_title(f"{kind} error, s̄ = {sbar:g} m, K = paper's")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    for ax in axes[:, 0]:
        ax.set_ylabel("spacing (m)")
    axes[0, -1].legend(fontsize=7, loc="best")
    fig.tight_layout()
    atomic_write(path, lambda t: fig.savefig(t, format="png", dpi=100))
    plt.close(fig)


KEYS = (
    "reference",
    "controller",
    "street",
    "colour",
    "sbar_m",
    "steady_state_error_m",
    "overshoot_m",
    "settling_time_s",
    "ultimate_bound_m",
    "equilibrium_spacing_m",
    "collided",
)


def markdown(rows) -> str:
    def fmt(v):
        if v is None:
            return "none"
        return f"{v:.2f}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(KEYS) + " |", "|" + "---|" * len(KEYS)]
    lines += ["| " + " | ".join(fmt(r[k]) for k in KEYS) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="fig9")
    ap.add_argument("--references", default="oracle,learned")
    ap.add_argument("--checkpoint", help="synthesizer directory (default: the shipped one)")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--fps", type=float, default=40.0)
    ap.add_argument("--feedforward", action="store_true")
    args = ap.parse_args()
    rows = run(
        args.output,
        duration=args.duration,
        fps=args.fps,
        references=tuple(args.references.split(",")),
        checkpoint=args.checkpoint,
        feedforward=args.feedforward,
    )
    print(markdown(rows))


if __name__ == "__main__":
    main()
