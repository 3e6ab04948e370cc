"""Geometry clean-up and decimation: drop degenerate faces, weld seams, simplify to a face budget.

Bare geometry in, bare geometry out; `tritex.geometry.stages` uses it for the simplify stage and
`tritex.geometry.mesh_io` for decimating over-cap inputs (limits.on_exceed: simplify).
"""

from __future__ import annotations

import numpy as np

from tritex.runtime.errors import MeshError
from tritex.geometry.mesh import Mesh


def clean(mesh: Mesh, path) -> Mesh:
    """Drop degenerate faces and unreferenced vertices; refuse meshes nothing usable is left of."""
    if not np.all(np.isfinite(mesh.vertices)):
        bad = int((~np.isfinite(mesh.vertices)).any(axis=1).sum())
        raise MeshError(path, f"{bad} vertices have NaN or infinite coordinates")
    if len(mesh.faces) == 0:
        raise MeshError(path, "mesh has no faces")
    if mesh.faces.min() < 0 or mesh.faces.max() >= len(mesh.vertices):
        raise MeshError(path, "face indices out of range")
    tri = mesh.vertices[mesh.faces]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    repeated = (
        (mesh.faces[:, 0] == mesh.faces[:, 1])
        | (mesh.faces[:, 1] == mesh.faces[:, 2])
        | (mesh.faces[:, 0] == mesh.faces[:, 2])
    )
    used = mesh.vertices[np.unique(mesh.faces)]  # a stray unreferenced vertex must not set the scale
    scale = float(np.ptp(used, axis=0).max())
    keep = ~repeated & (area2 > max(scale**2 * 1e-14, 1e-30))
    if not keep.any() and (~repeated & (area2 > 1e-30)).any():
        far = float(np.abs(used).max())
        raise MeshError(path, f"all {len(mesh.faces)} faces are degenerate next to its extent of {scale:.3g}: "
                              f"a coordinate as large as {far:.3g} dwarfs the rest of the mesh")
    if not keep.any():
        raise MeshError(path, f"all {len(mesh.faces)} faces are degenerate (zero area)")
    out = mesh.copy()
    out.faces = mesh.faces[keep]
    out.face_material = mesh.face_material[keep]
    used = np.unique(out.faces.reshape(-1))
    if len(used) < len(mesh.vertices):
        remap = np.full(len(mesh.vertices), -1, np.int64)
        remap[used] = np.arange(len(used))
        out.faces = remap[out.faces]
        out.vertices = mesh.vertices[used]
        out.uv = None if mesh.uv is None else mesh.uv[used]
        out.colors = None if mesh.colors is None else mesh.colors[used]
    return out


def weld(mesh: Mesh) -> Mesh:
    """Geometry only, with vertices that share a position merged (UV seams closed)."""
    rounded = np.round(mesh.vertices, 9)
    _, first, inverse = np.unique(rounded, axis=0, return_index=True, return_inverse=True)
    faces = inverse.reshape(-1)[mesh.faces]
    return Mesh(mesh.vertices[first], faces)


def simplify(mesh: Mesh, max_faces: int) -> Mesh:
    """Decimate geometry to at most `max_faces` faces with fast-simplification.

    The result is bare geometry: it only feeds feature extraction, while the full-resolution
    normalized mesh stays the one that is rendered and textured.
    """
    import fast_simplification

    if max_faces < 4:
        raise ValueError(f"face budget must be at least 4, got {max_faces}")
    geom = weld(mesh)
    points = geom.vertices.astype(np.float64)
    faces = geom.faces.astype(np.int64)
    target = max_faces
    for _ in range(8):
        reduction = 1.0 - target / len(geom.faces)
        new_points, new_faces = fast_simplification.simplify(points, faces, target_reduction=reduction)
        if len(new_faces) <= max_faces:
            break
        target = int(target * 0.95)
    if len(new_faces) > max_faces:
        raise RuntimeError(f"could not decimate {len(geom.faces)} faces to {max_faces}")
    return clean(Mesh(new_points, new_faces), "<simplified>")
