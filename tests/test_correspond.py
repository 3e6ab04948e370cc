"""The correspondence method: accurate maps on deformed real meshes, exact self-transfer, no
left/right flips, rotated targets aligned, and every fallback (pieces, non-manifold, no spectrum)."""

import json
import subprocess
import sys

import h5py
import numpy as np
import pytest
import trimesh

from conftest import DEMO, REPO, shared_mesh, tool_env
from tritex.transfer.correspond import (project_to_triangles, read_map,
                               rotation_angle_deg, similarity_fit, write_map)
from tritex.transfer.bake import export_glb
from tritex.eval.deform import bend, fatter_body, load_normalized, remesh, renormalize, rotated_bend, small_rotation, turn
from tritex.geometry.stages import read_transform, rotation_matrix, transformed
from tritex.render.images import albedo
from tritex.eval.evaluate import evaluate_pair
from tritex.features import FeatureConfig
from tritex.features.spectral import compute_spectral, locate
from tritex.features.store import read_features
from tritex.runtime.errors import MeshError
from tritex.geometry.mesh_io import save_glb
from tritex.geometry.mesh import Mesh
from tritex.geometry.mesh_io import load_mesh
from tritex.geometry.mesh import merge
from tritex.transfer.pieces import piece_labels
from tritex.eval.probe import position_coded
from tritex.config.settings import Bake
from tritex.transfer.fmap_field import MapLookup, correspondence
from tritex.transfer.source_asset import SourceAsset
from tritex.transfer.bake import bake
from tritex.transfer.apply import prepare_raw, transfer_one, transfer_raw
from tritex.geometry.stages import read_frame

# Measured on the bent clownfish (quaternius_fish3, 1374 spectral vertices after refinement), AMD EPYC,
# 2026-12-17: mean error of the map 0.0065 of the unit box (the registration's images, snapped to the
# spectral map's where the two agree); the bound leaves room for other CPUs' eigensolvers.
MAP_ERROR_BOUND = 0.012
# The same fish 1.5 times fatter in its middle (tritex.eval.deform.fatter_body): mean error 0.0025, measured as above.
PARTWISE_ERROR_BOUND = 0.006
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
    # every target vertex maps into a triangle of the source's feature mesh, with barycentrics that sum to one
    assert dense.source_face.max() < len(src.faces)
    np.testing.assert_allclose(dense.source_bary.sum(axis=1), 1.0, atol=1e-6)
    assert (dense.source_bary >= -1e-9).all()


def test_a_part_wise_deformation_maps_accurately(fish, tmp_path):
    _, source, _, src_files, _ = fish
    fatter = renormalize(fatter_body(source))
    tgt = read_features(prepared(tmp_path, "fat", fatter.bare())[1])
    dense = correspondence(read_features(src_files[1]), tgt)
    error = np.linalg.norm(dense.source_points - ground_truth_points(source, fatter, tgt.spectral.vertices), axis=1)
    assert error.mean() < PARTWISE_ERROR_BOUND, error.mean()


@pytest.mark.slow  # 9 s on an idle Xeon
def test_the_canonical_start_wins_on_a_cross_instance_pair_and_loses_on_a_turned_one(tmp_path):
    spot = transformed(load_normalized(DEMO / "quadrupeds" / "spot.glb"), rotation_matrix((0, 180, 0)))  # as config.yaml
    horse = load_normalized(DEMO / "quadrupeds" / "horse.glb")
    src = read_features(prepared(tmp_path, "spot", spot)[1])
    straight = correspondence(src, read_features(prepared(tmp_path, "horse", horse.bare())[1]))
    turned = correspondence(src, read_features(prepared(tmp_path, "turned", renormalize(turn(horse, 150.0)).bare())[1]))
    assert straight.start == "canonical", straight.energies  # the intrinsic start stopped early or ended higher
    assert straight.energies.get("intrinsic", np.inf) > straight.energies["canonical"], straight.energies
    assert turned.start == "intrinsic", turned.energies


def test_a_bent_and_turned_thin_fish_maps_as_well_as_the_bent_one(fish, tmp_path):
    """Bent and turned at random, the clownfish registers from its intrinsic start; a fin's tip paired
    with the fin on the other side pulled the body towards its mirror image (mean error 0.021, 2026-12-17)
    until tips paired only on their own side of the plane of symmetry (0.0069, as the bent one's 0.0064)."""
    _, source, _, src_files, _ = fish
    turned = renormalize(rotated_bend(source))
    tgt = read_features(prepared(tmp_path, "turned", turned.bare())[1])
    dense = correspondence(read_features(src_files[1]), tgt)
    error = np.linalg.norm(dense.source_points - ground_truth_points(source, turned, tgt.spectral.vertices), axis=1)
    assert error.mean() < MAP_ERROR_BOUND, (error.mean(), dense.start, dense.energies)


@pytest.mark.slow  # 11 s on an idle Xeon
def test_a_remeshed_copy_maps_as_well_as_nearest_points(tmp_path):
    """The same surface in another tessellation: the registration keeps its start, so closest points are exact."""
    spot = load_normalized(shared_mesh("quadrupeds/spot_cow.glb"))
    save_glb(spot, tmp_path / "spot.glb")
    remeshed = renormalize(remesh(spot))
    save_glb(remeshed, tmp_path / "truth.glb")
    src_files, tgt_files = prepared(tmp_path, "src", spot), prepared(tmp_path, "remesh", remeshed.bare())
    source = SourceAsset.load(src_files[0], src_files[1])
    transfer_one(None, *tgt_files, tmp_path / "fmap.glb", "fmap", Bake(size=512), source=source)
    mesh = load_mesh(tgt_files[0])
    nearest = bake(mesh, lambda p: albedo(source.mesh, *locate(source.mesh.vertices, source.mesh.faces, p)), Bake(size=512))
    export_glb(nearest, tmp_path / "nearest.glb", read_frame(tgt_files[2]))
    frame = read_transform(tgt_files[2])
    scores = {m: evaluate_pair(src_files[0], tmp_path / f"{m}.glb", frame, tmp_path / "truth.glb", size=128)["psnr"]
              for m in ("fmap", "nearest")}
    assert scores["fmap"] >= scores["nearest"] - 0.5, scores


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
    transfer_one(None, *files, out, "fmap", Bake(size=512), source=SourceAsset.load(files[0], files[1]),
                 map_out=tmp_path / "map.h5")
    scores = evaluate_pair(files[0], out, read_transform(files[2]), tmp_path / "spot_raw.glb", size=128)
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


def _with_eyes(body: Mesh, eye_radius: float, squash: float = 1.0) -> Mesh:
    """An ellipsoid head (`body`) with two eyes, separate spheres half sunk into its front left and right."""
    eyes = []
    for side in (1, -1):
        eye = trimesh.creation.icosphere(2, radius=eye_radius)
        eyes.append(Mesh(eye.vertices + np.array([side * 0.12, 0.1, 0.33 * squash]), eye.faces))
    return merge([body, *eyes])


def _head(stretch=(0.5, 0.6, 1.0)) -> Mesh:
    head = trimesh.creation.icosphere(4, radius=0.5)
    return Mesh(head.vertices * np.asarray(stretch) * 0.7, head.faces)


def test_each_eye_takes_colours_only_from_its_own_eye(tmp_path):
    """A target whose eyes are larger than the source's: the rim of each eye lies nearer the source's skin
    than its eye. With pieces matched, every target eye point still maps onto the same side's eye."""
    src_files = prepared(tmp_path, "source", _with_eyes(_head(), 0.05))
    tgt_files = prepared(tmp_path, "target", _with_eyes(_head((0.55, 0.6, 0.95)), 0.08, squash=0.95))
    source = SourceAsset.load(src_files[0], src_files[1])
    target = read_features(tgt_files[1])
    dense = correspondence(source.features, target, src_files[1], tgt_files[1])
    assert dense.allowed.shape == (3, 3) and dense.allowed.sum() == 3  # each piece with its own counterpart
    lookup = MapLookup(dense, source, target)
    source_centres = source.mesh.vertices[source.mesh.faces].mean(axis=1)
    target_centres = target.vertices[target.faces].mean(axis=1)

    def eye(labels, centres, side):  # the small piece on that side
        return max(set(labels.tolist()) - {np.bincount(labels).argmax()}, key=lambda p: side * centres[labels == p, 0].mean())

    for side in (1, -1):
        points = target_centres[lookup.target_piece == eye(lookup.target_piece, target_centres, side)]
        landed = lookup.face_piece[lookup.surface(points)[0]]
        assert (landed == eye(lookup.face_piece, source_centres, side)).all(), np.bincount(landed)


def test_a_piece_without_counterpart_takes_the_nearest_surface_and_says_so(tmp_path, capfd):
    src_files = prepared(tmp_path, "plain", _head())
    tgt_files = prepared(tmp_path, "eyed", _with_eyes(_head(), 0.05))
    source = SourceAsset.load(src_files[0], src_files[1])
    target = read_features(tgt_files[1])
    dense = correspondence(source.features, target, src_files[1], tgt_files[1])
    assert "2 of the target's 3 pieces have no counterpart" in capfd.readouterr().err
    assert dense.allowed.shape == (3, 1) and dense.allowed.all()
    found = MapLookup(dense, source, target).points(target.vertices[target.faces].mean(axis=1))
    assert np.isfinite(found).all()


def test_too_many_pieces_are_mapped_as_one_surface_with_a_warning(tmp_path, capfd, monkeypatch):
    import tritex.transfer.correspond

    monkeypatch.setattr(tritex.transfer.correspond, "MAX_PIECES", 2)  # a real asset needs 400 to get there
    src_files = prepared(tmp_path, "source", _with_eyes(_head(), 0.05))
    tgt_files = prepared(tmp_path, "target", _with_eyes(_head(), 0.05))
    dense = correspondence(read_features(src_files[1]), read_features(tgt_files[1]), src_files[1], tgt_files[1])
    err = capfd.readouterr().err
    assert f"{tgt_files[1]}: 3 separate pieces (over 2): mapped as one surface" in err
    assert dense.allowed.shape == (3, 3) and dense.allowed.all()


def loose_triangles(count: int = 300, seed: int = 0) -> Mesh:
    """A soup of `count` small triangles that share no vertex: every piece is one triangle."""
    rng = np.random.default_rng(seed)
    corners = rng.uniform(-0.5, 0.5, (count, 1, 3)) + rng.normal(0, 0.02, (count, 3, 3))
    return Mesh(corners.reshape(-1, 3).astype(np.float32), np.arange(3 * count).reshape(-1, 3))


def test_a_soup_of_loose_triangles_is_refused_before_any_map_is_fitted(fish, tmp_path, capfd):
    _, _, _, src_files, _ = fish
    source = SourceAsset.load(src_files[0], src_files[1])
    soup_files = prepared(tmp_path, "soup", loose_triangles())
    with pytest.raises(MeshError, match=r"soup/features.h5: its largest connected piece covers .*\(300 separate pieces\)"):
        transfer_one(None, *soup_files, tmp_path / "x.glb", "fmap", source=source)
    raw = tmp_path / "soup_raw.glb"
    with pytest.raises(MeshError, match=f"^{raw}: its largest connected piece"):  # a raw target: before it is prepared
        transfer_raw(None, raw, tmp_path / "y.glb", "fmap", source=source)
    assert not (tmp_path / "x.glb").exists() and not (tmp_path / "y.glb").exists()
    # Aligning only: nn goes on in the target's own frame and says why, naming the user's file, not the
    # temporary folder a raw target is prepared in.
    capfd.readouterr()
    transfer_raw(None, raw, tmp_path / "nn.glb", "nn", Bake(mode="vertex"), source=source, align="auto")
    err = capfd.readouterr().err
    assert f"{raw}: cannot align: its largest connected piece covers" in err and "tritex-transfer-" not in err, err
    assert (tmp_path / "nn.glb").is_file()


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
    transfer_one(None, tgt_files[0], stripped, tgt_files[2], out, "fmap", Bake(size=128),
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


@pytest.mark.slow  # 14 s on an idle Xeon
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


@pytest.mark.slow  # a whole one-shot run: 18 s on an idle Xeon
def test_one_shot_fmap_trains_nothing(tmp_path):
    """...and a rerun replaces its own earlier result, but not one somebody has changed since."""
    src, tgt = shared_mesh("fish/quaternius_fish3.glb"), shared_mesh("fish/quaternius_fish2.glb")
    cmd = [sys.executable, "-m", "tritex.cli", "run", "--source", str(src), "--target", str(tgt),
           "--out", str(tmp_path / "out"), "--method", "fmap", "--settings", json.dumps({"bake": {"size": 64}})]
    run = lambda: subprocess.run(cmd, env=tool_env(), capture_output=True, text=True, cwd=REPO, timeout=900)  # noqa: E731
    proc = run()
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    result = tmp_path / "out" / "quaternius_fish2.glb"
    assert result.is_file()
    assert not (tmp_path / "out" / "results" / "models").exists()
    assert not (tmp_path / "out" / "results" / "augmented").exists()
    assert (tmp_path / "out" / "results" / "maps").is_dir()
    proc = run()
    assert proc.returncode == 0 and proc.stdout.strip() == str(result), proc.stderr[-2000:]
    edited = result.read_bytes() + b"\0\0\0\0"
    result.write_bytes(edited)
    proc = run()
    assert proc.returncode == 2 and "is not the result of an earlier tritex run here" in proc.stderr, proc.stderr[-2000:]
    assert result.read_bytes() == edited


def test_a_turned_fish_maps_as_well_from_the_learned_descriptor(fish, tmp_path):
    """smal reads positions in the canonical frame, so its spectral map of a turned target is wrong; the
    intrinsic start (the axiomatic descriptor's) beside the learned one keeps the map right. With the learned
    map as the only intrinsic start, fmap on such targets fell from 25 to 13 dB (bench_correspondence, rotate,
    fish3, 2026-12-22), and this map's mean error was 0.13."""
    from tritex.features.learned import descriptor_rows

    _, source, _, src_files, _ = fish
    turned = renormalize(rotated_bend(source))
    tgt_path = prepared(tmp_path, "turned", turned.bare())[1]
    src, tgt = read_features(src_files[1]), read_features(tgt_path)
    rows, checkpoint = descriptor_rows("smal", src, tgt, src_files[1], tgt_path)
    dense = correspondence(src, tgt, learned=rows, checkpoint=checkpoint)
    error = np.linalg.norm(dense.source_points - ground_truth_points(source, turned, tgt.spectral.vertices), axis=1)
    assert dense.descriptor == "smal" and dense.start != "learned", (dense.start, dense.energies)
    assert error.mean() < MAP_ERROR_BOUND, (error.mean(), dense.start, dense.energies)
