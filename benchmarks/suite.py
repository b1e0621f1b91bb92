"""``jaxpix bench``: every performance comparison of jaxpix against its peer, in one process.

Each comparison times jaxpix and its peer alternately in this run (median of ``repeats``
after a warm-up that compiles), and reports the ratio jaxpix time / peer time:

* the synthesizer's forward pass and train step against the same network in PyTorch
  (``bench_torch``; needs the ``[bench]`` extra), default and ``paper`` configs, batch 1, 64;
* the renderer: frames per second, and its share of a closed-loop frame;
* the vmapped, jitted closed loop against a per-trajectory Python loop doing the same work
  one frame at a time (jitted renderer, synthesizer and ODE step, a host round trip per
  frame: how the original implementation ran its controller);
* a closed-loop gradient against the forward simulation, time and peak memory;
* a step of ``jaxpix tune`` (loss and gradient) against its forward simulation;
* sweep scaling: wall time for growing numbers of initial conditions;
* a profile of one closed-loop frame: renderer, synthesizer, control, ODE step;
* the synthesizer layer by layer against PyTorch's modules (default config, batch 64): where
  XLA's CPU convolutions lose to oneDNN's, with each layer's achieved GFLOP/s.

The loop is the learned one (Problem 2): camera render, two synthesizer passes (ŷ̄ at s̄ and the
background at s0), the generalized error, the paper's gain, Tsit5 over each frame interval.
Writes ``BENCHMARKS.md`` and ``bench.json`` into the output directory.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import resource
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

import jaxpix as jp
from benchmarks.bench_torch import alternating as _alternate
from benchmarks.bench_torch import median_seconds
from jaxpix.files import atomic_write

_PAPER_K = np.float32(jp.PAPER_GAIN)


@dataclasses.dataclass(frozen=True)
class BenchSettings:
    """Sizes of every comparison (static). ``quick`` is a smoke run: tiny images, a random
    tiny synthesizer, short horizons, one repeat (its numbers mean nothing)."""

    quick: bool = False
    repeats: int = 5
    batch: int = 64  # closed-loop trajectories per vmapped call
    duration: float = 5.0  # seconds per trajectory
    fps: float = 10.0
    python_trajectories: int = 2  # the Python loop's sample (its per-frame time is flat)
    python_frames: int = 20
    sweep_sizes: tuple = (64, 256, 1024)
    torch_configs: tuple = ("default", "paper")
    torch_batches: tuple = (1, 64)
    layers_config: str = "default"  # the per-layer profile against PyTorch
    layers_batch: int = 64

    @classmethod
    def smoke(cls) -> BenchSettings:
        return cls(quick=True, repeats=1, batch=4, duration=1.0, fps=5.0, python_trajectories=1,
                   python_frames=3, sweep_sizes=(4, 8), torch_configs=("tiny",),
                   torch_batches=(1, 2), layers_config="tiny", layers_batch=2)  # fmt: skip


def _peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def _xla_gb(compiled) -> float:
    m = compiled.memory_analysis()
    if m is None:
        return float("nan")
    return (m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes) / 1024**3


def _row(name, jaxpix_s, peer, peer_s, target=None, unit="s", **extra) -> dict:
    """One comparison: ``ratio`` = jaxpix / peer; ``target`` the largest ratio that passes."""
    ratio = jaxpix_s / peer_s
    met = None if target is None else bool(ratio <= target)
    return {"comparison": name, "jaxpix": jaxpix_s, "peer": peer, "peer_value": peer_s,
            "unit": unit, "ratio": ratio, "target_ratio": target, "met": met, **extra}  # fmt: skip


@dataclasses.dataclass
class Problem:
    """The learned closed loop every comparison runs."""

    camera: object
    scene: object
    dyn: object
    ctrl: object
    ref: object
    sim: object
    synth: object
    loop: object = None

    def inits(self, n: int):
        # spacings 6..16 m around s̄ = 10 m, relative speeds -2..2 m/s, positions 0..200 m
        v = float(self.dyn.vbar)
        return jp.InitialState(np.linspace(6.0, 16.0, n), v, v + np.linspace(-2.0, 2.0, n)[::-1],
                               np.linspace(0, 200, n)).broadcast()  # fmt: skip

    def x0s(self, n: int):
        """The same starts in this plant's error coordinates (x1, x2, x3, p), (n, 4)."""
        return self.dyn.error_state(self.inits(n))


def make_problem(cfg: BenchSettings) -> Problem:
    if cfg.quick:
        from jaxpix.train.loop import CONFIGS

        sc = CONFIGS["tiny"]
        from jaxpix.synthesizer import FlowNet

        net = FlowNet(sc)
        params = net.init(jax.random.key(0), jnp.zeros((1, sc.size, sc.size, 3)), jnp.zeros(1))
        synth = jp.Synthesizer(sc, params)
    else:
        synth = jp.load_synthesizer()
    size = synth.config.size
    camera = jp.Camera(width=size, height=size)
    scene = jp.Scene(camera, jp.get_street("downtown"), jp.get_leader("red"))
    dyn = jp.CarFollowing(sbar=10.0, feedforward=True)
    ctrl = jp.PixelController(jp.PAPER_GAIN, "generalized")
    ref = jp.LearnedReference(synth, background="synth")
    sim = jp.SimConfig(duration=cfg.duration, fps=cfg.fps)
    return Problem(camera, scene, dyn, ctrl, ref, sim, synth)


# ---------------------------------------------------------------------------------------------
# The comparisons


def bench_torch_rows(cfg: BenchSettings) -> list[dict]:
    try:
        import torch  # noqa: F401
    except ImportError:
        return [{"comparison": "synthesizer vs PyTorch", "skipped":
                 "PyTorch is not installed: pip install '.[bench]'"}]  # fmt: skip
    from benchmarks.bench_torch import compare, matmul_peak_gflops

    rows = []
    peak = matmul_peak_gflops()  # the roofline: this machine's matmul rate, in this run
    for name in cfg.torch_configs:
        for b in cfg.torch_batches:
            for r in compare(name, b, cfg.repeats):
                target = 1.0 if name in ("default", "tiny") else None
                rows.append(_row(f"{r['comparison']}, {name}, batch {b}", r["jaxpix_s"],
                                 r["peer"], r["peer_s"], target, gflop=r["flops"] / 1e9,
                                 gflops_per_s=r["gflops_per_s"], matmul_peak_gflops=peak,
                                 share_of_peak=r["gflops_per_s"] / peak))  # fmt: skip
    return rows


def bench_torch_layers(cfg: BenchSettings) -> dict | None:
    """The synthesizer layer by layer against PyTorch (``bench_torch.layer_profile``)."""
    try:
        import torch  # noqa: F401
    except ImportError:
        return None
    from benchmarks.bench_torch import layer_profile

    rows = layer_profile(cfg.layers_config, cfg.layers_batch, cfg.repeats)
    return {"config": cfg.layers_config, "batch": cfg.layers_batch, "layers": rows}


def _loop_fn(p: Problem):
    """The vmapped, jitted learned loop over a batch of initial states (compiled once)."""
    if p.loop is None:

        def run(gain, x0s):
            ctrl = p.ctrl.replace(gain=gain)
            one = lambda x: jp.simulate(p.scene, p.dyn, ctrl, x, reference=p.ref, config=p.sim)  # noqa: E731
            return jax.vmap(one)(x0s)

        loop = jax.jit(run)
        p.loop = lambda x0s, gain=_PAPER_K: loop(gain, x0s)
    return p.loop


def bench_frame(p: Problem, cfg: BenchSettings) -> tuple[list[dict], dict]:
    """The renderer's throughput and share of a frame, and the frame's profile."""
    cam, scene, dyn = p.camera, p.scene, p.dyn
    b = cfg.batch
    x0s = p.x0s(b)
    n = p.sim.n_frames
    loop = _loop_fn(p)
    spacing = dyn.spacing(x0s)
    pos = x0s[:, 3]

    render1 = jax.jit(jp.render)
    render_b = jax.jit(jax.vmap(lambda s, q: jp.render(cam, scene.street, scene.leader, s, q)))
    ys = render_b(spacing, pos)
    synth = jax.jit(lambda y, s: p.synth.batch(y, s))
    sbar = jnp.full((b,), dyn.sbar)
    s0 = jnp.full((b,), p.ref.s0)
    ybar, y0 = synth(ys, sbar), synth(ys, s0)

    def control(ybar, y, y0):
        return jax.vmap(lambda a, c, d: p.ctrl.force(dyn.force_max, a, c, d))(ybar, y, y0)

    control = jax.jit(control)
    us = control(ybar, ys, y0)
    step = _ode_step(p)
    ode = jax.jit(jax.vmap(lambda x, u: step(x, u, 0.0)))

    parts = {
        "render (camera image)": lambda: jax.block_until_ready(render_b(spacing, pos)),
        "synthesizer, ŷ̄ at s̄": lambda: jax.block_until_ready(synth(ys, sbar)),
        "synthesizer, background at s0": lambda: jax.block_until_ready(synth(ys, s0)),
        "control (error image, gain)": lambda: jax.block_until_ready(control(ybar, ys, y0)),
        "ODE step (Tsit5, one frame interval)": lambda: jax.block_until_ready(ode(x0s, us)),
    }
    inits = p.inits(b)
    whole = lambda: jax.block_until_ready(loop(inits))  # noqa: E731
    whole()
    # The oracle loop renders the frame and draws the car twice more, with no network: its
    # whole frame bounds what the render costs inside the learned loop, where XLA fuses it
    # into its consumers (timed alone, a render also writes its images out).
    oracle = jax.jit(jax.vmap(lambda x: jp.simulate(scene, dyn, p.ctrl, x,
                                                    reference=jp.OracleReference(),
                                                    config=p.sim)))  # fmt: skip
    oracle_whole = lambda: jax.block_until_ready(oracle(inits))  # noqa: E731
    oracle_whole()
    t_oracle, t_learned = _alternate(oracle_whole, whole, cfg.repeats)
    times = {k: 0.0 for k in parts}
    t_whole = []
    for f in parts.values():
        f()
    for _ in range(cfg.repeats):  # interleaved with the whole loop
        t_whole.append(median_seconds(whole, 1) / (b * n))
        for k, f in parts.items():
            times[k] += median_seconds(f, 1) / b / cfg.repeats
    frame = float(np.median(t_whole))
    profile = {
        "frame_s": frame,
        "batch": b,
        "parts": [{"part": k, "s": v, "share": v / frame} for k, v in times.items()],
    }
    # Timed alone, each part pays its own pass over memory; inside the loop XLA fuses across
    # them, so the parts can add up to more than the frame (a negative remainder).
    profile["parts"].append({"part": "remainder: the frame minus the parts (scan, event; "
                             "negative where the loop fuses parts)",
                             "s": frame - sum(times.values()),
                             "share": 1 - sum(times.values()) / frame})  # fmt: skip

    def render_calls(k=20):  # a block of calls: one call right after the loop runs cold
        for _ in range(k):
            jax.block_until_ready(render1(cam, scene.street, scene.leader, 10.0, 3.0))

    t1, _ = _alternate(render_calls, whole, max(1, cfg.repeats // 2))
    t1 /= 20
    t_render = times["render (camera image)"]
    rows = [
        _row(
            "renderer, 1 frame per call",
            t1,
            "a closed-loop frame (vmapped)",
            frame,
            None,
            fps=1.0 / t1,
        ),  # fmt: skip
        _row(
            f"renderer share of a closed-loop frame, vmapped batch {b}",
            t_render,
            "a closed-loop frame (vmapped)",
            frame,
            None,  # an upper bound at best: alone, the render is not fused into the loop
            fps=1.0 / t_render,
        ),  # fmt: skip
        _row(
            f"render inside the loop, at most: the oracle loop's frame, vmapped batch {b}",
            t_oracle / (b * n),
            "a closed-loop frame (vmapped)",
            t_learned / (b * n),
            0.25,  # issue 15's target (an earlier issue's 10 % is out of reach on 2 cores)
            oracle_fps=b * n / t_oracle,
        ),  # fmt: skip
    ]
    return rows, profile


def _ode_step(p: Problem):
    """The state one frame interval on, force ``u`` held (Tsit5, one step, as the loop)."""
    import diffrax

    term = diffrax.ODETerm(lambda t, x, u: p.dyn.vector_field(t, x, u))

    def step(x, u, t0):
        sol = diffrax.diffeqsolve(term, diffrax.Tsit5(), t0, t0 + p.sim.dt, p.sim.dt, x, args=u,
                                  saveat=diffrax.SaveAt(t1=True))  # fmt: skip
        return sol.ys[-1]

    return step


def python_stages(p: Problem):
    """The per-trajectory peer's stages, each its own jitted call: camera, synthesizer (one
    image), control, ODE step over one frame interval."""
    cam, scene, dyn = p.camera, p.scene, p.dyn
    step = _ode_step(p)
    return {
        "render": jax.jit(lambda s, q: jp.render(cam, scene.street, scene.leader, s, q)),
        "synth": jax.jit(lambda y, s: p.synth(y, s)),
        "control": jax.jit(lambda a, y, b: p.ctrl.force(dyn.force_max, a, y, b)),
        "step": jax.jit(step),
    }


def python_loop(p: Problem, stages: dict, x0, n_frames: int):
    """The per-trajectory peer: one frame at a time, the force read back to the host every
    frame (how a controller runs against a simulator). Returns the states (n_frames + 1, 4)."""
    dyn = p.dyn
    x = np.asarray(x0, np.float32)
    xs = [x]
    for k in range(n_frames):
        y = stages["render"](np.float32(dyn.spacing(x)), np.float32(x[3]))
        ybar = stages["synth"](y, np.float32(dyn.sbar))
        y0 = stages["synth"](y, np.float32(p.ref.s0))
        u = float(stages["control"](ybar, y, y0))
        x = np.asarray(stages["step"](x, np.float32(u), np.float32(k * p.sim.dt)))
        xs.append(x)
    return np.stack(xs)


def bench_python_loop(p: Problem, cfg: BenchSettings) -> list[dict]:
    b, n = cfg.batch, p.sim.n_frames
    x0s, inits = p.x0s(b), p.inits(b)
    loop = _loop_fn(p)
    traj = loop(inits)
    m = min(cfg.python_frames, n)
    # the same work: the Python loop's states match the vmapped loop's
    stages = python_stages(p)
    ref = python_loop(p, stages, np.asarray(x0s[0]), m)
    agree = float(np.max(np.abs(ref[:, :3] - np.asarray(traj.x[0, : m + 1, :3]))))
    k = cfg.python_trajectories

    def py():
        for i in range(k):
            python_loop(p, stages, np.asarray(x0s[i]), m)

    def vm():
        jax.block_until_ready(loop(inits))

    t_py, t_vm = _alternate(py, vm, max(1, cfg.repeats // 2))
    per_py, per_vm = t_py / (k * m), t_vm / (b * n)
    return [_row(f"closed loop, vmapped batch {b} vs per-trajectory Python loop", per_vm,
                 "per-trajectory Python loop (jitted stages)", per_py, 0.10,
                 unit="s per frame", vmapped_fps=1 / per_vm, python_fps=1 / per_py,
                 vmapped_trajectories_per_s=b / t_vm,
                 python_trajectories_per_s=1 / (per_py * n),
                 max_state_difference=agree)]  # fmt: skip


def bench_gradient(p: Problem, cfg: BenchSettings) -> list[dict]:
    """d cost / d K for a scalar gain, in reverse mode (``jax.grad``: a backward sweep that
    recomputes every frame) and in forward mode (``jax.jvp`` with the reference built for it),
    each against the forward simulation."""
    x0s = p.inits(cfg.batch)

    def cost(gain, ref=p.ref):
        ctrl = p.ctrl.replace(gain=gain)
        traj = jax.vmap(lambda x: jp.simulate(p.scene, p.dyn, ctrl, x, reference=ref,
                                              config=p.sim))(x0s)  # fmt: skip
        return jnp.mean(traj.x[..., 1] ** 2)

    k = jnp.float32(jp.PAPER_GAIN)
    fref = p.ref.with_autodiff(jp.Autodiff.FORWARD)
    tangent = lambda k: jax.jvp(lambda kk: cost(kk, fref), (k,), (jnp.ones_like(k),))[1]  # noqa: E731
    # the forward pass compiled on its own, for XLA's memory figure; the smoke run skips that
    # compilation and times the loop the other comparisons already compiled
    fwd = jax.jit(cost).lower(k).compile() if not cfg.quick else None
    loop = _loop_fn(p)
    forward = (lambda: jax.block_until_ready(fwd(k))) if fwd is not None else (
        lambda: float(jnp.mean(loop(x0s, k).x[..., 1] ** 2)))  # fmt: skip
    forward()
    rss_fwd = _peak_rss_gb()  # each process peak read after its own runs, forward mode last
    grad = jax.jit(jax.grad(cost)).lower(k).compile()
    t_f, t_g = _alternate(forward, lambda: jax.block_until_ready(grad(k)), cfg.repeats)
    rss_rev = _peak_rss_gb()
    jvp = jax.jit(tangent).lower(k).compile()
    t_f2, t_j = _alternate(forward, lambda: jax.block_until_ready(jvp(k)), cfg.repeats)
    g_rev, g_fwd = float(grad(k)), float(jvp(k))
    what = f"batch {cfg.batch}, {p.sim.n_frames} frames"
    return [
        _row(
            f"closed-loop gradient vs forward, reverse mode, {what}",
            t_g,
            "forward simulation",
            t_f,
            4.0,
            xla_peak_gb_forward=_xla_gb(fwd) if fwd is not None else float("nan"),
            xla_peak_gb_gradient=_xla_gb(grad),
            process_peak_rss_gb_after_forward=rss_fwd,
            process_peak_rss_gb_after_gradient=rss_rev,
            value=g_rev,
        ),
        _row(
            f"closed-loop gradient vs forward, forward mode (scalar K), {what}",
            t_j,
            "forward simulation",
            t_f2,
            4.0,
            xla_peak_gb_gradient=_xla_gb(jvp),
            process_peak_rss_gb_after_gradient=_peak_rss_gb(),
            value=g_fwd,
            # the smoke run's identity network has a zero gradient
            relative_difference_to_reverse=abs(g_fwd - g_rev) / abs(g_rev) if g_rev else math.nan,
        ),
    ]


def bench_tuning_step(p: Problem, cfg: BenchSettings) -> list[dict]:
    """One step of ``jaxpix tune`` (its defaults: a scalar gain, 8 episodes of 15 s at 10 fps,
    the learned reference) against the forward simulation of the same episodes: the two
    compiled functions ``tune`` itself calls, the step in forward mode (``tune``'s default for
    a scalar or PD gain) and in reverse mode."""
    from jaxpix import tuning

    n, sim = (2, p.sim) if cfg.quick else (8, jp.SimConfig(duration=15.0, fps=10.0))
    eps = tuning.make_episodes(jp.TRAIN_STREETS, ("red", "blue"), (10.0, 20.0), n,
                               jax.random.key(0), dyn=p.dyn)  # fmt: skip
    cost, w = tuning.CostConfig(), jnp.ones(len(tuning.TERMS))
    rows = []
    cases = [("scalar", jp.Autodiff.FORWARD), ("scalar", jp.Autodiff.REVERSE),
             ("pd", jp.Autodiff.FORWARD)]  # fmt: skip
    for name, mode in cases:
        gain = jp.initial_gain(name, p.camera)
        scale = tuning.scales(gain)
        theta = jax.tree_util.tree_map(lambda g, s: g / s, gain, scale)
        args = (theta, scale, p.camera, eps, p.ref, p.dyn)

        def forward(args=args):
            jax.block_until_ready(tuning._loss(*args, sim=sim, cost=cost))

        def step(args=args, mode=mode):
            jax.block_until_ready(tuning._loss_and_grad(*args, w, sim=sim, cost=cost,
                                                        autodiff=mode))  # fmt: skip

        t_f, t_g = _alternate(forward, step, cfg.repeats)
        rows.append(_row(f"tuning step vs its forward simulation, {name} gain, {mode} mode, "
                         f"{n} episodes, {sim.n_frames} frames", t_g, "forward simulation", t_f,
                         5.0))  # fmt: skip
    return rows


def bench_sweep(p: Problem, cfg: BenchSettings) -> tuple[list[dict], list[dict]]:
    rows = []
    chunk = min(64, min(cfg.sweep_sizes))  # every size runs the same calls: one compilation
    for n in cfg.sweep_sizes:
        x0s = p.inits(n)
        run = lambda x=x0s: jp.sweep(p.scene, p.dyn, p.ctrl, x, reference=p.ref,  # noqa: E731
                                     config=p.sim, chunk=chunk, progress=False)  # fmt: skip
        if not rows:
            run(jax.tree_util.tree_map(lambda a: a[:chunk], x0s))  # compile
        t = median_seconds(run, 1 if n > 256 else max(1, cfg.repeats // 2))
        rows.append({"initial_conditions": n, "s": t, "s_per_run": t / n})
    base = rows[0]
    big = rows[-1]
    n0, n1 = base["initial_conditions"], big["initial_conditions"]
    exponent = float(np.log(big["s"] / base["s"]) / np.log(n1 / n0))
    comp = [_row(f"sweep, {big['initial_conditions']} vs {base['initial_conditions']} initial "
                 "conditions, time per run", big["s_per_run"],
                 f"{base['initial_conditions']} initial conditions", base["s_per_run"], 1.05,
                 unit="s per run", growth_exponent=exponent)]  # fmt: skip
    # 10,000 runs of 100 frames, from the largest sweep's time per run and frame (it scales
    # linearly: the row above), against issue 15's budget of 10 minutes
    per_frame = big["s_per_run"] / p.sim.n_frames
    comp.append(_row("learned sweep of 10,000 runs x 100 frames, projected", 1e4 * 100 * per_frame,
                     "10 minutes", 600.0, 1.0, unit="s",
                     frames_per_s=1 / per_frame))  # fmt: skip
    return comp, rows


# ---------------------------------------------------------------------------------------------
# Running and reporting


def _versions() -> dict:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for name in ("jax", "jaxlib", "flax", "optax", "diffrax", "torch"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, {jax.devices()[0].platform}"


def run_bench(out_dir=".", settings: BenchSettings | None = None, progress: bool = True) -> dict:
    """Run every comparison; write ``BENCHMARKS.md`` and ``bench.json`` into ``out_dir``."""
    cfg = settings or BenchSettings()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    p = make_problem(cfg)
    stages = [
        ("synthesizer vs PyTorch", lambda: (bench_torch_rows(cfg), None)),
        ("synthesizer layers vs PyTorch", lambda: ([], bench_torch_layers(cfg))),
        ("renderer and frame profile", lambda: bench_frame(p, cfg)),
        ("vmapped vs Python loop", lambda: (bench_python_loop(p, cfg), None)),
        ("gradient vs forward", lambda: (bench_gradient(p, cfg), None)),
        ("tuning step vs forward", lambda: (bench_tuning_step(p, cfg), None)),
        ("sweep scaling", lambda: bench_sweep(p, cfg)),
    ]
    comparisons, extras, stage_s = [], {}, {}
    bar = tqdm(stages, desc="bench", unit="stage", disable=not progress)
    for name, fn in bar:
        bar.set_postfix_str(name)
        t = time.perf_counter()
        rows, extra = fn()
        stage_s[name] = time.perf_counter() - t  # compilation included
        comparisons += rows
        if extra is not None:
            extras[name] = extra
    report = {
        "machine": _machine(),
        "versions": _versions(),
        "settings": dataclasses.asdict(cfg),
        "problem": {"image": f"{p.camera.width}x{p.camera.height}",
                    "synthesizer": p.synth.config.name, "frames": p.sim.n_frames,
                    "fps": p.sim.fps, "reference": "learned (two synthesizer passes a frame)"},
        "comparisons": comparisons,
        "profile": extras.get("renderer and frame profile"),
        "layers": extras.get("synthesizer layers vs PyTorch"),
        "sweep": extras.get("sweep scaling"),
        "stage_seconds": stage_s,
        "seconds": time.perf_counter() - t0,
    }  # fmt: skip
    text = json.dumps(report, indent=1, default=float)
    atomic_write(out / "bench.json", lambda t: Path(t).write_text(text))
    atomic_write(out / "BENCHMARKS.md", lambda t: Path(t).write_text(markdown(report)))
    return report


def _fmt(v, unit="s") -> str:
    if v is None:
        return "–"
    if unit.startswith("s"):
        return f"{1e3 * v:.3g} ms" if v < 1 else f"{v:.3g} s"
    return f"{v:.3g}"


def markdown(r: dict) -> str:
    s = r["settings"]
    lines = [
        "# jaxpix benchmarks",
        "",
        f"Written by `jaxpix bench{' --quick' if s['quick'] else ''}` in {r['seconds']:.0f} s. "
        "Each ratio is jaxpix time / peer time, both measured alternately in the same process "
        f"(median of {s['repeats']} after a warm-up that compiles); below 1, jaxpix is faster.",
        "",
        f"- machine: {r['machine']}",
        "- versions: " + ", ".join(f"{k} {v}" for k, v in r["versions"].items() if v),
        f"- closed loop: the learned loop, {r['problem']['image']} images, synthesizer "
        f"`{r['problem']['synthesizer']}`, {r['problem']['frames']} frames at "
        f"{r['problem']['fps']:g} fps, batch {s['batch']}",
        "",
        "| comparison | jaxpix | peer | peer's | ratio | target | met |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in r["comparisons"]:
        if "skipped" in c:
            lines.append(f"| {c['comparison']} | skipped: {c['skipped']} | | | | | |")
            continue
        target = "–" if c["target_ratio"] is None else f"≤ {c['target_ratio']:g}"
        met = {True: "yes", False: "**no**", None: "–"}[c["met"]]
        lines.append(
            f"| {c['comparison']} | {_fmt(c['jaxpix'], c['unit'])} | {c['peer']} "
            f"| {_fmt(c['peer_value'], c['unit'])} | {c['ratio']:.3g} | {target} | {met} |"
        )
    extra_keys = ("gflop", "gflops_per_s", "matmul_peak_gflops", "share_of_peak",
                  "frames_per_s", "fps", "vmapped_fps", "python_fps", "vmapped_trajectories_per_s",
                  "python_trajectories_per_s", "max_state_difference", "xla_peak_gb_forward",
                  "xla_peak_gb_gradient", "process_peak_rss_gb_after_forward",
                  "process_peak_rss_gb_after_gradient", "growth_exponent", "value",
                  "relative_difference_to_reverse")  # fmt: skip
    notes = []
    for c in r["comparisons"]:
        kv = [f"{k.replace('_', ' ')} {c[k]:.4g}" for k in extra_keys if k in c]
        if kv:
            notes.append(f"- {c['comparison']}: " + "; ".join(kv))
    if notes:
        lines += ["", "Details:", "", *notes]
    if r.get("profile"):
        pr = r["profile"]
        lines += ["", f"## Where a closed-loop frame goes (vmapped batch {pr['batch']})", "",
                  f"One frame of the whole loop: {_fmt(pr['frame_s'])} per trajectory. Each "
                  "part timed on its own, jitted and vmapped over the same batch:", "",
                  "| part | per frame | share |", "|---|---|---|"]  # fmt: skip
        for part in pr["parts"]:
            lines.append(f"| {part['part']} | {_fmt(part['s'])} | {100 * part['share']:.1f} % |")
    if r.get("layers"):
        lines += _layers_markdown(r["layers"])
    if r.get("sweep"):
        lines += ["", f"## Sweep scaling (`jaxpix.sweep`, {min(64, *s['sweep_sizes'])} runs"
                  " per call)", "",
                  "| initial conditions | wall time | per run |", "|---|---|---|"]  # fmt: skip
        for row in r["sweep"]:
            lines.append(f"| {row['initial_conditions']} | {_fmt(row['s'])} "
                         f"| {_fmt(row['s_per_run'])} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def _layers_markdown(lp: dict) -> list[str]:
    rows = lp["layers"]
    lines = ["", f"## The synthesizer layer by layer against PyTorch (`{lp['config']}`, batch "
             f"{lp['batch']})", "",
             "Each layer alone (its activation included), jaxpix's form as the network runs "
             "it against the PyTorch module, timed alternately; forward + backward computes "
             "the train step's cotangents (the weights', and the input's after the first "
             "layer; the sampler's for the flow). GFLOP/s from the layer's nominal "
             "multiply-adds.", "",
             "| layer | shape | GFLOP | jaxpix fwd | PyTorch fwd | ratio | jaxpix GFLOP/s "
             "| PyTorch GFLOP/s | jaxpix fwd + bwd | PyTorch fwd + bwd | ratio |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip

    def rate(gflop, t):
        return "–" if gflop is None else f"{gflop / t:.3g}"

    for x in rows:
        gf = "–" if x["gflop"] is None else f"{x['gflop']:.3g}"
        lines.append(
            f"| {x['layer']} | {x['shape']} | {gf} | {_fmt(x['jaxpix_fwd_s'])} "
            f"| {_fmt(x['torch_fwd_s'])} | {x['jaxpix_fwd_s'] / x['torch_fwd_s']:.2f} "
            f"| {rate(x['gflop'], x['jaxpix_fwd_s'])} | {rate(x['gflop'], x['torch_fwd_s'])} "
            f"| {_fmt(x['jaxpix_fwd_bwd_s'])} | {_fmt(x['torch_fwd_bwd_s'])} "
            f"| {x['jaxpix_fwd_bwd_s'] / x['torch_fwd_bwd_s']:.2f} |"
        )
    tot = {k: sum(x[k] for x in rows) for k in ("jaxpix_fwd_s", "torch_fwd_s",
                                                "jaxpix_fwd_bwd_s", "torch_fwd_bwd_s")}  # fmt: skip
    fwd = tot["jaxpix_fwd_s"] / tot["torch_fwd_s"]
    both = tot["jaxpix_fwd_bwd_s"] / tot["torch_fwd_bwd_s"]
    lines.append(
        f"| all, summed | | | {_fmt(tot['jaxpix_fwd_s'])} | {_fmt(tot['torch_fwd_s'])} "
        f"| {fwd:.2f} | | | {_fmt(tot['jaxpix_fwd_bwd_s'])} | {_fmt(tot['torch_fwd_bwd_s'])} "
        f"| {both:.2f} |"
    )
    return lines
