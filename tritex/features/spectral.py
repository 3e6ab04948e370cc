"""The Laplace-Beltrami spectrum of a feature mesh, computed once and stored with its features.

The features stage computes it for every mesh (`compute_spectral`) and writes it into the
feature file's `spectral` group; the geometric backend takes its heat and wave kernel
eigenpairs from it, and the correspondence stage (`tritex.transfer.correspond`) reads it back, so no
stage solves the eigenproblem twice.

The spectral mesh is the feature mesh welded at UV seams, restricted to its largest shell by
area (a functional map between meshes of several pieces is ill-posed: every piece adds a
zero eigenvalue), and refined by midpoint subdivision while it has fewer than
`min_vertices` vertices (a 300-vertex low-poly asset has too few vertices to carry 100+
eigenfunctions). `parent` / `weights` place every spectral vertex on the feature mesh, so any
per-vertex feature can be read at it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from tritex.features.geometric import eigenpairs, laplacian, vertex_areas, weld

SPECTRAL_GROUP = "spectral"
MAX_REFINEMENTS = 3


@dataclass
class Spectral:
    vertices: np.ndarray  # (n, 3) float64, the spectral mesh
    faces: np.ndarray  # (m, 3) int64
    evals: np.ndarray  # (k,) ascending
    evecs: np.ndarray  # (n, k), orthonormal under the lumped areas
    areas: np.ndarray  # (n,) lumped vertex areas (the diagonal mass matrix)
    parent: np.ndarray  # (n, 3) int64: feature-mesh vertices each spectral vertex lies between
    weights: np.ndarray  # (n, 3) its barycentric weights on them
    refined: int  # midpoint subdivisions applied
    coverage: float  # the mapped shell's share of the feature mesh's area
    shells: int  # connected pieces of the feature mesh
    non_manifold_edges: int = 0  # edges of the mapped shell with more than two faces

    @property
    def mass(self):
        return sp.diags(self.areas)

    def at_vertices(self, values: np.ndarray) -> np.ndarray:
        """Per-feature-vertex values (V, d) read at the spectral vertices (n, d)."""
        values = np.asarray(values, np.float64)
        return np.einsum("nk,nkd->nd", self.weights, values[self.parent])


def components(n: int, faces: np.ndarray) -> np.ndarray:
    """Connected component label of every vertex (through shared faces)."""
    from scipy.sparse.csgraph import connected_components

    rows = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    cols = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def _shells(vertices, faces):
    """(welded vertices, welded faces, area of each shell, shell of each welded face) of a mesh welded at seams."""
    welded, wfaces, _ = weld(vertices, faces)
    label = components(len(welded), wfaces)
    face_label = label[wfaces[:, 0]]
    per_shell = np.bincount(face_label, weights=_face_areas(welded, wfaces), minlength=label.max() + 1)
    return welded, wfaces, per_shell, face_label


def largest_shell(vertices, faces) -> tuple[float, int]:
    """(share of the area its largest connected piece covers, number of pieces) of a mesh welded at seams:
    what a correspondence maps (`spectral_mesh`), found without solving anything."""
    if len(vertices) == 0 or len(faces) == 0:
        return 0.0, 0
    _, wfaces, per_shell, face_label = _shells(np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
    if len(wfaces) == 0:
        return 0.0, 0
    return float(per_shell.max() / max(per_shell.sum(), 1e-300)), int(np.count_nonzero(np.bincount(face_label) > 0))


def spectral_mesh(vertices, faces, min_vertices: int = 3000):
    """(vertices, faces, refined, coverage, shells) of the spectral mesh; see the module docstring."""
    import trimesh

    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    welded, wfaces, per_shell, face_label = _shells(vertices, faces)
    main = int(np.argmax(per_shell))
    keep = face_label == main
    shells = int(np.count_nonzero(np.bincount(face_label) > 0))
    coverage = float(per_shell[main] / max(per_shell.sum(), 1e-300))
    used = np.unique(wfaces[keep])
    compact = np.full(len(welded), -1, np.int64)
    compact[used] = np.arange(len(used))
    v, f = welded[used], compact[wfaces[keep]]
    refined = 0
    while len(v) < min_vertices and refined < MAX_REFINEMENTS:
        v, f = trimesh.remesh.subdivide(v, f)
        refined += 1
    return v, np.asarray(f, np.int64), refined, coverage, shells


def locate(vertices, faces, points) -> tuple[np.ndarray, np.ndarray]:
    """Closest point of every query point on a triangle mesh: (face (N,), barycentrics (N, 3)).

    libigl's AABB tree: 200k queries near an 80k-face surface take about 0.25 s here.
    """
    import igl

    v = np.ascontiguousarray(vertices, np.float64)
    f = np.ascontiguousarray(faces, np.int64)
    q = np.ascontiguousarray(points, np.float64)
    if len(q) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    _, face, closest = igl.point_mesh_squared_distance(q, v, f)
    tri = v[f[face]]
    bary = igl.barycentric_coordinates(closest, np.ascontiguousarray(tri[:, 0]), np.ascontiguousarray(tri[:, 1]),
                                       np.ascontiguousarray(tri[:, 2]))
    bary = np.clip(np.nan_to_num(np.asarray(bary, np.float64), nan=1 / 3), 0, 1)
    bary /= np.maximum(bary.sum(axis=1, keepdims=True), 1e-12)
    return np.asarray(face, np.int64), bary


def compute_spectral(vertices, faces, k: int = 160, min_vertices: int = 3000, seed: int = 0) -> Spectral:
    """The spectrum of a feature mesh (see the module docstring); raises ValueError when there is none."""
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    v, f, refined, coverage, shells = spectral_mesh(vertices, faces, min_vertices)
    if len(f) == 0 or len(v) < 4:
        raise ValueError("no non-degenerate surface to compute a spectrum on")
    L, M = laplacian(v, f)
    evals, evecs = eigenpairs(L, M, k, seed)
    if not (np.all(np.isfinite(evals)) and np.all(np.isfinite(evecs))):
        raise ValueError("the Laplacian eigenproblem did not converge (non-finite eigenpairs)")
    face, bary = locate(vertices, faces, v)
    parent = faces[face]
    areas = np.asarray(M.diagonal(), np.float64)
    if not np.all(areas > 0):
        areas = np.maximum(areas, max(float(vertex_areas(v, f).mean()), 1e-12) * 1e-6)
    return Spectral(v, f, evals, evecs, areas, parent, bary, refined, coverage, shells, non_manifold(f))


def non_manifold(faces: np.ndarray) -> int:
    """Number of edges shared by more than two faces."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int(np.count_nonzero(counts > 2))


def write_spectral(h5file, spectral: Spectral) -> None:
    """Store a spectrum in an open HDF5 file's `spectral` group (eigenvectors as float32)."""
    g = h5file.create_group(SPECTRAL_GROUP)
    g.create_dataset("vertices", data=spectral.vertices.astype(np.float64))
    g.create_dataset("faces", data=spectral.faces.astype(np.int32))
    g.create_dataset("eigenvalues", data=spectral.evals.astype(np.float64))
    g.create_dataset("eigenvectors", data=spectral.evecs.astype(np.float32))
    g.create_dataset("areas", data=spectral.areas.astype(np.float64))
    g.create_dataset("parent", data=spectral.parent.astype(np.int32))
    g.create_dataset("weights", data=spectral.weights.astype(np.float32))
    g.attrs["refined"] = int(spectral.refined)
    g.attrs["coverage"] = float(spectral.coverage)
    g.attrs["shells"] = int(spectral.shells)


def read_spectral(h5file, n_vertices: int, path="<feature file>") -> Spectral | None:
    """The `spectral` group of an open feature file, checked for consistency; None when absent.

    Each dataset is read only once its shape fits the spectral vertex count or the eigenvalue count
    (`tritex.runtime.safe_hdf5.read_array`, MeshError naming `path`).
    Raises ValueError (the caller names the file) on indices that point outside the feature mesh
    and other values that do not fit together.
    """
    from tritex.runtime.safe_hdf5 import read_array

    if SPECTRAL_GROUP not in h5file:
        return None
    g = h5file[SPECTRAL_GROUP]

    def read(name, shape, kinds="f"):
        return read_array(h5file, f"{SPECTRAL_GROUP}/{name}", path, shape, kinds)

    vertices = np.asarray(read("vertices", (None, 3)), np.float64)
    n = len(vertices)
    faces = np.asarray(read("faces", (None, 3), "iu"), np.int64)
    evals = np.asarray(read("eigenvalues", (None,)), np.float64)
    evecs = np.asarray(read("eigenvectors", (n, len(evals))), np.float64)
    areas = np.asarray(read("areas", (n,)), np.float64)
    parent = np.asarray(read("parent", (n, 3), "iu"), np.int64)
    weights = np.asarray(read("weights", (n, 3)), np.float64)
    try:
        refined, coverage, shells = int(g.attrs["refined"]), float(g.attrs["coverage"]), int(g.attrs["shells"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"spectral group is incomplete ({type(exc).__name__}: {exc})") from None
    checks = [
        (faces.size == 0 or (faces.min() >= 0 and faces.max() < n), "faces index outside the spectral vertices"),
        (np.all(areas > 0), "areas are not positive, one per vertex"),
        (parent.size == 0 or (parent.min() >= 0 and parent.max() < n_vertices), "parent vertices outside the feature mesh"),
        (all(np.all(np.isfinite(a)) for a in (vertices, evals, evecs, weights)), "non-finite values"),
    ]
    for ok, problem in checks:
        if not ok:
            raise ValueError(f"spectral group: {problem}")
    return Spectral(vertices, faces, evals, evecs, areas, parent, weights, refined, coverage, shells)
