"""A 50-asset scene stylized by the workflow with the cpu preset, training excluded.

The scene: 50 mesh nodes, each with its own geometry, so every one is computed (no instancing
shortcut): 5 distinct variants (`mesh_sets.distinct_variants`: anisotropic scale, warp, bend and
rotation with per-variant parameters) of each of 10 meshes, 6 quadrupeds (demo cow, pig, horse,
Spot; shared sheep, llama) and 4 fish (demo clownfish, shark, Blub; shared piranha), laid out on a
grid with a heading each. Node globs `quad_*` -> quadrupeds/spot and `fish_*` -> fish/blub.

The two models (demo Spot and Blub, few steps: their quality is irrelevant here) are trained by
the same workflow and config first; the timed run is then
`snakemake --cores 2 results/scenes/bench50.glb`, which plans, extracts, normalizes,
simplifies, computes features for and transfers every part, and assembles the scene. The
issue's target: <= 10 minutes on 2 cores. Time per stage comes from the Snakemake benchmark
TSVs in results/benchmarks/scene_*/ (sum and mean per rule).

Run: .venv/bin/python benchmarks/bench_scene.py [--quick] [--assets 50]
Expected time on a quiet 2-core machine: about 2 minutes of model training (excluded) plus the
timed scene run, about 15 s of job time per part on 2 cores, i.e. about 6-7 minutes for 50 parts.
--quick (6 assets of the small meshes, 3 training steps) takes about 2 minutes.
Writes results/bench/scene.md, scene.csv (per rule), scene_jobs.csv, scene.png.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchenv  # noqa: E402
import mesh_sets  # noqa: E402
import plots  # noqa: E402
import reporting  # noqa: E402
import workflow_runs  # noqa: E402
from tritex.geometry.mesh_io import load_mesh  # noqa: E402

QUADRUPEDS = {
    "cow": "demo:quadrupeds/cow.glb",
    "pig": "demo:quadrupeds/pig.glb",
    "horse": "demo:quadrupeds/horse.glb",
    "sheep": "quadrupeds/quaternius_sheep.glb",
    "llama": "quadrupeds/quaternius_llama.glb",
    "spot": "demo:quadrupeds/spot.glb",
}
FISH = {
    "clownfish": "demo:fish/clownfish.glb",
    "shark": "demo:fish/shark.glb",
    "piranha": "fish/quaternius_piranha.glb",
    "blub": "demo:fish/blub.glb",
}
SCENE = "bench50"


def build_scene(path: Path, count: int, quick: bool) -> dict:
    """Write the scene GLB; returns {node name: faces}."""
    import numpy as np
    import trimesh

    from tritex.runtime.atomic import write_bytes_atomic

    quads = dict(list(QUADRUPEDS.items())[: 3 if quick else None])
    fish = dict(list(FISH.items())[: 3 if quick else None])
    n_quad = round(count * len(quads) / (len(quads) + len(fish)))
    items = [("quad", v) for v in mesh_sets.distinct_variants({k: load_mesh(mesh_sets.mesh_file(p)) for k, p in quads.items()}, n_quad, seed=1)]
    items += [("fish", v) for v in mesh_sets.distinct_variants({k: load_mesh(mesh_sets.mesh_file(p)) for k, p in fish.items()}, count - n_quad, seed=2)]
    rng = np.random.default_rng(0)
    scene = trimesh.Scene()
    faces = {}
    columns = 10
    for i, (prefix, (name, mesh)) in enumerate(items):
        node = f"{prefix}_{name}"
        lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
        size = 1.5 if prefix == "quad" else 0.8
        place = trimesh.transformations.translation_matrix([3.0 * (i % columns), 0.0, 3.0 * (i // columns)])
        place = place @ trimesh.transformations.rotation_matrix(rng.uniform(0, 2 * np.pi), [0, 1, 0])
        place = place @ trimesh.transformations.scale_matrix(size / (hi - lo).max())
        place = place @ trimesh.transformations.translation_matrix(-(lo + hi) / 2)
        scene.add_geometry(trimesh.Trimesh(mesh.vertices, mesh.faces, process=False), node_name=node,
                           geom_name=f"{node}_mesh", transform=place)
        faces[node] = len(mesh.faces)
    write_bytes_atomic(path, scene.export(file_type="glb"))
    return faces


def main(argv=None):
    p = benchenv.parser(__doc__, "scene")
    p.add_argument("--assets", type=int, help="mesh nodes in the scene (default 50; quick 6)")
    p.add_argument("--steps", type=int, help="training steps of the two models (excluded; default 20, quick 3)")
    a = p.parse_args(argv)
    out = Path(a.out)
    work = out / "work" / "scene"
    work.mkdir(parents=True, exist_ok=True)
    count = a.assets or (6 if a.quick else 50)
    scene_path = work / f"{SCENE}.glb"
    faces = build_scene(scene_path, count, a.quick)
    config = {
        "preset": "cpu",
        "categories": {
            "quadrupeds": {"sources": {"spot": str(benchenv.DEMO / "quadrupeds" / "spot.glb")}},
            "fish": {"sources": {"blub": str(benchenv.DEMO / "fish" / "blub.glb")}},
        },
        "assets": {"spot": {"rotate_y": 180}},
        "scenes": {SCENE: {"file": str(scene_path), "assign": {"quad_*": "quadrupeds/spot", "fish_*": "fish/blub"}}},
        "augment": {"count": 1},
        "train": {"steps": a.steps or (3 if a.quick else 20), "view_bank": 12},
    }
    workflow_runs.write_config(work, config)
    workflow_runs.run_snakemake(work, ["results/models/quadrupeds/spot.pt", "results/models/fish/blub.pt"])
    target = f"results/scenes/{SCENE}.glb"
    # every part is computed in the timed run: drop what an earlier run left (parts, job records)
    shutil.rmtree(work / "results" / "scenes", ignore_errors=True)
    for old in (work / "results" / "benchmarks").glob("scene_*"):
        shutil.rmtree(old)
    wall = workflow_runs.run_snakemake(work, [target], cores=a.threads)
    jobs = workflow_runs.job_benchmarks(work, match=lambda rel: rel.parts[0].startswith("scene_") and SCENE in rel.parts[1:] + (rel.stem,))
    per_rule = workflow_runs.rule_summary(jobs)
    order = ["scene_plan", "scene_extract", "scene_normalize", "scene_simplify", "scene_features", "scene_transfer", "scene_assemble"]
    per_rule.sort(key=lambda r: order.index(r["rule"]) if r["rule"] in order else len(order))
    job_sum = next(r["sum_s"] for r in per_rule if r["rule"] == "ALL")
    md = [
        f"## Scene stylization ({'quick' if a.quick else 'full'})\n",
        f"{count} mesh nodes with distinct geometry ({min(faces.values())}-{max(faces.values())} faces, "
        f"{sum(faces.values())} in all), cpu preset, models trained beforehand (excluded), `--cores {a.threads}`.\n",
        f"Whole scene: **{wall:.0f} s** wall ({wall / count:.1f} s per asset); jobs' summed time {job_sum:.0f} s. "
        + (f"Target <= 10 min for 50 assets: {'met' if wall <= 600 else 'NOT met'}.\n" if count == 50 else
           f"(This run has {count} assets, not 50; linearly scaled to 50: about {wall * 50 / count:.0f} s "
           f"against the 600 s target.)\n"),
        "Per rule, from results/benchmarks/scene_*/ (seconds per job; max RSS in MB):\n",
        reporting.Table("scene", per_rule, digits={"sum_s": 1, "mean_s": 2, "max_s": 2, "max_rss_mb": 0}),
    ]
    rules = [r for r in per_rule if r["rule"] != "ALL"]
    plots.plot_bars(out / "scene.png", [r["rule"].removeprefix("scene_") for r in rules],
                     {"sum s": [r["sum_s"] for r in rules]}, "seconds (sum over jobs)",
                     f"Scene of {count} assets: job time per rule (wall {wall:.0f} s)")
    md.append("![time per rule](scene.png)\n")
    mean = {r["rule"]: r["mean_s"] for r in per_rule}
    values = {"scene": {"assets": count, "wall_s": wall, "per_asset_s": wall / count,
                        "features_mean_s": mean.get("scene_features", float("nan")), "transfer_mean_s": mean.get("scene_transfer", float("nan"))}}
    reporting.write_report(out, "scene", md, {"": per_rule + [{"rule": "WALL", "sum_s": wall}], "jobs": jobs},
                        values=values, quick=a.quick)


if __name__ == "__main__":
    main()
