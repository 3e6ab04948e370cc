"""Small hostile files that would cost gigabytes, or hours, to load: refused from what they claim, time and peak memory.

Run: .venv/bin/python benchmarks/bench_hostile.py [--instances 100000] [--side 8192] [--zip-gb 3]
Each file is run as the tritex (or Snakemake) command a user would run on it, with the default
limits, in a fresh interpreter (`measurement.measure_command`: wall seconds with interpreter start and
imports, and the process's peak RSS), and must be refused (exit 2, no output written). The goal
(issues 12 and 21): refused in under 5 s at under 500 MB; the `goal` column says whether it was.
  - "8 images, one PNG": 8 materials whose images all name one side x side PNG beside the GLB
    (flat 1-bit, KBs on disk); limits.max_texture_pixels.
  - "instances": one 12-face box shown by N nodes (1.2M faces at N = 100,000); limits.max_faces,
    from node and accessor counts.
  - "GLB length covers only its JSON": three side x side lossless WebP textures in a BIN chunk past
    the length the 12-byte header declares (before issue 21: 13.8 s, 4.0 GB); refused for the
    length, so the texture cap sees them.
  - "3 accessors of 40M VEC3 without data", "a sparse POSITION of 40M": 1-2 KB GLBs whose
    accessors no byte holds (before: 8.7 GB); their sums against limits.max_file_mb and the
    vertices a capped mesh can use.
  - "YAML alias bomb": a config.yaml whose model.unet_channels nests aliases to 387M values,
    under `snakemake -n` (before: still running after 120 s, at 4.3 GB).
  - "list bomb", "zip bomb", "512 channels": checkpoints under `tritex transfer` (before: 79 s and
    4.9 GB; 17 s and 3.2 GB; 1.6 GB).
  - "HDF5 declares 100M x 3" and "HDF5 external storage": feature files under `tritex triplane`
    (before: 1.5 GB; the other file read as features).
  - "50,000 loose triangles under fmap": `tritex run` refuses the target before preparing it
    (before: 156 s, then an error naming no file).
Round 3 (issue 31), table `round3`: each case must leave the files it names untouched (a link's
target outside the run folder, the input, a user's JSON, a .gltf's buffer) and be refused, or, for a
chunk, redo or fail exactly the item that was replaced or killed its process and keep the other.
For comparison, the same box shown by --within nodes (960k faces at 80,000, under the caps) is
loaded and written as the normalized GLB. Expected time: about 2 minutes in all (the zip bomb
takes half a minute to write).
"""

from __future__ import annotations

import argparse
import io
import json
import struct
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchenv  # noqa: E402
import measurement  # noqa: E402
import reporting  # noqa: E402


def write_glb(path: Path, header: dict, binary: bytes) -> Path:
    js = json.dumps(header, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    binary += b"\0" * (-len(binary) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(binary), 0x004E4942) + binary
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
    return path


def box_parts(materials: int) -> tuple[dict, bytes]:
    """Header and buffer of one 12-face box with UVs, one primitive per material."""
    import numpy as np
    import trimesh

    box = trimesh.creation.box()
    pos = np.asarray(box.vertices, np.float32)
    uv = (pos[:, :2] + 0.5).astype(np.float32)
    idx = np.asarray(box.faces, np.uint32).reshape(-1)
    binary = pos.tobytes() + uv.tobytes() + idx.tobytes()
    header = {
        "asset": {"version": "2.0"}, "scene": 0, "buffers": [{"byteLength": len(binary)}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": pos.nbytes},
                        {"buffer": 0, "byteOffset": pos.nbytes, "byteLength": uv.nbytes},
                        {"buffer": 0, "byteOffset": pos.nbytes + uv.nbytes, "byteLength": idx.nbytes}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "type": "VEC3", "count": len(pos),
                       "min": pos.min(0).tolist(), "max": pos.max(0).tolist()},
                      {"bufferView": 1, "componentType": 5126, "type": "VEC2", "count": len(uv)},
                      {"bufferView": 2, "componentType": 5125, "type": "SCALAR", "count": len(idx)}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2, "material": k}
                                   for k in range(materials)]}],
        "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": k}}} for k in range(materials)],
    }
    return header, binary


def many_images_of_one_png(folder: Path, side: int, images: int = 8) -> Path:
    from PIL import Image

    buf = io.BytesIO()
    Image.new("1", (side, side), 1).save(buf, "PNG")
    (folder / "big.png").write_bytes(buf.getvalue())
    header, binary = box_parts(images)
    header |= {"textures": [{"source": k} for k in range(images)], "images": [{"uri": "big.png"}] * images,
               "nodes": [{"mesh": 0}], "scenes": [{"nodes": [0]}]}
    return write_glb(folder / "images.glb", header, binary)


def many_instances(folder: Path, instances: int, name: str = "instances.glb") -> Path:
    header, binary = box_parts(1)
    header["materials"] = [{"pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.2, 0.2, 1]}}]
    header["nodes"] = [{"mesh": 0, "translation": [2 * (i % 1000), 2 * (i // 1000), 0]} for i in range(instances)]
    header["scenes"] = [{"nodes": list(range(instances))}]
    return write_glb(folder / name, header, binary)


def patch_length(path: Path, length: int) -> Path:
    data = bytearray(path.read_bytes())
    struct.pack_into("<I", data, 8, length)
    path.write_bytes(bytes(data))
    return path


def length_covers_json(folder: Path, side: int, images: int = 3) -> Path:
    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (side, side), (200, 30, 30)).save(buf, "WEBP", lossless=True)
    header, binary = box_parts(images)
    header["bufferViews"].append({"buffer": 0, "byteOffset": len(binary), "byteLength": len(buf.getvalue())})
    binary += buf.getvalue()
    header["buffers"] = [{"byteLength": len(binary)}]
    header |= {"textures": [{"source": k} for k in range(images)], "nodes": [{"mesh": 0}], "scenes": [{"nodes": [0]}],
               "images": [{"bufferView": 3, "mimeType": "image/webp"}] * images}
    path = write_glb(folder / "short.glb", header, binary)
    json_end = 20 + struct.unpack_from("<I", path.read_bytes(), 12)[0]
    return patch_length(path, json_end)


def accessors_without_data(folder: Path, sparse: bool, count: int = 40_000_000) -> Path:
    header, binary = box_parts(1)
    header |= {"nodes": [{"mesh": 0}], "scenes": [{"nodes": [0]}]}
    header["materials"] = [{"pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.2, 0.2, 1]}}]
    accessor = {"componentType": 5126, "type": "VEC3", "count": count}
    if sparse:
        accessor["sparse"] = {"count": 1, "indices": {"bufferView": 2, "componentType": 5125}, "values": {"bufferView": 0}}
    for _ in range(1 if sparse else 3):
        header["accessors"].append(dict(accessor))
        header["meshes"][0]["primitives"].append({"attributes": {"POSITION": len(header["accessors"]) - 1}, "indices": 2})
    return write_glb(folder / ("sparse.glb" if sparse else "accessors.glb"), header, binary)


def alias_bomb(folder: Path, source: Path, levels: int = 9, width: int = 9) -> Path:
    rows = ["    - &a0 [" + ", ".join(["1"] * width) + "]"]
    rows += [f"    - &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]" for i in range(1, levels)]
    path = folder / "config.yaml"
    path.write_text(f"categories:\n  c: {{sources: {{s: {source}}}}}\nmodel:\n  unet_channels:\n" + "\n".join(rows) + "\n")
    return path


def checkpoint(path: Path, **content) -> Path:
    import torch

    from tritex.model.checkpoint import CHECKPOINT_FORMAT

    torch.save({"format": CHECKPOINT_FORMAT, **content}, path)
    return path


def list_bomb_checkpoint(folder: Path, levels: int = 40) -> Path:
    value = "geometric"
    for _ in range(levels):
        value = [value, value]
    return checkpoint(folder / "listbomb.pt", features={"backend": value})


def zip_bomb_checkpoint(folder: Path, gigabytes: float) -> Path:
    """A torch archive with one more record: `gigabytes` of zeros, deflated (about 1 MB a GB)."""
    import zipfile

    path = checkpoint(folder / "zipbomb.pt")
    with zipfile.ZipFile(path) as archive:
        records = {r.filename: archive.read(r) for r in archive.infolist()}
    chunk = bytes(64 << 20)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as archive:
        for name, data in records.items():
            archive.writestr(name, data)
        with archive.open(next(iter(records)).split("/")[0] + "/data/0", "w", force_zip64=True) as record:
            for _ in range(int(gigabytes * 2**30) // len(chunk)):
                record.write(chunk)
    return path


def wide_model_checkpoint(folder: Path) -> Path:
    """A checkpoint of a few KB whose model_config asks for 512 channels; its state holds none of them."""
    import numpy as np

    return checkpoint(
        folder / "wide.pt", train_config={"resolution": 64, "pe_frequencies": 4}, model_state={},
        model_config={"in_channels": 48, "channels": 512, "unet_channels": [512, 1024], "groups": 8, "mlp_hidden": 512},
        pca={"mean": np.zeros(16), "components": np.eye(16), "explained_variance": np.ones(16)},
        nn={"features": np.zeros((1, 16), np.float32), "colors": np.zeros((1, 3), np.float32), "points": np.zeros((1, 3), np.float32)})


def feature_file(folder: Path, name: str, vertices) -> Path:
    """A feature file of one triangle whose `vertices` dataset is made by `vertices(file)`."""
    import h5py
    import numpy as np

    path = folder / f"{name}.h5"
    with h5py.File(path, "w") as f:
        vertices(f)
        f.create_dataset("features", data=np.zeros((3, 16), np.float16))
        f.create_dataset("faces", data=np.array([[0, 1, 2]], np.int32))
        f.attrs.update({"backend": "geometric", "views": 0, "config_hash": "0"})
    return path


def loose_triangles(folder: Path, count: int) -> Path:
    import numpy as np
    import trimesh

    rng = np.random.default_rng(0)
    corners = rng.uniform(-1, 1, (count, 1, 3)) + rng.normal(0, 0.01, (count, 3, 3))
    path = folder / "soup.glb"
    trimesh.Trimesh(corners.reshape(-1, 3), np.arange(3 * count).reshape(-1, 3), process=False).export(path)
    return path


def hostile_cases(folder: Path, a) -> dict:
    """name -> (the hostile file, the module whose main() is run on it, its arguments); each file in a folder
    of its own (with what it references), outputs into folder/out."""
    out = folder / "out"
    box = many_instances(folder, 1, "box.glb")
    normalize = lambda src: ("tritex.cli", ["normalize", src, out / "out.glb", "--transform", out / "out.json"])  # noqa: E731
    transfer = lambda ckpt: ("tritex.cli", ["transfer", ckpt, box, out / "out.glb"])  # noqa: E731
    triplane = lambda h5: ("tritex.cli", ["triplane", h5, out / "out.h5"])  # noqa: E731
    snakemake = lambda cfg: ("snakemake.cli", ["--snakefile", benchenv.REPO / "Snakefile", "--directory", cfg.parent,  # noqa: E731
                                               "--configfile", cfg, "-n", "--cores", "1"])
    fmap_run = lambda src: ("tritex.cli", ["run", "--source", box, "--target", src, "--out", out / "run", "--method", "fmap"])  # noqa: E731
    secret = folder / "secret.txt"
    secret.write_bytes(b"root:x:0:0:root:/root:/bin/bash\n" * 4)
    cases = {
        f"8 images, one {a.side}x{a.side} PNG": (lambda d: many_images_of_one_png(d, a.side), normalize),
        f"{a.instances:,} instances of a 12-face box": (lambda d: many_instances(d, a.instances), normalize),
        f"GLB length covers only its JSON (3 {a.side}x{a.side} WebP after it)": (lambda d: length_covers_json(d, a.side), normalize),
        "3 accessors of 40M VEC3 without data": (lambda d: accessors_without_data(d, sparse=False), normalize),
        "a sparse POSITION of 40M VEC3": (lambda d: accessors_without_data(d, sparse=True), normalize),
        "YAML alias bomb (387M values), snakemake -n": (lambda d: alias_bomb(d, box), snakemake),
        "checkpoint: list bomb in features.backend": (list_bomb_checkpoint, transfer),
        f"checkpoint: zip bomb ({a.zip_gb:g} GB of zeros deflated)": (lambda d: zip_bomb_checkpoint(d, a.zip_gb), transfer),
        "checkpoint: model_config of 512 channels": (wide_model_checkpoint, transfer),
        "HDF5: vertices declare 100M x 3, chunked, none written": (
            lambda d: feature_file(d, "undeclared", lambda f: f.create_dataset("vertices", shape=(100_000_000, 3), dtype="f4",
                                                                               chunks=(4096, 3))), triplane),
        "HDF5: vertices in external storage (another file)": (
            lambda d: feature_file(d, "external", lambda f: f.create_dataset("vertices", shape=(3, 3), dtype="f4",
                                                                             external=[(str(secret), 0, 36)])), triplane),
        f"{a.loose:,} loose triangles under fmap, tritex run": (lambda d: loose_triangles(d, a.loose), fmap_run),
    }
    made = {}
    for i, (name, (write, command)) in enumerate(cases.items()):
        (folder / f"case{i}").mkdir()
        src = write(folder / f"case{i}")
        made[name] = (src, *command(src))
    return made


def problem(output: str, src: Path, limit: int = 90) -> str:
    """The refusal's problem: what follows the file's name on the line that names it, cut at a word."""
    line = next((line for line in output.splitlines() if f"{src}: " in line), "")
    text = line.split(f"{src}: ", 1)[-1]
    return text if len(text) <= limit else text[:limit].rsplit(" ", 1)[0] + " ..."


def size_kb(src: Path) -> float:
    """KB on disk of the file's folder: the file and what it references."""
    return sum(f.stat().st_size for f in src.parent.iterdir() if f.is_file()) / 1024


# Round 3 (issue 31): files in the way of a write, paths Snakemake would misread, JSON side files of the
# wrong shape, and chunk items that died or were replaced. Each case: (make its files in a folder) ->
# (module, argv, the files outside the command's outputs that must not change, what must hold after).
VICTIM = b"a file of the user's, outside the run's folder\n"


def victim(folder: Path) -> Path:
    path = folder / "victim.txt"
    path.write_bytes(VICTIM)
    return path


def forged_result(folder: Path, box: Path) -> Path:
    """The box stamped as a transfer's result (what a user could put in place of one)."""
    from tritex.geometry.provenance import make_record, stamped

    path = folder / "result.glb"
    path.write_bytes(stamped(box.read_bytes(), make_record("transfer", "box", {}, method="nn")))
    return path


def chunk_items(folder: Path, box: Path, count: int = 2) -> list[dict]:
    """`count` normalize items of a chunk, each on its own copy of the box."""
    items = []
    for k in range(count):
        mesh = folder / f"t{k}.glb"
        mesh.write_bytes(box.read_bytes())
        out = folder / "results" / "normalized"
        items.append({"name": f"t{k}", "target": f"t{k}", "inputs": [str(mesh)],
                      "outputs": [str(out / f"t{k}.glb"), str(out / f"t{k}.json")],
                      "argv": ["normalize", str(mesh), str(out / f"t{k}.glb"), "--transform", str(out / f"t{k}.json")]})
    return items


def batch_argv(folder: Path, items: list[dict]) -> list:
    return ["batch", "normalize", folder / "results" / "manifest.json", "--items", json.dumps(items),
            "--stamps", folder / "results" / "stamps", "--code-version", "bench"]


def manifest_statuses(folder: Path) -> dict:
    return {i["name"]: i["status"] for i in json.loads((folder / "results" / "manifest.json").read_text())["items"]}


def chunk_killed(folder: Path, box: Path):
    """A chunk restarted after its first item killed the process (the running marker that run left)."""
    from tritex.cli import main
    from tritex.runtime.batch import item_key, run_chunk

    items = chunk_items(folder, box)
    run_chunk(main, "normalize", items, folder / "results" / "first.json", folder / "results" / "stamps", "bench")
    first = items[0]
    for path in first["outputs"] + [str(folder / "results" / "stamps" / "t0.json")]:
        Path(path).unlink()
    (folder / "results" / "stamps" / "t0.running").write_text(json.dumps({"key": item_key(first, "bench", {})}))
    expect = lambda: manifest_statuses(folder) == {"t0": "failed", "t1": "kept"}  # noqa: E731
    return "tritex.cli", batch_argv(folder, items), [], expect, "t0 failed as a kill, t1 kept"


def chunk_foreign(folder: Path, box: Path):
    """A chunk rerun after a forged 12-face result was put in place of its first item's output."""
    from tritex.cli import main
    from tritex.runtime.batch import run_chunk

    items = chunk_items(folder, box)
    run_chunk(main, "normalize", items, folder / "results" / "first.json", folder / "results" / "stamps", "bench")
    made = Path(items[0]["outputs"][0])
    forged = forged_result(folder, box).read_bytes()
    made.write_bytes(forged)
    expect = lambda: manifest_statuses(folder) == {"t0": "done", "t1": "kept"} and made.read_bytes() != forged  # noqa: E731
    return "tritex.cli", batch_argv(folder, items), [], expect, "t0 redone, t1 kept"


def linked(folder: Path, at: Path) -> Path:
    """A symbolic link at `at` to a victim file outside its run folder."""
    target = victim(folder)
    at.parent.mkdir(parents=True, exist_ok=True)
    at.symlink_to(target)
    return target


def run_argv(box: Path, target: Path, out: Path) -> list:
    return ["run", "--source", box, "--target", target, "--out", out, "--method", "nn"]


def round3_cases(box: Path) -> dict:
    """name -> a function of (its folder) returning (module, argv, the files that must not change, a check of what the
    command made (None: it must refuse), and what is expected: words of the refusal, or what the check says)."""

    def lock_link(d):
        return "tritex.cli", run_argv(box, box, d / "out"), [linked(d, d / "out" / ".tritex-run.lock")], None, "symbolic link"

    def log_link(d):
        return ("tritex.cli", run_argv(box, box, d / "out"), [linked(d, d / "out" / "results" / "logs" / "tritex-run.log")],
                None, "symbolic link")

    def onto_input(d):
        src = d / "in.glb"
        src.write_bytes(box.read_bytes())
        return "tritex.cli", ["normalize", src, src, "--transform", d / "t.json"], [src], None, "never replaces a file it reads"

    def transform_onto_input(d):
        src = d / "in.glb"
        src.write_bytes(box.read_bytes())
        return "tritex.cli", ["normalize", src, d / "out.glb", "--transform", src], [src], None, "never replaces a file it reads"

    def foreign_json(d):
        src, notes = d / "in.glb", d / "notes.json"
        src.write_bytes(box.read_bytes())
        notes.write_text('{"my": "notes"}\n')
        return "tritex.cli", ["normalize", src, d / "notes.glb"], [src, notes], None, "not a normalization transform"

    def buffer_json(d):
        import trimesh

        mesh = trimesh.load(box, force="mesh")
        files = mesh.export(file_type="gltf")
        header = json.loads(files["model.gltf"])
        for name, data in files.items():
            (d / name).write_bytes(data)
        (d / header["buffers"][0]["uri"]).rename(d / "buf.json")
        header["buffers"][0]["uri"] = "buf.json"
        (d / "in.gltf").write_text(json.dumps(header))
        return "tritex.cli", ["normalize", d / "in.gltf", d / "buf.glb"], [d / "buf.json"], None, "a file the input"

    def braces_target(d):
        target = d / "fish{1}.glb"
        target.write_bytes(box.read_bytes())
        return "tritex.cli", run_argv(box, target, d / "out"), [target], None, "holds '{' or '}'"

    def braces_config(d):
        (d / "meshes").mkdir()
        (d / "meshes" / "{asset}.glb").write_bytes(box.read_bytes())
        cfg = d / "config.yaml"
        cfg.write_text(f"categories:\n  c:\n    sources:\n      s: {box}\n    targets:\n      t1: 'meshes/{{asset}}.glb'\n")
        return ("snakemake.cli", ["--snakefile", benchenv.REPO / "Snakefile", "--directory", d, "--configfile", cfg, "-n",
                                  "--cores", "1"], [], None, "holds '{' or '}'")

    def frame(text):
        def case(d):
            (d / "frame.json").write_text(text)
            return ("tritex.cli", ["evaluate-pair", box, forged_result(d, box), d / "pair.json", "--frame", d / "frame.json",
                                   "--label", "c", "box", "t", "nn", "--size", "32"], [], None, "cannot read transform")
        return case

    return {
        "symlink at DIR/.tritex-run.lock (tritex run)": lock_link,
        "symlink at DIR/results/logs/tritex-run.log (tritex run)": log_link,
        "normalize in.glb in.glb": onto_input,
        "normalize --transform in.glb": transform_onto_input,
        "normalize's implicit JSON onto a user's notes.json": foreign_json,
        "normalize into buf.glb of a .gltf whose buffer is buf.json": buffer_json,
        "tritex run --target 'fish{1}.glb'": braces_target,
        "config path meshes/{asset}.glb, snakemake -n": braces_config,
        "--frame holding a JSON list (evaluate-pair)": frame("[1, 2, 3]"),
        "--frame nested 100,000 deep": frame("[" * 100_000 + "]" * 100_000),
        "--frame holding a 5,000-digit number": frame('{"to_normalized": ' + "7" * 5000 + "}"),
        "chunk restarted after an item killed its process": lambda d: chunk_killed(d, box),
        "chunk rerun with a forged result in place of an output": lambda d: chunk_foreign(d, box),
    }


def fingerprint(paths) -> list:
    return [(p.read_bytes(), p.stat().st_mtime_ns) for p in paths]


def round3_rows(folder: Path, threads: int) -> list[dict]:
    """Each round-3 case, run as its command in a fresh interpreter: time, peak memory, and that it held."""
    box = many_instances(folder, 1, "box3.glb")
    rows = []
    for i, (name, make) in enumerate(round3_cases(box).items()):
        case = folder / f"round3_{i}"
        case.mkdir()
        module, argv, guarded, check, expected = make(case)
        before = fingerprint(guarded)
        m = measurement.measure_command(module, argv, threads=threads, cwd=case, check=False)
        output = m["stdout"] + m["stderr"]
        refused = m["rc"] in (1, 2) and expected in output
        held = fingerprint(guarded) == before and (refused if check is None else m["rc"] == 0 and check())
        if not held:
            sys.exit(f"{name}: expected {expected} with {[str(p) for p in guarded]} untouched, got exit {m['rc']}:\n{output[-2000:]}")
        output = output.replace(f"{case}/", "DIR/").replace(str(box), "box.glb")
        lines = output.splitlines()
        error = next((line.split(": error: ", 1)[-1] for line in lines if ": error: " in line), None)
        error = error or next((line for line in lines if line.startswith("config.yaml: ")), lines[-1] if lines else "")
        outcome = expected if check else "refused: " + error
        rows.append({"case": name, "seconds": m["seconds"], "peak_rss_mb": m["peak_rss_mb"],
                     "goal": "met" if m["seconds"] < 5 and m["peak_rss_mb"] < 500 else "missed",
                     "outcome": outcome if len(outcome) <= 110 else outcome[:110].rsplit(" ", 1)[0] + " ..."})
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--instances", type=int, default=100_000)
    p.add_argument("--side", type=int, default=8192)
    p.add_argument("--zip-gb", type=float, default=3.0, help="GB of zeros in the zip bomb checkpoint")
    p.add_argument("--loose", type=int, default=50_000, help="triangles of the loose-triangle target")
    p.add_argument("--within", type=int, default=80_000, help="instances of the loaded comparison file (0: skip it)")
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "out").mkdir()
        for name, (src, module, argv) in hostile_cases(folder, a).items():
            before, size = src.read_bytes(), size_kb(src)
            m = measurement.measure_command(module, argv, threads=a.threads, check=False)
            written = list((folder / "out").iterdir())
            if m["rc"] not in (1, 2) or written or src.read_bytes() != before:
                sys.exit(f"{name}: expected a refusal (no output, input untouched), got exit {m['rc']}, wrote {written}:\n"
                         f"{m['stderr'][-2000:]}")
            rows.append({"file": name, "size_kb": size, "seconds": m["seconds"], "peak_rss_mb": m["peak_rss_mb"],
                         "goal": "met" if m["seconds"] < 5 and m["peak_rss_mb"] < 500 else "missed",
                         "outcome": "refused: " + problem(m["stdout"] + m["stderr"], src)})
        if a.within:
            src = many_instances(folder, a.within)
            argv = ["normalize", str(src), str(folder / "out.glb"), "--transform", str(folder / "out.json")]
            m = measurement.measure_command("tritex.cli", argv, threads=a.threads)
            rows.append({"file": f"{a.within:,} instances of a 12-face box (under the caps)", "size_kb": src.stat().st_size / 1024,
                         "seconds": m["seconds"], "peak_rss_mb": m["peak_rss_mb"], "goal": "",
                         "outcome": f"loaded, {(folder / 'out.glb').stat().st_size / 2**20:.0f} MB GLB written"})
        round3 = round3_rows(folder, a.threads)
    reporting.print_report("hostile", [reporting.Table("files", rows), reporting.Table("round3", round3)])


if __name__ == "__main__":
    main()
