"""ROC maths (msdoas.roc): confusion counts at every threshold, ROC tables, best thresholds."""

from __future__ import annotations

import numpy as np
import pytest

from msdoas.roc import best_of, counts_at, max_accuracy, roc_table, sweep


def test_confusion_counts_hand_computed():
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.6, 0.3])
    labels = np.array([1, 0, 1, 1, 0, 0])
    tp, fp, tn, fn = counts_at(scores, labels, np.array([0.95, 0.75, 0.6, 0.0]))
    assert tp.tolist() == [0, 1, 3, 3] and fp.tolist() == [0, 1, 2, 3]
    assert tn.tolist() == [3, 2, 1, 0] and fn.tolist() == [3, 2, 0, 0]
    table = roc_table(scores, labels)
    at = table[table["grid"] & np.isclose(table["threshold"], 0.6)].iloc[0]
    assert (at["tp"], at["fp"], at["tn"], at["fn"]) == (3, 2, 1, 0)
    assert at["tpr"] == 1.0 and at["fpr"] == pytest.approx(2 / 3)
    assert at["ppv"] == pytest.approx(3 / 5) and at["f1"] == pytest.approx(2 * 3 / (6 + 2))
    assert at["accuracy"] == pytest.approx(4 / 6)
    # Every ROC point appears: one per distinct score, plus +inf.
    assert sorted(table.loc[~table["grid"], "threshold"].tolist())[:-1] == [0.3, 0.6, 0.7,
                                                                           0.8, 0.9]
    assert set(np.round(table.loc[table["grid"], "threshold"], 2)) == set(
        np.round(np.arange(0, 1.0001, 0.05), 2))


def test_metrics_match_reference_formulas_on_random_scores():
    rng = np.random.default_rng(0)
    labels = rng.random(400) < 0.5
    scores = np.round(np.clip(labels * 0.3 + rng.normal(0.4, 0.2, 400), 0, 1), 2)  # ties
    table = roc_table(scores, labels)
    for _, row in table[np.isfinite(table["threshold"])].iterrows():
        predicted = scores >= row["threshold"]
        tp = int((predicted & labels).sum())
        fp = int((predicted & ~labels).sum())
        assert (row["tp"], row["fp"]) == (tp, fp)
        assert row["accuracy"] == pytest.approx((tp + (~predicted & ~labels).sum()) / 400)
    # AUC is the Mann-Whitney statistic (ties count one half).
    pos, neg = scores[labels], scores[~labels]
    greater = (pos[:, None] > neg[None, :]).mean() + 0.5 * (pos[:, None] == neg[None, :]).mean()
    assert table["auc"].iloc[0] == pytest.approx(greater)
    accuracy, threshold = best_of(table, "accuracy")
    assert accuracy == pytest.approx(max_accuracy(scores, labels)[0])
    assert accuracy == pytest.approx(((scores >= threshold) == labels).mean())
    best = max(((scores >= t) == labels).mean() for t in np.unique(scores))
    assert accuracy == pytest.approx(best)
    s = sweep(scores, labels)
    assert s.tp[-1] == labels.sum() and s.fp[-1] == (~labels).sum()


def test_sweep_refuses_bad_scores():
    with pytest.raises(ValueError, match="same length"):
        sweep(np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="NaN or inf"):
        sweep(np.array([0.1, np.nan]), np.array([1, 0]))


# ------------------------------------------------------------------ stage entries
