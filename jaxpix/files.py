"""Files written whole or not at all: atomic writes, JSON, figures.

Every output jaxpix writes goes through ``atomic_write`` (a temporary file in the same directory,
renamed onto the target), so a reader or a killed run never leaves a partial file; a command's
directory of reports goes through ``staged_directory``, so its files appear together or not at
all.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import tempfile
import threading
from pathlib import Path

import numpy as np

from jaxpix.errors import JaxpixError


def as_path(what: str, path) -> Path:
    """``path`` (a string or ``os.PathLike``) as a ``Path``, or a one-line ``JaxpixError``
    naming ``what`` was expected (pathlib's own error names no argument)."""
    if not isinstance(path, str | os.PathLike) or path == "":
        raise JaxpixError(f"{what} must be a path (a string or pathlib.Path), got {path!r:.60}")
    return Path(path)


def check_output_file(path: str | os.PathLike) -> Path:
    """``path`` as a file jaxpix may write: its directory exists and it is not a directory.
    Checked for every output of a command before the first is written, so a bad second path
    leaves no first file behind."""
    path = as_path("an output file", path)
    if path.is_dir():
        raise JaxpixError(f"output {str(path)!r} is a directory; give a file path")
    parent = path.parent
    if not parent.is_dir():
        what = "is not a directory" if parent.exists() else "does not exist"
        raise JaxpixError(f"directory {str(parent)!r} of {str(path)!r} {what}; create it first")
    return path


def check_output_dir(path: str | os.PathLike) -> Path:
    """``path`` as a directory jaxpix may write into: a directory, or nothing yet (not a file).
    Checked before a command's work starts, so a bad ``-o`` costs seconds, not a run."""
    path = as_path("an output directory", path)
    if path.exists() and not path.is_dir():
        raise JaxpixError(f"output {str(path)!r} is a file, not a directory; give a directory")
    return path


def check_distinct_outputs(*paths) -> None:
    """Refuse two outputs of one command at the same path (the second would replace the
    first)."""
    seen = {}
    for p in paths:
        if p is None or p == "":
            continue
        key = Path(p).resolve()
        if key in seen:
            raise JaxpixError(
                f"outputs {str(seen[key])!r} and {str(p)!r} are the same file; give each its "
                "own path"
            )
        seen[key] = p


def atomic_write(path: str | os.PathLike, write) -> Path:
    """Call ``write(tmp_path)`` then rename onto ``path``: readers never see a partial file.
    Errors name ``path``, never the temporary file."""
    path = check_output_file(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    except OSError as e:
        raise JaxpixError(f"cannot write {str(path)!r}: {e.strerror or e}") from None
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual permissions
        os.replace(tmp, path)
    except OSError as e:
        raise JaxpixError(f"cannot write {str(path)!r}: {e.strerror or e}") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


@contextlib.contextmanager
def staged_directory(path: str | os.PathLike):
    """Yield a fresh hidden directory beside ``path`` to write a command's outputs into; on
    success they appear in ``path`` together, on any error nothing appears (not even ``path``
    or the parents this made). A new ``path`` is one rename; into an existing one each output
    replaces its namesake (files the run did not write stay) while an exclusive lock on
    ``path`` is held, so concurrent runs into one directory leave one run's whole set, never
    a mix of two. A subdirectory the run writes replaces its namesake whole."""
    given = str(path)
    path = check_output_dir(path).absolute()
    made = [p for p in (path.parent, *path.parent.parents) if not p.exists()]
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # beside a new directory (one rename), inside an existing one (the same file system,
        # and no write access needed above it: `-o .`)
        base = path if path.is_dir() else path.parent
        stage = Path(tempfile.mkdtemp(dir=base, prefix=f".{path.name}.partial-"))
    except OSError as e:
        raise JaxpixError(f"cannot create {given!r}: {e.strerror or e}") from None
    committed = False
    try:
        try:
            yield stage
        except JaxpixError as e:  # name the directory given, not the stage
            raise JaxpixError(str(e).replace(str(stage), given)) from None
        if any(stage.iterdir()):  # a run that wrote nothing makes nothing
            os.chmod(stage, 0o777 & ~_umask())  # mkdtemp makes 0700
            if stage.parent == path:
                _merge(stage, path, given)
            else:
                try:
                    os.rename(stage, path)  # a new directory: all of it at once
                except OSError as e:
                    if not path.is_dir():  # not a concurrent run that made it first
                        raise JaxpixError(f"cannot create {given!r}: {e.strerror or e}") from None
                    _merge(stage, path, given)
            committed = True
    finally:
        shutil.rmtree(stage, ignore_errors=True)
        if not committed:
            for p in made:  # innermost first
                with contextlib.suppress(OSError):
                    p.rmdir()


def _merge(stage: Path, path: Path, given: str) -> None:
    import fcntl  # POSIX; imported here so that importing jaxpix does not need it

    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # concurrent runs commit one after the other
        entries = sorted(stage.iterdir())
        for entry in entries:  # every clash first, so a refused merge moves nothing
            target = path / entry.name
            if target.exists() and target.is_dir() != entry.is_dir():
                kind = "a directory" if target.is_dir() else "a file"
                raise JaxpixError(
                    f"{str(Path(given) / entry.name)!r} is {kind}, where this run writes "
                    f"{'a directory' if entry.is_dir() else 'a file'}; move it or choose another -o"
                )
        with _signals_held():
            for entry in entries:
                target = path / entry.name
                if entry.is_dir() and target.is_dir():
                    old = Path(tempfile.mkdtemp(dir=path, prefix=f".{entry.name}.old-"))
                    os.rename(target, old / entry.name)
                    os.rename(entry, target)
                    shutil.rmtree(old, ignore_errors=True)
                else:
                    os.replace(entry, target)
    except OSError as e:
        raise JaxpixError(f"cannot write into {given!r}: {e.strerror or e}") from None
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


@contextlib.contextmanager
def _signals_held():
    """SIGTERM and Ctrl-C wait until the block is done, then act as they would have: raised
    between two of a merge's moves, they would leave a mix of two runs (or a subdirectory
    moved aside). A mask cannot do it: the process's other threads (XLA's) would take the
    signal. Only the main thread can set handlers; elsewhere the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    held = (signal.SIGTERM, signal.SIGINT)
    previous = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in held}
    try:
        yield
    finally:
        for s, handler in previous.items():  # None: a handler set outside Python
            signal.signal(s, signal.SIG_DFL if handler is None else handler)
        if caught:
            signal.raise_signal(caught[0])


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def json_ready(v):
    """JSON-safe: non-finite floats become None, numpy scalars and arrays become lists (the one
    converter every report uses)."""
    if isinstance(v, dict):
        return {k: json_ready(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [json_ready(x) for x in v]
    if isinstance(v, np.ndarray):
        return json_ready(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def write_json(path: str | os.PathLike, obj, indent: int | None = 1) -> Path:
    """``obj`` through ``json_ready`` as JSON at ``path``, atomically."""
    return write_text(path, json.dumps(json_ready(obj), indent=indent))


def figure(*args, figsize=None, **kw):
    """``(fig, axes)`` like ``pyplot.subplots``, without pyplot: no GUI backend is chosen and
    no global state changes, so importing jaxpix never alters a user's matplotlib session; the
    figure is freed when dropped."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*args, **kw)


def cell_extent(x_range, nx: int, y_range, ny: int) -> tuple[float, float, float, float]:
    """``imshow``'s extent for an (nx, ny) grid whose points run from ``x_range[0]`` to
    ``x_range[1]`` (and likewise y): each cell centred on its point, not the end points on
    the image's edges (half a cell off)."""

    def edges(lo, hi, n):
        half = (hi - lo) / (n - 1) / 2 if n > 1 else 0.5
        return lo - half, hi + half

    return (*edges(*x_range, nx), *edges(*y_range, ny))


def save_figure(path: str | os.PathLike, fig, dpi: int = 100) -> Path:
    """``fig`` as a PNG at ``path``, written atomically."""
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=dpi))
