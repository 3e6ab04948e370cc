"""The nn baseline's field (the paper's "w/o network"): each point takes the colour of the source
sample nearest in feature space, from the source's own files or the reference a checkpoint carries."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from tritex.features.store import FeatureFile
from tritex.model.nn_reference import surface_samples

if TYPE_CHECKING:
    from tritex.transfer.network_field import LoadedModel
    from tritex.transfer.source_asset import SourceAsset


def nearest_rows_exact(queries: np.ndarray, reference: np.ndarray, chunk: int = 1024, candidates: int = 4) -> np.ndarray:
    """Index of each query's nearest reference row, exact in float64 (`correspond.nearest_rows` is the
    float64 product alone, for the spectral embeddings, where a near tie is harmless).

    A k-d tree is slow in feature space's tens of dimensions (74 s for the nn of a 5k-face pair, 33k
    samples a side; 12 s here, both on one loaded AMD EPYC core): distances come from one matrix product
    per chunk of queries, in float32, and the few nearest candidates are then compared in float64, so
    rounding does not pick a farther row.
    """
    import torch

    reference = np.asarray(reference, np.float32)
    queries = np.asarray(queries, np.float32)
    k = min(candidates, len(reference))
    ref = torch.from_numpy(reference)
    squared = (ref * ref).sum(dim=1)
    out = np.empty(len(queries), np.int64)
    for start in range(0, len(queries), chunk):
        block = queries[start:start + chunk]
        approx = torch.addmm(squared[None, :], torch.from_numpy(block), ref.T, alpha=-2.0)
        near = torch.topk(approx, k, dim=1, largest=False).indices.numpy()
        exact = ((reference[near].astype(np.float64) - block[:, None, :].astype(np.float64)) ** 2).sum(axis=2)
        order = np.lexsort((near, exact), axis=1)[:, 0]  # nearest; the lower index on a tie, as a k-d tree
        out[start:start + chunk] = near[np.arange(len(block)), order]
    return out


def nearest_in_features(reference: dict, target_features: np.ndarray, features: FeatureFile):
    """Each query point takes the colour of the reference sample nearest in feature space.

    The target is sampled like the reference was (its vertices plus dense surface samples with
    interpolated features); a query point takes the colour of its nearest target sample.
    """
    from scipy.spatial import cKDTree

    source_colors = np.asarray(reference["colors"], np.float32)
    points, feats = surface_samples(
        np.asarray(features.vertices, np.float64), np.asarray(features.faces, np.int64),
        np.asarray(target_features, np.float32), int(reference.get("samples", 0)), int(reference.get("seed", 0)),
    )
    sample_colors = source_colors[nearest_rows_exact(feats, np.asarray(reference["features"], np.float32))]
    geometry_tree = cKDTree(points)

    def color_fn(query: np.ndarray) -> np.ndarray:
        return sample_colors[geometry_tree.query(np.asarray(query, np.float64))[1]]

    return color_fn


def nn_field(model: LoadedModel, features: FeatureFile):
    """The nn baseline from the reference a checkpoint carries (features in the model's PCA)."""
    return nearest_in_features(model.checkpoint["nn"], model.pca.apply(features.features), features)


def source_nn_field(source: SourceAsset, features: FeatureFile):
    """The nn baseline from the source's own files: no model, no PCA."""
    return nearest_in_features(source.nn_reference(), features.features, features)
