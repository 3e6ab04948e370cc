"""Learned feature files: ULRSSM's features (`tritex.features.ulrssm`) at the spectral vertices of one feature
file, the mesh the correspondence is fitted on, so the map reads them as its descriptor.

Why a stage of its own: DiffusionNet's operators and the network take seconds per mesh, and one source's rows
serve every target of its category. The file records the checkpoint and its weights' sha256, so rows made by
other weights are refused rather than matched against these.

Layout (the pipeline's contract, results/learned/{checkpoint}/{asset}.h5):
  dataset features  [n, 256] float32   unit rows, one per spectral vertex of the feature file
  attrs format, checkpoint, sha256 (of the checkpoint file), vertices (n)
"""

from __future__ import annotations

import numpy as np

from tritex.runtime.errors import MeshError

LEARNED_FORMAT = "tritex-learned/1"
WIDTH = 256


def learned_file(features_path, out, checkpoint: str) -> np.ndarray:
    """The learned features of a feature file's spectral mesh, written to `out` (the learned stage)."""
    from tritex.features.store import read_features
    from tritex.features.ulrssm import learned_features

    spectral = read_features(features_path).require_spectral(features_path)
    try:
        rows = learned_features(spectral.vertices, spectral.faces, checkpoint)
    except (ValueError, RuntimeError, ArithmeticError, IndexError, np.linalg.LinAlgError) as exc:
        raise MeshError(features_path, f"its spectral mesh ({len(spectral.vertices):,} vertices, {len(spectral.faces):,} faces) "
                                       f"takes no learned features ({type(exc).__name__}: {exc})") from None
    if rows.shape != (len(spectral.vertices), WIDTH) or not np.isfinite(rows).all():
        raise MeshError(features_path, "its spectral mesh gives non-finite learned features (a degenerate surface)")
    write_learned(out, rows, checkpoint)
    return rows


def write_learned(path, rows: np.ndarray, checkpoint: str) -> None:
    import h5py

    from tritex.features.ulrssm_weights import CHECKPOINTS
    from tritex.runtime.atomic import atomic_path

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("features", data=np.asarray(rows, np.float32))
            f.attrs["format"] = LEARNED_FORMAT
            f.attrs["checkpoint"] = checkpoint
            f.attrs["sha256"] = CHECKPOINTS[checkpoint].sha256
            f.attrs["vertices"] = int(len(rows))


def read_learned(path, vertices: int) -> tuple[np.ndarray, str]:
    """(rows (vertices, 256), checkpoint) of a learned feature file made for a spectral mesh of `vertices`
    vertices by a vendored checkpoint; MeshError naming the file otherwise."""
    from pathlib import Path

    from tritex.features.ulrssm_weights import CHECKPOINTS
    from tritex.runtime.safe_hdf5 import dataset_shape, open_hdf5, read_array, read_attrs

    if not Path(path).is_file():
        raise MeshError(path, "learned feature file not found; make it with `tritex learned`")
    with open_hdf5(path, "learned feature file") as f:
        attrs = read_attrs(f)
        if attrs.get("format") != LEARNED_FORMAT:
            raise MeshError(path, f"not a tritex learned feature file (expected format {LEARNED_FORMAT})")
        checkpoint = str(attrs.get("checkpoint"))
        if checkpoint not in CHECKPOINTS or attrs.get("sha256") != CHECKPOINTS[checkpoint].sha256:
            raise MeshError(path, f"made by checkpoint {checkpoint!r} with weights that are not the vendored ones; "
                                  "recompute it with `tritex learned`")
        shape = dataset_shape(f, "features", path)
        if shape[:1] != (vertices,):
            raise MeshError(path, f"made for another mesh ({shape[0] if shape else 0:,} spectral vertices, this one "
                                  f"has {vertices:,}); recompute it with `tritex learned`")
        rows = read_array(f, "features", path, (vertices, WIDTH), "f")
    if not np.isfinite(rows).all():
        raise MeshError(path, "learned features hold NaN or infinite values")
    return np.asarray(rows, np.float64), checkpoint


def read_learned_pair(source_path, target_path, source_vertices: int, target_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """A source's and a target's learned rows, made by one checkpoint (else MeshError naming the target's file)."""
    source, source_checkpoint = read_learned(source_path, source_vertices)
    target, target_checkpoint = read_learned(target_path, target_vertices)
    if source_checkpoint != target_checkpoint:
        raise MeshError(target_path, f"made by checkpoint {target_checkpoint!r} but the source's ({source_path}) by "
                                     f"{source_checkpoint!r}; recompute them with one checkpoint")
    return source, target
