"""Transfer's entry points: the colour field a method builds for one target, and the chain that bakes it.

The methods are records (`tritex.transfer.methods`): what each needs (a model, the source's files,
the dense map), whether it aligns and whether it snaps. `network` and `nn` can first align the
target to the source's frame (`align="auto"`, `tritex.transfer.align`); the network's colours can be
snapped to a flat-coloured source's palette (`palette="source"`, `tritex.transfer.palette`). Every
default comes from the settings tree's `transfer` and `bake` sections (the cpu preset).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from tritex.config.settings import CPU, DEFAULT_PRESET, Bake
from tritex.features import FeatureConfig, extract_to_file
from tritex.features.store import FeatureFile, read_features
from tritex.geometry.mesh import Mesh
from tritex.geometry.mesh_io import load_mesh
from tritex.geometry.stages import read_frame
from tritex.runtime.errors import warn
from tritex.transfer.align import aligned_target, in_source_frame
from tritex.transfer.bake import bake, export_glb
from tritex.transfer.fmap_field import correspondence, load_dense_map
from tritex.transfer.methods import ALIGN_MODES, PALETTES, method as method_record
from tritex.transfer.network_field import LoadedModel, check_features_match, feature_config_from_model, feature_config_from_settings
from tritex.transfer.palette import palette_snapped, source_palette
from tritex.transfer.source_asset import SourceAsset


def colour_field(model: LoadedModel | None, features: FeatureFile, method: str = CPU.transfer.method,
                 palette: str = CPU.transfer.palette, source: SourceAsset | None = None, dense=None, path="<target>"):
    """The colour field of `method`; palette "source" snaps the network's colours to a flat-coloured source's.

    The network regresses colours, so where it is unsure it outputs averages the source never
    had: blur at colour boundaries and a washed-out histogram. Snapping keeps where the network
    puts each colour and takes the colour itself from the source. It applies when the source has
    few distinct colours (`source_palette`) and the model's head regresses colours; the other
    methods already return source colours. `fmap` computes the dense map `dense` when it is None.
    """
    if palette not in PALETTES:
        raise ValueError(f"unknown palette {palette!r}; choose one of {', '.join(PALETTES)}")
    record = method_record(method)
    lacks = record.missing(model is not None, source is not None)
    if lacks:
        raise ValueError(f"method {method!r} needs {lacks}")
    field = record.build(model, features, source, dense, path)
    if snaps(record.name, model) and palette == "source":
        colors = source_palette(model.checkpoint["nn"]["colors"])
        if colors is not None:
            field = palette_snapped(field, colors)
    return field


def snaps(method: str, model: LoadedModel | None) -> bool:
    """Whether `palette` applies: the method snaps and the model's head regresses colours."""
    return model is not None and method_record(method).palette_applies(model.net.head)


def transfer_one(
    model: LoadedModel | None,
    normalized_glb,
    features_h5,
    frame_json,
    out_glb,
    method: str = CPU.transfer.method,
    settings: Bake = CPU.bake,
    palette: str = CPU.transfer.palette,
    source: SourceAsset | None = None,
    align: str = CPU.transfer.align,
    map_h5=None,
    map_out=None,
    label=None,
    checkpoint: str | None = None,
    learned_files=None,
) -> Mesh:
    """Colour one prepared target and write it as GLB in the target's original frame.

    `source` (the prepared source) serves nn without a model, fmap, and `align="auto"`;
    `map_h5` is a saved correspondence (else it is computed when needed, `map_out` saves it): its descriptor
    is the ULRSSM `checkpoint`'s learned rows, from the source's and the target's learned feature files
    `learned_files` when given (made by `checkpoint` when it is named), else computed here
    (`tritex.features.learned.descriptor_rows`); the axiomatic channels with neither.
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
    record = method_record(method)
    wants_map = record.uses_map(align)
    dense, no_map = None, NO_MAP
    if map_h5:
        dense = load_dense_map(map_h5, source, features)
    elif wants_map and source is not None and source.features.spectral is not None and features.spectral is not None:
        problem = unmappable(features.spectral.coverage, features.spectral.shells) if not record.needs_map else None
        if problem:  # only aligning: the transfer goes on in the target's own frame
            no_map = f"cannot align: {problem}"
        else:
            from tritex.features.learned import descriptor_rows

            rows, made_by = descriptor_rows(checkpoint, source.features, features, source.path, label, learned_files)
            dense = correspondence(source.features, features, source.path, label, learned=rows, checkpoint=made_by)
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
    if align == "auto" and method_record(method).aligns:
        if dense is None:
            warn(f"{path}: {no_map}; transferring in the target's own frame")
        else:
            features, transform = aligned_target(features, dense, feature_config_for(model, source))
    return in_source_frame(colour_field(model, features, method, palette, source, dense, path), transform)


def transfer_record(model: LoadedModel | None, source: SourceAsset | None, features: FeatureFile, method: str,
                    palette: str, align: str, settings: Bake) -> dict:
    """The provenance of one transfer (`tritex.geometry.provenance`): its method, its source, and a hash of the
    settings that shaped it, only those the method uses (fmap neither aligns nor snaps)."""
    from dataclasses import asdict

    from tritex.geometry.provenance import make_record

    record = method_record(method)
    uses_model = record.needs_model or (record.reference_stands_in and source is None)
    shaped = {
        "method": method,
        "align": align if record.aligns else "none",
        "palette": palette if snaps(method, model) else None,
        "bake": asdict(settings),
        "model": model.checkpoint.get("settings_hash") if uses_model else None,
        "source_features": source.features.attrs.get("config_hash") if source is not None else None,
        "target_features": features.attrs.get("config_hash"),
    }
    name = Path(source.path).stem if source is not None else Path(model.path).stem
    return make_record("transfer", name, shaped, method=method)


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


def transfer_raw(model: LoadedModel | None, target, out_glb, method: str = CPU.transfer.method, settings: Bake = CPU.bake,
                 palette: str = CPU.transfer.palette, source: SourceAsset | None = None, align: str = CPU.transfer.align,
                 preset: str = DEFAULT_PRESET, checkpoint: str | None = None) -> Mesh:
    """The whole per-target chain for a raw file: normalize, simplify, features, field, bake, export; a
    correspondence's descriptor is the ULRSSM `checkpoint`'s learned rows (None: the axiomatic channels).

    fmap refuses a target it cannot map before the chain runs (`correspond.check_mappable_file`)."""
    from tritex.config.loading import resolve
    from tritex.transfer.correspond import check_mappable_file

    if method_record(method).needs_map:
        check_mappable_file(target)
    preset = model.checkpoint.get("preset", preset) if model is not None else preset
    faces = resolve({"preset": preset})["simplify"]["faces"]
    fcfg = feature_config_for(model, source)
    with tempfile.TemporaryDirectory(prefix="tritex-transfer-") as tmp:
        prepared = prepare_raw(target, Path(tmp), faces, fcfg)
        return transfer_one(model, *prepared, out_glb, method, settings, palette, source, align, label=str(target),
                            checkpoint=checkpoint)
