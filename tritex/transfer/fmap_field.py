"""The fmap field: each target point is pulled back through the dense correspondence
(`tritex.transfer.correspond`) onto the source's full-resolution surface and takes its texel there."""

from __future__ import annotations

import numpy as np

from tritex.features.store import FeatureFile
from tritex.runtime.errors import MeshError, warn
from tritex.transfer.source_asset import SourceAsset


def correspondence(source: FeatureFile, target: FeatureFile, source_path="<source>", target_path="<target>", settings=None,
                   learned: tuple[np.ndarray, np.ndarray] | None = None, checkpoint: str | None = None):
    """The dense map of `target` onto `source` from their feature files (`tritex.transfer.correspond`).
    `learned` (the source's and the target's rows at their spectral vertices, `tritex.features.learned`, made
    by the ULRSSM `checkpoint` the map records) is the learned start's descriptor, beside the files'
    axiomatic channels for the intrinsic start."""
    from tritex.transfer.correspond import MapSettings, descriptors, fit_map, unmappable

    for key in ("backend", "config_hash"):
        if str(source.attrs.get(key)) != str(target.attrs.get(key)):
            raise MeshError(target_path, f"features were made with {key}={target.attrs.get(key)!r} but the source's "
                                         f"({source_path}) with {source.attrs.get(key)!r}; recompute them with the same settings")
    src_spec, tgt_spec = source.require_spectral(source_path), target.require_spectral(target_path)
    for spectral, path in ((src_spec, source_path), (tgt_spec, target_path)):
        problem = unmappable(spectral.coverage, spectral.shells)
        if problem:  # found before minutes of fitting, and before a collapsed alignment fails without a name
            raise MeshError(path, problem)
    src_desc, tgt_desc = (descriptors(f.features, f.channels, spec) for f, spec in ((source, src_spec), (target, tgt_spec)))
    dense = fit_map(src_spec, src_desc, tgt_spec, tgt_desc, (source.vertices, source.faces), (target.vertices, target.faces),
                    settings or MapSettings(), learned)
    dense.descriptor = "axiomatic" if learned is None else checkpoint or "learned"
    for w in dense.warnings:
        warn(f"{target_path}: {w}")
    return dense


class MapLookup:
    """Points of a target (its normalized frame) -> the points of the full-resolution source they map to.

    A point moves with the target's registration onto the source (`tritex.transfer.correspond.deformed_points`)
    and takes its closest point on the source pieces its own piece is matched with (`tritex.transfer.pieces`).
    """

    def __init__(self, dense, source: SourceAsset, features: FeatureFile):
        from tritex.features.spectral import locate
        from tritex.transfer.pieces import piece_labels

        self.dense, self.source, self.features = dense, source, features
        self.target_piece, _ = piece_labels(features.vertices, features.faces)
        source_piece, _ = piece_labels(source.features.vertices, source.features.faces)
        centres = source.mesh.vertices[source.mesh.faces].mean(axis=1)  # full-resolution faces -> feature-mesh pieces
        self.face_piece = source_piece[locate(source.features.vertices, source.features.faces, centres)[0]]

    def surface(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(face, barycentrics) on the full-resolution source for each target point."""
        from tritex.transfer.correspond import deformed_points
        from tritex.features.spectral import locate
        from tritex.transfer.pieces import closest_on_pieces

        points = np.asarray(points, np.float64)
        if not len(points):
            return np.zeros(0, np.int64), np.zeros((0, 3))
        moved = deformed_points(self.dense, self.features.spectral, points)
        piece = self.target_piece[locate(self.features.vertices, self.features.faces, points)[0]]
        return closest_on_pieces(self.source.mesh.vertices, self.source.mesh.faces, self.face_piece, moved, piece,
                                 self.dense.allowed)

    def points(self, points: np.ndarray) -> np.ndarray:
        face, bary = self.surface(points)
        mesh = self.source.mesh
        return np.einsum("nk,nkd->nd", bary, mesh.vertices[mesh.faces[face]])


def fmap_field(source: SourceAsset, features: FeatureFile, dense):
    """Each query point takes the source's own texel where the map sends it (`MapLookup`)."""
    from tritex.render.images import albedo

    lookup = MapLookup(dense, source, features)

    def color_fn(points: np.ndarray) -> np.ndarray:
        face, bary = lookup.surface(points)
        return albedo(source.mesh, face, bary).astype(np.float32)

    return color_fn


def fmap_or_nn_field(source: SourceAsset, features: FeatureFile, dense, path="<target>"):
    """The fmap field, with `dense` computed when None; without a spectrum on either side there is
    no map, and the field falls back to nn from the source's files, with a warning."""
    from tritex.transfer.nn_field import source_nn_field

    if source.features.spectral is None or features.spectral is None:
        missing = source.path if source.features.spectral is None else path
        warn(f"{missing}: no Laplacian spectrum, so no correspondence; fmap falls back to nn (nearest in feature space)")
        return source_nn_field(source, features)
    if dense is None:
        dense = correspondence(source.features, features, source.path, path)
    return fmap_field(source, features, dense)


def load_dense_map(map_h5, source: SourceAsset | None, features: FeatureFile):
    """A saved map, checked against the spectra it claims to connect."""
    from tritex.transfer.correspond import read_map

    target = features.spectral
    if target is None:
        raise MeshError(map_h5, "the target's feature file has no spectrum, so no map fits it; recompute both with `tritex features`")
    dense = read_map(map_h5, len(target.vertices))
    if source is not None and dense.source_face.size and dense.source_face.max() >= len(source.features.faces):
        raise MeshError(map_h5, "the map points at faces the source does not have; recompute it with `tritex correspond`")
    if source is not None:
        from tritex.transfer.pieces import piece_labels

        pieces = (piece_labels(features.vertices, features.faces)[1], piece_labels(source.features.vertices, source.features.faces)[1])
        if dense.allowed.shape != pieces:
            raise MeshError(map_h5, f"the map matches {dense.allowed.shape[0]} target and {dense.allowed.shape[1]} source "
                                    f"pieces, the feature files have {pieces[0]} and {pieces[1]}; recompute it with `tritex correspond`")
    return dense
