"""Loose pieces (eyes, fins, teeth, clothes modelled as separate shells), matched between a target and its source.

Low-poly assets are often many pieces: an eye is a shell of its own on the skin of the head. A
closest-point lookup that may land anywhere sends the target eye's texels onto the source's skin
around the eye, and the skin's onto the eye. So once the target is registered onto the source, each
target piece is matched to the source piece it resembles in position and size, and its points look
up colours only on the pieces it is matched with. A piece with no counterpart close enough takes the
colours of the nearest source surface, whatever piece that is.

Matching (both meshes in the source's frame): the cost of target piece a against source piece b is
the mean distance of a's surface samples to b's, plus `size_weight` * |log(area a / area b)|. Piece
a may use its cheapest b, and every source piece whose own cheapest target piece is a (a body made
of one shell may stand for a torso, arms and legs made of several).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tritex.features.geometric import weld
from tritex.features.spectral import components, locate

MAX_PIECES = 400  # more pieces than this on either side: matched as one surface, with a warning


def piece_labels(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, int]:
    """Connected piece of every face (vertices that share a position count as one), and the count."""
    welded, wfaces, index = weld(np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
    vertex_label = components(len(welded), wfaces) if len(wfaces) else np.zeros(len(welded), np.int64)
    _, label = np.unique(vertex_label[index[np.asarray(faces, np.int64)[:, 0]]], return_inverse=True)
    return label.reshape(-1).astype(np.int64), int(label.max()) + 1 if len(label) else 0


def _samples(vertices, faces, label, count, total: int = 4000):
    """Per piece: (surface samples (m, 3), area); each piece gets 8 to 200 samples by its share of the area."""
    from tritex.transfer.register import area_samples

    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    piece_area = np.bincount(label, weights=area, minlength=count)
    out = []
    for p in range(count):
        n = int(np.clip(total * piece_area[p] / max(piece_area.sum(), 1e-300), 8, 200))
        out.append(area_samples(vertices, faces[label == p], n)[0] if piece_area[p] > 0 else vertices[faces[label == p]].reshape(-1, 3))
    return out, np.maximum(piece_area, 1e-12)


def _costs(a_samples, a_area, b_samples, b_area, size_weight: float, reach: float) -> np.ndarray:
    """(len(a), len(b)) matching costs; pieces whose boxes lie further apart than `reach` cost infinity."""
    from scipy.spatial import cKDTree

    lo_a = np.array([s.min(axis=0) for s in a_samples])
    hi_a = np.array([s.max(axis=0) for s in a_samples])
    trees = [cKDTree(s) for s in b_samples]
    lo_b = np.array([s.min(axis=0) for s in b_samples])
    hi_b = np.array([s.max(axis=0) for s in b_samples])
    cost = np.full((len(a_samples), len(b_samples)), np.inf)
    for i, samples in enumerate(a_samples):
        gap = np.maximum(0, np.maximum(lo_b - hi_a[i], lo_a[i] - hi_b)).max(axis=1)
        for j in np.flatnonzero(gap <= reach):
            cost[i, j] = trees[j].query(samples)[0].mean() + size_weight * abs(np.log(a_area[i] / b_area[j]))
    return cost


def match_pieces(target_vertices, target_faces, target_label, n_target, source_vertices, source_faces, source_label,
                 n_source, size_weight: float = 0.03, max_cost: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """((n_target, n_source) bool: the source pieces each target piece may take colours from, (n_target,)
    bool: whether it has a counterpart).

    Both meshes in the source's frame (the target deformed onto the source). A target piece whose
    cheapest match costs more than `max_cost` has none, and may use every source piece.
    """
    allowed = np.ones((n_target, n_source), bool)
    matched = np.zeros(n_target, bool)
    if n_target == 1:
        return allowed, np.ones(1, bool)
    t_samples, t_area = _samples(np.asarray(target_vertices, np.float64), target_faces, target_label, n_target)
    s_samples, s_area = _samples(np.asarray(source_vertices, np.float64), source_faces, source_label, n_source)
    forward = _costs(t_samples, t_area, s_samples, s_area, size_weight, max_cost)
    backward = _costs(s_samples, s_area, t_samples, t_area, size_weight, max_cost)
    best_source = np.argmin(forward, axis=1)
    best_target = np.argmin(backward, axis=1)
    for a in range(n_target):
        if not np.isfinite(forward[a, best_source[a]]) or forward[a, best_source[a]] > max_cost:
            continue
        matched[a] = True
        allowed[a] = False
        allowed[a, best_source[a]] = True
        allowed[a, (best_target == a) & np.isfinite(backward[np.arange(n_source), best_target])] = True
    return allowed, matched


def closest_on_pieces(vertices, faces, face_piece, points, point_piece, allowed) -> tuple[np.ndarray, np.ndarray]:
    """Each point's closest point on the faces of the source pieces its own piece may use: (face, bary).

    `face_piece` labels the source faces, `point_piece` the target piece of every point, `allowed` is
    `match_pieces`' matrix. Points whose pieces share one set of allowed pieces are searched together.
    """
    points = np.asarray(points, np.float64)
    face = np.zeros(len(points), np.int64)
    bary = np.zeros((len(points), 3))
    rows, group = np.unique(allowed[point_piece], axis=0, return_inverse=True)
    for g, row in enumerate(rows):
        sel = np.flatnonzero(group.reshape(-1) == g)
        faces_used = np.flatnonzero(row[face_piece]) if not row.all() else np.arange(len(faces))
        if len(faces_used) == 0:
            faces_used = np.arange(len(faces))
        f, b = locate(vertices, np.asarray(faces)[faces_used], points[sel])
        face[sel], bary[sel] = faces_used[f], b
    return face, bary


def body_piece(vertices, faces, label, body_vertices) -> int:
    """The piece the spectral mesh (`body_vertices`, the target's largest piece) lies on."""
    return int(np.bincount(label[locate(vertices, faces, body_vertices)[0]]).argmax())


def with_loose_pieces(target, vertices, faces, label, count: int):
    """The target's spectral mesh with its loose pieces appended (their vertices after the spectral mesh's),
    for the registration: each loose vertex's eigenfunction values are the body's at its closest place on it,
    so every piece moves in the fit as `tritex.transfer.correspond.deformed_points` moves it after.

    Why: a body of several shells (Kenney's character: torso, head, arms and legs apart) registered by its
    largest shell alone has that torso stretched over the source's head and limbs; with its pieces in
    the fit, the source's limbs pull on the target's limbs.
    """
    vertices, faces = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    if count < 2:
        return target
    body = body_piece(vertices, faces, label, target.vertices)
    loose_faces = faces[label != body]
    used, local = np.unique(loose_faces, return_inverse=True)
    points = vertices[used]
    face, bary = locate(target.vertices, target.faces, points)
    evecs = np.einsum("nk,nkd->nd", bary, target.evecs[target.faces[face]])
    tri = points[local.reshape(-1, 3)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    areas = np.bincount(local.reshape(-1), weights=np.repeat(area / 3, 3), minlength=len(used))
    n = len(target.vertices)
    return dataclasses.replace(target, vertices=np.concatenate([target.vertices, points]),
                               faces=np.concatenate([target.faces, n + local.reshape(-1, 3)]),
                               evecs=np.concatenate([target.evecs, evecs]), areas=np.concatenate([target.areas, areas]))
