"""Scaling with mesh size (per-target stages) and with the number of assets (the workflow's transfer path).

Mesh size: Blub (fish/blub.glb, 14,208 faces) as bare geometry at 5k, 20k and 80k faces
(subdivided, then decimated to the count), in Blub's original frame. Per size, in process with
the tiny Spot model of bench_stages: normalize, simplify (to the preset's 10k: features and
triplane work on at most that), geometric features, triplane projection, bake 512^2 with the
network field (xatlas on the full-resolution mesh), and the whole chain end to end
(`tritex.transfer.apply.transfer_raw`).

Number of assets: one source (fish3, quaternius_fish3.glb) and batches of 1, 10 and 100
distinct targets (deformed demo/shared fish, `mesh_sets.distinct_variants`), each batch its own
config in one work folder, so the model is trained once, before any timing, and never again.
Per batch: the dry-run DAG time (`snakemake -n` for the batch's transfer outputs) and the full
run's wall time (normalize, simplify, features, transfer per target; `--cores 2`), its wall time
per target, and the mean job time per rule from Snakemake's benchmark TSVs. Batches larger than
`--max-assets` get the dry run only.

Run: .venv/bin/python benchmarks/bench_scaling.py [--quick] [--max-assets 100] [--sizes ...] [--counts ...]
Expected time on a quiet 2-core machine: mesh sizes about 2 minutes; assets about 1 minute of
model training plus about 6 s of wall time per target (111 targets: about 12 minutes), so the
full run is about 15 minutes; --max-assets 10 cuts it to about 5. --quick (sizes 2k/5k, batches
of 1 and 2) takes about 2 minutes.
Writes results/bench/scaling.md, scaling_sizes.csv, scaling_assets.csv, scaling_rules.csv and
scaling_size.png, scaling_assets.png.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchenv  # noqa: E402
import caches  # noqa: E402
import measurement  # noqa: E402
import mesh_sets  # noqa: E402
import plots  # noqa: E402
import reporting  # noqa: E402
import workflow_runs  # noqa: E402
from tritex.geometry.mesh_io import load_mesh, save_glb  # noqa: E402

FISH_BASES = {
    "clownfish": "demo:fish/clownfish.glb",
    "shark": "demo:fish/shark.glb",
    "fish1": "fish/quaternius_fish1.glb",
    "fish2": "fish/quaternius_fish2.glb",
    "piranha": "fish/quaternius_piranha.glb",
}
SOURCE = ("fish3", "fish/quaternius_fish3.glb")
TRANSFER_RULES = ("normalize", "simplify", "features", "transfer")


def bench_sizes(work: Path, sizes: list[int], model_path: Path) -> list[dict]:
    import numpy as np

    from tritex.config.loading import resolve
    from tritex.features import extract_features
    from tritex.geometry.mesh_io import load_mesh
    from tritex.geometry.stages import normalize_file, simplify_file
    from tritex.config.settings import Bake
    from tritex.transfer.bake import bake
    from tritex.transfer.network_field import feature_config_from_model, load_model, network_field
    from tritex.transfer.apply import transfer_raw
    from tritex.features.store import FeatureFile
    from tritex.model.triplane import project

    model = load_model(model_path, "cpu")
    fcfg = feature_config_from_model(model, "cpu")
    budget = resolve({"preset": "cpu"})["simplify"]["faces"]
    blub = load_mesh(mesh_sets.mesh_file("fish/blub.glb"))
    raws = {}
    for n in sizes:
        raws[n] = work / f"size_{n}" / caches.cache_key({"mesh": "fish/blub.glb", "faces": n}, ["tritex.geometry.stages", "benchmarks/mesh_sets.py"]) / "raw.glb"
        raws[n].parent.mkdir(parents=True, exist_ok=True)
        if not raws[n].exists():
            save_glb(mesh_sets.at_face_count(blub, n), raws[n])
    # one untimed pass first, so lazy imports and first-call set-up land in no figure
    transfer_raw(model, raws[sizes[0]], work / "warmup.glb", "network", Bake(size=512), palette="none", align="none")
    rows = []
    for n in sizes:
        d, raw = raws[n].parent, raws[n]
        st = measurement.Stages()
        with st("normalize"):
            normalize_file(raw, d / "n.glb", d / "n.json")
        with st("simplify"):
            simplified = simplify_file(d / "n.glb", d / "s.glb", budget)
        with st("features"):
            feats = extract_features(simplified, fcfg)
        with st("triplane"):
            project(simplified.vertices, simplified.faces, model.pca.apply(feats).astype(np.float32),
                    model.resolution, model.pe_frequencies)
        mesh = load_mesh(d / "n.glb")
        ff = FeatureFile(feats, simplified.vertices.astype(np.float32), simplified.faces.astype(np.int32), {})
        with st("bake 512^2 (field + atlas + texels)"):
            bake(mesh, network_field(model, ff), Bake(size=512))
        with st("end to end"):
            transfer_raw(model, raw, d / "out.glb", "network", Bake(size=512), palette="none", align="none")
        row = {"faces": len(mesh.faces), "vertices": len(mesh.vertices), "feature_faces": len(simplified.faces)}
        for r in st.rows:
            row[r["stage"] + " s"] = r["seconds"]
        row["peak_rss_mb"] = max(r["peak_rss_mb"] for r in st.rows)
        rows.append(row)
    return rows


def forget_targets(work: Path, source: str, targets: list[str]) -> None:
    """Remove what an earlier run made for these targets, so the timed run computes every job."""
    r = work / "results"
    for t in targets:
        for path in (r / "normalized" / f"{t}.glb", r / "normalized" / f"{t}.json", r / "simplified" / f"{t}.glb",
                     r / "features" / f"{t}.h5", r / "transfer" / "fish" / source / f"{t}.glb",
                     *(r / "benchmarks" / rule / f"{t}.tsv" for rule in ("normalize", "simplify", "features")),
                     r / "benchmarks" / "transfer" / "fish" / source / f"{t}.tsv"):
            path.unlink(missing_ok=True)


def bench_assets(work: Path, counts: list[int], max_assets: int, quick: bool) -> tuple[list[dict], list[dict]]:
    total = sum(counts)
    bases = {k: load_mesh(mesh_sets.mesh_file(v)) for k, v in FISH_BASES.items()}
    variants = mesh_sets.distinct_variants(bases, total, seed=0)
    paths = mesh_sets.save_meshes(variants, work / "targets")
    names = [name for name, _ in variants]
    src_name, src_rel = SOURCE

    def config(targets):
        return {"preset": "cpu",
                "categories": {"fish": {"sources": {src_name: str(mesh_sets.mesh_file(src_rel))},
                                        "targets": {t: paths[t] for t in targets}}},
                "augment": {"count": 1}, "train": {"steps": 3 if quick else 20, "view_bank": 12}}

    model = f"results/models/fish/{src_name}.pt"
    workflow_runs.write_config(work, config(names[:1]))
    workflow_runs.run_snakemake(work, [model])  # trained once here, excluded from every figure below
    rows, rules = [], []
    start = 0
    for n in counts:
        batch = names[start:start + n]
        start += n
        workflow_runs.write_config(work, config(batch))
        outputs = [f"results/transfer/fish/{src_name}/{t}.glb" for t in batch]
        dag = workflow_runs.run_snakemake(work, outputs, dry_run=True)
        row = {"targets": n, "dry_run_s": dag, "wall_s": float("nan"), "wall_per_target_s": float("nan"),
               "job_sum_s": float("nan")}
        if n <= max_assets:
            forget_targets(work, src_name, batch)
            wall = workflow_runs.run_snakemake(work, outputs)
            jobs = workflow_runs.job_benchmarks(work, TRANSFER_RULES, match=lambda rel, b=set(batch): Path(rel).stem in b)
            row.update(wall_s=wall, wall_per_target_s=wall / n, job_sum_s=sum(j["s"] for j in jobs))
            for r in workflow_runs.rule_summary(jobs):
                rules.append({"targets": n, **r})
        rows.append(row)
        print(f"# {n} targets: dry run {dag:.1f} s, wall {row['wall_s']:.1f} s", file=sys.stderr, flush=True)
    return rows, rules


def main(argv=None):
    p = benchenv.parser(__doc__, "scaling")
    p.add_argument("--sizes", type=int, nargs="+", help="face counts (default 5000 20000 80000; quick 2000 5000)")
    p.add_argument("--counts", type=int, nargs="+", help="asset batch sizes (default 1 10 100; quick 1 2)")
    p.add_argument("--max-assets", type=int, default=100, help="batches above this get the dry run only")
    p.add_argument("--model", help="checkpoint for the mesh-size part (default: the shared tiny Spot model)")
    p.add_argument("--skip-sizes", action="store_true")
    p.add_argument("--skip-assets", action="store_true")
    a = p.parse_args(argv)
    benchenv.set_threads(a.threads)
    out = Path(a.out)
    work = out / "work" / "scaling"
    work.mkdir(parents=True, exist_ok=True)
    sizes = a.sizes or ([2000, 5000] if a.quick else [5000, 20000, 80000])
    counts = a.counts or ([1, 2] if a.quick else [1, 10, 100])
    md = [f"## Scaling ({'quick' if a.quick else 'full'}, {a.threads} threads)\n"]
    csvs = {}
    if not a.skip_sizes:
        model_path = Path(a.model) if a.model else caches.shared_tiny_model(out, a.quick)
        size_rows = bench_sizes(work, sizes, model_path)
        md += ["### Per target against mesh size (Blub remeshed; in process, tiny model)\n", reporting.Table("sizes", size_rows, digits={"peak_rss_mb": 0} | {k: 3 for k in size_rows[0] if k.endswith(" s")})]
        stage_cols = [k for k in size_rows[0] if k.endswith(" s")]
        plots.plot_lines(out / "scaling_size.png", [r["faces"] for r in size_rows],
                          {k[:-2]: [r[k] for r in size_rows] for k in stage_cols},
                          "target faces", "seconds", "Per-target time against mesh size", logx=True)
        md.append("![time against mesh size](scaling_size.png)\n")
        csvs["sizes"] = size_rows
    if not a.skip_assets:
        asset_rows, rule_rows = bench_assets(work, counts, a.max_assets, a.quick)
        md += ["### Workflow against the number of targets (one source, model trained beforehand)\n",
               reporting.Table("assets", asset_rows, digits={k: 1 for k in asset_rows[0] if k.endswith("_s")}),
               "Per rule (Snakemake benchmark TSVs of each batch's jobs):\n", reporting.Table("table2", rule_rows)]
        ran = [r for r in asset_rows if r["wall_s"] == r["wall_s"]]
        plots.plot_lines(out / "scaling_assets.png", [r["targets"] for r in asset_rows],
                          {"dry-run DAG s": [r["dry_run_s"] for r in asset_rows],
                           "wall s": [r["wall_s"] for r in asset_rows],
                           "wall per target s": [r["wall_per_target_s"] for r in asset_rows]},
                          "targets", "seconds", "Workflow time against the number of targets", logx=True, logy=True)
        md.append("![time against number of targets](scaling_assets.png)\n")
        if ran:
            md.append(f"Largest batch run: {ran[-1]['targets']} targets in {ran[-1]['wall_s']:.0f} s "
                      f"({ran[-1]['wall_per_target_s']:.1f} s per target on 2 cores).\n")
        csvs["assets"], csvs["rules"] = asset_rows, rule_rows
    reporting.write_report(out, "scaling", md, csvs, quick=a.quick)


if __name__ == "__main__":
    main()
