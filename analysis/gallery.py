"""The camera gallery: every street x leader colour at a row of spacings, one contact sheet."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

import jaxpix as jp
from jaxpix.camera import MAX_SIDE
from jaxpix.errors import check_range
from jaxpix.files import atomic_write, write_json
from jaxpix.images import contact_sheet

SPACINGS = (5.0, 10.0, 20.0, 30.0, 40.0)


def gallery(
    out_dir: str | Path,
    *,
    streets: Sequence[str] = tuple(jp.STREETS),
    colours: Sequence[str] = tuple(jp.LEADER_COLOURS),
    spacings: Sequence[float] = SPACINGS,
    width: int = 96,
    height: int = 72,
    position: float = 0.0,
    progress: bool = True,
) -> Path:
    """Render ``streets`` x ``colours`` x ``spacings`` and write ``gallery.png`` (rows: streets,
    marked train / held-out; columns: a group of spacings per colour) and ``gallery.json``.
    Each street is one vmapped render of all its colours and spacings."""
    camera = jp.Camera(width=width, height=height).check()
    # the tiles alone, before labels: the render's own cap on a PNG's side
    wide, tall = width * len(colours) * len(spacings), height * len(streets)
    if max(wide, tall) > 2 * MAX_SIDE:
        raise jp.JaxpixError(
            f"the gallery would be {wide}x{tall} px, over {2 * MAX_SIDE} a side; give fewer "
            "colours, spacings or streets, or smaller images"
        )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    leaders = [jp.get_leader(c) for c in colours]
    for leader in leaders:
        if leader is None:
            raise jp.JaxpixError("gallery colours must name a car; 'none' is not a colour here")
        leader.check()
    scenes = [jp.get_street(s) for s in streets]
    grid_leaders = jp.stack([ld for ld in leaders for _ in spacings])
    grid_spacings = jnp.tile(jnp.asarray(spacings, jnp.float32), len(leaders))
    check_range("spacings", grid_spacings, 0.0, lo_open=True, fix="give metres > 0")
    batch = jax.jit(jax.vmap(jp.render, in_axes=(None, None, 0, 0, None)))
    rows = []
    for scene in tqdm(scenes, desc="gallery", unit="street", disable=not progress):
        rows.append(np.asarray(batch(camera, scene, grid_leaders, grid_spacings, position)))
    tiles = np.stack(rows)  # (streets, colours * spacings, H, W, 3)
    split = {s: "train" for s in jp.TRAIN_STREETS} | {s: "held-out" for s in jp.HELDOUT_STREETS}
    row_labels = [f"{s} ({split.get(str(s), 'seed')})" for s in streets]
    col_labels = [f"{s:g} m" for _ in colours for s in spacings]
    sheet = contact_sheet(
        tiles,
        row_labels,
        col_labels,
        col_groups=list(colours),
        title=f"jaxpix camera: {width}x{height}, fov {float(camera.fov_deg):g} deg, "
        f"{float(camera.mount_height):g} m high, position {position:g} m",
    )
    png = atomic_write(out / "gallery.png", lambda tmp: sheet.save(tmp, format="PNG"))
    meta = {
        "camera": camera.to_dict(),
        "streets": {str(s): split.get(str(s), "seed") for s in streets},
        "colours": {c: list(map(float, jp.LEADER_COLOURS.get(c, ()))) for c in colours},
        "spacings_m": list(map(float, spacings)),
        "position_m": position,
        "image": png.name,
    }
    write_json(out / "gallery.json", meta, indent=2)
    return png
