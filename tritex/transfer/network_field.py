"""The network's colour field: a trained checkpoint made usable, and its field over one target.

The target's features go through the model's PCA into a triplane, the network runs once, and
its head turns the value at each point into a colour (`tritex.model.heads`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import torch

from tritex.features import FeatureConfig
from tritex.features.pca import PCA
from tritex.features.store import FeatureFile
from tritex.model.checkpoint import REGENERATE, check_state, load_checkpoint
from tritex.model.network import ModelConfig, TriTexNet
from tritex.model.triplane import project
from tritex.runtime.device import pick_device
from tritex.runtime.errors import CheckpointError, MeshError
from tritex.model.nn_reference import source_colours
from tritex.transfer.source_asset import SourceAsset


@dataclass
class LoadedModel:
    """A checkpoint made usable: network on its device, PCA, and the NN reference."""

    path: str
    checkpoint: dict
    net: TriTexNet | None
    pca: PCA
    device: torch.device

    @property
    def resolution(self) -> int:
        return int(self.checkpoint["train_config"]["resolution"])

    @property
    def pe_frequencies(self) -> int:
        return int(self.checkpoint["train_config"]["pe_frequencies"])


def load_model(path, device: str = "auto") -> LoadedModel:
    """A checkpoint made usable, every part checked before the network is built: the file's structure
    (`load_checkpoint`), then its weights against a network of its config built on PyTorch's meta
    device, which allocates nothing, so a config asking for a network the file does not hold costs nothing."""
    ckpt = load_checkpoint(path)
    try:
        cfg = ModelConfig.from_dict(ckpt["model_config"])
    except ValueError as exc:
        raise CheckpointError(path, f"malformed model checkpoint: model_config: {exc}; {REGENERATE}") from None
    with torch.device("meta"):
        expected = TriTexNet(cfg).state_dict()
    check_state(path, ckpt["model_state"], expected)
    dev = pick_device(device)
    net = TriTexNet(cfg).to(dev)
    net.load_state_dict(ckpt["model_state"])
    net.eval()
    return LoadedModel(str(path), ckpt, net, PCA.from_dict(ckpt["pca"]), dev)


def check_features_match(model: LoadedModel, features: FeatureFile, path) -> None:
    """Targets must be described by the same backend and settings the model was trained on."""
    want = model.checkpoint.get("features") or {}
    for key in ("backend", "config_hash"):
        if key in want and str(features.attrs.get(key)) != str(want[key]):
            raise MeshError(
                path,
                f"features were made with {key}={features.attrs.get(key)!r} but model {model.path} "
                f"expects {want[key]!r}; recompute the target's features with the model's settings",
            )


def network_field(model: LoadedModel, features: FeatureFile, batch_size: int = 65536, source: SourceAsset | None = None):
    """The network's colour field for one target: the triplane is built and run once.

    The colour head's values are the colours. The source-point head's are points of the source
    (its normalized frame), which take the source's own colour at the closest surface point: of
    the full-resolution source when `source` is given, else of the nearest of the dense surface
    samples the checkpoint carries (its nn reference).
    """
    reduced = model.pca.apply(features.features).astype(np.float32)
    planes_in = project(features.vertices, features.faces, reduced, model.resolution, model.pe_frequencies)
    with torch.no_grad():
        planes = model.net(torch.from_numpy(planes_in).to(model.device))

    def values(points: np.ndarray) -> np.ndarray:
        out = np.empty((len(points), 3), np.float32)
        with torch.no_grad():
            for i in range(0, len(points), batch_size):
                chunk = torch.from_numpy(np.asarray(points[i : i + batch_size], np.float32)).to(model.device)
                out[i : i + batch_size] = model.net.query(planes, chunk).cpu().numpy()
        return out

    if model.net.head.trains_on_colours:
        return values
    lookup = source_point_colours(model, source)
    return lambda points: model.net.head.colours(values(points), lookup)


def source_point_colours(model: LoadedModel, source: SourceAsset | None):
    """Colours of source points: the full-resolution source's texel at the closest surface point,
    or without the source's files the colour of the nearest sample of the checkpoint's reference."""
    if source is not None:
        return lambda points: source_colours(source.mesh, points)
    from scipy.spatial import cKDTree

    ref = model.checkpoint["nn"]
    tree = cKDTree(np.asarray(ref["points"], np.float64))
    colors = np.asarray(ref["colors"], np.float32)
    return lambda points: colors[tree.query(np.asarray(points, np.float64))[1]]


def feature_config_from_settings(attrs: dict, path, device: str) -> FeatureConfig:
    """The FeatureConfig recorded in a feature file's or a checkpoint's `settings` (JSON)."""
    if "settings" not in attrs:
        raise MeshError(path, "no feature settings recorded; transfer prepared targets with --features")
    try:
        settings = json.loads(attrs["settings"])
    except (TypeError, ValueError):
        raise MeshError(path, "its feature settings are not valid JSON") from None
    fields = FeatureConfig.__dataclass_fields__
    return FeatureConfig(**{k: (tuple(v) if isinstance(v, list) and k != "backends" else v) for k, v in settings.items() if k in fields}, device=device)


def feature_config_from_model(model: LoadedModel, device: str) -> FeatureConfig:
    return feature_config_from_settings(model.checkpoint.get("features") or {}, model.path, device)
