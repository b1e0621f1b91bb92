"""The shipped synthesizer checkpoint, and loading any trained one as a ``Synthesizer``.

A training directory (``jaxpix train -o DIR``) holds parameters, optimizer state and step;
``export_synthesizer`` keeps only the parameters (a third of the size) and the network config,
as an orbax checkpoint. The default one ships inside the package (``jaxpix/assets``) and
``load_synthesizer()`` loads it; ``load_synthesizer(DIR)`` loads either kind of directory.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxpix.checkpoints import restore_raw, save_checkpoint
from jaxpix.errors import JaxpixError
from jaxpix.files import as_path, check_output_dir
from jaxpix.synthesizer import FlowNet, SamplerGrid, SynthConfig, Synthesizer

DEFAULT_CHECKPOINT = Path(__file__).parent / "assets" / "synth-default"


def _synth_config(meta: dict, directory) -> SynthConfig:
    try:
        return SynthConfig(
            size=int(meta["size"]),
            width_mult=float(meta["width_mult"]),
            name=str(meta.get("name", "custom")),
            grid=meta.get("grid", SamplerGrid.PIXEL_CENTRES),
            max_width=None if meta.get("max_width") is None else int(meta["max_width"]),
            flow_deadzone=float(meta.get("flow_deadzone", 0.0)),
            skips=meta.get("skips", False),  # checked by SynthConfig: a bool only
        )
    except (KeyError, TypeError, ValueError, JaxpixError):
        raise JaxpixError(
            f"checkpoint in {str(directory)!r} has config {meta}, not a synthesizer's; "
            "give a directory written by `jaxpix train` or `export_synthesizer`"
        ) from None


def _stamp(directory: str) -> tuple:
    """What a cached load stays valid for: every file's name, size and modification time, so a
    retrained or re-exported checkpoint in the same directory is loaded afresh."""
    root = Path(directory)
    if not root.is_dir():
        return ()
    files = sorted(p for p in root.rglob("*") if p.is_file())
    return tuple((str(p.relative_to(root)), p.stat().st_size, p.stat().st_mtime_ns) for p in files)


def _load(directory: str) -> tuple[Synthesizer, int, dict]:
    return _load_cached(directory, _stamp(directory))


@functools.lru_cache(maxsize=8)
def _load_cached(directory: str, stamp: tuple) -> tuple[Synthesizer, int, dict]:
    state, step, meta = restore_raw(directory)
    config = _synth_config(meta, directory)
    params = state if meta.get("kind") == "params" else state.get("params")
    x = jnp.zeros((1, config.size, config.size, 3))
    like = jax.eval_shape(FlowNet(config).init, jax.random.key(0), x, jnp.zeros((1,)))
    try:
        params = jax.tree_util.tree_map(lambda a, b: jnp.asarray(b, a.dtype), like, params)
        ok = all(
            a.shape == b.shape
            for a, b in zip(jax.tree.leaves(like), jax.tree.leaves(params), strict=True)
        )
    except (ValueError, TypeError, AttributeError):
        ok = False
    if not ok:
        raise JaxpixError(
            f"parameters in {str(directory)!r} do not fit the network of config {meta}; "
            "the checkpoint is damaged or from another version"
        )
    return Synthesizer(config, params), step, meta


def _checkpoint_path(directory) -> Path:
    if directory is None:
        return DEFAULT_CHECKPOINT
    if isinstance(directory, Synthesizer):
        raise JaxpixError(
            "give a checkpoint directory, not a Synthesizer (it is already loaded: use it as it "
            "is, e.g. LearnedReference(synth))"
        )
    return as_path("a synthesizer checkpoint", directory)


def load_synthesizer(directory=None) -> Synthesizer:
    """The synthesizer in ``directory`` (an exported or a training checkpoint), or the shipped
    default when ``directory`` is None. Cached while the directory's files are unchanged:
    loading twice returns the same object, loading after a retrain the new parameters."""
    return _load(str(_checkpoint_path(directory).absolute()))[0]


def checkpoint_info(directory=None) -> dict:
    """The saved config (and training description) of a synthesizer checkpoint."""
    _, step, meta = _load(str(_checkpoint_path(directory).absolute()))
    return {**meta, "step": step}


def export_synthesizer(train_dir, out_dir, *, data: dict | None = None) -> Path:
    """Write the parameters of the newest checkpoint in ``train_dir`` (with its config and,
    optionally, a description of its training data) to ``out_dir`` as a params-only
    checkpoint."""
    as_path("the output directory", out_dir)
    train_dir = as_path("the checkpoint exported", train_dir)
    if _checkpoint_path(train_dir).resolve() == Path(out_dir).resolve():
        raise JaxpixError(f"the output {str(out_dir)!r} is the checkpoint exported; give another "
                          "directory")  # fmt: skip
    check_output_dir(out_dir)
    synth, step, meta = _load(str(Path(train_dir).absolute()))
    out_meta = {**meta, "kind": "params", "trained_steps": step}
    if data is not None:
        out_meta["data"] = data
    save_checkpoint(out_dir, step, synth.params, out_meta, max_to_keep=1, replace=True)
    return Path(out_dir)


def _directories(directories) -> list[Path]:
    if isinstance(directories, str | Path):
        raise JaxpixError(f"give a list of checkpoint directories, got one: {str(directories)!r}")
    try:
        return [_checkpoint_path(d) for d in directories]
    except TypeError:  # not iterable
        raise JaxpixError(f"give a list of checkpoint directories, got {directories!r}") from None


def average_synthesizers(directories, weights=None) -> Synthesizer:
    """The weight average of trained synthesizers of one architecture (a model soup, or SWA
    over one run's kept checkpoints): every parameter the ``weights``-weighted mean of the
    networks' (uniform when None; weights > 0, normalised to sum 1), accumulated in float64;
    the network config, its name included, is the first's. Averaging is only meaningful
    for networks fine-tuned from a common start, where the loss between them stays low;
    nothing here checks that."""
    dirs = _directories(directories)
    if len(dirs) < 2:
        raise JaxpixError(f"averaging needs at least two checkpoints, got {len(dirs)}")
    seen = {}
    for d in dirs:
        if d.resolve() in seen:
            raise JaxpixError(
                f"{str(d)!r} and {str(seen[d.resolve()])!r} are the same checkpoint; give each "
                "once, and weigh one more with weights (--weights)"
            )
        seen[d.resolve()] = d
    w = _weights(len(dirs), weights)
    synths = [load_synthesizer(d) for d in dirs]
    arch = lambda c: dataclasses.replace(c, name="")  # noqa: E731 (the name is a label)
    for d, s in zip(dirs[1:], synths[1:], strict=True):
        if arch(s.config) != arch(synths[0].config):
            raise JaxpixError(
                f"{str(d)!r} has network config {s.config}, {str(dirs[0])!r} has "
                f"{synths[0].config}; average checkpoints of one architecture"
            )

    def mean(*leaves):
        acc = sum(wi * np.asarray(a, np.float64) for wi, a in zip(w, leaves, strict=True))
        return jnp.asarray(acc, leaves[0].dtype)

    params = jax.tree.map(mean, *[s.params for s in synths])
    return synths[0].replace(params=params)


def _weights(n: int, weights) -> np.ndarray:
    """``weights`` (or uniform) normalised to sum 1; a one-line error unless n finite > 0."""
    try:
        w = np.ones(n) if weights is None else np.asarray(weights, float)
    except (TypeError, ValueError):
        w = np.full(0, np.nan)
    if w.shape != (n,) or not np.all(np.isfinite(w) & (w > 0)):
        raise JaxpixError(f"weights must be {n} finite numbers > 0, one per checkpoint; got "
                          f"{weights}")  # fmt: skip
    w = w / w.max()  # no overflow in the sum
    return w / w.sum()


def export_average(directories, out_dir, weights=None) -> Path:
    """``average_synthesizers(directories, weights)`` written to ``out_dir`` as a params-only
    checkpoint (an export there is replaced, as by ``export_synthesizer``), its config
    recording each source (path, step) and weight, and the sources' training stream where
    they share one (what the analyses read the trained s̄ range from)."""
    dirs = [d.resolve() for d in _directories(directories)]
    out = as_path(
        "the output directory", out_dir
    ).resolve()  # resolved: a path through .. or a link is still the same
    if out in dirs:
        raise JaxpixError(f"the output {str(out)!r} is one of the checkpoints averaged; give "
                          "another directory")  # fmt: skip
    check_output_dir(out_dir)
    synth = average_synthesizers(dirs, weights)  # checks the weights and the architectures
    w = _weights(len(dirs), weights)
    loaded = [_load(str(d)) for d in dirs]
    keep = synth.config.to_meta()  # the averaged network's own config, every option kept
    sources = [{"path": str(d), "step": step, "weight": float(wi)}
               for d, (_, step, _), wi in zip(dirs, loaded, w, strict=True)]  # fmt: skip
    out_meta = {**keep, "kind": "params", "average": sources}
    streams = [m.get("stream") for _, _, m in loaded]
    if streams[0] is not None and all(st == streams[0] for st in streams):
        out_meta["stream"] = streams[0]
    save_checkpoint(out, 0, synth.params, out_meta, max_to_keep=1, replace=True)
    return out
