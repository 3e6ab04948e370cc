"""The correspondence method (fmap) against nn and nearest point on ground-truth targets.

Ground truth: `tritex.eval.deform.make_benchmark` copies of every UV-textured mesh the repo carries, and of
the thin clownfish and two vertex-coloured quadrupeds (resources/meshes, categories as its folders),
each first turned into the collection's canonical frame (+Y up, facing +Z: resources/meshes/keypoints.yaml),
under these deformations: aniso, warp, bend, remesh (another tessellation of the same surface), rotate
(a random rigid rotation of up to 180 degrees about a random axis), bend_rotate (the bend, then such a
rotation), turn10 and turn150 (twins turned 10 and 150 degrees about one oblique axis), and the part-wise
species differences of `tritex.eval.deform.PARTWISE` that the mesh's category has (longer legs, a longer
neck, a fatter body, a shorter tail, a larger head: parts stretched 1.4-1.6 times), plus the source
itself (self-transfer). Each mesh is a source; its targets are its own bare deformed copies, prepared
like the workflow prepares them (normalize, simplify, geometric features with the spectrum), coloured,
baked at 512^2 and written in the target's original frame. Methods:
  fmap          the dense correspondence (`tritex transfer --method fmap`), its spectral map from the cpu
                preset's descriptor (`correspond.learned`, --learned to choose; learned files made once per mesh)
  fmap, axiomatic  fmap from the feature files' axiomatic channels (`correspond.learned: none`), where the
                preset's descriptor is a learned one
  nn            nearest source sample in feature space, after the automatic alignment
                (`--method nn --align auto`, no model)
  nn, no align  the same without the alignment (rotated targets only, unless --no-align-row)
  nearest point each point takes the colour of the nearest source surface point in the
                normalized frame (200k area-uniform source samples)
  network       with --network-steps N: a cpu-preset model trained for N steps on the
                --network-meshes sources, transferred with --align auto (for the rotation check)
Scores: `tritex.eval.evaluate.evaluate_pair` (10 evaluation views, 256^2): PSNR (capped at 60 dB, which an
exact copy reaches), sharpness relative to ground truth, Lab-histogram distance to the source; means
within each category, then across categories. Goals (the cross-instance issue): fmap >= nearest point on
remesh; fmap within 3 dB of its own self-transfer on bend; fmap >= 25 dB on aniso and on every part-wise
deformation; no target loses more than 1 dB against its less-turned twin (turn150 against turn10, rotate
against self, bend_rotate against bend; PSNR capped at 40 dB there, where an exact copy's resampling
differences are invisible); and the earlier ones: fmap >= nn + 3 dB and >= nearest point + 2 dB,
sharpness >= 0.95, histogram no worse than nn's, >= 30 dB on self-transfer of the textured sources.

Run: .venv/bin/python benchmarks/bench_correspondence.py [--quick] [--meshes NAME ...] [--network-steps N]
Writes results/bench/correspondence.md, correspondence.csv (category means) and
correspondence_pairs.csv. Scores per target are cached under the work folder, keyed by a hash
of the code that makes them, so runs over subsets (e.g. two at once, one per core) add up. --quick: one mesh per category, bend and rotate only, 128^2 views.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchenv  # noqa: E402
import caches  # noqa: E402
import mesh_sets  # noqa: E402
import reporting  # noqa: E402
from bench_keypoints import load_collection  # noqa: E402
from tritex.eval.deform import PARTWISE  # noqa: E402
from tritex.transfer.methods import METHODS  # noqa: E402

# benchmark name -> (category, file under resources/meshes): every UV-textured mesh (MANIFEST.md), the thin
# symmetric clownfish, and two vertex-coloured quadrupeds with long legs and necks for the part-wise changes
TEXTURED = {
    "fish3": ("fish", "fish/quaternius_fish3.glb"),
    "horse": ("quadrupeds", "quadrupeds/quaternius_horse.glb"),
    "llama": ("quadrupeds", "quadrupeds/quaternius_llama.glb"),
    "blub": ("fish", "fish/blub.glb"),
    "fish2016": ("fish", "fish/quaternius_fish_2016.glb"),
    "bob": ("birds", "birds/bob_duck.glb"),
    "spot": ("quadrupeds", "quadrupeds/spot_cow.glb"),
    "fox": ("quadrupeds", "quadrupeds/khronos_fox.glb"),
    "cesium": ("humanoids", "humanoids/cesium_man.glb"),
    "kenney": ("humanoids", "humanoids/kenney_character.glb"),
    "man": ("humanoids", "humanoids/quaternius_man.glb"),
    "woman": ("humanoids", "humanoids/quaternius_woman.glb"),
    "zombie": ("humanoids", "humanoids/quaternius_zombie.glb"),
}
DEFORMATIONS = ["aniso", "warp", "bend", "remesh", "rotate", "bend_rotate", "turn10", "turn150", *PARTWISE]
ROTATE = {"rotate": {"max_deg": 180.0}}
ROTATED_PAIRS = {"rotate": "self", "bend_rotate": "bend", "turn150": "turn10"}  # turned target -> its less-turned twin
COLUMNS = ("psnr", "sharpness", "hist_to_source")


def prepare(raw, folder: Path, fcfg, faces: int):
    """The workflow's per-asset chain into `folder`/<cache key>: (normalized GLB, features, frame JSON)."""
    from tritex.transfer.apply import prepare_raw

    folder = folder / caches.cache_key({"raw": caches.repo_rel(raw), "faces": faces, "features": repr(fcfg)},
                                       ["tritex.transfer.apply", "tritex.eval.deform", "benchmarks/bench_correspondence.py"])
    done = (folder / "normalized.glb", folder / "features.h5", folder / "frame.json")
    if all(p.exists() for p in done):
        return done
    folder.mkdir(parents=True, exist_ok=True)
    return prepare_raw(raw, folder, faces, fcfg)


# The modules that make the scores: the methods, the features they read, the deformations and the scoring
# (with everything they import), and this script.
SCORED_MODULES = ["tritex.transfer.correspond", "tritex.transfer.apply", "tritex.eval.deform", "tritex.eval.evaluate", "tritex.eval.metrics",
                  "tritex.render.images", "tritex.transfer.bake", "benchmarks/bench_correspondence.py"]


def nearest_point(source_mesh, samples: int = 200000):
    import numpy as np
    import trimesh
    from scipy.spatial import cKDTree

    from tritex.render.images import albedo

    tm = trimesh.Trimesh(source_mesh.vertices, source_mesh.faces, process=False)
    points, face = trimesh.sample.sample_surface(tm, samples, seed=0)
    bary = trimesh.triangles.points_to_barycentric(tm.triangles[face], points)
    colors = albedo(source_mesh, face, bary).astype(np.float32)
    tree = cKDTree(points)
    return lambda query: colors[tree.query(np.asarray(query, np.float64))[1]]


PSNR_CAP = 60.0  # an exact copy scores infinite PSNR; means use this instead
ROTATION_CAP = 40.0


def scored(category, source, target, method, scores: dict) -> dict:
    row = {"category": category, "source": source, "target": target, "method": method, **scores}
    row["psnr"] = min(float(row["psnr"]), PSNR_CAP)
    return row


def main(argv=None):
    p = benchenv.parser(__doc__, "correspondence")
    p.add_argument("--meshes", nargs="+", choices=sorted(TEXTURED), help="source meshes (default: all textured)")
    p.add_argument("--deformations", nargs="+", choices=DEFORMATIONS, help="default: all (part-wise ones only where the category has the part)")
    p.add_argument("--network-steps", type=int, default=0, help="also train a network for this many steps (0: no network)")
    p.add_argument("--network-meshes", nargs="+", default=["spot"], choices=sorted(TEXTURED))
    p.add_argument("--eval-size", type=int, help="evaluation view size (default 256; quick 128)")
    p.add_argument("--cached-only", action="store_true",
                   help="report only the targets whose scores are cached for this code (no computing); lists the rest")
    p.add_argument("--no-align-row", action="store_true", help="score nn without alignment on every target (default: rotated ones)")
    p.add_argument("--learned", help="correspond.learned for the maps (auto, none, or a checkpoint; default: the cpu preset's)")
    a = p.parse_args(argv)
    benchenv.set_threads(a.threads)

    from tritex.transfer.bake import export_glb
    from tritex.config.loading import resolve
    from tritex.eval.deform import make_benchmark
    from tritex.eval.evaluate import evaluate_pair
    from tritex.features import FeatureConfig
    from tritex.geometry.stages import normalize_file
    from tritex.geometry.mesh_io import load_mesh
    from tritex.eval.metrics.protocol import average_by_category
    from tritex.config.settings import Bake
    from tritex.transfer.source_asset import SourceAsset
    from tritex.transfer.bake import bake
    from tritex.transfer.network_field import load_model
    from tritex.geometry.stages import read_frame, read_transform
    from tritex.transfer.apply import transfer_one
    from tritex.config.settings import learned_checkpoint

    names = a.meshes or (["blub", "spot", "bob", "kenney"] if a.quick else sorted(TEXTURED))
    deformations = a.deformations or (["bend", "bend_rotate"] if a.quick else DEFORMATIONS)
    size = a.eval_size or (128 if a.quick else 256)
    out = Path(a.out)
    work = out / "work" / "correspondence"
    resolved = resolve({"preset": "cpu"})
    fcfg = FeatureConfig(backends=resolved["features"]["backend"])
    faces = resolved["simplify"]["faces"]
    settings = Bake(**resolved["bake"])
    setting = a.learned or resolved["correspond"]["learned"]
    rows, timings, missing = [], [], []
    key = caches.cache_key({"size": size, "bake": resolved["bake"], "faces": faces, "features": repr(fcfg), "rotate": ROTATE,
                            "canonical": load_collection(), "learned": setting}, SCORED_MODULES)
    rotations = {e["file"]: e["rotate_y"] for e in load_collection().values()}
    for name in names:
        category, rel = TEXTURED[name]
        mine = [d for d in deformations if d not in PARTWISE or category in PARTWISE[d][1]]
        gt_dir = work / "gt" / name
        with_network = bool(a.network_steps and name in a.network_meshes)
        if a.cached_only:
            for deformation in ["self"] + mine:
                cache = work / "results" / f"{name}__{deformation}" / f"scores_{key}_{a.network_steps if with_network else 0}.json"
                if cache.exists():
                    cached = json.loads(cache.read_text())
                    rows += cached["rows"]
                    timings += cached["timings"]
                else:
                    missing.append(f"{name}/{deformation}")
            continue
        canonical = work / "canonical" / f"{name}_ry{rotations[rel]:g}.glb"  # the source in the collection's canonical frame
        if not canonical.exists():
            normalize_file(mesh_sets.mesh_file(rel), canonical, canonical.with_suffix(".json"), (0.0, rotations[rel], 0.0))
        manifest = make_benchmark({"meshes": {name: str(canonical)}, "deformations": mine, "seed": 0,
                                   "params": {k: v for k, v in ROTATE.items() if k in mine}}, gt_dir)
        for r in manifest:
            r["gt"], r["bare"] = gt_dir / r["gt"], gt_dir / r["bare"]
        source_files = prepare(canonical, work / "prepared" / name, fcfg, faces)
        checkpoint = learned_checkpoint(setting, category)  # the maps' descriptor, as the workflow's for the category
        source_learned = caches.learned_beside(source_files[1], checkpoint)
        source = SourceAsset.load(source_files[0], source_files[1])
        point_field = nearest_point(source.mesh)
        model = None
        if with_network:
            model_path = caches.tiny_model(work / "models" / f"{name}_{a.network_steps}", canonical, a.network_steps,
                                           view_bank=48, threads=a.threads)
            model = load_model(model_path, "cpu")
        targets = [("self", canonical, canonical)]
        targets += [(r["deformation"], r["bare"], r["gt"]) for r in manifest]
        for deformation, bare, gt in targets:
            results = work / "results" / f"{name}__{deformation}"
            cache = results / f"scores_{key}_{a.network_steps if model is not None else 0}.json"
            if cache.exists():
                cached = json.loads(cache.read_text())
                rows += cached["rows"]
                timings += cached["timings"]
                continue
            prepared = prepare(bare, work / "prepared" / f"{name}__{deformation}", fcfg, faces)
            results.mkdir(parents=True, exist_ok=True)
            first_row, first_timing = len(rows), len(timings)
            learned_files = (source_learned, caches.learned_beside(prepared[1], checkpoint)) if checkpoint else None
            frame = read_transform(prepared[2])
            runs = [("fmap", "fmap", "none", None, checkpoint), ("nn", "nn", "auto", None, checkpoint)]
            if checkpoint:
                runs.append(("fmap, axiomatic", "fmap", "none", None, None))
            if a.no_align_row or deformation in ROTATED_PAIRS:
                runs.append(("nn, no align", "nn", "none", None, None))
            if model is not None:
                runs.append(("network", "network", "auto", model, checkpoint))
            for label, method, align, m, descriptor in runs:
                glb = results / f"{label.replace(', ', '_').replace(' ', '_')}.glb"
                start = time.perf_counter()
                transfer_one(m, *prepared, glb, method, settings, "none", source, align, checkpoint=descriptor,
                             learned_files=learned_files if descriptor else None)
                timings.append({"source": name, "target": deformation, "method": label, "seconds": time.perf_counter() - start})
                rows.append(scored(category, name, deformation, label, evaluate_pair(source_files[0], glb, frame, gt, size)))
            glb = results / "nearest_point.glb"
            export_glb(bake(load_mesh(prepared[0]), point_field, settings), glb, read_frame(prepared[2]))
            rows.append(scored(category, name, deformation, "nearest point", evaluate_pair(source_files[0], glb, frame, gt, size)))
            print(" ".join(f"{r['source']}/{r['target']} {r['method']}: {r['psnr']:.2f} dB" for r in rows[first_row:]), flush=True)
            cache.write_text(json.dumps({"rows": rows[first_row:], "timings": timings[first_timing:]}))

    methods = list(dict.fromkeys(r["method"] for r in rows))
    deformed = [r for r in rows if r["target"] != "self"]
    summary = []
    for method in methods:
        mine = [r for r in deformed if r["method"] == method]
        means = average_by_category(mine, COLUMNS)
        for cat, values in means["per_category"].items():
            summary.append({"category": cat, "method": method, "pairs": values["n"], **{k: values[k] for k in COLUMNS}})
        summary.append({"category": "ALL", "method": method, "pairs": len(mine), **{k: means["overall"][k] for k in COLUMNS}})
    by_deformation = []
    for method in methods:
        for d in ["self"] + deformations:  # the means of what each source has
            mine = [r for r in rows if r["method"] == method and r["target"] == d]
            if mine:
                means = average_by_category(mine, COLUMNS)["overall"]
                by_deformation.append({"target": d, "method": method, "pairs": len(mine), **{k: means[k] for k in COLUMNS}})

    def overall(method, key):
        return next((s[key] for s in summary if s["category"] == "ALL" and s["method"] == method), float("nan"))

    textured_self = [r["psnr"] for r in rows if r["method"] == "fmap" and r["target"] == "self"]
    checks = [
        ("fmap >= nn + 3 dB (deformed, mean of categories)", overall("fmap", "psnr") >= overall("nn", "psnr") + 3,
         f"{overall('fmap', 'psnr'):.2f} vs {overall('nn', 'psnr'):.2f}"),
        ("fmap >= nearest point + 2 dB", overall("fmap", "psnr") >= overall("nearest point", "psnr") + 2,
         f"{overall('fmap', 'psnr'):.2f} vs {overall('nearest point', 'psnr'):.2f}"),
        ("fmap sharpness >= 0.95", overall("fmap", "sharpness") >= 0.95, f"{overall('fmap', 'sharpness'):.3f}"),
        ("fmap histogram <= nn's", overall("fmap", "hist_to_source") <= overall("nn", "hist_to_source"),
         f"{overall('fmap', 'hist_to_source'):.4f} vs {overall('nn', 'hist_to_source'):.4f}"),
        ("fmap self-transfer >= 30 dB on every textured source", bool(textured_self) and min(textured_self) >= 30,
         f"min {min(textured_self):.2f} dB" if textured_self else "none"),
    ]
    def psnr(method, source, target):
        return next((r["psnr"] for r in rows if (r["method"], r["source"], r["target"]) == (method, source, target)), None)

    def each(method, target):
        return {n: psnr(method, n, target) for n in names if psnr(method, n, target) is not None}

    remesh, nearest = each("fmap", "remesh"), each("nearest point", "remesh")
    if remesh:
        short = {n: nearest[n] - v for n, v in remesh.items() if v < nearest[n]}
        checks.append(("fmap >= nearest point on remesh, every source", not short,
                       ", ".join(f"{n} {-d:.2f} dB" for n, d in short.items()) or f"{len(remesh)} sources"))
    bent, selves = each("fmap", "bend"), each("fmap", "self")
    if bent:
        gap = {n: min(selves[n], ROTATION_CAP) - min(v, ROTATION_CAP) for n, v in bent.items() if n in selves}
        checks.append(("fmap on bend within 3 dB of its self-transfer (40 dB cap)", max(gap.values()) <= 3,
                       f"largest gap {max(gap.values()):.2f} dB ({max(gap, key=gap.get)})"))
    for target in ["aniso", *PARTWISE]:
        scores = each("fmap", target)
        if scores:
            checks.append((f"fmap >= 25 dB on {target}, every source", min(scores.values()) >= 25,
                           f"min {min(scores.values()):.2f} dB ({min(scores, key=scores.get)})"))
    if "fmap, axiomatic" in methods:  # the learned-correspondence issue: the learned descriptor must not cost the copies
        learned, axiomatic = overall("fmap", "psnr"), overall("fmap, axiomatic", "psnr")
        checks.append(("fmap within 0.5 dB of fmap, axiomatic (deformed, mean of categories)", learned >= axiomatic - 0.5,
                       f"{learned:.2f} vs {axiomatic:.2f}"))
    for method in methods:
        gaps = []
        for name in names:
            pair = {r["target"]: min(r["psnr"], ROTATION_CAP) for r in rows if r["source"] == name and r["method"] == method}
            gaps += [(pair[u] - pair[r], f"{name} {r}") for r, u in ROTATED_PAIRS.items() if r in pair and u in pair]
        if gaps and (method in METHODS or method == "fmap, axiomatic"):  # a transfer method, not a reference such as the nearest point
            worst = max(gaps)
            checks.append((f"{method}: no turned target loses more than 1 dB against its twin", worst[0] <= 1.0,
                           f"largest drop {worst[0]:.2f} dB ({worst[1]}) over {len(gaps)} pairs"))
    check_rows = [{"goal": g, "met": "yes" if ok else "no", "measured": m} for g, ok, m in checks]
    time_rows = []
    for method in methods:
        mine = [t["seconds"] for t in timings if t["method"] == method]
        if mine:
            time_rows.append({"method": method, "transfers": len(mine), "mean_s": sum(mine) / len(mine), "max_s": max(mine)})
    digits = {"psnr": 2, "sharpness": 3, "hist_to_source": 4, "mean_s": 2, "max_s": 2}
    markdown = [
        "# Correspondence on ground-truth targets",
        f"Sources: {', '.join(names)}; deformations: {', '.join(deformations)}; evaluation {size}^2, 10 views."
        + (f" Not measured (no cached scores): {', '.join(missing)}." if missing else ""),
        "## Deformed targets, by category", reporting.Table("categories", summary, digits=digits),
        "## By target (mean of categories)", reporting.Table("targets", by_deformation, digits=digits),
        "## Goals", reporting.Table("goals", check_rows),
        "## Transfer time per target (prepared target; includes the correspondence for fmap and aligned nn)",
        reporting.Table("timings", time_rows, digits=digits),
        "## Machine", reporting.machine_markdown(),
    ]
    reporting.write_report(out, "correspondence", markdown, {"": summary, "pairs": reporting.fmt_rows(rows, digits)},
                           values={"not_measured": missing, "descriptor": {TEXTURED[n][0]: learned_checkpoint(setting, TEXTURED[n][0])
                                                                           or "axiomatic" for n in names}},
                           quick=a.quick, sep="\n\n")


if __name__ == "__main__":
    main()
