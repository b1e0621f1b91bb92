"""Closed-loop runs and sweeps written to disk: CSV, JSON and figures (the CLI's simulate and
sweep), built on ``jaxpix.simulate`` and ``jaxpix.sweep``."""

from __future__ import annotations

import csv
import dataclasses
import io
import time
from pathlib import Path

import jax
import numpy as np

import jaxpix as jp
from jaxpix.dynamics import parse_profile
from jaxpix.errors import as_enum
from jaxpix.files import (
    cell_extent,
    figure,
    json_ready,  # noqa: F401 (re-exported: its home was here)
    save_figure,
    write_json,
    write_text,
)
from jaxpix.reference import ReferenceKind, check_reference_options, make_reference
from jaxpix.stability import summary_dict

# Frames per run the workflows accept: 2000 s at 100 fps. Above it a run is hours of rendering
# that a mistyped --duration or --fps starts without asking.
MAX_FRAMES = 200_000


def check_frames(duration: float, fps: float) -> None:
    """Refuse a run of the workflows longer than ``MAX_FRAMES`` frames (seconds x fps)."""
    frames = duration * fps
    if frames > MAX_FRAMES:
        raise jp.JaxpixError(
            f"duration {duration:g} s at {fps:g} fps is {frames:.0f} frames, over the "
            f"{MAX_FRAMES} a run of the workflows may have; lower the duration or the frame "
            "rate (or call jaxpix.simulate)"
        )


@dataclasses.dataclass(frozen=True)
class LoopSettings:
    """What a run or a sweep closes the loop over (shared by ``simulate_run`` and
    ``sweep_run``, and written into their JSON)."""

    sbar: float = 20.0
    duration: float = 60.0
    fps: float = 40.0
    mode: jp.Mode = jp.Mode.SAMPLED
    background: jp.CameraMotion = jp.CameraMotion.MOVING
    controller: jp.ErrorKind = jp.ErrorKind.PLAIN
    gain: float = jp.PAPER_GAIN
    street: str | int = "downtown"
    leader: str = "red"
    width: int = 64
    height: int = 64
    feedforward: bool = False
    gain_file: str | None = None  # a tuned gain (jaxpix tune -o DIR: DIR/gain), replaces gain
    reference: ReferenceKind = ReferenceKind.ORACLE  # learned: its size sets the camera's
    checkpoint: str | None = None
    plant: str = "road"  # or "seed" (jaxpix.Plant)
    leader_profile: str = "cruise"  # jaxpix.LeaderProfile.parse: cruise, seed, brake:T:D, ...

    def __post_init__(self):
        for name, cls in (("mode", jp.Mode), ("background", jp.CameraMotion),
                          ("controller", jp.ErrorKind), ("reference", ReferenceKind)):  # fmt: skip
            object.__setattr__(self, name, as_enum(cls, getattr(self, name), name))
        check_reference_options(self.reference, self.checkpoint)
        check_frames(self.duration, self.fps)

    def build(self):
        """``(scene, dynamics, controller, config)``, checked (one-line errors)."""
        camera = jp.Camera(width=self.width, height=self.height).check()
        leader = jp.get_leader(self.leader)
        if leader is None:
            raise jp.JaxpixError(
                f"a closed loop needs a leading car, not {self.leader!r}; give a leader colour: "
                + ", ".join(jp.LEADER_COLOURS)
            )
        scene = jp.Scene(camera, jp.get_street(self.street), leader.check())
        dyn = self.dynamics()
        if self.gain_file:
            from jaxpix.gains import load_gain

            ctrl = load_gain(self.gain_file, camera).controller(camera, self.controller)
        else:
            ctrl = jp.PixelController(self.gain, self.controller)
        ctrl = ctrl.check(camera)
        config = jp.SimConfig(
            duration=self.duration, fps=self.fps, mode=self.mode, background=self.background
        )
        # a braking leader may need more ODE steps per frame than one
        config = dataclasses.replace(config, substeps=dyn.min_substeps(config.dt))
        return scene, dyn, ctrl, config

    def dynamics(self):
        """The plant with this run's s̄, feedforward and leader profile, checked."""
        profile = parse_profile(self.leader_profile)
        return jp.plant(
            self.plant, sbar=self.sbar, feedforward=self.feedforward, profile=profile
        ).check()

    def make_reference(self):
        return make_reference(self.reference, self.checkpoint)

    def to_dict(self) -> dict:
        return {**dataclasses.asdict(self), "street": str(self.street)}


def plot_trajectory(traj, sbar: float, title: str):
    t = np.asarray(traj.t)
    fig, axes = figure(3, 1, figsize=(7, 7), sharex=True)
    axes[0].plot(t, np.asarray(traj.spacing), label="spacing s")
    axes[0].axhline(sbar, color="k", ls="--", lw=1, label="desired s̄")
    axes[0].set_ylabel("spacing (m)")
    axes[0].legend(loc="best")
    axes[1].plot(t, np.asarray(traj.v1), label="leader v1")
    axes[1].plot(t, np.asarray(traj.v2), label="follower v2")
    axes[1].set_ylabel("speed (m/s)")
    axes[1].legend(loc="best")
    axes[2].plot(t, np.asarray(traj.u))
    axes[2].set_ylabel("force error u (N)")
    axes[2].set_xlabel("time (s)")
    if bool(traj.collided):
        for ax in axes:
            ax.axvline(float(traj.t_collision), color="r", lw=1)
        axes[0].set_title(f"{title} — collision at {float(traj.t_collision):.2f} s")
    else:
        axes[0].set_title(title)
    fig.tight_layout()
    return fig


def simulate_run(
    out_dir, settings: LoopSettings | None = None, *, s0=10.0, v1_0=0.0, v2_0=0.0
) -> dict:
    """One closed-loop run from spacing ``s0`` (m) and speeds ``v1_0``, ``v2_0`` (m/s):
    ``trajectory.csv``, ``trajectory.png`` and ``summary.json``."""
    st = settings or LoopSettings()
    out = Path(out_dir)
    scene, dyn, ctrl, config = st.build()
    init = jp.InitialState(s0, v1_0, v2_0).check(config.s_min)
    ref = st.make_reference()
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    traj = jp.simulate(scene, dyn, ctrl, init, reference=ref, config=config)
    traj.x.block_until_ready()
    wall = time.perf_counter() - start
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["t_s", "spacing_m", "v1_mps", "v2_mps", "u_N", "x1", "x2", "x3", "position_m"])
    for row in zip(
        *(np.asarray(a) for a in (traj.t, traj.spacing, traj.v1, traj.v2, traj.u)),
        *np.asarray(traj.x).T,
        strict=True,
    ):
        w.writerow([f"{v:.6g}" for v in row])
    write_text(out / "trajectory.csv", buf.getvalue())
    title = (
        f"{st.controller} controller, s̄ = {st.sbar:g} m, {st.street} / {st.leader}, "
        f"{st.width}x{st.height}"
    )
    save_figure(out / "trajectory.png", plot_trajectory(traj, st.sbar, title), dpi=110)
    summary = summary_dict(jp.summarize(traj, dyn.sbar))
    summary |= {
        "wall_time_s": wall,
        "frames": config.n_frames,
        "final_spacing_m": float(traj.spacing[-1]),
        "settings": {**st.to_dict(), "s0_m": s0, "v1_0_mps": v1_0, "v2_0_mps": v2_0},
    }
    write_json(out / "summary.json", summary, indent=2)
    return summary


def sweep_run(
    out_dir,
    settings: LoopSettings | None = None,
    *,
    grid=(21, 21),
    x2_range=(-8.0, 8.0),
    x3_range=(-4.0, 4.0),
    x1=0.0,
    chunk=64,
) -> dict:
    """A grid of initial conditions: ``sweep.json`` (per run and aggregate) and
    ``sweep.png`` (heatmap of the ultimate bound, collisions marked)."""
    st = settings or LoopSettings(duration=20.0, fps=20.0, controller="generalized")
    out = Path(out_dir)
    scene, dyn, ctrl, config = st.build()
    inits = jp.initial_grid(dyn, x2_range, x3_range, grid, x1=x1)
    ref = st.make_reference()
    start = time.perf_counter()
    summ = jp.sweep(scene, dyn, ctrl, inits, reference=ref, config=config, chunk=chunk)
    wall = time.perf_counter() - start
    per = summary_dict(summ)
    bound = np.asarray(summ.ultimate_bound_m).reshape(grid)
    collided = np.asarray(summ.collided).reshape(grid)
    finite = np.asarray(summ.finite).reshape(grid)
    ok = ~collided & finite
    aggregate = {
        "runs": len(inits),
        "collisions": int(collided.sum()),
        "non_finite_runs": int((~finite).sum()),
        "min_spacing_m": float(np.min(np.asarray(summ.min_spacing_m)[finite.ravel()]))
        if finite.any()
        else None,
        "ultimate_bound_m_max": float(bound[ok].max()) if ok.any() else None,
        "ultimate_bound_m_median": float(np.median(bound[ok])) if ok.any() else None,
        "wall_time_s": wall,
        "runs_per_s": len(inits) / wall,
        "devices": len(jax.devices()),
        "processes": jax.process_count(),
    }
    if jax.process_index() != 0:  # a distributed sweep: process 0 writes the whole result
        return aggregate
    out.mkdir(parents=True, exist_ok=True)
    result = {
        "aggregate": aggregate,
        "grid": {
            "x2": list(map(float, np.linspace(*x2_range, grid[0]))),
            "x3": list(map(float, np.linspace(*x3_range, grid[1]))),
        },
        "initial_states": {  # physical: spacing m, speeds m/s, position m
            k: np.asarray(v).tolist() for k, v in dataclasses.asdict(inits).items()
        },
        "runs": per,
        "settings": {**st.to_dict(), "x1": x1},
    }
    write_json(out / "sweep.json", result, indent=None)
    fig, ax = figure(figsize=(6, 5))
    shown = np.where(ok, bound, np.nan)
    im = ax.imshow(
        shown.T,
        origin="lower",
        aspect="auto",
        cmap="viridis",
        extent=cell_extent(x2_range, grid[0], x3_range, grid[1]),
    )
    if collided.any():
        g2, g3 = np.meshgrid(
            np.linspace(*x2_range, grid[0]), np.linspace(*x3_range, grid[1]), indexing="ij"
        )
        ax.scatter(g2[collided], g3[collided], marker="x", color="r", label="collision")
        ax.legend(loc="upper right")
    fig.colorbar(im, ax=ax, label="ultimate bound sup|x2| over the last quarter (m)")
    ax.set_xlabel("x2(0) = s̄ − s(0) (m)")
    ax.set_ylabel("x3(0) = v̄ − v2(0) (m/s)")
    ax.set_title(f"{st.controller}, s̄ = {st.sbar:g} m, {st.duration:g} s, {st.street}/{st.leader}")
    fig.tight_layout()
    save_figure(out / "sweep.png", fig, dpi=110)
    return aggregate
