"""Snapping a colour field to a flat-coloured source's palette, so a transfer only uses colours the source has."""

from __future__ import annotations

import numpy as np


PALETTE_MAX_COLORS = 256


def source_palette(colors: np.ndarray, max_colors: int = PALETTE_MAX_COLORS) -> np.ndarray | None:
    """The source's distinct 8-bit colours when it has at most `max_colors` of them, else None.

    Flat-coloured sources (vertex-coloured low-poly assets) get exactly their colours. A painted
    texture gets None, no snapping: a k-means palette of such a texture was measured to make the
    result less sharp and its histogram further from the source (Blub, Spot: docs/results.md).
    """
    colors = np.asarray(colors, np.float64).reshape(-1, 3)
    distinct = np.unique(np.round(np.clip(colors, 0, 1) * 255), axis=0) / 255.0
    return distinct.astype(np.float32) if len(distinct) <= max_colors else None


def palette_snapped(color_fn, palette: np.ndarray):
    """A colour field whose every colour is replaced by the nearest palette colour (in sRGB)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(np.asarray(palette, np.float64))
    palette = np.asarray(palette, np.float32)

    def snapped(points: np.ndarray) -> np.ndarray:
        return palette[tree.query(np.asarray(color_fn(points), np.float64))[1]]

    return snapped
