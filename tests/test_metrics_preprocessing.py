"""The MOTChallenge preprocessing (msdoas.metrics.preprocessing): which gt is scored and
which tracker boxes the distractors take out."""

from __future__ import annotations

import numpy as np
import pandas as pd

from msdoas.metrics.preprocessing import by_frame, preprocess
from msdoas.metrics.scoring import mot_summary


def _boxes(rows, extra: dict) -> pd.DataFrame:
    """(frame, id, x) rows of 20x50 boxes at y = 0, with ``extra``'s columns."""
    table = pd.DataFrame(rows, columns=["frame", "id", "x"]).assign(y=0.0, w=20.0, h=50.0)
    return table.assign(**extra)


def test_preprocessing_drops_boxes_on_distractors():
    gt = pd.DataFrame({"frame": [1, 1], "id": [1, 2], "x": [0.0, 100.0], "y": [0.0, 0.0],
                       "w": [20.0, 20.0], "h": [50.0, 50.0], "consider": [1, 0],
                       "class": [1, 7], "visibility": [1.0, 1.0]})
    results = pd.DataFrame({"frame": [1, 1, 1], "id": [5, 6, 7], "x": [0.0, 101.0, 300.0],
                            "y": [0.0, 0.0, 0.0], "w": [20.0, 20.0, 20.0],
                            "h": [50.0, 50.0, 50.0], "score": [1.0, 1.0, 1.0]})
    kept_gt, kept = preprocess(gt, results)
    assert kept_gt["id"].tolist() == [1]
    assert kept["id"].tolist() == [5, 7]  # the box on the static person is not an FP
    row = mot_summary({"s": (gt, results)}).loc["s"]
    assert (row["FP"], row["FN"]) == (1, 0)


def test_only_boxes_the_matching_gives_a_distractor_are_dropped():
    """Frame 1: a pedestrian at x=0 and a distractor (class 7) at x=4, both overlapping the
    boxes at x=1 and x=3.5; the Hungarian match gives x=1 the pedestrian (kept) and x=3.5
    the distractor (dropped). A box at IoU 1/3 of a reflection (class 12) is not matched to
    it and stays; frame 2 has no distractor, so its box on the spot of one stays. Gt keeps
    class 1 with consider != 0 only."""
    gt = _boxes([(1, 1, 0.0), (1, 2, 4.0), (1, 3, 200.0), (1, 4, 300.0), (1, 5, 400.0),
                 (2, 1, 0.0)],
                {"consider": [1, 1, 0, 1, 1, 1], "class": [1, 7, 1, 12, 2, 1],
                 "visibility": 1.0})
    results = _boxes([(1, 10, 1.0), (1, 11, 3.5), (1, 12, 310.0), (1, 13, 200.0),
                      (1, 14, 401.0), (2, 15, 4.0)], {"score": 1.0})
    kept_gt, kept = preprocess(gt, results)
    assert list(zip(kept_gt["frame"], kept_gt["id"])) == [(1, 1), (2, 1)]
    assert kept["id"].tolist() == [10, 12, 13, 15]  # 11 and 14 sit on distractors
    # Without any distractor in the gt, nothing is dropped.
    plain = gt.assign(**{"class": 1})
    assert preprocess(plain, results)[1]["id"].tolist() == results["id"].tolist()


def test_by_frame_gives_each_frames_rows_ids_and_boxes():
    table = _boxes([(3, 7, 1.0), (1, 8, 2.0), (3, 9, 3.0)], {})
    rows, ids, boxes = by_frame(table)
    assert {f: r.tolist() for f, r in rows.items()} == {1: [1], 3: [0, 2]}
    assert ids.tolist() == [7, 8, 9]
    assert boxes.dtype == np.float64 and boxes[2].tolist() == [3.0, 0.0, 20.0, 50.0]
