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
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from tritex.io import Mesh


@dataclass
class FeatureConfig:
    """Settings of every backend. Fields a backend does not use are ignored by it."""

    backends: list[str] = field(default_factory=lambda: ["geometric"])
    weights: dict[str, str] = field(default_factory=dict)  # weight key -> local directory
    views: int = 16  # Fibonacci views for the multi-view backends
    view_size: int = 224  # render size of `multiview` and `dino`
    seed: int = 0
    device: str = "cpu"
    eig_pairs: int = 64  # Laplacian eigenpairs for HKS / WKS
    # geometric
    hks_scales: int = 8
    wks_scales: int = 8
    curvature_scales: tuple[float, ...] = (0.05, 0.1, 0.2)  # diffusion radii / sqrt(surface area)
    sdf_rays: int = 16
    sdf_cone_deg: float = 30.0  # half-angle of the inward ray cone
    # multi-view rendering
    fov_deg: float = 40.0
    view_margin: float = 1.1  # bounding sphere radius * margin fills the field of view
    filter_sigmas: tuple[float, ...] = (1.0, 2.0, 4.0, 8.0)  # pixels at 224 px, scaled with size
    batch_size: int = 8  # views per network call (dino)
    # diff3f
    diff3f_size: int = 512
    diff3f_steps: int = 30
    diff3f_guidance: float = 7.0
    diff3f_up_block: int = 1
    diff3f_feature_steps: str = "final"  # "final": one step (diff3f_feature_step); "diff3f": weighted last 3/4
    diff3f_feature_step: int = -1  # denoising step index whose UNet features are kept (-1: the last)
    diff3f_dino_size: int = 448  # DINOv2 input size for the generated image (32 x 32 patches)
    diff3f_controlnet_scale: tuple[float, float] = (1.0, 1.0)  # depth, normal
    prompt: str = "a 3d model"
    prompt_suffix: str = ", best quality, highly detailed, photorealistic, photo"
    negative_prompt: str = "lowres, low quality, monochrome, watermark"


class MissingWeightsError(FileNotFoundError):
    """A weighted backend was asked for but its local weights directory is not there."""


# Where each weight key comes from (Hugging Face repository ids), for the error message.
WEIGHT_SOURCES = {
    "dino": "facebook/dinov2-small (CPU) or facebook/dinov2-base (the paper's ViT-B/14)",
    "sd": "runwayml/stable-diffusion-v1-5",
    "controlnet_depth": "lllyasviel/control_v11f1p_sd15_depth",
    "controlnet_normal": "lllyasviel/control_v11p_sd15_normalbae",
}

# A single `weights: {diff3f: ROOT}` entry stands for these subfolders of ROOT.
DIFF3F_SUBFOLDERS = ("sd", "controlnet_depth", "controlnet_normal", "dino")


def weights_dir(cfg: FeatureConfig, key: str, backend: str) -> Path:
    """The local model directory for weight `key`, or a MissingWeightsError saying what to do.

    Lookup: `cfg.weights[key]`; for diff3f's keys also `cfg.weights["diff3f"] / key`.
    A directory counts as a model when it holds `config.json` or `model_index.json`.
    """
    path = cfg.weights.get(key)
    if path is None and backend == "diff3f" and "diff3f" in cfg.weights:
        path = str(Path(cfg.weights["diff3f"]) / key)
    problem = None
    if path is None:
        problem = f"no weights configured for {key!r}"
    elif not Path(path).is_dir():
        problem = f"weights directory {path} does not exist"
    elif not any((Path(path) / name).is_file() for name in ("config.json", "model_index.json")):
        problem = f"{path} holds no config.json or model_index.json (not a downloaded model)"
    if problem is None:
        return Path(path)
    source = WEIGHT_SOURCES.get(key, key)
    raise MissingWeightsError(
        f"feature backend {backend!r}: {problem}. Download {source} "
        f"(e.g. `huggingface-cli download <repo> --local-dir /path`) and point the config at it: "
        f"features: {{backend: {backend}, weights: {{{key}: /path}}}}"
        + (f" (or weights: {{diff3f: ROOT}} with subfolders {', '.join(DIFF3F_SUBFOLDERS)})" if backend == "diff3f" else "")
        + ". The 'geometric' backend needs no weights."
    )


def _geometric(mesh: Mesh, cfg: FeatureConfig) -> np.ndarray:
    from .geometric import geometric_features

    return geometric_features(mesh, cfg)


def _multiview(mesh: Mesh, cfg: FeatureConfig) -> np.ndarray:
    from .multiview import multiview_features

    return multiview_features(mesh, cfg)


def _dino(mesh: Mesh, cfg: FeatureConfig) -> np.ndarray:
    weights_dir(cfg, "dino", "dino")  # fail before importing torch
    from .dino import dino_features

    return dino_features(mesh, cfg)


def _diff3f(mesh: Mesh, cfg: FeatureConfig) -> np.ndarray:
    for key in DIFF3F_SUBFOLDERS:
        weights_dir(cfg, key, "diff3f")  # fail before importing torch
    from .diff3f import diff3f_features

    return diff3f_features(mesh, cfg)


# name -> function(mesh, cfg) -> (V, d) float32. Backend modules load on first use, so
# importing this package pulls in neither torch nor the model libraries.
REGISTRY = {"geometric": _geometric, "multiview": _multiview, "dino": _dino, "diff3f": _diff3f}
VIEW_BACKENDS = ("multiview", "dino", "diff3f")


def extract_features(mesh: Mesh, cfg: FeatureConfig | None = None, backends: list[str] | None = None) -> np.ndarray:
    """(V, D) float32 features of `mesh`: the backends of `cfg` (or `backends`) concatenated in order."""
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
        f = np.asarray(REGISTRY[name](mesh, cfg), np.float32)
        if f.ndim != 2 or f.shape[0] != len(mesh.vertices):
            raise ValueError(f"backend {name!r} returned shape {f.shape}, expected ({len(mesh.vertices)}, d)")
        if not np.isfinite(f).all():
            raise ValueError(f"backend {name!r} produced non-finite features")
        parts.append(f)
    return np.concatenate(parts, axis=1)


def config_hash(cfg: FeatureConfig, backends: list[str] | None = None) -> str:
    """Stable 16-hex-digit hash of every setting that can change the features (not `device`)."""
    settings = asdict(cfg)
    settings.pop("device")
    if backends is not None:
        settings["backends"] = list(backends)
    blob = json.dumps(settings, sort_keys=True, default=list)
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
    "extract_features",
    "feature_attrs",
    "weights_dir",
]
