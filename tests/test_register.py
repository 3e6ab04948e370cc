"""The registration's tip pairing (a tail's tip pulls towards a tail's tip, never towards a hip), and the
torn-map measure its warning reads."""

import numpy as np
import pytest

from tritex.transfer.register import RegisterSettings, _paired_tips

# A pig's short tail after the coarse stages, beside a cat's hip (a tip off the midline, nearer)
# and the cat's tail pointing up (on the midline, further): the pair the keypoint benchmark found swapped.
PIG_TAIL = np.array([[0.0, 0.10, -0.42]])
CAT_TIPS = np.array([[0.061, 0.027, -0.377],  # hip
                     [0.0, 0.25, -0.47]])  # tail's tip


def test_a_midline_tip_pairs_with_a_midline_tip():
    rows, cols = _paired_tips(PIG_TAIL, CAT_TIPS, reach=0.2, midline=RegisterSettings().tip_midline)
    assert rows.tolist() == [0] and cols.tolist() == [1]


def test_without_the_midline_rule_the_nearer_hip_wins():
    rows, cols = _paired_tips(PIG_TAIL, CAT_TIPS, reach=0.2, midline=0.0)
    assert rows.tolist() == [0] and cols.tolist() == [0]


def test_tips_on_opposite_sides_never_pair():
    left_foot, right_foot = np.array([[0.09, -0.38, 0.18]]), np.array([[-0.05, -0.38, 0.18]])
    rows, _ = _paired_tips(left_foot, right_foot, reach=0.2, midline=RegisterSettings().tip_midline)
    assert len(rows) == 0
    rows, _ = _paired_tips(left_foot, right_foot, reach=0.2, midline=0.0)
    assert len(rows) == 1


# quaternius_cat -> khronos_fox after the coarse stages (the keypoint benchmark's tail swap): the fox's hanging tail tip
# beyond `tip_reach` of the cat's raised one, and spot's udder, a midline tip in the middle of the body.
FOX_TAIL = np.array([[0.0, -0.24, -0.53]])
CAT_TAIL = np.array([[0.0, 0.39, -0.47]])
SPOT_UDDER = np.array([[0.0, -0.33, -0.01]])


def test_a_raised_tail_pairs_with_a_hanging_one_beyond_the_reach_at_the_same_end():
    settings = RegisterSettings()
    assert np.linalg.norm(FOX_TAIL - CAT_TAIL) > settings.tip_reach
    rows, cols = _paired_tips(FOX_TAIL, CAT_TAIL, settings.tip_reach, settings.tip_midline, settings.tip_midline_reach, axis=2)
    assert rows.tolist() == [0] and cols.tolist() == [0]
    rows, _ = _paired_tips(FOX_TAIL, CAT_TAIL, settings.tip_reach, settings.tip_midline, 0.0, axis=2)
    assert len(rows) == 0


def test_a_tail_tip_never_pairs_with_a_tip_in_the_middle_of_the_body():
    settings = RegisterSettings()
    assert np.linalg.norm(FOX_TAIL - SPOT_UDDER) < settings.tip_midline_reach  # near enough, but not at the body's end
    rows, _ = _paired_tips(FOX_TAIL, SPOT_UDDER, settings.tip_reach, settings.tip_midline, settings.tip_midline_reach, axis=2)
    assert len(rows) == 0
    rows, _ = _paired_tips(FOX_TAIL, SPOT_UDDER, settings.tip_reach, settings.tip_midline, settings.tip_midline_reach, axis=1)
    assert len(rows) == 1  # along the other axis the two lie level: the axis decides


def test_a_fin_in_the_middle_of_the_body_never_pairs_with_the_fin_across_it():
    settings = RegisterSettings()
    dorsal = np.array([[0.0, 0.25, 0.1]])
    nose, tail, ventral = [0.0, 0.0, 0.5], [0.0, 0.0, -0.5], [0.0, -0.15, 0.1]
    rows, _ = _paired_tips(dorsal, np.array([nose, tail, ventral]), settings.tip_reach, settings.tip_midline,
                           settings.tip_midline_reach, axis=2)
    assert len(rows) == 0  # level along the body, within the midline reach, but at neither end of it


def test_leftover_midline_tips_pair_one_to_one():
    settings = RegisterSettings()
    two_tails = np.concatenate([FOX_TAIL, FOX_TAIL + [0.0, -0.1, 0.0]])
    rows, cols = _paired_tips(two_tails, CAT_TAIL, settings.tip_reach, settings.tip_midline, settings.tip_midline_reach, axis=2)
    assert rows.tolist() == [0] and cols.tolist() == [0]  # the nearer of the two, once


def test_a_scattered_map_tears_past_the_warning_and_a_smooth_one_tears_nothing():
    import trimesh
    from types import SimpleNamespace

    from tritex.transfer.correspond import TORN_SHARE, torn_fraction

    sphere = trimesh.creation.icosphere(subdivisions=3)
    target = SimpleNamespace(vertices=np.asarray(sphere.vertices), faces=np.asarray(sphere.faces))
    assert torn_fraction(target, 0.5 * target.vertices) == 0.0  # a uniform shrink stretches every edge alike
    scattered = target.vertices.copy()  # the left half's images shuffled, the right half's kept
    left = np.flatnonzero(scattered[:, 0] < 0)
    scattered[left] = scattered[np.random.default_rng(0).permutation(left)]
    assert torn_fraction(target, scattered) > TORN_SHARE


def _rotation(axis, degrees):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.radians(degrees) * np.asarray(axis, np.float64) / np.linalg.norm(axis)).as_matrix()


def _sphere():
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=2)
    return np.asarray(sphere.vertices), np.asarray(sphere.faces, np.int64)


def test_local_rotations_recover_the_turn_of_a_rigidly_turned_surface():
    from tritex.transfer.register import local_rotations, mesh_edges

    vertices, faces = _sphere()
    edges = mesh_edges(faces)
    assert len(edges) == 3 * len(faces) // 2  # a closed surface: every edge between two faces, counted once
    turn = _rotation([1, 2, 3], 40)
    rest = vertices[edges[:, 0]] - vertices[edges[:, 1]]
    rot = local_rotations(rest, rest @ turn.T, edges, len(vertices))
    assert np.abs(rot - turn).max() < 1e-9
    mirrored = local_rotations(rest, rest * [-1, 1, 1], edges, len(vertices))  # a reflection is no rotation
    assert np.allclose(np.linalg.det(mirrored), 1.0)


def test_the_rigid_step_wants_a_sheared_surface_back_at_its_own_edge_lengths():
    from tritex.transfer.register import _rigid_edges, mesh_edges

    vertices, faces = _sphere()
    edges = mesh_edges(faces)
    turned = vertices @ _rotation([0, 1, 0], 30).T
    wanted, rest = _rigid_edges(vertices, turned, edges, np.eye(3))
    assert np.abs(wanted - (turned[edges[:, 0]] - turned[edges[:, 1]])).max() < 1e-9  # a rigid turn is already as wanted
    sheared = vertices + np.outer(vertices[:, 1], [0.6, 0, 0])  # the top slides sideways over the bottom
    wanted, rest = _rigid_edges(vertices, sheared, edges, np.eye(3))
    moved = sheared[edges[:, 0]] - sheared[edges[:, 1]]
    stretch = lambda e: np.abs(np.linalg.norm(e, axis=1) / np.linalg.norm(rest, axis=1) - 1).mean()
    assert stretch(moved) > 0.1 and stretch(wanted) < 0.25 * stretch(moved)
    stretched, _ = _rigid_edges(vertices, sheared, edges, np.diag([2.0, 1, 1]))  # the affine part's stretch is not undone
    assert np.linalg.norm(stretched, axis=1).mean() > 1.2 * np.linalg.norm(wanted, axis=1).mean()


def test_a_loose_piece_joins_the_registration_with_the_body_s_values_beside_it():
    from tritex.features.spectral import Spectral
    from tritex.transfer.pieces import piece_labels, with_loose_pieces

    vertices, faces = _sphere()
    n = len(vertices)
    body = Spectral(vertices, faces, np.zeros(3), vertices.copy(), np.full(n, 1.0 / n), np.zeros((n, 3), np.int64),
                    np.zeros((n, 3)), 0, 1.0, 2)  # eigenfunctions: the coordinates, so a value says where on the body
    arm = np.array([[1.0, 0.05, 0.0], [1.0, -0.05, 0.0], [1.3, -0.6, 0.0], [1.3, -0.7, 0.0]])  # a strip off the right side
    all_vertices = np.concatenate([arm, vertices])  # the loose piece first: the body is found, not assumed
    all_faces = np.concatenate([np.array([[0, 1, 2], [1, 3, 2]]), 4 + faces])
    label, count = piece_labels(all_vertices, all_faces)
    assert count == 2
    whole = with_loose_pieces(body, all_vertices, all_faces, label, count)
    assert len(whole.vertices) == n + 4 and np.array_equal(whole.vertices[n:], arm)
    assert np.array_equal(whole.faces[: len(faces)], faces) and np.array_equal(whole.faces[len(faces):], n + np.array([[0, 1, 2], [1, 3, 2]]))
    assert np.isclose(whole.areas[n:].sum(), 0.5 * (0.1 * 0.3 + 0.1 * 0.3) * 1.0, rtol=0.3)  # the strip's area, its vertices' shares
    beside = arm / np.linalg.norm(arm, axis=1, keepdims=True)  # each arm vertex's closest place on the (faceted unit) body
    assert np.abs(whole.evecs[n:] - beside).max() < 0.06 and whole.evecs[n + 3, 1] < -0.45 < 0.04 < whole.evecs[n, 1]
    assert with_loose_pieces(body, vertices, faces, *piece_labels(vertices, faces)) is body  # one piece: the body alone


def test_feature_aware_pairing_takes_the_partner_whose_feature_agrees_over_a_nearer_one():
    from scipy.spatial import cKDTree

    from tritex.transfer.register import RegisterSettings, _pairs

    ref = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [1.0, 0.0, 0.0]])
    ref_features = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 1.0]])
    up = np.tile([0.0, 0.0, 1.0], (3, 1))
    query, query_features = np.array([[0.01, 0.0, 0.0]]), np.array([[0.0, 1.0]])
    geometric = _pairs(query, up[:1], cKDTree(ref), up, RegisterSettings(feature_weight=0.0), (query_features, ref_features))
    by_feature = _pairs(query, up[:1], cKDTree(ref), up, RegisterSettings(feature_weight=0.1), (query_features, ref_features))
    assert geometric[0][0] == 0  # the nearest
    assert by_feature[0][0] == 1  # 0.04 farther, its feature the query's
    assert by_feature[1][0] == pytest.approx(0.04)
    far = _pairs(query, up[:1], cKDTree(ref), up, RegisterSettings(feature_weight=0.01), (query_features, ref_features))
    assert far[0][0] == 0  # a weight under the gap in distance keeps the nearest


def test_starts_side_by_side_stop_a_hopeless_start_and_one_at_a_better_one_s_place():
    import dataclasses

    from tritex.features.spectral import Spectral
    from tritex.transfer.register import register_starts, source_surface

    vertices, faces = _sphere()
    n = len(vertices)
    body = Spectral(vertices, faces, np.zeros(3), vertices.copy(), np.full(n, 1.0 / n), np.zeros((n, 3), np.int64),
                    np.zeros((n, 3)), 0, 1.0, 2)
    settings = RegisterSettings()
    source = source_surface(vertices, faces, settings)
    off = np.eye(4)
    off[:3, 3] = [0.0, 0.0, 3.0]  # beside the source, not on it
    starts = {"on": (np.eye(4), None), "again": (np.eye(4), None), "off": (off, None)}
    settled = register_starts(body, source, starts, settings)
    assert list(settled) == ["on"]  # "again" reached its place, "off" stayed far above its energy
    assert settled["on"].energy < 1e-4
    every = register_starts(body, source, starts, dataclasses.replace(settings, settle_stages=len(settings.schedule)))
    assert sorted(every) == ["again", "off", "on"]
    assert every["again"].energy == settled["on"].energy == every["on"].energy
    assert every["off"].energy > 100 * every["on"].energy
