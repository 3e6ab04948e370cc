"""Transfer: a trained source model colours a target from the target's own features.

Three colour fields share one interface, so they can always be compared:
- `network`: the target's features -> the model's PCA -> triplane -> one network pass -> MLP at points;
- `nn` (the paper's "w/o network" baseline): each point takes the colour of the source sample
  nearest in feature space (from the source's own files, or the reference a checkpoint carries);
- `fmap`: each point is pulled back through a dense correspondence (`tritex.transfer.correspond`) onto
  the source's full-resolution surface and takes the source's own texel there.
`network` and `nn` can first align the target to the source's frame (`align="auto"`), with
the similarity fit of the correspondence, so a target need not face the way its source does.
The network's field can be snapped to a flat-coloured source's palette (`palette="source"`), so
a transfer only ever uses colours the source has.
A field is a function from points in the target's normalized frame to display sRGB colours.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from tritex.transfer.bake import bake_texture, bake_vertex_colors, export_glb
from tritex.features import FeatureConfig, extract_features, extract_to_file
from tritex.features.pca import PCA
from tritex.features.store import FeatureFile, read_features
from tritex.runtime.errors import CheckpointError, MeshError
from tritex.geometry.mesh_io import load_mesh
from tritex.geometry.mesh import Mesh
from tritex.model.network import ModelConfig, TriTexNet
from tritex.model.checkpoint import REGENERATE, check_state, load_checkpoint
from tritex.runtime.device import pick_device
from tritex.transfer.nn_reference import NN_SAMPLES, reference_colours, source_colours, surface_samples
from tritex.config.settings import CPU, DEFAULT_PRESET
from tritex.model.triplane import project

METHODS = ("network", "nn", "fmap")
ALIGN_MODES = ("auto", "none")
# An alignment closer to the identity than this is not applied (the features would not change).
ALIGN_TOLERANCE = {"degrees": 1.0, "scale": 0.01, "shift": 0.005}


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


def model_head(model: LoadedModel) -> str:
    return model.net.cfg.head


def network_field(model: LoadedModel, features: FeatureFile, batch_size: int = 65536, source: "SourceAsset | None" = None):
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

    if model_head(model) == "colour":
        return values
    lookup = source_point_colours(model, source)
    return lambda points: lookup(values(points))


def source_point_colours(model: LoadedModel, source: "SourceAsset | None"):
    """Colours of source points: the full-resolution source's texel at the closest surface point,
    or without the source's files the colour of the nearest sample of the checkpoint's reference."""
    if source is not None:
        return lambda points: source_colours(source.mesh, points)
    from scipy.spatial import cKDTree

    ref = model.checkpoint["nn"]
    tree = cKDTree(np.asarray(ref["points"], np.float64))
    colors = np.asarray(ref["colors"], np.float32)
    return lambda points: colors[tree.query(np.asarray(points, np.float64))[1]]


def nearest_rows_exact(queries: np.ndarray, reference: np.ndarray, chunk: int = 1024, candidates: int = 4) -> np.ndarray:
    """Index of each query's nearest reference row, exact in float64 (`correspond.nearest_rows` is the
    float64 product alone, for the spectral embeddings, where a near tie is harmless).

    A k-d tree is slow in feature space's tens of dimensions (74 s for the nn of a 5k-face pair, 33k
    samples a side; 12 s here, both on one loaded AMD EPYC core): distances come from one matrix product
    per chunk of queries, in float32, and the few nearest candidates are then compared in float64, so
    rounding does not pick a farther row.
    """
    import torch

    reference = np.asarray(reference, np.float32)
    queries = np.asarray(queries, np.float32)
    k = min(candidates, len(reference))
    ref = torch.from_numpy(reference)
    squared = (ref * ref).sum(dim=1)
    out = np.empty(len(queries), np.int64)
    for start in range(0, len(queries), chunk):
        block = queries[start:start + chunk]
        approx = torch.addmm(squared[None, :], torch.from_numpy(block), ref.T, alpha=-2.0)
        near = torch.topk(approx, k, dim=1, largest=False).indices.numpy()
        exact = ((reference[near].astype(np.float64) - block[:, None, :].astype(np.float64)) ** 2).sum(axis=2)
        order = np.lexsort((near, exact), axis=1)[:, 0]  # nearest; the lower index on a tie, as a k-d tree
        out[start:start + chunk] = near[np.arange(len(block)), order]
    return out


def nearest_in_features(reference: dict, target_features: np.ndarray, features: FeatureFile):
    """Each query point takes the colour of the reference sample nearest in feature space.

    The target is sampled like the reference was (its vertices plus dense surface samples with
    interpolated features); a query point takes the colour of its nearest target sample.
    """
    from scipy.spatial import cKDTree

    source_colors = np.asarray(reference["colors"], np.float32)
    points, feats = surface_samples(
        np.asarray(features.vertices, np.float64), np.asarray(features.faces, np.int64),
        np.asarray(target_features, np.float32), int(reference.get("samples", 0)), int(reference.get("seed", 0)),
    )
    sample_colors = source_colors[nearest_rows_exact(feats, np.asarray(reference["features"], np.float32))]
    geometry_tree = cKDTree(points)

    def color_fn(query: np.ndarray) -> np.ndarray:
        return sample_colors[geometry_tree.query(np.asarray(query, np.float64))[1]]

    return color_fn


def nn_field(model: LoadedModel, features: FeatureFile):
    """The nn baseline from the reference a checkpoint carries (features in the model's PCA)."""
    return nearest_in_features(model.checkpoint["nn"], model.pca.apply(features.features), features)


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


def source_nn_field(source: SourceAsset, features: FeatureFile):
    """The nn baseline from the source's own files: no model, no PCA."""
    return nearest_in_features(source.nn_reference(), features.features, features)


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
    from tritex.config.loading import resolve

    return resolve({"preset": model.checkpoint.get("preset", DEFAULT_PRESET)})["transfer"]["palette"]


def palette_snapped(color_fn, palette: np.ndarray):
    """A colour field whose every colour is replaced by the nearest palette colour (in sRGB)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(np.asarray(palette, np.float64))
    palette = np.asarray(palette, np.float32)

    def snapped(points: np.ndarray) -> np.ndarray:
        return palette[tree.query(np.asarray(color_fn(points), np.float64))[1]]

    return snapped


def colour_field(model: LoadedModel | None, features: FeatureFile, method: str = "network", palette: str = "none",
                 source: SourceAsset | None = None, dense=None, path="<target>"):
    """The colour field of `method`; palette "source" snaps the network's colours to a flat-coloured source's.

    The network regresses colours, so where it is unsure it outputs averages the source never
    had: blur at colour boundaries and a washed-out histogram. Snapping keeps where the network
    puts each colour and takes the colour itself from the source. It applies when the source has
    few distinct colours (`source_palette`); nn and fmap already return source colours.
    `nn` uses the source's own files when `source` is given, else the model's reference; `fmap`
    needs `source` and the dense map `dense` (computed here when None).
    """
    if palette not in PALETTES:
        raise ValueError(f"unknown palette {palette!r}; choose one of {', '.join(PALETTES)}")
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if method in ("fmap", "nn") and source is None and (method == "fmap" or model is None):
        raise ValueError(f"method {method!r} needs the source's normalized mesh and feature file")
    if method == "network":
        if model is None:
            raise ValueError("method 'network' needs a trained model checkpoint")
        field = network_field(model, features, source=source)
        if model_head(model) == "source_point":
            return field  # copied colours: the source's own already
        colors = source_palette(model.checkpoint["nn"]["colors"]) if palette == "source" else None
        if colors is not None:
            field = palette_snapped(field, colors)
        return field
    if method == "nn":
        return source_nn_field(source, features) if source is not None else nn_field(model, features)
    if source.features.spectral is None or features.spectral is None:
        missing = source.path if source.features.spectral is None else path
        _warn(f"{missing}: no Laplacian spectrum, so no correspondence; fmap falls back to nn (nearest in feature space)")
        return source_nn_field(source, features)
    if dense is None:
        dense = correspondence(source.features, features, source.path, path)
    return fmap_field(source, features, dense)


def _warn(message: str) -> None:
    import sys

    print(f"warning: {message}", file=sys.stderr)


def correspondence(source: FeatureFile, target: FeatureFile, source_path="<source>", target_path="<target>", settings=None):
    """The dense map of `target` onto `source` from their feature files (`tritex.transfer.correspond`)."""
    from tritex.transfer.correspond import MapSettings, descriptors, fit_map, unmappable

    for key in ("backend", "config_hash"):
        if str(source.attrs.get(key)) != str(target.attrs.get(key)):
            raise MeshError(target_path, f"features were made with {key}={target.attrs.get(key)!r} but the source's "
                                         f"({source_path}) with {source.attrs.get(key)!r}; recompute them with the same settings")
    src_spec, tgt_spec = source.require_spectral(source_path), target.require_spectral(target_path)
    for spectral, path in ((src_spec, source_path), (tgt_spec, target_path)):
        problem = unmappable(spectral.coverage, spectral.shells)
        if problem:  # found before minutes of fitting, and before a collapsed alignment fails without a name
            raise MeshError(path, problem)
    dense = fit_map(src_spec, descriptors(source.features, source.channels, src_spec),
                    tgt_spec, descriptors(target.features, target.channels, tgt_spec),
                    (source.vertices, source.faces), (target.vertices, target.faces), settings or MapSettings())
    for w in dense.warnings:
        _warn(f"{target_path}: {w}")
    return dense


class MapLookup:
    """Points of a target (its normalized frame) -> the points of the full-resolution source they map to.

    A point moves with the target's registration onto the source (`tritex.transfer.correspond.deformed_points`)
    and takes its closest point on the source pieces its own piece is matched with (`tritex.geometry.pieces`).
    """

    def __init__(self, dense, source: SourceAsset, features: FeatureFile):
        from tritex.features.spectral import locate
        from tritex.geometry.pieces import piece_labels

        self.dense, self.source, self.features = dense, source, features
        self.target_piece, _ = piece_labels(features.vertices, features.faces)
        source_piece, _ = piece_labels(source.features.vertices, source.features.faces)
        centres = source.mesh.vertices[source.mesh.faces].mean(axis=1)  # full-resolution faces -> feature-mesh pieces
        self.face_piece = source_piece[locate(source.features.vertices, source.features.faces, centres)[0]]

    def surface(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(face, barycentrics) on the full-resolution source for each target point."""
        from tritex.transfer.correspond import deformed_points
        from tritex.features.spectral import locate
        from tritex.geometry.pieces import closest_on_pieces

        points = np.asarray(points, np.float64)
        if not len(points):
            return np.zeros(0, np.int64), np.zeros((0, 3))
        moved = deformed_points(self.dense, self.features.spectral, points)
        piece = self.target_piece[locate(self.features.vertices, self.features.faces, points)[0]]
        return closest_on_pieces(self.source.mesh.vertices, self.source.mesh.faces, self.face_piece, moved, piece,
                                 self.dense.allowed)

    def points(self, points: np.ndarray) -> np.ndarray:
        face, bary = self.surface(points)
        mesh = self.source.mesh
        return np.einsum("nk,nkd->nd", bary, mesh.vertices[mesh.faces[face]])


def fmap_field(source: SourceAsset, features: FeatureFile, dense):
    """Each query point takes the source's own texel where the map sends it (`MapLookup`)."""
    from tritex.render.images import albedo

    lookup = MapLookup(dense, source, features)

    def color_fn(points: np.ndarray) -> np.ndarray:
        face, bary = lookup.surface(points)
        return albedo(source.mesh, face, bary).astype(np.float32)

    return color_fn


def alignment_needed(transform: np.ndarray) -> bool:
    from tritex.transfer.correspond import rotation_angle_deg

    scale = float(np.cbrt(abs(np.linalg.det(transform[:3, :3]))))
    return (rotation_angle_deg(transform) > ALIGN_TOLERANCE["degrees"] or abs(scale - 1) > ALIGN_TOLERANCE["scale"]
            or float(np.linalg.norm(transform[:3, 3])) > ALIGN_TOLERANCE["shift"])


def aligned_target(features: FeatureFile, dense, cfg: FeatureConfig):
    """The target's feature file recomputed in its source's frame, and the transform used (None: not needed).

    Frame-dependent features (normals, positions, views) change with the frame, so they are
    extracted again on the moved mesh; the network and nn then see the target as the source stands.
    """
    from tritex.transfer.register import apply_affine
    from tritex.features import channel_names, spectrum_or_warning

    transform = dense.target_to_source
    if not alignment_needed(transform):
        return features, None
    moved = Mesh(apply_affine(transform, features.vertices).astype(np.float32), np.asarray(features.faces))
    feats = extract_features(moved, cfg, spectral=spectrum_or_warning(moved, cfg, "<aligned target>"))
    attrs = dict(features.attrs) | {"channels": json.dumps(channel_names(cfg, feats.shape[1]))}
    return FeatureFile(feats, moved.vertices, moved.faces, attrs, features.spectral), transform


def in_source_frame(color_fn, transform):
    """A field over the aligned target, queried with points of the target's own normalized frame."""
    if transform is None:
        return color_fn
    from tritex.transfer.register import apply_affine

    return lambda points: color_fn(apply_affine(transform, points))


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
    """The `bake` section; defaults from the settings tree (cpu preset)."""

    mode: str = CPU.bake.mode  # or "vertex"
    size: int = CPU.bake.size
    gutter: int = CPU.bake.gutter
    uv_mode: str = CPU.bake.uv_mode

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


def load_dense_map(map_h5, source: SourceAsset | None, features: FeatureFile):
    """A saved map, checked against the spectra it claims to connect."""
    from tritex.transfer.correspond import read_map

    target = features.spectral
    if target is None:
        raise MeshError(map_h5, "the target's feature file has no spectrum, so no map fits it; recompute both with `tritex features`")
    dense = read_map(map_h5, len(target.vertices))
    if source is not None and dense.source_face.size and dense.source_face.max() >= len(source.features.faces):
        raise MeshError(map_h5, "the map points at faces the source does not have; recompute it with `tritex correspond`")
    if source is not None:
        from tritex.geometry.pieces import piece_labels

        pieces = (piece_labels(features.vertices, features.faces)[1], piece_labels(source.features.vertices, source.features.faces)[1])
        if dense.allowed.shape != pieces:
            raise MeshError(map_h5, f"the map matches {dense.allowed.shape[0]} target and {dense.allowed.shape[1]} source "
                                    f"pieces, the feature files have {pieces[0]} and {pieces[1]}; recompute it with `tritex correspond`")
    return dense


def transfer_one(
    model: LoadedModel | None,
    normalized_glb,
    features_h5,
    frame_json,
    out_glb,
    method: str = "network",
    settings: BakeSettings = BakeSettings(),
    palette: str = "none",
    source: SourceAsset | None = None,
    align: str = "none",
    map_h5=None,
    map_out=None,
    label=None,
) -> Mesh:
    """Colour one prepared target and write it as GLB in the target's original frame.

    `source` (the prepared source) serves nn without a model, fmap, and `align="auto"`;
    `map_h5` is a saved correspondence (else it is computed when needed), `map_out` saves it.
    `label` is the file messages name (default `features_h5`; a raw target's own file, whose
    features live in a temporary folder).
    """
    from tritex.transfer.correspond import unmappable

    if align not in ALIGN_MODES:
        raise ValueError(f"unknown align mode {align!r}; choose one of {', '.join(ALIGN_MODES)}")
    label = features_h5 if label is None else label
    features = read_features(features_h5)
    if model is not None:
        check_features_match(model, features, label)
    mesh = load_mesh(normalized_glb)
    to_original = read_frame(frame_json) if frame_json else None
    wants_map = method == "fmap" or (align == "auto" and source is not None)
    dense, no_map = None, NO_MAP
    if map_h5:
        dense = load_dense_map(map_h5, source, features)
    elif wants_map and source is not None and source.features.spectral is not None and features.spectral is not None:
        problem = unmappable(features.spectral.coverage, features.spectral.shells) if method != "fmap" else None
        if problem:  # only aligning: the transfer goes on in the target's own frame
            no_map = f"cannot align: {problem}"
        else:
            dense = correspondence(source.features, features, source.path, label)
    if map_out and dense is not None:
        from tritex.transfer.correspond import write_map

        write_map(map_out, dense)
    field = target_field(model, features, method, palette, source, align, dense, label, no_map)
    baked = bake(mesh, field, settings)
    export_glb(baked, out_glb, to_original, transfer_record(model, source, features, method, palette, align, settings))
    return baked


NO_MAP = "no correspondence to align with (needs the source's feature file and both spectra)"


def target_field(model: LoadedModel | None, features: FeatureFile, method: str, palette: str, source: SourceAsset | None,
                 align: str, dense, path="<target>", no_map: str = NO_MAP):
    """The colour field a transfer bakes: points of the target's normalized frame -> display colours,
    the target first aligned to the source's frame where `align` is "auto" (network, nn)."""
    transform = None
    if align == "auto" and method != "fmap":
        if dense is None:
            _warn(f"{path}: {no_map}; transferring in the target's own frame")
        else:
            features, transform = aligned_target(features, dense, feature_config_for(model, source))
    return in_source_frame(colour_field(model, features, method, palette, source, dense, path), transform)


def transfer_record(model: LoadedModel | None, source: SourceAsset | None, features: FeatureFile, method: str,
                    palette: str, align: str, settings: BakeSettings) -> dict:
    """The provenance of one transfer (`tritex.geometry.provenance`): its method, its source, and a hash of the
    settings that shaped it, only those the method uses (fmap neither aligns nor snaps)."""
    from dataclasses import asdict

    from tritex.geometry.provenance import make_record

    uses_model = method == "network" or (method == "nn" and source is None)
    snaps = method == "network" and model_head(model) == "colour"
    shaped = {
        "method": method,
        "align": align if method != "fmap" else "none",
        "palette": palette if snaps else None,
        "bake": asdict(settings),
        "model": model.checkpoint.get("settings_hash") if uses_model else None,
        "source_features": source.features.attrs.get("config_hash") if source is not None else None,
        "target_features": features.attrs.get("config_hash"),
    }
    name = Path(source.path).stem if source is not None else Path(model.path).stem
    return make_record("transfer", name, shaped, method=method)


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


def feature_config_for(model: LoadedModel | None, source: SourceAsset | None) -> FeatureConfig:
    """How targets are described: as the model was trained, else as the source's feature file was made."""
    if model is not None:
        return feature_config_from_model(model, str(model.device))
    return feature_config_from_settings(source.features.attrs, source.path, "cpu")


def prepare_raw(target, folder: Path, faces: int, fcfg: FeatureConfig) -> tuple[Path, Path, Path]:
    """normalize, simplify and features of a raw target into `folder`: (normalized GLB, features, frame JSON)."""
    from tritex.geometry.stages import normalize_file, simplify_file

    normalize_file(target, folder / "normalized.glb", folder / "frame.json")
    simplified = simplify_file(folder / "normalized.glb", folder / "simplified.glb", faces)
    extract_to_file(simplified, fcfg, folder / "features.h5", str(target))
    return folder / "normalized.glb", folder / "features.h5", folder / "frame.json"


def transfer_raw(model: LoadedModel | None, target, out_glb, method: str = "network", settings: BakeSettings = BakeSettings(),
                 palette: str = "none", source: SourceAsset | None = None, align: str = "none", preset: str = DEFAULT_PRESET) -> Mesh:
    """The whole per-target chain for a raw file: normalize, simplify, features, field, bake, export.

    fmap refuses a target it cannot map before the chain runs (`correspond.check_mappable_file`)."""
    from tritex.config.loading import resolve
    from tritex.transfer.correspond import check_mappable_file

    if method == "fmap":
        check_mappable_file(target)
    preset = model.checkpoint.get("preset", preset) if model is not None else preset
    faces = resolve({"preset": preset})["simplify"]["faces"]
    fcfg = feature_config_for(model, source)
    with tempfile.TemporaryDirectory(prefix="tritex-transfer-") as tmp:
        prepared = prepare_raw(target, Path(tmp), faces, fcfg)
        return transfer_one(model, *prepared, out_glb, method, settings, palette, source, align, label=str(target))
