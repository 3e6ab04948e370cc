"""The registration's tip pairing (a tail's tip pulls towards a tail's tip, never towards a hip), and the
torn-map measure its warning reads."""

import numpy as np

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
