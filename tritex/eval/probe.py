"""Where each target point comes from, for any transfer method: a position-coded source and its decoding.

The source is given a colour that says where on it each point lies: linear RGB = its normalized
coordinates (shifted by 0.5 into [0, 1]), as vertex colours, which the renderer interpolates in
linear space, so a surface point's colour is its position exactly. Transferred like any texture,
by any method, the target's output colours decode back to source points. That needs no ground
truth, and it scores the network, nn and fmap alike: with named keypoints on both meshes, a
target keypoint should decode to the source's keypoint of the same name.
"""

from __future__ import annotations

import numpy as np

from tritex.geometry.mesh import Mesh
from tritex.render.images import linear_to_srgb, srgb_to_linear

SWAP_DISTANCE = 0.3  # a keypoint decoded further than this (share of the longest side) from its partner is swapped


def position_coded(source: Mesh) -> Mesh:
    """`source` (in its normalized frame, longest side 1) coloured by position: linear RGB = xyz + 0.5."""
    coded = source.bare()
    coded.colors = np.concatenate([np.clip(source.vertices + 0.5, 0, 1), np.ones((len(source.vertices), 1))], axis=1).astype(np.float32)
    return coded


def encoded(points: np.ndarray) -> np.ndarray:
    """The display (sRGB) colour a position-coded source shows at `points` (its normalized frame)."""
    return linear_to_srgb(np.clip(np.asarray(points, np.float64) + 0.5, 0, 1))


def decoded(colours: np.ndarray) -> np.ndarray:
    """Source points (normalized source frame) from display (sRGB) colours of a position-coded transfer."""
    return srgb_to_linear(np.clip(np.asarray(colours, np.float64), 0, 1)) - 0.5


def keypoint_scores(decoded_points: dict[str, np.ndarray], source_keypoints: dict[str, np.ndarray]) -> dict:
    """PCK at 5 % and 10 % of the longest side, the mean error, and swaps, over the keypoints both name.

    `decoded_points` maps a keypoint name to the source point its target keypoint decoded to.
    A keypoint decoding more than SWAP_DISTANCE from its partner is a swap (a head on a rump).
    """
    names = sorted(set(decoded_points) & set(source_keypoints))
    if not names:
        raise ValueError("the two meshes share no keypoint name")
    error = np.array([float(np.linalg.norm(np.asarray(decoded_points[n]) - np.asarray(source_keypoints[n]))) for n in names])
    return {
        "keypoints": len(names),
        "pck5": float(np.mean(error < 0.05)),
        "pck10": float(np.mean(error < 0.10)),
        "mean_error": float(error.mean()),
        "swaps": [n for n, e in zip(names, error) if e > SWAP_DISTANCE],
        "errors": dict(zip(names, error.round(4).tolist())),
    }
