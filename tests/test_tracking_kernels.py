"""The tracker's compiled per-pair loops (msdoas.tracking.kernels) against the NumPy maths
they replace: msdoas.doas's training-time functions and the coherence branch's layers."""

from __future__ import annotations

import numpy as np

from msdoas.doas import evidence_from_parts, tanh_distance
from msdoas.tracking import kernels

T, D = 5, 7


def _rings(rng, tracks: int = 4):
    raw = rng.normal(size=(tracks, T, D)).astype(np.float32)
    return raw, np.square(raw).sum(-1)


def _tanh_to(raw, track, query):
    squared = np.square(raw[track].astype(np.float64) - query).sum(-1)
    return tanh_distance(squared.astype(np.float32))


def test_ring_distances_are_the_tanh_distances_in_any_order_of_tracks():
    """Each query's distances to its track's ring, and each inner slot's to its own ring,
    whether the tracks come sorted, interleaved, or only in one of the two lists."""
    rng = np.random.default_rng(0)
    raw, raw_norm = _rings(rng)
    queries = rng.normal(size=(6, D)).astype(np.float32)
    norms = np.square(queries).sum(1)
    tracks, rows = np.array([2, 0, 2, 3, 1, 2]), np.array([5, 0, 1, 2, 4, 3])
    inner_tracks, inner_slots = np.array([3, 2, 0, 2]), np.array([1, 4, 0, 2])
    inner = np.full((4, T), np.nan, np.float32)
    out = kernels.ring_tanh_distances(raw, raw_norm, inner_tracks, inner_slots, inner, tracks,
                                      queries, rows, norms, np.full((6, T), np.nan, np.float32))
    for k, (track, row) in enumerate(zip(tracks, rows)):
        np.testing.assert_allclose(out[k], _tanh_to(raw, track, queries[row]), atol=1e-5)
    for k, (track, slot) in enumerate(zip(inner_tracks, inner_slots)):
        np.testing.assert_allclose(inner[k], _tanh_to(raw, track, raw[track, slot]), atol=1e-5)
        assert abs(inner[k, slot]) < 1e-5  # a slot is at distance zero from itself


def test_ring_evidence_sorts_each_pair_and_reads_the_most_recent_slots():
    rng = np.random.default_rng(1)
    distance = rng.random((4, T)).astype(np.float32)
    distance[2, 1] = distance[2, 3]  # ties sort as NumPy's do
    newest = np.array([0, 2, 4, 1])
    got = kernels.ring_evidence(distance, newest, 3, np.empty((4, T + 3), np.float32))
    recent = distance[np.arange(4)[:, None], (newest[:, None] - np.arange(3)) % T]
    np.testing.assert_array_equal(got, evidence_from_parts(distance, recent))


def test_coherence_pooled_is_the_mean_and_max_of_the_two_relu_layers():
    """Each pair reads its own track's row of the kept terms; the second layer's outputs are
    pooled over the elements (mean, then max)."""
    rng = np.random.default_rng(2)
    width, second = 6, 4
    distance = rng.random((3, T)).astype(np.float32)
    terms = rng.normal(size=(5, T, width)).astype(np.float32)
    rows = np.array([4, 0, 4])
    weight = rng.normal(size=width).astype(np.float32)
    second_weight = rng.normal(size=(width, second)).astype(np.float32)
    second_bias = rng.normal(size=second).astype(np.float32)
    got = kernels.coherence_pooled(distance, terms, rows, weight, second_weight, second_bias,
                                   np.full((3, 2 * second), np.nan, np.float32))
    element = np.maximum(distance[..., None] * weight + terms[rows], 0)
    hidden = np.maximum(element @ second_weight + second_bias, 0)
    want = np.concatenate([hidden.mean(1), hidden.max(1)], axis=1)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_ring_track_terms_are_the_first_layer_of_each_slots_coherence():
    rng = np.random.default_rng(3)
    within = rng.random((3, T, T)).astype(np.float32)
    newest = np.array([1, 4, 0])
    weight = rng.normal(size=(3, 2)).astype(np.float32)
    bias = rng.normal(size=2).astype(np.float32)
    terms = np.full((3, T, 2), np.nan, np.float32)
    kernels.ring_track_terms(within, newest, np.array([2, 0]), weight, bias, terms)
    assert np.isnan(terms[1]).all()  # a track not asked for is left as it was
    for track in (0, 2):
        others = ~np.eye(T, dtype=bool)
        mean = np.where(others, within[track], 0).sum(1) / (T - 1)
        least = np.where(others, within[track], np.inf).min(1)
        recency = ((newest[track] - np.arange(T)) % T) / T
        coherence = np.stack([mean, least, recency], axis=1)
        np.testing.assert_allclose(terms[track], coherence @ weight + bias, rtol=1e-5,
                                   atol=1e-6)


def test_remember_rings_writes_each_hit_and_its_ring_distances():
    """A hit takes the ring's next slot; a pair scored this frame writes that slot's row and
    column of ``within`` from its latest distances (zero to itself), any other hit marks
    the slot stale."""
    rng = np.random.default_rng(4)
    raw, raw_norm = _rings(rng, tracks=3)
    within = rng.random((3, T, T)).astype(np.float32)
    before = within.copy()
    stale = np.zeros((3, T), bool)
    newest = np.array([4, 0, 2])
    features = rng.normal(size=(4, D)).astype(np.float32)
    norms = np.square(features).sum(1)
    scored_tracks, scored_dets = np.array([0, 2, 0]), np.array([3, 1, 3])
    scored = rng.random((3, T)).astype(np.float32)  # the pair (0, 3) scored twice: row 2
    kernels.remember_rings(raw, raw_norm, newest, within, stale, np.array([0, 1]),
                           np.array([3, 2]), features, norms, scored_tracks, scored_dets,
                           scored)
    np.testing.assert_array_equal(newest, [0, 1, 2])
    np.testing.assert_array_equal(raw[0, 0], features[3])
    np.testing.assert_array_equal(raw[1, 1], features[2])
    np.testing.assert_allclose(raw_norm[[0, 1], [0, 1]], norms[[3, 2]])
    want = scored[2].copy()
    want[0] = 0.0
    np.testing.assert_array_equal(within[0, 0], want)
    np.testing.assert_array_equal(within[0, :, 0], want)
    np.testing.assert_array_equal(within[1], before[1])  # unscored: stale, not rewritten
    np.testing.assert_array_equal(np.argwhere(stale), [[1, 1]])
