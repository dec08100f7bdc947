"""The appearance scale of a sequence, learnt from its own detections without labels.

An embedding learnt in one domain compresses another: on real people the synthetic-trained
embedding gives two different people a single-shot DoAS near 0.7, where synthetic ones get
0.25, so every appearance threshold chosen on synthetic sequences reads real strangers as
alike. Two detections of one frame are different people, so the frame gives negatives for
free: :class:`NegativeScale` keeps the distribution of their single-shot DoAS over the frames
seen so far (online: no future frame) and rescales every DoAS, monotonically, so that their
median reads as the N2M loss's negative margin (DoAS 0.3). A DoAS is 1 - tanh(d / 2) of a
squared distance d, so the rescaling multiplies d by one factor: ``atanh(1 - s)`` scales.
"""

from __future__ import annotations

import numpy as np

from msdoas.doas import single_shot_doas_matrix

NEGATIVE_MARGIN = 0.3  # the DoAS of the N2M loss's negative margin (embedding.margins[0])
MIN_PAIRS = 50  # same-frame pairs seen before the scale moves from 1
BINS = 400  # resolution of the running distribution of same-frame DoAS
_EPS = 1e-6


class NegativeScale:
    """Running median of the same-frame single-shot DoAS, and the DoAS rescaled by it."""

    def __init__(self) -> None:
        self.counts = np.zeros(BINS, np.int64)

    def observe(self, features: np.ndarray) -> None:
        """Add the pairs of one frame's (high-score) detection features."""
        if len(features) < 2:
            return
        upper = np.triu_indices(len(features), 1)
        doas = single_shot_doas_matrix(features, features)[upper]
        bins = np.minimum((doas * BINS).astype(np.int64), BINS - 1)
        self.counts += np.bincount(bins, minlength=BINS)

    def median(self) -> float | None:
        """The median same-frame DoAS so far (None before ``MIN_PAIRS`` pairs)."""
        total = int(self.counts.sum())
        if total < MIN_PAIRS:
            return None
        k = int(np.searchsorted(np.cumsum(self.counts), total / 2))
        return (k + 0.5) / BINS

    def factor(self) -> float:
        """The factor on ``atanh(1 - DoAS)`` that puts the median at the negative margin."""
        median = self.median()
        if median is None:
            return 1.0
        return float(np.arctanh(1 - NEGATIVE_MARGIN)
                     / np.arctanh(np.clip(1 - median, _EPS, 1 - _EPS)))

    def apply(self, doas: np.ndarray) -> np.ndarray:
        """``doas`` rescaled (monotone; 0 stays 0 and 1 stays 1)."""
        factor = self.factor()
        if factor == 1.0:
            return doas
        return 1 - np.tanh(np.arctanh(np.clip(1 - doas, 0, 1 - _EPS)) * factor)
