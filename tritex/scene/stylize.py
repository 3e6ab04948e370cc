"""Scene graphs in, stylized scene graphs out: split a scene into assets, put textured ones back.

A scene is a glTF node tree. Node-name globs assign mesh nodes to a (category, source) model.
`plan_scene` turns the assignment into a manifest of *parts*: one part per unique geometry and
source, so a cow instanced three times is textured once. `extract_part` writes a part's mesh in
its own local frame (the mesh data, no node transform), the frame the transfer works in.
`assemble_scene` swaps the textured parts back into the original graph: every node, name,
parent and transform stays, instanced parts stay instanced, unmatched nodes stay untouched.

A glTF mesh with several primitives (materials) is one asset. trimesh loads it as a node with
one synthetic child per primitive, named `<node>_<random hex>`; those children are recognised
here so globs, manifests and the assembled file only ever see the glTF node.
"""

from __future__ import annotations

import hashlib
import re
import unicodedata
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tritex.geometry.gltf_header import read_header
from tritex.scene.assignment import node_matches
from tritex.runtime.atomic import write_bytes_atomic, write_json_atomic
from tritex.runtime.errors import MeshError, short_repr
from tritex.runtime.json_file import read_json
from tritex.geometry.mesh_io import load_trimesh_scene, piece_from_trimesh, save_glb
from tritex.geometry.provenance import make_record, read_record, stamped
from tritex.geometry.mesh import merge

MANIFEST_VERSION = 1
PART_ID_MAX = 64
_SAFE = re.compile(r"[A-Za-z0-9_-]")
_PRIMITIVE_SUFFIX = re.compile(r"_[0-9a-f]{6}")
_RESERVED = {"CON", "PRN", "AUX", "NUL", *(f"COM{i}" for i in range(10)), *(f"LPT{i}" for i in range(10))}


@dataclass(frozen=True)
class Instance:
    """One mesh-bearing glTF node: the name globs match, its geometries and trimesh frames."""

    node: str
    geometries: tuple[str, ...]  # trimesh geometry names, one per primitive
    frames: tuple[str, ...]  # trimesh graph nodes holding them: (node,) or its primitive children


# ---------------------------------------------------------------------------------------------
# loading and inspecting


def load_scene(path):
    """The file as a trimesh Scene (no processing, so vertex order and data stay as stored)."""
    path = Path(path)
    if not path.is_file():
        raise MeshError(path, "file not found")
    # The same hardened loader as every mesh: no reads outside the scene's folder, size caps.
    return load_trimesh_scene(path)


def _is_mesh(geom) -> bool:
    import trimesh

    return isinstance(geom, trimesh.Trimesh) and len(geom.faces) > 0


def _is_primitive_child(scene, node) -> bool:
    """A frame trimesh invented for one primitive of a multi-primitive glTF mesh."""
    forest = scene.graph.transforms
    parent = forest.parents.get(node)
    if parent is None or parent == scene.graph.base_frame or "geometry" in forest.node_data[parent]:
        return False
    geom = scene.geometry.get(forest.node_data[node].get("geometry"))
    return (
        geom is not None
        and geom.metadata.get("from_gltf_primitive", False)
        and str(node).startswith(f"{parent}_")
        and _PRIMITIVE_SUFFIX.fullmatch(str(node)[len(str(parent)) :]) is not None
        and node not in forest.children
        and np.allclose(forest.edge_data[(parent, node)]["matrix"], np.eye(4))
    )


def scene_instances(scene) -> list[Instance]:
    """Every node that shows a triangle mesh, in graph order; primitives grouped under their node."""
    forest = scene.graph.transforms
    grouped: dict[str, list[str]] = {}
    for frame, data in forest.node_data.items():
        if frame == scene.graph.base_frame or not _is_mesh(scene.geometry.get(data.get("geometry"))):
            continue
        owner = forest.parents[frame] if _is_primitive_child(scene, frame) else frame
        grouped.setdefault(owner, []).append(frame)
    return [
        Instance(str(node), tuple(forest.node_data[f]["geometry"] for f in frames), tuple(frames))
        for node, frames in grouped.items()
    ]


def _dropped_features(path) -> list[str]:
    """glTF content that trimesh does not carry through a load/export round trip."""
    header = read_header(path)
    dropped = [key for key in ("animations", "skins") if header.get(key)]
    if any("extensions" in n and "KHR_lights_punctual" in n["extensions"] for n in header.get("nodes", [])):
        dropped.append("lights")
    return dropped


# ---------------------------------------------------------------------------------------------
# planning


def safe_id(name: str) -> str:
    """A file-name-safe id for `name`: [A-Za-z0-9_-] kept, other ASCII -> '_', the rest -> hex.

    Never empty, never starts with '-', at most PART_ID_MAX characters (long names end in a
    hash of the full name so they stay distinct).
    """
    out = []
    for ch in unicodedata.normalize("NFC", str(name)):
        if _SAFE.fullmatch(ch):
            out.append(ch)
        elif ord(ch) < 128:
            out.append("_")
        else:
            out.append(f"u{ord(ch):04x}")
    text = "".join(out) or "part"
    if text[0] == "-":
        text = "_" + text
    if text.upper() in _RESERVED:
        text += "_"
    if len(text) > PART_ID_MAX:
        digest = hashlib.sha1(str(name).encode("utf-8", "surrogatepass")).hexdigest()[:8]
        text = f"{text[: PART_ID_MAX - 9]}-{digest}"
    return text


def _unique(base: str, taken: set[str]) -> str:
    """`base`, or `base-2`, `base-3`, ...: unique even on case-insensitive file systems."""
    candidate, k = base, 1
    while candidate.lower() in taken:
        k += 1
        candidate = f"{base}-{k}"
    taken.add(candidate.lower())
    return candidate


def _check_rules(rules) -> list[tuple[str, str, str]]:
    checked = []
    for rule in rules:
        if len(rule) != 3 or not all(isinstance(x, str) and x for x in rule):
            raise ValueError(f"scene rule must be (glob, category, source) of non-empty strings, got {rule!r}")
        checked.append(tuple(rule))
    return checked


def plan_scene(scene_path, rules) -> dict:
    """The manifest of what to texture in a scene, given (glob, category, source) rules.

    A mesh node takes the first rule whose glob matches its name (`node_matches`). Each geometry
    becomes one part per (category, source) it is assigned to, listing the nodes that show it.
    A glob that selects no node is reported in "warnings" (and as a Python warning), as is
    glTF content the stylized scene cannot keep (animations, skins, lights).
    """
    rules = _check_rules(rules)
    scene_path = Path(scene_path)
    scene = load_scene(scene_path)
    instances = scene_instances(scene)
    if not instances:
        raise MeshError(scene_path, "scene contains no triangle meshes")

    assigned: dict[tuple, list[str]] = {}  # (geometries, category, source) -> nodes
    unmatched, used = [], set()
    for inst in instances:
        for i, (pattern, category, source) in enumerate(rules):
            if node_matches(inst.node, pattern):
                assigned.setdefault((inst.geometries, category, source), []).append(inst.node)
                used.add(i)
                break
        else:
            unmatched.append(inst.node)

    messages = []
    for i, (pattern, category, source) in enumerate(rules):
        if i in used:
            continue
        shadowed = any(node_matches(inst.node, pattern) for inst in instances)
        why = "only matches nodes taken by an earlier rule" if shadowed else "matches no mesh node"
        messages.append(f"{scene_path}: glob {pattern!r} ({category}/{source}) {why}")
    dropped = _dropped_features(scene_path)
    if dropped:
        messages.append(f"{scene_path}: the stylized scene will not keep the file's {', '.join(dropped)}")
    for message in messages:
        warnings.warn(message, stacklevel=2)

    sources_per_geometry: dict[tuple, int] = {}
    for geometries, _, _ in assigned:
        sources_per_geometry[geometries] = sources_per_geometry.get(geometries, 0) + 1
    parts, taken = [], set()
    for (geometries, category, source), nodes in assigned.items():
        base = safe_id(geometries[0])
        if sources_per_geometry[geometries] > 1:
            base = safe_id(f"{geometries[0]}-{category}-{source}")
        parts.append(
            {
                "part": _unique(base, taken),
                "geometry": geometries[0],
                "geometries": list(geometries),
                "category": category,
                "source": source,
                "nodes": nodes,
            }
        )
    return {
        "version": MANIFEST_VERSION,
        "scene": str(scene_path),
        "parts": parts,
        "unmatched_nodes": unmatched,
        "warnings": messages,
    }


def write_manifest(path, manifest: dict) -> None:
    write_json_atomic(path, manifest)


def load_manifest(path) -> dict:
    """A scene plan as scene-plan wrote it: every part an object whose names are strings and whose nodes a list of them."""
    path = Path(path)
    manifest = read_json(path, dict, "scene manifest")
    if not isinstance(manifest.get("parts"), list):
        raise MeshError(path, "manifest has no 'parts' list")
    for part in manifest["parts"]:
        if not isinstance(part, dict):
            raise MeshError(path, f"manifest part is not an object: {short_repr(part)}")
        missing = {"part", "geometry", "category", "source", "nodes"} - set(part)
        if missing:
            raise MeshError(path, f"manifest part lacks {sorted(missing)}: {short_repr(part)}")
        lists = [part["nodes"], part.get("geometries") or []]
        names = [part[k] for k in ("part", "geometry", "category", "source")]
        if not all(isinstance(v, list) for v in lists) or not all(isinstance(n, str) for n in names + lists[0] + lists[1]):
            raise MeshError(path, f"manifest part {short_repr(part)}: its names must be strings and its nodes a list of them")
    return manifest


# ---------------------------------------------------------------------------------------------
# extracting


def _instance_of_geometry(scene, scene_path, geometry_name: str) -> Instance:
    for inst in scene_instances(scene):
        if inst.geometries[0] == geometry_name:
            return inst
    raise MeshError(scene_path, f"no mesh geometry named {geometry_name!r}")


def extract_part(scene_path, geometry_name: str, out_glb) -> None:
    """Write one asset alone as GLB, in its local frame (mesh data, no node transform).

    `geometry_name` is a part's "geometry"; a multi-primitive mesh is written whole.
    """
    scene = load_scene(scene_path)
    inst = _instance_of_geometry(scene, scene_path, geometry_name)
    pieces = [piece_from_trimesh(scene.geometry[g], path=scene_path)[0] for g in inst.geometries]
    save_glb(merge(pieces), out_glb, make_record("scene-extract", Path(scene_path).name, {"geometry": geometry_name}))


# ---------------------------------------------------------------------------------------------
# assembling


def _part_geometries(path) -> list:
    """The triangle meshes of a part file, each with its node transform applied."""
    part = load_scene(path)
    out = []
    for node in part.graph.nodes_geometry:
        transform, name = part.graph[node]
        geom = part.geometry[name]
        if not _is_mesh(geom):
            continue
        geom = geom.copy()
        if not np.allclose(transform, np.eye(4)):
            geom.apply_transform(transform)
        out.append(geom)
    if not out:
        raise MeshError(path, "part contains no triangles")
    return out


def _set_geometry(scene, frame, geometry: str) -> None:
    """Point an existing frame at `geometry`, keeping its parent, matrix and metadata."""
    forest = scene.graph.transforms
    parent = forest.parents[frame]
    edge = forest.edge_data[(parent, frame)]
    extra = {"metadata": edge["metadata"]} if edge.get("metadata") else {}
    scene.graph.update(frame_to=frame, frame_from=parent, matrix=edge["matrix"], geometry=geometry, **extra)


def _show(scene, inst: Instance, names: list[str]) -> None:
    """Show geometries on an instance's glTF node: the first on it, the rest on children `<node>_<k>`."""
    forest = scene.graph.transforms
    for frame in inst.frames:
        if frame != inst.node:
            forest.remove_node(frame)
    _set_geometry(scene, inst.node, names[0])
    for k, name in enumerate(names[1:], start=1):
        child = f"{inst.node}_{k}"
        while child in forest.node_data:
            child += "_"
        scene.graph.update(frame_to=child, frame_from=inst.node, matrix=np.eye(4), geometry=name)


def assemble_scene(scene_path, manifest: dict, part_glbs: dict, out_glb) -> None:
    """Write the scene with every part's nodes showing its textured GLB (in the part's local frame).

    Each part becomes one geometry shared by all its nodes, so instancing survives. Nodes,
    names, parents and transforms are kept as they are; unmatched nodes keep their geometry
    and materials. A part file with several meshes (materials) hangs the extra ones as
    identity-transform children `<node>_<k>` of each node; so do multi-primitive meshes.
    """
    scene_path = Path(scene_path)
    scene = load_scene(scene_path)
    by_node = {inst.node: inst for inst in scene_instances(scene)}
    forest = scene.graph.transforms

    replaced = []  # (part id, instances)
    for part in manifest["parts"]:
        pid = part["part"]
        if pid not in part_glbs:
            raise ValueError(f"no textured GLB given for part {pid!r} of {scene_path}")
        expected = tuple(part.get("geometries") or [part["geometry"]])
        instances = []
        for node in part["nodes"]:
            inst = by_node.get(node)
            if inst is None or inst.geometries != expected:
                raise MeshError(scene_path, f"node {node!r} no longer shows {expected[0]!r}: re-plan the scene")
            instances.append(inst)
        replaced.append((pid, instances))

    # Drop the geometries no kept node shows, so the textured parts can take their names.
    gone = {frame for _, instances in replaced for inst in instances for frame in inst.frames}
    kept = {data["geometry"] for frame, data in forest.node_data.items() if "geometry" in data and frame not in gone}
    for name in [n for n in scene.geometry if n not in kept]:
        scene.geometry.pop(name)

    for pid, instances in replaced:
        names = []
        for k, geom in enumerate(_part_geometries(part_glbs[pid])):
            name = pid if k == 0 else f"{pid}_{k}"
            while name in scene.geometry:
                name += "_"
            scene.geometry[name] = geom
            names.append(name)
        for inst in instances:
            _show(scene, inst, names)
    # Untouched multi-primitive nodes get the same deterministic layout (trimesh's is random).
    for inst in by_node.values():
        if inst.frames != (inst.node,) and inst.frames[0] not in gone:
            _show(scene, inst, inst.geometries)
    parts = {pid: read_record(path) or {} for pid, path in sorted(part_glbs.items())}
    methods = sorted({str(r.get("method")) for r in parts.values() if r.get("method")})
    settings = {"plan": manifest, "parts": {pid: r.get("settings_hash") for pid, r in parts.items()}}
    record = make_record("scene-assemble", scene_path.name, settings, method=",".join(methods) or None)
    write_bytes_atomic(out_glb, stamped(scene.export(file_type="glb"), record))
