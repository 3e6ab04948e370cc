"""Whole datasets in chunks: the same per-target files as per-target jobs, one target's work for one new
target, and a broken mesh that stops only itself (tritex.runtime.batch, workflow/rules/chunks.smk)."""

import csv
import json
import os
import re
import shutil

import pytest

from conftest import DEMO, differing_files, run_snakemake
from test_workflow import planned_jobs, tiny_project, write_config
from tritex.cli import main
from tritex.runtime.batch import chunk_count, chunk_of, collect_failures, run_chunk

FISH = DEMO / "fish"


def test_chunk_counts_are_powers_of_two_that_follow_the_dataset():
    assert [chunk_count(n, 50) for n in (0, 1, 50, 51, 100, 101, 10_000, 50_000)] == [1, 1, 1, 2, 2, 4, 256, 1024]
    assert chunk_count(10, 1) == 16


def test_a_new_target_moves_no_other_target():
    names = [f"t{i:05d}" for i in range(2000)]
    before = {n: chunk_of(n, 64) for n in names}
    after = {n: chunk_of(n, 64) for n in names + ["aardvark"]}
    assert all(after[n] == before[n] for n in names)
    sizes = [list(before.values()).count(k) for k in range(64)]
    assert min(sizes) > 10 and max(sizes) < 60  # about 31 each: the hash spreads the names


def _normalize_item(name, mesh, out_dir):
    out = [str(out_dir / f"{name}.glb"), str(out_dir / f"{name}.json")]
    return {"name": name, "target": name, "argv": ["normalize", str(mesh), out[0], "--transform", out[1]],
            "inputs": [str(mesh)], "outputs": out}


def test_a_chunk_keeps_current_items_redoes_changed_ones_and_isolates_a_broken_one(tmp_path):
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    shutil.copy(FISH / "shark.glb", meshes / "shark.glb")
    shutil.copy(FISH / "clownfish.glb", meshes / "clownfish.glb")
    (meshes / "junk.glb").write_bytes(b"glTF but not really")
    out, stamps = tmp_path / "out", tmp_path / "stamps"
    items = [_normalize_item(n, meshes / f"{n}.glb", out) for n in ("shark", "junk", "clownfish")]

    first = run_chunk(main, "normalize", items, tmp_path / "m1.json", stamps, "v1")
    assert [i["status"] for i in first["items"]] == ["done", "failed", "done"]
    assert "junk.glb" in first["items"][1]["error"] and "error" in first["items"][1]["error"]
    assert not (out / "junk.glb").exists() and not (stamps / "junk.json").exists()
    shark_mtime = os.stat(out / "shark.glb").st_mtime_ns

    shutil.copy(FISH / "blub.glb", meshes / "clownfish.glb")  # new bytes under the same name
    second = run_chunk(main, "normalize", items, tmp_path / "m2.json", stamps, "v1")
    assert [i["status"] for i in second["items"]] == ["kept", "failed", "done"]
    assert os.stat(out / "shark.glb").st_mtime_ns == shark_mtime  # not rewritten
    assert json.loads((tmp_path / "m2.json").read_text())["counts"] == {"done": 1, "kept": 1, "failed": 1, "skipped": 0}

    third = run_chunk(main, "normalize", items, tmp_path / "m3.json", stamps, "v2")  # the stage's code changed
    assert [i["status"] for i in third["items"]] == ["done", "failed", "done"]

    # a later stage skips what an earlier one could not make, and failures.csv names the target once
    later = [{"name": n, "target": n, "argv": ["simplify", str(out / f"{n}.glb"), str(tmp_path / f"{n}_s.glb"), "--faces", "200"],
              "inputs": [str(out / f"{n}.glb")], "outputs": [str(tmp_path / f"{n}_s.glb")]} for n in ("shark", "junk")]
    fourth = run_chunk(main, "simplify", later, tmp_path / "m4.json", tmp_path / "stamps4", "v1", after=[tmp_path / "m3.json"])
    assert [i["status"] for i in fourth["items"]] == ["done", "skipped"]
    assert fourth["items"][1]["failed_stage"] == "normalize"
    rows = collect_failures([tmp_path / "m3.json", tmp_path / "m4.json"], tmp_path / "failures.csv")
    assert [(r["target"], r["stage"]) for r in rows] == [("junk", "normalize")]
    assert list(csv.DictReader(open(tmp_path / "failures.csv")))[0]["item"] == "junk"


def test_an_item_name_cannot_leave_the_stamp_folder(tmp_path):
    item = _normalize_item("x", FISH / "shark.glb", tmp_path) | {"name": "../../escape"}
    with pytest.raises(ValueError, match="leaves the stamp folder"):
        run_chunk(main, "normalize", [item], tmp_path / "m.json", tmp_path / "stamps", "v1")


def _chunked_project(work, names, **batch):
    config = tiny_project(work, targets=names, scene=False)
    config["transfer"] = {"compare": []}  # fmap alone: no training, so the runs stay short
    config["batch"] = {"min_targets": 0} | batch
    write_config(work, config)
    return config


def test_a_broken_mesh_in_a_chunk_stops_only_itself(tmp_path):
    """One chunk holds two good targets and one broken file: the run ends, the good ones are
    transferred and scored, the broken one is named once in failures.csv and shown as not made."""
    config = _chunked_project(tmp_path, ("shark", "pig"), targets=10)
    (tmp_path / "meshes" / "broken.glb").write_bytes(b"\x00" * 64)
    config["categories"]["fish"]["targets"]["broken"] = "meshes/broken.glb"
    write_config(tmp_path, config)
    run_snakemake(tmp_path, "--cores", "2")
    assert "warning: 1 target(s) failed" in (tmp_path / "results/logs/failures.log").read_text()

    rows = list(csv.DictReader(open(tmp_path / "results/eval/failures.csv")))
    assert [(r["target"], r["stage"]) for r in rows] == [("broken", "normalize")]
    assert "broken.glb" in rows[0]["error"]
    for t in ("shark", "pig"):
        assert (tmp_path / f"results/transfer/fish/clownfish/{t}.glb").stat().st_size > 1000
    assert not (tmp_path / "results/transfer/fish/clownfish/broken.glb").exists()
    transfer = json.loads((tmp_path / "results/chunks/transfer-fmap/0.json").read_text())
    assert {i["target"]: i["status"] for i in transfer["items"]} == {"broken": "skipped", "pig": "done", "shark": "done"}
    scored = {r["target"] for r in csv.DictReader(open(tmp_path / "results/eval/metrics.csv"))}
    assert scored == {"shark", "pig"}
    assert "broken (fmap): not made" in (tmp_path / "results/report/index.html").read_text()
    assert "Nothing to be done" in run_snakemake(tmp_path, "-n", "--cores", "2").stdout


@pytest.fixture(scope="module")
def per_target_and_chunked(tmp_path_factory):
    """The same three targets run by per-target jobs and in chunks of about two."""
    targets = ("shark", "pig", "blub")
    plain, chunked = tmp_path_factory.mktemp("per_target"), tmp_path_factory.mktemp("chunked")
    for work, batch in ((plain, {"min_targets": 1000}), (chunked, {"targets": 2})):
        config = _chunked_project(work, targets, **batch)
        shutil.copy(FISH / "blub.glb", work / "meshes" / "blub.glb")
        config["categories"]["fish"]["targets"]["blub"] = "meshes/blub.glb"
        write_config(work, config)
        run_snakemake(work, "--cores", "2")
    return plain, chunked, config


@pytest.mark.slow  # two whole runs and a third: about 3 minutes on an idle Xeon
def test_chunks_write_the_per_target_files_byte_for_byte(per_target_and_chunked):
    plain, chunked, _ = per_target_and_chunked
    assert not (plain / "results/chunks").exists()
    per_target = sorted(p.relative_to(plain) for p in (plain / "results").rglob("*") if p.is_file()
                        and any(t in p.name for t in ("shark", "pig", "blub")) and "logs" not in p.parts and "benchmarks" not in p.parts)
    assert len(per_target) >= 24  # normalized, simplified, features, map, transfer, scores and pictures of 3 targets
    # the gallery's copies (report/img, report/models) are numbered by its layout
    compared = [rel for rel in per_target if not ("report" in rel.parts and rel.parts[2] in ("img", "models"))]
    assert differing_files(plain, chunked, compared) == []
    assert (chunked / "results/eval/metrics.csv").read_text() == (plain / "results/eval/metrics.csv").read_text()


@pytest.mark.slow
def test_adding_a_target_reruns_only_its_chunks_new_work(per_target_and_chunked):
    _, work, config = per_target_and_chunked
    old = {t: (work / f"results/transfer/fish/clownfish/{t}.glb").stat().st_mtime_ns for t in ("shark", "pig", "blub")}
    shutil.copy(DEMO / "quadrupeds" / "cow.glb", work / "meshes" / "cow.glb")
    config["categories"]["fish"]["targets"]["cow"] = "meshes/cow.glb"  # 4 targets: still 2 chunks
    write_config(work, config)

    dry = run_snakemake(work, "-n", "--cores", "2")
    chunk = chunk_of("cow", 2)
    assert chunk == chunk_of("shark", 2)  # so the chunk that reruns holds a target that must be kept
    jobs = planned_jobs(dry)
    assert jobs["chunk"] == 10  # the ten stages of cow's chunk (learned among them), and no other chunk's
    assert all(line.endswith(f"chunk={chunk}") for line in re.findall(r"wildcards: stage=[\w-]+, chunk=\d+", dry.stdout))

    run_snakemake(work, "--cores", "2")
    transfer = json.loads((work / f"results/chunks/transfer-fmap/{chunk}.json").read_text())
    statuses = {i["target"]: i["status"] for i in transfer["items"]}
    assert statuses["cow"] == "done" and set(statuses.values()) <= {"done", "kept"}
    assert [t for t, s in statuses.items() if s == "done"] == ["cow"]
    assert {t: (work / f"results/transfer/fish/clownfish/{t}.glb").stat().st_mtime_ns for t in old} == old
    assert "Nothing to be done" in run_snakemake(work, "-n", "--cores", "2").stdout
