"""Binary-classification evaluation of similarity scores (higher score = same identity).

One sweep over the sorted scores gives the confusion counts at every distinct threshold; ROC
points, maximum accuracy and maximum F1 are read off it. A sample is predicted positive
when ``score >= threshold``. No msdoas imports: the embedding and the heads use it for
model selection, the 5x5 evaluation (:mod:`msdoas.evaluation`) for its tables.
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


def counts_at(scores: np.ndarray, labels: np.ndarray, thresholds: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(tp, fp, tn, fn) when predicting positive at ``score >= threshold``."""
    scores = np.asarray(scores, np.float64)
    labels = np.asarray(labels).astype(bool)
    ascending = np.sort(scores)
    positive_scores = np.sort(scores[labels])
    predicted = len(scores) - np.searchsorted(ascending, thresholds, side="left")
    tp = len(positive_scores) - np.searchsorted(positive_scores, thresholds, side="left")
    fp = predicted - tp
    positives, negatives = int(labels.sum()), int((~labels).sum())
    return tp, fp, negatives - fp, positives - tp


ROC_COLUMNS = ["threshold", "tp", "fp", "tn", "fn", "tpr", "fpr", "ppv", "f1", "accuracy",
               "grid", "auc"]


def roc_table(scores: np.ndarray, labels: np.ndarray, grid_step: float = 0.05):
    """One row per threshold: the 0.05 grid of the paper plus every exact ROC point.

    ``ppv`` is 1 where nothing is predicted positive (no false alarm was made); ``f1`` is 0
    there. ``auc`` (the same in every row) integrates the exact ROC points by trapezoids.
    """
    import pandas as pd

    exact = sweep(scores, labels)
    grid = np.round(np.arange(0, 1 + grid_step / 2, grid_step), 10)
    g_tp, g_fp, g_tn, g_fn = counts_at(scores, labels, grid)
    table = pd.DataFrame({
        "threshold": np.r_[grid, exact.threshold],
        "tp": np.r_[g_tp, exact.tp], "fp": np.r_[g_fp, exact.fp],
        "tn": np.r_[g_tn, exact.tn], "fn": np.r_[g_fn, exact.fn],
        "grid": np.r_[np.ones(len(grid), bool), np.zeros(len(exact.threshold), bool)],
    })
    tp, fp, tn, fn = (table[c].to_numpy(np.float64) for c in ("tp", "fp", "tn", "fn"))
    table["tpr"] = tp / np.maximum(tp + fn, 1)
    table["fpr"] = fp / np.maximum(fp + tn, 1)
    table["ppv"] = np.where(tp + fp > 0, tp / np.maximum(tp + fp, 1), 1.0)
    denominator = 2 * tp + fp + fn
    table["f1"] = np.where(denominator > 0, 2 * tp / np.maximum(denominator, 1), 0.0)
    table["accuracy"] = (tp + tn) / np.maximum(tp + fp + tn + fn, 1)
    fpr = exact.fp / max(int(exact.fp[-1] + exact.tn[-1]), 1)
    tpr = exact.tp / max(int(exact.tp[-1] + exact.fn[-1]), 1)
    table["auc"] = float(np.trapezoid(tpr, fpr))
    table = table.sort_values(["threshold", "grid"], ascending=[False, False], kind="stable")
    return table[ROC_COLUMNS].reset_index(drop=True)


def best_of(table, metric: str, grid_only: bool = False) -> tuple[float, float]:
    """(maximum of ``metric`` over the table's thresholds, the threshold reaching it);
    ``grid_only``: over the paper's grid (multiples of 0.05) alone."""
    finite = table[np.isfinite(table["threshold"])]
    if grid_only:
        finite = finite[finite["grid"].astype(bool)]
    row = finite.loc[finite[metric].idxmax()]
    return float(row[metric]), float(row["threshold"])


def value_at(table, metric: str, threshold: float) -> float:
    """``metric`` when predicting positive at ``score >= threshold``: the table's row with
    the least threshold at or above it (the same positives; the ``inf`` row if none)."""
    above = table[table["threshold"] >= threshold]
    return float(above.loc[above["threshold"].idxmin(), metric])
