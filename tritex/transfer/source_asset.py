"""What the copying methods (nn, fmap) and alignment need of a source: its textured normalized mesh and its feature file."""

from __future__ import annotations

from dataclasses import dataclass

from tritex.features.store import FeatureFile, read_features
from tritex.geometry.mesh import Mesh
from tritex.geometry.mesh_io import load_mesh
from tritex.model.nn_reference import NN_SAMPLES, reference_colours


@dataclass
class SourceAsset:
    """What the copying methods need of a source: its textured normalized mesh and its feature file."""

    mesh: Mesh
    features: FeatureFile
    path: str  # the feature file, for messages

    @classmethod
    def load(cls, normalized_glb, features_h5) -> "SourceAsset":
        return cls(load_mesh(normalized_glb), read_features(features_h5), str(features_h5))

    def nn_reference(self) -> dict:
        """Colours of the full-resolution source at dense samples of its feature mesh (raw features)."""
        return reference_colours(self.mesh, self.features.vertices, self.features.faces, self.features.features,
                                 NN_SAMPLES, 0)
