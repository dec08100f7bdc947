"""Binary-classification evaluation of similarity scores (higher score = same identity).

One sweep over the sorted scores gives the confusion counts at every distinct threshold; ROC
points, maximum accuracy and maximum F1 are read off it. A sample is predicted positive
when ``score >= threshold``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Sweep:
    """Confusion counts at each threshold, thresholds in decreasing order."""

    threshold: np.ndarray
    tp: np.ndarray
    fp: np.ndarray
    tn: np.ndarray
    fn: np.ndarray

    @property
    def accuracy(self) -> np.ndarray:
        return (self.tp + self.tn) / np.maximum(self.tp + self.fp + self.tn + self.fn, 1)


def sweep(scores: np.ndarray, labels: np.ndarray) -> Sweep:
    """Counts for the thresholds +inf (nothing positive) and every distinct score."""
    scores = np.asarray(scores, np.float64)
    labels = np.asarray(labels).astype(bool)
    if scores.shape != labels.shape or scores.ndim != 1:
        raise ValueError("scores and labels must be 1-d arrays of the same length")
    if not np.isfinite(scores).all():
        raise ValueError("scores contain NaN or inf")
    order = np.argsort(-scores, kind="stable")
    s, y = scores[order], labels[order]
    last_of_run = np.r_[s[1:] != s[:-1], True] if len(s) else np.zeros(0, bool)
    tp = np.cumsum(y)[last_of_run]
    fp = np.cumsum(~y)[last_of_run]
    positives, negatives = int(y.sum()), int((~y).sum())
    tp = np.r_[0, tp]
    fp = np.r_[0, fp]
    return Sweep(threshold=np.r_[np.inf, s[last_of_run]], tp=tp, fp=fp, tn=negatives - fp,
                 fn=positives - tp)


def max_accuracy(scores: np.ndarray, labels: np.ndarray) -> tuple[float, float]:
    """(best accuracy, the threshold reaching it); ties take the highest threshold."""
    result = sweep(scores, labels)
    best = int(np.argmax(result.accuracy))
    return float(result.accuracy[best]), float(result.threshold[best])
