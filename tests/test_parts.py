"""Body parts of the mesh collection (resources/meshes/parts.yaml) and the part score bench_keypoints reports."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from tritex.eval.parts import CATEGORY_PARTS, area_samples, face_labels, inequality, mesh_labels, part_agreement, parts_at
from tritex.runtime.errors import InputError

MESHES = Path(__file__).resolve().parents[1] / "resources" / "meshes"
COLLECTION = yaml.safe_load((MESHES / "keypoints.yaml").read_text())


def normalized(name):
    from tritex.geometry.stages import normalize

    entry = COLLECTION[name]
    return normalize(MESHES / entry["file"], (0.0, float(entry["rotate_y"]), 0.0)).mesh


@pytest.mark.parametrize("name", sorted(COLLECTION))
def test_every_mesh_has_its_categorys_parts_each_non_empty(name):
    mesh = normalized(name)
    labels, names = mesh_labels(MESHES / "parts.yaml", name, COLLECTION[name]["category"], mesh.vertices, mesh.faces)
    assert sorted(names) == sorted(CATEGORY_PARTS[COLLECTION[name]["category"]])
    assert labels.shape == (len(mesh.faces),) and labels.min() >= 0
    assert np.all(np.bincount(labels, minlength=len(names)) > 0), dict(zip(names, np.bincount(labels, minlength=len(names))))


def horse():
    mesh = normalized("quaternius_horse")
    labels, names = mesh_labels(MESHES / "parts.yaml", "quaternius_horse", "quadrupeds", mesh.vertices, mesh.faces)
    points, faces = area_samples(mesh.vertices, mesh.faces, 6000)
    return mesh, np.asarray(names)[labels], points, faces


def score(mesh, labels, points, faces, decoded):
    return part_agreement(labels[faces], parts_at(mesh.vertices, mesh.faces, labels, decoded))


def test_identity_map_scores_one():
    mesh, labels, points, faces = horse()
    result = score(mesh, labels, points, faces, points)
    assert result["share"] == 1.0
    assert set(result["parts"]) == set(CATEGORY_PARTS["quadrupeds"]) and min(result["parts"].values()) == 1.0


def test_left_right_swap_scores_the_unsided_share():
    mesh, labels, points, faces = horse()
    result = score(mesh, labels, points, faces, points * [-1, 1, 1])  # the horse is symmetric: its left on its right
    tri = mesh.vertices[mesh.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    unsided = area[~np.char.endswith(labels.astype(str), "left") & ~np.char.endswith(labels.astype(str), "right")].sum() / area.sum()
    assert 0.6 < unsided < 0.95
    assert result["share"] == pytest.approx(unsided, abs=0.03)
    assert max(result["parts"][p] for p in labels if "leg" in p) < 0.1


def test_head_tail_swap_scores_them_zero():
    mesh, labels, points, faces = horse()
    result = score(mesh, labels, points, faces, points * [1, 1, -1])  # front to back: the head onto the rump
    assert result["parts"]["head"] < 0.05 and result["parts"]["tail"] < 0.05
    assert result["share"] < 0.6


def test_rules_take_the_first_part_a_face_meets():
    vertices = np.array([[0.4, 0, 0], [0.5, 0, 0], [0.4, 0.1, 0], [-0.4, 0, 0], [-0.5, 0, 0], [-0.4, 0.1, 0],
                         [0, 0.4, 0], [0.1, 0.4, 0], [0, 0.5, 0]], float)
    faces = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    labels, names = face_labels(vertices, faces, {"top": ["y + 0.5 z > 0.3"], "left": ["x > 0"], "rest": []})
    assert [names[i] for i in labels] == ["left", "rest", "top"]
    coef, bound, side = inequality("-2 x + 0.5z < -0.25", "here")
    assert coef.tolist() == [-2.0, 0.0, 0.5] and bound == -0.25 and side == -1.0


def test_bad_rules_are_named():
    with pytest.raises(ValueError, match=r"mesh a: part p: 'z >> 1' is not a condition"):
        inequality("z >> 1", "mesh a: part p")
    with pytest.raises(ValueError, match="1 faces meet no part's rule"):
        face_labels(np.eye(3), np.array([[0, 1, 2]]), {"p": ["x > 5"]})
    mesh = normalized("blub")
    with pytest.raises(InputError, match=r"parts.yaml: no parts for mesh 'nothing'"):
        mesh_labels(MESHES / "parts.yaml", "nothing", "fish", mesh.vertices, mesh.faces)
    with pytest.raises(InputError, match=r"mesh 'blub' has parts tail, fin_left, fin_right, fin_dorsal, body; a birds mesh has"):
        mesh_labels(MESHES / "parts.yaml", "blub", "birds", mesh.vertices, mesh.faces)


def test_the_benchmark_summarises_parts_by_pair_and_keypoints_by_class():
    import sys

    sys.path.insert(0, str(MESHES.parents[1] / "benchmarks"))
    import bench_keypoints

    rows = [{"category": "fish", "source": "a", "target": "b", "method": "fmap", "parts": 0.9,
             "errors": {"tail_top": 0.05, "fin_left": 0.2, "dorsal": 0.05}},
            {"category": "fish", "source": "b", "target": "a", "method": "fmap", "parts": 0.7,
             "errors": {"tail_top": 0.15, "fin_left": 0.02, "nose": 0.01}}]
    summary = bench_keypoints.summarise_parts(rows, ["fmap"])
    assert [r["category"] for r in summary] == ["fish", "ALL (mean over pairs)"]
    assert summary[0]["mean"] == pytest.approx(0.8) and summary[0]["min pair"] == 0.7
    assert summary[0]["worst pair"] == "b -> a" and summary[0]["pairs under 0.8"] == 1
    classes = {r["class"]: r for r in bench_keypoints.by_class(rows, ["fmap"])}
    assert classes["tail tip"]["fmap"] == 0.5 and classes["fin"]["fmap"] == pytest.approx(2 / 3) and classes["fin"]["keypoints"] == 3
    assert classes["nose or beak"]["fmap"] == 1.0 and "hand" not in classes
