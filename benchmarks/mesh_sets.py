"""The meshes a benchmark runs on: a file of the shared collection, a mesh at a face count, and sets of
distinct variants of a few meshes (saved once)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchenv import DEMO, MESHES
from tritex.geometry.mesh import Mesh
from tritex.geometry.mesh_io import save_glb


def mesh_file(rel: str) -> Path:
    """A mesh of the shared collection (category/file.glb) or, as 'demo:...', of resources/demo."""
    return DEMO / rel[5:] if rel.startswith("demo:") else MESHES / rel


def at_face_count(mesh: Mesh, faces: int) -> Mesh:
    """Bare geometry of `mesh` at about `faces` faces: subdivided (4x per pass) until it has at
    least that many, then decimated down to the budget with fast-simplification."""
    from tritex.eval.deform import subdivide_sliding
    from tritex.geometry.stages import simplify

    geom = mesh.bare()
    while len(geom.faces) < faces:
        geom = subdivide_sliding(geom)
    return simplify(geom, faces) if len(geom.faces) > faces else geom


def distinct_variants(bases: dict[str, Mesh], count: int, seed: int = 0) -> list[tuple[str, Mesh]]:
    """`count` different shapes from a few meshes: anisotropic scale, warp, bend and rotation
    with parameters drawn per variant (`tritex.eval.deform`), so no two share a geometry.

    Returns (name, bare mesh) pairs named `<base>_<index>`, cycling over the bases."""
    from tritex.eval.deform import anisotropic_scale, bend, small_rotation, smooth_warp

    rng = np.random.default_rng(seed)
    names = list(bases)
    out = []
    for i in range(count):
        base = names[i % len(names)]
        m = bases[base].bare()
        m = anisotropic_scale(m, rng.uniform(0.8, 1.25, size=3))
        m = smooth_warp(m, amplitude=float(rng.uniform(0.01, 0.04)), frequency=float(rng.uniform(1.0, 2.5)), seed=int(rng.integers(1 << 30)))
        angle = float(rng.uniform(-25, 25))
        try:
            m = bend(m, angle_deg=angle)
        except ValueError:  # too thick to bend that far: the other changes keep it distinct
            pass
        m = small_rotation(m, max_deg=8.0, seed=int(rng.integers(1 << 30)))
        out.append((f"{base}_{i:03d}", m))
    return out


def save_meshes(items: list[tuple[str, Mesh]], folder: Path) -> dict[str, str]:
    folder = Path(folder)
    paths = {}
    for name, mesh in items:
        path = folder / f"{name}.glb"
        if not path.exists():
            save_glb(mesh, path)
        paths[name] = str(path)
    return paths
