"""An animated GIF of a closed-loop run: camera view y, synthesized reference ŷ̄ and the error
image side by side, frame by frame, re-rendered from the trajectory's states (one vmapped
program for all frames)."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from jaxpix.files import atomic_write
from jaxpix.images import to_uint8


def loop_frames(scene, dyn, ctrl, reference, traj, *, max_frames: int = 80):
    """(T, 3, H, W, 3): camera, reference and error image (0.5 = no error, scaled x4) at up to
    ``max_frames`` evenly spaced frames of ``traj``; and the frames' times and spacings."""
    n = traj.t.shape[0]
    idx = np.unique(np.linspace(0, n - 1, min(n, max_frames)).astype(int))
    xs = jnp.asarray(traj.x)[idx]

    @jax.jit
    def frames(xs):
        def one(x):
            y, ybar, y0 = reference.observe(scene, dyn.spacing(x), dyn.sbar, x[3])
            e = ctrl.error(ybar, y, y0)
            return jnp.stack([y, ybar, jnp.clip(0.5 + 4.0 * e, 0.0, 1.0)])

        return jax.vmap(one)(xs)

    return np.asarray(frames(xs)), np.asarray(traj.t)[idx], np.asarray(traj.spacing)[idx]


def save_gif(frames, times, spacings, path, *, sbar: float, scale: int = 3, fps: float = 10):
    """Write the frames as a looping GIF with a caption line per frame."""
    font = ImageFont.load_default()
    images = []
    labels = ("camera y", "reference", "error x4")
    for f, t, s in zip(frames, times, spacings, strict=True):
        tiles = [Image.fromarray(to_uint8(im)) for im in f]
        w, h = tiles[0].width * scale, tiles[0].height * scale
        canvas = Image.new("RGB", (3 * w + 8, h + 30), "white")
        draw = ImageDraw.Draw(canvas)
        for i, tile in enumerate(tiles):
            canvas.paste(tile.resize((w, h), Image.NEAREST), (i * (w + 4), 14))
            draw.text((i * (w + 4) + 2, 1), labels[i], fill="black", font=font)
        draw.text((2, h + 16), f"t = {t:5.1f} s  s = {s:5.2f} m  sbar = {sbar:g} m", fill="black",
                  font=font)  # fmt: skip
        images.append(canvas.convert("P", palette=Image.ADAPTIVE))
    path = Path(path)

    def write(tmp):
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                       duration=int(1000 / fps), loop=0)  # fmt: skip

    return atomic_write(path, write)


def animate_run(scene, dyn, ctrl, reference, traj, path, **kw) -> Path:
    frames, t, s = loop_frames(scene, dyn, ctrl, reference, traj)
    return save_gif(frames, t, s, path, sbar=float(dyn.sbar), **kw)
