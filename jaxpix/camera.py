"""The follower's front camera: an ideal pinhole, mounted on the follower.

Frames and units
----------------
World coordinates are metres in the follower's frame: ``x`` to the right, ``y`` up from the
road surface, ``z`` forward along the lane, with the camera's optical centre at
``(0, mount_height, 0)``. Pixel coordinates are continuous: pixel ``(i, j)`` (row ``i``,
column ``j``) covers ``[j, j+1] x [i, i+1]``, so its centre is ``(j + 0.5, i + 0.5)`` and the
principal point is the image centre ``(width / 2, height / 2)``. The horizontal field of view
fixes the focal length, ``f = (width / 2) / tan(fov / 2)`` pixels, with square pixels.
"""

from __future__ import annotations

import math
import numbers

import jax.numpy as jnp
from flax import struct
from jaxtyping import Array, Float

from jaxpix.errors import JaxpixError, check_range

# the largest image side, in pixels: rendering takes about 0.4 KB of memory per pixel
# (measured: 1.9 GB at 2048 x 2048), so 4096 x 4096 needs about 7 GB
MAX_SIDE = 4096


@struct.dataclass
class Camera:
    """Pinhole camera. Sizes are static (they set array shapes); the rest are pytree leaves.

    Defaults follow the paper's CARLA set-up: 90 degree horizontal field of view, 2.4 m above
    the road, looking straight ahead (pitch 0). The paper resized CARLA's 800 x 600 frame to
    128 x 128; any width and height work here.
    """

    width: int = struct.field(pytree_node=False, default=128)  # pixels
    height: int = struct.field(pytree_node=False, default=128)  # pixels
    fov_deg: Float[Array, ""] | float = 90.0  # horizontal field of view, degrees, in (0, 180)
    mount_height: Float[Array, ""] | float = 2.4  # metres above the road
    pitch_deg: Float[Array, ""] | float = 0.0  # degrees, positive looks down
    # Spacings below this many metres are clamped to it inside jit (never NaN).
    near: float = struct.field(pytree_node=False, default=0.5)

    def __post_init__(self):
        # Sizes are static metadata and survive every transformation, so they are checked here;
        # leaves are checked by `check` at the API boundary (a pytree of gradients is a Camera
        # too, and its leaves are not angles).
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < 1:
                raise JaxpixError(f"camera {name} must be a whole number of pixels >= 1, got {v!r}")
            if v > MAX_SIDE:
                raise JaxpixError(
                    f"camera {name} must be at most {MAX_SIDE} pixels, got {v!r}: a frame takes "
                    "about 0.4 KB per pixel to render (4096 x 4096: about 7 GB)"
                )
        near = self.near
        if not (
            isinstance(near, numbers.Real)
            and not isinstance(near, bool)
            and near > 0
            and math.isfinite(near)
        ):
            raise JaxpixError(f"camera near must be a positive number of metres, got {near!r}")
        object.__setattr__(self, "near", float(near))  # a numpy scalar too; static, hashable

    def check(self) -> Camera:
        """Raise ``JaxpixError`` if a concrete leaf is out of range; return self."""
        check_range(
            "camera fov_deg",
            self.fov_deg,
            0.0,
            180.0,
            lo_open=True,
            hi_open=True,
            fix="give the horizontal field of view in degrees, e.g. 90",
        )
        check_range(
            "camera mount_height",
            self.mount_height,
            0.0,
            lo_open=True,
            fix="give the camera's height above the road in metres, e.g. 2.4",
        )
        check_range(
            "camera pitch_deg",
            self.pitch_deg,
            -60.0,
            60.0,
            fix="give the downward tilt in degrees, e.g. 0 (straight ahead)",
        )
        return self

    @property
    def shape(self) -> tuple[int, int, int]:
        """Image shape (H, W, 3)."""
        return (self.height, self.width, 3)

    def focal_px(self) -> Float[Array, ""]:
        """Focal length in pixels, from the horizontal field of view and the image width."""
        return (self.width / 2.0) / jnp.tan(jnp.deg2rad(self.fov_deg) / 2.0)

    def principal_point(self) -> tuple[float, float]:
        """(cx, cy) in pixels: the image centre."""
        return self.width / 2.0, self.height / 2.0

    def _pitch_cs(self):
        p = jnp.deg2rad(self.pitch_deg)
        return jnp.cos(p), jnp.sin(p)

    def to_camera(self, x, y, z):
        """World point(s) (metres) to camera coordinates (Xc right, Yc up, Zc forward)."""
        c, s = self._pitch_cs()
        dy = y - self.mount_height
        return x, dy * c + z * s, -dy * s + z * c

    def project(self, x, y, z, min_depth: float = 1e-3):
        """World point(s) in metres to pixel coordinates (u, v). Depth is floored at
        ``min_depth`` so points at or behind the camera give finite values."""
        xc, yc, zc = self.to_camera(x, y, z)
        zc = jnp.maximum(zc, min_depth)
        f = self.focal_px()
        cx, cy = self.principal_point()
        return cx + f * xc / zc, cy - f * yc / zc

    def rays(self, u, v):
        """World-frame direction (dx, dy, dz) of the ray through pixel coordinates (u, v).
        The forward component of the camera-frame direction is 1 (not unit length)."""
        f = self.focal_px()
        cx, cy = self.principal_point()
        a = (u - cx) / f
        b = -(v - cy) / f
        c, s = self._pitch_cs()
        return a, b * c - s, b * s + c

    def pixel_centres(self):
        """(u, v) of every pixel centre, each of shape (H, W)."""
        u = jnp.arange(self.width, dtype=jnp.float32) + 0.5
        v = jnp.arange(self.height, dtype=jnp.float32) + 0.5
        return jnp.meshgrid(u, v)

    def to_dict(self) -> dict:
        """JSON-ready description (the focal length included)."""
        return {
            "width": self.width,
            "height": self.height,
            "fov_deg": float(self.fov_deg),
            "mount_height_m": float(self.mount_height),
            "pitch_deg": float(self.pitch_deg),
            "near_m": self.near,
            "focal_px": float(self.focal_px()),
        }
