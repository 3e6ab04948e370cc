"""Dense correspondence: a globally consistent map from a target's surface onto its source's.

Why: per-point features are locally ambiguous (left and right, along a smooth body), so a
lookup picks the wrong point and a regression averages. A functional map is fitted for the
whole shape at once, and a texture copied through a precise map keeps the source's texels.

How (the machinery is pyFM's, `pyfmaps` on PyPI):
1. Descriptors: the configured features without the geometric backend's frame channels (normals,
   positions) read there, and, unless `correspond.learned` is `none`, ULRSSM's learned features at the
   spectral vertices (`tritex.features.learned`) beside them; each reduced by a PCA fitted on the
   source when wide (256 learned channels, diff3f's 2048). Steps 2-4 run once per descriptor.
2. A functional map of size `k_init` from descriptor preservation, commutativity with the
   Laplacian and with the descriptors, and the orientation-preserving term (Ren et al. 2018),
   which stops left/right flips on symmetric shapes.
3. ZoomOut (Melzi et al. 2019) to `k_final` >= 100 eigenfunctions.
4. Precise: each target vertex is projected, in the spectral embedding, onto the source triangles
   around its nearest vertex (Ezuz & Ben-Chen 2017, restricted to the 1-ring), so it maps to a
   source face and barycentrics rather than to a vertex. A trimmed similarity fit of that map is
   the intrinsic start.
5. Registration (`tritex.transfer.register`): the target is deformed onto the source from each start:
   the intrinsic one, the learned one (the same from the learned descriptor's map) and the canonical
   one (the normalized frames as they are, the boxes' proportions matched axis by axis: meshes of a
   category face the same way once normalized, the paper's own assumption). The start whose
   registration ends at the lower energy wins: that criterion is the registration's own and favours
   none. A turned target's canonical start ends far off, and so does its learned one: the `smal`
   checkpoint reads positions in the canonical frame (benchmarks/results/correspondence.json, rotate).
   The target's loose pieces are registered with its largest one (`register_pieces`), each moving as
   the body beside it does.
6. Pieces (`tritex.transfer.pieces`): every target piece is matched to the source pieces it may take
   colours from. A target point then maps, through the deformation, to its closest point on those
   pieces of the source's surface (`deformed_points`, `MapLookup` in `tritex.transfer.fmap_field`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from tritex.features import FRAME_CHANNELS
from tritex.features.spectral import Spectral, locate
from tritex.transfer.pieces import MAX_PIECES, closest_on_pieces, match_pieces, piece_labels, with_loose_pieces
from tritex.transfer.register import RegisterSettings, apply_affine, nearest_rows_of, register_starts, source_surface, tips

MAP_FORMAT = "tritex-map/3"  # 3: records its descriptor
TORN_RATIO = 4.0  # an edge stretched or shrunk by more than this factor is torn
TORN_SHARE = 0.2  # over this share of torn edges the map warns: above every pair of the keypoint benchmark, whose
# wrong maps tear no more edges than its right ones (docs/results.md: the torn line); the most torn pair, a right one, tore 17 %
# A map is fitted on each mesh's largest connected piece; below this share of the area there is too little
# to map, and the similarity fit of that piece collapses the rest. Every mesh of resources/ has at least
# 51% in one piece (Kenney's character, 11 pieces); a soup of N loose triangles has 1/N.
MIN_MAPPED_SHARE = 0.1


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
    starts: tuple[str, ...] = ("canonical", "intrinsic", "learned")  # the registration's starts (STARTS; learned: with learned rows)
    snap_reach: float = 0.03  # spectral images this close to the registration's may replace them (`snapped`)
    register_pieces: bool = True  # the loose pieces registered with the body (`tritex.transfer.pieces.with_loose_pieces`)
    register: RegisterSettings = field(default_factory=RegisterSettings)


@dataclass
class DenseMap:
    """The target deformed onto its source, and every target spectral vertex's image on the source."""

    target_vertices: np.ndarray  # (n2, 3) the target's spectral vertices
    source_face: np.ndarray  # (n2,) face of the source's feature mesh each target spectral vertex maps to
    source_bary: np.ndarray  # (n2, 3) barycentrics in it
    source_points: np.ndarray  # (n2, 3) the mapped points (normalized source frame)
    fmap: np.ndarray  # (k2, k1) functional map, source basis -> target basis
    target_to_source: np.ndarray  # (4, 4) trimmed similarity fit of the deformation (rotation, uniform scale, translation)
    start: str  # the start whose registration won (STARTS)
    torn: float  # share of target edges the map tears
    affine: np.ndarray  # (4, 4) the registration's affine part
    displacement: np.ndarray  # (n2, 3) and its displacement of each target spectral vertex
    allowed: np.ndarray  # (target pieces, source pieces) bool: where each target piece takes colours (tritex.transfer.pieces)
    energies: dict[str, float] = field(default_factory=dict)  # final registration energy of each start that ran to the end (register_starts)
    residual: float = 0.0  # RMS distance of the winning registration's final pairing
    warnings: list[str] = field(default_factory=list)
    descriptor: str = "axiomatic"  # the spectral map's: the ULRSSM checkpoint whose learned rows it read, or axiomatic
    spectral_points: np.ndarray | None = None  # (n2, 3) the spectral map's images alone, for benchmarks; not saved


def unmappable(coverage: float, shells: int) -> str | None:
    """Why a mesh whose largest piece covers `coverage` of its area (of `shells` pieces) cannot be mapped, or None."""
    if coverage >= MIN_MAPPED_SHARE:
        return None
    return (f"its largest connected piece covers {100 * coverage:.2g}% of its surface ({shells:,} separate pieces), "
            f"under the {100 * MIN_MAPPED_SHARE:g}% a correspondence needs; use method nn or network with align none")


def check_mappable_file(path, limits=None) -> None:
    """Refuse, up front, a mesh file no correspondence can be fitted on (`unmappable`): a soup of loose
    triangles would pass normalize, simplify and minutes of features before the map found it."""
    from tritex.runtime.errors import MeshError
    from tritex.features.spectral import largest_shell
    from tritex.geometry.mesh_io import load_mesh

    mesh = load_mesh(path, limits)
    problem = unmappable(*largest_shell(mesh.vertices, mesh.faces))
    if problem:
        raise MeshError(path, problem)


# ---------------------------------------------------------------------------------------------
# descriptors


def descriptors(features: np.ndarray, channels: list[str], spectral: Spectral) -> np.ndarray:
    """The intrinsic feature channels (not normals, not positions) read at the spectral vertices (n, d)."""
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
        residual = np.linalg.norm(apply_affine(fit, points) - targets, axis=1)
        keep = residual <= np.quantile(residual, 1.0 - trim)
    return fit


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
    """Indices of `count` points spread by farthest-point sampling (Euclidean, from the first point).

    On the coordinates as three contiguous columns, updated in place: the same distances, bit for bit,
    as `np.linalg.norm(points - p, axis=1)`, in a sixth of its time (ZoomOut's 3000 samples of a
    10k-vertex mesh took 0.5 s)."""
    if count >= len(points):
        return np.arange(len(points))
    columns = [np.ascontiguousarray(points[:, axis], np.float64) for axis in range(3)]

    def distance_to(index):
        squares = [column - column[index] for column in columns]
        for square in squares:
            square *= square
        total = squares[0]
        total += squares[1]
        total += squares[2]
        return np.sqrt(total, out=total)

    chosen = np.zeros(count, np.int64)
    dist = distance_to(0)
    for i in range(1, count):
        chosen[i] = int(np.argmax(dist))
        np.minimum(dist, distance_to(chosen[i]), out=dist)
    return chosen


def nearest_rows(query: np.ndarray, reference: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Index of the nearest `reference` row for every `query` row, by BLAS brute force in chunks
    (KD-trees are slow in 100+ dimensions), the squared distances less the query's own norm formed in place, in
    chunks small enough to stay in cache."""
    ref_sq = (reference**2).sum(axis=1)
    out = np.empty(len(query), np.int64)
    for lo in range(0, len(query), chunk):
        score = query[lo : lo + chunk] @ reference.T
        score *= -2.0
        score += ref_sq[None, :]
        out[lo : lo + chunk] = np.argmin(score, axis=1)
    return out


def vertex_map(fm: np.ndarray, source: Spectral, target: Spectral, rows=None, cols=None) -> np.ndarray:
    """Target vertex (or `rows` of them) -> nearest source vertex (among `cols`) in the spectral embedding."""
    k2, k1 = fm.shape
    rows = np.arange(len(target.vertices)) if rows is None else rows
    cols = np.arange(len(source.vertices)) if cols is None else cols
    return cols[nearest_rows(target.evecs[rows, :k2], source.evecs[cols, :k1] @ fm.T)]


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


def functional_map(source: Spectral, source_desc: np.ndarray, target: Spectral, target_desc: np.ndarray,
                   settings: MapSettings = MapSettings()) -> tuple[np.ndarray, np.ndarray]:
    """(fmap, vertex map target -> source vertex): descriptors, orientation term, ZoomOut."""
    from pyFM.functional import FunctionalMapping

    k_final = int(min(settings.k_final, len(source.evals), len(target.evals)))
    k_init = int(min(settings.k_init, k_final))
    model = FunctionalMapping(_pyfm_mesh(source, k_final), _pyfm_mesh(target, k_final))
    a, b = paired_descriptors(source_desc, target_desc, settings.descriptor_dims)
    model.add_descriptors(a, b)
    model.fit(K=(k_init, k_init), w_descr=settings.descriptor_weight, w_lap=settings.laplacian_weight,
              w_dcomm=settings.commutativity_weight, w_orient=settings.orientation_weight)
    fm = zoomout(model.FM_12, source, target, k_final, settings)
    return fm, vertex_map(fm, source, target)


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


def canonical_start(source_vertices: np.ndarray, target_vertices: np.ndarray) -> np.ndarray:
    """The normalized frames as they are, the target's box scaled axis by axis onto the source's box."""
    lo_s, hi_s = source_vertices.min(axis=0), source_vertices.max(axis=0)
    lo_t, hi_t = target_vertices.min(axis=0), target_vertices.max(axis=0)
    scale = np.clip((hi_s - lo_s) / np.maximum(hi_t - lo_t, 1e-9), 1 / 3, 3)
    out = np.eye(4)
    out[:3, :3] = np.diag(scale)
    out[:3, 3] = (lo_s + hi_s) / 2 - scale * (lo_t + hi_t) / 2
    return out


# A start of the registration: (source feature mesh vertices, target feature mesh vertices, the fit of its
# spectral map, None for a start without one) -> 4x4.
STARTS = {
    "canonical": lambda source_vertices, target_vertices, intrinsic: canonical_start(source_vertices, target_vertices),
    "intrinsic": lambda source_vertices, target_vertices, intrinsic: intrinsic,
    "learned": lambda source_vertices, target_vertices, intrinsic: intrinsic,  # the learned descriptor's intrinsic fit
}


def deformed_points(dense: DenseMap, target: Spectral, points: np.ndarray) -> np.ndarray:
    """Target points (any piece) in the source's frame: the affine part, plus the displacement at each
    point's closest place on the target's spectral mesh (a loose piece moves with the body beside it)."""
    face, bary = locate(target.vertices, target.faces, points)
    return apply_affine(dense.affine, points) + np.einsum("nk,nkd->nd", bary, dense.displacement[target.faces[face]])


def snapped(target: Spectral, reg, intrinsic: np.ndarray, settings: "MapSettings") -> np.ndarray:
    """The registration's displacement, each vertex moved on to the spectral map's image where that image
    lies within `snap_reach` of the registration's, unless the start already lay on the source (no
    deformation bettered it).

    Where two meshes are nearly isometric (a bent copy), the spectral map is the more precise of the two:
    the registration slides a little along featureless surfaces. Where the spectral map swaps parts, its
    images lie far off and the registration's stand. A target that the registration lays on the source
    (a remeshed copy, an anisotropic scaling) is mapped exactly by closest points, and keeps them.
    """
    moved = reg.deformed(target.vertices)
    if reg.kept_start:
        return reg.displacement
    agree = np.linalg.norm(intrinsic - moved, axis=1) < settings.snap_reach
    return reg.displacement + np.where(agree[:, None], intrinsic - moved, 0.0)


def spectral_images(source: Spectral, source_desc: np.ndarray, target: Spectral, target_desc: np.ndarray,
                    settings: "MapSettings") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(functional map, source face, barycentrics, point) of each target spectral vertex: the spectral map
    from one pair of descriptors (steps 2-4)."""
    fm, p2p = functional_map(source, source_desc, target, target_desc, settings)
    face, bary = precise_map(source, target, fm, p2p)
    return fm, face, bary, np.einsum("nk,nkd->nd", bary, source.vertices[source.faces[face]])


def fit_map(source: Spectral, source_desc: np.ndarray, target: Spectral, target_desc: np.ndarray,
            source_mesh: tuple[np.ndarray, np.ndarray], target_mesh: tuple[np.ndarray, np.ndarray],
            settings: MapSettings = MapSettings(), learned: tuple[np.ndarray, np.ndarray] | None = None) -> DenseMap:
    """The dense map target -> source; see the module docstring. `source_mesh` and `target_mesh` are
    the feature meshes (vertices, faces), every piece of them. `learned`: the learned rows at the source's and
    the target's spectral vertices (`tritex.features.learned`), the learned start's descriptor beside
    `source_desc` and `target_desc` (the intrinsic start's), checked here to fit the spectral meshes; the
    map's spectral images (`fmap`, `spectral_points`) are then the learned descriptor's."""
    if learned is not None and (len(learned[0]), len(learned[1])) != (len(source.vertices), len(target.vertices)):
        raise ValueError(f"learned rows ({len(learned[0])}, {len(learned[1])}) do not fit the spectral meshes "
                         f"({len(source.vertices)}, {len(target.vertices)} vertices)")
    spectra = {"intrinsic": spectral_images(source, source_desc, target, target_desc, settings)}
    if learned is not None:
        spectra["learned"] = spectral_images(source, learned[0], target, learned[1], settings)
    fm, face, bary, points = spectra["learned" if learned is not None else "intrinsic"]
    starts = [name for name in settings.starts if name != "learned" or learned is not None]
    images = {name: spectra[name][3] if name in spectra else points for name in starts}  # what each start's registration is guided by
    fits = {name: trimmed_similarity(target.vertices, images[name], target.areas, settings.trim) for name in starts if name in spectra}
    s_vertices, s_faces = (np.asarray(a) for a in source_mesh)
    t_vertices, t_faces = (np.asarray(a) for a in target_mesh)
    source_tips = source.vertices[tips(source.vertices, source.faces, settings.register.tip_radius)]
    target_tips = tips(target.vertices, target.faces, settings.register.tip_radius)
    by_feature = learned is not None and settings.register.feature_weight > 0
    onto = source_surface(s_vertices, s_faces, settings.register,  # the same for every start
                          (source.vertices, learned[0]) if by_feature else None)
    t_label, n_t = piece_labels(t_vertices, t_faces)
    whole = with_loose_pieces(target, t_vertices, t_faces, t_label, n_t) if settings.register_pieces and n_t <= MAX_PIECES else target
    target_features = nearest_rows_of(target.vertices, learned[1], whole.vertices) if by_feature else None
    runs = register_starts(whole, onto, {name: (STARTS[name](s_vertices, t_vertices, fits.get(name)), images[name]) for name in starts},
                           settings.register, source_tips, target_tips, target_features)
    start = min(runs, key=lambda name: runs[name].energy)
    reg = dataclasses.replace(runs[start], displacement=runs[start].displacement[: len(target.vertices)])  # the body's
    displacement = snapped(target, reg, images[start], settings)
    dense = DenseMap(target.vertices, face, bary, points, fm, np.eye(4), start, 0.0, reg.affine, displacement,
                     np.ones((1, 1), bool), {n: float(r.energy) for n, r in runs.items()}, float(reg.residual),
                     spectral_points=points)
    warnings = []
    s_label, n_s = piece_labels(s_vertices, s_faces)
    if max(n_t, n_s) > MAX_PIECES:
        warnings.append(f"{max(n_t, n_s)} separate pieces (over {MAX_PIECES}): mapped as one surface, pieces not matched")
        dense.allowed = np.ones((n_t, n_s), bool)
    else:
        dense.allowed, matched = match_pieces(deformed_points(dense, target, t_vertices), t_faces, t_label, n_t,
                                              s_vertices, s_faces, s_label, n_s)
        alone = int((~matched).sum())
        if alone:
            warnings.append(f"{alone} of the target's {n_t} pieces have no counterpart among the source's {n_s}: "
                            "they take the colours of the nearest source surface")
    moved = deformed_points(dense, target, target.vertices)
    main = t_label[locate(t_vertices, t_faces, target.vertices)[0]]
    dense.source_face, dense.source_bary = closest_on_pieces(s_vertices, s_faces, s_label, moved, main, dense.allowed)
    dense.source_points = np.einsum("nk,nkd->nd", dense.source_bary, s_vertices[s_faces[dense.source_face]])
    dense.target_to_source = trimmed_similarity(target.vertices, moved, target.areas, settings.trim)
    dense.torn = torn_fraction(target, dense.source_points)
    if dense.torn > TORN_SHARE:
        warnings.append(f"the map tears {100 * dense.torn:.0f}% of the target's edges: parts may land on the wrong part")
    dense.warnings = warnings
    return dense


# ---------------------------------------------------------------------------------------------
# map files (results/maps/{category}/{source}/{target}.h5)


def write_map(path, dense: DenseMap, attrs: dict | None = None) -> None:
    import json

    import h5py

    from tritex.runtime.atomic import atomic_path

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("target_vertices", data=dense.target_vertices.astype(np.float64))
            f.create_dataset("source_face", data=dense.source_face.astype(np.int32))
            f.create_dataset("source_bary", data=dense.source_bary.astype(np.float64))
            f.create_dataset("source_points", data=dense.source_points.astype(np.float64))
            f.create_dataset("fmap", data=dense.fmap.astype(np.float64))
            f.create_dataset("target_to_source", data=dense.target_to_source.astype(np.float64))
            f.create_dataset("affine", data=dense.affine.astype(np.float64))
            f.create_dataset("displacement", data=dense.displacement.astype(np.float64))
            f.create_dataset("allowed", data=dense.allowed.astype(bool))
            f.attrs["format"] = MAP_FORMAT
            f.attrs["start"] = dense.start
            f.attrs["torn"] = float(dense.torn)
            f.attrs["residual"] = float(dense.residual)
            f.attrs["energies"] = json.dumps(dense.energies, sort_keys=True)
            f.attrs["warnings"] = json.dumps(dense.warnings)
            f.attrs["descriptor"] = dense.descriptor
            for key, value in (attrs or {}).items():
                f.attrs[key] = value


def read_map(path, target_vertices: int | None = None) -> DenseMap:
    """A map file, checked: MeshError names the file on anything missing, malformed, unsafe or out of range.

    Through `tritex.runtime.safe_hdf5`: nothing outside the file is read, and no dataset before its shape
    fits the target's spectral vertex count (`target_vertices` when the caller knows it, else the
    map's own `target_vertices` dataset).
    """
    import json

    from tritex.runtime.errors import MeshError
    from tritex.runtime.safe_hdf5 import dataset_shape, open_hdf5, read_array

    with open_hdf5(path, "map file") as f:
        if f.attrs.get("format") != MAP_FORMAT:
            raise MeshError(path, f"not a tritex map file (expected format {MAP_FORMAT})")
        shape = dataset_shape(f, "target_vertices", path)
        if target_vertices is not None and shape[:1] != (target_vertices,):
            raise MeshError(path, f"the map was made for another target mesh ({shape[0] if shape else 0:,} spectral vertices, "
                                  f"this one has {target_vertices:,}); recompute it with `tritex correspond`")
        vertices = read_array(f, "target_vertices", path, (None, 3), "f")
        n = len(vertices)
        data = {"target_vertices": vertices, "source_face": read_array(f, "source_face", path, (n,), "iu")}
        data |= {k: read_array(f, k, path, (n, 3), "f") for k in ("source_bary", "source_points", "displacement")}
        data |= {"fmap": read_array(f, "fmap", path, (None, None), "f"),
                 "target_to_source": read_array(f, "target_to_source", path, (4, 4), "f"),
                 "affine": read_array(f, "affine", path, (4, 4), "f"),
                 "allowed": read_array(f, "allowed", path, (None, None), "b")}
        start, torn, residual = str(f.attrs["start"]), float(f.attrs["torn"]), float(f.attrs["residual"])
        energies = {str(k): float(v) for k, v in json.loads(f.attrs["energies"]).items()}
        warnings = json.loads(f.attrs.get("warnings", "[]"))
        descriptor = str(f.attrs.get("descriptor", ""))
    if not descriptor:
        raise MeshError(path, "map records no descriptor; recompute it with `tritex correspond`")
    if not all(np.all(np.isfinite(data[k])) for k in ("target_vertices", "source_bary", "source_points", "fmap",
                                                        "target_to_source", "affine", "displacement")):
        raise MeshError(path, "map holds non-finite values")
    if data["source_face"].size and data["source_face"].min() < 0:
        raise MeshError(path, f"map points at face {int(data['source_face'].min())}")
    return DenseMap(data["target_vertices"].astype(np.float64), data["source_face"].astype(np.int64),
                    data["source_bary"].astype(np.float64), data["source_points"].astype(np.float64),
                    data["fmap"].astype(np.float64), data["target_to_source"].astype(np.float64), start, torn,
                    data["affine"].astype(np.float64), data["displacement"].astype(np.float64), data["allowed"],
                    energies, residual, [str(w) for w in warnings] if isinstance(warnings, list) else [], descriptor)
