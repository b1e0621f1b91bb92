"""Closed-loop performance figures and batched sweeps over initial conditions.

``summarize`` turns one trajectory into the numbers a control engineer reads (steady-state
error, overshoot, settling time, empirical ultimate bound); ``sweep`` runs a grid of initial
conditions as one vmapped, jitted program sharded over every device (``jax.devices()``), in
chunks with a progress bar.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from jaxtyping import Array, Bool, Float
from tqdm.auto import tqdm

from jaxpix.closedloop import SimConfig, Trajectory, check_inputs, simulate
from jaxpix.dynamics import CarFollowing, InitialState, check_initial
from jaxpix.errors import JaxpixError, check_finite, check_range, concrete, real
from jaxpix.utils import nearest_root  # noqa: F401 (re-exported: its home was here)


@struct.dataclass
class Summary:
    """Figures of one run (metres and seconds). ``settling_time_s`` is ``inf`` when the spacing
    never stays within ``band`` of its final value; the tail is the last ``tail`` fraction of the
    horizon."""

    steady_state_error_m: Float[Array, ""]  # mean spacing over the tail minus sbar
    overshoot_m: Float[Array, ""]  # excursion past sbar, away from the start
    settling_time_s: Float[Array, ""]
    ultimate_bound_m: Float[Array, ""]  # sup |x2| over the tail
    ultimate_bound_state: Float[Array, ""]  # sup ||(x2, x3)|| over the tail
    min_spacing_m: Float[Array, ""]  # the closest the follower came, over the whole run
    collided: Bool[Array, ""]
    t_collision: Float[Array, ""]
    # False when the state left the floats (a NaN or inf): the other figures are meaningless,
    # and a NaN spacing would otherwise read as "no collision"
    finite: Bool[Array, ""]


def check_summary_settings(tail: float, band: float) -> None:
    """``tail``: the fraction of the horizon the steady state is taken over, in (0, 1];
    ``band``: the settling band in metres, > 0."""
    real = lambda v: isinstance(v, numbers.Real) and not isinstance(v, bool)  # noqa: E731
    if not (real(tail) and 0 < tail <= 1):
        raise JaxpixError(f"tail must be a fraction of the horizon in (0, 1], got {tail!r}")
    if not (real(band) and math.isfinite(band) and band > 0):
        raise JaxpixError(f"band must be a settling band > 0 metres, got {band!r}")


def summarize(traj: Trajectory, sbar, *, tail: float = 0.25, band: float = 0.5) -> Summary:
    """Figures of a trajectory (jittable and vmappable; ``tail`` and ``band`` static)."""
    if not isinstance(traj, Trajectory):
        raise JaxpixError(
            f"summarize needs a jaxpix.Trajectory, got {type(traj).__name__}; "
            "pass what simulate returns"
        )
    check_range("sbar", sbar, 0.0, lo_open=True, fix="give the desired spacing in metres")
    check_summary_settings(tail, band)
    n = traj.t.shape[-1]
    k0 = min(n - 1, int(math.floor((1.0 - tail) * (n - 1))))
    s, x2, x3 = traj.spacing, traj.x[..., 1], traj.x[..., 2]
    final = jnp.mean(s[k0:])
    start = s[0]
    past = jnp.where(start < sbar, s - sbar, jnp.where(start > sbar, sbar - s, jnp.abs(s - sbar)))
    outside = jnp.abs(s - final) > band
    # last frame outside the band; settled from the next frame on
    last_out = jnp.max(jnp.where(outside, jnp.arange(n), -1))
    settle = jnp.where(last_out < n - 1, traj.t[jnp.minimum(last_out + 1, n - 1)], jnp.inf)
    settle = jnp.where(traj.collided, jnp.inf, settle)
    return Summary(
        steady_state_error_m=final - sbar,
        overshoot_m=jnp.maximum(jnp.max(past), 0.0),
        settling_time_s=settle,
        ultimate_bound_m=jnp.max(jnp.abs(x2[k0:])),
        ultimate_bound_state=jnp.max(jnp.sqrt(x2[k0:] ** 2 + x3[k0:] ** 2)),
        min_spacing_m=jnp.min(s),
        collided=traj.collided,
        t_collision=traj.t_collision,
        finite=jnp.all(jnp.isfinite(traj.x)),
    )


def summary_dict(summary: Summary) -> dict:
    """JSON-ready: floats, with ``None`` for infinities (no settling, no collision)."""
    out = {}
    for name in (f.name for f in dataclasses.fields(summary)):
        v = np.asarray(getattr(summary, name))
        out[name] = v.tolist() if v.dtype == bool else np.where(np.isfinite(v), v, None).tolist()
    return out


def initial_grid(dynamics, x2_range, x3_range, grid=(21, 21), x1=0.0, position=0.0) -> InitialState:
    """Physical initial conditions (a batch of ``N = n2 * n3``) on a grid of ``dynamics``'s
    error coordinates: x2 = s̄ - s (m) over ``x2_range``, x3 = v̄ - v2 (m/s) over
    ``x3_range``, the leader at v̄ - ``x1``; x2 varies slowest. The result is physical, so a
    sweep under other dynamics starts from the same spacings and speeds, not shifted ones."""
    if not isinstance(dynamics, CarFollowing):
        raise JaxpixError(
            f"dynamics must be a jaxpix.CarFollowing, got {type(dynamics).__name__}; "
            "build one with jaxpix.plant('road')"
        )
    if not (
        isinstance(grid, tuple | list)
        and len(grid) == 2
        and all(isinstance(n, numbers.Integral) and not isinstance(n, bool) for n in grid)
    ):
        raise JaxpixError(f"grid must be two whole numbers (n2, n3), got {grid!r}")
    n2, n3 = grid
    if n2 < 1 or n3 < 1:
        raise JaxpixError(f"grid must be at least 1x1, got {n2}x{n3}")
    for name, r in (("x2", x2_range), ("x3", x3_range)):
        if (
            not isinstance(r, tuple | list | np.ndarray)
            or len(r) != 2
            or not all(concrete(v) is not None and np.shape(v) == () for v in r)
            or not all(math.isfinite(v) for v in r)
        ):
            raise JaxpixError(f"{name} range must be two finite numbers, got {r!r}")
    check_finite("x1", x1, "give the leader's speed below v̄ in m/s")
    check_finite("position", position, "give the follower's start along the street in metres")
    g2, g3 = np.meshgrid(np.linspace(*x2_range, n2), np.linspace(*x3_range, n3), indexing="ij")
    sbar = real("the plant's sbar", dynamics.sbar, "initial_grid takes one plant")
    vbar = real("the plant's vbar", dynamics.vbar, "initial_grid takes one plant")
    spacing = sbar - g2.ravel()
    if (spacing <= 0).any():
        raise JaxpixError(
            f"x2 range {tuple(x2_range)} reaches spacings <= 0 at sbar = {sbar:g} m; keep x2 < sbar"
        )
    return InitialState(spacing, vbar - x1, vbar - g3.ravel(), position).broadcast()


def _as_rows(inits: InitialState) -> np.ndarray:
    """(N, 4) physical rows (spacing, leader speed, follower speed, position)."""
    b = check_initial(inits).broadcast()
    rows = np.stack([np.asarray(v, np.float32) for v in b._values()], axis=-1)
    if rows.ndim == 2 and rows.shape[0] == 0:
        raise JaxpixError("a sweep needs at least one initial state, got an empty batch")
    if rows.ndim != 2:
        raise JaxpixError(
            "a sweep needs a batch of initial states (leaves of shape (N,)), got leaves of shape "
            f"{rows.shape[:-1]}; build it with initial_grid or InitialState(spacing=array, ...)"
        )
    return rows


@functools.partial(jax.jit, static_argnames=("config", "tail", "band"))
def _sweep_batch(scene, dynamics, controller, reference, rows, *, config, tail, band):
    # module level, so every sweep call with the same shapes and settings shares one
    # compilation (the batch arrives sharded over the devices; jit follows its sharding)
    def one(row):
        init = InitialState(*row)
        traj = simulate(scene, dynamics, controller, init, reference=reference, config=config)
        return summarize(traj, dynamics.sbar, tail=tail, band=band)

    return jax.vmap(one)(rows)


def sweep(
    scene,
    dynamics,
    controller,
    inits: InitialState,
    *,
    reference=None,
    config: SimConfig | None = None,
    chunk: int = 64,
    tail: float = 0.25,
    band: float = 0.5,
    progress: bool = True,
) -> Summary:
    """Summaries of closed-loop runs from each of the ``N`` physical initial states ``inits``
    (``initial_grid``), batched with vmap and sharded over all devices along the batch. Runs
    whose states became non-finite are flagged (``Summary.finite``) and warned about.
    ``chunk`` runs per device per call (the progress bar advances per call); N need not divide
    by the device count (the last call is padded)."""
    config = SimConfig() if config is None else config
    check_summary_settings(tail, band)
    if isinstance(chunk, bool) or not (isinstance(chunk, numbers.Integral) and chunk >= 1):
        raise JaxpixError(f"chunk must be an integer >= 1 runs per device, got {chunk!r}")
    chunk = int(chunk)
    rows = _as_rows(inits)
    devices = jax.devices()
    mesh = Mesh(np.asarray(devices), ("ic",))
    sharding = NamedSharding(mesh, PartitionSpec("ic"))
    # a small batch is not padded up to a whole chunk
    per_call = min(chunk, -(-len(rows) // len(devices))) * len(devices)

    run = functools.partial(_sweep_batch, scene, dynamics, controller, reference, config=config,
                            tail=tail, band=band)  # fmt: skip
    # validate on concrete values, before tracing (tracers skip the checks)
    check_inputs(scene, dynamics, controller, InitialState(*rows.T), config, reference)
    n = rows.shape[0]
    index, pieces, treedef = [], [], None
    bar = tqdm(total=n, desc="sweep", unit="run", disable=not progress)
    for start in range(0, n, per_call):
        part = rows[start : start + per_call]
        pad = per_call - part.shape[0]
        if pad:
            part = np.concatenate([part, np.repeat(part[-1:], pad, axis=0)])
        arr = jax.make_array_from_callback(part.shape, sharding, lambda idx, a=part: a[idx])
        leaves, treedef = jax.tree_util.tree_flatten(run(arr))
        # this process's share: the shards on its own devices, with their global run indices
        i, values = _local_share(leaves)
        index.append(i + start)
        pieces.append(values)
        bar.update(per_call - pad)
    bar.close()
    index = np.concatenate(index)
    values = [np.concatenate(v) for v in zip(*pieces, strict=True)]
    if jax.process_count() > 1:  # every process's share, gathered once
        from jax.experimental import multihost_utils

        index, values = multihost_utils.process_allgather((index, values))
        index, values = index.reshape(-1), [v.reshape(-1, *v.shape[2:]) for v in values]
    keep = index < n  # the padding of the last call
    order = np.argsort(index[keep], kind="stable")
    if not np.array_equal(index[keep][order], np.arange(n)):
        raise JaxpixError("the processes' shares of the sweep do not cover its runs exactly once")
    summary = jax.tree_util.tree_unflatten(treedef, [v[keep][order] for v in values])
    bad = int(np.sum(~np.asarray(summary.finite)))
    if bad:
        warnings.warn(
            f"{bad} of {n} sweep runs left the floats (NaN or inf states; Summary.finite is "
            "False for them): their figures are meaningless; check the gain, solver and substeps",
            RuntimeWarning,
            stacklevel=2,
        )
    return summary


def _local_share(leaves) -> tuple[np.ndarray, list[np.ndarray]]:
    """(global indices, values per leaf) of the batch rows held by this process's devices."""
    shards = [sorted((s for s in leaf.addressable_shards if s.replica_id == 0),
                     key=lambda s: s.index[0].start or 0) for leaf in leaves]  # fmt: skip
    index = np.concatenate(
        [np.arange(s.data.shape[0]) + (s.index[0].start or 0) for s in shards[0]]
    )
    return index, [np.concatenate([np.asarray(s.data) for s in ss]) for ss in shards]
