"""Dense correspondence: a globally consistent map from a target's surface onto its source's.

Why: per-point features are locally ambiguous (left and right, along a smooth body), so a
lookup picks the wrong point and a regression averages. A functional map is fitted for the
whole shape at once, and a texture copied through a precise map keeps the source's texels.

How (the machinery is pyFM's, `pyfmaps` on PyPI):
1. Descriptors: the configured features without the geometric backend's frame channels
   (normals, positions), read at the spectral vertices, reduced by a PCA fitted on the source
   when wide (diff3f's 2048 channels).
2. A functional map of size `k_init` from descriptor preservation, commutativity with the
   Laplacian and with the descriptors, and the orientation-preserving term (Ren et al. 2018),
   which stops left/right flips on symmetric shapes.
3. ZoomOut (Melzi et al. 2019) to `k_final` >= 100 eigenfunctions.
4. A second start: the target aligned to the source by a trimmed similarity fit of the first
   map, then nearest points, refined by the same ZoomOut. It wins where the shape is stretched
   in a way no isometry explains (anisotropic scale). The map with fewer torn edges is kept.
5. Precise: each target vertex is projected, in the spectral embedding, onto the source
   triangles around its nearest vertex (Ezuz & Ben-Chen 2017, restricted to the 1-ring), so it
   maps to a source face and barycentrics rather than to a vertex.
Points between target vertices are interpolated inside their target triangle (`pull_back`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import scipy.sparse as sp

from .features import FRAME_CHANNELS
from .features.spectral import Spectral, locate

MAP_FORMAT = "tritex-map/1"
TORN_RATIO = 4.0  # an edge stretched or shrunk by more than this factor is torn


@dataclass
class MapSettings:
    k_init: int = 20
    k_final: int = 150
    zoomout_step: int = 5
    orientation_weight: float = 10.0
    descriptor_weight: float = 0.1
    laplacian_weight: float = 1e-3
    commutativity_weight: float = 1.0
    descriptor_dims: int = 32
    subsample: int = 3000  # ZoomOut's nearest-neighbour steps on this many farthest points
    trim: float = 0.2  # share of the worst correspondences the similarity fit ignores


@dataclass
class DenseMap:
    """Every target spectral vertex mapped onto the source's spectral mesh, plus the fit behind it."""

    target_vertices: np.ndarray  # (n2, 3) the target's spectral vertices
    source_face: np.ndarray  # (n2,) face of the source's spectral mesh
    source_bary: np.ndarray  # (n2, 3) barycentrics in it
    source_points: np.ndarray  # (n2, 3) the mapped points (normalized source frame)
    fmap: np.ndarray  # (k2, k1) functional map, source basis -> target basis
    target_to_source: np.ndarray  # (4, 4) trimmed similarity fit (rotation, uniform scale, translation)
    start: str  # "intrinsic" or "aligned": which start won
    torn: float  # share of target edges the map tears
    warnings: list[str] = field(default_factory=list)


# ---------------------------------------------------------------------------------------------
# descriptors


def descriptors(features: np.ndarray, channels: list[str], spectral: Spectral) -> np.ndarray:
    """The intrinsic feature channels read at the spectral vertices (n, d)."""
    keep = [i for i, name in enumerate(channels) if name not in FRAME_CHANNELS]
    if not keep:
        raise ValueError("the features have no intrinsic channels to build a correspondence from")
    return spectral.at_vertices(np.asarray(features, np.float64)[:, keep])


def paired_descriptors(source: np.ndarray, target: np.ndarray, dims: int) -> tuple[np.ndarray, np.ndarray]:
    """Source and target descriptors in one basis: a PCA fitted on the source when wider than `dims`."""
    mean = source.mean(axis=0)
    scale = source.std(axis=0)
    scale = np.where(scale > 1e-12, scale, 1.0)
    a, b = (source - mean) / scale, (target - mean) / scale
    if a.shape[1] > dims:
        _, _, vt = np.linalg.svd(a - a.mean(axis=0), full_matrices=False)
        a, b = a @ vt[:dims].T, b @ vt[:dims].T
    shift = 1e-3 - min(a.min(), b.min())  # one shift for both: descriptors stay comparable
    return a + shift, b + shift


# ---------------------------------------------------------------------------------------------
# similarity fit


def similarity_fit(points: np.ndarray, targets: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """4x4 rotation * uniform scale + translation taking `points` onto `targets` (Umeyama 1991)."""
    w = np.ones(len(points)) if weights is None else np.asarray(weights, np.float64)
    w = w / max(w.sum(), 1e-300)
    mu_p, mu_t = w @ points, w @ targets
    p, t = points - mu_p, targets - mu_t
    cov = (t * w[:, None]).T @ p
    u, s, vt = np.linalg.svd(cov)
    d = np.eye(3)
    d[2, 2] = np.sign(np.linalg.det(u @ vt)) or 1.0
    rot = u @ d @ vt
    var = float(w @ (p**2).sum(axis=1))
    scale = float(np.trace(np.diag(s) @ d) / max(var, 1e-300))
    out = np.eye(4)
    out[:3, :3] = scale * rot
    out[:3, 3] = mu_t - scale * rot @ mu_p
    return out


def trimmed_similarity(points, targets, weights=None, trim: float = 0.2, rounds: int = 4) -> np.ndarray:
    """`similarity_fit` that drops the worst `trim` share of pairs and refits, a few rounds."""
    w = np.ones(len(points)) if weights is None else np.asarray(weights, np.float64)
    keep = np.ones(len(points), bool)
    for _ in range(rounds):
        fit = similarity_fit(points[keep], targets[keep], w[keep])
        residual = np.linalg.norm(apply(fit, points) - targets, axis=1)
        keep = residual <= np.quantile(residual, 1.0 - trim)
    return fit


def apply(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    return np.asarray(points, np.float64) @ transform[:3, :3].T + transform[:3, 3]


def rotation_angle_deg(transform: np.ndarray) -> float:
    """Angle of the rotation part of a similarity transform."""
    m = transform[:3, :3]
    rot = m / np.cbrt(max(abs(np.linalg.det(m)), 1e-300))
    return float(np.degrees(np.arccos(np.clip((np.trace(rot) - 1) / 2, -1, 1))))


# ---------------------------------------------------------------------------------------------
# the map


def torn_fraction(target: Spectral, mapped: np.ndarray) -> float:
    """Share of target edges whose mapped length differs from the median stretch by > TORN_RATIO.

    A map that flips or jumps tears many edges; a smooth one tears almost none. Measured on
    deformed copies (bend, anisotropic scale), it ranks the two starts the way the true error does.
    """
    f = target.faces
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    before = np.linalg.norm(target.vertices[edges[:, 0]] - target.vertices[edges[:, 1]], axis=1)
    after = np.linalg.norm(mapped[edges[:, 0]] - mapped[edges[:, 1]], axis=1)
    ratio = np.log((after + 1e-12) / (before + 1e-12))
    return float(np.mean(np.abs(ratio - np.median(ratio)) > np.log(TORN_RATIO)))


def _pyfm_mesh(spectral: Spectral, k: int):
    from pyFM.mesh import TriMesh

    mesh = TriMesh(spectral.vertices, spectral.faces)
    mesh.eigenvalues = spectral.evals[:k]
    mesh.eigenvectors = spectral.evecs[:, :k]
    mesh.mass = sp.diags(spectral.areas).tocsc()
    return mesh


def farthest_points(points: np.ndarray, count: int) -> np.ndarray:
    """Indices of `count` points spread by farthest-point sampling (Euclidean, from the first point)."""
    if count >= len(points):
        return np.arange(len(points))
    chosen = np.zeros(count, np.int64)
    dist = np.linalg.norm(points - points[0], axis=1)
    for i in range(1, count):
        chosen[i] = int(np.argmax(dist))
        dist = np.minimum(dist, np.linalg.norm(points - points[chosen[i]], axis=1))
    return chosen


def nearest_rows(query: np.ndarray, reference: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Index of the nearest `reference` row for every `query` row, by BLAS brute force in chunks
    (KD-trees are slow in 100+ dimensions)."""
    ref_sq = (reference**2).sum(axis=1)
    out = np.empty(len(query), np.int64)
    for lo in range(0, len(query), chunk):
        q = query[lo : lo + chunk]
        out[lo : lo + chunk] = np.argmin(ref_sq[None, :] - 2.0 * q @ reference.T, axis=1)
    return out


def vertex_map(fm: np.ndarray, source: Spectral, target: Spectral, rows=None, cols=None) -> np.ndarray:
    """Target vertex (or `rows` of them) -> nearest source vertex (among `cols`) in the spectral embedding."""
    k2, k1 = fm.shape
    emb_source = source.evecs[:, :k1] @ fm.T
    emb_target = target.evecs[:, :k2]
    rows = np.arange(len(target.vertices)) if rows is None else rows
    cols = np.arange(len(source.vertices)) if cols is None else cols
    return cols[nearest_rows(emb_target[rows], emb_source[cols])]


def zoomout(fm0: np.ndarray, source: Spectral, target: Spectral, k_final: int, settings: MapSettings) -> np.ndarray:
    """ZoomOut (Melzi et al. 2019): alternate the vertex map and a functional map one basis size larger.

    On farthest-point subsets of both meshes, with the functional map fitted by least squares on
    the subset, as pyFM's `zoomout_refine(subsample=...)` does; pyFM picks the subsets by geodesic
    farthest points (40 s for 3000 points here), so Euclidean ones are used.
    """
    rows = farthest_points(target.vertices, settings.subsample)
    cols = farthest_points(source.vertices, settings.subsample)
    weight = np.sqrt(target.areas[rows])[:, None]  # the area-weighted fit pyFM uses on whole meshes
    fm = fm0
    for k in list(range(fm0.shape[0] + settings.zoomout_step, k_final, settings.zoomout_step)) + [k_final]:
        p2p = vertex_map(fm, source, target, rows, cols)
        fm = np.linalg.lstsq(weight * target.evecs[rows, :k], weight * source.evecs[p2p, :k], rcond=None)[0]
    return fm


def _nearest_vertices(query: np.ndarray, reference: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    return cKDTree(reference).query(query)[1]


def functional_map(source: Spectral, source_desc: np.ndarray, target: Spectral, target_desc: np.ndarray,
                   settings: MapSettings = MapSettings()) -> tuple[np.ndarray, str, float, np.ndarray]:
    """(fmap, start, torn share, vertex map target -> source vertex) after both starts; see the module docstring."""
    from pyFM.functional import FunctionalMapping

    k_final = int(min(settings.k_final, len(source.evals), len(target.evals)))
    k_init = int(min(settings.k_init, k_final))
    model = FunctionalMapping(_pyfm_mesh(source, k_final), _pyfm_mesh(target, k_final))
    a, b = paired_descriptors(source_desc, target_desc, settings.descriptor_dims)
    model.add_descriptors(a, b)
    model.fit(K=(k_init, k_init), w_descr=settings.descriptor_weight, w_lap=settings.laplacian_weight,
              w_dcomm=settings.commutativity_weight, w_orient=settings.orientation_weight)
    candidates = []
    intrinsic = zoomout(model.FM_12, source, target, k_final, settings)
    p2p = vertex_map(intrinsic, source, target)
    candidates.append(("intrinsic", intrinsic, p2p))
    align = trimmed_similarity(target.vertices, source.vertices[p2p], target.areas, settings.trim)
    start = _nearest_vertices(apply(align, target.vertices), source.vertices)
    fm0 = np.linalg.lstsq(target.evecs[:, :k_init], source.evecs[start, :k_init], rcond=None)[0]
    aligned = zoomout(fm0, source, target, k_final, settings)
    candidates.append(("aligned", aligned, vertex_map(aligned, source, target)))
    scored = [(torn_fraction(target, source.vertices[m]), name, fm, m) for name, fm, m in candidates]
    torn, name, fm, p2p = min(scored, key=lambda s: s[0])
    return fm, name, torn, p2p


def _vertex_faces(n_vertices: int, faces: np.ndarray):
    """CSR adjacency vertex -> incident faces."""
    rows = faces.reshape(-1)
    cols = np.repeat(np.arange(len(faces)), 3)
    return sp.csr_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(n_vertices, len(faces)))


def project_to_triangles(p, a, b, c):
    """Closest point of each row of `p` on triangle (a, b, c), in any dimension: (bary (N, 3), squared distance (N,))."""
    e0, e1, d = b - a, c - a, p - a
    a00, a01, a11 = (e0 * e0).sum(1), (e0 * e1).sum(1), (e1 * e1).sum(1)
    b0, b1, dd = (e0 * d).sum(1), (e1 * d).sum(1), (d * d).sum(1)

    def dist2(s, t):
        return dd - 2 * (s * b0 + t * b1) + s * s * a00 + 2 * s * t * a01 + t * t * a11

    det = np.maximum(a00 * a11 - a01 * a01, 1e-300)
    s = (a11 * b0 - a01 * b1) / det
    t = (a00 * b1 - a01 * b0) / det
    options = [(s, t, (s >= 0) & (t >= 0) & (s + t <= 1))]
    u = np.clip(b0 / np.maximum(a00, 1e-300), 0, 1)  # edge a-b
    options.append((u, np.zeros_like(u), None))
    u = np.clip(b1 / np.maximum(a11, 1e-300), 0, 1)  # edge a-c
    options.append((np.zeros_like(u), u, None))
    ebc = a11 - 2 * a01 + a00  # |c - b|^2
    u = np.clip(((b1 - b0) - (a01 - a00)) / np.maximum(ebc, 1e-300), 0, 1)  # edge b-c: b + u (c - b)
    options.append((1 - u, u, None))
    best_s, best_t = np.zeros_like(s), np.zeros_like(t)
    best = np.full_like(s, np.inf)
    for cs, ct, valid in options:
        dist = dist2(cs, ct)
        if valid is not None:
            dist = np.where(valid, dist, np.inf)
        better = dist < best
        best_s, best_t, best = np.where(better, cs, best_s), np.where(better, ct, best_t), np.where(better, dist, best)
    bary = np.stack([1 - best_s - best_t, best_s, best_t], axis=1)
    return np.clip(bary, 0, 1), np.maximum(best, 0)


def precise_map(source: Spectral, target: Spectral, fm: np.ndarray, p2p: np.ndarray, chunk: int = 20000):
    """Each target vertex onto the source triangle around its mapped vertex nearest in the spectral
    embedding: (face (n2,), bary (n2, 3)).

    pyFM's global precise map (`get_precise_map`) searches every triangle and took 5 s for a
    5k-vertex pair here; the map's own vertex is already right, so the 1-ring around it is
    searched instead, which takes a fraction of a second.
    """
    k2, k1 = fm.shape
    emb_source = source.evecs[:, :k1] @ fm.T  # (n1, k2)
    emb_target = target.evecs[:, :k2]
    adjacency = _vertex_faces(len(source.vertices), source.faces)
    face_out = np.zeros(len(p2p), np.int64)
    bary_out = np.zeros((len(p2p), 3))
    for lo in range(0, len(p2p), chunk):
        rows = np.arange(lo, min(lo + chunk, len(p2p)))
        ring = adjacency[p2p[rows]].tocoo()
        owner, cand = rows[ring.row], ring.col
        tri = source.faces[cand]
        bary, dist = project_to_triangles(emb_target[owner], emb_source[tri[:, 0]], emb_source[tri[:, 1]], emb_source[tri[:, 2]])
        order = np.lexsort((dist, owner))  # per owner, the nearest candidate first
        first = order[np.r_[True, owner[order][1:] != owner[order][:-1]]]
        face_out[owner[first]] = cand[first]
        bary_out[owner[first]] = bary[first]
    return face_out, bary_out


def fit_map(source: Spectral, source_desc: np.ndarray, target: Spectral, target_desc: np.ndarray,
            settings: MapSettings = MapSettings()) -> DenseMap:
    """The dense map target -> source; see the module docstring."""
    fm, start, torn, p2p = functional_map(source, source_desc, target, target_desc, settings)
    face, bary = precise_map(source, target, fm, p2p)
    points = np.einsum("nk,nkd->nd", bary, source.vertices[source.faces[face]])
    fit = trimmed_similarity(target.vertices, points, target.areas, settings.trim)
    warnings = []
    if torn > 0.3:
        warnings.append(f"the map tears {100 * torn:.0f}% of the target's edges: parts may land on the wrong part")
    return DenseMap(target.vertices, face, bary, points, fm, fit, start, torn, warnings)


# ---------------------------------------------------------------------------------------------
# pulling points back through the map


def pull_back(dense: DenseMap, target: Spectral, points: np.ndarray) -> np.ndarray:
    """Source points for query points on the target (both normalized frames), (N, 3).

    A query point is located in its target triangle; its image interpolates the images of the
    triangle's corners. Where the map tears the triangle (its corners' images spread more than
    TORN_RATIO times the corners themselves, scaled by the map's overall stretch), the corner
    nearest the query point is used instead, so no point is sent into the space between two parts.
    """
    face, bary = locate(target.vertices, target.faces, points)
    corners = dense.source_points[target.faces[face]]  # (N, 3, 3)
    mapped = np.einsum("nk,nkd->nd", bary, corners)
    own = target.vertices[target.faces[face]]

    def spread(tri):
        return np.linalg.norm(tri - tri.mean(axis=1, keepdims=True), axis=2).max(axis=1)

    stretch = float(np.cbrt(abs(np.linalg.det(dense.target_to_source[:3, :3])))) or 1.0
    torn = spread(corners) > TORN_RATIO * stretch * spread(own) + 1e-9
    if torn.any():
        mapped[torn] = corners[torn, np.argmax(bary[torn], axis=1)]
    return mapped


# ---------------------------------------------------------------------------------------------
# map files (results/maps/{category}/{source}/{target}.h5)


def write_map(path, dense: DenseMap, attrs: dict | None = None) -> None:
    import json

    import h5py

    from .atomic import atomic_path

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("target_vertices", data=dense.target_vertices.astype(np.float64))
            f.create_dataset("source_face", data=dense.source_face.astype(np.int32))
            f.create_dataset("source_bary", data=dense.source_bary.astype(np.float64))
            f.create_dataset("source_points", data=dense.source_points.astype(np.float64))
            f.create_dataset("fmap", data=dense.fmap.astype(np.float64))
            f.create_dataset("target_to_source", data=dense.target_to_source.astype(np.float64))
            f.attrs["format"] = MAP_FORMAT
            f.attrs["start"] = dense.start
            f.attrs["torn"] = float(dense.torn)
            f.attrs["warnings"] = json.dumps(dense.warnings)
            for key, value in (attrs or {}).items():
                f.attrs[key] = value


def read_map(path) -> DenseMap:
    """A map file, checked: MeshError names the file on anything missing, malformed or out of range."""
    import json

    import h5py

    from .errors import MeshError

    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != MAP_FORMAT:
                raise MeshError(path, f"not a tritex map file (expected format {MAP_FORMAT})")
            data = {k: np.asarray(f[k][()]) for k in ("target_vertices", "source_face", "source_bary", "source_points",
                                                         "fmap", "target_to_source")}
            start, torn = str(f.attrs["start"]), float(f.attrs["torn"])
            warnings = json.loads(f.attrs.get("warnings", "[]"))
    except MeshError:
        raise
    except Exception as exc:
        raise MeshError(path, f"not a readable map file ({type(exc).__name__})") from None
    n = len(data["target_vertices"])
    shapes_ok = (data["target_vertices"].shape == (n, 3) and data["source_face"].shape == (n,)
                 and data["source_bary"].shape == (n, 3) and data["source_points"].shape == (n, 3)
                 and data["target_to_source"].shape == (4, 4) and data["fmap"].ndim == 2)
    if not shapes_ok:
        raise MeshError(path, "map datasets have inconsistent shapes")
    if not all(np.all(np.isfinite(data[k])) for k in ("target_vertices", "source_bary", "source_points", "target_to_source")):
        raise MeshError(path, "map holds non-finite values")
    return DenseMap(data["target_vertices"].astype(np.float64), data["source_face"].astype(np.int64),
                    data["source_bary"].astype(np.float64), data["source_points"].astype(np.float64),
                    data["fmap"].astype(np.float64), data["target_to_source"].astype(np.float64), start, torn,
                    [str(w) for w in warnings])


def settings_attrs(settings: MapSettings) -> dict:
    import json

    return {"settings": json.dumps(asdict(settings), sort_keys=True)}
