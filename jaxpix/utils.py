"""Small generic helpers: stacking pytrees, roots of sampled functions."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxpix.errors import JaxpixError


def stack(items):
    """Stack pytrees (streets, leaders, cameras of one size) along a new leading axis."""
    items = list(items)
    if not items:
        raise JaxpixError("nothing to stack; give at least one street or leader")
    kinds = {type(item).__name__ for item in items}
    if len(kinds) > 1:
        raise JaxpixError(f"stack needs items of one kind, got {', '.join(sorted(kinds))}")
    try:
        return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *items)
    except (TypeError, ValueError) as err:  # leaves of other shapes, cameras of other sizes
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise JaxpixError(
            f"stack needs items of one structure and shape ({first}); "
            "give items whose static settings (a camera's size, a plant's feedforward) agree and "
            "whose leaves have one shape"
        ) from None


def nearest_root(grid, values, target: float) -> float | None:
    """The root of a sampled function nearest ``target``: grid points where ``values`` is
    exactly 0 and linear interpolation across sign changes; None if there is none."""
    grid, r = np.asarray(grid, float), np.asarray(values, float)
    roots = list(grid[r == 0])
    change = np.nonzero(r[:-1] * r[1:] < 0)[0]
    roots += list(
        grid[change] - r[change] * (grid[change + 1] - grid[change]) / (r[change + 1] - r[change])
    )
    if not roots:
        return None
    return float(min(roots, key=lambda root: abs(root - target)))
