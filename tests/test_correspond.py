"""The correspondence method: accurate maps on deformed real meshes, exact self-transfer, no
left/right flips, rotated targets aligned, and every fallback (pieces, non-manifold, no spectrum)."""

import json
import subprocess
import sys

import h5py
import numpy as np
import pytest
import trimesh

from conftest import REPO, shared_mesh, tool_env
from tritex.correspond import (project_to_triangles, read_map,
                               rotation_angle_deg, similarity_fit, write_map)
from tritex.deform import bend, load_normalized, renormalize, small_rotation
from tritex.evaluate import evaluate_pair
from tritex.features import FeatureConfig
from tritex.features.spectral import compute_spectral, locate
from tritex.features.store import read_features
from tritex.errors import MeshError
from tritex.mesh_io import save_glb
from tritex.meshdata import Mesh
from tritex.transfer import BakeSettings, SourceAsset, correspondence, prepare_raw, transfer_one

# Measured on the bent clownfish (quaternius_fish3, 1374 spectral vertices after refinement):
# mean error of the precise map 0.0011-0.0016 of the unit box; the bound leaves room for
# platform differences in the eigensolver.
MAP_ERROR_BOUND = 0.006
SELF_PSNR_DB = 35.0  # fmap self-transfer of Spot measured at 49-60+ dB (resampling only)
ROTATION_BOUND_DEG = 2.0


def prepared(tmp, name: str, mesh: Mesh):
    raw = tmp / f"{name}_raw.glb"
    save_glb(mesh, raw)
    folder = tmp / name
    folder.mkdir()
    return prepare_raw(raw, folder, 10000, FeatureConfig())


def ground_truth_points(source: Mesh, target: Mesh, points: np.ndarray) -> np.ndarray:
    """Where target points came from on the source, for deformations that keep the triangulation."""
    face, bary = locate(target.vertices, target.faces, points)
    return np.einsum("nk,nkd->nd", bary, source.vertices[source.faces[face]])


@pytest.fixture(scope="module")
def fish(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fish")
    source = load_normalized(shared_mesh("fish/quaternius_fish3.glb"))
    bent = renormalize(bend(source))
    return tmp, source, bent, prepared(tmp, "source", source), prepared(tmp, "bent", bent.bare())


def test_map_of_a_bent_copy_is_accurate(fish):
    tmp, source, bent, src_files, tgt_files = fish
    src, tgt = read_features(src_files[1]), read_features(tgt_files[1])
    dense = correspondence(src, tgt)
    # back to the source's normalized frame: both files are renormalized copies
    truth = ground_truth_points(source, bent, tgt.spectral.vertices)
    error = np.linalg.norm(dense.source_points - truth, axis=1)
    assert error.mean() < MAP_ERROR_BOUND, error.mean()
    assert np.percentile(error, 95) < 5 * MAP_ERROR_BOUND
    # every target vertex maps into a source triangle, with barycentrics that sum to one
    assert dense.source_face.max() < len(src.spectral.faces)
    np.testing.assert_allclose(dense.source_bary.sum(axis=1), 1.0, atol=1e-6)
    assert (dense.source_bary >= -1e-9).all()


def test_symmetric_fish_is_not_mirrored(fish):
    """The clownfish is left/right symmetric (x is its lateral axis): every point must stay on its side."""
    _, source, bent, src_files, tgt_files = fish
    src, tgt = read_features(src_files[1]), read_features(tgt_files[1])
    dense = correspondence(src, tgt)
    truth = ground_truth_points(source, bent, tgt.spectral.vertices)
    lateral = np.abs(truth[:, 0]) > 0.02
    same_side = np.sign(dense.source_points[lateral, 0]) == np.sign(truth[lateral, 0])
    assert same_side.mean() > 0.97, same_side.mean()


def test_rotated_target_is_aligned_within_two_degrees(fish, tmp_path):
    _, source, _, src_files, _ = fish
    rotated = renormalize(small_rotation(source, max_deg=150.0, seed=3))
    tgt_files = prepared(tmp_path, "rotated", rotated.bare())
    dense = correspondence(read_features(src_files[1]), read_features(tgt_files[1]))
    true_fit = similarity_fit(rotated.vertices, source.vertices)  # same vertices, known correspondence
    assert rotation_angle_deg(true_fit) > 70  # the test really rotates
    residual = np.linalg.inv(true_fit) @ dense.target_to_source
    assert rotation_angle_deg(residual) < ROTATION_BOUND_DEG


def test_fmap_self_transfer_reproduces_the_texels(tmp_path):
    spot = load_normalized(shared_mesh("quadrupeds/spot_cow.glb"))
    files = prepared(tmp_path, "spot", spot)
    out = tmp_path / "self.glb"
    transfer_one(None, *files, out, "fmap", BakeSettings(size=512), source=SourceAsset.load(files[0], files[1]),
                 map_out=tmp_path / "map.h5")
    scores = evaluate_pair(files[0], out, files[2], tmp_path / "spot_raw.glb", size=128)
    assert scores["psnr"] > SELF_PSNR_DB, scores
    assert 0.95 < scores["sharpness"] < 1.05
    dense = read_map(tmp_path / "map.h5")
    assert rotation_angle_deg(dense.target_to_source) < 0.5


def test_precise_projection_matches_brute_force():
    rng = np.random.default_rng(0)
    a, b, c, p = (rng.normal(size=(500, 7)) for _ in range(4))
    bary, dist = project_to_triangles(p, a, b, c)
    grid = np.array([(u, v) for u in np.linspace(0, 1, 61) for v in np.linspace(0, 1, 61) if u + v <= 1 + 1e-12])
    pts = a[:, None] + grid[None, :, :1] * (b - a)[:, None] + grid[None, :, 1:] * (c - a)[:, None]
    brute = ((pts - p[:, None]) ** 2).sum(axis=2).min(axis=1)
    assert (dist <= brute + 1e-9).all()  # never worse than any sampled point of the triangle
    recon = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    np.testing.assert_allclose(((recon - p) ** 2).sum(axis=1), dist, rtol=1e-6, atol=1e-9)


def _two_pieces(mesh: Mesh, offset=(0.0, 0.0, 0.9), scale=0.15) -> Mesh:
    """`mesh` plus a small separate sphere (an eye, a fin): a target of two shells."""
    ball = trimesh.creation.icosphere(2, radius=scale)
    v = np.vstack([mesh.vertices, ball.vertices + np.asarray(offset)]).astype(np.float32)
    f = np.vstack([mesh.faces, ball.faces + len(mesh.vertices)])
    return Mesh(v, f)


def test_disconnected_pieces_warn_and_take_nn_colours(fish, tmp_path, capfd):
    _, _, bent, src_files, _ = fish
    tgt_files = prepared(tmp_path, "pieces", _two_pieces(bent.bare()))
    target = read_features(tgt_files[1])
    assert target.spectral.shells == 2 and target.spectral.coverage > 0.5
    assert not target.spectral.shell_faces.all()
    out = tmp_path / "pieces.glb"
    transfer_one(None, *tgt_files, out, "fmap", BakeSettings(size=128), source=SourceAsset.load(src_files[0], src_files[1]))
    err = capfd.readouterr().err
    assert "2 separate pieces" in err and "largest" in err
    assert trimesh.load(out, force="mesh").visual.kind == "texture"


def test_non_manifold_target_gets_a_spectrum_and_a_warning(tmp_path, capfd):
    """Three fans share one edge: non-manifold. The tufted Laplacian copes; the user is told."""
    box = trimesh.creation.box()
    fin = np.array([[0.5, 0.5, 0.5], [0.5, 0.5, -0.5], [1.5, 0.5, 0.0]])  # a flap on an existing edge
    edge = [int(np.argmin(np.linalg.norm(box.vertices - q, axis=1))) for q in fin[:2]]
    v = np.vstack([box.vertices, fin[2:]])
    f = np.vstack([box.faces, [[edge[0], edge[1], len(box.vertices)]]])
    mesh = trimesh.Trimesh(v, f, process=False).subdivide().subdivide()
    files = prepared(tmp_path, "flap", Mesh(np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces)))
    err = capfd.readouterr().err
    assert "non-manifold" in err
    assert read_features(files[1]).spectral is not None


def test_no_spectrum_falls_back_to_nn(fish, tmp_path, capfd):
    _, _, _, src_files, tgt_files = fish
    stripped = tmp_path / "nospectrum.h5"
    with h5py.File(tgt_files[1], "r") as f_in, h5py.File(stripped, "w") as f_out:
        for key in ("features", "vertices", "faces"):
            f_out.create_dataset(key, data=f_in[key][()])
        for key, value in f_in.attrs.items():
            f_out.attrs[key] = value
    out = tmp_path / "fallback.glb"
    transfer_one(None, tgt_files[0], stripped, tgt_files[2], out, "fmap", BakeSettings(size=128),
                 source=SourceAsset.load(src_files[0], src_files[1]))
    err = capfd.readouterr().err
    assert "no Laplacian spectrum" in err and "falls back to nn" in err
    assert out.is_file()


def test_degenerate_mesh_has_no_spectrum():
    with pytest.raises(ValueError, match="no non-degenerate surface"):
        compute_spectral(np.zeros((3, 3)), np.array([[0, 1, 2]]))


def test_hostile_map_file_is_refused(fish, tmp_path):
    _, _, _, src_files, tgt_files = fish
    bad = tmp_path / "bad.h5"
    with h5py.File(bad, "w") as f:
        f.attrs["format"] = "tritex-map/1"
        f.create_dataset("target_vertices", data=np.zeros((3, 3)))
    with pytest.raises(MeshError, match="bad.h5"):
        read_map(bad)
    dense = correspondence(read_features(src_files[1]), read_features(tgt_files[1]))
    dense.source_face[:] = 10**6  # points at faces the source does not have
    write_map(tmp_path / "far.h5", dense)
    with pytest.raises(MeshError, match="faces the source does not have"):
        transfer_one(None, *tgt_files, tmp_path / "x.glb", "fmap", source=SourceAsset.load(src_files[0], src_files[1]),
                     map_h5=tmp_path / "far.h5")
    assert not (tmp_path / "x.glb").exists()


def test_cli_correspond_and_map_picture(fish, tmp_path):
    _, _, _, src_files, tgt_files = fish
    env = tool_env()
    run = lambda *args: subprocess.run([sys.executable, "-m", "tritex.cli", *map(str, args)], env=env, capture_output=True,
                                       text=True, cwd=REPO)
    proc = run("correspond", src_files[1], tgt_files[1], tmp_path / "m.h5")
    assert proc.returncode == 0, proc.stderr
    proc = run("map-picture", src_files[0], tgt_files[0], src_files[1], tgt_files[1], tmp_path / "m.h5", tmp_path / "m.png",
               "--size", 64)
    assert proc.returncode == 0, proc.stderr
    from PIL import Image

    image = np.asarray(Image.open(tmp_path / "m.png"))
    assert image.shape == (128, 192, 3) and image.std() > 10
    proc = run("transfer", src_files[0], tgt_files[0], tmp_path / "t.glb", "--features", tgt_files[1], "--frame", tgt_files[2],
               "--method", "fmap", "--source-features", src_files[1], "--map", tmp_path / "m.h5", "--bake-size", 64)
    assert proc.returncode == 0, proc.stderr
    assert trimesh.load(tmp_path / "t.glb", force="mesh").visual.kind == "texture"
    proc = run("transfer", src_files[0], tgt_files[0], tmp_path / "u.glb", "--features", tgt_files[1], "--method", "fmap")
    assert proc.returncode != 0 and "--source-features" in proc.stderr


def test_one_shot_fmap_trains_nothing(tmp_path):
    src, tgt = shared_mesh("fish/quaternius_fish3.glb"), shared_mesh("fish/quaternius_fish2.glb")
    proc = subprocess.run([sys.executable, "-m", "tritex.cli", "run", "--source", str(src), "--target", str(tgt),
                           "--out", str(tmp_path / "out"), "--method", "fmap", "--settings", json.dumps({"bake": {"size": 64}})],
                          env=tool_env(), capture_output=True, text=True, cwd=REPO, timeout=900)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert (tmp_path / "out" / "quaternius_fish2.glb").is_file()
    assert not (tmp_path / "out" / "results" / "models").exists()
    assert not (tmp_path / "out" / "results" / "augmented").exists()
    assert (tmp_path / "out" / "results" / "maps").is_dir()
