"""The single-shot DoAS (degree of appearance similarity) of two embeddings, in NumPy.

Kept apart from :mod:`msdoas.embedding` so the trackers and evaluations that only compare
stored features do not import torch.
"""

from __future__ import annotations

import numpy as np

ORDERED_EVIDENCE = 3  # the evidence also gives the distances of x0 to x1..x3 in order


def single_shot_doas(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Single-shot DoAS (paper Sec. 6.2): 1 - tanh(||a - b||^2 / 2), in (0, 1], 1 = identical.

    Broadcasts over leading axes (features on the last axis); it is the complement of the
    N2M-normalised distance, so the loss margins read as similarities 0.7 and 0.3.
    """
    d = np.square(np.asarray(a, np.float32) - np.asarray(b, np.float32)).sum(axis=-1)
    return 1.0 - np.tanh(d / 2.0)


def single_shot_doas_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(A, N) single-shot DoAS of every row of ``a`` against every row of ``b``, by one
    matrix product (||a||^2 + ||b||^2 - 2 a.b) instead of an (A, N, D) difference."""
    a = np.asarray(a, np.float32)
    b = np.asarray(b, np.float32)
    d = squared_norms(a)[:, None] + squared_norms(b)[None, :] - 2.0 * (a @ b.T)
    return 1.0 - np.tanh(np.maximum(d, 0.0) / 2.0)


def squared_norms(rows: np.ndarray) -> np.ndarray:
    """(N,) squared norms of the rows of an (N, D) array (one pass, no squared copy)."""
    return np.vecdot(rows, rows)


def tanh_distance(squared: np.ndarray) -> np.ndarray:
    """1 - single-shot DoAS from squared distances (clipped at 0: a Gram's rounding), fp32."""
    distance = np.maximum(squared, 0.0)
    distance *= 0.5
    return np.tanh(distance, out=distance).astype(np.float32, copy=False)


def evidence_from_squared(squared: np.ndarray) -> np.ndarray:
    """(P, T) squared distances of a detection to a track's last T features, most recent
    first -> (P, T + 3) evidence, as
    :func:`msdoas.head.inputs.evidence` computes it in training (the MS-DoAS head's evidence
    contrast): 1 - single-shot DoAS, sorted, then x1..x3 in order."""
    distance = tanh_distance(squared)
    return evidence_from_parts(distance, distance[:, :ORDERED_EVIDENCE])


def evidence_from_parts(distance: np.ndarray, recent: np.ndarray) -> np.ndarray:
    """:func:`evidence_from_squared` from the (P, T) tanh distances 1 - DoAS in any order
    and the (P, ORDERED_EVIDENCE) most recent of them, most recent first."""
    return np.concatenate([np.sort(distance, axis=1), recent], axis=1)


def history_coherence_from_squared(within: np.ndarray) -> np.ndarray:
    """(A, T, T) squared distances between a track's last T features, most recent first ->
    (A, T, 3): each element's mean and least tanh(d^2 / 2) to the other elements, and its
    recency i / T, as :func:`msdoas.head.inputs.history_coherence` computes them in training."""
    count, T = within.shape[:2]
    recency = np.broadcast_to(np.arange(T, dtype=np.float32) / T, (count, T))
    return coherence_from_distances(tanh_distance(within), recency)


def coherence_from_distances(distance: np.ndarray, recency: np.ndarray) -> np.ndarray:
    """(A, T, T) tanh distances between the elements of each history (overwritten: its
    diagonal is used as scratch) and their (A, T) recency -> (A, T, 3): each element's
    mean and least distance to the other elements, and its recency."""
    count, T = distance.shape[:2]
    coherence = np.empty((count, T, 3), np.float32)
    diagonal = np.arange(T)
    distance[:, diagonal, diagonal] = 0.0
    np.add.reduce(distance, axis=2, out=coherence[..., 0])
    coherence[..., 0] /= T - 1
    distance[:, diagonal, diagonal] = np.inf
    np.minimum.reduce(distance, axis=2, out=coherence[..., 1])
    coherence[..., 2] = recency
    return coherence


def coherence_from_squared(squared: np.ndarray, coherence: np.ndarray) -> np.ndarray:
    """(P, T) squared distances of each pair's detection to its track's last T features and
    the (P, T, 3) :func:`history_coherence_from_squared` of that track -> (P, T, 4), the
    coherence elements of :func:`msdoas.head.inputs.coherence_elements`."""
    return np.concatenate([tanh_distance(squared)[..., None], coherence], -1)
