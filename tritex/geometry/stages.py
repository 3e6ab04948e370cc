"""The mesh stages: normalize, simplify, augment, each recording the transform it applied.

Transforms are 4x4 matrices acting on column vectors: p_out = T @ [p_in, 1]. Every stage that
changes the frame writes its matrix beside its output, so results map back to the original frame.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from tritex.runtime.atomic import check_destination, json_bytes, write_bytes_atomic, write_files_together
from tritex.runtime.errors import MeshError, WriteError, display_path
from tritex.runtime.json_file import read_json
from tritex.geometry.gltf_header import read_header
from tritex.geometry.mesh import Mesh
from tritex.geometry.mesh_io import glb_bytes, load_mesh, save_glb
from tritex.geometry.provenance import make_record, stamped
from tritex.config.settings import CPU, DEFAULT_SEED, Augment, Limits
from tritex.geometry.cleanup import clean, simplify


def rotation_matrix(degrees_xyz) -> np.ndarray:
    """Rotation about X, then Y, then Z (extrinsic), in degrees, as a 4x4 matrix."""
    ax, ay, az = np.radians(np.asarray(degrees_xyz, dtype=np.float64))
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    out = np.eye(4)
    out[:3, :3] = rz @ ry @ rx
    return out


def apply_transform(points: np.ndarray, transform: np.ndarray) -> np.ndarray:
    return points @ transform[:3, :3].T + transform[:3, 3]


def transformed(mesh: Mesh, transform: np.ndarray) -> Mesh:
    """A copy of `mesh` with its vertices moved by `transform` (faces flipped for reflections)."""
    out = mesh.copy()
    out.vertices = apply_transform(mesh.vertices, transform)
    if np.linalg.det(transform[:3, :3]) < 0:
        out.faces = out.faces[:, ::-1].copy()
    return out


def normalization_transform(vertices: np.ndarray, rotation_deg=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Rotate, centre the bounding box at the origin and scale its longest side to 1."""
    rot = rotation_matrix(rotation_deg)
    rotated = apply_transform(vertices, rot)
    lo, hi = rotated.min(axis=0), rotated.max(axis=0)
    extent = float((hi - lo).max())
    if extent <= 0 or not np.isfinite(extent):
        raise ValueError("mesh has zero extent")
    centre_scale = np.eye(4)
    centre_scale[:3, :3] *= 1.0 / extent
    centre_scale[:3, 3] = -(lo + hi) / 2.0 / extent
    return centre_scale @ rot


@dataclass
class NormalizeResult:
    mesh: Mesh
    transform: np.ndarray  # original frame -> normalized frame


def normalize(path, rotation_deg=(0.0, 0.0, 0.0), require_appearance: bool = False, limits: Limits | None = None) -> NormalizeResult:
    """Load any supported mesh under `limits`, flatten and clean it, and bring it into the normalized frame."""
    mesh = clean(load_mesh(path, limits), path)
    if require_appearance and not mesh.has_appearance:
        raise MeshError(path, "a source mesh needs an appearance (UV texture, base colour or vertex colours); found none")
    try:
        transform = normalization_transform(mesh.vertices, rotation_deg)
    except ValueError as exc:
        raise MeshError(path, str(exc)) from None
    return NormalizeResult(transformed(mesh, transform), transform)


def transform_record(transform: np.ndarray, **extra) -> dict:
    """JSON-ready record of a frame change and its inverse."""
    return {
        "to_normalized": np.asarray(transform).tolist(),
        "to_original": np.linalg.inv(transform).tolist(),
        **extra,
    }


def read_transform(path) -> np.ndarray:
    """The 4x4 matrix of an augmentation JSON (`transform`) or a normalization JSON (`to_normalized`)."""
    data = read_json(path, dict, "transform")
    return _matrix(path, data.get("transform", data.get("to_normalized")), "expected a finite 4x4 'transform' matrix")


def read_frame(path) -> np.ndarray:
    """`to_original` of a normalization JSON: normalized frame -> the asset's original frame."""
    data = read_json(path, dict, "normalization transform")
    return _matrix(path, data.get("to_original"), "normalization transform: expected a finite 4x4 'to_original' matrix")


def _matrix(path, value, problem: str) -> np.ndarray:
    """`value` as a finite 4x4 matrix, else a MeshError naming `path` (a string, ragged rows, a nested object)."""
    try:
        matrix = np.asarray(value, np.float64)
    except (ValueError, TypeError):
        raise MeshError(path, problem) from None
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise MeshError(path, problem)
    return matrix


def normalize_file(
    src, out_glb, out_json, rotation_deg=(0.0, 0.0, 0.0), require_appearance=False, limits: Limits | None = None
) -> NormalizeResult:
    """Normalize `src` into `out_glb` and its transform `out_json`, neither replacing a file it reads
    nor a JSON it did not write (`check_normalize_outputs`)."""
    check_normalize_outputs(src, out_glb, out_json)  # before the work: a refusal costs no load
    result = normalize(src, rotation_deg, require_appearance, limits)
    record = transform_record(result.transform, source=os.fsdecode(src), rotation_deg=list(map(float, rotation_deg)))
    settings = {"rotation_deg": record["rotation_deg"], "require_appearance": require_appearance,
                "limits": dataclasses.asdict(limits or Limits())}
    glb = glb_bytes(result.mesh, make_record("normalize", Path(os.fsdecode(src)).name, settings))
    fresh = [] if os.path.lexists(out_json) else [out_json]  # a JSON put there meanwhile is not ours either
    write_files_together([(out_glb, glb), (out_json, json_bytes(record))], fresh=fresh)
    return result


def files_read(src) -> list[Path]:
    """`src` and the files beside it that its glTF JSON names (buffers, images), as the loader finds them."""
    src = Path(os.fsdecode(src))
    header = read_header(src)
    entries = [entry for key in ("buffers", "images") if isinstance(header.get(key), list) for entry in header[key]]
    uris = [entry.get("uri") for entry in entries if isinstance(entry, dict)]
    names = {n for uri in uris if isinstance(uri, str) and not uri.startswith("data:") for n in (uri, unquote(uri))}
    return [src, *(src.parent / name for name in sorted(names))]


def is_normalization_record(path) -> bool:
    """Whether `path` holds a transform JSON tritex writes: an object with `to_normalized` and `to_original`."""
    try:
        record = read_json(path, dict, "normalization transform")
    except MeshError:
        return False
    return "to_normalized" in record and "to_original" in record


def check_normalize_outputs(src, out_glb, out_json) -> None:
    """Refuse outputs that would replace a file normalize reads (the input, by name, link or hard link, or a
    buffer or image its glTF names) or a JSON that is not a transform tritex wrote: one WriteError naming it."""
    read = files_read(src)
    for out in (Path(os.fsdecode(out_glb)), Path(os.fsdecode(out_json))):
        check_destination(out)
        for used in read:
            same = os.path.realpath(out) == os.path.realpath(used) or (
                os.path.exists(out) and os.path.exists(used) and os.path.samefile(out, used))
            if same:
                what = f"the input mesh {display_path(read[0])}" if used == read[0] else f"a file the input {display_path(read[0])} reads"
                raise WriteError(out, f"it is {what}, and normalize never replaces a file it reads; choose another output")
    if os.path.lexists(out_json) and not is_normalization_record(out_json):
        raise WriteError(out_json, "it exists and is not a normalization transform tritex wrote (a JSON object with "
                                   "to_normalized and to_original), so normalize keeps it; move it away or give --transform")


def simplify_file(src, out_glb, max_faces: int) -> Mesh:
    """`src` decimated to `max_faces`; a mesh already under the budget keeps its bytes, but for its record."""
    mesh = load_mesh(src)
    record = make_record("simplify", Path(src).name, {"faces": max_faces})
    if len(mesh.faces) <= max_faces and Path(src).suffix.lower() == ".glb":
        write_bytes_atomic(out_glb, stamped(Path(src).read_bytes(), record))
        return mesh
    out = simplify(mesh, max_faces) if len(mesh.faces) > max_faces else mesh
    save_glb(out, out_glb, record)
    return out


def augmentation_transform(index: int, cfg: Augment = CPU.augment, seed: int = DEFAULT_SEED) -> np.ndarray:
    """The `index`-th preprocessing augmentation of the `augment` section: a scale in its range and a
    rotation up to ±rotation_deg per axis.

    Seeded by (seed, index) only, so each variant is reproducible on its own (one job per variant).
    """
    rng = np.random.default_rng([seed, index])
    lo, hi = cfg.scale
    scale = rng.uniform(lo, hi, size=3) if cfg.anisotropic else np.full(3, rng.uniform(lo, hi))
    angles = rng.uniform(-cfg.rotation_deg, cfg.rotation_deg, size=3)
    s = np.eye(4)
    s[:3, :3] = np.diag(scale)
    return rotation_matrix(angles) @ s


def augment_file(src, out_glb, out_json, index: int, cfg: Augment = CPU.augment, seed: int = DEFAULT_SEED) -> Mesh:
    mesh = load_mesh(src)
    t = augmentation_transform(index, cfg, seed)
    out = transformed(mesh, t)
    record = {"index": index, "seed": seed, "transform": t.tolist(), "source": str(src)}
    glb = glb_bytes(out, make_record("augment", Path(src).name, {"index": index, "seed": seed, **dataclasses.asdict(cfg)}))
    write_files_together([(out_glb, glb), (out_json, json_bytes(record))])
    return out
