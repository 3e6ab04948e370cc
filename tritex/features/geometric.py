"""Geometric per-vertex descriptors that carry across shapes of one category and across tessellations.

Channels, in order (26 with the defaults):
  hks (hks_scales)   heat kernel signature at log-spaced times set by the spectrum,
  wks (wks_scales)   wave kernel signature at log-spaced energies set by the spectrum,
  curvature (len(curvature_scales))  mean curvature diffused over several radii,
  thickness (1)      shape diameter: median distance along rays cast inward in a cone,
  normal (3), position (3).

Why these choices:
- Everything is computed on the mesh welded by position, so UV seams (duplicated vertices)
  neither cut the Laplacian nor change the result; values are mapped back to every copy.
- Time and energy scales come from the eigenvalues, and every channel is standardised with
  area weights, so neither the mesh's scale nor its vertex density moves the numbers.
- Smoothing uses implicit heat diffusion with radii relative to the surface size, which
  converges under refinement; raw per-vertex curvature does not.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from tritex.runtime.progress import stage_bar

DENSE_EIGEN_LIMIT = 500  # below this many vertices solve the eigenproblem densely


def channel_names(cfg) -> list[str]:
    """Names of the geometric channels for `cfg`, in output order."""
    return (
        [f"hks{i}" for i in range(cfg.hks_scales)]
        + [f"wks{i}" for i in range(cfg.wks_scales)]
        + [f"curvature{i}" for i in range(len(cfg.curvature_scales))]
        + ["thickness", "normal_x", "normal_y", "normal_z", "x", "y", "z"]
    )


# ---------------------------------------------------------------------------------------------
# mesh helpers shared with the multi-view backends


def weld(vertices: np.ndarray, faces: np.ndarray, tol: float = 1e-7):
    """Merge vertices that share a position (to `tol` times the bounding-box size).

    Returns (welded vertices (W, 3), welded faces (F', 3) without degenerate faces,
    index (V,) mapping every original vertex to its welded one).
    """
    vertices = np.asarray(vertices, np.float64)
    extent = float(np.ptp(vertices, axis=0).max()) if len(vertices) else 1.0
    key = np.round(vertices / (max(extent, 1e-12) * tol)).astype(np.int64)
    _, first, index = np.unique(key, axis=0, return_index=True, return_inverse=True)
    index = index.reshape(-1)
    welded_faces = index[np.asarray(faces, np.int64)]
    ok = (
        (welded_faces[:, 0] != welded_faces[:, 1])
        & (welded_faces[:, 1] != welded_faces[:, 2])
        & (welded_faces[:, 0] != welded_faces[:, 2])
    )
    return vertices[first], welded_faces[ok], index


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Barycentric vertex areas (one third of every adjacent face), (V,)."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return np.bincount(faces.reshape(-1), weights=np.repeat(area / 3, 3), minlength=len(vertices))


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3); isolated vertices get zeros."""
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    acc = np.zeros((len(vertices), 3))
    for k in range(3):
        np.add.at(acc, faces[:, k], fn)
    return acc / np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-20)


def standardize(x: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Zero mean, unit standard deviation per column under `weights` (e.g. vertex areas).

    Constant columns become zeros instead of dividing by zero.
    """
    x = np.asarray(x, np.float64)
    w = np.ones(len(x)) if weights is None else np.asarray(weights, np.float64)
    w = w / max(w.sum(), 1e-300)
    mean = w @ x
    std = np.sqrt(w @ (x - mean) ** 2)
    scale = np.where(std > 1e-12 * np.maximum(np.abs(mean), 1.0), std, np.inf)
    return (x - mean) / scale


def fill_from_nearest(values: np.ndarray, points: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Rows where `known` is False copy the row of the nearest known point."""
    if known.all() or not known.any():
        return values
    out = values.copy()
    _, nearest = cKDTree(points[known]).query(points[~known])
    out[~known] = values[known][nearest]
    return out


# ---------------------------------------------------------------------------------------------
# spectral descriptors


def laplacian(vertices: np.ndarray, faces: np.ndarray):
    """Robust (intrinsic Delaunay, tufted cover) cotan Laplacian L (PSD) and lumped mass M."""
    import robust_laplacian

    L, M = robust_laplacian.mesh_laplacian(np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
    return sp.csc_matrix(L), sp.csc_matrix(M)


def eigenpairs(L, M, k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The k smallest generalised eigenpairs of L phi = lambda M phi, M-orthonormal.

    Shift-invert just below zero handles the null space (one zero per component); a fixed
    start vector makes ARPACK deterministic. Small meshes are solved densely.
    """
    from scipy.linalg import eigh
    from scipy.sparse.linalg import eigsh

    n = L.shape[0]
    if n <= DENSE_EIGEN_LIMIT:
        evals, evecs = eigh(L.toarray(), M.toarray())
        k = min(k, n)
        evals, evecs = evals[:k], evecs[:, :k]
    else:
        k = min(k, n - 2)
        v0 = np.random.default_rng(seed).standard_normal(n)
        evals, evecs = eigsh(L, k=k, M=M, sigma=-0.01, v0=v0)
        order = np.argsort(evals)
        evals, evecs = evals[order], evecs[:, order]
    return np.maximum(evals, 0.0), evecs


def _nonzero_range(evals: np.ndarray) -> tuple[float, float]:
    """Smallest and largest eigenvalue above the null space."""
    top = float(evals.max())
    positive = evals[evals > 1e-8 * top] if top > 0 else evals[:0]
    if len(positive) == 0:
        return 1.0, 1.0
    return float(positive.min()), float(positive.max())


def heat_kernel_signature(evals: np.ndarray, evecs: np.ndarray, n_scales: int) -> np.ndarray:
    """HKS(x, t) = sum_i exp(-lambda_i t) phi_i(x)^2 at times log-spaced over
    [4 ln 10 / lambda_max, 4 ln 10 / lambda_min] (Sun et al. 2009), so scale cancels."""
    lo, hi = _nonzero_range(evals)
    times = np.geomspace(4 * np.log(10) / hi, 4 * np.log(10) / lo, n_scales)
    return (evecs**2) @ np.exp(-np.outer(evals, times))


def wave_kernel_signature(evals: np.ndarray, evecs: np.ndarray, n_scales: int) -> np.ndarray:
    """WKS(x, e) = sum_i phi_i(x)^2 g_i(e) / sum_i g_i(e), g_i Gaussian in log(lambda_i)
    (Aubry et al. 2011), energies spread over the log spectrum; null modes excluded."""
    lo, hi = _nonzero_range(evals)
    keep = evals >= lo
    log_l = np.log(evals[keep])
    energies = np.linspace(np.log(lo), np.log(hi), n_scales)
    sigma = 1.5 * max(np.log(hi) - np.log(lo), 1e-6) / max(n_scales - 1, 1)
    g = np.exp(-((energies[None, :] - log_l[:, None]) ** 2) / (2 * sigma**2))
    return (evecs[:, keep] ** 2) @ g / np.maximum(g.sum(axis=0), 1e-300)


def diffuse(L, M, values: np.ndarray, radii: list[float]) -> list[np.ndarray]:
    """Implicit heat diffusion (M + t L) u = M f for t = radius^2 / 4, one solve per radius."""
    from scipy.sparse.linalg import splu

    out = []
    rhs = M @ values
    for r in radii:
        lu = splu(sp.csc_matrix(M + (r * r / 4.0) * L))
        out.append(lu.solve(rhs))
    return out


def mean_curvature(L, M, vertices: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Signed mean curvature H = 0.5 <M^-1 L x, n> (positive on a sphere with outward normals),
    clipped to its 1st-99th percentile so a few degenerate vertices cannot dominate."""
    mass = np.maximum(M.diagonal(), 1e-300)
    hn = (L @ vertices) / mass[:, None]
    h = 0.5 * np.einsum("ij,ij->i", hn, normals)
    lo, hi = np.percentile(h, [1, 99])
    return np.clip(h, lo, hi)


# ---------------------------------------------------------------------------------------------
# thickness


def cone_directions(n: int, half_angle_deg: float) -> np.ndarray:
    """(n, 3) unit vectors around +Z: the axis, then a golden-angle spiral over the cap."""
    if n <= 1:
        return np.array([[0.0, 0.0, 1.0]])
    i = np.arange(n - 1) + 0.5
    cos_max = np.cos(np.radians(half_angle_deg))
    z = 1 - (1 - cos_max) * i / (n - 1)
    r = np.sqrt(np.maximum(1 - z**2, 0))
    phi = np.pi * (3 - np.sqrt(5)) * i
    spiral = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    return np.vstack([[0.0, 0.0, 1.0], spiral])


def _frames(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to each row of `axis` (N, 3)."""
    helper = np.where(np.abs(axis[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(axis, helper)
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-20)
    return u, np.cross(axis, u)


def thickness(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, n_rays: int, half_angle_deg: float):
    """Shape diameter function: median hit distance of rays cast inward (-normal) in a cone.

    Returns (thickness (V,), hit (V,) bool); vertices whose rays all escape (open surfaces)
    have hit False and thickness 0.
    """
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    tm = trimesh.Trimesh(vertices, faces, process=False)
    intersector = RayMeshIntersector(tm)
    cone = cone_directions(n_rays, half_angle_deg)
    inward = -normals
    u, v = _frames(inward)
    dirs = cone[None, :, 0:1] * u[:, None] + cone[None, :, 1:2] * v[:, None] + cone[None, :, 2:3] * inward[:, None]
    dirs = dirs.reshape(-1, 3)
    dirs /= np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-20)
    start = np.repeat(vertices, len(cone), axis=0)
    eps = 1e-6 * float(np.ptp(vertices, axis=0).max())
    tri, ray, loc = intersector.intersects_id(start + eps * dirs, dirs, multiple_hits=False, return_locations=True)
    dist = np.full(len(dirs), np.nan)
    dist[ray] = np.linalg.norm(loc - start[ray], axis=1)
    dist = dist.reshape(len(vertices), len(cone))
    hit = np.isfinite(dist).any(axis=1)
    out = np.zeros(len(vertices))
    out[hit] = np.nanmedian(dist[hit], axis=1)
    return out, hit


def reusable_eigenpairs(spectral, n_welded: int, k: int):
    """The first `k` eigenpairs when `spectral` was solved on exactly the welded feature mesh, else None.

    That holds when the mesh is one shell and was not refined; the vertex order is the same
    because both come from `geometric.weld` and the same compaction.
    """
    if spectral is None or spectral.refined or spectral.shells != 1 or len(spectral.vertices) != n_welded:
        return None
    if len(spectral.evals) < min(k, n_welded - 2):
        return None
    return spectral.evals[:k], spectral.evecs[:, :k]


# ---------------------------------------------------------------------------------------------
# the backend


def geometric_features(mesh, cfg, spectral=None) -> np.ndarray:
    """(V, 26 by default) float32 geometric descriptors of `mesh`; see the module docstring.

    `spectral` (`tritex.features.spectral.Spectral` of the same mesh) lends its eigenpairs
    when it was solved on this very mesh, so the eigenproblem is solved once per mesh.
    """
    welded, wfaces, index = weld(mesh.vertices, mesh.faces)
    if len(wfaces) == 0:
        raise ValueError("mesh has no non-degenerate faces after welding duplicate vertices")
    used = np.unique(wfaces)
    compact = np.full(len(welded), -1, np.int64)
    compact[used] = np.arange(len(used))
    verts, faces = welded[used], compact[wfaces]

    steps = stage_bar(None, "geometric: laplacian, eigenpairs, curvature, thickness", total=4)
    L, M = laplacian(verts, faces)
    normals = vertex_normals(verts, faces)
    areas = vertex_areas(verts, faces)
    size = np.sqrt(max(areas.sum(), 1e-300))
    radii = [s * size for s in cfg.curvature_scales]
    steps.update()

    reused = reusable_eigenpairs(spectral, len(verts), cfg.eig_pairs)
    evals, evecs = reused if reused is not None else eigenpairs(L, M, cfg.eig_pairs, cfg.seed)
    hks = heat_kernel_signature(evals, evecs, cfg.hks_scales)
    wks = wave_kernel_signature(evals, evecs, cfg.wks_scales)
    steps.update()
    curvature = diffuse(L, M, mean_curvature(L, M, verts, normals), radii)
    steps.update()
    thick, hit = thickness(verts, faces, normals, cfg.sdf_rays, cfg.sdf_cone_deg)
    thick = fill_from_nearest(thick[:, None], verts, hit)[:, 0]
    thick = diffuse(L, M, thick, radii[:1])[0]
    steps.update()
    steps.close()

    lo, hi = verts.min(axis=0), verts.max(axis=0)
    position = (verts - (lo + hi) / 2) / max(float((hi - lo).max()), 1e-12)
    channels = np.column_stack([hks, wks, *curvature, thick, normals, position])
    channels = standardize(channels, areas)

    # Back to the input's vertices: seam copies share their welded value, vertices in no face
    # take the nearest surface vertex's value.
    full = np.zeros((len(welded), channels.shape[1]))
    full[used] = channels
    known = np.zeros(len(welded), bool)
    known[used] = True
    full = fill_from_nearest(full, welded, known)
    return full[index].astype(np.float32)
