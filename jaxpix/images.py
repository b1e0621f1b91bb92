"""Image files: float images to PNG (written atomically), labelled contact sheets, PSNR.

Images are (H, W, 3) floats in [0, 1]."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from jaxpix.errors import JaxpixError
from jaxpix.files import atomic_write  # noqa: F401 (its home was here)


def to_uint8(image) -> np.ndarray:
    """(H, W, 3) floats in [0, 1] to uint8."""
    a = np.asarray(image, dtype=np.float32)
    if a.ndim != 3 or a.shape[-1] != 3:
        raise JaxpixError(f"an image must be (H, W, 3), got shape {a.shape}")
    return (np.clip(a, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def save_png(image, path: str | os.PathLike, scale: int = 1) -> Path:
    """Write an (H, W, 3) float image in [0, 1] as PNG, optionally enlarged ``scale`` times
    with nearest-neighbour pixels (so small renders stay legible)."""
    pil = Image.fromarray(to_uint8(image))
    if scale > 1:
        pil = pil.resize((pil.width * scale, pil.height * scale), Image.NEAREST)
    return atomic_write(path, lambda tmp: pil.save(tmp, format="PNG"))


def contact_sheet(
    tiles: np.ndarray,
    row_labels: Sequence[str],
    col_labels: Sequence[str],
    *,
    col_groups: Sequence[str] = (),
    title: str = "",
    gap: int = 2,
) -> Image.Image:
    """Lay out ``tiles`` (rows, cols, H, W, 3) as a grid with labels on the left and on top.
    ``col_groups`` labels runs of equally many columns above the column labels."""
    tiles = np.asarray(tiles)
    n_rows, n_cols, h, w, _ = tiles.shape
    font = ImageFont.load_default()
    left = 8 + max(int(font.getlength(s)) for s in row_labels)
    header = 16 * (1 + bool(col_groups) + bool(title))
    sheet = Image.new("RGB", (left + n_cols * (w + gap), header + n_rows * (h + gap)), "white")
    draw = ImageDraw.Draw(sheet)
    y = 2
    if title:
        draw.text((4, y), title, fill="black", font=font)
        y += 16
    if col_groups:
        per = n_cols // len(col_groups)
        for g, name in enumerate(col_groups):
            draw.text((left + g * per * (w + gap) + 2, y), name, fill="black", font=font)
        y += 16
    for c, name in enumerate(col_labels):
        draw.text((left + c * (w + gap) + 2, y), name, fill="black", font=font)
    for r, name in enumerate(row_labels):
        draw.text((4, header + r * (h + gap) + h // 2 - 6), name, fill="black", font=font)
        for c in range(n_cols):
            sheet.paste(
                Image.fromarray(to_uint8(tiles[r, c])),
                (left + c * (w + gap), header + r * (h + gap)),
            )
    return sheet


def psnr(a, b, axis=None):
    """Peak signal-to-noise ratio (dB, peak 1) of image(s) ``a`` against ``b``; ``axis``: the
    axes to average the squared error over (default: all)."""
    mse = np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2, axis=axis)
    return 10.0 * np.log10(1.0 / np.maximum(mse, 1e-12))
