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
