"""Diff3F's multi-view machinery with a fixed image operator in place of a network.

Each Fibonacci view is ray cast into a G-buffer, turned into images (near-is-bright disparity,
head-light shading, camera-space normals) and described per pixel by a multi-scale
Gaussian-derivative filter bank, scale-normalised at every sigma: for disparity and shading the
smoothed value, gradient magnitude and Laplacian of Gaussian; for the normal map the magnitudes
of its gradient and of its Laplacian (how fast the surface turns: curvature seen in the image).
The maps are unprojected with `aggregate.unproject_to_vertices`, exactly as the network
backends are, and each channel is standardised (area-weighted). All responses are rotation
invariant in the image plane, so the camera roll does not matter.

Channels: 8 per sigma (32 with the defaults).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from tritex.features.fusion import camera_normals, disparity_image, gbuffer_views, shaded_image, unproject_to_vertices
from tritex.features.geometric import standardize, vertex_areas
from tritex.runtime.progress import stage_bar


def _derivatives(image: np.ndarray, s: float):
    """Gaussian-smoothed image and its first and second derivatives at scale s."""
    orders = ((0, 0), (0, 1), (1, 0), (0, 2), (2, 0))  # (row, column) derivative orders
    return tuple(ndimage.gaussian_filter(image, s, order=o, mode="nearest") for o in orders)


def filter_bank(image: np.ndarray, sigmas) -> np.ndarray:
    """(H, W, 3 * len(sigmas)) responses of one (H, W) image: per sigma the Gaussian-smoothed
    value, sigma * |gradient| and sigma^2 * Laplacian."""
    out = []
    for s in sigmas:
        smooth, gx, gy, gxx, gyy = _derivatives(image, s)
        out += [smooth, s * np.hypot(gx, gy), s * s * (gxx + gyy)]
    return np.stack(out, axis=-1).astype(np.float32)


def normal_filter_bank(normals: np.ndarray, sigmas) -> np.ndarray:
    """(H, W, 2 * len(sigmas)) responses of an (H, W, 3) normal map: per sigma
    sigma * |Jacobian| (Frobenius) and sigma^2 * |vector Laplacian|."""
    out = []
    for s in sigmas:
        grad2 = np.zeros(normals.shape[:2])
        lap = []
        for c in range(3):
            _, gx, gy, gxx, gyy = _derivatives(normals[..., c], s)
            grad2 += gx**2 + gy**2
            lap.append(gxx + gyy)
        out += [s * np.sqrt(grad2), s * s * np.linalg.norm(np.stack(lap, -1), axis=-1)]
    return np.stack(out, axis=-1).astype(np.float32)


def view_descriptors(gb, camera, radius: float, sigmas) -> np.ndarray:
    """(H, W, 8 * len(sigmas)) filter-bank responses of one view."""
    normals = np.where(gb.mask[..., None], camera_normals(gb, camera), 0.0)
    return np.concatenate(
        [
            filter_bank(disparity_image(gb, camera, radius), sigmas),
            filter_bank(shaded_image(gb, camera), sigmas),
            normal_filter_bank(normals, sigmas),
        ],
        axis=-1,
    )


def multiview_features(mesh, cfg) -> np.ndarray:
    """(V, 8 * len(cfg.filter_sigmas)) float32 standardised multi-view filter features."""
    cams, gbs, radius = gbuffer_views(mesh, cfg)
    sigmas = [s * cfg.view_size / 224 for s in cfg.filter_sigmas]
    maps = [view_descriptors(gb, cam, radius, sigmas) for gb, cam in stage_bar(zip(gbs, cams), "multiview views", total=len(cams))]
    feats = unproject_to_vertices(maps, gbs, mesh)
    areas = vertex_areas(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64))
    return standardize(feats, areas).astype(np.float32)
