"""Detector-error statistics of sequences with gt and det: how a detector fails, in time.

A tracker's settings answer a detector's errors: how long a person stays missed, whether a
false alarm comes back in the next frame, whether two people become one box. These
statistics put a synthetic detector copy beside real sequences (``bench/realism.py``), so
the synthetic world can be calibrated to fail as real detectors do.

Every statistic is taken on the gt the metrics score (:func:`msdoas.metrics.preprocessing.
preprocess`: ``consider != 0`` and class 1; detections matched to distractor gt dropped) and
on matches at IoU >= 0.5, per frame, Hungarian, between that gt and the detections scored at
least the tracker's high threshold (``high``):

* ``recall``, ``precision``;
* ``miss_run_mean``: the mean length of the runs of consecutive missed frames of a gt track,
  ``long_miss_share``: the share of missed frames in runs of ``LONG_RUN`` frames or more;
* ``fp_persistence``: the share of false positives with a false positive at IoU >= 0.5 in
  the next frame;
* ``merged_rate``: the share of detections that overlap two gt boxes, each at IoU >= 0.3;
* ``score_auc``: the separation of true- and false-positive scores (all detections, matched
  greedily by score as detection benchmarks do), as the ROC AUC;
* ``loc_error``: the mean 1 - IoU of the matches, ``loc_autocorr``: its lag-1
  autocorrelation within gt tracks (each track's mean removed, consecutive matched frames).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from msdoas.boxes import iou
from msdoas.metrics.preprocessing import IOU_THRESHOLD, preprocess

LONG_RUN = 5  # frames: a miss this long is not bridged by coasting a few frames
MERGE_IOU = 0.3  # a detection overlapping two gt boxes this much covers both
STATISTICS = ("recall", "precision", "miss_run_mean", "long_miss_share", "fp_persistence",
              "merged_rate", "score_auc", "loc_error", "loc_autocorr")
SHARES = ("recall", "precision", "long_miss_share", "fp_persistence", "merged_rate",
          "score_auc")


@dataclass
class MatchedSequence:
    """One sequence's gt and high-score detections with their per-frame matches."""

    gt: pd.DataFrame  # frame, id, x, y, w, h; column det_row (-1: missed), match_iou
    det: pd.DataFrame  # frame, x, y, w, h, score (high-score only); column tp (bool)
    all_det: pd.DataFrame  # every detection, column tp_greedy (bool)


def _with_ids(det: pd.DataFrame) -> pd.DataFrame:
    return det.assign(id=-1) if "id" not in det else det


def _match_frame(gt_boxes: np.ndarray, det_boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                        np.ndarray]:
    if not len(gt_boxes) or not len(det_boxes):
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    overlap = iou(gt_boxes, det_boxes)
    cost = np.where(overlap >= IOU_THRESHOLD, 1 - overlap, 1e6)
    gi, di = linear_sum_assignment(cost)
    ok = overlap[gi, di] >= IOU_THRESHOLD
    return gi[ok], di[ok], overlap[gi[ok], di[ok]]


def _greedy_tp(gt: pd.DataFrame, det: pd.DataFrame) -> np.ndarray:
    """Detections matched by descending score to the best free gt at IoU >= 0.5."""
    tp = np.zeros(len(det), bool)
    gt_rows = gt.groupby("frame").indices
    gt_boxes = gt[["x", "y", "w", "h"]].to_numpy(np.float64)
    det_boxes = det[["x", "y", "w", "h"]].to_numpy(np.float64)
    scores = det["score"].to_numpy()
    for frame, rows in det.groupby("frame").indices.items():
        g = gt_rows.get(frame)
        if g is None:
            continue
        rows = rows[np.argsort(-scores[rows], kind="stable")]
        overlap = iou(det_boxes[rows], gt_boxes[g])
        free = np.ones(len(g), bool)
        for k in range(len(rows)):
            candidates = np.where(free, overlap[k], -1.0)
            best = int(np.argmax(candidates))
            if candidates[best] >= IOU_THRESHOLD:
                tp[rows[k]] = True
                free[best] = False
    return tp


def match_sequence(gt: pd.DataFrame, det: pd.DataFrame, high: float) -> MatchedSequence:
    """Match the scored gt and the detections of one sequence (see the module docstring)."""
    kept_gt, kept_det = preprocess(gt, _with_ids(det))
    kept_gt = kept_gt[["frame", "id", "x", "y", "w", "h"]].reset_index(drop=True)
    all_det = kept_det[["frame", "x", "y", "w", "h", "score"]].reset_index(drop=True)
    high_det = all_det[all_det["score"] >= high].reset_index(drop=True)
    det_row = np.full(len(kept_gt), -1)
    match_iou = np.full(len(kept_gt), np.nan)
    det_rows = high_det.groupby("frame").indices
    gt_boxes = kept_gt[["x", "y", "w", "h"]].to_numpy(np.float64)
    det_boxes = high_det[["x", "y", "w", "h"]].to_numpy(np.float64)
    for frame, g in kept_gt.groupby("frame").indices.items():
        d = det_rows.get(frame, np.zeros(0, int))
        gi, di, overlap = _match_frame(gt_boxes[g], det_boxes[d])
        det_row[g[gi]] = d[di]
        match_iou[g[gi]] = overlap
    tp = np.zeros(len(high_det), bool)
    tp[det_row[det_row >= 0]] = True
    return MatchedSequence(kept_gt.assign(det_row=det_row, match_iou=match_iou),
                           high_det.assign(tp=tp),
                           all_det.assign(tp_greedy=_greedy_tp(kept_gt, all_det)))


def miss_runs(gt: pd.DataFrame) -> np.ndarray:
    """Lengths of the runs of consecutive missed frames of every gt track."""
    runs: list[int] = []
    ordered = gt.sort_values(["id", "frame"], kind="stable")
    for _, track in ordered.groupby("id", sort=False):
        frames = track["frame"].to_numpy()
        missed = track["det_row"].to_numpy() < 0
        length = 0
        for k in range(len(frames)):
            contiguous = k > 0 and frames[k] == frames[k - 1] + 1
            if missed[k] and contiguous and length:
                length += 1
                continue
            if length:
                runs.append(length)
            length = 1 if missed[k] else 0
        if length:
            runs.append(length)
    return np.asarray(runs, int)


def fp_persistence(det: pd.DataFrame) -> tuple[int, int]:
    """(false positives with a false positive at IoU >= 0.5 in the next frame, all FPs)."""
    fp = det[~det["tp"]]
    rows = fp.groupby("frame").indices
    boxes = fp[["x", "y", "w", "h"]].to_numpy(np.float64)
    persistent = 0
    for frame, r in rows.items():
        following = rows.get(frame + 1)
        if following is None:
            continue
        persistent += int((iou(boxes[r], boxes[following]).max(axis=1) >= IOU_THRESHOLD).sum())
    return persistent, len(fp)


def merged_count(gt: pd.DataFrame, det: pd.DataFrame) -> int:
    """Detections that overlap two or more gt boxes of their frame, each at IoU >= 0.3."""
    gt_rows = gt.groupby("frame").indices
    gt_boxes = gt[["x", "y", "w", "h"]].to_numpy(np.float64)
    det_boxes = det[["x", "y", "w", "h"]].to_numpy(np.float64)
    merged = 0
    for frame, d in det.groupby("frame").indices.items():
        g = gt_rows.get(frame)
        if g is not None and len(g) > 1:
            merged += int(((iou(det_boxes[d], gt_boxes[g]) >= MERGE_IOU).sum(axis=1) >= 2).sum())
    return merged


def score_auc(scores: np.ndarray, positive: np.ndarray) -> float:
    """ROC AUC of scores separating positives from negatives (ties count half)."""
    pos, neg = scores[positive], scores[~positive]
    if not len(pos) or not len(neg):
        return float("nan")
    ranks = pd.Series(np.concatenate([pos, neg])).rank().to_numpy()
    return float((ranks[:len(pos)].sum() - len(pos) * (len(pos) + 1) / 2)
                 / (len(pos) * len(neg)))


def localisation_pairs(gt: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Consecutive matched frames of a track: (error now, error next), each track's mean
    error removed."""
    now, following = [], []
    matched = gt[gt["det_row"] >= 0].sort_values(["id", "frame"], kind="stable")
    for _, track in matched.groupby("id", sort=False):
        error = 1 - track["match_iou"].to_numpy()
        frames = track["frame"].to_numpy()
        centred = error - error.mean()
        step = np.flatnonzero(np.diff(frames) == 1)
        now.append(centred[step])
        following.append(centred[step + 1])
    if not now:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(now), np.concatenate(following)


def statistics(matched: list[MatchedSequence]) -> dict[str, float]:
    """The statistics of the module docstring, pooled over sequences."""
    gt = [m.gt for m in matched]
    det = [m.det for m in matched]
    n_gt = sum(len(g) for g in gt)
    n_det = sum(len(d) for d in det)
    tp = sum(int(d["tp"].sum()) for d in det)
    runs = np.concatenate([miss_runs(g) for g in gt]) if gt else np.zeros(0, int)
    persistent, fps = map(sum, zip(*(fp_persistence(d) for d in det))) if det else (0, 0)
    merged = sum(merged_count(m.gt, m.det) for m in matched)
    scores = np.concatenate([m.all_det["score"].to_numpy() for m in matched])
    positive = np.concatenate([m.all_det["tp_greedy"].to_numpy() for m in matched])
    now, following = (np.concatenate(a) for a in zip(*(localisation_pairs(g) for g in gt)))
    errors = np.concatenate([1 - g["match_iou"].dropna().to_numpy() for g in gt])
    ratio = lambda a, b: float(a / b) if b else float("nan")  # noqa: E731
    return {
        "recall": ratio(tp, n_gt),
        "precision": ratio(tp, n_det),
        "miss_run_mean": float(runs.mean()) if len(runs) else float("nan"),
        "long_miss_share": ratio(runs[runs >= LONG_RUN].sum(), runs.sum()),
        "fp_persistence": ratio(persistent, fps),
        "merged_rate": ratio(merged, n_det),
        "score_auc": score_auc(scores, positive),
        "loc_error": float(errors.mean()) if len(errors) else float("nan"),
        "loc_autocorr": float(np.corrcoef(now, following)[0, 1]) if len(now) > 2
        else float("nan"),
    }


def high_threshold(name: str, detector_scores: dict[str, list[float]]) -> float:
    """The tracker's high-score threshold for a sequence (by its detector suffix)."""
    from msdoas.mot.sequences import split_detector
    _, detector = split_detector(name)
    return float(detector_scores.get(detector or "default", detector_scores["default"])[1])


def match_folder(folder: str | Path, high: float) -> MatchedSequence:
    """Read one sequence folder (gt/gt.txt, det/det.txt) and match it."""
    from msdoas.mot.sequences import load_sequence
    seq = load_sequence(folder)
    return match_sequence(seq.read_gt(), seq.read_det(), high)


@dataclass(frozen=True)
class RealismRow:
    """One row of the realism table: a group of sequences and its statistics."""

    group: str
    sequences: int
    gt_boxes: int
    stats: dict[str, float]

    def flat(self) -> dict:
        row = asdict(self)
        return {"group": row["group"], "sequences": row["sequences"],
                "gt_boxes": row["gt_boxes"], **row["stats"]}


def group_row(group: str, matched: list[MatchedSequence]) -> RealismRow:
    return RealismRow(group, len(matched), sum(len(m.gt) for m in matched), statistics(matched))


def within_target(value: float, real: float, statistic: str, relative: float = 0.25,
                  share_tolerance: float = 0.05) -> bool:
    """The calibration target: within ``relative`` of the real value, or within
    ``share_tolerance`` (absolute) for a share."""
    if not np.isfinite(value) or not np.isfinite(real):
        return False
    if statistic in SHARES and abs(value - real) <= share_tolerance:
        return True
    return abs(value - real) <= relative * abs(real)


def real_crop_set(folders: list[Path]) -> "object":
    """Every scored gt box of real sequences as one CropSet (identities kept apart per
    sequence), for the appearance-transfer check."""
    from msdoas.crops import extract_crops
    from msdoas.embedding.training import CropSet
    from msdoas.mot.sequences import load_sequence
    pixels, identity, frame = [], [], []
    for k, folder in enumerate(folders):
        meta, crops = extract_crops(load_sequence(folder), (1,), 0.0, progress=False)
        pixels.append(crops)
        identity.append(k * 1_000_000 + meta["id"].to_numpy(np.int64))
        frame.append(meta["frame"].to_numpy())
    return CropSet(np.concatenate(pixels), np.concatenate(identity), np.concatenate(frame))


def appearance_transfer(model_path: Path, history_path: Path, folders: list[Path],
                        n_pairs: int, max_gap: int, seed: int) -> dict[str, float]:
    """The synthetic-trained embedding's single-shot pair accuracy on real gt crops, beside
    its accuracy on the synthetic val pairs (its training history): at the threshold chosen
    on the synthetic val pairs, and at the real pairs' own best threshold."""
    import torch

    from msdoas.embedding.net import load_model
    from msdoas.embedding.training import fixed_val_pairs, pair_scores
    from msdoas.roc import counts_at, max_accuracy
    history = pd.read_csv(history_path)
    best = history.loc[history["val_accuracy"].idxmax()]
    model = load_model(model_path, torch.device("cpu"))
    crops = real_crop_set(folders)
    first, second, same = fixed_val_pairs(crops, n_pairs, max_gap, seed)
    scores = pair_scores(model, crops, (first, second), torch.device("cpu"))
    tp, fp, tn, fn = counts_at(scores, same, np.array([best["val_threshold"]]))
    real_best, real_threshold = max_accuracy(scores, same)
    return {"synthetic_val_accuracy": float(best["val_accuracy"]),
            "synthetic_val_threshold": float(best["val_threshold"]),
            "real_accuracy_at_synthetic_threshold": float((tp[0] + tn[0]) / len(same)),
            "real_best_accuracy": real_best, "real_best_threshold": real_threshold,
            "real_pairs": int(len(same)), "real_crops": int(len(crops.identity))}
