"""Cache keys: every cache under results/bench/work lives under the key of the code and settings that
made it; and the cached tiny trained model that inference timings use (its quality is irrelevant)."""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path

from benchenv import REPO
from mesh_sets import mesh_file

# What trains a model from prepared files, and what prepares them (normalize, simplify, features).
TRAIN_MODULES = ["tritex.model.train", "tritex.config.loading"]
PREPARE_MODULES = ["tritex.geometry.stages", "tritex.features"]


def cache_key(settings: dict, modules: list[str]) -> str:
    """16 hex digits: the settings as canonical JSON, and the source of `modules`: `tritex.*` modules with
    everything they import (tritex/runtime/codeversion.py, as the workflow's rule versions), or repo-relative files
    (`benchmarks/mesh_sets.py`). A cache stored under its key is reused only by the same code and settings."""
    from tritex.runtime.codeversion import modules_digest

    h = hashlib.sha256(json.dumps(settings, sort_keys=True, separators=(",", ":"), default=str).encode())
    h.update(modules_digest([m for m in modules if m.startswith("tritex")], REPO / "tritex").encode())
    for rel in sorted(m for m in modules if not m.startswith("tritex")):
        h.update(rel.encode() + b"\0" + (REPO / rel).read_bytes())
    return h.hexdigest()[:16]


def repo_rel(path) -> str:
    """A path as a cache setting: relative to the repository where it lies inside it."""
    path = Path(path).resolve()
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def tiny_model(work: Path, source_path, steps: int, view_bank: int = 12, threads: int = 2) -> Path:
    """Train a cpu-preset model on one source for a few steps (cached in work/<cache key>/model.pt).

    Uses the package's own path: normalize, simplify, geometric features, `tritex.model.train.train`
    without augmented variants, so the checkpoint is the same kind the workflow writes."""
    from tritex.config.loading import resolve
    from tritex.features import FeatureConfig, extract_to_file
    from tritex.geometry.stages import normalize_file, simplify_file
    from tritex.model.train import TrainConfig, train

    settings = {"source": repo_rel(source_path), "steps": steps, "view_bank": view_bank, "preset": "cpu"}
    work = Path(work) / cache_key(settings, TRAIN_MODULES + PREPARE_MODULES)
    model = work / "model.pt"
    if model.exists():
        return model
    work.mkdir(parents=True, exist_ok=True)
    resolved = resolve({"preset": "cpu"})
    normalize_file(source_path, work / "source.glb", work / "source.json", require_appearance=True)
    simplified = simplify_file(work / "source.glb", work / "source_simplified.glb", resolved["simplify"]["faces"])
    fcfg = FeatureConfig(backends=resolved["features"]["backend"])
    extract_to_file(simplified, fcfg, work / "source.h5", str(source_path))
    cfg = TrainConfig.from_sections(resolved)
    cfg.steps, cfg.view_bank, cfg.checkpoint_every = steps, view_bank, max(steps, 1)
    train(work / "source.glb", [work / "source.h5"], [], model, cfg, resolved["model"], work / "source.json", "cpu",
          log=io.StringIO())
    return model


def shared_tiny_model(out_dir, quick: bool) -> Path:
    """The tiny Spot model that bench_stages and bench_scaling share (results/bench/work/tiny_model)."""
    return tiny_model(Path(out_dir) / "work" / "tiny_model", mesh_file("quadrupeds/spot_cow.glb"), steps=2 if quick else 10)


def learned_beside(features_path: Path, checkpoint: str | None) -> Path | None:
    """A prepared mesh's learned feature file by `checkpoint`, made once beside its feature file as the
    workflow's learned stage makes it; None for the axiomatic descriptor."""
    from tritex.features.learned import learned_file

    if checkpoint is None:
        return None
    path = Path(features_path).parent / f"learned_{checkpoint}.h5"
    if not path.exists():
        learned_file(features_path, path, checkpoint)
    return path
