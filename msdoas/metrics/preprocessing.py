"""The MOTChallenge preprocessing of gt and tracker boxes before they are scored.

Preprocessing follows the official MOT17 evaluation: per frame, tracker boxes matched
(Hungarian, IoU >= 0.5) to gt boxes of distractor classes (2 person on vehicle, 7 static
person, 8 distractor, 12 reflection) are dropped; gt is kept where ``consider != 0`` and
class = 1 (MOT15 gt reads as class 1); visibility is not used.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from msdoas.boxes import iou

DISTRACTOR_CLASSES = (2, 7, 8, 12)
IOU_THRESHOLD = 0.5


def by_frame(table: pd.DataFrame) -> tuple[dict, np.ndarray, np.ndarray]:
    """Row positions per frame, ids and boxes as arrays: per-frame work without pandas."""
    return (table.groupby("frame").indices, table["id"].to_numpy(),
            table[["x", "y", "w", "h"]].to_numpy(np.float64))


def preprocess(gt: pd.DataFrame, results: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The MOTChallenge preprocessing (see the module docstring)."""
    keep = np.ones(len(results), bool)
    gt_class = gt["class"].to_numpy()
    distractor_frames = np.unique(gt["frame"].to_numpy()[np.isin(gt_class,
                                                                 DISTRACTOR_CLASSES)])
    if len(distractor_frames) and len(results):
        res_by_frame, _, res_boxes = by_frame(results)
        gt_by_frame, _, gt_boxes = by_frame(gt)
        for frame in distractor_frames:
            rows = res_by_frame.get(frame)
            if rows is None:
                continue
            # Match against every gt box of the frame, then drop the hypotheses whose match
            # is a distractor, as the official devkit does.
            g = gt_by_frame[frame]
            overlap = iou(gt_boxes[g], res_boxes[rows])
            cost = np.where(overlap >= IOU_THRESHOLD, 1 - overlap, 1e6)
            gi, hi = linear_sum_assignment(cost)
            ok = overlap[gi, hi] >= IOU_THRESHOLD
            is_distractor = np.isin(gt_class[g][gi[ok]], DISTRACTOR_CLASSES)
            keep[rows[hi[ok][is_distractor]]] = False
    kept_gt = gt[(gt["consider"] != 0) & (gt["class"] == 1)]
    return kept_gt, results[keep]
