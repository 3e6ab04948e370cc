"""Mesh files in and out: any supported format in as one `Mesh` with its appearance, GLB out.

Every stage passes meshes between files as GLB. In memory a mesh is plain arrays
(`tritex.geometry.mesh`), so the renderer, the feature backends and the baker work on numpy and
never on trimesh visuals. Loading goes through `tritex.geometry.safe_load`'s checks and caps.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from tritex.runtime.atomic import write_bytes_atomic
from tritex.runtime.errors import MeshError, printable, warn_mesh
from tritex.geometry.mesh import Material, Mesh, merge
from tritex.geometry.safe_load import Loaded, load_trimesh
from tritex.config.settings import Limits
from tritex.geometry.cleanup import simplify
from tritex.geometry.gltf_header import base_colour_images
from tritex.geometry.provenance import stamped


def load_trimesh_scene(path, limits: Limits | None = None):
    """The file as a trimesh Scene, loaded under `limits` and the safe resolver (for scene-graph work)."""
    path = Path(os.fsdecode(path))
    loaded = load_trimesh(path, limits or Limits(), merging=False)
    for problem in loaded.resolver.problems:
        warn_mesh(path, f"referenced file {problem}; not loaded")
    return loaded.scene


# ---------------------------------------------------------------------------------------------
# loading


def _texture_array(image, path, label: str, limits: Limits) -> np.ndarray | None:
    """Decode a lazily opened texture within `limits`; None (with a warning) when its data is broken."""
    from PIL import Image

    if not hasattr(image, "convert"):
        array = np.asarray(image) if isinstance(image, np.ndarray) else None
        if array is None or array.ndim not in (2, 3) or array.dtype.kind not in "uif":
            warn_mesh(path, f"{label} is not an image; the material is treated as untextured")
            return None
        image = Image.fromarray(np.clip(array, 0, 255).astype(np.uint8))
    width, height = image.size
    cap = limits.max_texture_size
    over = max(width, height) > cap
    if over and limits.on_exceed != "simplify":
        raise MeshError(path, f"{label} is {width}x{height}, over the cap of {cap} (limits.max_texture_size)")
    bomb = Image.MAX_IMAGE_PIXELS
    if over and bomb is not None and width * height > bomb:
        raise MeshError(path, f"{label} is {width}x{height}, too large to decode for downsampling ({width * height:,} pixels, over PIL's MAX_IMAGE_PIXELS of {bomb:,})")
    try:
        if over:
            image = image.copy()
            image.thumbnail((cap, cap), Image.Resampling.LANCZOS)
            warn_mesh(path, f"{label} downsampled from {width}x{height} to {image.size[0]}x{image.size[1]} (limits.max_texture_size)")
        array = np.asarray(image.convert("RGBA"), np.uint8)
    except Exception as exc:  # PIL raises OSError, ValueError, SyntaxError... on broken image data
        warn_mesh(path, f"{label} could not be decoded ({type(exc).__name__}: {exc}); the material is treated as untextured")
        return None
    return array


def _is_placeholder(mat) -> bool:
    """trimesh gives UVs without a (readable) material a 2x2 grey stand-in texture: that is no appearance."""
    from trimesh.visual.material import color_image

    image = getattr(mat, "image", None)
    if getattr(image, "size", None) != (2, 2) or not hasattr(image, "convert"):
        return False
    return np.array_equal(np.asarray(image.convert("RGBA")), np.asarray(color_image()))


_UNDECODED = object()  # in `seen`: an image trimesh delivered that no material with UVs has decoded yet


def _material_from_visual(visual, path="<mesh>", limits: Limits | None = None, seen: dict | None = None) -> tuple[Material, np.ndarray | None]:
    """Material and per-vertex UVs of one trimesh TextureVisuals.

    `seen` maps the ids of the images trimesh delivered to their decoded arrays, so the caller can
    tell which ones it lost, and an image shown by many instances or materials is decoded once.
    """
    import trimesh

    mat = visual.material
    uv = None if visual.uv is None else np.asarray(visual.uv, np.float32)
    image = None
    factor = np.ones(4, np.float32)
    if isinstance(mat, trimesh.visual.material.PBRMaterial):
        image = mat.baseColorTexture
        if mat.baseColorFactor is not None:
            factor = np.asarray(mat.baseColorFactor, np.float32).reshape(-1)[:4] / 255.0
            if factor.size == 3:
                factor = np.append(factor, 1.0).astype(np.float32)
    elif mat is not None and not _is_placeholder(mat):
        image = getattr(mat, "image", None)
        diffuse = getattr(mat, "diffuse", None)
        if image is None and diffuse is not None:
            factor = np.asarray(diffuse, np.float32).reshape(-1)[:4] / 255.0
    name = str(getattr(mat, "name", "") or "")
    seen = {} if seen is None else seen
    if image is not None:
        seen.setdefault(id(image), _UNDECODED)
    if image is not None and uv is not None:
        if seen[id(image)] is _UNDECODED:
            label = f"texture of material {printable(name)!r}" if name else "base colour texture"
            seen[id(image)] = _texture_array(image, path, label, limits or Limits())
        image = seen[id(image)]
    else:
        image = None
    return Material(image=image, factor=factor, name=name), uv


def piece_from_trimesh(geom, path="<mesh>", limits: Limits | None = None, seen: dict | None = None) -> tuple[Mesh, str]:
    """Convert one trimesh.Trimesh into a Mesh and the name of its appearance kind."""
    visual = geom.visual
    kind = getattr(visual, "kind", None)
    verts = np.asarray(geom.vertices, np.float64)
    faces = np.asarray(geom.faces, np.int64)
    if kind == "texture":
        mat, uv = _material_from_visual(visual, path, limits, seen)
        if uv is not None and uv.shape != (len(verts), 2):
            warn_mesh(path, f"UVs of shape {uv.shape} do not match {len(verts)} vertices; the material is treated as untextured")
            uv, mat.image = None, None
        colors = None
        return Mesh(verts, faces, uv=uv, colors=colors, materials=[mat]), (
            "texture" if mat.image is not None else "factor"
        )
    if kind == "vertex":
        colors = np.asarray(visual.vertex_colors, np.float32)[:, :4] / 255.0
        return Mesh(verts, faces, colors=colors), "vertex"
    if kind == "face":
        fc = np.asarray(visual.face_colors, np.float32)[:, :4] / 255.0
        # Face colours become vertex colours on unshared corners, which keeps them exact.
        verts = verts[faces.reshape(-1)]
        colors = np.repeat(fc, 3, axis=0)
        faces = np.arange(len(verts)).reshape(-1, 3)
        return Mesh(verts, faces, colors=colors), "vertex"
    return Mesh(verts, faces), "none"


def _check_geometry(path, geom, name) -> None:
    """Refuse what no stage can use: positions that are not 3D, faces that are not triangles or point nowhere."""
    vertices, faces = np.asarray(geom.vertices), np.asarray(geom.faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(path, f"cannot read mesh: {printable(str(name))!r} has positions of shape {vertices.shape} and faces of shape {faces.shape}")
    if faces.dtype.kind not in "iu":
        raise MeshError(path, f"cannot read mesh: {printable(str(name))!r} has face indices of type {faces.dtype}")
    if faces.size and (faces.min() < 0 or faces.max() >= len(geom.vertices)):
        bad = int(faces.max()) if faces.max() >= len(geom.vertices) else int(faces.min())
        raise MeshError(path, f"face indices out of range in {printable(str(name))!r}: index {bad} with {len(geom.vertices)} vertices")


def load_mesh(path, limits: Limits | None = None) -> Mesh:
    """Load GLB/glTF, OBJ (+MTL, textures), PLY or OFF as one mesh in the file's world frame.

    Scene node transforms are applied; every piece keeps its own appearance. Raises MeshError
    with a one-line message on unreadable or hostile input and on input over `limits`; what
    loads only in part (a texture missing or refused, a name repaired) gives a MeshWarning.
    """
    import trimesh

    limits = limits or Limits()
    path = Path(os.fsdecode(path))
    loaded = load_trimesh(path, limits)
    scene = loaded.scene
    instances = []
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry[geom_name]
        if isinstance(geom, trimesh.Trimesh) and len(geom.faces) > 0:
            instances.append((transform, geom_name, geom))
    if not instances:
        raise MeshError(path, "contains no triangles (no faces, only points, lines or empty primitives)")
    for name in dict.fromkeys(n for _, n, _ in instances):
        _check_geometry(path, scene.geometry[name], name)
    total = sum(len(geom.faces) for _, _, geom in instances)
    over = f"has {total:,} faces, over the cap of {limits.max_faces:,} (limits.max_faces)"
    if total > limits.max_faces and limits.on_exceed != "simplify":
        raise MeshError(path, over)

    seen: dict = {}
    pieces = []
    for transform, _, geom in instances:
        try:
            piece, _ = piece_from_trimesh(geom, path, limits, seen)
        except MeshError:
            raise
        except (ValueError, IndexError, TypeError, AttributeError) as exc:  # trimesh passes odd glTF values on as-is
            raise MeshError(path, f"cannot read mesh ({type(exc).__name__}: {printable(str(exc).splitlines()[0] if str(exc) else '')})") from None
        piece.vertices = trimesh.transform_points(piece.vertices, transform)
        if np.linalg.det(transform[:3, :3]) < 0:
            piece.faces = piece.faces[:, ::-1].copy()
        pieces.append(piece)
    mesh = merge(pieces)
    _report_lost_textures(path, loaded, seen)
    if not np.all(np.isfinite(mesh.vertices)):
        bad = int((~np.isfinite(mesh.vertices)).any(axis=1).sum())
        raise MeshError(path, f"{bad} vertices have NaN or infinite coordinates")
    if total > limits.max_faces:
        mesh = _decimate(path, mesh, limits, over)
    return mesh


def _report_lost_textures(path, loaded: Loaded, seen: dict) -> None:
    """Warn once about base colour textures trimesh left out and files the resolver refused."""
    problems = loaded.resolver.problems
    expected = len(base_colour_images(loaded.header)) if loaded.header is not None else 0
    lost = max(0, expected - len(seen))
    if lost:
        why = "; ".join(f"referenced file {p}" for p in problems) or "image data could not be decoded"
        warn_mesh(path, f"{lost} of {expected} base colour textures not loaded ({why}); their materials are treated as untextured")
    elif problems:
        warn_mesh(path, f"referenced file {'; '.join(problems)}; not loaded")


def _decimate(path, mesh: Mesh, limits: Limits, over: str) -> Mesh:
    """on_exceed="simplify": decimate geometry-only meshes to the cap; refuse where appearance would be lost."""
    if mesh.has_appearance:
        what = "UV texture" if mesh.has_texture else "vertex colours" if mesh.colors is not None else "material colours"
        raise MeshError(path, f"{over}; decimating it would drop its {what}, so it is refused (decimate it beforehand or raise the cap)")
    out = simplify(mesh, limits.max_faces)
    warn_mesh(path, f"{over}; decimated to {len(out.faces):,} faces")
    return out


# ---------------------------------------------------------------------------------------------
# writing


def to_trimesh_scene(mesh: Mesh):
    """A trimesh Scene with one geometry per material, ready for GLB export.

    Textures use a PBR material with the stored factor, never SimpleMaterial, whose default
    40 % grey diffuse would darken them.
    """
    import trimesh
    from PIL import Image

    scene = trimesh.Scene()
    for mi, mat in enumerate(mesh.materials):
        sel = np.flatnonzero(mesh.face_material == mi)
        if sel.size == 0:
            continue
        used, inverse = np.unique(mesh.faces[sel].reshape(-1), return_inverse=True)
        faces = inverse.reshape(-1, 3)
        verts = mesh.vertices[used]
        if mat.image is not None and mesh.uv is not None:
            pbr = trimesh.visual.material.PBRMaterial(
                baseColorTexture=Image.fromarray(mat.image),
                baseColorFactor=np.round(mat.factor * 255).astype(np.uint8),
                metallicFactor=0.0,
                roughnessFactor=1.0,
                name=mat.name or f"material_{mi}",
            )
            visual = trimesh.visual.TextureVisuals(uv=mesh.uv[used], material=pbr)
        elif mesh.colors is not None:
            visual = trimesh.visual.ColorVisuals(
                vertex_colors=np.clip(np.round(mesh.colors[used] * mesh_factor(mat) * 255), 0, 255).astype(np.uint8)
            )
        else:
            pbr = trimesh.visual.material.PBRMaterial(
                baseColorFactor=np.round(mat.factor * 255).astype(np.uint8),
                metallicFactor=0.0,
                roughnessFactor=1.0,
                name=mat.name or f"material_{mi}",
            )
            # Keep the target's own UVs (TEXCOORD_0) so baking can use them instead of a new atlas.
            uv = None if mesh.uv is None else mesh.uv[used]
            visual = trimesh.visual.TextureVisuals(uv=uv, material=pbr)
        geom = trimesh.Trimesh(verts, faces, visual=visual, process=False)
        scene.add_geometry(geom, geom_name=f"part_{mi}", node_name=f"part_{mi}")
    return scene


def mesh_factor(mat: Material) -> np.ndarray:
    return np.asarray(mat.factor, np.float32).reshape(1, 4)


def glb_bytes(mesh: Mesh, record: dict | None = None) -> bytes:
    """`mesh` as GLB, with its provenance `record` (`tritex.geometry.provenance.make_record`) in `asset.extras`.

    Every stage passes one; only test and benchmark fixtures go without."""
    glb = to_trimesh_scene(mesh).export(file_type="glb")
    return glb if record is None else stamped(glb, record)


def save_glb(mesh: Mesh, path, record: dict | None = None) -> None:
    """Write `mesh` as GLB atomically, with its provenance `record`."""
    write_bytes_atomic(path, glb_bytes(mesh, record))
