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

import abc
import dataclasses
import enum
import numbers
from pathlib import Path
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float

from jaxpix.camera import Camera
from jaxpix.control import (
    PAPER_GAIN,
    AbstractController,
    ErrorKind,
    PDController,
    PixelController,
)
from jaxpix.errors import JaxpixError, as_enum, check_finite, check_type
from jaxpix.files import as_path


class GainKind(enum.StrEnum):
    """The parametrizations, by the names the CLI and the stored checkpoints use."""

    SCALAR = "scalar"
    PIXELMAP = "pixelmap"
    SMOOTH = "smooth"
    PD = "pd"


GAIN_KINDS = tuple(k.value for k in GainKind)


def _check_camera(camera) -> None:
    check_type("camera", camera, Camera, "a jaxpix.Camera, e.g. jaxpix.Camera()")


class AbstractGain(abc.ABC):
    """A parametrization of the pixel gain: its leaves are what tuning moves."""

    param: ClassVar[GainKind]

    @abc.abstractmethod
    def gain_map(self, camera: Camera):
        """K as a scalar or an (H, W, 3) map (throttle per unit mean pixel error)."""

    def controller(
        self, camera: Camera, kind: ErrorKind = ErrorKind.GENERALIZED
    ) -> AbstractController:
        """The controller this gain stands for, on the ``kind`` error image."""
        _check_camera(camera)
        gain_name(self)  # its leaves are numbers
        return PixelController(self.gain_map(camera), kind)


@struct.dataclass
class ScalarGain(AbstractGain):
    param: ClassVar[GainKind] = GainKind.SCALAR
    k: Float[Array, ""] = PAPER_GAIN

    def gain_map(self, camera: Camera):
        return jnp.asarray(self.k)


@struct.dataclass
class PixelMapGain(AbstractGain):
    param: ClassVar[GainKind] = GainKind.PIXELMAP
    k: Float[Array, "H W 3"]

    @classmethod
    def constant(cls, camera: Camera, k: float = PAPER_GAIN) -> PixelMapGain:
        return cls(jnp.full(camera.shape, k, jnp.float32))

    def gain_map(self, camera: Camera):
        return self.k


@struct.dataclass
class SmoothGain(AbstractGain):
    param: ClassVar[GainKind] = GainKind.SMOOTH
    k: Float[Array, ""]
    w: Float[Array, "M M"]
    g: Float[Array, "3"]

    @classmethod
    def constant(cls, k: float = PAPER_GAIN, modes: int = 4) -> SmoothGain:
        if isinstance(modes, bool) or not isinstance(modes, numbers.Integral) or modes < 1:
            raise JaxpixError(f"modes must be a whole number >= 1, got {modes!r}")
        return cls(jnp.asarray(k, jnp.float32), jnp.zeros((modes, modes)), jnp.ones(3))

    def gain_map(self, camera: Camera):
        m = self.w.shape[0]
        r = (jnp.arange(camera.height) + 0.5) / camera.height
        c = (jnp.arange(camera.width) + 0.5) / camera.width
        br = jnp.cos(jnp.pi * jnp.arange(m)[:, None] * r[None])  # (M, H)
        bc = jnp.cos(jnp.pi * jnp.arange(m)[:, None] * c[None])  # (M, W)
        shape = 1.0 + br.T @ self.w @ bc  # (H, W)
        return self.k * shape[..., None] * self.g


@struct.dataclass
class PDGain(AbstractGain):
    param: ClassVar[GainKind] = GainKind.PD
    kp: Float[Array, ""] = PAPER_GAIN
    kd: Float[Array, ""] = 0.0

    def gain_map(self, camera: Camera):
        return jnp.asarray(self.kp)

    def controller(self, camera: Camera, kind: ErrorKind = ErrorKind.GENERALIZED) -> PDController:
        _check_camera(camera)
        gain_name(self)
        return PDController(jnp.asarray(self.kp), jnp.asarray(self.kd), kind)


_INITIAL = {  # the starting point of tuning for each parametrization: the paper's gain k
    GainKind.SCALAR: lambda camera, k: ScalarGain(jnp.asarray(k, jnp.float32)),
    GainKind.PIXELMAP: lambda camera, k: PixelMapGain.constant(camera, k),
    GainKind.SMOOTH: lambda camera, k: SmoothGain.constant(k),
    GainKind.PD: lambda camera, k: PDGain(jnp.asarray(k, jnp.float32), jnp.float32(0.0)),
}


def initial_gain(name: GainKind | str, camera: Camera, k: float = PAPER_GAIN) -> AbstractGain:
    """The starting point of tuning for parametrization ``name``: the paper's gain."""
    _check_camera(camera)
    check_finite("k", k, "give the starting gain, e.g. jaxpix.PAPER_GAIN")
    return _INITIAL[as_enum(GainKind, name, "gain parametrization")](camera, k)


def gain_name(gain) -> GainKind:
    if not isinstance(gain, AbstractGain):
        raise JaxpixError(
            f"gain must be a jaxpix gain (ScalarGain, PixelMapGain, SmoothGain, PDGain; see "
            f"initial_gain), got {type(gain).__name__}"
        )
    for field in dataclasses.fields(gain):
        value = getattr(gain, field.name)
        for leaf in jax.tree_util.tree_leaves(value):
            if isinstance(leaf, jax.core.Tracer):
                continue
            # an array's dtype without a copy to the host (text and bools are refused by it);
            # bfloat16's numpy kind is "V", so the test is jnp's
            arr = isinstance(leaf, jax.Array | np.ndarray | np.generic)
            kind = leaf.dtype if arr else np.asarray(leaf).dtype
            if not (jnp.issubdtype(kind, jnp.integer) or jnp.issubdtype(kind, jnp.floating)):
                raise JaxpixError(
                    f"the {type(gain).__name__}'s {field.name} must be numbers, got {leaf!r:.40}; "
                    f"e.g. {type(gain).__name__}(jnp.float32(...)) or initial_gain(...)"
                )
    return gain.param


def save_gain(directory, gain, camera: Camera, step: int = 0, extra: dict | None = None) -> None:
    """Store ``gain`` (and what it was tuned for) as an orbax checkpoint in ``directory``."""
    from jaxpix.checkpoints import save_checkpoint

    _check_camera(camera)
    if extra is not None and not isinstance(extra, dict):
        raise JaxpixError(f"extra must be a dict of JSON-ready values, got {type(extra).__name__}")
    reserved = {"kind", "param", "width", "height"} & set(extra or {})
    if reserved:
        raise JaxpixError(f"extra may not set {', '.join(sorted(reserved))}: save_gain writes them")
    meta = {
        "kind": "gain",
        "param": gain_name(gain),
        "width": camera.width,
        "height": camera.height,
        **(extra or {}),
    }
    save_checkpoint(directory, step, gain, meta, max_to_keep=2, replace=True)


def load_gain(directory, camera: Camera):
    """The gain stored in ``directory``; its image size must equal the camera's."""
    from jaxpix.checkpoints import latest_step, restore_raw

    _check_camera(camera)
    directory = as_path("a gain's directory", directory)
    nested = Path(directory) / "gain"
    if latest_step(nested) is not None:  # a tuning run's directory, not its gain's
        missing = f"give {str(nested)!r}, where `jaxpix tune` keeps it"
    else:
        missing = "tune one with `jaxpix tune -o DIR` and give DIR/gain"
    state, _, meta = restore_raw(directory, missing=missing)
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
    for name in (f.name for f in dataclasses.fields(like)):
        if np.shape(getattr(gain, name)) != np.shape(getattr(like, name)):
            raise JaxpixError(
                f"gain {name!r} in {str(directory)!r} has shape {np.shape(getattr(gain, name))},"
                f" expected {np.shape(getattr(like, name))}"
            )
    return gain
