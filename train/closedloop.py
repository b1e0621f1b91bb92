"""Fine-tuning the synthesizer through the closed loop: the design's one graph, renderer ->
synthesizer -> pixel controller -> car-following ODE, differentiated in the synthesizer's
parameters.

Each step draws a batch of episodes (a training-style street, a leader colour, s̄, a start
with both cars at rest, a camera position; half on the seed plant, half on the road plant),
runs the learned loop and the oracle loop (exact reference, no gradient) side by side with
the paper's gain and no feedforward, and descends

    cost = mean_t ((s_learned - s_oracle) / s̄)^2 + w_u mean_t ((u_learned - u_oracle) / F)^2
           + w_anchor * (control-aware image loss on a rendered batch)

so the learned loop learns to follow the exact one, the quantity the Fig. 9 targets measure.
The anchor keeps the images from drifting where the episodes do not look. Resumable as
``train.finetune`` (the same stage loop).

    python -m jaxpix.train.closedloop -o runs/loop --init DIR --steps 40
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import optax

from jaxpix.camera import Camera
from jaxpix.closedloop import SimConfig, simulate
from jaxpix.control import PAPER_GAIN, ErrorKind, PixelController
from jaxpix.dataset import StreamConfig, sample_colours, sample_views
from jaxpix.dynamics import InitialState, Plant, plant
from jaxpix.errors import JaxpixError, as_enum
from jaxpix.pretrained import DEFAULT_CHECKPOINT, load_synthesizer
from jaxpix.reference import LearnedReference, OracleReference
from jaxpix.scene import HELDOUT_STREETS, Leader, Scene, stack
from jaxpix.synthesizer import Synthesizer
from jaxpix.train.finetune import (
    add_loss_args,
    check_stage_args,
    loss_from_args,
    run_stage,
    stage_cli,
)
from jaxpix.train.objectives import LossConfig, loss_terms
from jaxpix.train.trainer import TrainState, fresh_arrays


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """Episodes of one step (static): ``episodes`` runs of ``duration`` s at ``fps``; starts
    at rest ``s0_range`` m apart; s̄ uniform in ``sbar_range`` m; ``kind`` the error image.
    ``u_weight`` and ``anchor`` weigh the cost's terms; ``u_clip``: both forces clipped to
    ±u_clip throttle before they are compared (a near-collision's unclipped force error
    otherwise dominates the cost; None: no clipping); ``anchor_batch`` images per step of
    the image objective ``anchor_loss`` (row C of the README's ablation used the default,
    the squared control term)."""

    episodes: int = 8
    duration: float = 15.0
    fps: float = 10.0
    s0_range: tuple = (6.0, 40.0)
    sbar_range: tuple = (10.0, 30.0)
    kind: ErrorKind = ErrorKind.GENERALIZED
    u_weight: float = 1.0
    anchor: float = 1.0
    anchor_batch: int = 16
    anchor_loss: LossConfig = LossConfig()
    u_clip: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "kind", as_enum(ErrorKind, self.kind, "error image"))
        if not (self.u_weight >= 0 and self.anchor >= 0 and self.anchor_batch >= 1):
            raise JaxpixError("u_weight and anchor must be >= 0 and anchor_batch >= 1")
        if not 0 < self.sbar_range[0] <= self.sbar_range[1]:
            raise JaxpixError(f"sbar_range must be positive metres, got {self.sbar_range}")
        if self.episodes < 2 or self.episodes % 2:
            raise JaxpixError(f"episodes must be an even number >= 2, got {self.episodes}")
        if not 0 < self.s0_range[0] <= self.s0_range[1]:
            raise JaxpixError(f"s0_range must be positive metres, got {self.s0_range}")
        if self.u_clip is not None and not self.u_clip > 0:
            raise JaxpixError(f"u_clip must be > 0 throttle or None, got {self.u_clip!r}")


def sample_episodes(key, stream: StreamConfig, pool, loop: LoopConfig):
    """(leaders, streets, dynamics, initial states) of ``loop.episodes`` random episodes."""
    n = loop.episodes
    k = jax.random.split(key, 5)
    n_pool = jax.tree_util.tree_leaves(pool)[0].shape[0]
    idx = jax.random.randint(k[0], (n,), 0, n_pool)
    streets = jax.tree_util.tree_map(lambda a: a[idx], pool)
    base = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (n, *jnp.shape(a))), Leader())
    leaders = base.replace(colour=sample_colours(k[1], stream, n))
    sbar = jax.random.uniform(k[2], (n,), minval=loop.sbar_range[0], maxval=loop.sbar_range[1])
    plants = stack([plant(Plant.SEED), plant(Plant.ROAD)])
    which = jnp.arange(n) % 2
    dyns = jax.tree_util.tree_map(lambda a: a[which], plants).replace(sbar=sbar)
    s0 = jax.random.uniform(k[3], (n,), minval=loop.s0_range[0], maxval=loop.s0_range[1])
    position = jax.random.uniform(k[4], (n,), minval=0.0, maxval=500.0)
    zero = jnp.zeros(n)
    return leaders, streets, dyns, InitialState(s0, zero, zero, position)


def loop_cost(synth: Synthesizer, camera: Camera, episodes, loop: LoopConfig, sim: SimConfig):
    """The closed-loop terms ``{"spacing", "force"}`` averaged over ``episodes``."""
    ctrl = PixelController(PAPER_GAIN, loop.kind)
    learned = LearnedReference(synth, background="synth")

    def one(leader, street, dyn, init):
        scene = Scene(camera, street, leader)
        tl = simulate(scene, dyn, ctrl, init, reference=learned, config=sim)
        to = jax.lax.stop_gradient(
            simulate(scene, dyn, ctrl, init, reference=OracleReference(), config=sim)
        )
        ds = jnp.mean(((tl.spacing - to.spacing) / dyn.sbar) ** 2)
        ul, uo = tl.u / dyn.force_max, to.u / dyn.force_max
        if loop.u_clip is not None:
            ul, uo = (jnp.clip(u, -loop.u_clip, loop.u_clip) for u in (ul, uo))
        du = jnp.mean((ul - uo) ** 2)
        return ds, du

    ds, du = jax.vmap(one)(*episodes)
    return {"spacing": jnp.mean(ds), "force": jnp.mean(du)}


def make_step(config, optimizer, stream, pool, loop: LoopConfig, sim: SimConfig, anchor_loss):
    camera = Camera(width=config.size, height=config.size)

    def step(state: TrainState, key):
        k_ep, k_img = jax.random.split(key)
        episodes = sample_episodes(k_ep, stream, pool, loop)
        views = sample_views(k_img, stream, pool, loop.anchor_batch)

        def f(params):
            synth = Synthesizer(config, params)
            terms = loop_cost(synth, camera, episodes, loop, sim)
            img = loss_terms(synth, views, anchor_loss)["loss"]
            loss = terms["spacing"] + loop.u_weight * terms["force"] + loop.anchor * img
            return loss, {**terms, "anchor": img, "loss": loss}

        (_, terms), grads = jax.value_and_grad(f, has_aux=True)(state.params)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        return TrainState(params, opt_state, state.step + 1), terms

    return jax.jit(step, donate_argnums=0)


def make_eval(config, stream, loop: LoopConfig, sim: SimConfig, key):
    """The closed-loop terms on one fixed set of held-out-street episodes."""
    held = dataclasses.replace(stream, streets=HELDOUT_STREETS, extra_streets=0)
    episodes = sample_episodes(key, held, held.street_pool(), loop)
    camera = Camera(width=config.size, height=config.size)
    return jax.jit(lambda p: loop_cost(Synthesizer(config, p), camera, episodes, loop, sim))


def loop_settings(loop: LoopConfig) -> dict:
    """The settings a closed-loop checkpoint records (plain JSON). The anchor loss goes through
    ``LossConfig.to_dict``, which leaves out weights that are off, so runs written before
    the newer loss terms existed still resume."""
    return json.loads(json.dumps({**dataclasses.asdict(loop),
                                  "anchor_loss": loop.anchor_loss.to_dict()}))  # fmt: skip


def finetune_loop(
    out_dir,
    *,
    init=None,
    steps: int = 40,
    lr: float = 3e-5,
    loop: LoopConfig | None = None,
    stream: StreamConfig | None = None,
    seed: int = 0,
    eval_every: int = 10,
    checkpoint_every: int = 5,
    progress: bool = True,
) -> dict:
    """Fine-tune the synthesizer in ``init`` (default: the shipped one) through the closed
    loop to ``steps`` Adam steps (gradients clipped to norm 1), resuming from ``out_dir``."""
    check_stage_args(lr, steps=steps, eval_every=eval_every, checkpoint_every=checkpoint_every)
    loop = LoopConfig() if loop is None else loop
    start = load_synthesizer(Path(DEFAULT_CHECKPOINT if init is None else init))
    cfg = start.config
    stream = StreamConfig(size=cfg.size) if stream is None else stream
    sim = SimConfig(duration=loop.duration, fps=loop.fps)
    meta = {
        **cfg.to_meta(),
        "kind": "closedloop",
        "init": str(init or "shipped"),
        "loop": loop_settings(loop),
        "stream": json.loads(json.dumps(dataclasses.asdict(stream))),
        "lr": float(lr),
        "seed": int(seed),
    }
    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(lr))
    params = fresh_arrays(start.params)
    state = TrainState(params, opt.init(params), jnp.asarray(0, jnp.int32))
    pool = stream.street_pool()
    step_fn = make_step(cfg, opt, stream, pool, loop, sim, loop.anchor_loss)
    eval_fn = make_eval(cfg, stream, loop, sim, jax.random.key(20_000 + seed))
    return run_stage(
        out_dir, meta, state, step_fn, eval_fn, steps=steps, seed=seed, eval_every=eval_every,
        checkpoint_every=checkpoint_every, desc="closed-loop finetune", progress=progress,
    )  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--init", help="synthesizer to start from (default: the shipped one)")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--lr", type=float, default=3e-5)
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--duration", type=float, default=15.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--u-clip", type=float, help="compare forces clipped to this throttle")
    ap.add_argument("--anchor", type=float, default=1.0, help="weight of the image objective")
    add_loss_args(ap, prefix="anchor-")
    ap.add_argument("--export", help="also write the params-only checkpoint here")
    args = ap.parse_args(argv)

    def run():
        anchor = loss_from_args(args, "anchor-")
        loop = LoopConfig(episodes=args.episodes, duration=args.duration, u_clip=args.u_clip,
                          anchor=args.anchor, anchor_loss=anchor)  # fmt: skip
        return finetune_loop(args.output, init=args.init, steps=args.steps, lr=args.lr,
                             seed=args.seed, loop=loop)  # fmt: skip

    return stage_cli("jaxpix.train.closedloop", argv, args, run)


if __name__ == "__main__":
    from jaxpix.cli import module_entry

    module_entry(main, "python -m jaxpix.train.closedloop")
