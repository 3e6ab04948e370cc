"""Scene split / assemble: manifests, local-frame parts, and graphs that survive the round trip."""

import json
import re
import struct
import warnings

import numpy as np
import pytest
import trimesh

from conftest import DEMO, REPO
from tritex.scene import stylize as sc
from tritex.runtime.errors import MeshError
from tritex.geometry.mesh_io import load_mesh, save_glb

FARM = DEMO / "scenes" / "farm.glb"
RULES = [("cow*", "quadrupeds", "spot"), ("fish_*", "fish", "blub")]
RED = (1.0, 0.0, 0.0, 1.0)
SAFE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]*")


def load(path):
    return trimesh.load(str(path), force="scene", process=False)


def glb_json(path) -> dict:
    """The JSON chunk of a GLB, read directly (independent of trimesh's loader)."""
    data = path.read_bytes()
    length, kind = struct.unpack_from("<I4s", data, 12)
    assert kind == b"JSON"
    return json.loads(data[20 : 20 + length])


def write_glb(path, header: dict, binary: bytes) -> None:
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 4)
    binary += b"\0" * (-len(binary) % 4)
    body = struct.pack("<I4s", len(text), b"JSON") + text + struct.pack("<I4s", len(binary), b"BIN\0") + binary
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)


def glb_binary(path) -> bytes:
    data = path.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    return data[20 + length + 8 :]


def recoloured(src, out, rgba=RED):
    """A part GLB with every vertex set to one linear colour, like a transfer result would be."""
    mesh = load_mesh(src)
    mesh.colors = np.tile(np.asarray(rgba, np.float32), (len(mesh.vertices), 1))
    mesh.uv = None
    save_glb(mesh, out)
    return out


def stylize(scene_path, rules, workdir, rgba=RED):
    manifest = sc.plan_scene(scene_path, rules)
    parts = {}
    for part in manifest["parts"]:
        raw = workdir / f"{part['part']}.raw.glb"
        sc.extract_part(scene_path, part["geometry"], raw)
        parts[part["part"]] = recoloured(raw, workdir / f"{part['part']}.glb", rgba)
    out = workdir / "out.glb"
    sc.assemble_scene(scene_path, manifest, parts, out)
    return manifest, out


def world(scene):
    return {n: scene.graph.get(n)[0] for n in scene.graph.nodes if n != scene.graph.base_frame}


@pytest.fixture(scope="module")
def farm_result(tmp_path_factory):
    manifest, out = stylize(FARM, RULES, tmp_path_factory.mktemp("farm"))
    return manifest, out


# ---------------------------------------------------------------------------------------------
# the demo scene


def test_demo_scene_is_small_reproducible_and_as_described(tmp_path):
    from importlib import util

    spec = util.spec_from_file_location("make_demo_scene", REPO / "scripts" / "make_demo_scene.py")
    module = util.module_from_spec(spec)
    spec.loader.exec_module(module)
    rebuilt = module.main(tmp_path / "farm.glb")
    assert rebuilt.read_bytes() == FARM.read_bytes()
    assert FARM.stat().st_size < 500_000

    scene = load(FARM)
    parents = scene.graph.transforms.parents
    assert parents["barnyard"] == "farm" and parents["pond"] == "farm" and parents["ground"] == "farm"
    assert {n for n, p in parents.items() if p == "barnyard"} == {"cow_1", "cow_2", "cow_3", "pig_1", "horse_1"}
    assert {n for n, p in parents.items() if p == "pond"} == {"fish_1", "fish_2", "shark_1"}
    assert {scene.graph[n][1] for n in ("cow_1", "cow_2", "cow_3")} == {"cow"}
    assert {scene.graph[n][1] for n in ("fish_1", "fish_2")} == {"clownfish"}
    # Sensible world sizes: a cow about 2 m long, standing on the ground (top at y = 0).
    transform = scene.graph["cow_1"][0]
    scale = np.cbrt(np.linalg.det(transform[:3, :3]))
    assert scale * np.ptp(scene.geometry["cow"].vertices, axis=0).max() == pytest.approx(2.0)
    cow = trimesh.transform_points(scene.geometry["cow"].vertices, transform)
    assert abs(cow[:, 1].min()) < 1e-6
    assert scene.graph["ground"][0][1, 3] == pytest.approx(-0.05)
    assert np.allclose(scene.geometry["ground"].visual.material.baseColorFactor, module.GROUND_COLOR)
    assert scene.geometry["cow"].visual.kind == "vertex"


# ---------------------------------------------------------------------------------------------
# planning


def test_plan_groups_instances_and_lists_unmatched():
    manifest = sc.plan_scene(FARM, RULES)
    parts = {p["part"]: p for p in manifest["parts"]}
    assert set(parts) == {"cow", "clownfish"}
    assert sorted(parts["cow"]["nodes"]) == ["cow_1", "cow_2", "cow_3"]
    assert (parts["cow"]["geometry"], parts["cow"]["category"], parts["cow"]["source"]) == ("cow", "quadrupeds", "spot")
    assert sorted(parts["clownfish"]["nodes"]) == ["fish_1", "fish_2"]
    assert sorted(manifest["unmatched_nodes"]) == ["ground", "horse_1", "pig_1", "shark_1"]
    assert manifest["warnings"] == []


def test_glob_matching_nothing_warns_with_glob_and_scene():
    with pytest.warns(UserWarning) as record:
        manifest = sc.plan_scene(FARM, RULES + [("dog*", "quadrupeds", "spot"), ("cow_1", "fish", "blub")])
    assert [str(w.message) for w in record] == manifest["warnings"]
    assert len(manifest["warnings"]) == 2 and all(str(FARM) in m for m in manifest["warnings"])
    assert "'dog*'" in manifest["warnings"][0] and "no mesh node" in manifest["warnings"][0]
    # cow_1 is taken by the earlier "cow*" rule: first match wins, and the shadowed rule is reported.
    assert "'cow_1'" in manifest["warnings"][1] and "earlier rule" in manifest["warnings"][1]
    assert {p["source"] for p in manifest["parts"] if p["geometry"] == "cow"} == {"spot"}


def test_same_geometry_for_two_sources_is_two_parts(tmp_path):
    rules = [("cow_1", "fish", "blub")] + RULES
    manifest, out = stylize(FARM, rules, tmp_path)
    cows = [p for p in manifest["parts"] if p["geometry"] == "cow"]
    assert len(cows) == 2 and len({p["part"] for p in cows}) == 2
    assert {tuple(sorted(p["nodes"])) for p in cows} == {("cow_1",), ("cow_2", "cow_3")}
    original, result = load(FARM), load(out)
    assert len(result.geometry) == len(original.geometry) + 1
    assert result.graph["cow_1"][1] != result.graph["cow_2"][1] == result.graph["cow_3"][1]


def test_bad_rules_and_files_raise():
    with pytest.raises(ValueError, match="glob, category, source"):
        sc.plan_scene(FARM, [("cow*", "quadrupeds")])
    with pytest.raises(MeshError, match="missing.glb: file not found"):
        sc.plan_scene(REPO / "missing.glb", RULES)
    with pytest.raises(MeshError, match="no mesh geometry named 'unicorn'"):
        sc.extract_part(FARM, "unicorn", REPO / "never_written.glb")
    assert not (REPO / "never_written.glb").exists()


def test_safe_ids():
    assert sc.safe_id("cow") == "cow"
    assert sc.safe_id("../etc/passwd") == "___etc_passwd"
    assert sc.safe_id("Kühe 🐄") == "Ku00fche_u1f404"
    assert sc.safe_id("") == "part" and sc.safe_id("-x") == "_-x" and sc.safe_id("nul") == "nul_"
    long_a, long_b = "a" * 100 + "1", "a" * 100 + "2"
    assert len(sc.safe_id(long_a)) == sc.PART_ID_MAX and sc.safe_id(long_a) != sc.safe_id(long_b)


def test_odd_names_get_safe_unique_part_ids_and_round_trip(tmp_path):
    names = ["Kühe/🐄 1", "a b", "A_B", "../up", "x" * 90]
    scene = trimesh.Scene()
    for i, name in enumerate(names):
        box = trimesh.creation.box(extents=(1, 1, 1))
        box.visual = trimesh.visual.ColorVisuals(vertex_colors=np.full((len(box.vertices), 4), 200, np.uint8))
        scene.geometry[name] = box
        node = f"nöde {i}: {name}"
        scene.graph.update(frame_to=node, matrix=trimesh.transformations.translation_matrix((2 * i, 0, 0)), geometry=name)
    path = tmp_path / "odd.glb"
    path.write_bytes(scene.export(file_type="glb"))

    manifest, out = stylize(path, [("*", "c", "s")], tmp_path)
    ids = [p["part"] for p in manifest["parts"]]
    assert len(ids) == len(names)
    assert all(SAFE.fullmatch(i) and len(i) <= sc.PART_ID_MAX for i in ids), ids
    assert len({i.lower() for i in ids}) == len(ids)  # distinct on case-insensitive file systems too
    assert sorted(p["geometry"] for p in manifest["parts"]) == sorted(names)
    result = load(out)
    assert set(result.graph.nodes) == set(load(path).graph.nodes)
    assert all(np.all(result.geometry[result.graph[n][1]].visual.vertex_colors == [255, 0, 0, 255]) for n in result.graph.nodes_geometry)


# ---------------------------------------------------------------------------------------------
# extracting


def test_extract_part_is_the_geometry_in_its_local_frame(tmp_path):
    original = load(FARM)
    out = tmp_path / "cow.glb"
    sc.extract_part(FARM, "cow", out)
    part = load(out)
    assert len(part.geometry) == 1
    (node,) = part.graph.nodes_geometry
    transform, name = part.graph[node]
    assert np.allclose(transform, np.eye(4))
    cow = original.geometry["cow"]
    assert np.allclose(part.geometry[name].vertices, cow.vertices, atol=1e-6)
    assert np.array_equal(part.geometry[name].faces, cow.faces)
    assert np.array_equal(part.geometry[name].visual.vertex_colors, cow.visual.vertex_colors)
    # Not the world frame: cow_1's transform would have scaled it to about 2 m.
    assert np.ptp(part.geometry[name].vertices, axis=0).max() > 8


# ---------------------------------------------------------------------------------------------
# assembling


def test_assemble_keeps_graph_names_and_world_transforms(farm_result):
    _, out = farm_result
    original, result = load(FARM), load(out)
    assert sorted(result.graph.nodes) == sorted(original.graph.nodes)
    assert result.graph.transforms.parents == original.graph.transforms.parents
    before, after = world(original), world(result)
    for node, matrix in before.items():
        assert np.allclose(after[node], matrix, atol=1e-6), node
    # The file itself, read without trimesh: same node and mesh counts, names and hierarchy.
    a, b = glb_json(FARM), glb_json(out)
    assert len(b["nodes"]) == len(a["nodes"]) and len(b["meshes"]) == len(a["meshes"])
    children = lambda h: {n["name"]: sorted(h["nodes"][c]["name"] for c in n.get("children", [])) for n in h["nodes"]}  # noqa: E731
    assert children(b) == children(a)


def test_assemble_recolours_matched_keeps_unmatched_and_instancing(farm_result):
    manifest, out = farm_result
    original, result = load(FARM), load(out)
    for node in ("cow_1", "cow_2", "cow_3", "fish_1", "fish_2"):
        geom = result.geometry[result.graph[node][1]]
        assert np.all(geom.visual.vertex_colors == [255, 0, 0, 255]), node
        assert len(geom.faces) == len(original.geometry[original.graph[node][1]].faces)
    for node in ("pig_1", "horse_1", "shark_1"):
        before, after = original.geometry[original.graph[node][1]], result.geometry[result.graph[node][1]]
        assert np.array_equal(after.visual.vertex_colors, before.visual.vertex_colors), node
        assert np.allclose(after.vertices, before.vertices)
    ground = result.geometry[result.graph["ground"][1]]
    assert np.allclose(ground.visual.material.baseColorFactor, original.geometry["ground"].visual.material.baseColorFactor)
    # Instancing: the three cows (and two fish) share one geometry; nothing is duplicated.
    assert len({result.graph[n][1] for n in ("cow_1", "cow_2", "cow_3")}) == 1
    assert len({result.graph[n][1] for n in ("fish_1", "fish_2")}) == 1
    assert len(result.geometry) == len(original.geometry)


def test_assemble_needs_every_part_and_an_unchanged_scene(tmp_path, farm_result):
    manifest, out = farm_result
    with pytest.raises(ValueError, match="no textured GLB given for part '(cow|clownfish)'"):
        sc.assemble_scene(FARM, manifest, {}, tmp_path / "x.glb")
    stale = json.loads(json.dumps(manifest))
    stale["parts"][0]["nodes"].append("ghost")
    parts = {p["part"]: out for p in manifest["parts"]}
    with pytest.raises(MeshError, match="'ghost'.*re-plan"):
        sc.assemble_scene(FARM, stale, parts, tmp_path / "x.glb")
    assert not (tmp_path / "x.glb").exists()


def test_manifest_round_trip(tmp_path, farm_result):
    manifest, _ = farm_result
    path = tmp_path / "m" / "farm.json"
    sc.write_manifest(path, manifest)
    assert sc.load_manifest(path) == manifest
    path.write_text('{"parts": [{"part": "cow"}]}')
    with pytest.raises(MeshError, match="lacks"):
        sc.load_manifest(path)


def test_multi_primitive_mesh_is_one_asset_on_its_glTF_node(tmp_path):
    """A glTF mesh with two primitives (body + eyes) shown by two nodes."""
    body = trimesh.creation.box(extents=(1, 1, 2))
    body.visual = trimesh.visual.ColorVisuals(vertex_colors=np.full((len(body.vertices), 4), 180, np.uint8))
    eyes = trimesh.creation.icosphere(subdivisions=1, radius=0.2)
    eyes.apply_translation((0, 0.3, 1.0))
    eyes.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(baseColorFactor=(0, 0, 255, 255)))
    scene = trimesh.Scene()
    scene.geometry["robot"], scene.geometry["eyes"] = body, eyes
    scene.graph.update(frame_to="robot_1", matrix=np.eye(4), geometry="robot")
    scene.graph.update(frame_to="robot_2", matrix=trimesh.transformations.translation_matrix((3, 0, 0)), geometry="robot")
    scene.graph.update(frame_to="tmp", matrix=np.eye(4), geometry="eyes")
    staged = tmp_path / "staged.glb"
    staged.write_bytes(scene.export(file_type="glb"))
    # Fold mesh 1 into mesh 0 as a second primitive and drop the node that showed it.
    header = glb_json(staged)
    assert [n["name"] for n in header["nodes"]] == ["robot_1", "robot_2", "tmp"]
    header["meshes"][0]["primitives"] += header["meshes"].pop(1)["primitives"]
    header["nodes"].pop(2)
    header["scenes"][0]["nodes"] = [0, 1]
    header["skins"] = [{"joints": [0]}]  # content trimesh cannot carry over: reported
    path = tmp_path / "robots.glb"
    write_glb(path, header, glb_binary(staged))

    with pytest.warns(UserWarning, match="will not keep the file's skins"):
        manifest = sc.plan_scene(path, [("robot*", "c", "s")])
    (part,) = manifest["parts"]
    assert sorted(part["nodes"]) == ["robot_1", "robot_2"] and len(part["geometries"]) == 2
    assert manifest["unmatched_nodes"] == []
    extracted = tmp_path / "part.glb"
    sc.extract_part(path, part["geometry"], extracted)
    assert len(load_mesh(extracted).faces) == len(body.faces) + len(eyes.faces)

    out = tmp_path / "out.glb"
    sc.assemble_scene(path, manifest, {part["part"]: extracted}, out)
    names = sorted(n["name"] for n in glb_json(out)["nodes"])
    assert names == ["robot_1", "robot_1_1", "robot_2", "robot_2_1"]  # deterministic, no random suffixes
    result = load(out)
    for node, x in (("robot_1", 0.0), ("robot_2", 3.0)):
        meshes = [result.geometry[result.graph[n][1]] for n in (node, f"{node}_1")]
        assert sum(len(m.faces) for m in meshes) == len(body.faces) + len(eyes.faces)
        assert result.graph[node][0][0, 3] == pytest.approx(x)
    assert len(result.geometry) == 2

    # Only robot_1 restyled: robot_2 keeps the original two primitives, under stable names too.
    with pytest.warns(UserWarning):
        manifest = sc.plan_scene(path, [("robot_1", "c", "s")])
    assert manifest["unmatched_nodes"] == ["robot_2"]
    sc.assemble_scene(path, manifest, {manifest["parts"][0]["part"]: extracted}, out)
    assert sorted(n["name"] for n in glb_json(out)["nodes"]) == names
    result = load(out)
    kept = [result.geometry[result.graph[n][1]] for n in ("robot_2", "robot_2_1")]
    assert sorted(len(m.faces) for m in kept) == sorted([len(body.faces), len(eyes.faces)])
    assert len(result.geometry) == 4
