"""Checkpoints with orbax-checkpoint: a pytree of arrays (parameters, optimizer state, step)
plus a JSON description of the model config, saved atomically (orbax writes to a temporary
directory and renames it) and restored with one-line errors for a missing, corrupt or
mismatched checkpoint."""

from __future__ import annotations

from pathlib import Path

import jax
import orbax.checkpoint as ocp

from jaxpix.errors import JaxpixError


def _manager(directory, create: bool, max_to_keep: int = 3) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create)
    return ocp.CheckpointManager(Path(directory).absolute(), options=options)


def save_checkpoint(directory, step: int, state, config: dict, *, max_to_keep: int = 3) -> None:
    """Save ``state`` (a pytree of arrays) and ``config`` (JSON-ready) as step ``step``."""
    with _manager(directory, create=True, max_to_keep=max_to_keep) as mngr:
        mngr.save(
            int(step),
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(state), config=ocp.args.JsonSave(config)
            ),
            force=True,
        )
        mngr.wait_until_finished()


def latest_step(directory) -> int | None:
    """The newest step saved in ``directory``, or None if there is none."""
    if not Path(directory).is_dir():
        return None
    with _manager(directory, create=False) as mngr:
        return mngr.latest_step()


def restore_checkpoint(
    directory,
    like,
    config: dict | None = None,
    *,
    holds: str = "a model with config",
    fix: str = "load it with its own config or train a new one",
):
    """Restore ``(state, step, saved_config)`` from the newest step in ``directory``. ``like``
    is a pytree with the state's structure, shapes and dtypes (arrays or ShapeDtypeStructs).
    With ``config`` given, the saved config must equal it; ``holds`` and ``fix`` word the
    error when it does not."""
    step = latest_step(directory)
    if step is None:
        raise JaxpixError(
            f"no checkpoint in {str(directory)!r}; train one first or give the right directory"
        )
    abstract = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), like)
    try:
        with _manager(directory, create=False) as mngr:
            saved = mngr.restore(step, args=ocp.args.Composite(config=ocp.args.JsonRestore()))
            saved_config = saved["config"]
            if config is not None and saved_config != config:
                raise JaxpixError(
                    f"checkpoint in {str(directory)!r} holds {holds} {saved_config}, "
                    f"not {config}; {fix}"
                )
            out = mngr.restore(
                step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract))
            )
    except JaxpixError:
        raise
    except Exception as e:  # orbax raises many types for damaged files
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise JaxpixError(
            f"checkpoint step {step} in {str(directory)!r} cannot be read ({msg[:160]}); "
            "it may be corrupt: delete that step's directory to fall back to an older one"
        ) from None
    return out["state"], step, saved_config


def restore_raw(directory) -> tuple[object, int, dict]:
    """Restore ``(state, step, saved_config)`` from the newest step in ``directory`` as saved
    (nested dicts of arrays), without a target structure."""
    step = latest_step(directory)
    if step is None:
        raise JaxpixError(
            f"no checkpoint in {str(directory)!r}; train one first or give the right directory"
        )
    try:
        with _manager(directory, create=False) as mngr:
            out = mngr.restore(
                step,
                args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(), config=ocp.args.JsonRestore()
                ),
            )
    except Exception as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise JaxpixError(
            f"checkpoint step {step} in {str(directory)!r} cannot be read ({msg[:160]}); "
            "it may be corrupt: delete that step's directory to fall back to an older one"
        ) from None
    return out["state"], step, out["config"]
