"""Training the synthesizer on freshly rendered batches, with the paper's or the
control-aware objective (``train.objectives``), starting from a trained checkpoint.

Every step renders its own batch inside the jitted update (renderer -> synthesizer -> loss ->
Adam in one graph): random training-style streets, leader colours, camera positions,
spacings out to 80 m and s̄ in [8, 32] m (``jaxpix.dataset.StreamConfig``). The batch of
step k is drawn from ``fold_in(key(seed), k)``, so a run killed and started again on the same
directory resumes from its newest checkpoint and continues exactly as an uninterrupted run.

    python -m jaxpix.train.finetune -o runs/control --steps 3000 [--control 0.1] [--init DIR]
        [--width-mult 0.5 --max-width 256]   # grow the network first (Net2WiderNet)

writes orbax checkpoints (parameters, optimizer state, step, settings) and ``log.jsonl``
(step, train loss terms, held-out loss terms); ``--export DIR`` writes the params-only
checkpoint that ``jaxpix.load_synthesizer`` loads.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import optax
from tqdm.auto import tqdm

from jaxpix.checkpoints import restore_checkpoint, resume_step, save_checkpoint
from jaxpix.dataset import StreamConfig, sample_views
from jaxpix.errors import JaxpixError
from jaxpix.files import atomic_write, check_output_dir
from jaxpix.pretrained import (
    DEFAULT_CHECKPOINT,
    checkpoint_info,
    export_synthesizer,
    load_synthesizer,
)
from jaxpix.scene import HELDOUT_STREETS
from jaxpix.synthesizer import SynthConfig, Synthesizer, add_skips, widen
from jaxpix.train.objectives import LossConfig, Penalty, loss_terms
from jaxpix.train.trainer import TrainState, fresh_arrays

EVAL_BATCH = 64


def optimizer(lr: float, steps: int) -> optax.GradientTransformation:
    """Adam with a cosine decay from ``lr`` to lr / 20 at ``steps``."""
    return optax.adam(optax.cosine_decay_schedule(lr, steps, alpha=0.05))


@functools.lru_cache(maxsize=4)
def make_step(config, stream: StreamConfig, loss: LossConfig, batch: int, lr: float, steps: int):
    """``step(state, key) -> (state, terms)``, jitted: render a batch, update. Cached on its
    (hashable) settings, so a resumed run in the same process reuses the compilation."""
    opt = optimizer(lr, steps)
    pool = stream.street_pool()

    def step(state: TrainState, key):
        views = sample_views(key, stream, pool, batch)

        def f(params):
            terms = loss_terms(Synthesizer(config, params), views, loss)
            return terms["loss"], terms

        (_, terms), grads = jax.value_and_grad(f, has_aux=True)(state.params)
        updates, opt_state = opt.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        return TrainState(params, opt_state, state.step + 1), terms

    return jax.jit(step, donate_argnums=0)


@functools.lru_cache(maxsize=4)
def make_eval(config, stream: StreamConfig, loss: LossConfig, seed: int, n: int = EVAL_BATCH):
    """Loss terms on one fixed batch of held-out streets (the stream's colours and ranges)."""
    held = dataclasses.replace(stream, streets=HELDOUT_STREETS, extra_streets=0)
    key = jax.random.key(10_000 + seed)
    views = jax.jit(lambda k: sample_views(k, held, held.street_pool(), n))(key)
    return jax.jit(lambda p: loss_terms(Synthesizer(config, p), views, loss))


def finetune(
    out_dir,
    *,
    init=None,
    steps: int = 3000,
    batch: int = 32,
    lr: float = 2e-4,
    loss: LossConfig | None = None,
    stream: StreamConfig | None = None,
    seed: int = 0,
    eval_every: int = 250,
    checkpoint_every: int = 250,
    progress: bool = True,
    widen_to: SynthConfig | None = None,
    flow_deadzone: float | None = None,
    skips: bool = False,
) -> dict:
    """Train to ``steps`` updates in total from the synthesizer in ``init`` (default: the
    shipped one), resuming from ``out_dir`` if it holds a checkpoint of the same settings.
    Adam with a cosine decay from ``lr`` to lr / 20 at ``steps``. ``widen_to``: first grow
    the network to that config's widths, computing the same function (``synthesizer.widen``,
    its split drawn from ``seed``). ``flow_deadzone``: train with this soft threshold on the
    flow (``SynthConfig.flow_deadzone``; None keeps the start's). ``skips``: first add U-Net
    skip connections (``synthesizer.add_skips``, the same function to start from)."""
    check_stage_args(lr, steps=steps, batch=batch, eval_every=eval_every,
                     checkpoint_every=checkpoint_every)  # fmt: skip
    loss = LossConfig() if loss is None else loss
    init_dir = Path(DEFAULT_CHECKPOINT if init is None else init)
    start_synth = load_synthesizer(init_dir)
    grown_from = None
    if widen_to is not None:
        grown_from = start_synth.config.to_meta()
        start_synth = widen(start_synth, widen_to, jax.random.split(jax.random.key(seed))[1])
    if flow_deadzone is not None:  # after widening, which keeps the start's zone
        deadzone_cfg = dataclasses.replace(start_synth.config, flow_deadzone=float(flow_deadzone))
        start_synth = start_synth.replace(config=deadzone_cfg)
    if skips:
        start_synth = add_skips(start_synth)
    cfg = start_synth.config
    stream = StreamConfig(size=cfg.size) if stream is None else stream
    if stream.size != cfg.size:
        raise JaxpixError(
            f"the stream renders {stream.size} px but the network takes {cfg.size} px; give "
            f"StreamConfig(size={cfg.size})"
        )
    info = checkpoint_info(init_dir)
    meta = {
        **cfg.to_meta(),
        "kind": "finetune",
        # the whole lineage: each stage keeps its starting point's own record
        "init": {
            "path": str(init_dir),
            "trained_steps": info.get("trained_steps", info["step"]),
            "data": info.get("data"),
            "init": info.get("init"),
            **({} if grown_from is None else {"widened_from": grown_from}),
        },
        "loss": loss.to_dict(),
        "stream": json.loads(json.dumps(dataclasses.asdict(stream))),
        "batch": int(batch),
        "lr": float(lr),
        "steps": int(steps),
        "seed": int(seed),
    }
    params = fresh_arrays(start_synth.params)
    state = TrainState(params, optimizer(lr, steps).init(params), jnp.asarray(0, jnp.int32))
    return run_stage(
        out_dir, meta, state, make_step(cfg, stream, loss, int(batch), float(lr), int(steps)),
        make_eval(cfg, stream, loss, int(seed)), steps=steps, seed=seed,
        eval_every=eval_every, checkpoint_every=checkpoint_every, desc="finetune",
        progress=progress,
    )  # fmt: skip


def check_stage_args(lr: float, **counts) -> None:
    """One-line errors for a stage's learning rate (finite, > 0) and step counts (>= 1)."""
    for name, v in counts.items():
        if int(v) < 1:
            raise JaxpixError(f"{name} must be >= 1, got {v!r}")
    if not (lr > 0 and math.isfinite(lr)):
        raise JaxpixError(f"learning rate must be a finite number > 0, got {lr!r}")


def stage_cli(module: str, argv, args, run) -> int:
    """The shared end of a stage's command line: ``res = run()``, the export if asked for (with
    the command that made it), the result as JSON; a ``JaxpixError`` is one line and exit 2."""
    try:
        res = run()
        if args.export:
            command = f"python -m {module} " + " ".join(argv or sys.argv[1:])
            export_synthesizer(args.output, args.export, data={"command": command, **res})
    except JaxpixError as e:
        print(f"{module}: error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(res))
    return 0


def run_stage(
    out_dir, meta: dict, state: TrainState, step_fn, eval_fn, *, steps: int, seed: int,
    eval_every: int, checkpoint_every: int, desc: str, progress: bool = True,
) -> dict:  # fmt: skip
    """The loop every training stage shares: resume ``state`` from the newest checkpoint in
    ``out_dir`` (its settings must equal ``meta``), then ``state, terms = step_fn(state, key)``
    with the key of step k ``fold_in(key(seed), k)`` up to ``steps``; every ``eval_every``
    steps a ``log.jsonl`` row of the train terms and ``eval_fn(params)``'s terms (held out,
    prefixed ``heldout_``), every ``checkpoint_every`` steps a checkpoint. A non-finite loss
    stops the run with the last good checkpoint kept."""
    out = check_output_dir(out_dir)
    start = 0
    if (resume := resume_step(out)) is not None:
        state, start, _ = restore_checkpoint(
            out, state, meta, step=resume, holds="a run with settings",
            fix="resume with the same settings or give a new directory",
        )  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    log = out / "log.jsonl"
    lines = log.read_text().splitlines() if log.exists() else []
    lines = [ln for ln in lines if json.loads(ln)["step"] <= start]
    root = jax.random.key(seed)
    bar = tqdm(total=steps, initial=start, desc=desc, unit="step", disable=not progress)
    # "seconds" counts on from the last kept row: a resumed run's log gives its whole training
    # time (less the killed process's time after that row)
    before = json.loads(lines[-1]).get("seconds", 0.0) if lines else 0.0
    t0, terms = time.perf_counter() - before, {}
    for step in range(start, steps):
        state, terms = step_fn(state, jax.random.fold_in(root, step))
        done = step + 1
        bar.update(1)
        if done % 10 == 0 or done == steps:
            bar.set_postfix({k: f"{float(v):.4g}" for k, v in terms.items() if k != "loss"})
        if done % eval_every == 0 or done == steps:
            held = {f"heldout_{k}": float(v) for k, v in eval_fn(state.params).items()}
            row = {"step": done, **{k: float(v) for k, v in terms.items()}, **held,
                   "seconds": time.perf_counter() - t0}  # fmt: skip
            if not all(math.isfinite(v) for v in row.values()):
                bar.close()
                raise JaxpixError(
                    f"the loss is not finite at step {done}; lower the learning rate (the "
                    f"last good checkpoint in {str(out)!r} is kept)"
                )
            lines.append(json.dumps(row))
            atomic_write(log, lambda tmp: Path(tmp).write_text("\n".join(lines) + "\n"))
        if done % checkpoint_every == 0 or done == steps:
            if not math.isfinite(float(terms["loss"])):
                bar.close()
                raise JaxpixError(
                    f"the loss is not finite at step {done}; lower the learning rate (the "
                    f"last good checkpoint in {str(out)!r} is kept)"
                )
            save_checkpoint(out, done, state, meta)
    bar.close()
    last = {k: float(v) for k, v in terms.items()}
    return {"step": max(start, steps), "resumed_from": start,
            "seconds": time.perf_counter() - t0, **last}  # fmt: skip


def add_loss_args(ap: argparse.ArgumentParser, prefix: str = "") -> None:
    """The image objective's options (``LossConfig``), named ``--{prefix}control`` etc."""
    ap.add_argument(f"--{prefix}control", type=float, default=0.1,
                    help="weight of the control term (0: the paper's L1 objective)")  # fmt: skip
    ap.add_argument(f"--{prefix}background", type=float, default=0.0,
                    help="weight of L1(I_Syn(s0, y), y0), the learned background")  # fmt: skip
    ap.add_argument(f"--{prefix}plain-weight", type=float, default=1.0,
                    help="the plain error share of the control term (generalized: 1)")  # fmt: skip
    ap.add_argument(f"--{prefix}penalty", choices=[p.value for p in Penalty], default="squared")
    ap.add_argument(f"--{prefix}clip", type=float, help="compare forces clipped to this throttle")
    ap.add_argument(f"--{prefix}car", type=float, default=0.0,
                    help="weight of the L1 over the car's pixels alone (both passes)")  # fmt: skip
    ap.add_argument(f"--{prefix}error-image", type=float, default=0.0,
                    help="weight of the generalized error image's L1 over the car's pixel "
                    "count")  # fmt: skip
    ap.add_argument(f"--{prefix}flow", type=float, default=0.0,
                    help="weight of the flow's supervision (its mean error in px)")  # fmt: skip
    ap.add_argument(f"--{prefix}flow-snap", type=float, default=0.7,
                    help="the flow target's pull to the car's centre (1: geometric)")  # fmt: skip


def loss_from_args(args: argparse.Namespace, prefix: str = "") -> LossConfig:
    get = lambda name: getattr(args, prefix.replace("-", "_") + name)  # noqa: E731
    return LossConfig(control=get("control"), background=get("background"),
                      plain=get("plain_weight"), penalty=Penalty(get("penalty")),
                      clip=get("clip"), car=get("car"),
                      error_image=get("error_image"), flow=get("flow"),
                      flow_snap=get("flow_snap"))  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--init", help="synthesizer to start from (default: the shipped one)")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=2e-4)
    add_loss_args(ap)
    ap.add_argument("--near-fraction", type=float, default=0.0,
                    help="share of samples within 6 m of their s̄")  # fmt: skip
    ap.add_argument("--extra-streets", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--checkpoint-every", type=int, default=250)
    ap.add_argument("--export", help="also write the params-only checkpoint here")
    ap.add_argument("--width-mult", type=float,
                    help="first grow the network to this width multiplier")  # fmt: skip
    ap.add_argument(
        "--max-width",
        type=int,
        help="when growing: cap on any layer's channels (default: the start's)",
    )
    ap.add_argument(
        "--flow-deadzone",
        type=float,
        help="soft threshold on the flow, normalised coordinates (a pixel is 2 / size); "
        "flows inside it copy their pixel exactly (default: the start's)",
    )
    ap.add_argument(
        "--skips",
        action="store_true",
        help="first add U-Net skip connections (zero-initialised: the same function)",
    )
    args = ap.parse_args(argv)

    def run():
        start = load_synthesizer(args.init).config
        size = start.size  # the stream renders the network's size
        grown = None
        if args.width_mult is not None or args.max_width is not None:
            grown = SynthConfig(
                size, start.width_mult if args.width_mult is None else args.width_mult,
                start.name if start.name.endswith("-wide") else f"{start.name}-wide", start.grid,
                start.max_width if args.max_width is None else args.max_width,
                start.flow_deadzone,
            )  # fmt: skip
        return finetune(
            args.output, init=args.init, steps=args.steps, batch=args.batch, lr=args.lr,
            loss=loss_from_args(args),
            stream=StreamConfig(extra_streets=args.extra_streets,
                                near_fraction=args.near_fraction, size=size),
            seed=args.seed,
            checkpoint_every=args.checkpoint_every, eval_every=args.checkpoint_every,
            widen_to=grown, flow_deadzone=args.flow_deadzone, skips=args.skips,
        )  # fmt: skip

    return stage_cli("jaxpix.train.finetune", argv, args, run)


if __name__ == "__main__":
    from jaxpix.cli import module_entry

    module_entry(main, "python -m jaxpix.train.finetune")
