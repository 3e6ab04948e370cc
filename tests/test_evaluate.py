"""The evaluation stage: the paper's protocol on a pair, weighted metrics through their loaders, the table."""

import csv
import json

import numpy as np
import pytest
import torch
import yaml

from conftest import shared_mesh
from test_metrics import TINY_VISION, random_inception_file
from tritex.cli import main
from tritex.eval.deform import make_benchmark
from tritex.eval.evaluate import evaluate_pair, write_table
from tritex.geometry.mesh_io import load_mesh, save_glb
from tritex.geometry.stages import normalize_file, read_transform
from tritex.geometry.provenance import make_record, stamped


@pytest.fixture(scope="module")
def fish(normalized_fish):
    return normalized_fish


def test_self_pair_is_perfect_and_a_recoloured_one_is_not(fish, tmp_path):
    original = shared_mesh("fish/quaternius_fish3.glb")
    same = evaluate_pair(fish / "n.glb", original, read_transform(fish / "n.json"), original, size=96)
    assert same["psnr"] == np.inf or same["psnr"] > 60
    assert same["hist_to_source"] < 1e-9 and abs(same["sharpness"] - 1) < 1e-6 and same["delta_e"] < 1e-6
    grey = load_mesh(original)
    grey.colors[:, :3] = 0.5
    save_glb(grey, tmp_path / "grey.glb")
    worse = evaluate_pair(fish / "n.glb", tmp_path / "grey.glb", read_transform(fish / "n.json"), original, size=96)
    assert worse["psnr"] < 20 and worse["hist_to_source"] > 0.5 and worse["sharpness"] < 0.5
    with pytest.raises(TypeError, match="4x4 normalization matrix"):  # the JSON's path, as three benchmarks once passed
        evaluate_pair(fish / "n.glb", original, fish / "n.json", original, size=96)


def test_weighted_metrics_run_through_their_loaders(fish, tmp_path):
    from transformers import CLIPVisionConfig, CLIPVisionModelWithProjection

    inception, _ = random_inception_file(tmp_path, dims=64)
    torch.manual_seed(0)
    CLIPVisionModelWithProjection(CLIPVisionConfig(**TINY_VISION, projection_dim=16)).save_pretrained(tmp_path / "clip")
    original = shared_mesh("fish/quaternius_fish3.glb")
    row = evaluate_pair(fish / "n.glb", original, read_transform(fish / "n.json"), None, 64, str(inception), str(tmp_path / "clip"))
    assert row["sifid"] == pytest.approx(0.0, abs=1e-3)
    assert row["clip"] == pytest.approx(1.0, abs=1e-4)
    shark = shared_mesh("fish/quaternius_shark.glb")
    normalize_file(shark, tmp_path / "s.glb", tmp_path / "s.json")
    other = evaluate_pair(fish / "n.glb", shark, read_transform(tmp_path / "s.json"), None, 64, str(inception), str(tmp_path / "clip"))
    assert other["sifid"] > max(100 * row["sifid"], 1e-4) and other["clip"] < row["clip"]
    assert "psnr" not in other  # no ground truth, no pixel-aligned metrics


def test_table_averages_within_categories_first(tmp_path):
    rows = [
        {"category": "a", "source": "s", "target": "t1", "method": "network", "psnr": 10.0},
        {"category": "a", "source": "s", "target": "t2", "method": "network", "psnr": 20.0},
        {"category": "a", "source": "s", "target": "t3", "method": "network", "psnr": 30.0},
        {"category": "b", "source": "u", "target": "v", "method": "network", "psnr": 40.0},
    ]
    write_table(rows, tmp_path / "m.csv", tmp_path / "s.csv")
    with open(tmp_path / "s.csv") as fh:
        summary = {r["category"]: r for r in csv.DictReader(fh)}
    assert float(summary["a"]["psnr"]) == pytest.approx(20.0)
    assert float(summary["ALL (mean of categories)"]["psnr"]) == pytest.approx(30.0)  # not the pooled 25
    with open(tmp_path / "m.csv") as fh:
        assert len(list(csv.DictReader(fh))) == 4


def test_evaluate_cli_and_make_benchmark_cli(fish, tmp_path, capsys):
    cfg = {"meshes": {"fish3": str(shared_mesh("fish/quaternius_fish3.glb"))}, "deformations": ["aniso", "bend"], "seed": 0}
    (tmp_path / "bench.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["make-benchmark", str(tmp_path / "bench.yaml"), str(tmp_path / "bench")]) == 0
    manifest = json.loads((tmp_path / "bench" / "manifest.json").read_text())
    assert [r["deformation"] for r in manifest] == ["aniso", "bend"]
    gt = tmp_path / "bench" / manifest[0]["gt"]
    bare = tmp_path / "bench" / manifest[0]["bare"]
    assert not load_mesh(bare).has_appearance and load_mesh(gt).has_appearance
    normalize_file(bare, tmp_path / "t.glb", tmp_path / "t.json")
    pair = tmp_path / "pair.json"
    args = ["evaluate-pair", str(fish / "n.glb"), str(gt), str(pair), "--frame", str(tmp_path / "t.json"),
            "--gt", str(gt), "--label", "fish", "fish3", "aniso", "network", "--size", "64"]
    assert main(args) == 2 and not pair.exists()  # the ground truth is no transfer: its record says make-benchmark
    result = tmp_path / "result.glb"  # the ground truth, recorded as the network's transfer from fish3
    result.write_bytes(stamped(gt.read_bytes(), make_record("transfer", "fish3", {}, method="network")))
    args[2] = str(result)
    assert main(args) == 0
    assert json.loads(pair.read_text())["psnr"] > 60  # the ground truth scored against itself
    assert main(["evaluate", str(pair), "--metrics", str(tmp_path / "m.csv"), "--summary", str(tmp_path / "s.csv"),
                 "--markdown", str(tmp_path / "s.md")]) == 0
    assert "| fish | network | 1 |" in (tmp_path / "s.md").read_text()
