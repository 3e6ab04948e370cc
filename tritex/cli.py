"""`tritex` command line: one subcommand per pipeline stage. Parsing only; the work lives in the package."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tritex import __version__
from tritex.config.settings import CPU, DEFAULT_PRESET, DEFAULT_SEED, LEARNED_CHECKPOINTS, LEARNED_CHOICES, PRESETS
from tritex.transfer.methods import ALIGN_MODES, METHODS, NAMES, PALETTES

LIM, AUG, FEAT, TRI, BAKE, EVAL = CPU.limits, CPU.augment, CPU.features, CPU.triplane, CPU.bake, CPU.evaluation

COMMANDS = {}


def command(name: str, help: str):
    """Register a subcommand: `fn(sub)` adds arguments, the returned callable runs it."""

    def wrap(fn):
        COMMANDS[name] = (help, fn)
        return fn

    return wrap


def _set_threads(threads: int | None) -> None:
    """The job's threads for BLAS/OpenMP and torch, and OpenMP's wait policy (`tritex.runtime.threads`), before torch is imported."""
    from tritex.runtime.threads import configure

    configure(threads)


@command("normalize", "load any mesh, flatten its scene, clean it, centre it and scale its longest side to 1")
def _normalize(p):
    p.add_argument("mesh", help="input mesh (GLB/glTF, OBJ, PLY, OFF)")
    p.add_argument("out", help="output GLB in the normalized frame")
    p.add_argument("--transform", help="output JSON with the frame change and its inverse (default: OUT with .json "
                                        "in place of .glb, beside it)")
    p.add_argument("--rotate", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "Z"),
                   help="rotation in degrees about X, Y, Z applied before centring")
    p.add_argument("--require-appearance", action="store_true", help="fail if the mesh has no colour (sources)")
    p.add_argument("--max-faces", type=int, default=LIM.max_faces, help=f"face cap (limits.max_faces, default {LIM.max_faces})")
    p.add_argument("--max-texture-size", type=int, default=LIM.max_texture_size,
                   help=f"texture side cap in pixels (limits.max_texture_size, default {LIM.max_texture_size})")
    p.add_argument("--max-file-mb", type=float, default=LIM.max_file_mb, help=f"file size cap (limits.max_file_mb, default {LIM.max_file_mb})")
    p.add_argument("--max-texture-pixels", type=int, default=LIM.max_texture_pixels,
                   help=f"decoded base colour pixels, all textures together (limits.max_texture_pixels, default {LIM.max_texture_pixels})")
    p.add_argument("--max-images", type=int, default=LIM.max_images, help=f"images in one glTF file (limits.max_images, default {LIM.max_images})")
    p.add_argument("--max-instanced-faces", type=int, default=LIM.max_instanced_faces,
                   help=f"faces once instances are expanded (limits.max_instanced_faces, default {LIM.max_instanced_faces})")
    p.add_argument("--on-exceed", choices=["refuse", "simplify"], default=LIM.on_exceed,
                   help="over a cap: refuse the asset, or decimate geometry / downsample textures with a warning "
                        f"(limits.on_exceed, default {LIM.on_exceed})")

    def run(a):
        from tritex.runtime.errors import display_path
        from tritex.config.settings import Limits
        from tritex.geometry.stages import normalize_file

        limits = Limits(a.max_faces, a.max_texture_size, a.max_file_mb, a.on_exceed, a.max_texture_pixels, a.max_images,
                        a.max_instanced_faces)
        transform = a.transform or str(Path(a.out).with_suffix(".json"))
        if Path(transform).resolve() == Path(a.out).resolve():
            raise ValueError(f"{a.out}: the output GLB and its transform JSON would be one file; name the GLB .glb or give --transform")
        r = normalize_file(a.mesh, a.out, transform, a.rotate, a.require_appearance, limits=limits)
        print(f"normalized {display_path(a.mesh)}: {len(r.mesh.vertices)} vertices, {len(r.mesh.faces)} faces -> {display_path(a.out)}, "
              f"transform -> {display_path(transform)}")

    return run


@command("simplify", "decimate to a face budget for feature extraction (fast-simplification)")
def _simplify(p):
    p.add_argument("mesh")
    p.add_argument("out")
    p.add_argument("--faces", type=int, required=True, help="face budget")

    def run(a):
        from tritex.geometry.stages import simplify_file

        m = simplify_file(a.mesh, a.out, a.faces)
        print(f"simplified {a.mesh}: {len(m.faces)} faces (budget {a.faces}) -> {a.out}")

    return run


@command("augment", "write one preprocessing augmentation (scale and rotation) of a source")
def _augment(p):
    p.add_argument("mesh")
    p.add_argument("out")
    p.add_argument("--transform", required=True, help="output JSON with the variant's transform")
    p.add_argument("--index", type=int, required=True, help="variant number k")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED, help=f"(seed, default {DEFAULT_SEED})")
    p.add_argument("--scale", type=float, nargs=2, default=AUG.scale, metavar=("MIN", "MAX"),
                   help=f"scale range (augment.scale, default {AUG.scale[0]} {AUG.scale[1]})")
    p.add_argument("--rotation", type=float, default=AUG.rotation_deg,
                   help=f"max rotation in degrees about each axis (augment.rotation_deg, default {AUG.rotation_deg})")
    p.add_argument("--anisotropic", action="store_true", default=AUG.anisotropic,
                   help="draw a separate scale per axis (augment.anisotropic)")

    def run(a):
        from tritex.config.settings import Augment
        from tritex.geometry.stages import augment_file

        cfg = Augment(count=AUG.count, scale=tuple(a.scale), rotation_deg=a.rotation, anisotropic=a.anisotropic)
        augment_file(a.mesh, a.out, a.transform, a.index, cfg, a.seed)
        print(f"augmented {a.mesh} variant {a.index} -> {a.out}")

    return run


def _settings(text: str) -> dict:
    """`--settings` as config sections: a JSON object, else a one-line error naming the option."""
    import json

    from tritex.runtime.errors import ConfigError

    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"--settings: not valid JSON ({exc})") from None
    if not isinstance(value, dict):
        raise ConfigError(f"--settings: expected a JSON object of config sections, e.g. '{{\"train\": {{\"steps\": 500}}}}', got {text.strip()[:40]!r}")
    return value


def _key_values(items) -> dict:
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"expected KEY=DIR, got {item!r}")
        out[key] = value
    return out


@command("features", "per-vertex semantic features of a mesh into HDF5 (backends: geometric, multiview, dino, diff3f)")
def _features(p):
    p.add_argument("mesh", help="mesh (normally the simplified one)")
    p.add_argument("out", help="output HDF5 file")
    p.add_argument("--backend", action="append", default=None,
                   help=f"feature backend; repeat to concatenate (features.backend, default: the preset's, {' '.join(FEAT.backend)} for cpu)")
    p.add_argument("--weights", action="append", metavar="KEY=DIR", help="local weights directory, e.g. dino=/models/dinov2-small")
    p.add_argument("--views", type=int, default=FEAT.views, help=f"views for the multi-view backends (features.views, default {FEAT.views})")
    p.add_argument("--view-size", type=int, default=FEAT.view_size, help=f"(features.view_size, default {FEAT.view_size})")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED, help=f"(seed, default {DEFAULT_SEED})")
    p.add_argument("--device", default="auto", help="torch device: auto (CUDA when there is one), cpu or cuda[:N]")

    def run(a):
        from tritex.features import FeatureConfig, extract_to_file
        from tritex.geometry.mesh_io import load_mesh
        from tritex.runtime.device import pick_device

        cfg = FeatureConfig(backends=a.backend or list(FEAT.backend), weights=_key_values(a.weights), views=a.views,
                            view_size=a.view_size, seed=a.seed, device=str(pick_device(a.device)))
        mesh = load_mesh(a.mesh)
        feats = extract_to_file(mesh, cfg, a.out, str(a.mesh))
        print(f"features of {a.mesh}: {feats.shape[0]} vertices x {feats.shape[1]} dims ({','.join(cfg.backends)}) -> {a.out}")

    return run


@command("feature-picture", "PNG of the first 3 PCA components of a mesh's features, shown on the mesh")
def _feature_picture(p):
    p.add_argument("features", help="HDF5 feature file")
    p.add_argument("out", help="output PNG")
    p.add_argument("--size", type=int, default=256, help="picture side in pixels")

    def run(a):
        from tritex.report.gallery import feature_picture

        feature_picture(a.features, a.out, a.size)
        print(f"feature picture of {a.features} -> {a.out}")

    return run


@command("learned", "ULRSSM's learned features at a feature file's spectral vertices, the correspondence's descriptor, HDF5")
def _learned(p):
    p.add_argument("features", help="the mesh's feature file (with its spectral group, the mesh the map is fitted on)")
    p.add_argument("out", help="output HDF5 (results/learned/{checkpoint}/{asset}.h5)")
    p.add_argument("--checkpoint", required=True, choices=LEARNED_CHECKPOINTS,
                   help="the vendored ULRSSM checkpoint: the workflow passes the one the config's correspond: learned "
                        "picks (auto: by the category's kind)")

    def run(a):
        from tritex.features.learned import learned_file

        rows = learned_file(a.features, a.out, a.checkpoint)
        print(f"learned features of {a.features} ({a.checkpoint}): {len(rows)} spectral vertices -> {a.out}")

    return run


@command("triplane", "project a mesh's per-vertex features onto the three orthographic planes (HDF5)")
def _triplane(p):
    p.add_argument("features", help="HDF5 feature file (its vertices and faces are projected)")
    p.add_argument("out", help="output HDF5 file with dataset 'triplane' [3, 2D+P, R, R]")
    p.add_argument("--resolution", type=int, default=TRI.resolution, help=f"(triplane.resolution, default {TRI.resolution})")
    p.add_argument("--dims", type=int, default=FEAT.dims, help=f"PCA width of the features before projection (features.dims, default {FEAT.dims})")
    p.add_argument("--pe-frequencies", type=int, default=TRI.pe_frequencies, help=f"(triplane.pe_frequencies, default {TRI.pe_frequencies})")

    def run(a):
        from tritex.model.triplane import project_feature_file

        planes = project_feature_file(a.features, a.out, a.resolution, a.dims, a.pe_frequencies)
        print(f"triplane of {a.features}: {tuple(planes.shape)} -> {a.out}")

    return run


@command("train", "train one source's model from its textured mesh and the features of it and its variants")
def _train(p):
    p.add_argument("source", help="the normalized, textured source mesh (full resolution)")
    p.add_argument("out", help="output model checkpoint (.pt)")
    p.add_argument("--features", nargs="+", required=True, help="feature files: the source's first, then its variants'")
    p.add_argument("--transforms", nargs="*", default=[], help="augmentation JSONs of the variants, in the same order")
    p.add_argument("--normalization", help="the source's normalization JSON (stored in the checkpoint)")
    p.add_argument("--preset", default=DEFAULT_PRESET, choices=list(PRESETS), help=f"(default {DEFAULT_PRESET})")
    p.add_argument("--settings", action="append", default=[],
                   help="JSON of config sections overriding the preset (train, model, triplane, features, seed); "
                        "repeatable, later ones laid over earlier ones")
    p.add_argument("--steps", type=int, help=f"override train.steps (default: the preset's, {CPU.train.steps} for cpu)")
    p.add_argument("--no-mse", action="store_true", help="ablation: drop the MSE term")
    p.add_argument("--no-appearance", action="store_true", help="ablation: drop L_app")
    p.add_argument("--no-augment", action="store_true", help="ablation: no train-time augmentation")

    def run(a):
        from tritex.config.loading import deep_merge, resolve
        from tritex.runtime.threads import apply_torch
        from tritex.model.heads import HEADS
        from tritex.model.train import TrainConfig, train

        overrides = {}
        for text in a.settings:
            overrides = deep_merge(overrides, _settings(text))
        resolved = resolve({"preset": a.preset, **overrides})
        cfg = TrainConfig.from_sections(resolved)
        if a.steps is not None:
            cfg.steps = a.steps
        if a.no_mse:
            cfg.use_mse = False
        if a.no_appearance:
            cfg.appearance_weight = 0.0
            cfg.appearance_loss = "none"
        if a.no_augment:
            cfg.augment = False
        if not cfg.use_mse and cfg.appearance_weight == 0 and HEADS[resolved["model"]["head"]].trains_on_colours:
            raise ValueError("nothing to train: both MSE and L_app are off")
        apply_torch(a.threads)
        train(a.source, a.features, a.transforms, a.out, cfg, resolved["model"], a.normalization, a.preset,
              threads=a.threads)
        print(f"model -> {a.out}")

    return run


def _descriptor_arguments(p, default: str) -> None:
    """The learned start's descriptor, for the commands that compute a correspondence (`_descriptor`)."""
    p.add_argument("--learned", choices=LEARNED_CHOICES,
                   help=f"the learned start's descriptor, a spectral map beside the axiomatic one (correspond.learned; "
                        f"default: {default}, {CPU.correspond.learned} for cpu): auto, ULRSSM's checkpoint for --kind; a "
                        "checkpoint by name; none, the axiomatic map alone. Without learned files, the rows are computed here")
    p.add_argument("--kind", help="what the source and target are (quadrupeds, humanoids, fish, birds, ...), for --learned "
                                  "auto (default: none given, an unknown kind: dt4d)")
    p.add_argument("--learned-source", help="the source's learned feature file (`tritex learned`), with --learned-target: "
                                            "the descriptor read instead of computed (default: their checkpoint)")
    p.add_argument("--learned-target", help="the target's learned feature file, by the same checkpoint")


def _descriptor(a, preset_setting: str) -> tuple[str | None, tuple[str, str] | None]:
    """(checkpoint, learned files) of the descriptor arguments: the checkpoint is None for the axiomatic
    channels, and for learned files given without --learned (they name their own)."""
    from tritex.config.settings import learned_checkpoint

    files = (a.learned_source, a.learned_target)
    if any(files) and not all(files):
        raise ValueError("--learned-source and --learned-target go together: give both, or neither")
    if not any(files):
        return learned_checkpoint(a.learned or preset_setting, a.kind or ""), None
    if a.learned == "none":
        raise ValueError("--learned none is the axiomatic descriptor: leave out --learned-source and --learned-target")
    return (learned_checkpoint(a.learned, a.kind or "") if a.learned else None), files


@command("transfer", "colour prepared or raw targets from a source (a trained model, or its prepared files) and bake them to GLB")
def _transfer(p):
    p.add_argument("model", help="model checkpoint (.pt) for --method network (nn may use one too); for fmap and nn "
                                 "without a model, the source's normalized GLB (with --source-features)")
    p.add_argument("target", help="target mesh: the raw file, or with --features the normalized GLB")
    p.add_argument("out", help="output GLB")
    p.add_argument("--also", nargs=2, action="append", default=[], metavar=("TARGET", "OUT"),
                   help="more targets for the same source (loaded once); repeatable")
    p.add_argument("--features", help="the target's feature file (prepared target; needs --frame)")
    p.add_argument("--frame", help="the target's normalization JSON, to map the result back to its original frame")
    p.add_argument("--method", choices=NAMES,
                   help=f"colour field (transfer.method; default: the preset's, {CPU.transfer.method} for cpu: "
                        + "; ".join(f"{m.name}: {m.summary}" for m in METHODS.values()) + ")")
    p.add_argument("--source-mesh", help="the source's normalized textured GLB (when MODEL is a checkpoint)")
    p.add_argument("--source-features", help="the source's feature file: needed by fmap, nn without a model, and --align auto")
    p.add_argument("--align", choices=ALIGN_MODES,
                   help=f"auto: align the target to the source's frame first ({', '.join(m.name for m in METHODS.values() if m.aligns)}); "
                        f"transfer.align, default: the preset's ({CPU.transfer.align} for cpu) when --source-features is given, else none")
    p.add_argument("--map", dest="map_in", help="a saved correspondence (`tritex correspond`) to use instead of computing one")
    p.add_argument("--map-out", help="save the correspondence computed here (prepared targets)")
    _descriptor_arguments(p, "the preset's")
    p.add_argument("--palette", choices=PALETTES,
                   help="source: snap the network's colours to a flat-coloured source's own colours; none: keep them "
                        f"as regressed (transfer.palette, default: the preset's, {CPU.transfer.palette} for cpu)")
    p.add_argument("--preset", default=DEFAULT_PRESET, choices=list(PRESETS),
                   help=f"the preset whose transfer defaults and simplification budget apply, when MODEL is not a "
                        f"checkpoint (which records its own; default {DEFAULT_PRESET})")
    p.add_argument("--bake-mode", default=BAKE.mode, choices=["texture", "vertex"], help=f"(bake.mode, default {BAKE.mode})")
    p.add_argument("--bake-size", type=int, default=BAKE.size, help=f"(bake.size, default {BAKE.size})")
    p.add_argument("--gutter", type=int, default=BAKE.gutter, help=f"(bake.gutter, default {BAKE.gutter})")
    p.add_argument("--uv-mode", default=BAKE.uv_mode, choices=["auto", "own", "xatlas"], help=f"(bake.uv_mode, default {BAKE.uv_mode})")
    p.add_argument("--device", default="auto", help="torch device: auto (CUDA when there is one), cpu or cuda[:N]")

    def run(a):
        from tritex.config.loading import resolve
        from tritex.config.settings import Bake
        from tritex.transfer.apply import transfer_one, transfer_raw
        from tritex.transfer.network_field import load_model
        from tritex.transfer.source_asset import SourceAsset

        is_checkpoint = a.model.endswith(".pt")
        model = load_model(a.model, a.device) if is_checkpoint else None
        resolved = resolve({"preset": model.checkpoint.get("preset", a.preset) if model is not None else a.preset})
        preset = resolved["transfer"]
        from_preset, a.method = a.method is None, a.method or preset["method"]
        source_mesh = a.source_mesh or (None if is_checkpoint else a.model)
        has_source = bool(source_mesh and a.source_features)
        lacks = METHODS[a.method].missing(model is not None, has_source)
        if lacks:
            given = "a checkpoint" if model is not None else f"{a.model} (not a .pt checkpoint)"
            which = f"--method {a.method}" + (" (the preset's transfer.method)" if from_preset else "")
            other = "; or --method network to colour from the checkpoint alone" if model is not None else ""
            raise ValueError(f"{which} needs {lacks}, got {given}: give the source's normalized GLB and --source-features{other}")
        source = SourceAsset.load(source_mesh, a.source_features) if has_source else None
        align = a.align or (preset["align"] if a.source_features else "none")
        if align == "auto" and source is None:
            raise ValueError("--align auto needs the source's files (--source-mesh with a checkpoint, and --source-features)")
        settings = Bake(mode=a.bake_mode, size=a.bake_size, gutter=a.gutter, uv_mode=a.uv_mode)
        a.palette = a.palette or preset["palette"]
        checkpoint, files = _descriptor(a, resolved["correspond"]["learned"])
        if files and not a.features:
            raise ValueError("--learned-source and --learned-target are a prepared target's files (with --features)")
        if a.features:
            if a.also:
                raise ValueError("--also works with raw targets only; prepared targets run one per call")
            transfer_one(model, a.target, a.features, a.frame, a.out, a.method, settings, a.palette, source, align,
                         a.map_in, a.map_out, checkpoint=checkpoint, learned_files=files)
            print(f"transferred {a.model} onto {a.target} ({a.method}) -> {a.out}")
            return
        for target, out in [(a.target, a.out), *a.also]:
            transfer_raw(model, target, out, a.method, settings, a.palette, source, align, a.preset, checkpoint)
            print(f"transferred {a.model} onto {target} ({a.method}) -> {out}")

    return run


@command("correspond", "dense map of a target onto its source from their feature files (functional maps), HDF5")
def _correspond(p):
    p.add_argument("source_features", help="the source's feature file (with its spectral group)")
    p.add_argument("target_features", help="the target's feature file")
    p.add_argument("out", help="output map HDF5 (results/maps/{category}/{source}/{target}.h5)")
    _descriptor_arguments(p, f"the {DEFAULT_PRESET} preset's")

    def run(a):
        from tritex.features.learned import descriptor_rows
        from tritex.features.store import read_features
        from tritex.transfer.correspond import write_map
        from tritex.transfer.fmap_field import correspondence

        checkpoint, files = _descriptor(a, PRESETS[DEFAULT_PRESET].correspond.learned)
        source, target = read_features(a.source_features), read_features(a.target_features)
        rows, made_by = descriptor_rows(checkpoint, source, target, a.source_features, a.target_features, files)
        dense = correspondence(source, target, a.source_features, a.target_features, learned=rows, checkpoint=made_by)
        write_map(a.out, dense)
        print(f"map of {a.target_features} onto {a.source_features} (descriptor {dense.descriptor}): "
              f"start {dense.start}, {100 * dense.torn:.1f}% edges torn -> {a.out}")

    return run


@command("map-picture", "PNG of a correspondence: the target painted with the source surface coordinates it maps to, beside the source")
def _map_picture(p):
    p.add_argument("source", help="the source's normalized GLB")
    p.add_argument("target", help="the target's normalized GLB")
    p.add_argument("source_features", help="the source's feature file")
    p.add_argument("target_features", help="the target's feature file")
    p.add_argument("map", help="the map file")
    p.add_argument("out", help="output PNG")
    p.add_argument("--size", type=int, default=256, help="picture side in pixels")

    def run(a):
        from tritex.report.gallery import map_picture

        map_picture(a.source, a.target, a.source_features, a.target_features, a.map, a.out, a.size)
        print(f"map picture of {a.map} -> {a.out}")

    return run


@command("run", "one-shot: texture targets from one source without a config (runs the workflow in --out)")
def _run(p):
    p.add_argument("--source", required=True, help="the textured source mesh")
    p.add_argument("--target", nargs="+", required=True, help="one or more target meshes")
    p.add_argument("--out", required=True, help="output directory: DIR/<target stem>.glb, caches in DIR/results")
    p.add_argument("--method", choices=NAMES,
                   help=f"colour field (transfer.method; default: the preset's, {CPU.transfer.method} for cpu)")
    p.add_argument("--preset", default=DEFAULT_PRESET, choices=list(PRESETS), help=f"(default {DEFAULT_PRESET})")
    p.add_argument("--kind", help="what the source and targets are (quadrupeds, humanoids, fish, birds, ...): picks the learned "
                                  "checkpoint of correspond: learned auto (default: none given, an unknown kind: dt4d)")
    p.add_argument("--cores", type=int, default=2, help="CPU cores for the Snakemake run")
    p.add_argument("--settings", default="{}", help='JSON of config sections to override, e.g. \'{"train": {"steps": 500}}\'')

    def run(a):
        from tritex.oneshot import run as run_oneshot

        for path in run_oneshot(a.source, a.target, a.out, a.method, a.preset, a.cores, overrides=_settings(a.settings), kind=a.kind):
            print(path)

    return run


@command("sheet", "shaded renders of a mesh from 4 views side by side (PNG), for the report")
def _sheet(p):
    p.add_argument("mesh")
    p.add_argument("out")
    p.add_argument("--size", type=int, default=256, help="side of each view in pixels")
    p.add_argument("--views", type=int, default=4, help="views around the mesh")

    def run(a):
        from tritex.report.gallery import asset_sheet

        asset_sheet(a.mesh, a.out, a.size, a.views)
        print(f"sheet of {a.mesh} -> {a.out}")

    return run


@command("gallery", "HTML gallery (index.html): 3D viewers of every result and the report pictures; opens from disk")
def _gallery(p):
    p.add_argument("out_dir")
    p.add_argument("--layout", required=True, help="JSON list of sections: {title, text, rows: [{label, pair, models, pictures}], "
                                                   "images: [{path, caption}]}, or - to read it from stdin")
    p.add_argument("--metrics", help="metrics CSV to show as a table")
    p.add_argument("--summary", help="summary CSV (category averages) to show as a table")
    p.add_argument("--scores", help="metrics CSV whose rows are shown beside each pair's viewers")
    p.add_argument("--standalone", help="also write the whole gallery as this one HTML file (for snakemake --report)")

    def run(a):
        import csv
        import json

        from tritex.report.gallery import build_gallery
        from tritex.report.viewer import standalone_page

        def read_csv(path):
            with open(path, newline="") as fh:
                return list(csv.DictReader(fh))

        sections = json.loads(sys.stdin.read() if a.layout == "-" else a.layout)
        for title, path in (("Metrics summary", a.summary), ("Metrics per pair", a.metrics)):
            if path:
                sections.append({"title": title, "table": read_csv(path)})
        index = build_gallery(a.out_dir, sections, metrics=read_csv(a.scores) if a.scores else None)
        print(f"gallery -> {index}")
        if a.standalone:
            print(f"gallery -> {standalone_page(index, a.standalone)}")

    return run


@command("scene-plan", "plan a scene: which unique meshes go to which category/source model (JSON manifest)")
def _scene_plan(p):
    p.add_argument("scene", help="scene file (GLB/glTF)")
    p.add_argument("out", help="output plan JSON")
    p.add_argument("--assign", required=True, help='JSON list of [glob, category, source], e.g. \'[["cow*", "quadrupeds", "spot"]]\'')

    def run(a):
        import json

        from tritex.scene.stylize import plan_scene, write_manifest

        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the plan's own warnings are printed below
            plan = plan_scene(a.scene, [tuple(r) for r in json.loads(a.assign)])
        for message in plan["warnings"]:
            print(f"warning: {message}", file=sys.stderr)
        write_manifest(a.out, plan)
        nodes = sum(len(p["nodes"]) for p in plan["parts"])
        print(f"{a.scene}: {len(plan['parts'])} parts for {nodes} nodes, {len(plan['unmatched_nodes'])} unmatched -> {a.out}")

    return run


@command("scene-extract", "write one planned part of a scene alone, in its local frame")
def _scene_extract(p):
    p.add_argument("scene")
    p.add_argument("plan")
    p.add_argument("part", help="part id from the plan")
    p.add_argument("out")

    def run(a):
        from tritex.scene.stylize import extract_part, load_manifest

        parts = {p["part"]: p for p in load_manifest(a.plan)["parts"]}
        if a.part not in parts:
            raise ValueError(f"{a.plan}: no part {a.part!r}")
        extract_part(a.scene, parts[a.part]["geometry"], a.out)
        print(f"part {a.part} of {a.scene} -> {a.out}")

    return run


@command("scene-assemble", "write the stylized scene: textured parts in place, hierarchy and transforms kept")
def _scene_assemble(p):
    p.add_argument("scene")
    p.add_argument("plan")
    p.add_argument("out")
    p.add_argument("--parts", nargs="*", default=[], help="textured part GLBs (.../parts/<part>/textured.glb)")

    def run(a):
        from pathlib import Path

        from tritex.scene.stylize import assemble_scene, load_manifest

        plan = load_manifest(a.plan)
        by_id = {Path(p).parent.name: p for p in a.parts}
        missing = [p["part"] for p in plan["parts"] if p["part"] not in by_id]
        if missing:
            raise ValueError(f"{a.plan}: no textured file given for parts {missing}")
        assemble_scene(a.scene, plan, by_id, a.out)
        print(f"stylized {a.scene} ({len(by_id)} parts) -> {a.out}")

    return run


@command("scene-picture", "render a scene from 2 views (PNG), for the report")
def _scene_picture(p):
    p.add_argument("scene")
    p.add_argument("out")
    p.add_argument("--size", type=int, default=384, help="side of each view in pixels")

    def run(a):
        from tritex.report.gallery import scene_views

        scene_views(a.scene, a.out, a.size)
        print(f"scene picture of {a.scene} -> {a.out}")

    return run


@command("evaluate-pair", "score one transfer: source and result from the same 10 views (+ GT metrics), JSON")
def _evaluate_pair(p):
    p.add_argument("source", help="the source's normalized GLB")
    p.add_argument("result", help="the transferred GLB (target's original frame)")
    p.add_argument("out", help="output JSON")
    p.add_argument("--frame", help="the target's normalization JSON")
    p.add_argument("--gt", help="textured ground truth of the target, in its original frame")
    p.add_argument("--label", nargs=4, metavar=("CATEGORY", "SOURCE", "TARGET", "METHOD"), required=True,
                   help="the pair as the config names it; SOURCE and METHOD must match the result's own record")
    p.add_argument("--size", type=int, default=EVAL.size, help=f"render size (evaluation.size, default {EVAL.size})")
    p.add_argument("--inception", default=EVAL.inception_weights, help="InceptionV3 weights file for SIFID (evaluation.inception_weights)")
    p.add_argument("--clip", default=EVAL.clip_weights, help="local CLIP model directory (evaluation.clip_weights)")
    p.add_argument("--device", default="auto", help="torch device: auto (CUDA when there is one), cpu or cuda[:N]")

    def run(a):
        from tritex.geometry.provenance import check_transfer
        from tritex.geometry.stages import read_transform

        category, source, target, expected = a.label
        method = check_transfer(a.result, expected, source)["method"]
        frame = read_transform(a.frame) if a.frame else None  # a bad file is refused before the renderer's imports
        from tritex.eval.evaluate import evaluate_pair
        from tritex.runtime.atomic import write_json_atomic
        from tritex.runtime.device import pick_device

        row = evaluate_pair(a.source, a.result, frame, a.gt, a.size, a.inception, a.clip, str(pick_device(a.device)))
        write_json_atomic(a.out, {"category": category, "source": source, "target": target, "method": method} | row)
        print(f"{category}/{source} -> {target}: " + ", ".join(f"{k}={v:.4g}" for k, v in row.items()))

    return run


@command("evaluate", "collect pair scores into metrics.csv and a per-category summary (category means, then their mean)")
def _evaluate(p):
    p.add_argument("pairs", nargs="*", help="JSON files from evaluate-pair")
    p.add_argument("--chunks", nargs="*", default=[], help="manifests of evaluate-pair chunks (tritex batch): their pairs that were scored")
    p.add_argument("--metrics", required=True, help="output metrics.csv")
    p.add_argument("--summary", required=True, help="output summary.csv")
    p.add_argument("--markdown", help="output summary table in markdown")

    def run(a):
        from tritex.eval.evaluate import METRIC_COLUMNS, markdown_table, read_pair_scores, write_table
        from tritex.runtime.atomic import write_bytes_atomic
        from tritex.runtime.batch import produced

        paths = list(a.pairs) + produced(a.chunks)
        if not paths:
            raise ValueError("no pair scores to collect: give evaluate-pair JSON files or chunk manifests")
        rows = [read_pair_scores(path) for path in paths]
        table = write_table(rows, a.metrics, a.summary)
        keys = [k for k in METRIC_COLUMNS if any(k in r for r in rows)]
        md = markdown_table(table["summary"], ["category", "method", "pairs", *keys])
        if a.markdown:
            write_bytes_atomic(a.markdown, md.encode())
        print(md)

    return run


@command("batch", "run one stage's per-target commands for a chunk of targets in this process, each cached and failing on its own")
def _batch(p):
    p.add_argument("stage", help="the stage's name, recorded in the manifest")
    p.add_argument("manifest", help="output JSON: every item's status (done, kept, failed, skipped) and error")
    p.add_argument("--items", required=True,
                   help="JSON list of {name, target, argv, inputs, outputs}, or - to read it from stdin")
    p.add_argument("--stamps", required=True, help="folder of the items' stamps (what each output was made from)")
    p.add_argument("--code-version", required=True, help="the stage's code version, part of every stamp")
    p.add_argument("--after", nargs="*", default=[], help="manifests of the stages this one reads (why an input is missing)")
    p.add_argument("--item-args", default="", help="arguments added to every item's command that change how it runs, "
                                                   "not what it writes (not part of the stamps)")
    p.add_argument("--outputs-check", default="", help="the chunk job's outputs_check param, kept in the manifest so "
                                                       "that the next plan sees a made output gone or replaced")

    def run(a):
        import json
        import shlex

        from tritex.runtime.batch import run_chunk

        items = json.loads(sys.stdin.read() if a.items == "-" else a.items)
        runtime = shlex.split(a.item_args) + (["--threads", str(a.threads)] if a.threads else [])
        run_chunk(main, a.stage, items, a.manifest, a.stamps, a.code_version, runtime_args=runtime, after=a.after,
                  outputs_check=a.outputs_check)

    return run


@command("failures", "list the targets that failed in chunked stages, each once, with the stage and the error")
def _failures(p):
    p.add_argument("manifests", nargs="*", help="chunk manifests (tritex batch), in stage order")
    p.add_argument("--out", required=True, help="output CSV: target, stage, item, error")

    def run(a):
        from tritex.runtime.batch import collect_failures
        from tritex.runtime.errors import warn

        rows = collect_failures(a.manifests, a.out)
        if rows:
            warn(f"{len(rows)} target(s) failed, listed in {a.out}: " + ", ".join(sorted(r["target"] for r in rows)[:10])
                 + (" ..." if len(rows) > 10 else ""))
        print(f"{len(rows)} failed targets -> {a.out}")

    return run


@command("fetch-objaverse", "download Objaverse objects by ID into the local cache as <cache>/<uid>.glb")
def _fetch_objaverse(p):
    p.add_argument("uids", nargs="+", metavar="UID", help="Objaverse IDs (32 hex characters; objaverse:<uid> also accepted)")
    p.add_argument("--cache", default="resources/objaverse", help="cache folder (default: resources/objaverse)")

    def run(a):
        from tritex.config.objaverse import fetch_command

        fetch_command(a.uids, a.cache)

    return run


@command("make-benchmark", "make ground-truth targets from textured meshes by semantics-keeping deformations")
def _make_benchmark(p):
    p.add_argument("config", help="YAML: {meshes: {name: path}, deformations: [aniso, warp, bend, remesh, rotate], seed, params}")
    p.add_argument("out_dir", help="output folder: <name>__<deformation>.glb (ground truth), ..._bare.glb (input), manifest.json")

    def run(a):
        from tritex.config.loading import load_yaml
        from tritex.eval.deform import make_benchmark

        rows = make_benchmark(load_yaml(a.config), a.out_dir)
        print(f"{len(rows)} ground-truth targets -> {a.out_dir}")

    return run


class _DefaultsShown(argparse.HelpFormatter):
    """--help shows every option's default (the settings tree's, where it mirrors a setting), unless its help says it."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or not action.option_strings or action.default in (None, False, argparse.SUPPRESS, []):
            return text
        return f"{text} (default: %(default)s)" if text else "(default: %(default)s)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tritex",
        description="TriTex: learn a texture from one textured mesh and transfer it to meshes of its category.",
    )
    parser.add_argument("--version", action="version", version=f"tritex {__version__}")
    subs = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (help_text, fn) in COMMANDS.items():
        sub = subs.add_parser(name, help=help_text, description=help_text, formatter_class=_DefaultsShown)
        sub.add_argument("--threads", type=int, default=None, help="CPU threads for torch (Snakemake passes {threads})")
        sub.set_defaults(run=fn(sub))
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    _set_threads(args.threads)  # before numpy and torch load their thread pools

    import warnings

    from tritex.runtime.errors import CheckpointError, ConfigError, MeshError, WriteError, one_line

    try:
        with warnings.catch_warnings():
            warnings.showwarning = lambda message, *rest, **kw: print(
                f"tritex {args.command}: warning: {message}", file=sys.stderr
            )
            args.run(args)
    except (MeshError, CheckpointError, ConfigError) as exc:
        print(f"tritex {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except WriteError as exc:
        print(f"tritex {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except (OSError, ValueError, RuntimeError) as exc:
        message = one_line(" ".join(str(exc).split()))  # one short line, whatever the library put in it
        print(f"tritex {args.command}: error: {type(exc).__name__}: {message}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
