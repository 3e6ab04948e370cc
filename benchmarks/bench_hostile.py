"""Small hostile files that would cost gigabytes to load, refused from their headers: time and peak memory.

Run: .venv/bin/python benchmarks/bench_hostile.py [--instances 100000] [--side 8192]
Two files, each run as `tritex normalize` with the default limits in a fresh interpreter
(`common.measure_command`: wall seconds with interpreter start and imports, and the process's
peak RSS):
  - "8 images, one PNG": a GLB of 8 materials whose 8 images all name one side x side PNG beside
    it (flat 1-bit, so KBs on disk). Before the caps it decoded 8 x side^2 RGBA pixels;
    refused by limits.max_texture_pixels.
  - "instances": a GLB of one 12-face box shown by N nodes (1.2M faces at N = 100,000),
    refused by limits.max_faces from the node and accessor counts, before trimesh builds the
    scene graph.
The issue's goal: refused in under 2 s at under 500 MB. For comparison, the same box shown by
--within nodes (960k faces at 80,000, under the caps) is loaded and written as the normalized GLB.
Expected time: about 30 s in all.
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

import common  # noqa: E402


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


def many_instances(folder: Path, instances: int) -> Path:
    header, binary = box_parts(1)
    header["materials"] = [{"pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.2, 0.2, 1]}}]
    header["nodes"] = [{"mesh": 0, "translation": [2 * (i % 1000), 2 * (i // 1000), 0]} for i in range(instances)]
    header["scenes"] = [{"nodes": list(range(instances))}]
    return write_glb(folder / "instances.glb", header, binary)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--instances", type=int, default=100_000)
    p.add_argument("--side", type=int, default=8192)
    p.add_argument("--within", type=int, default=80_000, help="instances of the loaded comparison file (0: skip it)")
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        cases = {
            f"8 images, one {a.side}x{a.side} PNG": many_images_of_one_png(folder, a.side),
            f"{a.instances:,} instances of a 12-face box": many_instances(folder, a.instances),
        }
        for name, src in cases.items():
            argv = ["normalize", str(src), str(folder / "out.glb"), "--transform", str(folder / "out.json")]
            m = common.measure_command("tritex.cli", argv, threads=a.threads, check=False)
            if m["rc"] != 2 or (folder / "out.glb").exists():
                sys.exit(f"{name}: expected a refusal (exit 2, no output), got exit {m['rc']}:\n{m['stderr'][-2000:]}")
            size = src.stat().st_size + sum(f.stat().st_size for f in folder.glob("*.png"))
            rows.append({"file": name, "size_kb": size / 1024, "seconds": m["seconds"], "in_process_s": m["inner_seconds"],
                         "peak_rss_mb": m["peak_rss_mb"], "outcome": m["stderr"].strip().split(".glb: ", 1)[-1]})
        if a.within:
            src = many_instances(folder, a.within)
            argv = ["normalize", str(src), str(folder / "out.glb"), "--transform", str(folder / "out.json")]
            m = common.measure_command("tritex.cli", argv, threads=a.threads)
            rows.append({"file": f"{a.within:,} instances of a 12-face box (under the caps)", "size_kb": src.stat().st_size / 1024,
                         "seconds": m["seconds"], "in_process_s": m["inner_seconds"], "peak_rss_mb": m["peak_rss_mb"],
                         "outcome": f"loaded, {(folder / 'out.glb').stat().st_size / 2**20:.0f} MB GLB written"})
    print(common.markdown_table(rows, list(rows[0])))


if __name__ == "__main__":
    main()
