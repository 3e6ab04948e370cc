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

    rows = spectral_rows(read_features(features_path).require_spectral(features_path), features_path, checkpoint)
    write_learned(out, rows, checkpoint)
    return rows


def spectral_rows(spectral, path, checkpoint: str) -> np.ndarray:
    """The learned rows of a spectral mesh (a feature file's, `path`), or MeshError naming it; rounded to the
    file's float32, so a map from rows made in the process is the map from the stage's files."""
    from tritex.features.ulrssm import learned_features

    try:
        rows = learned_features(spectral.vertices, spectral.faces, checkpoint)
    except (ValueError, RuntimeError, ArithmeticError, IndexError, np.linalg.LinAlgError) as exc:
        raise MeshError(path, f"its spectral mesh ({len(spectral.vertices):,} vertices, {len(spectral.faces):,} faces) "
                              f"takes no learned features ({type(exc).__name__}: {exc})") from None
    if rows.shape != (len(spectral.vertices), WIDTH) or not np.isfinite(rows).all():
        raise MeshError(path, "its spectral mesh gives non-finite learned features (a degenerate surface)")
    return np.asarray(rows, np.float32).astype(np.float64)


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


def read_learned_pair(source_path, target_path, source_vertices: int, target_vertices: int) -> tuple[tuple[np.ndarray, np.ndarray], str]:
    """A source's and a target's learned rows and the one checkpoint that made both (else MeshError naming
    the target's file)."""
    source, source_checkpoint = read_learned(source_path, source_vertices)
    target, target_checkpoint = read_learned(target_path, target_vertices)
    if source_checkpoint != target_checkpoint:
        raise MeshError(target_path, f"made by checkpoint {target_checkpoint!r} but the source's ({source_path}) by "
                                     f"{source_checkpoint!r}; recompute them with one checkpoint")
    return (source, target), source_checkpoint


def descriptor_rows(checkpoint: str | None, source, target, source_path, target_path,
                    files: tuple | None = None) -> tuple[tuple[np.ndarray, np.ndarray] | None, str | None]:
    """(rows, checkpoint): the learned start's descriptor for a source and a target (feature files). With
    learned feature files `files` (the source's, the target's), their rows, made by `checkpoint` when one is
    named; else the ULRSSM `checkpoint`'s rows computed here; (None, None), the feature files' axiomatic
    channels, with neither.

    Why both: the workflow makes each mesh's rows once (rule learned) and hands over the files; a command run
    by hand computes them, so it maps with the descriptor its preset names instead of quietly falling back."""
    if not files and checkpoint is None:
        return None, None
    spectra = [f.require_spectral(p) for f, p in ((source, source_path), (target, target_path))]
    if not files:
        return (spectral_rows(spectra[0], source_path, checkpoint), spectral_rows(spectra[1], target_path, checkpoint)), checkpoint
    rows, made_by = read_learned_pair(*files, len(spectra[0].vertices), len(spectra[1].vertices))
    if checkpoint is not None and made_by != checkpoint:
        raise MeshError(files[1], f"made by checkpoint {made_by!r}, but the map is asked for {checkpoint!r}; "
                                  "recompute them with that checkpoint, or ask for theirs")
    return rows, made_by
