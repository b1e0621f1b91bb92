"""Checkpoints with orbax-checkpoint: a pytree of arrays (parameters, optimizer state, step)
plus a JSON description of the model config, saved atomically (orbax writes to a temporary
directory and renames it) and restored with one-line errors for a missing, corrupt or
mismatched checkpoint.

Every saved step carries ``jaxpix-checksums.json``: the size and SHA-256 of each of its files,
written (atomically) once orbax has finished the step. Loading verifies it before orbax reads
a byte, so a flipped, truncated, extended or deleted file is refused with one line naming it,
instead of loading wrong parameters (orbax's own format does not detect most single-byte
damage). A step without checksums is one whose save was cut short: a training run resumes from
the newest sealed step before it; anything else refuses it. Saving refuses non-finite values,
so the last good checkpoint of a diverging run is never replaced by NaNs.
"""

from __future__ import annotations

import hashlib
import json
import numbers
import shutil
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from jaxpix.errors import JaxpixError
from jaxpix.files import as_path, check_output_dir, write_json

CHECKSUMS = "jaxpix-checksums.json"
_FORMAT = 1


def _manager(directory, create: bool, max_to_keep: int = 3) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create)
    return ocp.CheckpointManager(Path(directory).absolute(), options=options)


def _whole_step(step) -> int:
    if isinstance(step, bool) or not isinstance(step, numbers.Integral) or step < 0:
        raise JaxpixError(f"a checkpoint step must be a whole number >= 0, got {step!r}")
    return int(step)


def _step_dir(directory, step: int) -> Path:
    return Path(directory).absolute() / str(int(step))


def _sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _listing(step_dir: Path) -> dict[str, list]:
    files = sorted(p for p in step_dir.rglob("*") if p.is_file() and p.name != CHECKSUMS)
    return {str(p.relative_to(step_dir)): [p.stat().st_size, _sha256(p)] for p in files}


def _non_finite(state) -> tuple[int, int]:
    """(non-finite, total) over the floating-point leaves of ``state``."""
    bad = total = 0
    for leaf in jax.tree_util.tree_leaves(state):
        dtype = getattr(leaf, "dtype", None)
        if dtype is None or not jnp.issubdtype(dtype, jnp.inexact):
            continue
        a = np.asarray(leaf)
        bad += int(a.size - np.count_nonzero(np.isfinite(a)))
        total += int(a.size)
    return bad, total


def save_checkpoint(
    directory, step: int, state, config: dict, *, max_to_keep: int = 3, replace: bool = False
) -> None:
    """Save ``state`` (a pytree of arrays) and ``config`` (JSON-ready) as step ``step``, then
    seal it with its checksums. Non-finite values are refused (``JaxpixError``) and nothing
    is written: the checkpoints already in ``directory`` stay as they were.

    ``replace``: for a directory that holds one artifact (an export, the best gain so far),
    the new save supersedes every step at ``step`` or later (a rerun, a resumed tuning run
    that found its best again or earlier): they are moved aside, and removed once the new
    step is sealed. Without it, saving over a sealed step is refused."""
    check_output_dir(directory)  # before orbax, whose error for a file is a logged traceback
    step = _whole_step(step)
    try:  # before orbax, whose error for other values is a logged traceback and a temp dir
        json.dumps(config)
    except (TypeError, ValueError) as e:
        raise JaxpixError(
            "a checkpoint's description must be JSON-ready (numbers, strings, lists, dicts; "
            f"Python floats, not numpy's): {e}"
        ) from None
    bad, total = _non_finite(state)
    if bad:
        raise JaxpixError(
            f"refusing to save step {step} to {str(directory)!r}: {bad} of {total} values are "
            "not finite (NaN or inf); the checkpoints already there are kept; lower the "
            "learning rate or check the inputs"
        )
    root = Path(directory).absolute()
    stale = _step_dir(directory, step)
    if stale.is_dir() and not is_sealed(directory, step):
        # a save of this step that a kill cut short (resume_step skipped it): orbax refuses
        # to save over an existing step, and nothing in it was ever trusted
        shutil.rmtree(stale)
    aside, later = [], []
    if replace and root.is_dir():
        for old in root.glob(f".*{_ASIDE}"):  # left by a replacing save that was killed
            if not old.name[1 : -len(_ASIDE)].isdigit():
                continue  # not one of ours
            s = int(old.name[1 : -len(_ASIDE)])
            if not is_sealed(directory, s):  # its replacement never landed: it comes back
                shutil.rmtree(_step_dir(directory, s), ignore_errors=True)
                old.rename(_step_dir(directory, s))
            else:
                shutil.rmtree(old, ignore_errors=True)
        with _manager(directory, create=False) as mngr:
            steps = sorted(mngr.all_steps())
        # every step, not only the later ones: orbax's max_to_keep would delete the others
        for s in steps:  # all checked before any is moved
            kind = _saved_kind(directory, s)
            if kind is not _UNREADABLE and kind != config.get("kind"):
                raise JaxpixError(
                    f"{str(directory)!r} holds another kind of checkpoint at step {s} "
                    f"({kind or 'a training run'}); save into another directory"
                )
        later = [s for s in steps if s >= int(step)]
        for s in later:
            aside.append(root / f".{s}{_ASIDE}")
            _step_dir(directory, s).rename(aside[-1])  # one rename: atomic
    elif stale.is_dir():
        raise JaxpixError(
            f"step {step} is already saved in {str(directory)!r}; delete that step's directory "
            "or save into another directory"
        )
    try:
        with _manager(directory, create=True, max_to_keep=max_to_keep) as mngr:
            mngr.save(
                int(step),
                args=ocp.args.Composite(
                    state=ocp.args.StandardSave(state), config=ocp.args.JsonSave(config)
                ),
                force=True,
            )
            mngr.wait_until_finished()
        seal_checkpoint(directory, step)
    except BaseException as e:  # a full disk, a permission, SIGTERM, Ctrl-C
        for old, s in zip(aside, later, strict=True):  # the artifact it was to replace returns
            if not is_sealed(directory, s):
                shutil.rmtree(_step_dir(directory, s), ignore_errors=True)
                old.rename(_step_dir(directory, s))
        if not isinstance(e, Exception):
            raise
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise JaxpixError(
            f"could not save step {step} to {str(directory)!r} ({msg[:160]}); check the "
            "directory is writable and has space"
        ) from None
    for old in aside:
        shutil.rmtree(old, ignore_errors=True)


_ASIDE = ".replaced"
_UNREADABLE = object()


def _saved_kind(directory, step: int):
    """The ``"kind"`` saved in step ``step``'s config (None for a training run's), or
    ``_UNREADABLE`` for a step too damaged to say."""
    try:
        with _manager(directory, create=False) as mngr:
            saved = mngr.restore(step, args=ocp.args.Composite(config=ocp.args.JsonRestore()))
        return saved["config"].get("kind")
    except Exception:
        return _UNREADABLE


def seal_checkpoint(directory, step: int | None = None) -> Path:
    """Write the checksums of step ``step`` (default: the newest) of ``directory`` as its files
    are now. ``save_checkpoint`` does this itself; call it only to adopt a checkpoint you trust
    that was written without them (by orbax directly, or by jaxpix before checksums)."""
    as_path("a checkpoint directory", directory)
    step = latest_step(directory) if step is None else _whole_step(step)
    if step is None:
        raise JaxpixError(f"no checkpoint in {str(directory)!r} to seal")
    step_dir = _step_dir(directory, step)
    if not step_dir.is_dir():
        raise JaxpixError(f"no step {step} in {str(directory)!r} to seal")
    return write_json(step_dir / CHECKSUMS, {"format": _FORMAT, "files": _listing(step_dir)})


def is_sealed(directory, step: int) -> bool:
    return (_step_dir(directory, step) / CHECKSUMS).is_file()


def verify_checkpoint(
    directory,
    step: int | None = None,
    missing: str = "train one first or give the right directory",
) -> int:
    """Check every file of step ``step`` (default: the newest) against its checksums; return
    the step, or raise a one-line ``JaxpixError`` naming the missing or damaged file
    (``missing``: the fix named where there is no checkpoint at all)."""
    as_path("a checkpoint directory", directory)
    step = latest_step(directory) if step is None else _whole_step(step)
    if step is None:
        d = Path(directory)
        if d.name.isdigit() and latest_step(d.parent) is not None:  # a step's own directory
            raise JaxpixError(
                f"{str(directory)!r} is one step of the checkpoint in {str(d.parent)!r}; give "
                "that directory"
            )
        raise JaxpixError(f"no checkpoint in {str(directory)!r}; {missing}")
    step_dir = _step_dir(directory, step)
    sums = step_dir / CHECKSUMS
    fallback = f"restore it from a good copy, or delete {str(step_dir)!r} to use an older step"
    if not step_dir.is_dir():
        have = latest_step(directory)
        newest = f"its newest is {have}" if have is not None else "it holds none"
        raise JaxpixError(f"no checkpoint step {step} in {str(directory)!r}; {newest}")
    if not any(step_dir.iterdir()):
        raise JaxpixError(f"checkpoint step {step} in {str(directory)!r} is empty; {fallback}")
    if not sums.is_file():
        raise JaxpixError(
            f"checkpoint step {step} in {str(directory)!r} has no checksums ({CHECKSUMS}): its "
            "save was cut short, the copy is incomplete, or it predates checksums; if you trust "
            f"its files, adopt it with jaxpix.seal_checkpoint({str(directory)!r})"
        )
    try:
        listed = json.loads(sums.read_text())
        if listed.get("format") != _FORMAT:
            raise ValueError
        files = {str(k): (int(v[0]), str(v[1])) for k, v in listed["files"].items()}
    except (ValueError, KeyError, TypeError, IndexError, AttributeError, UnicodeDecodeError):
        raise JaxpixError(f"checksum file {str(sums)!r} is damaged; {fallback}") from None
    for name, (size, digest) in files.items():
        path = step_dir / name
        if not path.is_file():
            raise JaxpixError(f"checkpoint file {str(path)!r} is missing; {fallback}")
        if path.stat().st_size != size or _sha256(path) != digest:
            raise JaxpixError(
                f"checkpoint file {str(path)!r} is damaged (its size or SHA-256 differs from "
                f"the checksum saved with it); {fallback}"
            )
    return step


def latest_step(directory) -> int | None:
    """The newest step saved in ``directory``, or None if there is none."""
    if not as_path("a checkpoint directory", directory).is_dir():
        return None
    with _manager(directory, create=False) as mngr:
        return mngr.latest_step()


def resume_step(directory) -> int | None:
    """The step a run resumes from: the newest *sealed* step. A newer step without checksums
    is a save that a kill cut short; it is skipped with a warning (the run saves it again).
    With one step, unsealed (the run's first save cut short), None (start afresh), with a
    warning; with several and none sealed, the newest (restoring it refuses, with the fix)."""
    if not Path(directory).is_dir():
        return None
    with _manager(directory, create=False) as mngr:
        steps = sorted(mngr.all_steps(), reverse=True)
    sealed = [s for s in steps if is_sealed(directory, s)]
    if not steps:
        return None
    if not sealed and len(steps) > 1:
        return steps[0]  # several steps, none sealed (a copy, an old run): restoring says why
    if not sealed:
        # one step, unsealed: a kill during the first save's sealing; nothing here was ever
        # trusted, and the run's first save replaces it
        warnings.warn(
            f"no step in {str(directory)!r} was sealed (step {steps[0]}'s save was cut "
            "short); starting from step 0 (to keep a step you trust, adopt it first with "
            "jaxpix.seal_checkpoint)",
            stacklevel=2,
        )
        return None
    if sealed[0] != steps[0]:
        warnings.warn(
            f"step {steps[0]} in {str(directory)!r} was not sealed (its save was cut short); "
            f"resuming from step {sealed[0]}",
            stacklevel=2,
        )
    return sealed[0]


def _unreadable(step: int, directory, e: Exception) -> JaxpixError:
    msg = str(e).splitlines()[0] if str(e) else type(e).__name__
    return JaxpixError(
        f"checkpoint step {step} in {str(directory)!r} cannot be read ({msg[:160]}); "
        "it may be corrupt: delete that step's directory to fall back to an older one"
    )


def restore_checkpoint(
    directory,
    like,
    config: dict | None = None,
    *,
    holds: str = "a model with config",
    fix: str = "load it with its own config or train a new one",
    step: int | None = None,
    legacy: tuple[str, ...] = (),
):
    """Restore ``(state, step, saved_config)`` from step ``step`` (default: the newest) in
    ``directory``, after verifying its checksums. ``like`` is a pytree with the state's
    structure, shapes and dtypes (arrays or ShapeDtypeStructs). With ``config`` given, the
    saved config must equal it; ``holds`` and ``fix`` word the error when it does not.
    ``legacy``: keys of ``config`` that checkpoints of earlier versions lack; one that lacks
    them is compared without them, with a warning."""
    step = verify_checkpoint(directory, step)
    abstract = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), like)
    try:
        with _manager(directory, create=False) as mngr:
            saved = mngr.restore(step, args=ocp.args.Composite(config=ocp.args.JsonRestore()))
            saved_config = saved["config"]
            if config is not None:
                missing = [k for k in legacy if k in config and k not in saved_config]
                want = {k: v for k, v in config.items() if k not in missing}
                if saved_config != want:
                    raise JaxpixError(
                        f"checkpoint in {str(directory)!r} holds {holds} {saved_config}, "
                        f"not {want}; {fix}"
                    )
                if missing:
                    warnings.warn(
                        f"checkpoint in {str(directory)!r} predates recording "
                        f"{', '.join(missing)}; resuming without checking them",
                        stacklevel=2,
                    )
            out = mngr.restore(
                step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract))
            )
    except JaxpixError:
        raise
    except Exception as e:  # orbax raises many types for damaged files
        raise _unreadable(step, directory, e) from None
    return out["state"], step, saved_config


def restore_raw(
    directory, missing: str = "train one first or give the right directory"
) -> tuple[object, int, dict]:
    """Restore ``(state, step, saved_config)`` from the newest step in ``directory`` as saved
    (nested dicts of arrays), without a target structure, after verifying its checksums
    (``missing``: as for ``verify_checkpoint``)."""
    step = verify_checkpoint(directory, missing=missing)
    try:
        with _manager(directory, create=False) as mngr:
            out = mngr.restore(
                step,
                args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(), config=ocp.args.JsonRestore()
                ),
            )
    except Exception as e:
        raise _unreadable(step, directory, e) from None
    return out["state"], step, out["config"]
