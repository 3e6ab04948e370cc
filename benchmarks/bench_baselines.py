"""Quality per category of the network against three baselines, on ground-truth targets.

Ground truth: `tritex.eval.deform.make_benchmark` copies of real textured meshes under aniso, warp
and bend (texture carried along), in two categories: fish (quaternius_fish3, Blub) and
quadrupeds (quaternius_cow, Spot). Each mesh is a source; its targets are its own bare deformed
copies. The workflow (cpu preset) prepares everything, trains one model per source and
transfers it (the network). Methods, all baked the same way (the config's bake settings) and
written in the target's original frame:
  network       the workflow's transfer (the config's palette setting: the cpu preset snaps to
                the source's palette)
  network, no palette snap
                the same model with `--palette none`: the colours as the network regresses them
  nn            the paper's "w/o network": nearest source sample in feature space
                (`tritex transfer --method nn`, same model file)
  nearest point each point takes the colour of the nearest source surface point in the
                normalized frame (200k area-uniform source samples), a colour field defined here
  mean colour   the source's mean albedo (area-weighted, display sRGB) everywhere
Scores: `tritex.eval.evaluate.evaluate_pair` (10 evaluation views): PSNR, SSIM, CIEDE2000, sharpness
relative to ground truth, Lab-histogram distance to the source, plus SIFID / CLIP similarity
when `--inception` / `--clip` weights are given; averaged per category, then across categories
(`tritex.eval.metrics.average_by_category`).

Run: .venv/bin/python benchmarks/bench_baselines.py [--quick] [--steps N] [--inception W] [--clip DIR]
Expected time on a quiet 2-core machine with the cpu preset's 1,500 steps: 4 trainings of about
10 minutes (0.3-0.5 s per step) plus about 5 minutes of preparation and scoring, so 40-50
minutes; `--steps 500` about 20 (measured 19.5 minutes from scratch, 2026-12-13). --quick (fish3 and cow, aniso only, 20 steps, one augmentation,
256^2 bakes, 128^2 evaluation views) takes about 2 minutes (measured 1.6-4 min on a loaded machine).
The work folder results/bench/work/gt is shared with bench_ablation.py: do not run both at once.
Writes results/bench/baselines.md, baselines.csv (summary), baselines_pairs.csv, baselines_psnr.png,
baselines_delta_e.png.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchenv  # noqa: E402
import ground_truth  # noqa: E402
import plots  # noqa: E402
import reporting  # noqa: E402
import workflow_runs  # noqa: E402

METHODS = ("network", "network, no palette snap", "nn", "nearest point", "mean colour")
SAMPLES = 200_000


def source_samples(source_glb, count: int = SAMPLES, seed: int = 0):
    """Area-uniform points of the textured source (normalized frame) and their display colours."""
    import trimesh

    from tritex.geometry.mesh_io import load_mesh
    from tritex.render.images import albedo

    mesh = load_mesh(source_glb)
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    points, face = trimesh.sample.sample_surface(tm, count, seed=seed)
    bary = trimesh.triangles.points_to_barycentric(tm.triangles[face], points)
    return points, albedo(mesh, face, bary)


def nearest_point_field(points, colors):
    """Each query point takes the colour of the nearest source sample in space."""
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    return lambda query: colors[tree.query(query)[1]]


def mean_colour_field(colors):
    import numpy as np

    mean = colors.mean(axis=0).astype(np.float32)
    return lambda query: np.broadcast_to(mean, (len(query), 3)).copy()


def bake_field(pair, work: Path, field, settings, out_glb) -> None:
    from tritex.transfer.bake import export_glb
    from tritex.geometry.mesh_io import load_mesh
    from tritex.transfer.bake import bake
    from tritex.geometry.stages import read_frame

    files = ground_truth.gt_prepared(pair, work)
    export_glb(bake(load_mesh(files["mesh"]), field, settings), out_glb, read_frame(files["frame"]))


def main(argv=None):
    p = benchenv.parser(__doc__, "baselines")
    p.add_argument("--steps", type=int, help="training steps per source (default: the cpu preset's 1500; quick 20)")
    ground_truth.add_evaluation_arguments(p)
    a = p.parse_args(argv)
    benchenv.set_threads(a.threads)
    from tritex.config.loading import resolve
    from tritex.config.settings import Bake
    from tritex.transfer.network_field import load_model
    from tritex.transfer.apply import transfer_one

    out = Path(a.out)
    work, config, pairs = ground_truth.gt_work(out, a.steps, a.quick, a.sources)
    resolved = resolve(config)
    settings = Bake(**resolved["bake"])
    size = a.eval_size or (128 if a.quick else 256)
    wall = workflow_runs.run_snakemake(work, [str(ground_truth.gt_prepared(q, work)["network"].relative_to(work)) for q in pairs])

    rows = []
    models, samples = {}, {}
    for pair in pairs:
        files = ground_truth.gt_prepared(pair, work)
        src = pair["source"]
        if src not in models:
            models[src] = load_model(work / "results" / "models" / pair["wf_category"] / f"{src}.pt", "cpu")
            samples[src] = source_samples(files["source"])
        base = out / "work" / "baselines" / src
        tsv = workflow_runs.job_benchmarks(work, ["transfer"], match=lambda rel, t=pair["target"]: rel.stem == t)
        results = {"network": (files["network"], tsv[0]["s"] if tsv else float("nan"))}
        start = time.perf_counter()
        transfer_one(models[src], files["mesh"], files["features"], files["frame"], base / f"{pair['target']}_nn.glb", "nn", settings, "none", align="none")
        results["nn"] = (base / f"{pair['target']}_nn.glb", time.perf_counter() - start)
        start = time.perf_counter()
        transfer_one(models[src], files["mesh"], files["features"], files["frame"], base / f"{pair['target']}_raw.glb",
                     "network", settings, "none", align="none")
        results["network, no palette snap"] = (base / f"{pair['target']}_raw.glb", time.perf_counter() - start)
        for method, field in (("nearest point", nearest_point_field(*samples[src])), ("mean colour", mean_colour_field(samples[src][1]))):
            glb = base / f"{pair['target']}_{method.replace(' ', '_')}.glb"
            start = time.perf_counter()
            bake_field(pair, work, field, settings, glb)
            results[method] = (glb, time.perf_counter() - start)
        for method in METHODS:
            glb, seconds = results[method]
            score = ground_truth.score_result(pair, work, glb, size, a.inception, a.clip)
            rows.append({"category": pair["category"], "source": src, "target": pair["target"], "method": method} | score | {"colour_s": seconds})
        print(f"# {pair['target']}: " + ", ".join(f"{r['method']} {r['psnr']:.2f} dB" for r in rows[-len(METHODS):]),
              file=sys.stderr, flush=True)

    summary = ground_truth.category_summary(rows, "method")
    overall = [r for r in summary if r["category"] == "ALL"]
    keys = [k for k in ground_truth.METRICS if k in overall[0]]
    digits = {"psnr": 2, "ssim": 3, "delta_e": 2, "sharpness": 3, "hist_to_source": 3, "sifid": 3, "clip": 3}
    md = [
        f"## Quality: network against baselines ({'quick' if a.quick else 'full'})\n",
        f"{len(pairs)} ground-truth pairs ({', '.join(sorted({q['target'] for q in pairs}))}); "
        f"train steps {resolved['train']['steps']}, L_app {resolved['train']['appearance_loss']} "
        f"(weight {resolved['train']['appearance_weight']}), palette {resolved['transfer']['palette']}, "
        f"bake {settings.size}^2, evaluation views {size}^2; "
        f"workflow (preparation, training, network transfer) {wall:.0f} s (less where an earlier run's files were reused).\n",
        "Mean of the category means (PSNR, SSIM, sharpness: higher is better; ΔE, histogram distance: lower):\n",
        reporting.Table("summary", overall, ["method", "pairs", *keys], digits),
        "Per category:\n",
        reporting.Table("categories", sorted((r for r in summary if r["category"] != "ALL"), key=lambda r: r["category"]),
                     ["category", "method", "pairs", *keys], digits),
    ]
    groups = sorted({r["category"] for r in summary}, key=lambda c: (c == "ALL", c))
    for metric, label in (("psnr", "PSNR (dB)"), ("delta_e", "CIEDE2000")):
        plots.plot_bars(out / f"baselines_{metric}.png", groups,
                         {m: [next(r[metric] for r in summary if r["method"] == m and r["category"] == g) for g in groups] for m in METHODS},
                         label, f"{label} per category and method")
        md.append(f"![{metric}](baselines_{metric}.png)\n")
    network, nn = (next(r for r in overall if r["method"] == m) for m in ("network", "nn"))
    md.append(f"Network against NN in feature space (the paper's required comparison): PSNR {network['psnr']:.2f} vs "
              f"{nn['psnr']:.2f} dB, sharpness {network['sharpness']:.3f} vs {nn['sharpness']:.3f}, "
              f"ΔE {network['delta_e']:.2f} vs {nn['delta_e']:.2f}.\n")
    reporting.write_report(out, "baselines", md, {"": summary, "pairs": rows}, quick=a.quick)


if __name__ == "__main__":
    main()
