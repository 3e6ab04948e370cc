"""What a glTF/GLB file holds, read from its JSON header alone, before any geometry is parsed.

The cheap checks use it: scene globs against node names when Snakemake builds the DAG, and
the resource caps (faces after instancing, image count, decoded texture pixels) before trimesh
loads a file. Standard library only (PIL is imported only to read image sizes), so the
Snakefile can import it.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path


class HeaderError(ValueError):
    """The header describes something no loader can use (a node cycle, a broken buffer view)."""


def read_header(path) -> dict:
    """The JSON header of a .glb/.gltf file ({} for other formats or unreadable headers)."""
    path = Path(path)
    try:
        if path.suffix.lower() == ".gltf":
            return json.loads(path.read_text(encoding="utf-8"))
        if path.suffix.lower() == ".glb":
            with open(path, "rb") as f:
                head = f.read(20)
                if len(head) == 20 and head[:4] == b"glTF" and head[16:20] == b"JSON":
                    header = json.loads(f.read(struct.unpack("<I", head[12:16])[0]))
                    return header if isinstance(header, dict) else {}
    except (OSError, ValueError, RecursionError):
        pass
    return {}


def _entries(header: dict, key: str) -> list:
    value = header.get(key, [])
    return value if isinstance(value, list) else []


def _scene_roots(header: dict) -> list:
    """Root node indices of the scene trimesh loads: `scene`, else the first."""
    scenes = _entries(header, "scenes")
    index = header.get("scene", 0)
    if not isinstance(index, int) or not 0 <= index < len(scenes) or not isinstance(scenes[index], dict):
        return []
    return [r for r in scenes[index].get("nodes", []) if isinstance(r, int)]


def scene_nodes(header: dict) -> list[int]:
    """Indices of the nodes the loaded scene shows (each once, as trimesh keeps them); refuses cycles."""
    nodes = _entries(header, "nodes")
    state: dict[int, str] = {}  # "open" while its subtree is walked, then "done"
    order = []
    for root in _scene_roots(header):
        stack = [(None, iter([root]))]
        while stack:
            parent, children = stack[-1]
            child = next(children, None)
            if child is None:
                stack.pop()
                if parent is not None:
                    state[parent] = "done"
                continue
            if not isinstance(child, int) or not 0 <= child < len(nodes) or not isinstance(nodes[child], dict):
                raise HeaderError(f"node {parent} has a child {child!r} that is not a node")
            if state.get(child) == "open":
                name = nodes[child].get("name", "")
                raise HeaderError(f"the scene graph has a cycle: node {child} {name!r} is its own ancestor")
            if child in state:
                continue
            state[child] = "open"
            order.append(child)
            kids = nodes[child].get("children", [])
            stack.append((child, iter(kids if isinstance(kids, list) else [])))
    return order


def mesh_node_names(header: dict) -> list[str]:
    """The names trimesh gives the nodes that show a mesh (a node's name, else its index)."""
    nodes = _entries(header, "nodes")
    counts: dict[str, int] = {}
    names = []
    for i, node in enumerate(nodes):
        base = str(node.get("name", i)) if isinstance(node, dict) else str(i)
        seen = counts.get(base, 0)
        counts[base] = seen + 1
        if isinstance(node, dict) and "mesh" in node:
            names.append(base if seen == 0 else f"{base}_{seen}")
    return names


def _primitive_faces(header: dict, prim: dict) -> int:
    accessors = _entries(header, "accessors")
    index = prim.get("indices", (prim.get("attributes") or {}).get("POSITION"))
    if not isinstance(index, int) or not 0 <= index < len(accessors) or not isinstance(accessors[index], dict):
        return 0
    count = accessors[index].get("count", 0)
    count = count if isinstance(count, int) and count > 0 else 0
    mode = prim.get("mode", 4)
    if mode == 4:
        return count // 3
    if mode in (5, 6):
        return max(count - 2, 0)
    return 0


def instanced_faces(header: dict) -> int:
    """Triangles of the scene with every instance expanded: what the merged mesh will hold."""
    meshes, nodes = _entries(header, "meshes"), _entries(header, "nodes")
    per_mesh: dict[int, int] = {}
    total = 0
    for n in scene_nodes(header):
        m = nodes[n].get("mesh")
        if not isinstance(m, int) or not 0 <= m < len(meshes) or not isinstance(meshes[m], dict):
            continue
        if m not in per_mesh:
            prims = meshes[m].get("primitives", [])
            per_mesh[m] = sum(_primitive_faces(header, p) for p in prims if isinstance(p, dict)) if isinstance(prims, list) else 0
        total += per_mesh[m]
    return total


def _count(header: dict, index) -> int:
    accessors = _entries(header, "accessors")
    if not isinstance(index, int) or not 0 <= index < len(accessors) or not isinstance(accessors[index], dict):
        return 0
    count = accessors[index].get("count", 0)
    return count if isinstance(count, int) and count > 0 else 0


def primitive_counts(header: dict) -> tuple[int, int]:
    """(vertices, indices) of every primitive of every mesh, each mesh once, shown by the scene or not.

    A primitive's vertices are its largest attribute (morph targets included); a loader builds
    them all, with or without data behind the accessors (sparse or bufferless ones are zeros).
    """
    vertices = indices = 0
    for mesh in _entries(header, "meshes"):
        prims = mesh.get("primitives", []) if isinstance(mesh, dict) else []
        for prim in prims if isinstance(prims, list) else []:
            if not isinstance(prim, dict):
                continue
            sets = [prim.get("attributes")] + (prim.get("targets") if isinstance(prim.get("targets"), list) else [])
            vertices += max([_count(header, a) for s in sets if isinstance(s, dict) for a in s.values()] or [0])
            indices += _count(header, prim.get("indices"))
    return vertices, indices


def base_colour_images(header: dict) -> set:
    """Indices of the images that the materials used by meshes take as base colour."""
    try:
        used = {p["material"] for m in header.get("meshes", []) for p in m.get("primitives", []) if "material" in p}
        images = set()
        for mi in used:
            tex = header["materials"][mi].get("pbrMetallicRoughness", {}).get("baseColorTexture")
            if tex is None:
                continue
            texture = header["textures"][tex["index"]]
            source = texture.get("source", texture.get("extensions", {}).get("EXT_texture_webp", {}).get("source"))
            if source is not None:
                images.add(source)
        return images
    except (KeyError, IndexError, TypeError, AttributeError):
        return set()


def dangling_textures(header: dict) -> list[str]:
    """Materials whose base colour names a texture or image the file does not have."""
    textures, images = _entries(header, "textures"), _entries(header, "images")
    out = []
    for i, mat in enumerate(_entries(header, "materials")):
        tex = (mat.get("pbrMetallicRoughness") or {}).get("baseColorTexture") if isinstance(mat, dict) else None
        if not isinstance(tex, dict):
            continue
        label = f"material {i}" + (f" {mat['name']!r}" if mat.get("name") else "")
        index = tex.get("index")
        if not isinstance(index, int) or not 0 <= index < len(textures) or not isinstance(textures[index], dict):
            out.append(f"{label} points at texture {index!r}, which the file does not have ({len(textures)} textures)")
            continue
        source = textures[index].get("source")
        if source is not None and (not isinstance(source, int) or not 0 <= source < len(images)):
            out.append(f"{label}'s texture {index} points at image {source!r}, which the file does not have ({len(images)} images)")
    return out


def image_sizes(header: dict, indices, image_head) -> list[tuple[int, int]]:
    """(width, height) of the given images, from their headers: `image_head(entry)` gives its first bytes or None.

    Images whose header cannot be read are left out: the loader reports undecodable images itself.
    """
    import io

    from PIL import Image, UnidentifiedImageError

    images = _entries(header, "images")
    sizes = []
    bomb, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, None  # only sizes are read here; the caller caps them
    try:
        for i in sorted(i for i in indices if isinstance(i, int) and 0 <= i < len(images)):
            head = image_head(images[i]) if isinstance(images[i], dict) else None
            if not head:
                continue
            try:
                with Image.open(io.BytesIO(head)) as im:  # reads the header only
                    sizes.append(im.size)
            except (OSError, UnidentifiedImageError, ValueError, SyntaxError):
                continue
    finally:
        Image.MAX_IMAGE_PIXELS = bomb
    return sizes
