"""The nearest-neighbour-in-feature baseline's reference: source colours at dense surface samples, with their features.

Training stores one in every checkpoint; transfer uses it for `method: nn` and raw targets.
"""

from __future__ import annotations

import numpy as np

from tritex.features.spectral import locate
from tritex.render.images import albedo


def surface_samples(vertices, faces, features, count: int, seed: int = 0):
    """Vertices plus `count` area-uniform surface points, with barycentric-interpolated features.

    Deterministic for a seed, so the same mesh sampled twice gives the same points: the
    nearest-neighbour baseline is then exact on self-transfer.
    """
    import trimesh

    tm = trimesh.Trimesh(vertices, faces, process=False)
    points, face = trimesh.sample.sample_surface(tm, count, seed=seed)
    bary = trimesh.triangles.points_to_barycentric(tm.triangles[face], points)
    sampled = np.einsum("nk,nkd->nd", bary, features[faces[face]])
    return np.concatenate([vertices, points]), np.concatenate([features, sampled]).astype(np.float32)


def source_colours(source_mesh, points: np.ndarray) -> np.ndarray:
    """The source's own colours at the surface points closest to `points` (its normalized frame)."""
    face, bary = locate(source_mesh.vertices, source_mesh.faces, np.asarray(points, np.float64))
    return albedo(source_mesh, face, bary).astype(np.float32)


NN_SAMPLES = 30000


def reference_colours(source_mesh, vertices, faces, features, count: int = NN_SAMPLES, seed: int = 0) -> dict:
    """Colours of the full-resolution source at dense samples of a feature mesh, with their features:
    the reference of the nearest-neighbour-in-feature baseline."""
    points, feats = surface_samples(np.asarray(vertices, np.float64), np.asarray(faces, np.int64),
                                    np.asarray(features, np.float32), count, seed)
    return {
        "features": feats.astype(np.float32),
        "colors": source_colours(source_mesh, points),
        "points": points.astype(np.float32),
        "samples": count,
        "seed": seed,
    }


def nn_reference(source_mesh, variant, count: int = NN_SAMPLES, seed: int = 0) -> dict:
    """The checkpoint's nn reference: the source variant's features in the model's PCA."""
    return reference_colours(source_mesh, variant.vertices, variant.faces, variant.features, count, seed)
