"""Parametrizations of the pixel gain K, for tuning by gradient (issue 6).

Each is a pytree whose leaves are the tuned parameters and whose ``controller(camera, kind)``
builds the ``PixelController`` it stands for (same gain convention: throttle per unit mean
pixel error, ``u = force_max mean(K e)``):

* ``ScalarGain``: ``K = k 1``, the paper's form (1 parameter);
* ``PixelMapGain``: a free (H, W, 3) map (3 H W parameters);
* ``SmoothGain``: ``K[i, j, c] = k (1 + sum_pq w_pq cos(p pi r_i) cos(q pi c_j)) g_c`` with a few
  cosine modes over rows and columns and a per-channel factor g (``modes^2 + 4`` parameters):
  a map that cannot memorise single pixels, so it has less to overfit;
* ``PDGain``: a scalar proportional gain plus ``kd`` on the frame-to-frame change of the error
  image, ``u = force_max mean(kp e + kd (e_k - e_{k-1}) fps)``: the paper's "loop on the speed"
  with the one frame of memory the sampled loop carries (``kd`` in throttle seconds).

``GAIN_KINDS`` names them for the CLI; ``save_gain`` / ``load_gain`` store one with orbax.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float

from jaxpix.camera import Camera
from jaxpix.control import PAPER_GAIN, PixelController
from jaxpix.errors import JaxpixError

GAIN_KINDS = ("scalar", "pixelmap", "smooth", "pd")


@struct.dataclass
class ScalarGain:
    k: Float[Array, ""] = PAPER_GAIN

    def gain_map(self, camera: Camera):
        return jnp.asarray(self.k)

    def controller(self, camera: Camera, kind: str = "generalized") -> PixelController:
        return PixelController(self.gain_map(camera), kind)


@struct.dataclass
class PixelMapGain:
    k: Float[Array, "H W 3"]

    @classmethod
    def constant(cls, camera: Camera, k: float = PAPER_GAIN) -> PixelMapGain:
        return cls(jnp.full(camera.shape, k, jnp.float32))

    def gain_map(self, camera: Camera):
        return self.k

    def controller(self, camera: Camera, kind: str = "generalized") -> PixelController:
        return PixelController(self.k, kind)


@struct.dataclass
class SmoothGain:
    k: Float[Array, ""]
    w: Float[Array, "M M"]
    g: Float[Array, "3"]

    @classmethod
    def constant(cls, k: float = PAPER_GAIN, modes: int = 4) -> SmoothGain:
        return cls(jnp.asarray(k, jnp.float32), jnp.zeros((modes, modes)), jnp.ones(3))

    def gain_map(self, camera: Camera):
        m = self.w.shape[0]
        r = (jnp.arange(camera.height) + 0.5) / camera.height
        c = (jnp.arange(camera.width) + 0.5) / camera.width
        br = jnp.cos(jnp.pi * jnp.arange(m)[:, None] * r[None])  # (M, H)
        bc = jnp.cos(jnp.pi * jnp.arange(m)[:, None] * c[None])  # (M, W)
        shape = 1.0 + br.T @ self.w @ bc  # (H, W)
        return self.k * shape[..., None] * self.g

    def controller(self, camera: Camera, kind: str = "generalized") -> PixelController:
        return PixelController(self.gain_map(camera), kind)


@struct.dataclass
class PDGain:
    kp: Float[Array, ""] = PAPER_GAIN
    kd: Float[Array, ""] = 0.0

    def gain_map(self, camera: Camera):
        return jnp.asarray(self.kp)

    def controller(self, camera: Camera, kind: str = "generalized") -> PixelController:
        return PixelController(jnp.asarray(self.kp), kind, kd=jnp.asarray(self.kd))


def initial_gain(name: str, camera: Camera, k: float = PAPER_GAIN):
    """The starting point of tuning for parametrization ``name``: the paper's gain."""
    if name == "scalar":
        return ScalarGain(jnp.asarray(k, jnp.float32))
    if name == "pixelmap":
        return PixelMapGain.constant(camera, k)
    if name == "smooth":
        return SmoothGain.constant(k)
    if name == "pd":
        return PDGain(jnp.asarray(k, jnp.float32), jnp.asarray(0.0, jnp.float32))
    raise JaxpixError(f"unknown gain parametrization {name!r}; use one of {', '.join(GAIN_KINDS)}")


def gain_name(gain) -> str:
    names = {ScalarGain: "scalar", PixelMapGain: "pixelmap", SmoothGain: "smooth", PDGain: "pd"}
    if type(gain) not in names:
        raise JaxpixError(f"not a gain parametrization: {type(gain).__name__}")
    return names[type(gain)]


def save_gain(directory, gain, camera: Camera, step: int = 0, extra: dict | None = None) -> None:
    """Store ``gain`` (and what it was tuned for) as an orbax checkpoint in ``directory``."""
    from jaxpix.checkpoints import save_checkpoint

    meta = {
        "kind": "gain",
        "param": gain_name(gain),
        "width": camera.width,
        "height": camera.height,
        **(extra or {}),
    }
    save_checkpoint(directory, step, gain, meta, max_to_keep=2)


def load_gain(directory, camera: Camera):
    """The gain stored in ``directory``; its image size must equal the camera's."""
    from jaxpix.checkpoints import restore_raw

    state, _, meta = restore_raw(directory)
    if meta.get("kind") != "gain":
        raise JaxpixError(f"{str(directory)!r} holds no gain (written by `jaxpix tune`)")
    if (meta["width"], meta["height"]) != (camera.width, camera.height):
        raise JaxpixError(
            f"the gain in {str(directory)!r} was tuned for {meta['width']}x{meta['height']} "
            f"images, the camera gives {camera.width}x{camera.height}; tune one for this size"
        )
    like = initial_gain(meta["param"], camera)
    leaves = {k: jnp.asarray(np.asarray(v), jnp.float32) for k, v in state.items()}
    try:
        gain = type(like)(**leaves)
    except TypeError:
        raise JaxpixError(f"the gain in {str(directory)!r} is damaged") from None
    for name in like.__dataclass_fields__:
        if np.shape(getattr(gain, name)) != np.shape(getattr(like, name)):
            raise JaxpixError(
                f"gain {name!r} in {str(directory)!r} has shape {np.shape(getattr(gain, name))},"
                f" expected {np.shape(getattr(like, name))}"
            )
    return gain
