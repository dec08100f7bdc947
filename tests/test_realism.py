"""Detector-error statistics (msdoas.realism) on hand-built tables with known answers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

from msdoas.realism import (LONG_RUN, fp_persistence, high_threshold, localisation_pairs,
                            match_folder, match_sequence, merged_count, miss_runs, score_auc,
                            statistics, within_target)

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
BOX = (100.0, 100.0, 50.0, 100.0)  # x, y, w, h of a person


def gt_table(rows) -> pd.DataFrame:
    """rows: (frame, id, x, y, w, h[, consider[, class]])."""
    full = [tuple(r) + (1, 1)[len(r) - 6:] + (1.0,) if len(r) < 8 else tuple(r) + (1.0,)
            for r in rows]
    return pd.DataFrame(full, columns=["frame", "id", "x", "y", "w", "h", "consider", "class",
                                       "visibility"])


def det_table(rows) -> pd.DataFrame:
    """rows: (frame, x, y, w, h, score)."""
    return pd.DataFrame(rows, columns=["frame", "x", "y", "w", "h", "score"]).astype(
        {"frame": int, "x": float, "y": float, "w": float, "h": float, "score": float})


def shifted(box, dx: float) -> tuple:
    """The box moved right by dx: IoU with the original (w=50) is (50-dx)/(50+dx)."""
    return (box[0] + dx, *box[1:])


# --- matching, recall, precision, miss runs -------------------------------------------------

def _two_tracks_with_misses():
    """Track 1 missed on frames 3-4 and 7-9, track 2 on frames 2-6 (of 1..10)."""
    other = (400.0, 100.0, 50.0, 100.0)
    gt = gt_table([(f, 1, *BOX) for f in range(1, 11)] + [(f, 2, *other) for f in range(1, 11)])
    det = [(f, *BOX, 0.9) for f in range(1, 11) if f not in (3, 4, 7, 8, 9)]
    det += [(f, *other, 0.8) for f in range(1, 11) if f not in range(2, 7)]
    det += [(3, *BOX, 0.2)]  # below the high threshold: still a miss, yet a greedy TP
    return gt, det_table(det)


@pytest.mark.filterwarnings("ignore:invalid value encountered in divide:RuntimeWarning")
def test_miss_runs_and_recall_precision_exact():
    """Runs [2, 3] and [5]; recall 10/20, precision 10/10; the 5-run is half the missed frames."""
    gt, det = _two_tracks_with_misses()
    m = match_sequence(gt, det, high=0.5)
    assert miss_runs(m.gt).tolist() == [2, 3, 5]
    assert len(m.det) == 10 and len(m.all_det) == 11
    s = statistics([m])
    assert s["recall"] == pytest.approx(0.5)
    assert s["precision"] == pytest.approx(1.0)
    assert s["miss_run_mean"] == pytest.approx(10 / 3)
    assert LONG_RUN == 5
    assert s["long_miss_share"] == pytest.approx(5 / 10)
    assert np.isnan(s["fp_persistence"])  # no FPs: nan, not 0
    # all detections are greedy TPs (the low-score one too): no negatives, AUC undefined
    assert m.all_det["tp_greedy"].all()
    assert np.isnan(s["score_auc"])
    assert s["loc_error"] == 0.0 and np.isnan(s["loc_autocorr"])  # exact boxes: no variance


def test_only_short_runs_have_no_long_share():
    """Track 1 alone: runs 2 and 3, both shorter than LONG_RUN -> long_miss_share 0."""
    gt, det = _two_tracks_with_misses()
    s = statistics([match_sequence(gt[gt["id"] == 1], det, high=0.5)])
    assert s["miss_run_mean"] == pytest.approx(2.5)
    assert s["long_miss_share"] == 0.0


def test_frame_gap_splits_miss_runs():
    """A track absent on frames 4-5 and missed on 3 and 6 has two 1-frame runs, not one 2-run."""
    frames = [1, 2, 3, 6, 7, 8]
    gt = gt_table([(f, 1, *BOX) for f in frames])
    det = det_table([(f, *BOX, 0.9) for f in frames if f not in (3, 6)])
    assert miss_runs(match_sequence(gt, det, 0.5).gt).tolist() == [1, 1]
    det = det_table([(f, *BOX, 0.9) for f in frames if f not in (2, 3, 6, 7)])
    assert miss_runs(match_sequence(gt, det, 0.5).gt).tolist() == [2, 2]


def test_miss_runs_do_not_cross_tracks():
    """Track 1 missed at its end and track 2 at its start are two runs (sorted by id)."""
    other = (400.0, 100.0, 50.0, 100.0)
    gt = gt_table([(f, 1, *BOX) for f in (1, 2, 3)] + [(f, 2, *other) for f in (4, 5, 6)])
    det = det_table([(1, *BOX, 0.9), (6, *other, 0.9)])
    assert miss_runs(match_sequence(gt, det, 0.5).gt).tolist() == [2, 2]


def test_iou_threshold_is_inclusive_at_half():
    """IoU exactly 0.5 matches; 0.49 is a miss plus a false positive."""
    gt = gt_table([(1, 1, 0, 0, 100, 100), (2, 1, 0, 0, 100, 100)])
    det = det_table([(1, 0, 0, 50, 100, 0.9), (2, 0, 0, 49, 100, 0.9)])
    m = match_sequence(gt, det, 0.5)
    assert m.gt["det_row"].ge(0).tolist() == [True, False]
    assert m.det["tp"].tolist() == [True, False]
    assert m.gt["match_iou"].iloc[0] == pytest.approx(0.5)


def test_hungarian_match_beats_greedy_first_come():
    """Two people, two boxes: the best global assignment matches both (recall 1)."""
    a, b = (0.0, 0.0, 50.0, 100.0), (20.0, 0.0, 50.0, 100.0)
    gt = gt_table([(1, 1, *a), (1, 2, *b)])
    # d1 overlaps both (IoU 0.61 with a, 0.72 with b): greedy-by-IoU would give it b and
    # leave d2 (IoU 0.61 with b, 0.22 with a) unmatched.
    d1, d2 = (12.0, 0.0, 50.0, 100.0), (32.0, 0.0, 50.0, 100.0)
    m = match_sequence(gt, det_table([(1, *d1, 0.9), (1, *d2, 0.9)]), 0.5)
    s = statistics([m])
    assert s["recall"] == 1.0 and s["precision"] == 1.0
    assert m.gt.sort_values("id")["det_row"].tolist() == [0, 1]


# --- distractors and ignored gt -------------------------------------------------------------

def test_distractor_match_dropped_and_consider_zero_not_a_miss():
    """A box on a class-7 gt is dropped (no FP); a consider-0 person is not a miss; a box
    overlapping the distractor below IoU 0.5 stays, as an FP."""
    b, c = (300.0, 100.0, 50.0, 100.0), (500.0, 100.0, 50.0, 100.0)
    gt = gt_table([(f, 1, *BOX) for f in (1, 2)] + [(f, 2, *b, 1, 7) for f in (1, 2)]
                  + [(f, 3, *c, 0, 1) for f in (1, 2)])
    det = det_table([(1, *BOX, 0.9), (1, *b, 0.8),  # frame 1: TP, distractor match
                     (2, *BOX, 0.9), (2, *shifted(b, 20), 0.8)])  # frame 2: TP, IoU 0.43
    m = match_sequence(gt, det, 0.5)
    assert sorted(m.gt["id"].unique()) == [1]
    assert len(m.all_det) == 3
    s = statistics([m])
    assert s["recall"] == 1.0
    assert s["precision"] == pytest.approx(2 / 3)
    assert len(miss_runs(m.gt)) == 0


# --- false-positive persistence -------------------------------------------------------------

def test_fp_persistence_same_place_counts_moved_does_not():
    """An FP re-firing in place next frame persists (1 of 2); one moved away does not."""
    gt = gt_table([(f, 1, 600, 100, 50, 100) for f in (1, 2)])
    tps = [(f, 600, 100, 50, 100, 0.9) for f in (1, 2)]
    still = match_sequence(gt, det_table(tps + [(1, *BOX, 0.7), (2, *shifted(BOX, 2), 0.7)]),
                           0.5)
    assert fp_persistence(still.det) == (1, 2)
    assert statistics([still])["fp_persistence"] == pytest.approx(0.5)
    moved = match_sequence(gt, det_table(tps + [(1, *BOX, 0.7), (2, *shifted(BOX, 60), 0.7)]),
                           0.5)
    assert fp_persistence(moved.det) == (0, 2)
    skipped = match_sequence(gt, det_table(tps + [(1, *BOX, 0.7), (3, *BOX, 0.7)]), 0.5)
    assert fp_persistence(skipped.det) == (0, 2)  # frame 3 is not the next frame


def test_fp_followed_by_a_true_positive_does_not_persist():
    """A person arriving where a false alarm was: the next-frame box is a TP, not an FP."""
    e = (600.0, 100.0, 50.0, 100.0)
    gt = gt_table([(2, 1, *e)])
    m = match_sequence(gt, det_table([(1, *e, 0.7), (2, *e, 0.9), (1, *BOX, 0.7),
                                      (2, *shifted(BOX, 1), 0.7)]), 0.5)
    assert m.det["tp"].sum() == 1
    assert fp_persistence(m.det) == (1, 3)


def test_fp_persistence_ignores_low_scores():
    """Only high-score detections count: a low-score re-fire does not make an FP persist."""
    gt = gt_table([(1, 1, 600, 100, 50, 100)])
    m = match_sequence(gt, det_table([(1, *BOX, 0.7), (2, *BOX, 0.3)]), 0.5)
    assert fp_persistence(m.det) == (0, 1)


# --- merged boxes ---------------------------------------------------------------------------

def test_merged_count_box_over_two_people():
    """One box over two side-by-side people (IoU 0.5 each) is merged; boxes on one person or
    over a lone person are not."""
    a, b = (0.0, 0.0, 50.0, 100.0), (50.0, 0.0, 50.0, 100.0)
    both = (0.0, 0.0, 100.0, 100.0)
    gt = gt_table([(1, 1, *a), (1, 2, *b), (2, 1, *a), (2, 2, *b), (3, 1, *a)])
    det = det_table([(1, *both, 0.9), (2, *a, 0.9), (2, *b, 0.9), (3, *both, 0.9)])
    assert merged_count(gt, det) == 1
    assert merged_count(gt, det[det["frame"] == 2]) == 0
    assert statistics([match_sequence(gt, det, 0.5)])["merged_rate"] == pytest.approx(1 / 4)


def test_merged_count_needs_both_overlaps():
    """A box at IoU >= 0.3 with one person and below it with the other is not merged."""
    a, b = (0.0, 0.0, 50.0, 100.0), (50.0, 0.0, 50.0, 100.0)
    gt = gt_table([(1, 1, *a), (1, 2, *b)])
    # x 0..70: IoU 50/70 = 0.71 with a, 20/100 = 0.2 with b
    assert merged_count(gt, det_table([(1, 0, 0, 70, 100, 0.9)])) == 0
    # x 0..80: IoU 50/80 = 0.625 with a, 30/100 = 0.3 with b (inclusive)
    assert merged_count(gt, det_table([(1, 0, 0, 80, 100, 0.9)])) == 1


# --- score separation -----------------------------------------------------------------------

def test_score_auc_known_values():
    """Perfect 1, reversed 0, tied 0.5, one of four pairs wrong 0.75, one class only nan."""
    s = np.array([0.9, 0.8, 0.2, 0.1])
    assert score_auc(s, np.array([True, True, False, False])) == 1.0
    assert score_auc(s, np.array([False, False, True, True])) == 0.0
    assert score_auc(np.full(4, 0.5), np.array([True, False, True, False])) == 0.5
    assert score_auc(np.array([0.9, 0.5, 0.3, 0.1]),
                     np.array([True, False, True, False])) == pytest.approx(0.75)
    assert np.isnan(score_auc(s, np.ones(4, bool)))
    assert np.isnan(score_auc(s, np.zeros(4, bool)))


def test_greedy_tp_low_score_duplicate_is_fp():
    """A higher-scored box at IoU 0.6 takes the person greedily; the exact low-score duplicate
    is the FP for the AUC (while Hungarian, for recall, prefers the exact one)."""
    gt = gt_table([(1, 1, *BOX)])
    det = det_table([(1, *shifted(BOX, 12.5), 0.9), (1, *BOX, 0.4)])
    m = match_sequence(gt, det, 0.3)
    greedy = dict(zip(m.all_det["score"], m.all_det["tp_greedy"]))
    hungarian = dict(zip(m.det["score"], m.det["tp"]))
    assert greedy == {0.9: True, 0.4: False}
    assert hungarian == {0.9: False, 0.4: True}
    assert statistics([m])["score_auc"] == 1.0
    # reversed scores: the duplicate now outranks the true positive
    m = match_sequence(gt, det_table([(1, *shifted(BOX, 12.5), 0.4), (1, *BOX, 0.9)]), 0.3)
    assert m.all_det["tp_greedy"].tolist() == [False, True]
    assert statistics([m])["score_auc"] == 1.0


def test_greedy_tp_uses_all_detections_not_only_high():
    """A lone low-score box on a person is a greedy TP; a low-score box elsewhere a greedy FP:
    the AUC sees both though neither is above the high threshold."""
    gt = gt_table([(1, 1, *BOX)])
    m = match_sequence(gt, det_table([(1, *BOX, 0.3), (1, 400, 100, 50, 100, 0.2)]), 0.5)
    assert len(m.det) == 0
    assert m.all_det["tp_greedy"].tolist() == [True, False]
    s = statistics([m])
    assert s["score_auc"] == 1.0 and s["recall"] == 0.0 and np.isnan(s["precision"])


# --- localisation ---------------------------------------------------------------------------

def _track_with_shifts(ident: int, shifts, x0: float = 100.0):
    gt = [(f + 1, ident, x0, 100.0, 50.0, 100.0) for f in range(len(shifts))]
    det = [(f + 1, x0 + d, 100.0, 50.0, 100.0, 0.9) for f, d in enumerate(shifts)]
    return gt, det


def test_loc_error_exact():
    """loc_error is the mean 1 - IoU, with IoU (50-d)/(50+d) for a shift d."""
    shifts = np.array([2.0, 10.0, 4.0])
    gt, det = _track_with_shifts(1, shifts)
    s = statistics([match_sequence(gt_table(gt), det_table(det), 0.5)])
    assert s["loc_error"] == pytest.approx(np.mean(2 * shifts / (50 + shifts)))


def test_loc_autocorr_alternating_is_negative_drifting_positive():
    """An error flipping high/low each frame anticorrelates; a slow drift correlates."""
    gt, det = _track_with_shifts(1, [2.0, 10.0] * 10)
    assert statistics([match_sequence(gt_table(gt), det_table(det), 0.5)])["loc_autocorr"] \
        == pytest.approx(-1.0)
    gt, det = _track_with_shifts(1, 0.5 * np.arange(20))
    assert statistics([match_sequence(gt_table(gt), det_table(det), 0.5)])["loc_autocorr"] \
        > 0.9


def test_loc_autocorr_removes_each_track_mean():
    """Two alternating tracks at very different error levels: still -1 once each track's mean
    is removed (pooled raw errors would correlate positively)."""
    g1, d1 = _track_with_shifts(1, [1.0, 3.0] * 8, x0=100.0)
    g2, d2 = _track_with_shifts(2, [12.0, 14.0] * 8, x0=400.0)
    m = match_sequence(gt_table(g1 + g2), det_table(d1 + d2), 0.5)
    now, following = localisation_pairs(m.gt)
    assert len(now) == 2 * 15  # pairs within tracks only
    raw = 1 - m.gt.sort_values(["id", "frame"])["match_iou"].to_numpy()
    assert np.corrcoef(raw[:-1], raw[1:])[0, 1] > 0.5
    assert statistics([m])["loc_autocorr"] == pytest.approx(-1.0)


def test_localisation_pairs_skip_unmatched_frames():
    """A missed frame 10 of 20 breaks the pairs: 8 + 9 consecutive pairs, not 18."""
    gt, det = _track_with_shifts(1, [2.0, 6.0] * 10)
    det = [d for d in det if d[0] != 10]
    now, following = localisation_pairs(match_sequence(gt_table(gt), det_table(det), 0.5).gt)
    assert len(now) == len(following) == 8 + 9


# --- calibration helpers --------------------------------------------------------------------

def test_within_target_relative_and_share_rules():
    """25 % relative for any statistic; 0.05 absolute only for shares; nan never passes."""
    assert within_target(1.2, 1.0, "miss_run_mean")
    assert not within_target(1.3, 1.0, "miss_run_mean")
    assert within_target(0.14, 0.10, "fp_persistence")  # 40 % off, but within 0.05
    assert not within_target(0.14, 0.10, "loc_error")  # not a share: 40 % fails
    assert not within_target(0.16, 0.10, "fp_persistence")
    assert within_target(-0.45, -0.40, "loc_autocorr")  # relative to |real|
    assert not within_target(0.14, 0.10, "fp_persistence", share_tolerance=0.03)
    assert not within_target(float("nan"), 0.1, "recall")
    assert not within_target(0.1, float("nan"), "recall")
    assert not within_target(float("inf"), 1.0, "miss_run_mean")


def test_high_threshold_by_detector_suffix():
    """The detector suffix's [low, high][1]; no suffix or an unlisted one: default's."""
    scores = {"default": [0.1, 0.5], "FRCNN": [0.2, 0.7], "DPM": [-1.0, 0.3]}
    assert high_threshold("MOT17-02-FRCNN", scores) == 0.7
    assert high_threshold("MOT17-04-DPM", scores) == 0.3
    assert high_threshold("MOT17-04-SDP", scores) == 0.5
    assert high_threshold("TUD-Campus", scores) == 0.5


# --- real sequence --------------------------------------------------------------------------

def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax2, ay2, bx2, by2 = a[:, 0] + a[:, 2], a[:, 1] + a[:, 3], b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]
    iw = np.clip(np.minimum(ax2[:, None], bx2) - np.maximum(a[:, None, 0], b[:, 0]), 0, None)
    ih = np.clip(np.minimum(ay2[:, None], by2) - np.maximum(a[:, None, 1], b[:, 1]), 0, None)
    inter = iw * ih
    return inter / (a[:, 2:].prod(1)[:, None] + b[:, 2:].prod(1) - inter)


def test_real_sequence_statistics_match_independent_count():
    """TUD-Campus: finite statistics, and recall/precision equal an independent count of the
    maximum per-frame matching at IoU >= 0.5 from the raw text files."""
    folder = REAL / "TUD-Campus"
    if not (folder / "seqinfo.ini").is_file():
        pytest.skip(f"real sequence not found at {folder} (the project's shared/ folder, absent "
                    "in a fresh clone)")
    high = 0.9
    m = match_folder(folder, high)
    s = statistics([m])
    for name in ("recall", "precision", "miss_run_mean", "long_miss_share", "fp_persistence",
                 "merged_rate", "score_auc", "loc_error", "loc_autocorr"):
        assert np.isfinite(s[name]), name
    assert 0 < s["recall"] < 1 and 0 < s["precision"] < 1
    assert 0.5 < s["score_auc"] <= 1

    gt = np.loadtxt(folder / "gt" / "gt.txt", delimiter=",", ndmin=2)
    gt = gt[gt[:, 6] != 0]  # MOT15: column 7 is the consider flag, every row a pedestrian
    det = np.loadtxt(folder / "det" / "det.txt", delimiter=",", ndmin=2)
    det = det[det[:, 6] >= high]
    matched = 0
    for frame in np.unique(gt[:, 0]):
        g, d = gt[gt[:, 0] == frame, 2:6], det[det[:, 0] == frame, 2:6]
        if len(d):
            ok = csr_matrix(_iou(g, d) >= 0.5)
            matched += int((maximum_bipartite_matching(ok, perm_type="column") >= 0).sum())
    assert len(m.gt) == len(gt) and len(m.det) == len(det)
    assert s["recall"] == pytest.approx(matched / len(gt))
    assert s["precision"] == pytest.approx(matched / len(det))
    assert int((m.gt["det_row"] >= 0).sum()) == matched == int(m.det["tp"].sum())

