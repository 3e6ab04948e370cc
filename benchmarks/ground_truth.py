"""The ground-truth benchmark that baselines and ablation share: deformed copies of real textured meshes
(whose textures are the ground truth), the workflow config that prepares them, each result's scores and
their means per category."""

from __future__ import annotations

import json
from pathlib import Path

from caches import cache_key, repo_rel
from mesh_sets import mesh_file
from workflow_runs import write_config

# benchmark category -> {mesh name: file}; quick mode keeps the first mesh of each category.
GT_CATEGORIES = {
    "fish": {"fish3": "fish/quaternius_fish3.glb", "blub": "fish/blub.glb"},
    "quadrupeds": {"cow": "quadrupeds/quaternius_cow.glb", "spot": "quadrupeds/spot_cow.glb"},
}
GT_DEFORMATIONS = ["aniso", "warp", "bend"]
GT_SOURCES = [name for meshes in GT_CATEGORIES.values() for name in meshes]


def gt_benchmark(work: Path, quick: bool, deformations=None, sources=None) -> tuple[dict, list[dict]]:
    """Make the ground-truth targets and the workflow config that prepares them.

    Each source mesh is its own workflow category (its targets are its own deformed copies, the
    only ones with a ground truth). Returns (config, pairs); a pair is {category (benchmark),
    wf_category, source, target, gt, bare}. `sources` keeps only those source meshes."""
    from tritex.eval.deform import make_benchmark

    work = Path(work)
    deformations = list(deformations or (GT_DEFORMATIONS[:1] if quick else GT_DEFORMATIONS))
    pairs, categories, gt = [], {}, {}
    for category, meshes in GT_CATEGORIES.items():
        for name, rel in list(meshes.items())[: 1 if quick else None]:
            if sources and name not in sources:
                continue
            src = str(mesh_file(rel))
            spec = {"meshes": {name: src}, "deformations": deformations, "seed": 0}
            folder = work / "gt" / name / cache_key(spec | {"meshes": {name: repo_rel(src)}}, ["tritex.eval.deform"])
            manifest = folder / "manifest.json"
            if manifest.exists():
                rows = json.loads(manifest.read_text())
            else:
                rows = make_benchmark(spec, folder)
            targets = {}
            for r in rows:
                target = f"{name}_{r['deformation']}"
                targets[target] = str(folder / r["bare"])
                gt[target] = str(folder / r["gt"])
                pairs.append({"category": category, "wf_category": name, "source": name, "target": target,
                              "gt": gt[target], "bare": targets[target]})
            categories[name] = {"sources": {name: src}, "targets": targets}
    config = {"preset": "cpu", "categories": categories, "evaluation": {"ground_truth": gt}}
    return config, pairs


def quick_overrides(config: dict, steps: int | None, quick: bool) -> dict:
    """Shrink a cpu-preset config for --quick (1 augmentation, small bake) and set the steps."""
    config = dict(config)
    if quick:
        config["augment"] = {"count": 1}
        config["bake"] = {"size": 256}
        config["train"] = {"view_bank": 12}
    if steps:
        config["train"] = dict(config.get("train") or {}, steps=int(steps))
    return config


def gt_prepared(pair: dict, work: Path) -> dict:
    """The workflow's files for one ground-truth pair (paths inside work/results)."""
    r = Path(work) / "results"
    return {"source": r / "normalized" / f"{pair['source']}.glb", "mesh": r / "normalized" / f"{pair['target']}.glb",
            "frame": r / "normalized" / f"{pair['target']}.json", "features": r / "features" / f"{pair['target']}.h5",
            "network": r / "transfer" / pair["wf_category"] / pair["source"] / f"{pair['target']}.glb"}


def gt_inputs(pairs: list[dict], config: dict) -> list[str]:
    """Workflow outputs that prepare every asset of the benchmark and the sources' variants."""
    from tritex.config.loading import resolve

    count = resolve(config)["augment"]["count"]
    out = []
    for a in sorted({p["source"] for p in pairs} | {p["target"] for p in pairs}):
        out += [f"results/normalized/{a}.glb", f"results/features/{a}.h5"]
    for s in sorted({p["source"] for p in pairs}):
        out += [f"results/features/augmented/{s}/{k}.h5" for k in range(count)]
        out += [f"results/augmented/{s}/{k}.json" for k in range(count)]
    return out


def score_result(pair: dict, work: Path, result_glb, size: int, inception: str = "", clip: str = "") -> dict:
    """`tritex.eval.evaluate.evaluate_pair` of one result against the pair's ground truth (10 views)."""
    from tritex.eval.evaluate import evaluate_pair
    from tritex.geometry.stages import read_transform

    files = gt_prepared(pair, work)
    return evaluate_pair(files["source"], result_glb, read_transform(files["frame"]), pair["gt"], size, inception, clip)


METRICS = ("psnr", "ssim", "delta_e", "sharpness", "hist_to_source", "sifid", "clip")


def category_summary(rows: list[dict], group_key: str) -> list[dict]:
    """Per value of `group_key` (method or variant): means per category, then across categories
    (`tritex.eval.metrics.average_by_category`), one row per (group, category) plus its ALL row."""
    from tritex.eval.metrics.protocol import average_by_category

    out = []
    for group in dict.fromkeys(r[group_key] for r in rows):
        sel = [r for r in rows if r[group_key] == group]
        keys = [k for k in METRICS if all(k in r for r in sel)]
        avg = average_by_category(sel, keys)
        for cat, values in avg["per_category"].items():
            out.append({group_key: group, "category": cat, "pairs": values["n"]} | {k: values[k] for k in keys})
        out.append({group_key: group, "category": "ALL", "pairs": len(sel)} | avg["overall"])
    return out


def add_evaluation_arguments(p) -> None:
    """The evaluation options the ground-truth benchmarks share."""
    p.add_argument("--eval-size", type=int, help="evaluation view size (default 256; quick 128)")
    p.add_argument("--inception", default="", help="InceptionV3 weights file: adds SIFID")
    p.add_argument("--clip", default="", help="local CLIP model directory: adds CLIP similarity")
    p.add_argument("--sources", nargs="+", choices=GT_SOURCES, help="only these source meshes (default: all four)")


def gt_work(out: Path, steps: int | None, quick: bool, sources=None):
    """The ground-truth benchmark's folder, config and pairs, shared by baselines and ablation.

    Both write the same config.yaml for the same steps and sources, so neither makes the other
    retrain: the workflow's model of a source is the network of the baselines and the "full"
    row of the ablation.
    """
    work = Path(out) / "work" / "gt"
    work.mkdir(parents=True, exist_ok=True)
    config, pairs = gt_benchmark(work, quick, sources=sources)
    if not pairs:
        raise SystemExit(f"no ground-truth source among {sources}; known: {', '.join(GT_SOURCES)}")
    config = quick_overrides(config, steps or (20 if quick else None), quick)
    write_config(work, config)
    return work, config, pairs
