"""Untrusted files and names: a checkpoint cannot run code, a name cannot leave results/, caps hold from headers."""

import io
import json
import os
from pathlib import Path

import pytest
import torch
import yaml

from conftest import DEMO
from test_hostile import TET_F, TET_V, glb_bytes, split_glb
from tritex.cli import main
from tritex.runtime.errors import CheckpointError, MeshError
from tritex.model.checkpoint import CHECKPOINT_FORMAT, load_checkpoint, read_checkpoint


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err.strip()


# ---------------------------------------------------------------------------------------------
# model checkpoints


class CreatesFile:
    """Pickles as a call to open(marker, "w"): loading it with plain pickle creates the marker."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def malicious_checkpoint(path: Path, marker: Path) -> Path:
    torch.save({"format": CHECKPOINT_FORMAT, "model_state": {}, "payload": CreatesFile(marker)}, path)
    return path


def test_malicious_pickle_is_refused_without_running(tmp_path, capsys):
    marker = tmp_path / "pwned"
    evil = malicious_checkpoint(tmp_path / "evil.pt", marker)
    code, err = run_cli(capsys, "transfer", evil, DEMO / "fish" / "shark.glb", tmp_path / "out.glb")
    assert code == 2 and len(err.splitlines()) == 1, err
    assert str(evil) in err and "refused to load model checkpoint" in err and "open" in err and "tritex train" in err
    assert not marker.exists() and not (tmp_path / "out.glb").exists()
    # Control: the file really is hostile; a plain unpickling creates the marker.
    torch.load(evil, weights_only=False)
    assert marker.exists()


def test_malicious_partial_checkpoint_is_ignored_without_running(tmp_path):
    """The resume path reads the partial checkpoint through the same loader."""
    marker = tmp_path / "pwned"
    evil = malicious_checkpoint(tmp_path / "model.partial.pt", marker)
    with pytest.raises(CheckpointError, match="refused to load model checkpoint") as info:
        read_checkpoint(evil)
    assert info.value.path == str(evil)
    assert not isinstance(info.value, MeshError)  # a checkpoint is not a mesh
    assert not marker.exists()


def test_checkpoint_with_numpy_arrays_and_rng_state_loads(tmp_path):
    """What train() writes (numpy PCA and NN arrays, numpy RNG state) is allowed, so old checkpoints load."""
    import numpy as np

    state = {"format": CHECKPOINT_FORMAT, "pca": {"mean": np.arange(3.0), "components": np.eye(3, dtype=np.float32)},
             "nn": {"samples": 3, "points": np.zeros((3, 3), np.float32)}, "labels": np.array(["a", "b"]),
             "rng_numpy": np.random.default_rng(0).bit_generator.state, "model_state": {"w": torch.ones(2)}}
    torch.save(state, tmp_path / "ok.pt")
    back = read_checkpoint(tmp_path / "ok.pt")  # the allow-list alone: load_checkpoint also wants a whole model
    assert np.array_equal(back["pca"]["mean"], np.arange(3.0)) and back["pca"]["components"].dtype == np.float32
    assert list(back["labels"]) == ["a", "b"] and torch.equal(back["model_state"]["w"], torch.ones(2))


def test_object_arrays_are_refused(tmp_path):
    """An object-dtype array could carry any pickled object, so it is not on the allow-list."""
    import numpy as np

    torch.save({"format": CHECKPOINT_FORMAT, "x": np.array([{"a": 1}], dtype=object)}, tmp_path / "obj.pt")
    with pytest.raises(CheckpointError, match="refused to load model checkpoint"):
        load_checkpoint(tmp_path / "obj.pt")


def test_foreign_checkpoint_says_how_to_regenerate(tmp_path):
    torch.save({"state_dict": {}}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match=r"not a tritex model checkpoint.*regenerate it with `tritex train`"):
        load_checkpoint(tmp_path / "other.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a zip or a pickle")
    with pytest.raises(CheckpointError, match=r"cannot read model checkpoint.*regenerate"):
        load_checkpoint(tmp_path / "junk.pt")


def tiny_network():
    """A TriTexNet of 2 feature channels and 4 everywhere else."""
    from tritex.model.network import ModelConfig, TriTexNet
    from tritex.model.triplane import pe_channels

    return TriTexNet(ModelConfig(in_channels=4 + pe_channels(4), channels=4, out_channels=4, unet_channels=(4, 4), groups=2,
                                 mlp_hidden=4))


def tiny_checkpoint(path: Path, **changes) -> Path:
    """A whole, valid checkpoint of a tiny network (128 KB), with `changes` laid over its top-level keys."""
    import numpy as np

    net = tiny_network()
    ckpt = {"format": CHECKPOINT_FORMAT, "preset": "cpu", "train_config": {"resolution": 16, "pe_frequencies": 4},
            "model_config": net.cfg.to_dict(), "model_state": net.state_dict(),
            "pca": {"mean": np.zeros(3), "components": np.eye(2, 3), "explained_variance": np.ones(2), "whiten": False},
            "nn": _nn_reference(),
            "features": {"backend": "geometric", "config_hash": "0123456789abcdef"}}
    torch.save({k: v for k, v in (ckpt | changes).items() if v is not None}, path)
    return path


def list_bomb(levels: int = 40):
    """A list that names one list twice, `levels` deep: 2**levels strings once expanded, a few hundred bytes pickled."""
    value = "geometric"
    for _ in range(levels):
        value = [value, value]
    return value


def deflated(path: Path, extra_mb: int = 16) -> Path:
    """The archive at `path` rewritten with every record deflated, plus one of `extra_mb` MB of zeros (KBs compressed)."""
    import zipfile

    records = {}
    with zipfile.ZipFile(path) as archive:
        for record in archive.infolist():
            records[record.filename] = archive.read(record)
    prefix = next(iter(records)).split("/", 1)[0]
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in records.items():
            archive.writestr(name, data)
        archive.writestr(f"{prefix}/data/9999", bytes(extra_mb << 20))
    return path


def _state_with(change):
    """The tiny network's state with `change` applied to its first tensor."""
    state = {k: v.clone() for k, v in tiny_network().state_dict().items()}
    first = next(iter(state))
    state[first] = change(state[first])
    return state


def _nn_reference(**changes) -> dict:
    import numpy as np

    reference = {"features": np.zeros((5, 2), np.float32), "colors": np.zeros((5, 3), np.float32),
                 "points": np.zeros((5, 3), np.float32), "samples": 0, "seed": 0}
    return reference | changes


HOSTILE_CHECKPOINTS = {
    "list bomb": (lambda p: torch.save({"format": CHECKPOINT_FORMAT, "features": {"backend": list_bomb()}}, p) or p,
                  "shared references stand for more than 1,000,000 values"),
    "zip bomb": (lambda p: deflated(tiny_checkpoint(p)), "is compressed"),
    "truncated": (lambda p: p.write_bytes(tiny_checkpoint(p).read_bytes()[:50_000]) and p, "cannot read model checkpoint (not a torch file)"),
    "512 channels": (lambda p: tiny_checkpoint(p, model_config={"in_channels": 20, "channels": 512, "unet_channels": [512, 1024],
                                                                "groups": 8, "mlp_hidden": 512}),
                     "model_state does not fit its model_config"),
    "no model_config": (lambda p: tiny_checkpoint(p, model_config=None), "'model_config' is a required property"),
    "no model_state": (lambda p: tiny_checkpoint(p, model_state=None), "'model_state' is a required property"),
    "no pca": (lambda p: tiny_checkpoint(p, pca=None), "'pca' is a required property"),
    "pca of the wrong type": (lambda p: tiny_checkpoint(p, pca={"mean": "x", "components": 1, "explained_variance": []}),
                              "key 'pca.components': 1 is not of type 'ndarray'"),
    "model_config of the wrong type": (lambda p: tiny_checkpoint(p, model_config={"in_channels": "20"}),
                                       "key 'model_config.in_channels': '20' is not of type 'integer'"),
    "state shapes": (lambda p: tiny_checkpoint(p, model_state=_state_with(lambda t: torch.zeros(3))), "is torch.float32 (3,)"),
    "NaN weights": (lambda p: tiny_checkpoint(p, model_state=_state_with(lambda t: t.fill_(float("nan")))),
                    "holds NaN or infinite weights"),
    "nn reference asking for samples": (lambda p: tiny_checkpoint(p, nn=_nn_reference(samples=10**12)),
                                        "nn: 1,000,000,000,000 samples, but it holds 5"),
    "huge triplane": (lambda p: tiny_checkpoint(p, train_config={"resolution": 100_000, "pe_frequencies": 4}),
                      "key 'train_config.resolution': 100000 is greater than the maximum of 1024"),
}


def test_the_checkpoint_schema_knows_every_model_key_and_the_configs_largest_triplane():
    """A key ModelConfig gains must reach the schema (else new checkpoints are refused), and the
    config may not train a triplane that transfer then refuses."""
    import dataclasses

    from tritex.model.checkpoint import CHECKPOINT_SCHEMA, MAX_RESOLUTION
    from tritex.config.loading import SCHEMA_PATH
    from tritex.model.network import ModelConfig

    keys = set(CHECKPOINT_SCHEMA["properties"]["model_config"]["properties"])
    assert keys == {f.name for f in dataclasses.fields(ModelConfig)}
    config_schema = yaml.safe_load(SCHEMA_PATH.read_text())
    assert config_schema["properties"]["triplane"]["properties"]["resolution"]["maximum"] == MAX_RESOLUTION


def test_a_tiny_checkpoint_loads():
    """The control for the hostile ones below: the same generator, unchanged, gives a model."""
    import tempfile

    from tritex.transfer.network_field import load_model

    with tempfile.TemporaryDirectory() as tmp:
        model = load_model(tiny_checkpoint(Path(tmp) / "tiny.pt"), "cpu")
    assert model.pca.dims == 2 and model.resolution == 16


@pytest.mark.parametrize("name", HOSTILE_CHECKPOINTS)
def test_a_hostile_checkpoint_is_one_line_before_anything_is_built(tmp_path, capsys, name):
    make, needle = HOSTILE_CHECKPOINTS[name]
    ckpt = make(tmp_path / "model.pt")
    before = ckpt.read_bytes()
    code, err = run_cli(capsys, "transfer", ckpt, DEMO / "fish" / "shark.glb", tmp_path / "out.glb")
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith(f"tritex transfer: error: {ckpt}: ") and needle in err and "tritex train" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.pt"]
    assert ckpt.read_bytes() == before


# ---------------------------------------------------------------------------------------------
# names: one pattern for every name that becomes part of a path

HOSTILE_NAMES = ["..", ".", "../x", "../../../x", "a/b", "/etc/passwd", "a\\b", ".hidden", "-rf", "~", "", "a b",
                 "x\x00y", "caf\u00e9", "a" * 129, "$(touch pwned)", "a;b"]


def config_with_name(key: str, name: str) -> dict:
    """A config whose `key` (categories, sources, targets, assets, scenes, ground_truth) uses `name`."""
    cat, src, tgt = "c", "s", "t"
    config = {"categories": {cat: {"sources": {src: "s.glb"}, "targets": {tgt: "t.glb"}}}}
    if key == "categories":
        config["categories"] = {name: config["categories"][cat]}
    elif key in ("sources", "targets"):
        config["categories"][cat][key] = {name: "x.glb"}
    elif key == "assets":
        config["assets"] = {name: {"rotate_x": 1}}
    elif key == "scenes":
        config["scenes"] = {name: {"file": "scene.glb", "assign": {"*": f"{cat}/{src}"}}}
    elif key == "ground_truth":
        config["evaluation"] = {"ground_truth": {name: "gt.glb"}}
    return config


NAME_KEYS = ["categories", "sources", "targets", "assets", "scenes", "ground_truth"]


def test_every_name_key_uses_the_one_schema_pattern():
    import yaml

    from tritex.config.loading import NAME, SCHEMA_PATH

    schema = yaml.safe_load(SCHEMA_PATH.read_text())
    assert schema["$defs"]["name"]["pattern"] == f"^{NAME}$"
    ref = {"$ref": "#/$defs/name"}
    props = schema["properties"]
    assert props["categories"]["propertyNames"] == ref and schema["$defs"]["asset_map"]["propertyNames"] == ref
    assert props["assets"]["propertyNames"] == ref and props["scenes"]["propertyNames"] == ref
    assert props["evaluation"]["properties"]["ground_truth"]["propertyNames"] == ref


@pytest.mark.parametrize("key", NAME_KEYS)
@pytest.mark.parametrize("name", HOSTILE_NAMES)
def test_hostile_names_are_refused_in_every_name_key(key, name):
    from tritex.config.loading import validate
    from tritex.runtime.errors import ConfigError

    validate(config_with_name(key, "fine_name.v2-1"))  # control: the same place takes a plain name
    with pytest.raises(ConfigError, match=r"name .* is not allowed \(names are letters"):
        validate(config_with_name(key, name))


def stays_in(folder: str, name: str) -> bool:
    """`folder/<name>.glb` and `folder/<name>/x` are files directly in or one level below `folder`."""
    base = Path("/work/results") / folder
    direct = Path(os.path.normpath(base / f"{name}.glb"))
    nested = Path(os.path.normpath(base / name / "x"))
    return direct.parent == base and nested.parent.parent == base


def test_no_accepted_name_leads_outside_its_folder():
    """Seeded fuzz over path-ish characters: what the schema accepts never climbs, nests or goes absolute."""
    import random
    import re

    import jsonschema
    import yaml

    from tritex.config.loading import NAME, SCHEMA_PATH

    validator = jsonschema.Draft202012Validator(yaml.safe_load(SCHEMA_PATH.read_text()))  # what validate() runs
    rng = random.Random(12)
    alphabet = "./\\~-_ aZ09:\x00*?$"
    accepted = refused = 0
    for _ in range(1500):
        name = "".join(rng.choice(alphabet) for _ in range(rng.randint(1, 6)))
        if not validator.is_valid(config_with_name("scenes", name)):
            refused += 1
            continue
        accepted += 1
        assert re.fullmatch(NAME, name) and stays_in("scenes", name), repr(name)
    assert accepted > 50 and refused > 500


def write_scene_with_node_names(path: Path, names: list[str]) -> Path:
    import numpy as np
    import trimesh

    scene = trimesh.Scene()
    for i, name in enumerate(names):
        box = trimesh.creation.box()
        box.apply_translation([3.0 * i, 0, 0])
        box.visual.vertex_colors = np.tile([200, 40, 40, 255], (len(box.vertices), 1))
        scene.add_geometry(box, geom_name=name, node_name=name)
    path.write_bytes(scene.export(file_type="glb"))
    return path


SCENE_NODE_NAMES = ["../../escape", "a/b/../../c", "..", "/etc/passwd", "-", "con", "\u00e9t\u00e9/x"]


def test_part_ids_from_scene_node_names_match_the_name_pattern(tmp_path):
    import re

    from tritex.config.loading import NAME
    from tritex.scene.stylize import plan_scene

    scene = write_scene_with_node_names(tmp_path / "scene.glb", SCENE_NODE_NAMES)
    plan = plan_scene(scene, [("*", "c", "s")])
    ids = [p["part"] for p in plan["parts"]]
    assert len(ids) == len(SCENE_NODE_NAMES) and len({i.lower() for i in ids}) == len(ids)
    for pid in ids:
        assert re.fullmatch(NAME, pid) and stays_in("scenes/s/parts", pid), pid


# ---------------------------------------------------------------------------------------------
# resource caps, checked from the header before trimesh parses anything


def tiny_png(side: int) -> bytes:
    import PIL.Image

    buf = io.BytesIO()
    PIL.Image.new("1", (side, side), 1).save(buf, "PNG")  # flat 1-bit: KBs on disk, side^2 pixels decoded
    return buf.getvalue()


def glb_file(path: Path, header: dict, binary: bytes) -> Path:
    path.write_bytes(glb_bytes(header, binary))
    return path


def edit_glb(path: Path, change) -> Path:
    """Apply `change(header)` to a GLB's JSON, keeping its binary chunk."""
    header, binary = split_glb(path.read_bytes())
    change(header)
    return glb_file(path, header, bytes(binary))


def hostile_glb(path: Path, instances: int = 1, images: int = 0, image_uri: str | None = None, cycle=False) -> Path:
    """One textured triangle pair shown by `instances` nodes, its materials naming `images` images (all one file)."""
    import numpy as np

    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
    uv = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], np.float32)
    idx = np.array([0, 1, 2, 1, 3, 2], np.uint32)
    binary = pos.tobytes() + uv.tobytes() + idx.tobytes()
    header = {
        "asset": {"version": "2.0"}, "scene": 0, "buffers": [{"byteLength": len(binary)}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48}, {"buffer": 0, "byteOffset": 48, "byteLength": 32},
                        {"buffer": 0, "byteOffset": 80, "byteLength": 24}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "type": "VEC3", "count": 4, "min": [0, 0, 0], "max": [1, 1, 0]},
                      {"bufferView": 1, "componentType": 5126, "type": "VEC2", "count": 4},
                      {"bufferView": 2, "componentType": 5125, "type": "SCALAR", "count": 6}],
    }
    prims = [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2, "material": k} for k in range(max(images, 1))]
    header["meshes"] = [{"name": "m", "primitives": prims}]
    header["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": k}}} for k in range(max(images, 1))]
    header["textures"] = [{"source": k} for k in range(images)]
    header["images"] = [{"uri": image_uri} for _ in range(images)]
    if not images:
        header["materials"] = [{"pbrMetallicRoughness": {"baseColorFactor": [1, 0, 0, 1]}}]
    header["nodes"] = [{"name": f"n{i}", "mesh": 0, "translation": [2.0 * i, 0, 0]} for i in range(instances)]
    header["scenes"] = [{"nodes": list(range(instances))}]
    if cycle:
        header["nodes"] += [{"name": "loop_a", "children": [instances + 1]}, {"name": "loop_b", "children": [instances]}]
        header["scenes"][0]["nodes"].append(instances)
    return glb_file(path, header, binary)


@pytest.fixture
def no_parsing(monkeypatch):
    """Fail the test if trimesh is asked to parse the file: a cap must refuse from the header."""
    import trimesh

    def refuse(*args, **kwargs):
        raise AssertionError("trimesh.load was called")

    monkeypatch.setattr(trimesh, "load", refuse)


def test_many_images_of_one_big_png_are_refused_from_headers(tmp_path, no_parsing):
    from tritex.geometry.mesh_io import load_mesh
    from tritex.config.settings import Limits

    (tmp_path / "big.png").write_bytes(tiny_png(4096))
    src = hostile_glb(tmp_path / "eight.glb", images=8, image_uri="big.png")
    assert src.stat().st_size < 10_000
    with pytest.raises(MeshError, match=r"base colour textures decode to 134,217,728 pixels, over the cap of 67,108,864 \(limits.max_texture_pixels\)"):
        load_mesh(src)
    with pytest.raises(MeshError, match="max_texture_pixels"):
        load_mesh(src, Limits(on_exceed="simplify"))  # downsampling would not help: refused whatever on_exceed says


def test_pixel_cap_counts_what_is_kept_and_passes_within_it(tmp_path):
    from tritex.geometry.mesh_io import load_mesh
    from tritex.config.settings import Limits

    (tmp_path / "small.png").write_bytes(tiny_png(64))
    src = hostile_glb(tmp_path / "two.glb", images=2, image_uri="small.png")
    mesh = load_mesh(src, Limits(max_texture_pixels=2 * 64 * 64))
    assert sum(m.image is not None for m in mesh.materials) == 2
    with pytest.raises(MeshError, match="8,192 pixels, over the cap of 8,191"):
        load_mesh(src, Limits(max_texture_pixels=2 * 64 * 64 - 1))


def test_image_count_cap(tmp_path, no_parsing):
    from tritex.geometry.mesh_io import load_mesh
    from tritex.config.settings import Limits

    (tmp_path / "small.png").write_bytes(tiny_png(4))
    src = hostile_glb(tmp_path / "many.glb", images=12, image_uri="small.png")
    with pytest.raises(MeshError, match=r"has 12 images, over the cap of 10 \(limits.max_images\)"):
        load_mesh(src, Limits(max_images=10))


def test_instanced_faces_are_counted_from_the_header(tmp_path, no_parsing):
    from tritex.geometry.mesh_io import load_mesh
    from tritex.config.settings import Limits

    src = hostile_glb(tmp_path / "herd.glb", instances=600)  # 2 faces each: 1,200 after expansion
    with pytest.raises(MeshError, match=r"has 1,200 faces once its instances are expanded, over the cap of 1,000 \(limits.max_faces\)"):
        load_mesh(src, Limits(max_faces=1000))
    with pytest.raises(MeshError, match=r"over the cap of 1,100 \(limits.max_instanced_faces\)"):
        load_mesh(src, Limits(max_faces=1000, on_exceed="simplify", max_instanced_faces=1100))


def test_instanced_faces_within_the_cap_load_every_instance(tmp_path):
    from tritex.geometry.mesh_io import load_mesh
    from tritex.config.settings import Limits

    mesh = load_mesh(hostile_glb(tmp_path / "herd.glb", instances=40), Limits(max_faces=80))
    assert len(mesh.faces) == 80
    assert len(mesh.materials) == 1  # the instances share their material instead of bringing 40 copies


def test_scene_graph_cycle_is_one_line_naming_the_file(tmp_path, capsys):
    src = hostile_glb(tmp_path / "loop.glb", cycle=True)
    code, err = run_cli(capsys, "normalize", src, tmp_path / "out.glb", "--transform", tmp_path / "out.json")
    assert code == 2 and len(err.splitlines()) == 1, err
    assert str(src) in err and "the scene graph has a cycle: node 1 'loop_a' is its own ancestor" in err
    assert "Iteration limit" not in err


# ---------------------------------------------------------------------------------------------
# the smaller gaps: one line naming the file and the problem, or a warning where loading goes on


def normalize_cli(capsys, src, out: Path):
    return run_cli(capsys, "normalize", src, out / "out.glb", "--transform", out / "out.json")


@pytest.mark.parametrize("field, value, problem", [
    ("byteLength", 10**9, "glTF bufferView 0 (bytes 0..1,000,000,000) lies outside buffer 0 of"),
    ("byteOffset", -4, "glTF bufferView 0 has an invalid byteOffset -4"),
    ("buffer", 7, "glTF bufferView 0 names buffer 7; the file has 1"),
])
def test_malformed_buffer_view_is_named(tmp_path, capsys, field, value, problem):
    src = edit_glb(hostile_glb(tmp_path / "bv.glb"), lambda h: h["bufferViews"][0].update({field: value}))
    code, err = normalize_cli(capsys, src, tmp_path)
    assert code == 2 and len(err.splitlines()) == 1, err
    assert str(src) in err and problem in err and "AssertionError" not in err


def test_a_link_to_a_text_file_does_not_print_its_bytes(tmp_path, capsys):
    secret = tmp_path / "notes.txt"
    secret.write_text("hunter2 is the password\n")
    link = tmp_path / "shark.glb"
    link.symlink_to(secret)
    code, err = normalize_cli(capsys, link, tmp_path)
    assert code == 2 and str(link) in err and "not a GLB file (the file it links to does not start with b'glTF')" in err
    assert "hunt" not in err


def ply_with(vertices, faces, path: Path) -> Path:
    import numpy as np
    import trimesh

    trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces), process=False).export(path)
    return path


def test_a_huge_coordinate_is_named_not_called_degenerate(tmp_path, capsys):
    src = ply_with(TET_V[:3] + [[0, 0, 3.4e38]], TET_F, tmp_path / "far.ply")
    code, err = normalize_cli(capsys, src, tmp_path)
    assert code == 2 and str(src) in err
    assert "a coordinate as large as 3.4e+38 dwarfs the rest of the mesh" in err and "(zero area)" not in err


def test_a_huge_unreferenced_vertex_does_not_spoil_the_mesh(tmp_path):
    from tritex.geometry.stages import normalize

    src = ply_with(TET_V + [[3.4e38, 0, 0]], TET_F, tmp_path / "stray.ply")
    result = normalize(src)
    assert len(result.mesh.faces) == 4 and abs(result.mesh.vertices.max() - 0.5) < 1e-9


def test_a_material_naming_a_missing_texture_warns(tmp_path):
    from tritex.runtime.errors import MeshWarning
    from tritex.geometry.mesh_io import load_mesh

    (tmp_path / "small.png").write_bytes(tiny_png(4))
    src = edit_glb(hostile_glb(tmp_path / "dangling.glb", images=1, image_uri="small.png"),
                   lambda h: h["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"].update(index=5))
    with pytest.warns(MeshWarning, match=r"dangling.glb: material 0 points at texture 5, which the file does not have \(1 textures\); the material is treated as untextured"):
        mesh = load_mesh(src)
    assert not mesh.has_texture


def test_normalize_writes_its_glb_and_json_together(tmp_path, capsys, monkeypatch):
    """The JSON half failing leaves the previous pair as it was: no new GLB beside an old JSON."""
    import errno

    out = tmp_path / "results"
    src = DEMO / "fish" / "shark.glb"
    assert normalize_cli(capsys, src, out)[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    real = Path.write_bytes

    def full_on_json(self, data):
        if self.name.endswith(".json"):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, data)

    monkeypatch.setattr(Path, "write_bytes", full_on_json)
    code, err = run_cli(capsys, "normalize", src, out / "out.glb", "--transform", out / "out.json", "--rotate", "0", "90", "0")
    monkeypatch.undo()
    assert code == 1 and err == f"tritex normalize: error: {out / 'out.json'}: cannot write: no space left on device"
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_workflow_paths_stay_in_results_for_odd_names_and_hostile_node_names(tmp_path):
    """Through Snakemake: the odd names the pattern allows and part ids made from hostile GLB node names."""
    from conftest import run_snakemake
    from test_faults import dry_run_jobs

    work = tmp_path / "work"
    work.mkdir()
    scene = write_scene_with_node_names(tmp_path / "scene.glb", SCENE_NODE_NAMES)
    config = {"categories": {"_.x": {"sources": {"a..b": str(DEMO / "fish" / "blub.glb")}, "targets": {"_": str(DEMO / "fish" / "shark.glb")}}},
              "scenes": {"s..1": {"file": str(scene), "assign": {"*": "_.x/a..b"}}}, "simplify": {"faces": 400}}
    cfg = tmp_path / "config.yaml"
    cfg.write_text(yaml.safe_dump(config))
    run_snakemake(work, "results/scenes/s..1/plan.json", "--cores", "1", "--configfile", str(cfg), timeout=300)
    proc = run_snakemake(work, "-n", "--cores", "1", "--configfile", str(cfg), timeout=300)
    writes = [w for job in dry_run_jobs(proc.stdout + proc.stderr) for w in job["writes"]]
    parts = {Path(w).parts[4] for w in writes if w.startswith("results/scenes/s..1/parts/")}
    assert len(parts) == len(SCENE_NODE_NAMES), parts
    results = (work / "results").resolve()
    outside = [w for w in writes if not (work / w).resolve().is_relative_to(results)]
    assert len(writes) > 50 and not outside, outside


@pytest.mark.parametrize("settings", ["[1]", "null", "7"])
def test_train_settings_must_be_an_object(tmp_path, capsys, settings):
    code, err = run_cli(capsys, "train", DEMO / "fish" / "blub.glb", tmp_path / "m.pt", "--features", tmp_path / "f.h5",
                        "--settings", settings)
    assert code == 2 and err == (f"tritex train: error: --settings: expected a JSON object of config sections, "
                                 f"e.g. '{{\"train\": {{\"steps\": 500}}}}', got {settings!r}")
    assert not (tmp_path / "m.pt").exists()
