"""The per-sequence appearance scale learnt from same-frame detections
(msdoas.tracking.calibration)."""

from __future__ import annotations

import numpy as np
import pytest

from msdoas.doas import single_shot_doas_matrix
from msdoas.tracking.calibration import MIN_PAIRS, NEGATIVE_MARGIN, NegativeScale
from msdoas.tracking.settings import TrackerSettings
from msdoas.tracking.tracker import Tracker


def _frame(rng: np.random.Generator, n: int, spread: float) -> np.ndarray:
    """``n`` unit features around one direction: small ``spread``, a compressed domain."""
    base = np.ones(16, np.float32) / 4
    feats = base + spread * rng.standard_normal((n, 16)).astype(np.float32)
    return feats / np.linalg.norm(feats, axis=1, keepdims=True)


def test_the_scale_stays_at_one_until_enough_pairs_are_seen():
    scale = NegativeScale()
    doas = np.array([0.2, 0.7, 0.95])
    scale.observe(_frame(np.random.default_rng(0), 5, 0.1))  # 10 pairs
    assert scale.median() is None and scale.factor() == 1.0
    np.testing.assert_array_equal(scale.apply(doas), doas)
    scale.observe(_frame(np.random.default_rng(0), 1, 0.1))  # one detection: no pair
    assert int(scale.counts.sum()) == 10 < MIN_PAIRS


def test_a_compressed_domain_reads_its_strangers_at_the_negative_margin():
    rng = np.random.default_rng(1)
    scale = NegativeScale()
    frames = [_frame(rng, 8, 0.08) for _ in range(10)]
    for feats in frames:
        scale.observe(feats)
    pairs = np.concatenate([single_shot_doas_matrix(f, f)[np.triu_indices(8, 1)]
                            for f in frames])
    assert np.median(pairs) > 0.5  # strangers look alike before the rescaling
    assert scale.median() == pytest.approx(np.median(pairs), abs=2 / 400)
    assert np.median(scale.apply(pairs)) == pytest.approx(NEGATIVE_MARGIN, abs=0.01)
    # Monotone, and 0 and 1 are kept: the order of the candidates never changes.
    grid = np.linspace(0, 1, 101)
    rescaled = scale.apply(grid)
    assert np.all(np.diff(rescaled) >= 0) and rescaled[0] == 0
    assert rescaled[-1] == pytest.approx(1)


def test_the_tracker_rescales_only_when_asked_and_only_with_features():
    assert Tracker(TrackerSettings(), "ssdoas").scale is not None
    assert Tracker(TrackerSettings(appearance_scale="none"), "ssdoas").scale is None
    assert Tracker(TrackerSettings(), "motion").scale is None
    with pytest.raises(ValueError, match="appearance_scale"):
        TrackerSettings(appearance_scale="median")


def test_the_tracker_rescales_the_doas_of_the_scored_pairs():
    """The tracker's DoAS of the pairs it scores is the strategy's, rescaled by the
    sequence's scale (the other entries are never read, so they are left as they are)."""
    rng = np.random.default_rng(2)
    tracker = Tracker(TrackerSettings(), "ssdoas")
    tracker.appearance.begin_frame(_frame(rng, 4, 0.08))
    tracker.appearance.born(np.arange(4))
    for _ in range(10):
        tracker.scale.observe(_frame(rng, 8, 0.08))
    assert tracker.scale.factor() != 1.0
    tracker.appearance.begin_frame(_frame(rng, 3, 0.08))
    scored = np.zeros((4, 3), bool)
    scored[[0, 2, 3], [1, 1, 0]] = True
    raw = tracker.appearance.similarity(scored, np.arange(3))
    got = tracker._similarity(scored, np.arange(3))
    np.testing.assert_array_equal(got[scored], tracker.scale.apply(raw[scored]))
    assert not np.allclose(got[scored], raw[scored])
