"""The mesh stages on real meshes: texture survives normalize, exact frame, simplify budget, augment determinism."""

import json

import numpy as np
import pytest
import trimesh

from conftest import shared_mesh
from tritex.config.settings import CPU
from tritex.geometry.mesh_io import load_mesh, save_glb
from tritex.geometry.provenance import read_record
from tritex.geometry.mesh import Material, Mesh
from tritex.geometry.stages import (
    augment_file,
    augmentation_transform,
    normalize,
    normalize_file,
    simplify_file,
)
from tritex.geometry.cleanup import simplify
from tritex.render.images import albedo


def surface_colors(mesh: Mesh, points: np.ndarray) -> np.ndarray:
    """Albedo at the closest surface point of each query point (independent of face order)."""
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    closest, _, face = trimesh.proximity.closest_point(tm, points)
    bary = trimesh.triangles.points_to_barycentric(tm.triangles[face], closest)
    return albedo(mesh, face, bary)


@pytest.mark.parametrize(
    "rel,rotation",
    [("quadrupeds/spot_cow.glb", (0, 180, 0)), ("fish/quaternius_fish3.glb", (0, 0, 0)), ("humanoids/kenney_character.glb", (0, 90, 0))],
)
def test_texture_survives_normalize(tmp_path, rel, rotation):
    src = shared_mesh(rel)
    original = load_mesh(src)
    result = normalize_file(src, tmp_path / "n.glb", tmp_path / "n.json", rotation)
    reloaded = load_mesh(tmp_path / "n.glb")

    tm = trimesh.Trimesh(original.vertices, original.faces, process=False)
    points, face = trimesh.sample.sample_surface(tm, 3000, seed=1)
    # Stay away from edges, where the closest point may land on a neighbouring UV island.
    bary = trimesh.triangles.points_to_barycentric(tm.triangles[face], points)
    interior = bary.min(axis=1) > 0.1
    points, face, bary = points[interior], face[interior], bary[interior]
    expected = albedo(original, face, bary)

    record = json.loads((tmp_path / "n.json").read_text())
    to_norm = np.asarray(record["to_normalized"])
    moved = points @ to_norm[:3, :3].T + to_norm[:3, 3]
    got = surface_colors(reloaded, moved)

    diff = np.abs(got - expected).max(axis=1)
    assert np.median(diff) < 2 / 255
    assert (diff < 8 / 255).mean() > 0.97
    assert np.allclose(np.linalg.inv(to_norm), record["to_original"])
    assert np.allclose(to_norm, result.transform)


def test_scale_and_centring_are_exact(tmp_path):
    src = shared_mesh("fish/blub.glb")
    result = normalize(src, rotation_deg=(10, 20, 30))
    lo, hi = result.mesh.vertices.min(axis=0), result.mesh.vertices.max(axis=0)
    assert np.abs((lo + hi) / 2).max() < 1e-12
    assert abs((hi - lo).max() - 1.0) < 1e-12
    save_glb(result.mesh, tmp_path / "b.glb")
    back = load_mesh(tmp_path / "b.glb")
    lo, hi = back.vertices.min(axis=0), back.vertices.max(axis=0)
    assert np.abs((lo + hi) / 2).max() < 1e-6 and abs((hi - lo).max() - 1.0) < 1e-6
    # The recorded inverse maps back onto the original vertices.
    orig = load_mesh(src)
    inv = np.linalg.inv(result.transform)
    restored = result.mesh.vertices @ inv[:3, :3].T + inv[:3, 3]
    assert np.abs(restored - orig.vertices).max() < 1e-9


def test_rotation_is_applied_before_centring():
    src = shared_mesh("quadrupeds/spot_cow.glb")
    plain = normalize(src).mesh.vertices
    turned = normalize(src, rotation_deg=(0, 180, 0)).mesh.vertices
    # Ry(180) negates x and z; the bounding box is symmetric after re-centring.
    assert np.allclose(turned[:, 0], -plain[:, 0], atol=1e-9)
    assert np.allclose(turned[:, 2], -plain[:, 2], atol=1e-9)
    assert np.allclose(turned[:, 1], plain[:, 1], atol=1e-9)


def _two_piece_scene(tmp_path):
    """A GLB with two nodes: a textured box moved by +2 in x and a vertex-coloured box scaled by 2."""
    from PIL import Image

    img = np.zeros((4, 4, 3), np.uint8)
    img[:, :2] = (255, 0, 0)
    img[:, 2:] = (0, 0, 255)
    box = trimesh.creation.box()
    uv = np.c_[(box.vertices[:, 0] > 0) * 0.75 + 0.125, np.full(len(box.vertices), 0.5)]
    textured = trimesh.Trimesh(
        box.vertices,
        box.faces,
        visual=trimesh.visual.TextureVisuals(
            uv=uv, material=trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(img), baseColorFactor=[255, 255, 255, 255])
        ),
        process=False,
    )
    colored = trimesh.creation.box()
    colored.visual = trimesh.visual.ColorVisuals(colored, vertex_colors=np.tile([0, 255, 0, 255], (8, 1)).astype(np.uint8))
    scene = trimesh.Scene()
    scene.add_geometry(textured, node_name="a", transform=trimesh.transformations.translation_matrix([2, 0, 0]))
    scene.add_geometry(colored, node_name="b", transform=np.diag([2.0, 2.0, 2.0, 1.0]))
    path = tmp_path / "two.glb"
    path.write_bytes(scene.export(file_type="glb"))
    return path


def test_multi_node_scene_is_flattened_with_each_appearance(tmp_path):
    path = _two_piece_scene(tmp_path)
    mesh = load_mesh(path)
    assert len(mesh.faces) == 24
    # Node transforms applied: textured box spans x in [1.5, 2.5], coloured box x in [-1, 1].
    assert np.isclose(mesh.vertices[:, 0].max(), 2.5) and np.isclose(mesh.vertices[:, 0].min(), -1.0)
    result = normalize_file(path, tmp_path / "n.glb", tmp_path / "n.json")
    back = load_mesh(tmp_path / "n.glb")
    assert back.has_texture and back.colors is not None
    # The textured box's +x face is blue, the coloured box is green.
    t = result.transform
    probe = np.array([[2.5, 0.0, 0.0], [0.0, 1.0, 0.0]])
    probe = probe @ t[:3, :3].T + t[:3, 3]
    colours = surface_colors(back, probe)
    assert np.allclose(colours[0], [0, 0, 1], atol=0.02)
    assert np.allclose(colours[1], [0, 1, 0], atol=0.02)


def test_obj_with_mtl_ply_and_off_load(tmp_path):
    src = load_mesh(shared_mesh("quadrupeds/spot_cow.glb"))
    tm = trimesh.load(shared_mesh("quadrupeds/spot_cow.glb"), force="mesh")
    tm.export(tmp_path / "spot.obj")
    obj = load_mesh(tmp_path / "spot.obj")
    assert obj.has_texture
    pts = src.vertices[src.faces[:200]].mean(axis=1)
    assert np.abs(surface_colors(obj, pts) - surface_colors(src, pts)).max(axis=1).mean() < 0.02

    fish = trimesh.load(shared_mesh("fish/quaternius_fish3.glb"), force="mesh")
    fish.export(tmp_path / "fish.ply")
    ply = load_mesh(tmp_path / "fish.ply")
    assert ply.colors is not None and len(ply.faces) == len(fish.faces)

    trimesh.creation.icosphere(2).export(tmp_path / "ball.off")
    off = load_mesh(tmp_path / "ball.off")
    assert len(off.faces) == 320 and not off.has_appearance


def test_simplify_respects_budget(tmp_path):
    src = shared_mesh("fish/blub.glb")
    for budget in (500, 3000):
        out = simplify(load_mesh(src), budget)
        assert 0.8 * budget <= len(out.faces) <= budget
        assert np.all(np.isfinite(out.vertices))
    simplify_file(src, tmp_path / "s.glb", 2000)
    assert len(load_mesh(tmp_path / "s.glb").faces) <= 2000


def test_simplify_passes_small_meshes_through_unchanged(tmp_path):
    """Every byte of the mesh is kept; only the glTF JSON gains the simplify stage's record."""
    import struct

    src = shared_mesh("fish/quaternius_fish3.glb")
    simplify_file(src, tmp_path / "s.glb", 10000)
    out, data = (tmp_path / "s.glb").read_bytes(), src.read_bytes()
    assert out[20 + struct.unpack("<I", out[12:16])[0]:] == data[20 + struct.unpack("<I", data[12:16])[0]:]
    assert read_record(tmp_path / "s.glb")["stage"] == "simplify"


def test_augment_is_deterministic_and_in_range(tmp_path):
    src = shared_mesh("fish/quaternius_fish3.glb")
    cfg = CPU.augment
    a = augment_file(src, tmp_path / "a.glb", tmp_path / "a.json", 3, cfg, seed=7)
    b = augment_file(src, tmp_path / "b.glb", tmp_path / "b.json", 3, cfg, seed=7)
    c = augment_file(src, tmp_path / "c.glb", tmp_path / "c.json", 4, cfg, seed=7)
    assert np.array_equal(a.vertices, b.vertices)
    assert not np.allclose(a.vertices, c.vertices)
    assert json.loads((tmp_path / "a.json").read_text())["transform"] == augmentation_transform(3, cfg, 7).tolist()
    for k in range(20):
        t = augmentation_transform(k, cfg, 7)[:3, :3]
        s = np.linalg.svd(t, compute_uv=False)
        assert 0.5 - 1e-9 <= s.min() and s.max() <= 1.7 + 1e-9
        rot = t / s.mean()
        # |angle| <= 15 deg about each of three axes bounds the total rotation angle.
        angle = np.degrees(np.arccos(np.clip((np.trace(rot) - 1) / 2, -1, 1)))
        assert angle <= 15 * np.sqrt(3) + 1e-6
    assert not np.allclose(augmentation_transform(0, cfg, 1), augmentation_transform(0, cfg, 2))


def test_degenerate_faces_and_unused_vertices_are_cleaned(tmp_path):
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [5, 5, 5], [0.5, 0, 0]], float)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3], [0, 1, 5], [1, 1, 2]])
    trimesh.Trimesh(verts, faces, process=False).export(tmp_path / "t.off")
    out = normalize(tmp_path / "t.off").mesh
    assert len(out.faces) == 4 and len(out.vertices) == 4


def test_factor_only_material_round_trips(tmp_path):
    box = trimesh.creation.box()
    mesh = Mesh(box.vertices, box.faces, materials=[Material(factor=np.array([0.5, 0.25, 0.125, 1.0], np.float32))])
    assert mesh.has_appearance
    save_glb(mesh, tmp_path / "f.glb")
    back = load_mesh(tmp_path / "f.glb")
    assert np.allclose(back.materials[0].factor, [0.5, 0.25, 0.125, 1.0], atol=1 / 255)


def test_cli_normalize_writes_its_transform_beside_the_glb_without_being_told(tmp_path, capsys):
    from tritex.cli import main

    src = shared_mesh("fish/quaternius_fish3.glb")
    assert main(["normalize", str(src), str(tmp_path / "fish.glb")]) == 0
    out = capsys.readouterr().out
    record = json.loads((tmp_path / "fish.json").read_text())
    assert np.asarray(record["to_original"]).shape == (4, 4) and str(tmp_path / "fish.json") in out, out
    assert main(["normalize", str(src), str(tmp_path / "fish.json")]) == 1  # the GLB would overwrite its own transform
    assert "would be one file" in capsys.readouterr().err
