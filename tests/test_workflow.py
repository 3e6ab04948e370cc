"""End-to-end: `snakemake --cores 2` on a tiny config in a temporary directory, then config edits."""

import csv
import json
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
import trimesh
import yaml

from conftest import DEMO, REPO, run_snakemake, tool_env
from tritex.geometry.mesh_io import load_mesh
from tritex.geometry.provenance import read_record

TINY = {
    "simplify": {"faces": 400},
    "augment": {"count": 1},
    "train": {"steps": 20, "view_bank": 6, "views_per_step": 2, "view_size": 48, "checkpoint_every": 10},
    "triplane": {"resolution": 32},
    "model": {"channels": 16, "unet_channels": [16, 32], "groups": 4, "mlp_hidden": 32},
    "features": {"dims": 8},
    "bake": {"size": 64},
    "evaluation": {"size": 64},
    "transfer": {"compare": ["network"]},  # the preset's fmap, and the trained network beside it
}


def tiny_project(tmp_path, targets=("shark",), scene=True):
    (tmp_path / "meshes").mkdir(exist_ok=True)
    for name in ("clownfish", "shark", "pig"):
        src = DEMO / ("quadrupeds" if name == "pig" else "fish") / f"{name}.glb"
        shutil.copy(src, tmp_path / "meshes" / f"{name}.glb")
    config = {
        "preset": "cpu",
        "categories": {"fish": {"sources": {"clownfish": "meshes/clownfish.glb"},
                                "targets": {t: f"meshes/{t}.glb" for t in targets}}},
        **TINY,
    }
    if scene:
        config["scenes"] = {"farm": {"file": str(DEMO / "scenes" / "farm.glb"),
                                     "assign": {"fish_*": "fish/clownfish", "nothing_*": "fish/clownfish"}}}
    write_config(tmp_path, config)
    return config


def write_config(work, config):
    (work / "config.yaml").write_text(yaml.safe_dump(config))


def planned_jobs(proc) -> dict:
    """Rule name -> count from a dry run's job table."""
    out = proc.stdout + proc.stderr
    table = out[out.index("Job stats:"):] if "Job stats:" in out else ""
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"^(\w+)\s+(\d+)$", table, re.M) if m.group(1) != "total"}


def test_end_to_end_then_config_edits(tmp_path):
    work = tmp_path
    config = tiny_project(work)
    cfg = ["--configfile", str(work / "config.yaml")]
    proc = run_snakemake(work, "--cores", "2", *cfg)
    res = work / "results"

    # Every stage wrote its output, and the outputs are what they claim to be.
    for name in ("clownfish", "shark"):
        mesh = trimesh.load(res / "normalized" / f"{name}.glb", force="mesh")
        assert abs(np.ptp(mesh.vertices, axis=0).max() - 1) < 1e-5
        assert len(load_mesh(res / "simplified" / f"{name}.glb").faces) <= 400
        assert (res / "features" / f"{name}.h5").exists()
        assert not (res / "triplanes").exists()  # inspection only: the `triplanes` target, not `all`
        assert (res / "logs" / "normalize" / f"{name}.log").exists()
        assert (res / "benchmarks" / "normalize" / f"{name}.tsv").exists()
    assert (res / "features" / "augmented" / "clownfish" / "0.h5").exists()
    assert not (res / "augmented" / "shark").exists()
    assert (res / "models" / "fish" / "clownfish.pt").exists()
    assert (res / "maps" / "fish" / "clownfish" / "shark.h5").exists()
    assert (res / "report" / "maps" / "fish" / "clownfish" / "shark.png").exists()
    original = trimesh.load(work / "meshes" / "shark.glb", force="mesh")
    for result in (res / "transfer" / "fish" / "clownfish" / "shark.glb", res / "compare" / "network" / "fish" / "clownfish" / "shark.glb"):
        out = trimesh.load(result, force="mesh")
        assert np.allclose(out.bounds, original.bounds, atol=1e-4)  # back in the original frame
        assert out.visual.kind == "texture"
    scene_in, scene_out = trimesh.load(DEMO / "scenes" / "farm.glb"), trimesh.load(res / "scenes" / "farm.glb")
    assert sorted(scene_in.graph.nodes_geometry) == sorted(scene_out.graph.nodes_geometry)
    assert "warning" in proc.stderr and "nothing_*" in proc.stderr  # the glob that matches nothing
    with open(res / "eval" / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted((r["category"], r["source"], r["target"], r["method"]) for r in rows) == [
        ("fish", "clownfish", "shark", "fmap"), ("fish", "clownfish", "shark", "network")]
    assert 0 <= float(rows[0]["hist_to_source"]) <= 1
    html = (res / "report" / "index.html").read_text()
    assert html.count("<img") >= 6 and "farm" in html

    # snakemake --report gathers the pictures declared with report().
    run_snakemake(work, "--report", str(work / "report.html"), *cfg)
    assert (work / "report.html").stat().st_size > 10_000

    # A second run has nothing to do.
    assert "Nothing to be done" in (lambda p: p.stdout + p.stderr)(run_snakemake(work, "-n", "--cores", "2", *cfg))

    # Every GLB a stage wrote says which stage, method and source made it.
    stages = {"normalized": "normalize", "simplified": "simplify", "augmented": "augment", "transfer": "transfer",
              "compare": "transfer"}
    for glb in res.rglob("*.glb"):
        record = read_record(glb)
        assert record is not None, glb
        folder = glb.relative_to(res).parts[0]
        if folder in stages:
            assert record["stage"] == stages[folder], glb
    assert read_record(res / "compare" / "network" / "fish" / "clownfish" / "shark.glb")["method"] == "network"
    assert read_record(res / "scenes" / "farm.glb")["method"] == "fmap"

    # The inspection-only triplanes are their own target: it runs only triplane jobs.
    jobs = planned_jobs(run_snakemake(work, "-n", "--cores", "2", "triplanes", *cfg))
    assert set(jobs) == {"triplane", "triplanes"} and jobs["triplane"] >= 2, jobs
    run_snakemake(work, "--cores", "2", "triplanes", *cfg)
    assert all((res / "triplanes" / f"{name}.h5").exists() for name in ("clownfish", "shark"))

    # Another method reruns the transfers it makes, and nothing upstream; the scores follow the files.
    config["transfer"] = {**config["transfer"], "method": "nn"}
    write_config(work, config)
    jobs = planned_jobs(run_snakemake(work, "-n", "--cores", "2", *cfg))
    assert jobs.get("transfer") == 1 and jobs.get("scene_transfer") == 1, jobs
    assert not {"train", "transfer_compare", "correspond", "features", "normalize"} & set(jobs), jobs
    run_snakemake(work, "--cores", "2", *cfg)
    assert read_record(res / "transfer" / "fish" / "clownfish" / "shark.glb")["method"] == "nn"
    with open(res / "eval" / "metrics.csv") as fh:
        assert sorted(r["method"] for r in csv.DictReader(fh)) == ["network", "nn"]

    # Adding a target plans only that target's chain: no retraining, nothing recomputed for shark.
    config["categories"]["fish"]["targets"]["pig"] = "meshes/pig.glb"
    write_config(work, config)
    jobs = planned_jobs(run_snakemake(work, "-n", "--cores", "2", *cfg))
    assert "train" not in jobs and "features_augmented" not in jobs
    for rule in ("normalize", "simplify", "features", "learned", "transfer", "transfer_compare", "correspond", "map_picture",
                 "evaluate_pair", "evaluate_pair_compare"):
        assert jobs.get(rule) == 1, jobs
    assert set(jobs) <= {"normalize", "simplify", "features", "learned", "triplane", "feature_picture", "transfer", "transfer_compare",
                         "correspond", "map_picture", "transfer_sheet", "compare_sheet", "evaluate_pair",
                         "evaluate_pair_compare", "evaluate", "gallery", "all"}, jobs

    # A broken target fails with a clear error; every other output is produced or left untouched.
    (work / "meshes" / "broken.off").write_text("OFF\n4 2 0\n0 0 0\n1 0 0\nnan 1 0\n0 0 1\n3 0 1 2\n3 0 1 3\n")
    config["categories"]["fish"]["targets"]["broken"] = "meshes/broken.off"
    write_config(work, config)
    shark = res / "transfer" / "fish" / "clownfish" / "shark.glb"
    before = shark.stat().st_mtime_ns
    proc = run_snakemake(work, "--cores", "2", *cfg, check=False)
    assert proc.returncode != 0
    assert (res / "transfer" / "fish" / "clownfish" / "pig.glb").exists()
    assert shark.stat().st_mtime_ns == before
    assert not (res / "normalized" / "broken.glb").exists()
    assert not list((res / "normalized").glob(".broken*"))
    log = (res / "logs" / "normalize" / "broken.log").read_text().strip().splitlines()
    assert len(log) == 1 and "broken.off" in log[0] and "NaN" in log[0]


@pytest.mark.slow  # whole one-shot runs: 18-59 s on an idle Xeon
def test_one_shot_run_reruns_what_the_method_needs_and_adds_one_target(tmp_path):
    """fmap, then nn, then the network, in one folder: each hands out its own file; then one more target."""
    out = tmp_path / "out"
    settings = json.dumps({k: v for k, v in TINY.items() if k not in ("evaluation", "transfer")})
    base = [sys.executable, "-m", "tritex", "run", "--source", str(DEMO / "fish" / "clownfish.glb"), "--out", str(out),
            "--settings", settings, "--target", str(DEMO / "fish" / "shark.glb")]
    log = out / "results" / "logs" / "tritex-run.log"
    first = out / "shark.glb"
    for method in ("fmap", "nn", "network"):
        proc = subprocess.run(base + ["--method", method], env=tool_env(), capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert read_record(first)["method"] == method
        assert "rule transfer:" in log.read_text()  # the log holds the latest run only
        assert ("rule train:" in log.read_text()) == (method == "network")
        assert trimesh.load(first, force="mesh").visual.kind == "texture"
    # One progress line per change, ending with every job done; Snakemake's own log went to a file.
    assert re.search(r"^\[\d+/\d+ jobs done\] running: train$", proc.stderr, re.M)
    assert re.search(r"^\[(\d+)/\1 jobs done\]$", proc.stderr, re.M)
    model = next((out / "results" / "models").rglob("*.pt"))
    stamps = (model.stat().st_mtime_ns, (out / "results" / "transfer" / "run" / "clownfish" / "shark.glb").stat().st_mtime_ns)
    proc = subprocess.run(base + [str(DEMO / "quadrupeds" / "pig.glb"), "--method", "network"], env=tool_env(),
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert read_record(out / "pig.glb")["method"] == "network"
    assert model.stat().st_mtime_ns == stamps[0]
    assert (out / "results" / "transfer" / "run" / "clownfish" / "shark.glb").stat().st_mtime_ns == stamps[1]
    assert "rule train" not in log.read_text()


@pytest.mark.slow  # whole one-shot runs: 18-59 s on an idle Xeon
def test_one_shot_nn_needs_no_model(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "tritex", "run", "--source", str(DEMO / "fish" / "clownfish.glb"),
                           "--out", str(out), "--method", "nn", "--settings", json.dumps({"bake": {"size": 64}}),
                           "--target", str(DEMO / "fish" / "shark.glb")], env=tool_env(), capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert trimesh.load(out / "shark.glb", force="mesh").visual.kind == "texture"
    assert not (out / "results" / "models").exists()


def test_demo_config_dry_run_lists_every_stage():
    proc = run_snakemake(REPO, "-n", "-F", "--cores", "2")
    out = proc.stdout + proc.stderr
    for rule in ("normalize", "simplify", "augment", "features", "train", "transfer", "scene_plan", "evaluate", "gallery"):
        assert re.search(rf"^{rule}\s+\d+$", out, re.M), rule
