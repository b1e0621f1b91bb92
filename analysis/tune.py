"""``jaxpix tune``: tune a gain parametrization by gradient through the closed loop, and
evaluate it against the paper's K and the best scalar K of a 1-D grid search.

Tuning and validation episodes use the training streets and colours and s̄ in {10, 20} m; the
test episodes use held-out streets, held-out colours, s̄ = 15 m (not tuned on) and fresh
initial conditions. Writes into DIR: ``gain/`` (orbax, the best gain), ``tune.json`` (the
evaluation table and the learning curve), ``learning_curve.png`` and ``gain_map.png``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np

import jaxpix as jp
from jaxpix.analysis.runs import check_frames
from jaxpix.checkpoints import latest_step
from jaxpix.dynamics import parse_profile
from jaxpix.errors import as_enum
from jaxpix.files import check_output_dir, figure, json_ready, save_figure, write_json
from jaxpix.gains import ScalarGain, initial_gain, save_gain
from jaxpix.reference import ReferenceKind, check_reference_options, make_reference
from jaxpix.tuning import CostConfig, TuneOptions, autodiff_for, evaluate, make_episodes, tune

HELDOUT_COLOURS = ("white", "black", "green")


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    param: jp.GainKind = jp.GainKind.SCALAR
    steps: int = 30
    lr: float = 0.05
    reference: ReferenceKind = ReferenceKind.LEARNED
    duration: float = 15.0
    fps: float = 10.0
    n_train: int = 8
    n_val: int = 8
    n_test: int = 16
    grid: int = 9  # scalar grid-search points, 0.1x .. 10x the paper's K
    seed: int = 0
    checkpoint: str | None = None
    size: int | None = None  # oracle only; the learned reference uses the synthesizer's
    plant: str = "road"  # or "seed" (jaxpix.Plant)
    leader_profile: str = "cruise"  # jaxpix.LeaderProfile.parse
    autodiff: jp.Autodiff | None = None  # the gradient's mode; None: by the parameter count

    def __post_init__(self):
        object.__setattr__(self, "param", as_enum(jp.GainKind, self.param, "gain parametrization"))
        object.__setattr__(self, "reference", as_enum(ReferenceKind, self.reference, "reference"))
        # bad steps, lr or autodiff fail here, before any output
        opts = TuneOptions(steps=self.steps, lr=self.lr, autodiff=self.autodiff)
        object.__setattr__(self, "autodiff", opts.autodiff)
        check_reference_options(self.reference, self.checkpoint)
        check_frames(self.duration, self.fps)
        if self.size is not None and self.reference is ReferenceKind.LEARNED:
            raise jp.JaxpixError(
                f"size {self.size} is for the oracle reference; the learned one sees images of "
                "its synthesizer's size: drop --size, or tune with --reference oracle"
            )

    def dynamics(self) -> jp.CarFollowing:
        profile = parse_profile(self.leader_profile)
        return jp.plant(self.plant, feedforward=True, profile=profile).check()


def _setup(cfg: TuneSettings):
    ref = make_reference(cfg.reference, cfg.checkpoint)
    size = ref.synth.config.size if cfg.reference is ReferenceKind.LEARNED else cfg.size or 64
    camera = jp.Camera(width=size, height=size)
    key = jax.random.key(cfg.seed)
    k1, k2, k3 = jax.random.split(key, 3)
    dyn = cfg.dynamics()
    train = make_episodes(jp.TRAIN_STREETS, jp.TRAIN_COLOURS, (10.0, 20.0), cfg.n_train, k1,
                          dyn=dyn)  # fmt: skip
    val = make_episodes(jp.TRAIN_STREETS, jp.TRAIN_COLOURS, (10.0, 20.0), cfg.n_val, k2, dyn=dyn)
    test = make_episodes(jp.HELDOUT_STREETS, HELDOUT_COLOURS, (15.0,), cfg.n_test, k3, dyn=dyn)
    sim = jp.SimConfig(duration=cfg.duration, fps=cfg.fps)
    sim = dataclasses.replace(sim, substeps=dyn.min_substeps(sim.dt))  # a braking leader
    return camera, ref, train, val, test, sim, dyn


def run_tune(out_dir, settings: TuneSettings | None = None, progress: bool = True) -> dict:
    cfg = settings or TuneSettings()
    out = check_output_dir(out_dir)
    t0 = time.perf_counter()
    camera, ref, train, val, test, sim, dyn = _setup(cfg)  # a bad checkpoint fails before output
    gain0 = initial_gain(cfg.param, camera)
    autodiff_for(gain0, cfg.autodiff, sim)  # a mode this gain cannot take fails here too
    out.mkdir(parents=True, exist_ok=True)
    cost = CostConfig()
    meta = {"reference": cfg.reference, "settings": dataclasses.asdict(cfg)}
    save = lambda g, step: save_gain(out / "gain", g, camera, step, meta)  # noqa: E731
    if latest_step(out / "gain") is None:
        save(gain0, 0)
    t_tune = time.perf_counter()
    # a run started again on the same directory resumes from out/state (the step count may
    # grow and the gradient's mode change; every other setting must match)
    run_meta = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in ("steps", "autodiff")}
    opts = TuneOptions(steps=cfg.steps, lr=cfg.lr, autodiff=cfg.autodiff)
    result = tune(gain0, camera, train, val, reference=ref, sim=sim, cost=cost, dyn=dyn,
                  options=opts, on_improve=save, progress=progress, state_dir=out / "state",
                  state_meta=run_meta)  # fmt: skip
    tune_s = time.perf_counter() - t_tune
    # the baselines under the same evaluation: the paper's K, and the best scalar on the
    # tuning batch from a 1-D grid
    ev = lambda g, ep: evaluate(g, camera, ep, reference=ref, sim=sim, cost=cost, dyn=dyn)  # noqa: E731
    ks = jp.PAPER_GAIN * np.geomspace(0.1, 10.0, cfg.grid)
    grid_costs = [ev(ScalarGain(np.float32(k)), train)["cost"] for k in ks]
    k_best = float(ks[int(np.argmin(grid_costs))])
    table = {
        "paper K": ev(ScalarGain(np.float32(jp.PAPER_GAIN)), test),
        f"best grid scalar K = {k_best:.4g}": ev(ScalarGain(np.float32(k_best)), test),
        f"tuned {cfg.param}": ev(result.gain, test),
    }
    grid_cost = table[f"best grid scalar K = {k_best:.4g}"]["cost"]
    tuned_cost = table[f"tuned {cfg.param}"]["cost"]
    improvement = 1.0 - tuned_cost / grid_cost
    report = json_ready({
        "settings": dataclasses.asdict(cfg),
        "table": table,
        "improvement_over_grid": improvement,
        "target_met": bool(improvement >= 0.2 and table[f"tuned {cfg.param}"]["collisions"] == 0),
        "grid": {"k": ks.tolist(), "train_cost": grid_costs},
        "history": result.history,
        "stopped": result.stopped,
        "autodiff": autodiff_for(gain0, cfg.autodiff, sim),  # the gradient's mode, as used
        "seconds_per_step": tune_s / max(1, result.steps_run),
        "steps_run": result.steps_run,
        "seconds": time.perf_counter() - t0,
    })  # fmt: skip
    _plot_curve(result.history, out / "learning_curve.png")
    _plot_map(result.gain, camera, out / "gain_map.png")
    write_json(out / "tune.json", report, indent=1)
    return report


def _plot_curve(history, path):
    fig, ax = figure(figsize=(6, 4))
    tr = [(h["step"], h["cost"]) for h in history if "cost" in h]
    va = [(h["step"], h["val_cost"]) for h in history if "val_cost" in h]
    if tr:
        ax.plot(*zip(*tr, strict=True), label="tuning batch")
    ax.plot(*zip(*va, strict=True), "o-", label="validation")
    ax.set_xlabel("step")
    ax.set_ylabel("closed-loop cost")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    save_figure(path, fig)


def _plot_map(gain, camera, path):
    k = np.broadcast_to(np.asarray(gain.gain_map(camera)), camera.shape)
    fig, axes = figure(1, 3, figsize=(10, 3.4))
    for c, ax in enumerate(axes):
        im = ax.imshow(k[..., c], cmap="viridis")
        ax.set_title(f"K, channel {'RGB'[c]}")
        ax.axis("off")
        fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    save_figure(path, fig)


def markdown(report: dict) -> str:
    keys = ("cost", "abs_steady_state_error_m", "settling_time_s", "overshoot_m",
            "ultimate_bound_m", "collisions", "non_finite_runs")  # fmt: skip
    lines = ["| gain | " + " | ".join(keys) + " |", "|---|" + "---|" * len(keys)]
    for name, row in report["table"].items():
        cells = ["none" if row.get(k) is None else f"{row[k]:.3g}" for k in keys]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def compare_runs(dirs) -> str:
    """One markdown table over several ``jaxpix tune`` output directories (the same test
    episodes): the paper's K and the best grid scalar once, then each tuned gain."""
    keys = ("cost", "abs_steady_state_error_m", "settling_time_s", "settled_fraction",
            "overshoot_m", "ultimate_bound_m", "collisions")  # fmt: skip
    head = ["cost", "steady-state error (m)", "settling (s)", "settled", "overshoot (m)",
            "ultimate bound (m)", "collisions"]  # fmt: skip
    lines = ["| gain (held-out test episodes) | " + " | ".join(head) + " | vs best scalar |",
             "|---|" + "---|" * (len(keys) + 1)]  # fmt: skip
    dirs = list(dirs)
    reports = [json.loads((Path(d) / "tune.json").read_text()) for d in dirs]
    # one table only over the same test episodes and loop: the tuned settings may differ
    tuned = {"param", "steps", "lr", "autodiff"}
    shared = [{k: v for k, v in r["settings"].items() if k not in tuned} for r in reports]
    for d, other in zip(dirs[1:], shared[1:], strict=True):
        diff = sorted(
            k for k in shared[0].keys() | other.keys() if shared[0].get(k) != other.get(k)
        )
        if diff:
            raise jp.JaxpixError(
                f"{str(d)!r} was tuned with other {', '.join(diff)} than {str(dirs[0])!r}: its "
                "test episodes or loop differ; compare runs made with the same settings"
            )

    def cells(row):
        return ["none" if row[k] is None else f"{row[k]:.3g}" for k in keys]

    first = reports[0]["table"]
    names = list(first)
    grid_cost = first[names[1]]["cost"]
    for name in names[:2]:
        lines.append(f"| {name} | " + " | ".join(cells(first[name])) +
                     f" | {100 * (first[name]['cost'] / grid_cost - 1):+.0f} % |")  # fmt: skip
    for r in reports:
        name = list(r["table"])[2]
        row = r["table"][name]
        base = list(r["table"].values())[1]["cost"]
        lines.append(f"| {name} | " + " | ".join(cells(row)) +
                     f" | {100 * (row['cost'] / base - 1):+.0f} % |")  # fmt: skip
    return "\n".join(lines) + "\n"
