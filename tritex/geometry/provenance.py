"""Where a GLB came from: a record in its glTF `asset.extras`, written by every stage that writes one.

The record says which stage wrote the file, which colour method made it (transfers), from which
source, and a hash of the settings that shaped it. `evaluate-pair` and `tritex run` read it back, so
a file scored or handed out under a method's name is one that method made, whatever the config
says now. Records hold no times or absolute paths: the same inputs give the same bytes.

Standard library only.
"""

from __future__ import annotations

import hashlib
import json
import struct

from tritex import __version__
from tritex.runtime.errors import MeshError
from tritex.geometry.gltf_header import read_header

KEY = "tritex"
_GLB_MAGIC, _JSON_CHUNK = b"glTF", b"JSON"


def settings_hash(settings: dict) -> str:
    """16 hex digits of the canonical JSON of `settings` (sorted keys, tuples as lists)."""
    blob = json.dumps(settings, sort_keys=True, default=list, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def make_record(stage: str, source: str, settings: dict, method: str | None = None) -> dict:
    """The record of one written GLB: `stage` (the subcommand), `method` (the colour field of a
    transfer, else None), `source` (the texture source of a transfer, else the input file's name)."""
    return {"stage": stage, "method": method, "source": source, "settings_hash": settings_hash(settings),
            "version": __version__}


def stamped(glb: bytes, record: dict) -> bytes:
    """`glb` with `record` under `asset.extras.tritex`; other extras and every other chunk are kept."""
    if len(glb) < 20 or glb[:4] != _GLB_MAGIC or glb[16:20] != _JSON_CHUNK:
        raise ValueError("not a GLB with a leading JSON chunk")
    version = struct.unpack("<I", glb[4:8])[0]
    json_length = struct.unpack("<I", glb[12:16])[0]
    tree = json.loads(glb[20 : 20 + json_length])
    asset = tree.setdefault("asset", {"version": "2.0"})
    extras = asset.get("extras")
    asset["extras"] = (extras if isinstance(extras, dict) else {}) | {KEY: record}
    text = json.dumps(tree, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)  # chunks are 4-byte aligned; JSON pads with spaces
    rest = glb[20 + json_length :]
    total = 12 + 8 + len(text) + len(rest)
    return _GLB_MAGIC + struct.pack("<II", version, total) + struct.pack("<I", len(text)) + _JSON_CHUNK + text + rest


def read_record(path) -> dict | None:
    """The tritex record of a .glb/.gltf file, or None when it has none (another tool's file)."""
    asset = read_header(path).get("asset")
    extras = asset.get("extras") if isinstance(asset, dict) else None
    record = extras.get(KEY) if isinstance(extras, dict) else None
    return record if isinstance(record, dict) else None


def check_transfer(path, method: str, source: str) -> dict:
    """The record of a transferred GLB if `method` made it from `source`; else a one-line MeshError
    naming the file, what its record says and what was expected. A file is never scored or handed
    out under a method that did not make it."""
    record = read_record(path)
    if record is None or record.get("stage") != "transfer":
        raise MeshError(path, f"no tritex transfer record in its asset.extras, so it cannot stand for {method!r} "
                              f"from {source!r}; rerun its transfer")
    made = (record.get("method"), record.get("source"))
    if made != (method, source):
        raise MeshError(path, f"made by method {made[0]!r} from source {made[1]!r} (its record), but the config "
                              f"expects method {method!r} from source {source!r}; rerun its transfer")
    return record
