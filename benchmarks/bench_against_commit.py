"""The closed loop against an earlier commit's renderer and synthesizer, in one process.

Reads ``jaxpix/renderer.py``, ``jaxpix/layers.py`` and ``jaxpix/synthesizer.py`` at ``REV``
(``git show``), imports them beside the working tree's, and times the vmapped learned loop
(render, two synthesizer passes, generalized error, ODE) and the oracle loop (render and two
car draws) with each, alternately. Prints ms per trajectory frame, the ratio REV / now and
the largest spacing difference between the two (the same loop to float32 rounding). With
``--gradient``, also the reverse-mode gradient of a closed-loop cost (mean squared x1) with
respect to the gain, and the two gradients' relative difference.

    python benchmarks/bench_against_commit.py REV [--batch 64] [--frames 50] [--repeats 7]
        [--gradient]

Needs a git checkout; the rest of the package (dynamics, control, loop) is the working tree's.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

import jaxpix as jp
from jaxpix.layers import materialize

ROOT = Path(__file__).resolve().parents[1]


def _module(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def load_commit(rev: str, into: Path):
    """The renderer and synthesizer modules as they were at ``rev``."""

    def show(path: str) -> str:
        done = subprocess.run(["git", "show", f"{rev}:{path}"], cwd=ROOT, capture_output=True,
                              text=True)  # fmt: skip
        if done.returncode:
            print(f"error: no {path} at revision {rev!r} in {ROOT}: give a commit of this "
                  "repository, e.g. HEAD~3", file=sys.stderr)  # fmt: skip
            raise SystemExit(2)
        return done.stdout

    (into / "rev_layers.py").write_text(show("jaxpix/layers.py"))
    synth = show("jaxpix/synthesizer.py")
    (into / "rev_synthesizer.py").write_text(synth.replace("from jaxpix.layers", "from rev_layers"))
    (into / "rev_renderer.py").write_text(show("jaxpix/renderer.py"))
    sys.path.insert(0, str(into))
    _module("rev_layers", into / "rev_layers.py")
    return _module("rev_renderer", into / "rev_renderer.py"), _module(
        "rev_synthesizer", into / "rev_synthesizer.py"
    )


def references(renderer):
    """A learned and an oracle reference that render with ``renderer``."""

    @struct.dataclass
    class Learned(jp.LearnedReference):
        def check(self, camera):  # its synth is the revision's class, not jaxpix's own
            self.synth.check(camera)
            return self

        def observe(self, scene, spacing, sbar, position):
            bg = renderer.render_background(scene.camera, scene.street, position)
            y, _ = renderer.draw_leader(scene.camera, scene.leader, spacing, bg)
            y = materialize(y)  # as LearnedReference.observe does
            return y, self.synth(y, sbar), self._y0(y, lambda: bg)

    @struct.dataclass
    class Oracle(jp.OracleReference):
        def observe(self, scene, spacing, sbar, position):
            y0 = renderer.render_background(scene.camera, scene.street, position)
            y, _ = renderer.draw_leader(scene.camera, scene.leader, spacing, y0)
            ybar, _ = renderer.draw_leader(scene.camera, scene.leader, sbar, y0)
            return y, ybar, y0

    return Learned, Oracle


def loop_problem(size: int, batch: int, frames: int):
    """``(scene, dyn, ctrl, sim, x0s)``: the learned loop both benchmarks time, downtown/red,
    s̄ = 10 m with feedforward, the generalized error at the paper's gain, ``batch`` initial
    states from 6 to 16 m, ``frames`` frames at 10 fps."""
    cam = jp.Camera(width=size, height=size)
    scene = jp.Scene(cam, jp.get_street("downtown"), jp.get_leader("red"))
    dyn = jp.CarFollowing(sbar=10.0, feedforward=True)
    ctrl = jp.PixelController(jp.PAPER_GAIN, "generalized")
    sim = jp.SimConfig(duration=frames / 10.0, fps=10.0)
    v = float(dyn.vbar)
    x0s = jp.InitialState(np.linspace(6.0, 16.0, batch), v, v + np.linspace(-2.0, 2.0, batch)[::-1],
                          np.linspace(0, 200, batch)).broadcast()  # fmt: skip
    return scene, dyn, ctrl, sim, x0s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rev", help="the git revision to compare against, e.g. HEAD~3")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--gradient", action="store_true", help="also time the reverse-mode gradient")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rev_renderer, rev_synth = load_commit(args.rev, Path(tmp))
        synth = jp.load_synthesizer()
        old_synth = rev_synth.Synthesizer(synth.config, synth.params)
        Learned, Oracle = references(rev_renderer)
        scene, dyn, ctrl, sim, x0s = loop_problem(synth.config.size, args.batch, args.frames)
        cam, n = scene.camera, args.batch
        print(f"closed loop, {cam.width}x{cam.height}, batch {n}, {sim.n_frames} frames, "
              f"{jax.devices()[0].platform}; {args.rev} against the working tree, median of "
              f"{args.repeats} alternated calls")  # fmt: skip
        print(f"| loop | {args.rev} | now | {args.rev} / now | max spacing difference |")
        print("|---|---|---|---|---|")
        cases = {"learned": (Learned(old_synth), jp.LearnedReference(synth)),
                 "oracle": (Oracle(), jp.OracleReference())}  # fmt: skip
        for name, refs in cases.items():
            fs = [jax.jit(jax.vmap(lambda x, r=r: jp.simulate(scene, dyn, ctrl, x, reference=r,
                                                              config=sim)))
                  for r in refs]  # fmt: skip
            a, b = (f(x0s) for f in fs)  # also compiles both
            diff = float(jnp.max(jnp.abs(a.spacing - b.spacing)))
            times = [[], []]
            for _ in range(args.repeats):
                for i, f in enumerate(fs):
                    t0 = time.perf_counter()
                    jax.block_until_ready(f(x0s))
                    times[i].append(time.perf_counter() - t0)
            old, new = (float(np.median(t)) / (n * sim.n_frames) * 1e3 for t in times)
            print(f"| {name} | {old:.3f} ms | {new:.3f} ms | {old / new:.2f} | {diff:.1e} m |")
            if args.gradient:
                _gradients(name, scene, dyn, ctrl, sim, refs, x0s, args.repeats)


def _gradients(name, scene, dyn, ctrl, sim, refs, x0s, repeats):
    """The reverse-mode gradient of mean(x1^2) with respect to the gain, through each."""

    def cost(gain, ref):
        c = ctrl.replace(gain=gain)
        runs = jax.vmap(lambda x: jp.simulate(scene, dyn, c, x, reference=ref, config=sim))
        return jnp.mean(runs(x0s).x[:, :, 1] ** 2)

    k = jnp.float32(ctrl.gain)
    fs = [jax.jit(jax.grad(lambda g, r=r: cost(g, r))) for r in refs]
    a, b = (float(f(k)) for f in fs)
    times = [[], []]
    for _ in range(max(1, repeats // 2)):
        for i, f in enumerate(fs):
            t0 = time.perf_counter()
            jax.block_until_ready(f(k))
            times[i].append(time.perf_counter() - t0)
    old, new = (float(np.median(t)) for t in times)
    rel = abs(a - b) / max(abs(b), 1e-30)
    print(
        f"| {name}, gradient | {old:.2f} s | {new:.2f} s | {old / new:.2f} | {rel:.1e} (relative) |"
    )


if __name__ == "__main__":
    main()
