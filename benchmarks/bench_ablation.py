"""The paper's ablation table on ground-truth targets: w/o network, w/o MSE, w/o L_app, w/o augmentation, full.

Same ground truth as bench_baselines.py (make_benchmark copies of fish3, Blub, cow and Spot under
aniso, warp, bend; two categories). The workflow prepares the inputs only (results/normalized,
results/features, results/augmented); every variant then trains its own model per source with
the `tritex train` command on those same inputs, the settings the workflow would pass
(`--settings`, cpu preset) and the same `--steps`; "full" is the workflow's own model, the one
bench_baselines.py scores:
  full                 MSE + L_app (the cpu preset's appearance loss) + both augmentations,
                       transferred with the config's palette setting (cpu preset: snapped to
                       the source's palette), as the workflow does
  full, no palette snap  the same model, `--palette none`
  w/o network          the full model's nearest neighbour in feature space (`--method nn`)
  w/o MSE              `--no-mse`
  w/o L_app            `--no-appearance`
  w/o augmentation     `--no-augment` (train-time) and the source's features only (no
                       preprocessing variants), as the paper's "w/o augmentations"
  full, fp32 network   the full model trained with `train: {precision: fp32}` (the network's convs
                       in fp32, as before issue 16; the preset's `auto` takes bf16 where the CPU
                       has it natively): whether bf16 costs quality
  source-point head    `model: {head: source_point}`: the network predicts the source point, and
                       the colour is the full-resolution source's texel there (no palette snap)
  source-point head, w/o train-time augmentation
                       the same head trained with `--no-augment` (the preprocessing variants
                       kept): the random similarity asks the head to undo it, which the colour
                       head, whose target does not move, never has to
  fmap (no network)    the functional-map transfer (`--method fmap`), which trains nothing
Each model transfers onto its source's targets (`tritex.transfer.apply.transfer_one`, the config's
bake settings) and is scored with `tritex.eval.evaluate.evaluate_pair`: PSNR, SSIM, CIEDE2000,
sharpness, histogram distance, plus SIFID / CLIP with `--inception` / `--clip`; averaged per
category, then across categories. Rows = variants, as in the paper's table.

Run: .venv/bin/python benchmarks/bench_ablation.py [--quick] [--steps N] [--sources fish3 spot ...]
         [--variants full "source-point head" ...] [--inception W] [--clip DIR]
Expected time on a quiet 2-core machine: per source the workflow's model plus 5 trainings of its
own; at the cpu preset's 1,500 steps a training takes 7-9 minutes, so about 2 hours for all four
sources; `--steps 500` about 3 minutes a training, about 45 minutes for four sources and 20 for
two (`--sources fish3 spot`, one per category), less where bench_baselines.py trained the
workflow's models already. --quick (fish3 and cow, aniso, 20 steps, one augmentation: 12 trainings of 20 steps)
takes about 3 minutes quiet (measured 11 minutes on a machine loaded 3-7x).
The work folder results/bench/work/gt is shared with bench_baselines.py: do not run both at once.
Writes results/bench/ablation.md, ablation.csv (summary), ablation_pairs.csv, ablation_train.csv, ablation.png.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchenv  # noqa: E402
import caches  # noqa: E402
import ground_truth  # noqa: E402
import measurement  # noqa: E402
import plots  # noqa: E402
import reporting  # noqa: E402
import workflow_runs  # noqa: E402
from tritex.transfer.methods import METHODS  # noqa: E402

# variant -> (flags of `tritex train`, uses the preprocessing variants, config sections laid over the
# workflow's --settings) for a model of its own; None: reuses the full model (nn) or needs none
# (fmap); "workflow": the workflow's model
VARIANTS = {
    "w/o network (nn)": None,
    "w/o MSE": (["--no-mse"], True, {}),
    "w/o L_app": (["--no-appearance"], True, {}),
    "w/o augmentation": (["--no-augment"], False, {}),
    "full, no palette snap": None,
    "full, fp32 network": ([], True, {"train": {"precision": "fp32"}}),
    "source-point head": ([], True, {"model": {"head": "source_point"}}),
    "source-point head, w/o train-time augmentation": (["--no-augment"], True, {"model": {"head": "source_point"}}),
    "fmap (no network)": None,
    "full": "workflow",
}
PAPER = {  # SIFID / CLIP of the paper's ablation table, for reference
    "w/o network (nn)": (0.23, 0.86), "w/o MSE": (0.23, 0.86), "w/o L_app": (0.28, 0.85),
    "w/o augmentation": (0.21, 0.85), "full": (0.22, 0.87),
}


def slug(variant: str) -> str:
    return variant.replace("/", "").replace(" ", "_").replace("(", "").replace(")", "")


def variant_settings(settings: str, overrides: dict) -> str:
    """The workflow's --settings JSON with a variant's sections laid over it."""
    import json

    from tritex.config.loading import deep_merge

    return json.dumps(deep_merge(json.loads(settings), overrides), sort_keys=True)


def train_variant(work: Path, source: str, variant: str, flags, with_variants: bool, count: int, settings: str,
                  steps: int, threads: int) -> tuple[Path, dict]:
    """One `tritex train` run on the workflow's prepared inputs (cached under the key of the training code
    and every setting of the run)."""
    key = caches.cache_key({"source": source, "variant": variant, "flags": list(flags), "with_variants": with_variants,
                            "count": count, "settings": settings, "steps": steps},
                           caches.TRAIN_MODULES + caches.PREPARE_MODULES + ["tritex.cli"])
    model = work / "ablation" / slug(variant) / f"{source}_s{steps}_{key}.pt"
    if model.exists():
        return model, {"seconds": float("nan"), "peak_rss_mb": float("nan")}
    r = work / "results"
    features = [r / "features" / f"{source}.h5"]
    transforms = []
    if with_variants:
        features += [r / "features" / "augmented" / source / f"{k}.h5" for k in range(count)]
        transforms = [r / "augmented" / source / f"{k}.json" for k in range(count)]
    argv = ["train", r / "normalized" / f"{source}.glb", model, "--features", *features, "--transforms", *transforms,
            "--normalization", r / "normalized" / f"{source}.json", "--preset", "cpu", "--settings", settings,
            "--steps", str(steps), "--threads", str(threads), *flags]
    return model, measurement.measure_command("tritex.cli", argv, threads=threads)


def main(argv=None):
    p = benchenv.parser(__doc__, "ablation")
    p.add_argument("--steps", type=int, help="training steps of every variant (default: the cpu preset's 1500; quick 20)")
    p.add_argument("--variants", nargs="+", choices=list(VARIANTS), metavar="VARIANT",
                   help=f"only these rows (default all: {', '.join(VARIANTS)})")
    p.add_argument("--results-name", default="ablation",
                   help="name of the results file and report (a reduced run of some rows, e.g. ablation_heads, keeps the full table's)")
    ground_truth.add_evaluation_arguments(p)
    a = p.parse_args(argv)
    variants = {k: v for k, v in VARIANTS.items() if not a.variants or k in a.variants}
    benchenv.set_threads(a.threads)
    from tritex.config.loading import resolve
    from tritex.config.settings import Bake
    from tritex.transfer.source_asset import SourceAsset
    from tritex.transfer.network_field import load_model
    from tritex.transfer.apply import transfer_one

    out = Path(a.out)
    work, config, pairs = ground_truth.gt_work(out, a.steps, a.quick, a.sources)
    resolved = resolve(config)
    steps = resolved["train"]["steps"]
    settings = workflow_runs.train_settings(config)
    bake = Bake(**resolved["bake"])
    size = a.eval_size or (128 if a.quick else 256)
    sources = list(dict.fromkeys(q["source"] for q in pairs))
    workflow_models = {q["source"]: work / "results" / "models" / q["wf_category"] / f"{q['source']}.pt" for q in pairs}
    prep = workflow_runs.run_snakemake(work, ground_truth.gt_inputs(pairs, config) + [str(m.relative_to(work)) for m in workflow_models.values()])

    models, train_rows = {}, []
    for source in sources:
        models[source, "full"] = workflow_models[source]
        for variant, spec in variants.items():
            if not isinstance(spec, tuple):
                continue
            flags, with_variants, overrides = spec
            models[source, variant], m = train_variant(work, source, variant, flags, with_variants,
                                                       resolved["augment"]["count"], variant_settings(settings, overrides),
                                                       steps, a.threads)
            train_rows.append({"source": source, "variant": variant, "train_s": m["seconds"], "peak_rss_mb": m["peak_rss_mb"]})
            print(f"# trained {source} {variant}: {m['seconds']:.0f} s", file=sys.stderr, flush=True)
        models[source, "w/o network (nn)"] = models[source, "full, no palette snap"] = models[source, "full"]

    rows = []
    for source in sources:
        r = work / "results"
        source_asset = SourceAsset.load(r / "normalized" / f"{source}.glb", r / "features" / f"{source}.h5")
        for variant in variants:
            method = "nn" if variant.startswith("w/o network") else "fmap" if variant.startswith("fmap") else "network"
            model = load_model(models[source, variant], "cpu") if METHODS[method].needs_model or METHODS[method].reference_stands_in else None
            palette = "none" if variant.endswith("no palette snap") else resolved["transfer"]["palette"]
            # the source's files: fmap needs them, the source-point head copies its full-resolution texels
            asset = source_asset if METHODS[method].needs_source or variant.startswith("source-point head") else None
            for pair in (q for q in pairs if q["source"] == source):
                files = ground_truth.gt_prepared(pair, work)
                glb = out / "work" / "ablation" / slug(variant) / f"{pair['target']}.glb"
                transfer_one(model, files["mesh"], files["features"], files["frame"], glb, method, bake, palette, asset, align="none")
                score = ground_truth.score_result(pair, work, glb, size, a.inception, a.clip)
                rows.append({"category": pair["category"], "source": source, "target": pair["target"], "variant": variant} | score)
            print(f"# scored {source} {variant}", file=sys.stderr, flush=True)

    summary = ground_truth.category_summary(rows, "variant")
    overall = [r for r in summary if r["category"] == "ALL"]
    keys = [k for k in ground_truth.METRICS if k in overall[0]]
    digits = {"psnr": 2, "ssim": 3, "delta_e": 2, "sharpness": 3, "hist_to_source": 3, "sifid": 3, "clip": 3}
    paper = [{"variant": v, "paper SIFID": s, "paper CLIP": c} for v, (s, c) in PAPER.items()]
    md = [
        f"## Ablation ({'quick' if a.quick else 'full'})\n",
        f"{len(pairs)} ground-truth pairs in {len({q['category'] for q in pairs})} categories; {steps} steps per model; "
        f"bake {bake.size}^2; evaluation views {size}^2; preparation by the workflow {prep:.0f} s (less where reused). "
        f"L_app is the cpu preset's `{resolved['train']['appearance_loss']}` loss (weight {resolved['train']['appearance_weight']}); "
        f"palette `{resolved['transfer']['palette']}` for every network row but the one that says otherwise.\n",
        "Mean of the category means (PSNR, SSIM, sharpness: higher is better; ΔE, histogram distance: lower):\n",
        reporting.Table("summary", overall, ["variant", "pairs", *keys], digits),
        "Per category:\n",
        reporting.Table("categories", sorted((r for r in summary if r["category"] != "ALL"), key=lambda r: r["category"]),
                     ["category", "variant", "pairs", *keys], digits),
        "The paper's table (SIFID lower, CLIP higher is better), for its structure:\n",
        reporting.Table("paper", paper),
        "Training cost per variant (fresh `tritex train` process; NaN: model reused from an earlier run):\n",
        reporting.Table("train", train_rows, digits={"train_s": 1, "peak_rss_mb": 0}),
    ]
    plots.plot_bars(out / "ablation.png", [r["variant"] for r in overall], {"PSNR (dB)": [r["psnr"] for r in overall]},
                     "PSNR (dB), mean of categories", "Ablation: PSNR per variant")
    md.append("![ablation PSNR](ablation.png)\n")
    fresh = [r for r in train_rows if r["train_s"] == r["train_s"]]  # NaN: reused, not timed
    values = {"train": {"min_s": min(r["train_s"] for r in fresh), "max_s": max(r["train_s"] for r in fresh),
                        "min_rss_gb": min(r["peak_rss_mb"] for r in fresh) / 1024,
                        "max_rss_gb": max(r["peak_rss_mb"] for r in fresh) / 1024}} if fresh else {}
    reporting.write_report(out, a.results_name, md, {"": summary, "pairs": rows, "train": train_rows}, values=values, quick=a.quick)


if __name__ == "__main__":
    main()
