"""HDF5 feature files: one mesh's per-vertex features with the geometry they belong to.

Layout (the pipeline's contract):
  dataset features  [V, D] float16   (contiguous: features do not compress)
  dataset vertices  [V, 3] float32
  dataset faces     [F, 3] int32
  attrs backend (comma-joined names), version, dims (D), views, config_hash, channels (JSON names)
  group spectral    the Laplacian spectrum of the mesh (`tritex.features.spectral`)
Files are written to a temporary name and renamed, so a crash never leaves a partial file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tritex.runtime.atomic import atomic_path
from tritex.runtime.errors import MeshError
from tritex.runtime.safe_hdf5 import open_hdf5, read_array, read_attrs

from tritex.features.spectral import Spectral, read_spectral, write_spectral

REQUIRED_ATTRS = ("backend", "views", "config_hash")
FLOAT16_MAX = float(np.finfo(np.float16).max)


@dataclass
class FeatureFile:
    features: np.ndarray  # (V, D) float32
    vertices: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) int32
    attrs: dict
    spectral: Spectral | None = None

    @property
    def channels(self) -> list[str]:
        """Column names (stored since the spectral group was added; generic for older files)."""
        import json

        try:
            names = json.loads(self.attrs.get("channels", "[]"))
        except (TypeError, ValueError):
            names = []
        ok = isinstance(names, list) and len(names) == self.features.shape[1]
        return [str(n) for n in names] if ok else [f"feature{i}" for i in range(self.features.shape[1])]

    def require_spectral(self, path) -> Spectral:
        if self.spectral is None:
            raise MeshError(path, "feature file has no spectral group (made before correspondence existed); "
                                  "recompute it with `tritex features`")
        return self.spectral


def _version() -> str:
    try:
        import tritex

        return str(getattr(tritex, "__version__", "0"))
    except ImportError:
        return "0"


def write_features(path, features, vertices, faces, attrs: dict, spectral: Spectral | None = None) -> None:
    """Write one feature file atomically. `attrs` must hold backend, views and config_hash
    (e.g. `tritex.features.feature_attrs(cfg)`); version and dims are filled in here.
    `spectral` (the mesh's spectrum) goes into the `spectral` group."""
    features = np.asarray(features)
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    if features.ndim != 2:
        raise ValueError(f"features must be (V, D), got shape {features.shape}")
    if vertices.shape != (len(features), 3):
        raise ValueError(f"vertices must be ({len(features)}, 3) to match the features, got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be (F, 3), got shape {faces.shape}")
    if not np.isfinite(features).all():
        raise ValueError("features contain NaN or infinity")
    if features.size and np.abs(features).max() > FLOAT16_MAX:
        raise ValueError(f"features exceed the float16 range (|x| <= {FLOAT16_MAX:g}); normalise them first")
    missing = [k for k in REQUIRED_ATTRS if k not in attrs]
    if missing:
        raise ValueError(f"feature attrs lack {missing} (use tritex.features.feature_attrs(cfg))")
    import h5py

    meta = dict(attrs)
    meta["version"] = meta.get("version", _version())
    meta["dims"] = int(features.shape[1])
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("features", data=features.astype(np.float16))
            f.create_dataset("vertices", data=vertices.astype(np.float32))
            f.create_dataset("faces", data=faces.astype(np.int32))
            for key, value in meta.items():
                f.attrs[key] = value
            if spectral is not None:
                write_spectral(f, spectral)


def read_features(path) -> FeatureFile:
    """Read a feature file; MeshError names the file on anything missing, malformed, unsafe or unreadable.

    Through `tritex.runtime.safe_hdf5`: nothing outside the file is read, and each dataset only once its
    shape fits the mesh's counts (the vertices and faces datasets; the features and the spectral
    group must match them). Non-finite values and faces pointing at no vertex are refused, so no
    later stage computes a map or a GLB from them.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(path, "feature file not found")
    with open_hdf5(path, "HDF5 feature file") as f:
        for name in ("features", "vertices", "faces"):
            if name not in f:
                raise MeshError(path, f"feature file has no {name!r} dataset")
        vertices = np.asarray(read_array(f, "vertices", path, (None, 3), "f"), np.float32)
        faces = np.asarray(read_array(f, "faces", path, (None, 3), "iu"), np.int64)
        features = np.asarray(read_array(f, "features", path, (len(vertices), None), "f"), np.float32)
        attrs = read_attrs(f)
        try:
            spectral = read_spectral(f, len(vertices), path)
        except MeshError:
            raise  # it names the file already
        except ValueError as exc:
            raise MeshError(path, str(exc)) from None
    for name, values in (("features", features), ("vertices", vertices)):
        if not np.isfinite(values).all():
            raise MeshError(path, f"{name} hold NaN or infinite values in {int((~np.isfinite(values)).any(axis=1).sum()):,} rows")
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        bad = int(faces.min()) if faces.min() < 0 else int(faces.max())
        raise MeshError(path, f"face indices out of range: index {bad:,} with {len(vertices):,} vertices")
    return FeatureFile(features, vertices, faces.astype(np.int32), attrs, spectral)
