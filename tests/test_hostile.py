"""Hostile and broken mesh files: one clear line or a handled load, never a traceback, a hang or a stray read.

GLB/glTF files are written by hand here (JSON + binary) or patched from a real GLB, so each
test controls exactly which byte is wrong.
"""

import io
import json
import os
import re
import socket
import struct
import warnings

import numpy as np
import PIL.Image
import pytest
import trimesh

from conftest import shared_mesh
from tritex.cli import main
from tritex.runtime.errors import MeshError, MeshWarning
from tritex.geometry.mesh_io import load_mesh
from tritex.config.settings import Limits
from tritex.geometry.stages import normalize_file

TET_V = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
TET_F = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]
TET_UV = [[0, 0], [1, 0], [0, 1], [1, 1]]


# ---------------------------------------------------------------------------------------------
# helpers: the CLI, and glTF files written by hand


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.err.strip()


def normalize_args(tmp_path, src, *extra):
    return ("normalize", src, tmp_path / "out.glb", "--transform", tmp_path / "out.json", *extra)


def assert_clean_failure(code, err, tmp_path, *needles):
    """Non-zero exit, exactly one stderr line holding every needle, no output left behind."""
    assert code != 0
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in err, err
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(("out", ".out"))]


def gltf_parts(positions, indices=None, uv=None, image=None, mode=4):
    """(header, binary buffer) of a one-primitive glTF; `image` is the glTF image entry (uri or bufferView)."""
    binary = bytearray()
    header = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
              "nodes": [{"mesh": 0, "name": "node"}], "accessors": [], "bufferViews": []}

    def view(data: bytes) -> int:
        header["bufferViews"].append({"buffer": 0, "byteOffset": len(binary), "byteLength": len(data)})
        binary.extend(data + b"\0" * (-len(data) % 4))
        return len(header["bufferViews"]) - 1

    def accessor(array, component, kind) -> int:
        header["accessors"].append({"bufferView": view(array.tobytes()), "componentType": component, "type": kind, "count": len(array)})
        return len(header["accessors"]) - 1

    positions = np.asarray(positions, np.float32)
    prim = {"attributes": {"POSITION": accessor(positions, 5126, "VEC3")}, "mode": mode}
    header["accessors"][-1].update(min=np.nan_to_num(positions.min(0)).tolist(), max=np.nan_to_num(positions.max(0)).tolist())
    if indices is not None:
        prim["indices"] = accessor(np.asarray(indices, np.uint32).reshape(-1), 5125, "SCALAR")
    if uv is not None:
        prim["attributes"]["TEXCOORD_0"] = accessor(np.asarray(uv, np.float32), 5126, "VEC2")
        if "data" in image:
            image = {"bufferView": view(image.pop("data")), **image}
        header.update(images=[image], textures=[{"source": 0}],
                      materials=[{"name": "mat", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}])
        prim["material"] = 0
    header["meshes"] = [{"name": "mesh", "primitives": [prim]}]
    header["buffers"] = [{"byteLength": len(binary)}]
    return header, bytes(binary)


def glb_bytes(header, binary, json_bytes=None) -> bytes:
    js = json_bytes if json_bytes is not None else json.dumps(header).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(binary), 0x004E4942) + binary
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def write_gltf(folder, header, binary, name="model"):
    """A .gltf with its buffer in a .bin beside it (the layout that references files by URI)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.bin").write_bytes(binary)
    header = {**header, "buffers": [{"byteLength": len(binary), "uri": f"{name}.bin"}]}
    (folder / f"{name}.gltf").write_text(json.dumps(header))
    return folder / f"{name}.gltf"


def split_glb(data: bytes):
    """(header, BIN chunk) of a GLB exported by trimesh (JSON chunk, then one BIN chunk)."""
    json_len = struct.unpack_from("<I", data, 12)[0]
    header = json.loads(data[20 : 20 + json_len])
    bin_at = 20 + json_len
    bin_len = struct.unpack_from("<I", data, bin_at)[0]
    return header, bytearray(data[bin_at + 8 : bin_at + 8 + bin_len])


def accessor_array(header, binary, index, dtype):
    """A writable numpy view of one accessor's data inside `binary`."""
    acc = header["accessors"][index]
    bv = header["bufferViews"][acc["bufferView"]]
    start = bv.get("byteOffset", 0) + acc.get("byteOffset", 0)
    return np.frombuffer(binary, dtype, count=acc["count"] * {"SCALAR": 1, "VEC3": 3}[acc["type"]], offset=start)


def png_bytes(image: PIL.Image.Image) -> bytes:
    buf = io.BytesIO()
    image.save(buf, "PNG")
    return buf.getvalue()


def patched_cow(tmp_path, patch):
    """spot_cow.glb with `patch(header, binary)` applied to its buffer in place."""
    header, binary = split_glb(shared_mesh("quadrupeds/spot_cow.glb").read_bytes())
    patch(header, binary)
    src = tmp_path / "cow.glb"
    src.write_bytes(glb_bytes(header, bytes(binary)))
    return src


# ---------------------------------------------------------------------------------------------
# broken containers and buffers


def test_truncated_glb(tmp_path, capsys):
    data = shared_mesh("quadrupeds/spot_cow.glb").read_bytes()
    src = tmp_path / "half.glb"
    src.write_bytes(data[: len(data) // 2])
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert_clean_failure(code, err, tmp_path, str(src), "truncated GLB", f"declares {len(data):,} bytes")


def test_wrong_magic_bytes(tmp_path, capsys):
    data = shared_mesh("quadrupeds/spot_cow.glb").read_bytes()
    src = tmp_path / "magic.glb"
    src.write_bytes(b"glTX" + data[4:])
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert_clean_failure(code, err, tmp_path, str(src), "not a GLB file", "b'glTX'")


def test_index_buffer_out_of_range(tmp_path, capsys):
    def patch(header, binary):
        indices = accessor_array(header, binary, header["meshes"][0]["primitives"][0]["indices"], np.uint32)
        indices[7] = 1_000_000

    src = patched_cow(tmp_path, patch)
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert_clean_failure(code, err, tmp_path, str(src), "face indices out of range", "index 1000000 with 3225 vertices")
    # load_mesh itself refuses, so no other stage ever sees the bad faces.
    with pytest.raises(MeshError, match="out of range"):
        load_mesh(src)


def test_nan_positions_in_glb(tmp_path, capsys):
    def patch(header, binary):
        positions = accessor_array(header, binary, header["meshes"][0]["primitives"][0]["attributes"]["POSITION"], np.float32)
        positions[[0, 4, 3 * 100 + 2]] = np.nan  # x of vertex 0, y of vertex 1, z of vertex 100

    src = patched_cow(tmp_path, patch)
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert_clean_failure(code, err, tmp_path, str(src), "3 vertices have NaN")
    with pytest.raises(MeshError, match="3 vertices have NaN"):
        load_mesh(src)


def test_bufferless_accessor_with_huge_count_is_refused_before_allocating(tmp_path):
    header, binary = gltf_parts(TET_V, TET_F)
    header["accessors"].append({"componentType": 5126, "type": "VEC3", "count": 10**11})
    src = tmp_path / "huge.glb"
    src.write_bytes(glb_bytes(header, binary))
    with pytest.raises(MeshError, match="declares 100,000,000,000 elements with no data"):
        load_mesh(src)


def refused_by_normalize(capsys, tmp_path, src, *needles):
    """`tritex normalize src`: one line naming the file and every needle, nothing written, the input untouched."""
    before = src.read_bytes()
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert_clean_failure(code, err, tmp_path, str(src), *needles)
    assert src.read_bytes() == before


def past_declared_end_glb(path, images: int = 3, side: int = 8192):
    """A GLB whose 12-byte header declares a total length that ends with its JSON chunk, while `images`
    side x side textures (1-bit PNGs, KBs each) follow in a BIN chunk: what the header check never saw."""
    png = png_bytes(PIL.Image.new("1", (side, side), 1))
    header, binary = gltf_parts(TET_V, TET_F, uv=TET_UV, image={"data": png, "mimeType": "image/png"})
    header["images"] = header["images"] * images
    header["textures"] = [{"source": i} for i in range(images)]
    header["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": i}}} for i in range(images)]
    prim = header["meshes"][0]["primitives"][0]
    header["meshes"][0]["primitives"] = [dict(prim, material=i) for i in range(images)]
    data = bytearray(glb_bytes(header, binary))
    json_end = 20 + struct.unpack_from("<I", data, 12)[0]
    struct.pack_into("<I", data, 8, json_end)
    path.write_bytes(bytes(data))
    return path


def test_glb_whose_declared_length_hides_its_textures_is_refused(tmp_path, capsys):
    src = past_declared_end_glb(tmp_path / "short.glb")
    declared = struct.unpack_from("<I", src.read_bytes(), 8)[0]
    refused_by_normalize(capsys, tmp_path, src, f"declares {declared:,} bytes, but the file has {src.stat().st_size:,}",
                         "read unchecked")
    # Control: the same file with its true length is refused by the texture pixel cap, which now sees its images.
    fixed = bytearray(src.read_bytes())
    struct.pack_into("<I", fixed, 8, len(fixed))
    (tmp_path / "whole.glb").write_bytes(bytes(fixed))
    with pytest.raises(MeshError, match="textures decode to 201,326,592 pixels"):
        load_mesh(tmp_path / "whole.glb")


def accessors_without_data_glb(path, kind: str, count: int = 40_000_000):
    """A tetrahedron plus accessors of `count` VEC3 floats that no byte of the file holds: three unused
    bufferless ones (`unused`), or one sparse or bufferless POSITION of a second primitive."""
    header, binary = gltf_parts(TET_V, TET_F)
    accessor = {"componentType": 5126, "type": "VEC3", "count": count}
    if kind == "sparse":
        accessor["sparse"] = {"count": 1, "indices": {"bufferView": 1, "componentType": 5125}, "values": {"bufferView": 0}}
    header["accessors"] += [dict(accessor) for _ in range(3 if kind == "unused" else 1)]
    if kind != "unused":
        header["meshes"][0]["primitives"].append({"attributes": {"POSITION": len(header["accessors"]) - 1}, "indices": 1})
    path.write_bytes(glb_bytes(header, binary))
    return path


@pytest.mark.parametrize("kind, needle", [
    ("unused", "its glTF accessors declare 1,373 MB of data, over the cap of 512 MB (limits.max_file_mb)"),
    ("bufferless", "its meshes declare 40,000,004 vertices, over the 3,000,000 that 1,000,000 faces can use (limits.max_faces)"),
    ("sparse", "its meshes declare 40,000,004 vertices, over the 3,000,000"),
])
def test_accessors_without_data_count_what_they_declare(tmp_path, capsys, kind, needle):
    src = accessors_without_data_glb(tmp_path / f"{kind}.glb", kind)
    assert src.stat().st_size < 2000
    refused_by_normalize(capsys, tmp_path, src, needle)


def test_an_accessor_past_its_view_or_a_short_data_uri_is_one_line(tmp_path, capsys):
    """trimesh would stop on a bare AssertionError; the header check names the accessor or the view."""
    import base64

    header, binary = gltf_parts(TET_V, TET_F)
    header["buffers"] = [{"byteLength": len(binary), "uri": "data:application/octet-stream;base64," + base64.b64encode(binary[:20]).decode()}]
    src = tmp_path / "datauri.gltf"
    src.write_text(json.dumps(header))
    refused_by_normalize(capsys, tmp_path, src, "glTF bufferView 0 (bytes 0..48) lies outside buffer 0 of 20 bytes")
    header, binary = gltf_parts(TET_V, TET_F)
    header["accessors"][0]["count"] = 5  # 60 bytes from a 48-byte view
    src = tmp_path / "long.glb"
    src.write_bytes(glb_bytes(header, binary))
    refused_by_normalize(capsys, tmp_path, src, "glTF accessor 0 needs 60 bytes of bufferView 0, which holds 48")


@pytest.mark.parametrize("kind", ["points", "empty_indices", "ply_vertices_only"])
def test_zero_faces(tmp_path, capsys, kind):
    if kind == "ply_vertices_only":
        src = tmp_path / "verts.ply"
        src.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                       "element face 0\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
    else:
        src = tmp_path / f"{kind}.glb"
        parts = gltf_parts(TET_V, None, mode=0) if kind == "points" else gltf_parts(TET_V, np.zeros(0))
        src.write_bytes(glb_bytes(*parts))
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert_clean_failure(code, err, tmp_path, str(src), "contains no triangles")


# ---------------------------------------------------------------------------------------------
# shapes that are fine


def test_non_manifold_mesh_is_handled(tmp_path, capsys):
    """Three triangles on one edge plus a bow-tie vertex: normalizes, and the Laplacian copes."""
    import robust_laplacian

    verts = [[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1],  # three triangles on edge 0-1
             [3, 0, 0], [3.5, 1, 0], [3.5, -1, 0], [2.5, 1, 0.3], [2.5, -1, 0.3]]  # two meeting at vertex 5 only
    faces = [[0, 1, 2], [1, 0, 3], [0, 1, 4], [5, 6, 7], [5, 8, 9]]
    edges = np.sort(np.asarray(faces)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    assert np.unique(edges, axis=0, return_counts=True)[1].max() == 3
    src = tmp_path / "nonmanifold.ply"
    trimesh.Trimesh(verts, faces, process=False).export(src)
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert code == 0, err
    out = load_mesh(tmp_path / "out.glb")
    assert len(out.faces) == 5
    assert np.allclose(np.ptp(out.vertices, axis=0).max(), 1.0)
    lap, mass = robust_laplacian.mesh_laplacian(out.vertices, out.faces)
    assert lap.shape == (len(out.vertices),) * 2
    assert np.all(np.isfinite(lap.data)) and np.all(mass.diagonal() > 0)


# ---------------------------------------------------------------------------------------------
# caps: faces, textures, file size


def test_face_cap_refuses(tmp_path):
    src = tmp_path / "ball.ply"
    trimesh.creation.icosphere(3).export(src)  # 1,280 faces
    with pytest.raises(MeshError) as info:
        load_mesh(src, Limits(max_faces=1000))
    assert str(info.value) == f"{src}: has 1,280 faces, over the cap of 1,000 (limits.max_faces)"
    assert len(load_mesh(src, Limits(max_faces=1280)).faces) == 1280


def test_face_cap_simplifies_geometry_only_meshes(tmp_path):
    src = tmp_path / "ball.ply"
    trimesh.creation.icosphere(3).export(src)
    with pytest.warns(MeshWarning, match=r"1,280 faces, over the cap of 1,000 .*; decimated to"):
        result = normalize_file(src, tmp_path / "out.glb", tmp_path / "out.json", limits=Limits(max_faces=1000, on_exceed="simplify"))
    assert 900 <= len(result.mesh.faces) <= 1000
    assert len(load_mesh(tmp_path / "out.glb").faces) == len(result.mesh.faces)


def test_face_cap_refuses_to_decimate_away_a_texture(tmp_path):
    src = shared_mesh("quadrupeds/spot_cow.glb")  # 5,856 faces, UV texture
    with pytest.raises(MeshError, match=r"5,856 faces, over the cap of 1,000 .*would drop its UV texture"):
        load_mesh(src, Limits(max_faces=1000, on_exceed="simplify"))


def test_face_cap_default_refuses_a_million_faces(tmp_path, capsys):
    src = tmp_path / "dense.ply"
    trimesh.creation.icosphere(8).export(src)  # 1,310,720 faces
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert_clean_failure(code, err, tmp_path, str(src), "has 1,310,720 faces, over the cap of 1,000,000 (limits.max_faces)")


@pytest.mark.slow
def test_face_cap_default_simplifies_a_million_faces(tmp_path):
    src = tmp_path / "dense.ply"
    trimesh.creation.icosphere(8).export(src)
    with pytest.warns(MeshWarning, match="decimated"):
        mesh = load_mesh(src, Limits(on_exceed="simplify"))
    assert 950_000 <= len(mesh.faces) <= 1_000_000


def big_texture_glb(tmp_path, side=16384):
    """A GLB whose texture is a side x side PNG: 1-bit and flat, so it is tens of KB on disk."""
    png = png_bytes(PIL.Image.new("1", (side, side), 1))
    src = tmp_path / "bigtex.glb"
    src.write_bytes(glb_bytes(*gltf_parts(TET_V, TET_F, uv=TET_UV, image={"data": png, "mimeType": "image/png"})))
    return src


def test_texture_cap_refuses_16k_without_decompression_bomb_error(tmp_path, capsys):
    src = big_texture_glb(tmp_path)
    assert src.stat().st_size < 1_000_000
    bomb_limit = PIL.Image.MAX_IMAGE_PIXELS
    assert 16384**2 > 2 * bomb_limit  # PIL itself would raise DecompressionBombError on open
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert_clean_failure(code, err, tmp_path, str(src), "texture of material 'mat' is 16384x16384, over the cap of 8192 (limits.max_texture_size)")
    assert "Decompression" not in err
    assert PIL.Image.MAX_IMAGE_PIXELS == bomb_limit  # lifted only during the load
    # Downsampling still refuses to decode what PIL counts as a decompression bomb.
    with pytest.raises(MeshError, match="too large to decode for downsampling .* over PIL's MAX_IMAGE_PIXELS"):
        load_mesh(src, Limits(on_exceed="simplify"))


def test_texture_cap_downsamples(tmp_path):
    src = shared_mesh("quadrupeds/spot_cow.glb")  # 1024x1024 texture
    full = load_mesh(src)
    with pytest.warns(MeshWarning, match="downsampled from 1024x1024 to 256x256"):
        small = load_mesh(src, Limits(max_texture_size=256, on_exceed="simplify"))
    assert small.materials[0].image.shape == (256, 256, 4)
    reduced = full.materials[0].image.reshape(256, 4, 256, 4, 4).mean(axis=(1, 3))
    assert np.abs(small.materials[0].image.astype(float) - reduced).mean() < 8
    with pytest.raises(MeshError, match="1024x1024, over the cap of 256"):
        load_mesh(src, Limits(max_texture_size=256))


def test_file_size_cap_checked_before_reading(tmp_path, capsys, monkeypatch):
    src = tmp_path / "huge.glb"
    with open(src, "wb") as f:
        f.truncate(513 * 2**20)  # sparse: takes no disk space
    monkeypatch.setattr(trimesh, "load", lambda *a, **k: pytest.fail("trimesh.load called on an oversized file"))
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert_clean_failure(code, err, tmp_path, str(src), "file is 513.0 MB, over the cap of 512 MB (limits.max_file_mb)")
    with pytest.raises(MeshError, match="over the cap of 0.01 MB"):
        load_mesh(shared_mesh("fish/quaternius_fish3.glb"), Limits(max_file_mb=0.01))


def test_limits_validate():
    with pytest.raises(ValueError, match="on_exceed"):
        Limits(on_exceed="drop")
    with pytest.raises(ValueError, match="max_faces"):
        Limits(max_faces=0)


# ---------------------------------------------------------------------------------------------
# referenced files: missing, and outside the asset's folder


def test_files_beside_the_asset_still_load(tmp_path):
    """The safe resolver serves what a normal export references: glTF buffers and PNG, OBJ's MTL and PNG."""
    cow = shared_mesh("quadrupeds/spot_cow.glb")
    scene = trimesh.load(cow, force="scene", process=False)
    reference = load_mesh(cow).materials[0].image
    for name, data in scene.export(file_type="gltf").items():
        (tmp_path / name).write_bytes(data)
    obj, files = trimesh.exchange.obj.export_obj(scene.to_mesh(), include_texture=True, return_texture=True, mtl_name="cow.mtl")
    (tmp_path / "cow.obj").write_text(obj)
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    for src in (tmp_path / "model.gltf", tmp_path / "cow.obj"):
        with warnings.catch_warnings():
            warnings.simplefilter("error", MeshWarning)
            mesh = load_mesh(src)
        assert len(mesh.faces) == 5856 and mesh.has_texture
        assert np.array_equal(mesh.materials[0].image, reference)


def test_missing_texture_loads_untextured(tmp_path, capsys):
    src = write_gltf(tmp_path / "asset", *gltf_parts(TET_V, TET_F, uv=TET_UV, image={"uri": "missing.png"}))
    with pytest.warns(MeshWarning, match=r"1 of 1 base colour textures not loaded \(referenced file 'missing.png' not found\)"):
        mesh = load_mesh(src)
    assert len(mesh.faces) == 4 and mesh.uv is not None and not mesh.has_texture
    # A target: fine.  A source: the usual appearance message, one line.
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert code == 0 and err.startswith("tritex normalize: warning:") and "missing.png" in err and len(err.splitlines()) == 1
    (tmp_path / "out.glb").unlink()
    (tmp_path / "out.json").unlink()
    code, err = run_cli(capsys, *normalize_args(tmp_path, src, "--require-appearance"))
    warning, error = err.splitlines()
    assert warning.startswith("tritex normalize: warning:") and "missing.png" in warning
    assert_clean_failure(code, error, tmp_path, str(src), "needs an appearance")


def test_missing_texture_is_quiet_in_trimesh_log(tmp_path, caplog):
    """trimesh logs a warning with a traceback for a PLY's missing TextureFile; the user sees only ours."""
    src = tmp_path / "tex.ply"
    src.write_text("ply\nformat ascii 1.0\ncomment TextureFile nothere.png\nelement vertex 3\nproperty float x\n"
                   "property float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\n"
                   "end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    with caplog.at_level("DEBUG"), pytest.warns(MeshWarning, match="'nothere.png' not found"):
        mesh = load_mesh(src)
    assert len(mesh.faces) == 1
    assert not [r for r in caplog.records if r.name.startswith("trimesh")]


SECRET_RGB = (12, 34, 56)


@pytest.fixture
def outside(tmp_path, monkeypatch):
    """A valid PNG outside the asset folder, plus records of every open() and socket connect."""
    secret = tmp_path / "elsewhere" / "secret.png"
    secret.parent.mkdir()
    secret.write_bytes(png_bytes(PIL.Image.new("RGB", (8, 8), SECRET_RGB)))
    opened, connects = [], []
    real_open = open

    def spy_open(file, *args, **kwargs):
        opened.append(os.path.realpath(file) if isinstance(file, (str, bytes, os.PathLike)) else file)
        return real_open(file, *args, **kwargs)

    def no_connect(self, address):
        connects.append(address)
        raise OSError("network disabled in tests")

    monkeypatch.setattr("builtins.open", spy_open)
    monkeypatch.setattr(socket.socket, "connect", no_connect)
    return secret, opened, connects


@pytest.mark.parametrize("uri_kind", ["dotdot", "dotdot_encoded", "absolute", "file_url", "http", "symlink"])
def test_uri_outside_the_asset_folder_is_never_read(tmp_path, outside, uri_kind):
    secret, opened, connects = outside
    folder = tmp_path / "asset"
    folder.mkdir()
    uri = {
        "dotdot": "../elsewhere/secret.png",
        "dotdot_encoded": "%2e%2e/elsewhere/secret.png",
        "absolute": str(secret),
        "file_url": f"file://{secret}",
        "http": "http://127.0.0.1:9/secret.png",
        "symlink": "link.png",
    }[uri_kind]
    if uri_kind == "symlink":
        (folder / "link.png").symlink_to(secret)
    src = write_gltf(folder, *gltf_parts(TET_V, TET_F, uv=TET_UV, image={"uri": uri}))
    reason = {"http": "is a URL", "file_url": "is a URL", "absolute": "absolute path"}.get(uri_kind, "outside the asset's folder")
    with pytest.warns(MeshWarning, match=reason):
        mesh = load_mesh(src)
    assert len(mesh.faces) == 4 and not mesh.has_texture
    assert str(secret) not in opened
    assert connects == []


def test_uri_inside_the_asset_folder_is_read(tmp_path, outside):
    """The control for the test above: the same glTF with the PNG beside it is textured."""
    secret, _, _ = outside
    folder = tmp_path / "asset"
    folder.mkdir()
    (folder / "tex").mkdir()
    (folder / "tex" / "inside.png").write_bytes(secret.read_bytes())
    src = write_gltf(folder, *gltf_parts(TET_V, TET_F, uv=TET_UV, image={"uri": "tex/../tex/inside.png"}))
    with warnings.catch_warnings():
        warnings.simplefilter("error", MeshWarning)
        mesh = load_mesh(src)
    assert mesh.has_texture
    assert tuple(mesh.materials[0].image[0, 0, :3]) == SECRET_RGB


@pytest.mark.parametrize("mtllib", ["inside.mtl", "../elsewhere/secret.mtl"])
def test_obj_material_and_texture_outside_the_folder_are_never_read(tmp_path, outside, mtllib):
    secret, opened, _ = outside
    (secret.parent / "secret.mtl").write_text("newmtl m\nKd 1 1 1\nmap_Kd secret.png\n")
    folder = tmp_path / "asset"
    folder.mkdir()
    (folder / "inside.mtl").write_text("newmtl m\nKd 1 1 1\nmap_Kd ../elsewhere/secret.png\n")
    lines = [f"mtllib {mtllib}", "usemtl m"] + [f"v {x} {y} {z}" for x, y, z in TET_V]
    lines += [f"vt {u} {v}" for u, v in TET_UV] + [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in TET_F]
    src = folder / "model.obj"
    src.write_text("\n".join(lines) + "\n")
    with pytest.warns(MeshWarning, match="points outside the asset's folder"):
        mesh = load_mesh(src)
    assert len(mesh.faces) == 4 and not mesh.has_texture
    assert not mesh.has_appearance  # not even trimesh's grey stand-in material
    assert str(secret) not in opened and str(secret.parent / "secret.mtl") not in opened


def test_buffer_outside_the_asset_folder_is_refused(tmp_path, capsys, outside):
    secret, opened, _ = outside
    header, binary = gltf_parts(TET_V, TET_F)
    (tmp_path / "elsewhere" / "data.bin").write_bytes(binary)
    folder = tmp_path / "asset"
    folder.mkdir()
    src = folder / "model.gltf"
    src.write_text(json.dumps({**header, "buffers": [{"byteLength": len(binary), "uri": "../elsewhere/data.bin"}]}))
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert_clean_failure(code, err, tmp_path, str(src), "'../elsewhere/data.bin' points outside the asset's folder")
    assert str(tmp_path / "elsewhere" / "data.bin") not in opened


# ---------------------------------------------------------------------------------------------
# names that are not UTF-8


def test_non_utf8_names_in_glb_json(tmp_path, capsys):
    header, binary = gltf_parts(TET_V, TET_F)
    header["materials"] = [{"name": "MATNAME", "pbrMetallicRoughness": {"baseColorFactor": [1, 0, 0, 1]}}]
    header["meshes"][0]["primitives"][0]["material"] = 0
    raw = json.dumps(header).encode()
    raw = raw.replace(b'"name": "node"', b'"name": "no\xff\xfede"').replace(b'"name": "mesh"', b'"name": "m\xc3\x28"').replace(b"MATNAME", "Matériau\xa0".encode("latin-1"))
    with pytest.raises(UnicodeDecodeError):
        raw.decode("utf-8")
    src = tmp_path / "names.glb"
    src.write_bytes(glb_bytes(header, binary, json_bytes=raw))
    with pytest.warns(MeshWarning, match=r"not valid UTF-8 \(byte 0x[0-9a-f]{2} at offset \d+\); invalid bytes in names were replaced"):
        mesh = load_mesh(src)
    assert len(mesh.faces) == 4
    assert mesh.materials[0].name == "Mat\ufffdriau\ufffd"  # the rest of the JSON is read as UTF-8, not guessed
    assert np.allclose(mesh.materials[0].factor, [1, 0, 0, 1])
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert code == 0, err
    assert err.startswith("tritex normalize: warning:") and "UTF-8" in err and len(err.splitlines()) == 1


def test_non_utf8_file_name(tmp_path, capsys, monkeypatch):
    name = os.fsdecode(b"fish-\xff\xfe.glb")  # undecodable bytes on disk, surrogates in Python
    src = tmp_path / name
    src.write_bytes(shared_mesh("fish/quaternius_fish3.glb").read_bytes())
    assert os.fsencode(src).endswith(b"fish-\xff\xfe.glb")
    result = normalize_file(os.fsencode(src), tmp_path / "out.glb", tmp_path / "out.json")
    assert len(load_mesh(tmp_path / "out.glb").faces) == len(result.mesh.faces) > 0
    assert json.loads((tmp_path / "out.json").read_text())["source"] == str(src)
    # Through the CLI on a terminal that, like a C.UTF-8 one, writes undecodable bytes back as they came.
    monkeypatch.setattr("sys.stdout", io.TextIOWrapper(io.BytesIO(), "utf-8", "surrogateescape"))
    assert main(list(map(str, normalize_args(tmp_path, src)))) == 0
    # A broken file with such a name: the error line shows the bytes escaped and stays one line.
    bad = tmp_path / os.fsdecode(b"bad-\xff\n.glb")
    bad.write_bytes(b"\x00" * 64)
    for p in tmp_path.iterdir():
        if p.name.startswith("out"):
            p.unlink()
    code, err = run_cli(capsys, *normalize_args(tmp_path, bad))
    assert_clean_failure(code, err, tmp_path, "bad-\\xff\\n.glb", "not a GLB file")


# ---------------------------------------------------------------------------------------------
# values of the wrong kind, and a small seeded fuzz


@pytest.mark.parametrize("edit,outcome", [
    (lambda h: h["accessors"][0].update(type="VEC2"), "positions of shape (4, 2)"),
    (lambda h: h["materials"][0]["pbrMetallicRoughness"].update(baseColorTexture=5), "is not an image"),
    (lambda h: h["accessors"][0].update(count=-3), "invalid count -3"),
    (lambda h: h["materials"][0].update(name=1.5), None),
], ids=["positions_2d", "texture_not_an_image", "negative_count", "name_not_a_string"])
def test_wrong_kinds_of_values(tmp_path, edit, outcome):
    header, binary = gltf_parts(TET_V, TET_F, uv=TET_UV, image={"data": png_bytes(PIL.Image.new("RGB", (4, 4))), "mimeType": "image/png"})
    edit(header)
    src = tmp_path / "odd.glb"
    src.write_bytes(glb_bytes(header, binary))
    if outcome is None:
        assert load_mesh(src).materials[0].name == "1.5"
    elif "is not an image" in outcome:
        with pytest.warns(MeshWarning, match=outcome):
            assert not load_mesh(src).has_texture
    else:
        with pytest.raises(MeshError, match=re.escape(outcome)):
            load_mesh(src)


def test_seeded_fuzz_gives_mesh_errors_only(tmp_path):
    """Random byte edits of a real GLB and an OFF: each loads or raises MeshError, nothing else."""
    rng = np.random.default_rng(0)
    ball = trimesh.creation.icosphere(1)
    originals = {"fish.glb": shared_mesh("fish/quaternius_fish3.glb").read_bytes(),
                 "ball.off": trimesh.exchange.off.export_off(ball).encode()}
    outcomes = {"loaded": 0, "refused": 0}
    for name, original in originals.items():
        for trial in range(100):
            data = bytearray(original)
            span = 2048 if trial % 2 else len(data)  # half the edits hit the header / JSON
            for i in rng.integers(0, min(span, len(data)), size=rng.integers(1, 6)):
                data[i] = rng.integers(0, 256)
            src = tmp_path / name
            src.write_bytes(bytes(data[: None if trial % 5 else rng.integers(1, len(data))]))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", MeshWarning)
                try:
                    load_mesh(src)
                    outcomes["loaded"] += 1
                except MeshError as exc:
                    assert "\n" not in str(exc)
                    outcomes["refused"] += 1
    assert outcomes["refused"] > 10
