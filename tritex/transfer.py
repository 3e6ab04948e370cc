"""Transfer: a trained source model colours a target from the target's own features.

Two colour fields share one interface, so they can always be compared:
- `network`: the target's features -> the model's PCA -> triplane -> one network pass -> MLP at points;
- `nn` (the paper's "w/o network" baseline): each point takes the colour of the source vertex
  nearest in feature space.
The network's field can be snapped to a flat-coloured source's palette (`palette="source"`), so
a transfer only ever uses colours the source has.
A field is a function from points in the target's normalized frame to display sRGB colours.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from .bake import bake_texture, bake_vertex_colors, export_glb
from .features import FeatureConfig, extract_features, feature_attrs
from .features.pca import PCA
from .features.store import FeatureFile, read_features
from .io import Mesh, MeshError, load_mesh
from .model import ModelConfig, TriTexNet
from .train import load_checkpoint, pick_device
from .triplane import project

METHODS = ("network", "nn")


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
    ckpt = load_checkpoint(path)
    dev = pick_device(device)
    net = TriTexNet(ModelConfig.from_dict(ckpt["model_config"])).to(dev)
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


def network_field(model: LoadedModel, features: FeatureFile, batch_size: int = 65536):
    """The network's colour field for one target: the triplane is built and run once."""
    reduced = model.pca.apply(features.features).astype(np.float32)
    planes_in = project(features.vertices, features.faces, reduced, model.resolution, model.pe_frequencies)
    with torch.no_grad():
        planes = model.net(torch.from_numpy(planes_in).to(model.device))

    def color_fn(points: np.ndarray) -> np.ndarray:
        out = np.empty((len(points), 3), np.float32)
        with torch.no_grad():
            for i in range(0, len(points), batch_size):
                chunk = torch.from_numpy(np.asarray(points[i : i + batch_size], np.float32)).to(model.device)
                out[i : i + batch_size] = model.net.query(planes, chunk).cpu().numpy()
        return out

    return color_fn


def nn_field(model: LoadedModel, features: FeatureFile):
    """Each point takes the colour of the source sample nearest in feature space.

    The target is sampled like the source was (its vertices plus dense surface samples with
    interpolated features); a query point takes the colour of its nearest target sample.
    """
    from scipy.spatial import cKDTree

    from .train import surface_samples

    ref = model.checkpoint["nn"]
    source_tree = cKDTree(np.asarray(ref["features"], np.float32))
    source_colors = np.asarray(ref["colors"], np.float32)
    reduced = model.pca.apply(features.features).astype(np.float32)
    points, feats = surface_samples(
        np.asarray(features.vertices, np.float64), np.asarray(features.faces, np.int64), reduced,
        int(ref.get("samples", 0)), int(ref.get("seed", 0)),
    )
    sample_colors = source_colors[source_tree.query(feats)[1]]
    geometry_tree = cKDTree(points)

    def color_fn(query: np.ndarray) -> np.ndarray:
        return sample_colors[geometry_tree.query(np.asarray(query, np.float64))[1]]

    return color_fn


PALETTES = ("source", "none")
PALETTE_MAX_COLORS = 256


def source_palette(colors: np.ndarray, max_colors: int = PALETTE_MAX_COLORS) -> np.ndarray | None:
    """The source's distinct 8-bit colours when it has at most `max_colors` of them, else None.

    Flat-coloured sources (vertex-coloured low-poly assets) get exactly their colours. A painted
    texture gets None, no snapping: a k-means palette of such a texture was measured to make the
    result less sharp and its histogram further from the source (Blub, Spot: README, "Measured
    results").
    """
    colors = np.asarray(colors, np.float64).reshape(-1, 3)
    distinct = np.unique(np.round(np.clip(colors, 0, 1) * 255), axis=0) / 255.0
    return distinct.astype(np.float32) if len(distinct) <= max_colors else None


def preset_palette(model: LoadedModel) -> str:
    """The palette setting of the preset the model was trained with, so a by-hand transfer matches the workflow's."""
    from .config import resolve

    return resolve({"preset": model.checkpoint.get("preset", "cpu")})["transfer"]["palette"]


def palette_snapped(color_fn, palette: np.ndarray):
    """A colour field whose every colour is replaced by the nearest palette colour (in sRGB)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(np.asarray(palette, np.float64))
    palette = np.asarray(palette, np.float32)

    def snapped(points: np.ndarray) -> np.ndarray:
        return palette[tree.query(np.asarray(color_fn(points), np.float64))[1]]

    return snapped


def colour_field(model: LoadedModel, features: FeatureFile, method: str = "network", palette: str = "none"):
    """The colour field of `method`; palette "source" snaps the network's colours to a flat-coloured source's.

    The network regresses colours, so where it is unsure it outputs averages the source never
    had: blur at colour boundaries and a washed-out histogram. Snapping keeps where the network
    puts each colour and takes the colour itself from the source. It applies when the source has
    few distinct colours (`source_palette`); the nn baseline already returns source colours.
    """
    if palette not in PALETTES:
        raise ValueError(f"unknown palette {palette!r}; choose one of {', '.join(PALETTES)}")
    if method == "network":
        field = network_field(model, features)
        colors = source_palette(model.checkpoint["nn"]["colors"]) if palette == "source" else None
        if colors is not None:
            field = palette_snapped(field, colors)
        return field
    if method == "nn":
        return nn_field(model, features)
    raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")


def read_frame(path) -> np.ndarray:
    """`to_original` of a normalization JSON: normalized frame -> the asset's original frame."""
    try:
        data = json.loads(Path(path).read_text())
        matrix = np.asarray(data["to_original"], np.float64)
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise MeshError(path, f"cannot read normalization transform ({type(exc).__name__})") from None
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise MeshError(path, "normalization transform is not a finite 4x4 matrix")
    return matrix


@dataclass
class BakeSettings:
    mode: str = "texture"  # or "vertex"
    size: int = 512
    gutter: int = 4
    uv_mode: str = "auto"

    @classmethod
    def from_section(cls, bake: dict) -> "BakeSettings":
        """From a resolved config's `bake` section."""
        return cls(bake["mode"], int(bake["size"]), int(bake["gutter"]), bake["uv_mode"])


def bake(mesh: Mesh, color_fn, settings: BakeSettings) -> Mesh:
    if settings.mode == "vertex":
        return bake_vertex_colors(mesh.bare(), color_fn)
    if settings.mode == "texture":
        return bake_texture(mesh, color_fn, size=settings.size, uv_mode=settings.uv_mode, gutter=settings.gutter)
    raise ValueError(f"unknown bake mode {settings.mode!r} (texture or vertex)")


def transfer_one(
    model: LoadedModel,
    normalized_glb,
    features_h5,
    frame_json,
    out_glb,
    method: str = "network",
    settings: BakeSettings = BakeSettings(),
    palette: str = "none",
) -> Mesh:
    """Colour one prepared target and write it as GLB in the target's original frame."""
    features = read_features(features_h5)
    check_features_match(model, features, features_h5)
    mesh = load_mesh(normalized_glb)
    to_original = read_frame(frame_json) if frame_json else None
    baked = bake(mesh, colour_field(model, features, method, palette), settings)
    export_glb(baked, out_glb, to_original)
    return baked


def feature_settings_json(cfg: FeatureConfig) -> str:
    """The feature settings stored in each HDF5 file, so a raw target can be described the same way."""
    d = asdict(cfg)
    d.pop("device")
    return json.dumps(d, sort_keys=True, default=list)


def feature_config_from_model(model: LoadedModel, device: str) -> FeatureConfig:
    attrs = model.checkpoint.get("features") or {}
    if "settings" not in attrs:
        raise MeshError(model.path, "the model does not record its feature settings; transfer prepared targets with --features")
    settings = json.loads(attrs["settings"])
    fields = FeatureConfig.__dataclass_fields__
    return FeatureConfig(**{k: (tuple(v) if isinstance(v, list) and k != "backends" else v) for k, v in settings.items() if k in fields}, device=device)


def transfer_raw(model: LoadedModel, target, out_glb, method: str = "network", settings: BakeSettings = BakeSettings(),
                 palette: str = "none") -> Mesh:
    """The whole per-target chain for a raw file: normalize, simplify, features, field, bake, export."""
    from .config import resolve
    from .features.store import write_features
    from .mesh import normalize_file, simplify_file

    faces = resolve({"preset": model.checkpoint.get("preset", "cpu")})["simplify"]["faces"]
    fcfg = feature_config_from_model(model, str(model.device))
    with tempfile.TemporaryDirectory(prefix="tritex-transfer-") as tmp:
        tmp = Path(tmp)
        normalize_file(target, tmp / "normalized.glb", tmp / "frame.json")
        simplified = simplify_file(tmp / "normalized.glb", tmp / "simplified.glb", faces)
        feats = extract_features(simplified, fcfg)
        write_features(tmp / "features.h5", feats, simplified.vertices, simplified.faces,
                       feature_attrs(fcfg) | {"settings": feature_settings_json(fcfg)})
        return transfer_one(model, tmp / "normalized.glb", tmp / "features.h5", tmp / "frame.json", out_glb, method, settings,
                            palette)
