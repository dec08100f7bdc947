"""Association: the first stage's cost, the pairs no appearance value can change, and the
minimum-cost assignment (scipy's ``linear_sum_assignment``, as ByteTrack's ``matching.py``).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from msdoas.tracking.kalman import CHI2_95_4DOF


def association_cost(similarity: np.ndarray | float, overlap: np.ndarray,
                     appearance_weight: float) -> np.ndarray:
    """The first stage's cost ``w (1 - DoAS) + (1 - w) (1 - IoU)``."""
    return (appearance_weight * (1 - similarity)
            + (1 - appearance_weight) * (1 - overlap))


def settled_pairs(feasible: np.ndarray, overlap: np.ndarray, appearance_weight: float,
                  max_cost: float) -> np.ndarray:
    """(A, N) bool: the feasible pairs whose match no appearance value can change.

    Such a pair is the only feasible one of its track and of its detection, so the
    assignment takes it if and only if its cost is within ``max_cost``; and that holds for
    every DoAS in [0, 1] (the motion term alone is low enough: IoU >= 0.75 at the default
    settings) or for none (it is too high even at DoAS 1). The cost
    :func:`association_cost` rounds monotonically in the DoAS, so its values at DoAS 0 and
    1 bound the rounded costs too.
    """
    lone = (feasible & (feasible.sum(axis=1, keepdims=True) == 1)
            & (feasible.sum(axis=0, keepdims=True) == 1))
    always = association_cost(0.0, overlap, appearance_weight) <= max_cost
    never = association_cost(1.0, overlap, appearance_weight) > max_cost
    return lone & (always | never)


def feasible_pairs(overlap: np.ndarray, min_iou: float, gating_pairs=None,
                   rows_allowed: np.ndarray | None = None) -> np.ndarray:
    """(A, N) bool: pairs of the ``rows_allowed`` (default all) with IoU >= ``min_iou``
    and, given ``gating_pairs(rows, cols)`` (the squared Mahalanobis distances of those
    pairs), inside the chi-square 95% gate; the gate is computed only for the pairs left."""
    feasible = overlap >= min_iou
    if rows_allowed is not None:
        feasible &= rows_allowed[:, None]
    if gating_pairs and feasible.any():
        rows, cols = np.nonzero(feasible)
        outside = gating_pairs(rows, cols) > CHI2_95_4DOF
        feasible[rows[outside], cols[outside]] = False
    return feasible


def assign(cost: np.ndarray, max_cost: float) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                       np.ndarray]:
    """Minimum-cost one-to-one matches with ``cost <= max_cost`` (inf = forbidden), as index
    arrays: matched rows, their columns, rows left and columns left."""
    n_rows, n_cols = cost.shape
    rows = cols = np.zeros(0, np.intp)
    if n_rows and n_cols:
        bounded = np.where(np.isfinite(cost), cost, 1e6)
        rows, cols = linear_sum_assignment(bounded)
        kept = bounded[rows, cols] <= max_cost
        rows, cols = rows[kept], cols[kept]
    left_rows, left_cols = np.ones(n_rows, bool), np.ones(n_cols, bool)
    left_rows[rows] = False
    left_cols[cols] = False
    return rows, cols, np.flatnonzero(left_rows), np.flatnonzero(left_cols)


def match_by_iou(overlap: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray,
                                                                 np.ndarray, np.ndarray]:
    """ByteTrack's second stage: pairs with IoU >= ``threshold``, minimum total 1 - IoU;
    as :func:`assign`."""
    return assign(np.where(overlap >= threshold, 1 - overlap, np.inf), 1 - threshold)


def match_by_iou_among(overlaps: np.ndarray, tracks: np.ndarray, candidates: np.ndarray,
                       threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                  np.ndarray]:
    """:func:`match_by_iou` of the track rows ``tracks`` and the detections ``candidates``
    of the frame's (A, N) ``overlaps``: the matched rows, their detections, the rows and
    the detections left."""
    if not (len(tracks) and len(candidates)):
        return np.zeros(0, np.intp), np.zeros(0, np.intp), tracks, candidates
    rows, cols, left, _ = match_by_iou(overlaps[tracks][:, candidates], threshold)
    return tracks[rows], candidates[cols], tracks[left], np.delete(candidates, cols)


#: a re-identified detection's height is within this ratio of the track's (either way)
REID_HEIGHT_RATIO = 1.4


def reid_candidates(predicted: np.ndarray, measured: np.ndarray, radius: float) -> np.ndarray:
    """(L, N) bool: detections (N, 4) (cx, cy, a, h) near enough to lost tracks' predicted
    (L, 4) boxes to be them: centres within ``radius`` track heights and heights within
    :data:`REID_HEIGHT_RATIO`. Wider than the Kalman gate, which a lost track's
    prediction outgrows (or drifts out of) within a few frames."""
    heights = predicted[:, 3:4]
    distance = np.linalg.norm(predicted[:, None, :2] - measured[None, :, :2], axis=2)
    ratio = measured[None, :, 3] / heights
    return ((distance <= radius * heights) & (ratio < REID_HEIGHT_RATIO)
            & (ratio > 1 / REID_HEIGHT_RATIO))


def reidentify(state, similarity, tracks: np.ndarray, candidates: np.ndarray,
               measured: np.ndarray, radius: float, min_similarity: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The confirmed tracks among ``tracks`` that missed a frame or more (rows of the
    tracker's :class:`~msdoas.tracking.state.TrackState` ``state``), matched to the
    detections ``candidates`` (measured as (cx, cy, a, h)) that are :func:`reid_candidates`
    and whose ``similarity(feasible, candidates)`` (the appearance strategy's DoAS) reaches
    ``min_similarity``, most alike first. Returns the matched rows, their detections, the
    tracks and the candidates left."""
    none = np.zeros(0, np.intp)
    lost = tracks[state.confirmed[tracks] & (state.since_update[tracks] >= 1)]
    if not (len(lost) and len(candidates)):
        return none, none, tracks, candidates
    near = reid_candidates(state.mean[lost, :4], measured[candidates], radius)
    if not near.any():
        return none, none, tracks, candidates
    feasible = np.zeros((len(state), len(candidates)), bool)
    feasible[lost] = near
    alike = similarity(feasible, candidates)[lost]
    rows, cols, _, _ = assign(np.where(near & (alike >= min_similarity), 1 - alike, np.inf),
                              1.0)
    matched = lost[rows]
    return (matched, candidates[cols], tracks[~np.isin(tracks, matched)],
            np.delete(candidates, cols))
