"""Per-vertex semantic features: one config, one entry point, a registry of backends.

`extract_features(mesh, cfg)` runs the backends named in `cfg.backends` in order and
concatenates their (V, d) outputs into one (V, D) float32 array. Backends only see the
geometry (vertices and faces), never the appearance: a target has none.

Backends
- `geometric` (default, CPU, no weights): heat/wave kernel signatures, multi-scale mean
  curvature, thickness, normal, position; each channel standardised. D = 26 by default.
- `multiview` (CPU, no weights): Diff3F's render-filter-unproject machinery with a fixed
  multi-scale Gaussian-derivative filter bank in place of a network. D = 32 by default.
- `dino`: DINOv2 patch features of shaded and depth renders, unprojected. D = hidden size.
- `diff3f`: the paper's features (SD 1.5 + depth/normal ControlNets, UNet up-block 1, plus
  DINOv2 of the generated view). D = 1280 + 768 for the real models.

Weights (only `dino` and `diff3f` need them) come from local directories given in
`cfg.weights`; see `WEIGHT_SOURCES` and `weights_dir`.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

from tritex.geometry.mesh import Mesh
from tritex.config.settings import uses_views

from tritex.features.feature_config import FeatureConfig, effective_settings
from tritex.features.weights import DIFF3F_SUBFOLDERS, WEIGHT_SOURCES, MissingWeightsError, weights_dir


def _geometric(mesh: Mesh, cfg: FeatureConfig, spectral=None) -> np.ndarray:
    from tritex.features.geometric import geometric_features

    return geometric_features(mesh, cfg, spectral)


def _multiview(mesh: Mesh, cfg: FeatureConfig) -> np.ndarray:
    from tritex.features.multiview import multiview_features

    return multiview_features(mesh, cfg)


def _dino(mesh: Mesh, cfg: FeatureConfig) -> np.ndarray:
    weights_dir(cfg, "dino", "dino")  # fail before importing torch
    from tritex.features.dino import dino_features

    return dino_features(mesh, cfg)


def _diff3f(mesh: Mesh, cfg: FeatureConfig) -> np.ndarray:
    for key in DIFF3F_SUBFOLDERS:
        weights_dir(cfg, key, "diff3f")  # fail before importing torch
    from tritex.features.diff3f import diff3f_features

    return diff3f_features(mesh, cfg)


# name -> function(mesh, cfg) -> (V, d) float32. Backend modules load on first use, so
# importing this package pulls in neither torch nor the model libraries.
REGISTRY = {"geometric": _geometric, "multiview": _multiview, "dino": _dino, "diff3f": _diff3f}
VIEW_BACKENDS = tuple(name for name in REGISTRY if uses_views([name]))


def extract_features(mesh: Mesh, cfg: FeatureConfig | None = None, backends: list[str] | None = None,
                     spectral=None) -> np.ndarray:
    """(V, D) float32 features of `mesh`: the backends of `cfg` (or `backends`) concatenated in order.

    `spectral` (the mesh's `features.spectral.Spectral`) lends the geometric backend its eigenpairs.
    """
    cfg = FeatureConfig() if cfg is None else cfg
    names = list(cfg.backends if backends is None else backends)
    if not names:
        raise ValueError("no feature backends given")
    unknown = [n for n in names if n not in REGISTRY]
    if unknown:
        raise ValueError(f"unknown feature backend(s) {unknown}; known: {sorted(REGISTRY)}")
    if len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        raise ValueError("cannot compute features of a mesh with no vertices or faces")
    parts = []
    for name in names:
        f = np.asarray(REGISTRY[name](mesh, cfg, spectral) if name == "geometric" else REGISTRY[name](mesh, cfg), np.float32)
        if f.ndim != 2 or f.shape[0] != len(mesh.vertices):
            raise ValueError(f"backend {name!r} returned shape {f.shape}, expected ({len(mesh.vertices)}, d)")
        if not np.isfinite(f).all():
            raise ValueError(f"backend {name!r} produced non-finite features")
        parts.append(f)
    return np.concatenate(parts, axis=1)


def channel_names(cfg: FeatureConfig, width: int, backends: list[str] | None = None) -> list[str]:
    """A name per feature column: the geometric backend's own names, `<backend><i>` for the rest.

    The geometric block has a known width; one other backend takes the remaining columns. With
    several backends of unknown width the columns are named `feature<i>`.
    """
    from tritex.features.geometric import channel_names as geometric_names

    names = list(cfg.backends if backends is None else backends)
    geometric = geometric_names(cfg)
    others = [n for n in names if n != "geometric"]
    rest = width - len(geometric) * (len(names) - len(others))
    if len(others) > 1 or rest < 0:
        return [f"feature{i}" for i in range(width)]
    out = []
    for name in names:
        out += geometric if name == "geometric" else [f"{name}{i}" for i in range(rest)]
    return out


# Geometric channels that depend on the mesh's frame (not intrinsic to its surface).
FRAME_CHANNELS = ("normal_x", "normal_y", "normal_z", "x", "y", "z")


def settings_json(cfg: FeatureConfig) -> str:
    """The feature settings stored in each HDF5 file, so a raw target can be described the same way
    (those no backend of `cfg` reads are left out: they take their defaults)."""
    return json.dumps(effective_settings(cfg), sort_keys=True, default=list)


def spectrum_or_warning(mesh: Mesh, cfg: FeatureConfig, label: str):
    """The mesh's spectrum, or None with a one-line warning: features still work without one,
    and the correspondence falls back to the nearest neighbour in feature space."""
    import sys

    from tritex.features.spectral import compute_spectral

    try:
        spectral = compute_spectral(mesh.vertices, mesh.faces, cfg.spectral_pairs, cfg.spectral_min_vertices, cfg.seed)
        if spectral.non_manifold_edges:
            print(f"warning: {label}: {spectral.non_manifold_edges} non-manifold edges; the spectrum uses "
                  "robust-laplacian's tufted cover, which stays correct there", file=sys.stderr)
        return spectral
    except (ValueError, RuntimeError, np.linalg.LinAlgError) as exc:
        print(f"warning: {label}: no Laplacian spectrum ({exc}); correspondence on this mesh falls back to "
              "nearest neighbours in feature space", file=sys.stderr)
        return None


def extract_to_file(mesh: Mesh, cfg: FeatureConfig, out, label: str = "<mesh>") -> np.ndarray:
    """Features and spectrum of `mesh` written to one HDF5 file (the features stage)."""
    from tritex.features.store import write_features

    spectral = spectrum_or_warning(mesh, cfg, label)
    feats = extract_features(mesh, cfg, spectral=spectral)
    attrs = feature_attrs(cfg) | {"settings": settings_json(cfg),
                                  "channels": json.dumps(channel_names(cfg, feats.shape[1]))}
    write_features(out, feats, mesh.vertices, mesh.faces, attrs, spectral)
    return feats


def config_hash(cfg: FeatureConfig, backends: list[str] | None = None) -> str:
    """Stable 16-hex-digit hash of every setting that can change the features (`effective_settings`)."""
    blob = json.dumps(effective_settings(cfg, backends), sort_keys=True, default=list)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def feature_attrs(cfg: FeatureConfig, backends: list[str] | None = None) -> dict:
    """The HDF5 attributes that describe features made with `cfg` (see `store.write_features`)."""
    names = list(cfg.backends if backends is None else backends)
    return {
        "backend": ",".join(names),
        "views": cfg.views if any(n in VIEW_BACKENDS for n in names) else 0,
        "config_hash": config_hash(cfg, names),
    }


__all__ = [
    "FeatureConfig",
    "MissingWeightsError",
    "REGISTRY",
    "WEIGHT_SOURCES",
    "config_hash",
    "channel_names",
    "extract_features",
    "extract_to_file",
    "feature_attrs",
    "weights_dir",
]
