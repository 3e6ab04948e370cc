"""The position probe: a position-coded source transferred like any texture decodes to where each point came from."""

import numpy as np
import pytest
import yaml

from conftest import MESHES, shared_mesh
from tritex.features import FeatureConfig
from tritex.features.spectral import locate
from tritex.features.store import read_features
from tritex.geometry.stages import normalize
from tritex.geometry.mesh_io import load_mesh
from tritex.eval.probe import SWAP_DISTANCE, decoded, encoded, keypoint_scores, position_coded
from tritex.render.images import albedo
from tritex.config.settings import Bake
from tritex.transfer.source_asset import SourceAsset
from tritex.transfer.apply import prepare_raw, transfer_one
from tritex.geometry.stages import read_frame


def test_the_code_is_the_position_and_survives_interpolation():
    mesh = load_mesh(shared_mesh("fish/quaternius_fish3.glb"))
    mesh.vertices = mesh.vertices - (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0)) / 2  # the normalized frame
    mesh.vertices /= np.ptp(mesh.vertices, axis=0).max()
    coded = position_coded(mesh)
    face = np.arange(len(mesh.faces))
    bary = np.random.default_rng(0).dirichlet([1, 1, 1], size=len(face))
    points = np.einsum("nk,nkd->nd", bary, mesh.vertices[mesh.faces[face]])
    colours = albedo(coded, face, bary)
    assert np.abs(decoded(colours) - points).max() < 1e-5  # linear in position inside every face
    assert np.abs(colours - encoded(points)).max() < 1e-5


def test_a_self_transfer_decodes_to_within_one_percent(tmp_path):
    """fmap, baked into a 512^2 texture (8 bits per channel) and read back from the GLB in the target's frame."""
    n_glb, features, frame = prepare_raw(shared_mesh("fish/quaternius_fish3.glb"), tmp_path, 10000, FeatureConfig())
    source = SourceAsset(position_coded(load_mesh(n_glb)), read_features(features), str(features))
    transfer_one(None, n_glb, features, frame, tmp_path / "out.glb", "fmap", Bake(size=512), "none", source)
    target = load_mesh(n_glb)
    centres = target.vertices[target.faces].mean(axis=1)
    out = load_mesh(tmp_path / "out.glb")  # in the target's original frame
    to_original = read_frame(frame)
    face, bary = locate(out.vertices, out.faces, centres @ to_original[:3, :3].T + to_original[:3, 3])
    error = np.linalg.norm(decoded(albedo(out, face, bary)) - centres, axis=1)
    assert np.percentile(error, 99) < 0.01 and error.mean() < 0.004, (error.mean(), np.percentile(error, 99))


def test_keypoint_scores_count_hits_errors_and_swaps():
    source = {"nose": [0, 0, 0.5], "tail": [0, 0, -0.5], "foot": [0, -0.5, 0], "ear": [0.1, 0.4, 0.4]}
    found = {"nose": [0, 0.04, 0.5], "tail": [0, 0, 0.45], "foot": [0.0, -0.43, 0.0], "ear": [0.1, 0.4, 0.4]}
    s = keypoint_scores({k: np.asarray(v, float) for k, v in found.items()}, source)
    assert s["keypoints"] == 4 and s["pck5"] == 0.5 and s["pck10"] == 0.75  # nose 0.04, ear 0; foot 0.07; tail 0.95
    assert s["swaps"] == ["tail"] and SWAP_DISTANCE == 0.3
    assert s["mean_error"] == pytest.approx((0.04 + 0.95 + 0.07 + 0.0) / 4)
    with pytest.raises(ValueError, match="no keypoint name"):
        keypoint_scores({"x": np.zeros(3)}, source)


def test_every_mesh_of_the_collection_has_keypoints_on_its_surface():
    collection = yaml.safe_load((MESHES / "keypoints.yaml").read_text())
    assert sorted(collection) == sorted(p.stem for p in MESHES.glob("*/*.glb"))
    for name, entry in collection.items():
        assert (MESHES / entry["file"]).is_file() and entry["category"] == entry["file"].split("/")[0]
        mesh = normalize(MESHES / entry["file"], (0.0, entry["rotate_y"], 0.0)).mesh
        points = np.array(list(entry["keypoints"].values()))
        assert len(points) >= 5, name
        nearest = np.min(np.linalg.norm(points[:, None] - mesh.vertices[None], axis=2), axis=1)
        assert nearest.max() < 1e-3, name  # snapped to a vertex, in the canonical frame
