"""Benchmark deformations on real meshes: appearance carried exactly, geometry changed smoothly,
remesh keeps surface and colours, make_benchmark writes openable GT/bare pairs and a manifest."""

import json

import numpy as np
import pytest
import trimesh

from conftest import shared_mesh
from tritex.eval.deform import (
    DEFORMATIONS,
    anisotropic_scale,
    bend,
    deformation_params,
    load_normalized,
    make_benchmark,
    remesh,
    renormalize,
    small_rotation,
    smooth_warp,
)
from tritex.runtime.errors import MeshError
from tritex.geometry.mesh_io import load_mesh, save_glb
from tritex.geometry.mesh import Material, Mesh
from tritex.render.images import albedo

SHAPE_CHANGES = ["aniso", "warp", "bend", "rotate"]


@pytest.fixture(scope="module")
def meshes():
    spot = load_normalized(shared_mesh("quadrupeds/spot_cow.glb"))
    fish3 = load_normalized(shared_mesh("fish/quaternius_fish3.glb"))
    # The clownfish again with one plain-colour material per colour instead of vertex colours.
    palette, face_material = np.unique(fish3.colors[fish3.faces[:, 0]], axis=0, return_inverse=True)
    by_material = Mesh(
        fish3.vertices, fish3.faces, face_material=face_material.reshape(-1).astype(np.int32),
        materials=[Material(factor=c.astype(np.float32)) for c in palette],
    )
    return {"spot": spot, "fish3": fish3, "fish3_materials": by_material}


def random_surface_points(mesh: Mesh, n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    face = rng.integers(0, len(mesh.faces), n)
    bary = rng.dirichlet(np.ones(3), n)
    return face, bary


def edge_lengths(mesh: Mesh) -> np.ndarray:
    e = np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]])
    return np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1)


def coincident_groups(vertices: np.ndarray):
    """Group id of each vertex by position, a representative per group, and group sizes."""
    _, first, inverse, counts = np.unique(
        np.round(vertices, 9), axis=0, return_index=True, return_inverse=True, return_counts=True
    )
    return inverse.reshape(-1), first, counts


@pytest.mark.parametrize("name", ["spot", "fish3"])
@pytest.mark.parametrize("deformation", SHAPE_CHANGES)
def test_shape_changes_carry_appearance_and_seams(meshes, name, deformation):
    src = meshes[name]
    out = DEFORMATIONS[deformation](src)
    assert np.array_equal(out.faces, src.faces)
    assert np.array_equal(out.face_material, src.face_material)
    for attr in ("uv", "colors"):
        a, b = getattr(src, attr), getattr(out, attr)
        assert (a is None) == (b is None) and (a is None or np.array_equal(a, b))
    assert out.materials[0].image is src.materials[0].image
    # Ground truth: same face and barycentrics give the same colour on the deformed mesh.
    face, bary = random_surface_points(src, 3000)
    assert np.array_equal(albedo(out, face, bary), albedo(src, face, bary))
    # Vertices split along seams stay together, so the deformed surface has no cracks.
    group, first, counts = coincident_groups(src.vertices)
    assert counts.max() > 1
    assert np.abs(out.vertices - out.vertices[first[group]]).max() < 1e-12
    # It is a real change, yet smooth: no edge stretches or shrinks wildly.
    moved = np.linalg.norm(out.vertices - src.vertices, axis=1)
    assert moved.max() > 0.02
    ok = edge_lengths(src) > 1e-9
    ratio = edge_lengths(out)[ok] / edge_lengths(src)[ok]
    assert 0.5 < ratio.min() and ratio.max() < 1.6


@pytest.mark.parametrize("deformation", ["warp", "rotate", "remesh"])
def test_seeded_deformations_are_deterministic(meshes, deformation):
    src = meshes["fish3"]
    f = DEFORMATIONS[deformation]
    a, b, c = f(src, seed=3), f(src, seed=3), f(src, seed=4)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert len(a.vertices) != len(c.vertices) or not np.allclose(a.vertices, c.vertices, atol=1e-4)


def test_anisotropic_scale_and_rotation_are_exact(meshes):
    src = meshes["spot"]
    out = anisotropic_scale(src, (1.3, 0.8, 1.0))
    assert np.allclose(np.ptp(out.vertices, axis=0), np.ptp(src.vertices, axis=0) * [1.3, 0.8, 1.0])
    assert np.allclose((out.vertices.max(0) + out.vertices.min(0)) / 2, (src.vertices.max(0) + src.vertices.min(0)) / 2)
    with pytest.raises(ValueError, match="positive"):
        anisotropic_scale(src, (1.0, -1.0, 1.0))
    rot = small_rotation(src, max_deg=10, seed=1)
    assert np.allclose(edge_lengths(rot), edge_lengths(src))  # rigid
    # The angle lies in [5, 10] degrees: recover it from the best-fit rotation.
    a, b = src.vertices - src.vertices.mean(0), rot.vertices - rot.vertices.mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    angle = np.degrees(np.arccos(np.clip((np.trace(u @ vt) - 1) / 2, -1, 1)))
    assert 5 - 1e-6 <= angle <= 10 + 1e-6


def test_warp_is_bounded_and_refuses_folding(meshes):
    src = meshes["fish3"]
    amp, freq = 0.05, 2.0
    out = smooth_warp(src, amp, freq, seed=0)
    moved = np.linalg.norm(out.vertices - src.vertices, axis=1)
    assert 0.01 < moved.max() <= amp + 1e-12  # longest side is 1
    # Edge lengths change by no more than the field's Lipschitz bound 2*pi*amp*freq.
    ok = edge_lengths(src) > 1e-9
    ratio = edge_lengths(out)[ok] / edge_lengths(src)[ok]
    bound = 2 * np.pi * amp * freq
    assert 1 - bound - 1e-9 <= ratio.min() and ratio.max() <= 1 + bound + 1e-9
    with pytest.raises(ValueError, match="fold"):
        smooth_warp(src, amplitude=0.2, frequency=2.0)


def test_bend_keeps_mid_section_and_raises_both_ends(meshes):
    src = meshes["fish3"]  # longest along z, up is y
    out = bend(src, angle_deg=30, axis=2, up=1)
    z, y = src.vertices[:, 2], src.vertices[:, 1]
    z0 = (z.max() + z.min()) / 2
    mid = np.abs(z - z0) < 0.01
    assert mid.sum() > 5
    assert np.abs(out.vertices[mid] - src.vertices[mid]).max() < 0.005
    lift = out.vertices[:, 1] - y
    head, tail = z > z.max() - 0.05, z < z.min() + 0.05
    # Ends of a length-1 mesh bent by 30 degrees rise by about R(1 - cos 15 deg) = 0.065.
    for end in (head, tail):
        assert 0.05 < lift[end].mean() < 0.075
    assert np.allclose(out.vertices[:, 0], src.vertices[:, 0])  # the third axis is untouched
    down = bend(src, angle_deg=-30)
    assert (down.vertices[head, 1] - y[head]).mean() < -0.04
    with pytest.raises(ValueError, match="different axes"):
        bend(src, axis=1, up=1)
    with pytest.raises(ValueError, match="folds"):
        bend(src, angle_deg=330)


def open_edges(mesh: Mesh) -> int:
    """Edges used by one face only once seam copies are merged: cracks in a closed surface."""
    group, _, _ = coincident_groups(mesh.vertices)
    f = group[mesh.faces]
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int((counts == 1).sum())


def surface_colours(mesh: Mesh, points: np.ndarray):
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    closest, distance, face = trimesh.proximity.closest_point(tm, points)
    bary = np.clip(trimesh.triangles.points_to_barycentric(tm.triangles[face], closest), 0, 1)
    return albedo(mesh, face, bary / bary.sum(1, keepdims=True)), distance


@pytest.mark.parametrize(
    "name,target,min_moved",
    [("spot", None, 0.8), ("spot", 5856, 0.8), ("fish3", None, 0.3), ("fish3_materials", None, 0.3)],
)
def test_remesh_changes_tessellation_keeps_surface_and_colours(meshes, name, target, min_moved):
    src = meshes[name]
    out = remesh(src, seed=0, target_faces=target)
    expected_faces = 2 * len(src.faces) if target is None else target
    assert 0.97 * expected_faces <= len(out.faces) <= expected_faces  # less any zero-area slivers dropped
    assert len(out.vertices) != len(src.vertices)
    assert (out.uv is None) == (src.uv is None) and (out.colors is None) == (src.colors is None)
    assert len(out.materials) == len(src.materials)
    assert set(np.unique(out.face_material)) == set(np.unique(src.face_material))
    if name == "spot":  # closed once UV seams are merged, and stays closed
        assert open_edges(src) == 0 and open_edges(out) == 0
    # Vertices sit somewhere new (fewer on low-poly fish3, whose corners must stay).
    near = trimesh.proximity.ProximityQuery(trimesh.Trimesh(src.vertices, src.faces, process=False))
    _, nearest_vertex = near.vertex(out.vertices)
    assert (nearest_vertex > 1e-6).mean() > min_moved
    # Same surface: small two-sided Hausdorff distance on sampled points (longest side is 1).
    out_tm = trimesh.Trimesh(out.vertices, out.faces, process=False)
    points, face = trimesh.sample.sample_surface(out_tm, 2000, seed=1)
    bary = trimesh.triangles.points_to_barycentric(out_tm.triangles[face], points)
    expected, distance = surface_colours(src, points)
    src_points, _ = trimesh.sample.sample_surface(trimesh.Trimesh(src.vertices, src.faces, process=False), 2000, seed=2)
    _, back = surface_colours(out, src_points)
    assert max(distance.max(), back.max()) < 0.01
    # Same colours at the same places, up to a thin band at colour and UV-chart borders.
    diff = np.abs(albedo(out, face, bary) - expected).max(axis=1)
    assert np.median(diff) < 2 / 255
    assert (diff < 8 / 255).mean() > 0.95


def test_remesh_exact_subdivision_and_bad_target(meshes):
    src = meshes["spot"]
    fine = remesh(src, seed=0, target_faces=4 * len(src.faces))
    assert len(fine.faces) == 4 * len(src.faces)
    assert open_edges(fine) == 0  # seam copies of an edge are split at the same point
    # New vertices lie on original edges, so the subdivided surface and its colours are exact.
    tm = trimesh.Trimesh(fine.vertices, fine.faces, process=False)
    points, face = trimesh.sample.sample_surface(tm, 1000, seed=3)
    bary = trimesh.triangles.points_to_barycentric(tm.triangles[face], points)
    interior = bary.min(axis=1) > 0.05
    expected, distance = surface_colours(src, points[interior])
    assert distance.max() < 1e-9
    assert np.abs(albedo(fine, face[interior], bary[interior]) - expected).max() < 1.5 / 255
    with pytest.raises(ValueError, match="at least 4"):
        remesh(src, target_faces=2)


def test_make_benchmark_writes_gt_bare_and_manifest(tmp_path):
    fish = shared_mesh("fish/quaternius_fish3.glb")
    config = {"meshes": {"fish3": str(fish)}, "seed": 5, "params": {"bend": {"angle_deg": 20}}}
    rows = make_benchmark(config, tmp_path / "bench")
    assert [r["deformation"] for r in rows] == list(DEFORMATIONS)
    manifest = json.loads((tmp_path / "bench" / "manifest.json").read_text())
    assert manifest == rows
    source = load_normalized(fish)
    for row in rows:
        assert row["params"] == deformation_params(row["deformation"], config["params"].get(row["deformation"]), 5)
        gt_path, bare_path = tmp_path / "bench" / row["gt"], tmp_path / "bench" / row["bare"]
        assert row["gt"] == f"fish3__{row['deformation']}.glb"
        assert row["bare"] == f"fish3__{row['deformation']}_bare.glb"
        for path in (gt_path, bare_path):
            assert len(trimesh.load(str(path), force="scene").geometry) >= 1
        gt, bare = load_mesh(gt_path), load_mesh(bare_path)
        assert gt.has_appearance and gt.colors is not None
        assert not bare.has_appearance and bare.colors is None and bare.uv is None
        assert np.array_equal(bare.faces, gt.faces) and np.allclose(bare.vertices, gt.vertices)
        # Targets live in the normalized frame.
        lo, hi = gt.vertices.min(0), gt.vertices.max(0)
        assert np.isclose((hi - lo).max(), 1.0) and np.allclose((hi + lo) / 2, 0, atol=1e-9)
        if row["deformation"] != "remesh":
            # The written ground truth has the source's colours at the same face and barycentrics.
            face, bary = random_surface_points(source, 1000)
            assert np.abs(albedo(gt, face, bary) - albedo(source, face, bary)).max() < 1 / 255
    assert rows[2]["params"]["angle_deg"] == 20 and rows[1]["params"]["seed"] == 5
    # Same config, same files.
    again = make_benchmark(config, tmp_path / "again")
    assert again == rows
    first, second = (load_mesh(tmp_path / d / rows[1]["gt"]) for d in ("bench", "again"))
    assert np.array_equal(first.vertices, second.vertices)


def test_make_benchmark_rejects_bad_config(tmp_path):
    fish = str(shared_mesh("fish/quaternius_fish3.glb"))
    with pytest.raises(ValueError, match="unknown deformation 'twist'"):
        make_benchmark({"meshes": {"f": fish}, "deformations": ["twist"]}, tmp_path)
    with pytest.raises(ValueError, match="no parameter amplitud"):
        make_benchmark({"meshes": {"f": fish}, "deformations": ["warp"], "params": {"warp": {"amplitud": 1}}}, tmp_path)
    with pytest.raises(ValueError, match="'meshes'"):
        make_benchmark({"meshes": {}}, tmp_path)
    with pytest.raises(ValueError, match="file name"):
        make_benchmark({"meshes": {"a/b": fish}}, tmp_path)
    bare = tmp_path / "bare.glb"
    save_glb(load_mesh(fish).bare(), bare)
    with pytest.raises(MeshError, match="needs an appearance"):
        make_benchmark({"meshes": {"b": str(bare)}, "deformations": ["aniso"]}, tmp_path / "out")
    assert not (tmp_path / "out" / "manifest.json").exists()


def test_renormalize_frame(meshes):
    out = renormalize(anisotropic_scale(meshes["spot"], (3.0, 0.5, 1.0)))
    lo, hi = out.vertices.min(0), out.vertices.max(0)
    assert np.isclose((hi - lo).max(), 1.0) and np.allclose((hi + lo) / 2, 0)
    assert np.isclose(hi[0] - lo[0], 1.0)  # x became the longest side
