"""Non-rigid registration: a target's surface deformed onto its source's, from a start alignment.

Why: a spectral map knows which part is which only as well as the two shapes' intrinsic geometry
agrees, and different meshes of a category (a cow and a horse) agree poorly; nearest points in the
shared canonical frame know where parts are but not how they stretch. Deforming the target onto the
source, then taking closest points, keeps what each knows: the start says which part goes where,
the deformation absorbs the species' proportions, and a remeshed copy of the source comes out as
its nearest points, exactly.

How (a symmetric non-rigid ICP in the spirit of Smooth Shells, Eisenberger et al. 2020):
- the target's spectral mesh (its largest piece) moves by an affine map plus a displacement in its
  own first k Laplacian eigenfunctions, so every deformation is smooth along the surface, however
  near two parts lie in space (legs, fins);
- each round pairs every target vertex with its nearest source sample and every source sample with
  its nearest target vertex, among those whose normals agree, with robust weights, and solves one
  small least-squares problem for the affine map and the coefficients, the coefficients penalised by
  their eigenvalues (the displacement's Dirichlet energy);
- k grows and the penalty falls, coarse to fine;
- optionally (`rigid_weight`), an as-rigid-as-possible term (Sorkine & Alexa 2007) on the mesh's edges:
  each round turns every vertex's edges by the rotation that best fits their current ones, and pulls
  the edges there, so a part bends and stretches as a whole rather than sliding along the surface.
The target may be the spectral mesh with its loose pieces appended (`tritex.transfer.pieces.with_loose_pieces`):
then the source's limbs pull on a limb modelled as a shell of its own.
`registration` returns the start or the final stage's state, whichever has the lower energy (mean squared
residual of the symmetric pairing plus the final stage's penalty on the deformation), so a target that
already lies on its source stays exactly where it is; that energy ranks different starts without
favouring any one of them. `register_starts` runs several starts side by side and stops, after the first
stages, those far above the best by energy or already at a better one's place: the ranking settles early
(the settings' comment), and the late stages, as dear as the early ones, go to the starts still in the running.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tritex.features.geometric import vertex_normals
from tritex.features.spectral import Spectral


@dataclass(frozen=True)
class RegisterSettings:
    schedule: tuple[tuple[int, float], ...] = ((6, 0.3), (12, 0.1), (25, 0.03), (50, 0.01), (100, 0.003), (150, 0.001))  # (k, penalty)
    rounds: int = 5  # ICP rounds per stage of the schedule
    samples: int = 6000  # source surface samples
    neighbours: int = 8  # nearest candidates searched for one whose normal agrees
    normal_agreement: float = 0.3  # cosine a pair's normals must reach
    affine_penalty: float = 0.1  # keeps the affine part near the start (relative to the data weight)
    robust: float = 0.05  # residuals beyond this (share of the longest side) are down-weighted
    tip_radius: float = 0.08  # a tip is the farthest point from the centre within this radius
    tip_reach: float = 0.2  # tips this close after the coarse stages are paired
    tip_weight: float = 0.2  # all tip pairs together, against the data weight
    tip_stage: int = 2  # the stage of the schedule from which tips are paired
    tip_midline: float = 0.03  # tips nearer the plane of symmetry than this pair only with each other
    # Midline tips left unpaired by `tip_reach` (a raised tail's tip above a hanging one's) pair with each other up to this far,
    # at an end of the body (`_paired_tips`); 0: no such pairs. On the keypoint benchmark's quadrupeds the pairs with a swap
    # fell from 30 to 16 of 110, its other categories unchanged (docs/results.md).
    tip_midline_reach: float = 0.7
    intrinsic_weight: float = 1.0  # pull towards the spectral map's image where it agrees with the deformation
    intrinsic_reach: float = 0.05  # agreement scale (share of the longest side) of that pull
    intrinsic_stages: int = 4  # the stages of the schedule that feel it; the last ones fit the surfaces alone
    # As-rigid-as-possible pull on the edges (`_rigid_edges`), against the data weight; 0: none. Off: at 0.02 the
    # keypoint benchmark's birds gained (part score 0.568 -> 0.585, PCK@10 0.63 -> 0.77), humanoids lost (PCK@10 0.72 -> 0.70
    # on 22 pairs) and 8 quadruped pairs held their part score (0.802) but lost PCK@5 (0.72 -> 0.66).
    rigid_weight: float = 0.0
    # Feature-aware pairing from learned per-vertex features (`registration(target_features=...)`): in the first `feature_stages`
    # stages each point pairs with the one of its `feature_candidates` nearest partners that minimises distance plus
    # `feature_weight` * (1 - cosine of their features); 0: geometry alone.
    feature_weight: float = 0.0
    feature_stages: int = 4
    feature_candidates: int = 24
    # Starts registered side by side (`register_starts`) are compared after `settle_stages` stages: one whose energy is over
    # `settle_ratio` times the best's, or that lies within `merge_reach` (area-weighted RMS, share of the longest side) of a
    # start with a lower energy, stops there. On 24 cross-instance pairs of the keypoint benchmark the final winner's energy was
    # never over 1.09 times the best's after two stages (1.26 after one).
    settle_stages: int = 2
    settle_ratio: float = 1.5
    merge_reach: float = 0.01


@dataclass
class Registration:
    """The target's spectral vertices moved onto the source: deformed = affine(vertices) + displacement."""

    affine: np.ndarray  # (4, 4): the start composed with the fitted affine part
    displacement: np.ndarray  # (n, 3) per spectral vertex, in the source's frame
    energy: float
    residual: float  # area-weighted RMS distance of the final symmetric pairing
    kept_start: bool  # no deformation had a lower energy than the start: the target already lies on the source

    def deformed(self, vertices: np.ndarray) -> np.ndarray:
        return apply_affine(self.affine, vertices) + self.displacement


def apply_affine(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    return np.asarray(points, np.float64) @ transform[:3, :3].T + transform[:3, 3]


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def area_samples(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0):
    """(points, their faces' normals, area per sample): `count` points spread uniformly by area (trimesh)."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    points, face = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.asarray(points), face_normals(vertices, faces)[face], np.full(count, mesh.area / count)


def _pairs(query, query_normals, tree, ref_normals, settings: RegisterSettings, features=None):
    """For every query point: its nearest reference point whose normal agrees (else the nearest), the distance,
    and whether the normals agree.

    `features` ((query, reference) unit learned rows) with a `feature_weight`: among the `feature_candidates`
    nearest, the agreeing partner minimising distance plus `feature_weight` * (1 - cosine), so a tail's point
    pairs with the source's tail, not with the haunch beside it.
    """
    by_feature = features is not None and settings.feature_weight > 0
    k = min(settings.feature_candidates if by_feature else settings.neighbours, tree.n)
    dist, idx = tree.query(query, k=k)
    dist, idx = dist.reshape(len(query), k), idx.reshape(len(query), k)
    agree = (ref_normals[idx] * query_normals[:, None, :]).sum(axis=2) >= settings.normal_agreement
    cost = dist
    if by_feature:
        cost = dist + settings.feature_weight * (1.0 - np.einsum("nkd,nd->nk", features[1][idx], features[0]))
    best = np.where(agree.any(axis=1), np.argmin(np.where(agree, cost, np.inf), axis=1), 0)
    rows = np.arange(len(query))
    return idx[rows, best], dist[rows, best], agree[rows, best]


def _closest(query, query_normals, source: "SourceSurface", settings: RegisterSettings):
    """Every query point's closest point on the source surface (exact, libigl's AABB tree built once per
    source), where that face's normal agrees with the query's; elsewhere the nearest agreeing source
    sample: (points, distances, agree)."""
    vertices, faces = source.surface
    dist2, face, closest = source.faces_tree.squared_distance(vertices, faces, np.ascontiguousarray(query))
    agree = (source.face_normals[face] * query_normals).sum(axis=1) >= settings.normal_agreement
    distance = np.sqrt(np.maximum(dist2, 0))
    if not agree.all():
        bad = np.flatnonzero(~agree)
        idx, d, ok = _pairs(query[bad], query_normals[bad], source.tree, source.normals, settings)
        closest[bad], distance[bad], agree[bad] = source.points[idx], d, ok
    return closest, distance, agree


def tips(vertices: np.ndarray, faces: np.ndarray, radius: float) -> np.ndarray:
    """Indices of the surface's tips: each vertex geodesically farthest from the surface's centre within
    `radius` of it and standing out by at least half that (a nose, a foot, a tail's end, a fin's point).

    Thin parts carry little area, so the surface terms barely see a tail or a leg that is off; paired
    tips pull the ends of the limbs onto the ends of the limbs.
    """
    import potpourri3d as pp3d
    from scipy.spatial import cKDTree

    centre = int(np.argmin(np.linalg.norm(vertices - vertices.mean(axis=0), axis=1)))
    distance = pp3d.MeshHeatMethodDistanceSolver(np.asarray(vertices, np.float64), np.asarray(faces, np.int64)).compute_distance(centre)
    distance = np.where(np.isfinite(distance), distance, 0.0)
    near = cKDTree(vertices).query_ball_point(vertices, radius)  # each vertex's neighbourhood, itself included
    starts = np.cumsum([0] + [len(n) for n in near[:-1]])
    around = distance[np.concatenate(near).astype(np.int64)]
    highest, lowest = np.maximum.reduceat(around, starts), np.minimum.reduceat(around, starts)
    order = np.argsort(-distance)
    keep = (distance >= highest) & (distance - lowest >= radius / 2)
    return order[keep[order]].astype(np.int64)


def _side(points: np.ndarray, midline: float) -> np.ndarray:
    """-1, 0 or 1: left of, on, or right of the source's plane of symmetry (x = 0 in the canonical frame)."""
    return np.where(np.abs(points[:, 0]) < midline, 0, np.sign(points[:, 0])).astype(np.int64)


def _paired_tips(target_points, source_points, reach: float, midline: float = 0.0, midline_reach: float = 0.0,
                 axis: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """(target rows, source rows) of paired tips: mutual nearest pairs closer than `reach`, on the same side of the plane
    of symmetry (a tail's tip on the midline pairs with a midline tip, never with a hip); then the midline tips left over,
    matched one to one (least total distance) up to `midline_reach` apart where they lie within `reach` along the body's
    `axis` and the source's tip within `reach` of the farthest source tip at either end: a tail swings about its root, so
    its tip may lie far above or below the other's at the same end of the body, while a tip in the middle of the body (an
    udder, a fish's dorsal fin above its ventral one) is never a tail's."""
    from scipy.optimize import linear_sum_assignment

    if not len(target_points) or not len(source_points):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    d = np.linalg.norm(target_points[:, None] - source_points[None], axis=2)
    side_t, side_s = _side(target_points, midline), _side(source_points, midline)
    if midline > 0:
        d = np.where(side_t[:, None] == side_s[None], d, np.inf)
    t_best, s_best = np.argmin(d, axis=1), np.argmin(d, axis=0)
    rows = np.flatnonzero((s_best[t_best] == np.arange(len(target_points))) & (d[np.arange(len(d)), t_best] < reach))
    cols = t_best[rows]
    if midline > 0 and midline_reach > 0:
        left_t = np.setdiff1d(np.flatnonzero(side_t == 0), rows)
        left_s = np.setdiff1d(np.flatnonzero(side_s == 0), cols)
        along_s = source_points[left_s, axis]
        along = np.abs(target_points[left_t, axis][:, None] - along_s[None])
        at_end = np.minimum(along_s - source_points[:, axis].min(), source_points[:, axis].max() - along_s) < reach
        gap = d[np.ix_(left_t, left_s)]
        allowed = (gap < midline_reach) & (along < reach) & at_end[None]
        if allowed.any():
            r, c = linear_sum_assignment(np.where(allowed, gap, 1e6))
            ok = allowed[r, c]
            rows, cols = np.concatenate([rows, left_t[r[ok]]]), np.concatenate([cols, left_s[c[ok]]])
    return rows, cols


def mesh_edges(faces: np.ndarray) -> np.ndarray:
    """The unique edges (m, 2) of a triangle mesh."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.unique(edges, axis=0)


def local_rotations(rest: np.ndarray, moved: np.ndarray, edges: np.ndarray, n: int) -> np.ndarray:
    """(n, 3, 3): each vertex's rotation that best turns its edges' `rest` vectors into their `moved` ones
    (Sorkine & Alexa 2007's local step, uniform weights)."""
    cov = np.einsum("ei,ej->eij", rest, moved)
    total = np.zeros((n, 3, 3))
    np.add.at(total, edges[:, 0], cov)
    np.add.at(total, edges[:, 1], cov)
    u, _, vt = np.linalg.svd(total)
    flip = np.where(np.linalg.det(vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1)) < 0, -1.0, 1.0)
    vt[:, 2] *= flip[:, None]
    return vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1)


def _rigid_edges(rel, current, edges, affine):
    """Each edge's vector as the as-rigid-as-possible step wants it: the start's edge under the current affine
    part, turned by the mean of its two vertices' local rotations onto the current surface. Pulling the edges
    there lets a neck or a tail bend and stretch as a whole, where the smoothness term alone lets it slide."""
    rest = (rel[edges[:, 0]] - rel[edges[:, 1]]) @ affine
    rot = local_rotations(rest, current[edges[:, 0]] - current[edges[:, 1]], edges, len(current))
    return 0.5 * np.einsum("eij,ej->ei", rot[edges[:, 0]] + rot[edges[:, 1]], rest), rest


def _weights(distance, agree, area, scale):
    w = area * np.minimum(1.0, scale / np.maximum(distance, 1e-12))
    return np.where(agree, w, 0.1 * w)


def _backward(points, normals, current, faces, normals_t, settings: RegisterSettings):
    """Every source sample's closest point on the deformed target's surface: (the sparse matrix of its
    barycentrics over the target's vertices, distances, whether the face's normal agrees)."""
    import igl
    import scipy.sparse as sp

    dist2, face, closest = igl.point_mesh_squared_distance(np.ascontiguousarray(points), np.ascontiguousarray(current), faces)
    tri = current[faces[face]]
    bary = igl.barycentric_coordinates(closest, np.ascontiguousarray(tri[:, 0]), np.ascontiguousarray(tri[:, 1]),
                                       np.ascontiguousarray(tri[:, 2]))
    bary = np.clip(np.nan_to_num(np.asarray(bary, np.float64), nan=1 / 3), 0, 1)
    bary /= np.maximum(bary.sum(axis=1, keepdims=True), 1e-12)
    corners = faces[face].copy()
    distance = np.sqrt(np.maximum(dist2, 0))
    agree = (face_normals(current, faces)[face] * normals).sum(axis=1) >= settings.normal_agreement
    if not agree.all():  # the other side of a thin part: the nearest target vertex whose normal agrees instead
        from scipy.spatial import cKDTree

        bad = np.flatnonzero(~agree)
        idx, d, ok = _pairs(points[bad], normals[bad], cKDTree(current), normals_t, settings)
        corners[bad], bary[bad], distance[bad], agree[bad] = idx[:, None], [1.0, 0.0, 0.0], d, ok
    rows = np.repeat(np.arange(len(points)), 3)
    matrix = sp.csr_matrix((bary.reshape(-1), (rows, corners.reshape(-1))), shape=(len(points), len(current)))
    return matrix, distance, agree


@dataclass
class SourceSurface:
    """What every registration onto one source reads of it: the surface, area samples with their normals
    and a k-d tree over them, built once for all starts."""

    surface: tuple[np.ndarray, np.ndarray]
    points: np.ndarray
    normals: np.ndarray
    area: np.ndarray
    tree: object
    faces_tree: object  # igl.AABB over the surface's faces, for exact closest points
    face_normals: np.ndarray
    features: np.ndarray | None = None  # (samples, d) unit learned features of the samples, for feature-aware pairing

    @property
    def body_axis(self) -> int:
        """The axis of the surface's longest side: the body's, in a category's canonical frame (nose to tail, head to feet)."""
        return int(np.argmax(np.ptp(self.surface[0], axis=0)))


def nearest_rows_of(points: np.ndarray, rows: np.ndarray, query: np.ndarray) -> np.ndarray:
    """`rows` (one per point) read at each query point's nearest point: learned features carried from the spectral
    vertices to the source's area samples and to the loose pieces the registration appends."""
    from scipy.spatial import cKDTree

    return np.asarray(rows, np.float64)[cKDTree(points).query(query)[1]]


def source_surface(vertices: np.ndarray, faces: np.ndarray, settings: RegisterSettings, learned=None) -> SourceSurface:
    """`learned` ((m, 3) points, (m, d) unit features there, e.g. the spectral mesh's vertices): each sample takes
    the features of the point nearest it."""
    import igl
    from scipy.spatial import cKDTree

    surface = (np.ascontiguousarray(vertices, np.float64), np.ascontiguousarray(faces, np.int64))
    points, normals, area = area_samples(*surface, settings.samples)
    features = None if learned is None else nearest_rows_of(learned[0], learned[1], points)
    faces_tree = igl.AABB()
    faces_tree.init(*surface)
    return SourceSurface(surface, points, normals, area, cKDTree(points), faces_tree, face_normals(*surface), features)


def register_starts(target: Spectral, source: SourceSurface, starts: dict, settings: RegisterSettings = RegisterSettings(),
                    source_tips: np.ndarray | None = None, target_tips: np.ndarray | None = None,
                    target_features: np.ndarray | None = None) -> dict:
    """The registrations of several starts ({name: (4x4 start, its spectral images or None)}), run side by side and
    compared after `settle_stages` stages: a start far above the best by energy, or one that has reached the place of
    a better one, stops there and is left out of the result, so the rounds go to the starts that can still win.
    {name: Registration} of the starts that ran to the end, the best among them."""
    runs = {name: registration(target, source, start, settings, source_tips, target_tips, intrinsic, target_features)
            for name, (start, intrinsic) in starts.items()}
    if settings.settle_stages < len(settings.schedule):
        for _ in range(settings.settle_stages + 1):
            states = {name: next(run) for name, run in runs.items()}  # (energy, deformed vertices) as each stage begins
        weights = target.areas / target.areas.sum()
        kept = []
        for name in sorted(states, key=lambda n: states[n][0]):
            energy, place = states[name]
            hopeless = energy > settings.settle_ratio * states[kept[0]][0] if kept else False
            reached = any(np.sqrt(weights @ ((place - states[k][1]) ** 2).sum(axis=1)) < settings.merge_reach for k in kept)
            if not (hopeless or reached):
                kept.append(name)
        runs = {name: run for name, run in runs.items() if name in kept}
    return {name: _finished(run) for name, run in runs.items()}


def _finished(run) -> Registration:
    """Run a `registration` to its end."""
    while True:
        try:
            next(run)
        except StopIteration as done:
            return done.value


def registration(target: Spectral, source: SourceSurface, start: np.ndarray, settings: RegisterSettings = RegisterSettings(),
                 source_tips: np.ndarray | None = None, target_tips: np.ndarray | None = None,
                 intrinsic: np.ndarray | None = None, target_features: np.ndarray | None = None):
    """Deform `target`'s spectral mesh, first moved by the 4x4 `start`, onto the source's surface: a generator that
    yields (energy, deformed vertices) as each stage of the schedule begins, and returns the Registration.

    `source_tips` (points, `tips` of the source) are paired with `target_tips` (the target spectral mesh's
    `tips`, vertex indices) from `tip_stage` on.
    `intrinsic` (the spectral map's image of each of the first target vertices, the body's) guides the first
    `intrinsic_stages` where it agrees with the deformation: into the right valley on a bent or
    stretched copy, and nowhere where it swapped two parts; the last stages fit the surfaces alone, so
    a target that lies on its source (a remeshed copy) is a fixed point: both pairings are exact there.
    `target_features` (unit learned features of every target vertex) with `source.features` and a `feature_weight`
    pair points by place and feature in the first `feature_stages` (`_pairs`), among the samples and vertices.
    """
    import scipy.sparse as sp
    from scipy.spatial import cKDTree

    points, normals, area, source_tree = source.points, source.normals, source.area, source.tree
    faces = np.ascontiguousarray(target.faces, np.int64)
    base = apply_affine(start, target.vertices)
    centre = (target.areas @ base) / target.areas.sum()
    rel = base - centre
    k_max = min(target.evecs.shape[1], max(k for k, _ in settings.schedule))
    phi = target.evecs[:, :k_max]
    lam = np.maximum(target.evals[:k_max], 0.0)
    t_area = target.areas / target.areas.sum()
    s_area = area / area.sum()
    coef = np.zeros((3 + k_max, 3))
    coef[:3] = np.eye(3)
    current = base.copy()
    target_tips = target_tips if source_tips is not None and target_tips is not None else np.zeros(0, np.int64)
    tip_vertices, tip_points = np.zeros(0, np.int64), np.zeros((0, 3))
    final_penalty = settings.schedule[-1][1]
    best = (float("inf"), float("inf"), current, coef, True)  # (energy, residual, vertices, coefficients, the start?)
    edges = mesh_edges(faces) if settings.rigid_weight > 0 else np.zeros((0, 2), np.int64)
    for stage, (k, penalty) in enumerate(settings.schedule):
        k = min(k, k_max)
        design = np.concatenate([rel, phi[:, :k]], axis=1)
        edge_design = design[edges[:, 0]] - design[edges[:, 1]]
        edge_normal = edge_design.T @ edge_design
        if stage == settings.tip_stage and len(target_tips):
            rows, cols = _paired_tips(current[target_tips], source_tips, settings.tip_reach, settings.tip_midline,
                                      settings.tip_midline_reach, source.body_axis)
            tip_vertices, tip_points = target_tips[rows], source_tips[cols]
        by_feature = (settings.feature_weight > 0 and stage < settings.feature_stages and target_features is not None
                      and source.features is not None)
        for round_ in range(settings.rounds):
            normals_t = vertex_normals(current, target.faces)
            if by_feature:
                idx, d_f, ok_f = _pairs(current, normals_t, source_tree, normals, settings, (target_features, source.features))
                near = points[idx]
                idx_b, d_b, ok_b = _pairs(points, normals, cKDTree(current), normals_t, settings, (source.features, target_features))
                back = sp.csr_matrix((np.ones(len(points)), (np.arange(len(points)), idx_b)), shape=(len(points), len(current)))
            else:
                near, d_f, ok_f = _closest(current, normals_t, source, settings)
                back, d_b, ok_b = _backward(points, normals, current, faces, normals_t, settings)
            residual = float(np.sqrt(((t_area * d_f**2).sum() + (s_area * d_b**2).sum()) / 2))
            energy = residual**2 + final_penalty * float((lam[:, None] * coef[3:] ** 2).sum())
            if round_ == 0:
                yield energy, current
            if not np.isfinite(best[0]) or (stage == len(settings.schedule) - 1 and energy < best[0]):
                best = (energy, residual, current, coef, not np.isfinite(best[0]))  # the start, then the final stage's
            w_f = _weights(d_f, ok_f, t_area, settings.robust)
            w_b = _weights(d_b, ok_b, s_area, settings.robust)
            weight = w_f.copy()
            rhs_points = w_f[:, None] * (near - centre)
            if intrinsic is not None and stage < settings.intrinsic_stages:  # its rows: the first vertices (the body's)
                m = len(intrinsic)
                gap = np.linalg.norm(current[:m] - intrinsic, axis=1)
                w_int = settings.intrinsic_weight * t_area[:m] * np.exp(-((gap / settings.intrinsic_reach) ** 2))
                weight[:m] += w_int
                rhs_points[:m] += w_int[:, None] * (intrinsic - centre)
            if len(tip_vertices):
                w_tip = settings.tip_weight * float(weight.sum() + w_b.sum()) / len(tip_vertices)
                np.add.at(weight, tip_vertices, w_tip)
                np.add.at(rhs_points, tip_vertices, w_tip * (tip_points - centre))
            back_design = back @ design  # each sample's closest target point, as a row of the same unknowns
            total = float(weight.sum() + w_b.sum())
            reg = np.concatenate([np.full(3, settings.affine_penalty), penalty * lam[:k]]) * total
            lhs = design.T @ (weight[:, None] * design) + back_design.T @ (w_b[:, None] * back_design) + np.diag(reg)
            rhs = design.T @ rhs_points + back_design.T @ (w_b[:, None] * (points - centre))
            rhs[:3] += settings.affine_penalty * total * coef[:3]  # towards the affine map so far
            if len(edges):
                wanted, rest = _rigid_edges(rel, current, edges, coef[:3])
                w_rigid = settings.rigid_weight * total / max(float((rest**2).sum()), 1e-300)
                lhs += w_rigid * edge_normal
                rhs += w_rigid * (edge_design.T @ wanted)
            solved = np.linalg.solve(lhs, rhs)
            coef = np.zeros_like(coef)
            coef[:3], coef[3 : 3 + k] = solved[:3], solved[3:]
            current = centre + design @ solved
    energy, residual, current, coef, kept_start = best  # the start itself, where the deformation cannot better it
    affine = np.eye(4)
    affine[:3, :3] = coef[:3].T
    affine[:3, 3] = centre - centre @ coef[:3]
    full = affine @ start
    return Registration(full, current - apply_affine(full, target.vertices), energy, residual, kept_start)
