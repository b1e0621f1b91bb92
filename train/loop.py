"""Training the reference view synthesizer: the paper's set-up (L1, Adam 1e-3, batch 64,
shuffled, last partial batch dropped) on the rendered training streets, evaluated on the
held-out streets, checkpointed with orbax and resumable: run it again on the same directory
and it continues from the newest checkpoint.

(Still to come for issue 4: the shipped checkpoint, open-loop quality, figures.)
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import json
import time
from pathlib import Path

import jax
import numpy as np
import optax
from tqdm.auto import tqdm

from jaxpix.checkpoints import restore_checkpoint, resume_step, save_checkpoint
from jaxpix.dataset import DataConfig, make_dataset
from jaxpix.errors import JaxpixError, as_enum
from jaxpix.files import atomic_write, check_output_dir, json_ready
from jaxpix.scene import HELDOUT_STREETS
from jaxpix.synthesizer import SynthConfig
from jaxpix.train.trainer import fresh_arrays, init_state, l1_loss, make_train_step

CONFIGS = {
    "paper": SynthConfig(size=128, width_mult=1.0, name="paper"),
    "default": SynthConfig(size=64, width_mult=0.25, name="default"),
    # the default widths at the paper's resolution (issue 13's 128 px rows)
    "default-128": SynthConfig(size=128, width_mult=0.25, name="default-128"),
    "tiny": SynthConfig(size=16, width_mult=0.25, name="tiny"),
}


def get_config(name: str) -> SynthConfig:
    if name not in CONFIGS:
        raise JaxpixError(f"unknown synthesizer config {name!r}; use one of {', '.join(CONFIGS)}")
    return CONFIGS[name]


class Schedule(enum.StrEnum):
    """The learning rate over training."""

    CONSTANT = "constant"  # the paper's
    COSINE = "cosine"  # decays to 0 at the last step


@functools.lru_cache(maxsize=8)
def _programs(config: str, lr: float, steps: int | None):
    """The optimizer and the jitted train and evaluation steps for one setting, built once per
    process: a resumed or repeated run reuses the compilations instead of repeating them.
    ``steps``: the cosine schedule's length, None for a constant rate."""
    cfg = get_config(config)
    opt = optax.adam(lr if steps is None else optax.cosine_decay_schedule(lr, steps))
    step_fn = make_train_step(cfg, opt)
    eval_fn = jax.jit(lambda p, s, o, r: l1_loss(cfg, p, s, o, r))
    return opt, step_fn, eval_fn


def _batches(n: int, batch: int, epoch: int, seed: int):
    """Shuffled index batches of one epoch, the last partial batch dropped."""
    order = np.random.default_rng([seed, epoch]).permutation(n)
    for k in range(n // batch):
        yield order[k * batch : (k + 1) * batch]


def train(
    out_dir,
    *,
    config: str = "default",
    steps: int = 2000,
    batch: int = 64,
    lr: float = 1e-3,
    eval_every: int = 200,
    checkpoint_every: int = 200,
    seed: int = 0,
    data: DataConfig | None = None,
    schedule: Schedule | str = Schedule.CONSTANT,
    progress: bool = True,
) -> dict:
    """Train to ``steps`` updates in total, resuming from ``out_dir`` if it holds a checkpoint.
    Writes checkpoints and ``log.jsonl`` (step, train loss, held-out loss) to ``out_dir``.
    ``schedule``: "constant" (the paper's) or "cosine" (decay to 0 at ``steps``)."""
    cfg = get_config(config)
    schedule = as_enum(Schedule, schedule, "schedule")
    data = data or DataConfig(size=cfg.size)
    # the schedule shapes the optimizer state: resuming with another one must say so plainly
    # (not fail later as an unreadable, "corrupt" checkpoint); the rest decides which batch
    # and which learning rate each step gets, so a resume with other values would silently
    # be another run. (``steps`` only matters to the cosine schedule: a constant-rate run may
    # be extended.)
    data_meta = json_ready(dataclasses.asdict(data))
    training = {"lr": float(lr), "batch": int(batch), "seed": int(seed), "data": data_meta}
    if schedule is Schedule.COSINE:
        training["steps"] = int(steps)
    meta = {"config": config, **cfg.to_meta(), "schedule": schedule, "training": training}
    if data.size != cfg.size:
        raise JaxpixError(f"data size {data.size} does not match the network's {cfg.size}")
    if data.n_tuples() < batch:
        raise JaxpixError(f"batch {batch} is larger than the data set ({data.n_tuples()} tuples)")
    # the output and a run to resume are checked before the data set is rendered (seconds to
    # minutes): a wrong -o is refused at once
    out = check_output_dir(out_dir)
    opt, step_fn, eval_fn = _programs(config, lr, steps if schedule is Schedule.COSINE else None)
    fresh = lambda: init_state(cfg, opt, jax.random.key(seed))  # noqa: E731
    start = 0
    if (resume := resume_step(out)) is None:
        state = fresh()
    else:  # restored into the state's shapes: a fresh network's init takes 20 s here
        state, start, _ = restore_checkpoint(
            out,
            jax.eval_shape(fresh),
            meta,
            step=resume,
            holds="a run with settings",
            fix="resume it with the same settings, or train into another directory",
            legacy=("training",),
        )
        state = fresh_arrays(state)  # restored arrays would make the step compile twice
    held = dataclasses.replace(data, streets=HELDOUT_STREETS[: max(1, len(data.streets))])
    ds, ds_eval = make_dataset(data), make_dataset(held)
    out.mkdir(parents=True, exist_ok=True)  # only once the inputs are known good
    per_epoch = len(ds) // batch
    log = out / "log.jsonl"
    lines = log.read_text().splitlines() if log.exists() else []
    lines = [ln for ln in lines if json.loads(ln)["step"] <= start]
    bar = tqdm(
        total=steps, initial=start, desc=f"train {config}", unit="step", disable=not progress
    )
    step, loss, t0 = start, float("nan"), time.perf_counter()
    while step < steps:
        epoch, offset = divmod(step, per_epoch)
        for k, idx in enumerate(_batches(len(ds), batch, epoch, seed)):
            if k < offset:
                continue  # resumed mid-epoch: skip the batches already seen
            state, loss = step_fn(state, *ds.batch(idx))
            step += 1
            bar.update(1)
            bar.set_postfix(loss=f"{float(loss):.4f}")
            if step % eval_every == 0 or step == steps:
                idx_e = np.arange(min(len(ds_eval), 256))
                held_loss = float(eval_fn(state.params, *ds_eval.batch(idx_e)))
                lines.append(
                    json.dumps({"step": step, "train_l1": float(loss), "heldout_l1": held_loss})
                )
                atomic_write(log, lambda tmp: Path(tmp).write_text("\n".join(lines) + "\n"))
            if step % checkpoint_every == 0 or step == steps:
                save_checkpoint(out, step, state, meta)
            if step >= steps:
                break
    bar.close()
    return {
        "step": step,
        "resumed_from": start,
        "train_l1": float(loss),
        "seconds": time.perf_counter() - t0,
    }
