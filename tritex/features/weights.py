"""Local model weights of the weighted backends (`dino`, `diff3f`): where each comes from and where it is looked up."""

from __future__ import annotations

from pathlib import Path

from tritex.features.feature_config import FeatureConfig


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
