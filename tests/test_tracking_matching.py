"""The association's parts (msdoas.tracking.matching): the assignment and its cost bound,
the first stage's cost, settled pairs, re-identification candidates."""

from __future__ import annotations

import numpy as np

from msdoas.tracking.matching import assign, association_cost, settled_pairs


def _lists(*arrays: np.ndarray) -> tuple[list[int], ...]:
    return tuple(a.tolist() for a in arrays)


def test_assign_respects_forbidden_pairs_and_the_cost_bound():
    cost = np.array([[0.1, 0.9, np.inf], [0.2, np.inf, 0.8], [np.inf, np.inf, np.inf]])
    rows, cols, left_rows, left_cols = assign(cost, max_cost=0.85)
    assert list(zip(rows.tolist(), cols.tolist())) == [(0, 0), (1, 2)]
    assert left_rows.tolist() == [2] and left_cols.tolist() == [1]
    rows, cols, left_rows, left_cols = assign(cost, max_cost=0.5)
    assert list(zip(rows.tolist(), cols.tolist())) == [(0, 0)]
    assert left_rows.tolist() == [1, 2] and left_cols.tolist() == [1, 2]
    assert _lists(*assign(np.zeros((0, 3)), 1.0)) == ([], [], [], [0, 1, 2])
    assert _lists(*assign(np.zeros((2, 0)), 1.0)) == ([], [], [0, 1], [])


def test_association_cost_mixes_appearance_and_motion():
    similarity = np.array([[1.0, 0.0], [0.5, 0.25]])
    overlap = np.array([[0.0, 1.0], [0.5, 0.75]])
    want = 0.6 * (1 - similarity) + 0.4 * (1 - overlap)
    np.testing.assert_allclose(association_cost(similarity, overlap, 0.6), want)
    np.testing.assert_allclose(association_cost(similarity, overlap, 0.0), 1 - overlap)


def test_settled_pairs_are_the_lone_pairs_whose_cost_bound_decides():
    feasible = np.array([[1, 0, 0, 0],
                         [0, 1, 1, 0],
                         [0, 0, 0, 1],
                         [0, 0, 0, 0]], bool)
    overlap = np.array([[0.9, 0.0, 0.0, 0.0],
                        [0.0, 0.9, 0.9, 0.0],
                        [0.0, 0.0, 0.0, 0.5],
                        [0.0, 0.0, 0.0, 0.0]])
    # w = 0.6, max_cost = 0.7: a lone pair is settled in at IoU >= 0.75 (0.6 + 0.4 * 0.25).
    settled = settled_pairs(feasible, overlap, 0.6, 0.7)
    np.testing.assert_array_equal(np.flatnonzero(settled), [0])  # row 1 has two pairs
    # At IoU 0.5 the motion term is 0.2: decided by the DoAS, unless max_cost < 0.2 (out).
    assert not settled[2, 3] and settled_pairs(feasible, overlap, 0.6, 0.15)[2, 3]
    assert not settled_pairs(feasible, overlap, 0.9, 0.7).any()  # 0.9 + 0.1 (1 - IoU) > 0.7


def test_reid_candidates_are_near_and_of_a_like_height():
    from msdoas.tracking.matching import reid_candidates
    lost = np.array([[100.0, 100, 0.4, 50]])  # cx, cy, a, h
    dets = np.array([[190.0, 100, 0.4, 50], [220.0, 100, 0.4, 50], [110.0, 100, 0.4, 100],
                     [110.0, 100, 0.4, 40]])
    assert reid_candidates(lost, dets, 2.0).tolist() == [[True, False, False, True]]
