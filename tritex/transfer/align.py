"""Aligning a target to its source's frame before network or nn, with the similarity fit of the correspondence."""

from __future__ import annotations

import json

import numpy as np

from tritex.features import FeatureConfig, extract_features
from tritex.features.store import FeatureFile
from tritex.geometry.mesh import Mesh


# An alignment closer to the identity than this is not applied (the features would not change).
ALIGN_TOLERANCE = {"degrees": 1.0, "scale": 0.01, "shift": 0.005}


def alignment_needed(transform: np.ndarray) -> bool:
    from tritex.transfer.correspond import rotation_angle_deg

    scale = float(np.cbrt(abs(np.linalg.det(transform[:3, :3]))))
    return (rotation_angle_deg(transform) > ALIGN_TOLERANCE["degrees"] or abs(scale - 1) > ALIGN_TOLERANCE["scale"]
            or float(np.linalg.norm(transform[:3, 3])) > ALIGN_TOLERANCE["shift"])


def aligned_target(features: FeatureFile, dense, cfg: FeatureConfig):
    """The target's feature file recomputed in its source's frame, and the transform used (None: not needed).

    Frame-dependent features (normals, positions, views) change with the frame, so they are
    extracted again on the moved mesh; the network and nn then see the target as the source stands.
    """
    from tritex.transfer.register import apply_affine
    from tritex.features import channel_names, spectrum_or_warning

    transform = dense.target_to_source
    if not alignment_needed(transform):
        return features, None
    moved = Mesh(apply_affine(transform, features.vertices).astype(np.float32), np.asarray(features.faces))
    feats = extract_features(moved, cfg, spectral=spectrum_or_warning(moved, cfg, "<aligned target>"))
    attrs = dict(features.attrs) | {"channels": json.dumps(channel_names(cfg, feats.shape[1]))}
    return FeatureFile(feats, moved.vertices, moved.faces, attrs, features.spectral), transform


def in_source_frame(color_fn, transform):
    """A field over the aligned target, queried with points of the target's own normalized frame."""
    if transform is None:
        return color_fn
    from tritex.transfer.register import apply_affine

    return lambda points: color_fn(apply_affine(transform, points))
