"""Files written whole or not at all: atomic writes, JSON, figures.

Every output jaxpix writes goes through ``atomic_write`` (a temporary file in the same directory,
renamed onto the target), so a reader or a killed run never leaves a partial file.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from jaxpix.errors import JaxpixError


def atomic_write(path: str | os.PathLike, write) -> Path:
    """Call ``write(tmp_path)`` then rename onto ``path``: readers never see a partial file."""
    path = Path(path)
    if path.parent and not path.parent.exists():
        raise JaxpixError(f"directory {str(path.parent)!r} does not exist; create it first")
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual permissions
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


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


def save_figure(path: str | os.PathLike, fig, dpi: int = 100) -> Path:
    """``fig`` as a PNG at ``path``, written atomically."""
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=dpi))
