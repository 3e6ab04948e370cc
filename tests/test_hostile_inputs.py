"""Hostile side files and paths: a JSON file of the wrong shape, size or depth, and '{' or '}' in a mesh path.

Each is one line naming the file (or the config key) and the problem, and nothing is written.
"""

import json

import numpy as np
import pytest
import trimesh
import yaml

from conftest import DEMO, run_snakemake
from tritex.cli import main
from tritex.features import FeatureConfig, feature_attrs
from tritex.features.store import write_features
from tritex.geometry.provenance import make_record, stamped
from tritex.model import train  # noqa: F401 - imported here, its `log=sys.stderr` default is not one test's closed capture
from tritex.oneshot import handed_out
from tritex.runtime.json_file import MAX_BYTES, MAX_DEPTH, read_json

HOSTILE = {
    "list": ("[1, 2, 3]", "expected a JSON object at the top level, found a list"),
    "100k deep": ("[" * 100_000 + "]" * 100_000, f"it nests deeper than {MAX_DEPTH} levels"),
    "just past the depth cap": ('{"a": ' + "[" * MAX_DEPTH + "]" * MAX_DEPTH + "}", f"it nests deeper than {MAX_DEPTH} levels"),
    "5000-digit number": ('{"transform": ' + "7" * 5000 + "}", "holds an integer of 5,000 digits (at most 100)"),
    "oversize": (None, f"the file has {MAX_BYTES + 1:,} bytes, over the cap of {MAX_BYTES:,}"),
    "not JSON": ("{'transform': 1}", "not valid JSON (Expecting property name enclosed in double quotes"),
}


def hostile_file(path, name):
    """The file of case `name` at `path`; the oversize one is sparse, as its size is refused before reading."""
    text = HOSTILE[name][0]
    if text is None:
        with open(path, "wb") as f:
            f.truncate(MAX_BYTES + 1)
    else:
        path.write_text(text)
    return path


def error_lines(capsys) -> list[str]:
    return capsys.readouterr().err.strip().splitlines()


@pytest.fixture(scope="module")
def transfer_result(normalized_fish):
    """A GLB recorded as the network's transfer from fish3 (the normalized fish itself), for evaluate-pair."""
    result = normalized_fish / "result.glb"
    result.write_bytes(stamped((normalized_fish / "n.glb").read_bytes(), make_record("transfer", "fish3", {}, method="network")))
    return result


@pytest.mark.parametrize("name", HOSTILE)
def test_a_hostile_frame_for_evaluate_pair_is_one_line(tmp_path, capsys, normalized_fish, transfer_result, name):
    frame = hostile_file(tmp_path / "frame.json", name)
    out = tmp_path / "pair.json"
    code = main(["evaluate-pair", str(normalized_fish / "n.glb"), str(transfer_result), str(out), "--frame", str(frame),
                 "--label", "fish", "fish3", "t", "network", "--size", "32"])
    lines = error_lines(capsys)
    assert code == 2 and len(lines) == 1, lines
    assert lines[0].startswith(f"tritex evaluate-pair: error: {frame}: cannot read transform: {HOSTILE[name][1]}"), lines
    assert not out.exists()


def test_a_frame_of_the_right_type_but_no_matrix_is_one_line(tmp_path, capsys, normalized_fish, transfer_result):
    frame = tmp_path / "frame.json"
    frame.write_text(json.dumps({"to_normalized": [[1, 2], [3]]}))
    out = tmp_path / "pair.json"
    code = main(["evaluate-pair", str(normalized_fish / "n.glb"), str(transfer_result), str(out), "--frame", str(frame),
                 "--label", "fish", "fish3", "t", "network"])
    assert code == 2 and error_lines(capsys) == [f"tritex evaluate-pair: error: {frame}: expected a finite 4x4 'transform' matrix"]
    assert not out.exists()


@pytest.mark.parametrize("option", ["--transforms", "--normalization"])
def test_a_list_as_trains_transform_is_one_line_before_training(tmp_path, capsys, normalized_fish, option):
    """The normalization JSON is read before the first step, not when the checkpoint is written."""
    ball = trimesh.creation.icosphere(1)
    features = tmp_path / "f.h5"
    write_features(features, np.random.default_rng(0).normal(size=(len(ball.vertices), 4)), ball.vertices, ball.faces,
                   feature_attrs(FeatureConfig()))
    transform = hostile_file(tmp_path / "t.json", "list")
    variants = ["--transforms", str(transform)] if option == "--transforms" else ["--normalization", str(transform)]
    out = tmp_path / "model.pt"
    code = main(["train", str(normalized_fish / "n.glb"), str(out), "--features", str(features),
                 *([str(features)] if option == "--transforms" else []), *variants, "--steps", "1"])
    assert code == 2
    assert error_lines(capsys)[-1] == (f"tritex train: error: {transform}: cannot read transform: "
                                       "expected a JSON object at the top level, found a list")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.h5", "t.json"]


def test_hostile_pair_scores_and_scene_plans_are_one_line(tmp_path, capsys):
    rows = tmp_path / "pair.json"
    rows.write_text(json.dumps([{"psnr": 1.0}]))
    metrics, summary = tmp_path / "m.csv", tmp_path / "s.csv"
    assert main(["evaluate", str(rows), "--metrics", str(metrics), "--summary", str(summary)]) == 2
    assert error_lines(capsys) == [f"tritex evaluate: error: {rows}: cannot read pair scores: "
                                   "expected a JSON object at the top level, found a list"]
    rows.write_text(json.dumps({"category": "c", "source": "s", "target": "t", "method": "nn", "psnr": "high"}))
    assert main(["evaluate", str(rows), "--metrics", str(metrics), "--summary", str(summary)]) == 2
    assert error_lines(capsys) == [f"tritex evaluate: error: {rows}: pair scores: 'psnr' must be a number, found str"]
    assert not metrics.exists() and not summary.exists()

    plan = hostile_file(tmp_path / "plan.json", "100k deep")
    out = tmp_path / "part.glb"
    assert main(["scene-extract", str(DEMO / "scenes" / "farm.glb"), str(plan), "p", str(out)]) == 2
    assert error_lines(capsys) == [f"tritex scene-extract: error: {plan}: cannot read scene manifest: it nests deeper than {MAX_DEPTH} levels"]
    plan.write_text(json.dumps({"parts": [{"part": "p", "geometry": "g", "category": "c", "source": "s", "nodes": "n"}]}))
    assert main(["scene-extract", str(DEMO / "scenes" / "farm.glb"), str(plan), "p", str(out)]) == 2
    assert "its names must be strings and its nodes a list of them" in error_lines(capsys)[0]
    assert not out.exists()


def test_a_hostile_record_of_handed_out_results_counts_as_none(tmp_path):
    """tritex run then replaces no file already in the folder (check_no_foreign_files), and rewrites the record."""
    (tmp_path / "results").mkdir()
    for name in ("100k deep", "list", "5000-digit number"):
        hostile_file(tmp_path / "results" / "handed_out.json", name)
        assert handed_out(tmp_path) == {}


def test_the_reader_keeps_what_tritex_writes(tmp_path):
    path = tmp_path / "ok.json"
    path.write_text(json.dumps({"transform": [[1.5, 0], [0, 1]], "seed": 12345678901234567890, "psnr": float("nan")}))
    value = read_json(path)
    assert value["transform"] == [[1.5, 0], [0, 1]] and value["seed"] == 12345678901234567890
    assert read_json(hostile_file(tmp_path / "l.json", "list"), list) == [1, 2, 3]


BRACED = "meshes/{asset}.glb"


@pytest.mark.parametrize("where", ["target", "ground truth"])
def test_braces_in_a_config_path_are_one_line_at_snakemake_n(tmp_path, where):
    work = tmp_path / "work"
    (work / "meshes").mkdir(parents=True)
    (work / BRACED).write_bytes((DEMO / "fish" / "shark.glb").read_bytes())
    (work / "meshes" / "t1.glb").write_bytes((DEMO / "fish" / "clownfish.glb").read_bytes())
    fish = {"sources": {"blub": str(DEMO / "fish" / "blub.glb")}, "targets": {"t1": "meshes/t1.glb"}}
    config = {"categories": {"fish": fish}}
    if where == "target":
        fish["targets"]["t1"], key = BRACED, "categories.fish.targets.t1"
    else:
        config["evaluation"], key = {"ground_truth": {"t1": BRACED}}, "evaluation.ground_truth.t1"
    cfg = tmp_path / "config.yaml"
    cfg.write_text(yaml.safe_dump(config))
    proc = run_snakemake(work, "-n", "--cores", "1", "--configfile", str(cfg), check=False, timeout=300)
    out = proc.stdout + proc.stderr
    lines = [line for line in out.splitlines() if "config.yaml: " in line]
    assert proc.returncode != 0 and len(lines) == 1, out[-3000:]
    assert f"config.yaml: key '{key}': path '{BRACED}' holds '{{' or '}}', which Snakemake reads as a wildcard" in lines[0]
    assert "Building DAG of jobs" not in out and not (work / "results").exists()


@pytest.mark.parametrize("option", ["--target", "--out"])
def test_braces_in_a_target_or_the_folder_of_tritex_run_are_one_line(tmp_path, capsys, option):
    target, out = tmp_path / "fish.glb", tmp_path / "out"
    if option == "--target":
        target = tmp_path / "fish{1}.glb"
    else:
        out = tmp_path / "out{1}"
    target.write_bytes((DEMO / "fish" / "shark.glb").read_bytes())
    code = main(["run", "--source", str(DEMO / "fish" / "blub.glb"), "--target", str(target), "--out", str(out)])
    braced = target if option == "--target" else out
    assert code == 2
    assert error_lines(capsys) == [f"tritex run: error: {option}: path '{braced}' holds '{{' or '}}', which Snakemake reads "
                                   "as a wildcard (it would track another file, or fail); rename the file, or name a link "
                                   "to it, without braces"]
    assert not out.exists()
