"""The synthesizer's training set, rendered with the paper's protocol (Appendix B).

For every group (street, leader colour, camera position): references at each s̄ (the paper:
10, 20 and 30 m) and observations at spacings from 5.5 m to 40 m every metre; every
(reference, observation) pair of a group is one 3-tuple (s̄, image at s̄, image at s). The
paper recorded each street from one stopped follower; ``positions`` adds camera positions
along the street to cover the moving background the closed loop sees. Images are rendered
with vmap, one call per street; the set is a deterministic function of its config.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float, Int

from jaxpix.camera import Camera
from jaxpix.errors import JaxpixError
from jaxpix.renderer import render
from jaxpix.scene import TRAIN_COLOURS, TRAIN_STREETS, get_leader, get_street, stack


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """What to render. ``positions``: camera positions (m) along each street; with
    ``n_random_positions > 0`` that many more are drawn uniformly in [0, 500) m from ``seed``."""

    streets: tuple = TRAIN_STREETS
    colours: tuple = TRAIN_COLOURS
    sbars: tuple = (10.0, 20.0, 30.0)
    s_first: float = 5.5
    s_last: float = 40.0
    s_step: float = 1.0
    positions: tuple = (0.0,)
    n_random_positions: int = 0
    size: int = 64
    seed: int = 0

    def __post_init__(self):
        if not self.streets or not self.colours or not self.sbars:
            raise JaxpixError("a data set needs at least one street, colour and sbar")
        if not (0 < self.s_first <= self.s_last and self.s_step > 0):
            raise JaxpixError(
                f"spacings must satisfy 0 < s_first <= s_last and s_step > 0, got "
                f"{self.s_first}, {self.s_last}, {self.s_step}"
            )
        if min(self.sbars) <= 0:
            raise JaxpixError(f"sbars must be > 0 metres, got {self.sbars}")

    def n_tuples(self) -> int:
        """The number of (observation, reference) tuples ``make_dataset`` renders for this
        config (streets x colours x positions x s̄ x spacings), without rendering them."""
        return (len(self.streets) * len(self.colours) * len(self.all_positions())
                * len(self.sbars) * len(self.spacings()))  # fmt: skip

    def spacings(self) -> np.ndarray:
        n = int(np.floor((self.s_last - self.s_first) / self.s_step + 1e-9)) + 1
        return self.s_first + self.s_step * np.arange(n)

    def all_positions(self) -> np.ndarray:
        rng = np.random.default_rng(self.seed)
        extra = rng.uniform(0.0, 500.0, self.n_random_positions)
        return np.concatenate([np.asarray(self.positions, float), extra])


@struct.dataclass
class Dataset:
    """Images stored once, tuples as indices. ``references (R, S, S, 3)``,
    ``observations (M, S, S, 3)``; tuple k is (``sbar[k]``, ``references[ref[k]]``,
    ``observations[obs[k]]``) at spacing ``spacing[k]``; ``group[k]`` numbers its (street,
    colour, position)."""

    references: Float[Array, "R S S 3"]
    observations: Float[Array, "M S S 3"]
    ref: Int[Array, " N"]
    obs: Int[Array, " N"]
    sbar: Float[Array, " N"]
    spacing: Float[Array, " N"]
    group: Int[Array, " N"]

    def __len__(self) -> int:
        return int(self.ref.shape[0])

    def batch(self, idx):
        """(sbar, observation image, reference image) for tuple indices ``idx``."""
        return self.sbar[idx], self.observations[self.obs[idx]], self.references[self.ref[idx]]


def make_dataset(config: DataConfig | None = None) -> Dataset:
    """Render the data set for ``config`` (default: the paper's protocol at 64 x 64)."""
    config = DataConfig() if config is None else config
    camera = Camera(width=config.size, height=config.size)
    spacings = config.spacings()
    positions = config.all_positions()
    sbars = np.asarray(config.sbars, float)
    leaders = stack([get_leader(c) for c in config.colours])
    n_c, n_p, n_s, n_b = len(config.colours), len(positions), len(spacings), len(sbars)

    # one vmapped render per street over colours x positions x spacings
    def views(street, dists):
        def one(leader, position):
            return jax.vmap(lambda s: render(camera, street, leader, s, position))(dists)

        return jax.vmap(lambda ld: jax.vmap(lambda p: one(ld, p))(jnp.asarray(positions)))(leaders)

    views = jax.jit(views)
    refs, obss = [], []
    for name in config.streets:
        street = get_street(name)
        obss.append(np.asarray(views(street, jnp.asarray(spacings))))  # (C, P, S, H, W, 3)
        refs.append(np.asarray(views(street, jnp.asarray(sbars))))  # (C, P, B, H, W, 3)
    obs_img = np.stack(obss).reshape(-1, config.size, config.size, 3)
    ref_img = np.stack(refs).reshape(-1, config.size, config.size, 3)
    g, b, s = np.meshgrid(
        np.arange(len(config.streets) * n_c * n_p), np.arange(n_b), np.arange(n_s), indexing="ij"
    )
    g, b, s = g.ravel(), b.ravel(), s.ravel()
    return Dataset(
        references=jnp.asarray(ref_img),
        observations=jnp.asarray(obs_img),
        ref=jnp.asarray(g * n_b + b, jnp.int32),
        obs=jnp.asarray(g * n_s + s, jnp.int32),
        sbar=jnp.asarray(sbars[b], jnp.float32),
        spacing=jnp.asarray(spacings[s], jnp.float32),
        group=jnp.asarray(g, jnp.int32),
    )


# ---------------------------------------------------------------------------------------------
# Freshly rendered batches (the control-aware objective's data)


@dataclasses.dataclass(frozen=True)
class StreamConfig:
    """What a freshly rendered training batch draws from, per sample (static, hashable).

    ``streets``: named training streets; ``extra_streets``: that many more random streets of
    the *training* styles (seeds from ``street_seed``), so the held-out styles stay unseen.
    Spacing s log-uniform in ``s_range`` (m, out to the spacings the closed loop visits),
    s̄ uniform in ``sbar_range`` (m), camera position uniform in ``position_range`` (m).
    Leader colour: with probability ``p_train_colour`` one of the paper's two (red, blue),
    else a random hue with saturation >= ``min_saturation`` and value in ``value_range``, so
    the achromatic held-out colours (white, black) are never drawn. ``photometric``: every
    image of a sample times one random per-channel factor in [1 - p, 1 + p] (clipped to 1).
    ``near_fraction`` of the samples instead take s uniform within ``near_width`` m of their
    s̄ (at least ``s_range[0]``), where the loop's equilibrium is decided."""

    streets: tuple = TRAIN_STREETS
    extra_streets: int = 60
    street_seed: int = 1000
    s_range: tuple = (4.0, 80.0)
    sbar_range: tuple = (8.0, 32.0)
    position_range: tuple = (0.0, 500.0)
    p_train_colour: float = 0.5
    min_saturation: float = 0.35
    value_range: tuple = (0.2, 0.95)
    photometric: float = 0.15
    near_fraction: float = 0.0
    near_width: float = 6.0
    size: int = 64

    def __post_init__(self):
        lo, hi = self.s_range
        if not 0 < lo < hi:
            raise JaxpixError(f"s_range must satisfy 0 < lo < hi metres, got {self.s_range}")
        if not 0 < self.sbar_range[0] <= self.sbar_range[1]:
            raise JaxpixError(f"sbar_range must be positive metres, got {self.sbar_range}")
        if not 0 <= self.p_train_colour <= 1 or not 0 <= self.photometric < 1:
            raise JaxpixError("p_train_colour must lie in [0, 1] and photometric in [0, 1)")
        if not 0 <= self.near_fraction <= 1 or not self.near_width > 0:
            raise JaxpixError("near_fraction must lie in [0, 1] and near_width be > 0 m")

    def street_pool(self):
        """The streets a batch draws from, stacked: the named ones, then the random ones."""
        from jaxpix.scene import STREETS, make_street

        styles = [STREETS[n][0] for n in self.streets]
        extra = [
            make_street(self.street_seed + i, styles[i % len(styles)])
            for i in range(self.extra_streets)
        ]
        return stack([get_street(n) for n in self.streets] + extra)


@struct.dataclass
class ViewBatch:
    """One rendered batch: camera frames ``y``, true references ``ybar`` at ``sbar`` and the
    car-free backgrounds ``y0``, all (N, S, S, 3) in [0, 1]; ``spacing`` and ``sbar`` (N,) m."""

    y: Float[Array, "N S S 3"]
    ybar: Float[Array, "N S S 3"]
    y0: Float[Array, "N S S 3"]
    spacing: Float[Array, " N"]
    sbar: Float[Array, " N"]


def _hsv_to_rgb(h, s, v):
    k = jnp.mod(jnp.array([5.0, 3.0, 1.0]) + h * 6.0, 6.0)
    return v - v * s * jnp.clip(jnp.minimum(k, 4.0 - k), 0.0, 1.0)


def sample_colours(key, config: StreamConfig, n: int) -> Float[Array, "N 3"]:
    """``n`` leader body colours (RGB in [0, 1]) drawn as ``config`` says (jittable)."""
    from jaxpix.scene import LEADER_COLOURS

    k_pick, k_hsv, k_use = jax.random.split(key, 3)
    paper = jnp.asarray([LEADER_COLOURS[c] for c in TRAIN_COLOURS], jnp.float32)
    pick = paper[jax.random.randint(k_pick, (n,), 0, len(TRAIN_COLOURS))]
    hsv = jax.random.uniform(k_hsv, (n, 3))
    lo_v, hi_v = config.value_range
    random = jax.vmap(_hsv_to_rgb)(
        hsv[:, 0],
        config.min_saturation + (1 - config.min_saturation) * hsv[:, 1],
        lo_v + (hi_v - lo_v) * hsv[:, 2],
    )
    use_paper = jax.random.uniform(k_use, (n, 1)) < config.p_train_colour
    return jnp.where(use_paper, pick, random)


def sample_views(key, config: StreamConfig, pool, n: int) -> ViewBatch:
    """Render ``n`` random training samples (jittable; ``pool`` from ``config.street_pool()``).
    Every sample is one street, leader colour, camera position, spacing and s̄."""
    from jaxpix.renderer import draw_leader, render_background
    from jaxpix.scene import Leader

    camera = Camera(width=config.size, height=config.size)
    n_pool = jax.tree_util.tree_leaves(pool)[0].shape[0]
    keys = jax.random.split(key, 9)
    street_idx = jax.random.randint(keys[0], (n,), 0, n_pool)
    lo_s = config.s_range[0]
    lo, hi = np.log(lo_s), np.log(config.s_range[1])
    spacing = jnp.exp(jax.random.uniform(keys[1], (n,), minval=lo, maxval=hi))
    sbar = jax.random.uniform(keys[2], (n,), minval=config.sbar_range[0],
                              maxval=config.sbar_range[1])  # fmt: skip
    position = jax.random.uniform(keys[3], (n,), minval=config.position_range[0],
                                  maxval=config.position_range[1])  # fmt: skip
    colour = sample_colours(keys[4], config, n)
    if config.near_fraction > 0:
        w = config.near_width
        near = jnp.maximum(sbar + jax.random.uniform(keys[5], (n,), minval=-w, maxval=w), lo_s)
        spacing = jnp.where(jax.random.uniform(keys[6], (n,)) < config.near_fraction,
                            near, spacing)  # fmt: skip
    p = config.photometric
    jitter = jax.random.uniform(keys[7], (n, 1, 1, 3), minval=1 - p, maxval=1 + p)

    def one(i, colour, s, sb, pos):
        street = jax.tree_util.tree_map(lambda a: a[i], pool)
        leader = Leader(colour=colour)
        y0 = render_background(camera, street, pos)
        y = draw_leader(camera, leader, s, y0)[0]
        ybar = draw_leader(camera, leader, sb, y0)[0]
        return y, ybar, y0

    y, ybar, y0 = jax.vmap(one)(street_idx, colour, spacing, sbar, position)
    y, ybar, y0 = (jnp.clip(a * jitter, 0.0, 1.0) for a in (y, ybar, y0))
    return ViewBatch(y, ybar, y0, spacing, sbar)
