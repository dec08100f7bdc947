"""The simulated detectors (msdoas.synth.detectors): errors that persist in time."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from msdoas.realism import match_sequence, merged_count, statistics
from msdoas.synth.detectors import (PROFILES, _memory, _merge_into_front, detect,
                                    hidden_states, suppress)
from msdoas.synth.world import make_camera

WIDTH, HEIGHT = 960, 540
OBJECT_COLUMNS = ["frame", "id", "left", "top", "right", "bottom", "vis_left", "vis_top",
                  "vis_right", "vis_bottom", "visibility"]
QUIET = dict(clutter_sites=0.0, false_alarms_per_frame=0.0, duplicate_rate=0.0)


def camera(frames: int):
    return make_camera(np.random.default_rng(0), WIDTH, HEIGHT, frames, False)


def walkers(people: int, frames: int, visibility: float = 1.0, spacing: float = 110.0,
            x0: float = 20.0, speed: float = 0.0, top: float = 150.0, h: float = 300.0,
            w: float = 100.0) -> pd.DataFrame:
    """People side by side (no overlap at spacing >= w), each visible from the top down to
    ``visibility`` of their height (0-based inclusive pixels, 1-based frames)."""
    rows = []
    for i in range(people):
        for f in range(1, frames + 1):
            left = x0 + i * spacing + speed * f
            right, bottom = left + w - 1, top + h - 1
            rows.append((f, i + 1, left, top, right, bottom, left, top, right,
                         top + visibility * h - 1, visibility))
    return pd.DataFrame(rows, columns=OBJECT_COLUMNS)


def gt_of(objects: pd.DataFrame) -> pd.DataFrame:
    """The MOT gt (1-based xywh of the full silhouette) of an object table."""
    return pd.DataFrame({
        "frame": objects["frame"], "id": objects["id"], "x": objects["left"] + 1,
        "y": objects["top"] + 1, "w": objects["right"] - objects["left"] + 1,
        "h": objects["bottom"] - objects["top"] + 1, "consider": 1, "class": 1,
        "visibility": objects["visibility"]})


def lag_corr(x: np.ndarray, lag: int) -> float:
    return float(np.corrcoef(x[:-lag], x[lag:])[0, 1])


# --- hidden states --------------------------------------------------------------------------

def test_hidden_states_follow_the_ar1_recurrence_exactly():
    """Row 0 of an identity is the raw N(0,1) draw, later rows rho*prev + sqrt(1-rho^2)*draw;
    a new identity restarts (no carry-over from the previous one)."""
    ids = np.array([4, 4, 4, 4, 9, 9, 9])
    rho = 0.8
    out = hidden_states(ids, rho, np.random.default_rng(3), dims=2)
    e = np.random.default_rng(3).normal(size=(len(ids), 2))
    expected = e.copy()
    for t in (1, 2, 3, 5, 6):
        expected[t] = rho * expected[t - 1] + np.sqrt(1 - rho ** 2) * e[t]
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)


def test_hidden_states_long_run_statistics():
    """One long identity: lag-1 correlation ~ rho, lag-5 ~ rho^5, mean ~0, std ~1."""
    x = hidden_states(np.zeros(20000, int), 0.9, np.random.default_rng(1))[:, 0]
    assert lag_corr(x, 1) == pytest.approx(0.9, abs=0.03)
    assert lag_corr(x, 5) == pytest.approx(0.9 ** 5, abs=0.05)
    assert abs(x.mean()) < 0.15  # effective sample ~1000: sd of the mean ~0.03
    assert x.std() == pytest.approx(1.0, abs=0.08)


def test_hidden_states_stationary_and_independent_between_identities():
    """2000 identities of 10 rows: every row position is N(0,1) (stationary from the first
    row), consecutive rows of one identity correlate at rho, the last row of one identity and
    the first of the next do not, and the dims are independent."""
    ids = np.repeat(np.arange(2000), 10)
    out = hidden_states(ids, 0.9, np.random.default_rng(2), dims=2).reshape(2000, 10, 2)
    x = out[..., 0]
    for k in (0, 9):
        assert x[:, k].std() == pytest.approx(1.0, abs=0.06)
        assert abs(x[:, k].mean()) < 0.08
    assert np.corrcoef(x[:, 0], x[:, 1])[0, 1] == pytest.approx(0.9, abs=0.03)
    assert np.corrcoef(x[:, 0], x[:, 5])[0, 1] == pytest.approx(0.9 ** 5, abs=0.06)
    assert abs(np.corrcoef(x[:-1, 9], x[1:, 0])[0, 1]) < 0.1
    assert abs(np.corrcoef(out[..., 0].ravel(), out[..., 1].ravel())[0, 1]) < 0.05


def test_hidden_states_deterministic_and_single_rows():
    """Same seed, same states; another seed differs; 1-row identities are their raw draws."""
    ids = np.array([1, 1, 1, 2, 3, 3])
    a = hidden_states(ids, 0.7, np.random.default_rng(11), dims=3)
    np.testing.assert_array_equal(a, hidden_states(ids, 0.7, np.random.default_rng(11), dims=3))
    assert not np.allclose(a, hidden_states(ids, 0.7, np.random.default_rng(12), dims=3))
    single = hidden_states(np.arange(5000), 0.95, np.random.default_rng(5), dims=2)
    assert single.shape == (5000, 2)
    np.testing.assert_array_equal(single, np.random.default_rng(5).normal(size=(5000, 2)))
    one = hidden_states(np.array([7]), 0.5, np.random.default_rng(0))
    assert one.shape == (1, 1) and np.isfinite(one).all()


def test_memory_is_a_correlation_time_in_seconds():
    """exp(-1/(s*fps)): the same seconds give the same correlation after the same time."""
    assert _memory(0.5, 14) == pytest.approx(np.exp(-1 / 7))
    assert _memory(0.5, 30) == pytest.approx(np.exp(-1 / 15))
    assert _memory(0.5, 30) > _memory(0.5, 14)
    assert _memory(0.5, 14) ** 7 == pytest.approx(_memory(0.5, 30) ** 15)
    assert _memory(0.0, 30) == 0.0
    for fps in (14, 30):  # the states forget at the same pace in seconds
        x = hidden_states(np.zeros(50000, int), _memory(0.5, fps), np.random.default_rng(fps))
        assert lag_corr(x[:, 0], fps // 2) == pytest.approx(np.exp(-(fps // 2) / (0.5 * fps)),
                                                            abs=0.06)


# --- suppression ----------------------------------------------------------------------------

def test_suppress_drops_the_lower_score_of_an_overlapping_pair():
    """IoU 0.82 > 0.6 in one frame: the lower score goes, whichever row it is."""
    boxes = np.array([[0, 0, 50, 100], [5, 0, 50, 100]], float)
    frames = np.array([1, 1])
    assert suppress(boxes, np.array([0.9, 0.5]), frames, 0.6).tolist() == [True, False]
    assert suppress(boxes, np.array([0.5, 0.9]), frames, 0.6).tolist() == [False, True]
    assert suppress(boxes, np.array([0.9, 0.5]), frames, 0.9).tolist() == [True, True]


def test_suppress_works_per_frame():
    """The same two boxes in different frames are both kept."""
    boxes = np.array([[0, 0, 50, 100], [5, 0, 50, 100]], float)
    assert suppress(boxes, np.array([0.9, 0.5]), np.array([1, 2]), 0.6).all()


def test_suppress_is_greedy_and_strict():
    """A suppressed box suppresses nothing (A kills B, C survives though it overlaps B), and
    an overlap exactly at the threshold is kept."""
    boxes = np.array([[0, 0, 50, 100], [20, 0, 50, 100], [40, 0, 50, 100]], float)
    # IoU(A, B) = IoU(B, C) = 30/70 = 0.43 > 0.4; IoU(A, C) = 10/90
    assert suppress(boxes, np.array([0.9, 0.8, 0.7]), np.ones(3), 0.4).tolist() \
        == [True, False, True]
    assert suppress(boxes, np.array([0.9, 0.8, 0.7]), np.ones(3), 3 / 7).all()


# --- merging --------------------------------------------------------------------------------

def test_merge_into_front_swallows_the_far_person():
    """A far (higher-footed) person overlapping a nearer one merges into it: the far row is
    dropped and the near box grows to the union; merging off or a small overlap: nothing."""
    full = np.array([[100, 100, 199, 399], [120, 90, 219, 389.]])  # IoU 0.63; 0 is nearer
    frames = np.array([1, 1])
    both = np.array([True, True])
    profile = PROFILES["FRCNN"]
    dropped, union = _merge_into_front(full, full[:, 3], frames, both, both, profile)
    assert dropped.tolist() == [False, True]
    np.testing.assert_array_equal(union[0], [100, 90, 219, 399])
    dropped, _ = _merge_into_front(full, full[:, 3], frames, both, np.array([True, False]),
                                   profile)
    assert not dropped.any()  # the near person never merges into the far one
    dropped, _ = _merge_into_front(full, full[:, 3], np.array([1, 2]), both, both, profile)
    assert not dropped.any()  # different frames
    apart = np.array([[100, 100, 199, 399], [180, 90, 279, 389.]])  # IoU 0.1
    dropped, union = _merge_into_front(apart, apart[:, 3], frames, both, both, profile)
    assert not dropped.any()
    np.testing.assert_array_equal(union, apart)


def test_merge_needs_a_detected_front_person():
    """With the front person missed there is no box to merge into: the far, detected person
    keeps its own box."""
    full = np.array([[100, 100, 199, 399], [120, 90, 219, 389.]])
    found = np.array([False, True])  # front missed, far found and merging
    dropped, _ = _merge_into_front(full, full[:, 3], np.array([1, 1]), found, found,
                                   dataclasses.replace(PROFILES["FRCNN"], merge_rate=1.0))
    assert not dropped[1]


def test_a_merge_chain_grows_the_front_box_by_the_whole_chain():
    """C merges into B, then B (grown) into A: A's box covers C too."""
    full = np.array([[100, 100, 199, 399], [115, 95, 214, 389.], [130, 90, 229, 379.]])
    on = np.ones(3, bool)
    dropped, union = _merge_into_front(full, full[:, 3], np.ones(3, int), on, on,
                                       PROFILES["FRCNN"])
    assert dropped.tolist() == [False, True, True]
    np.testing.assert_array_equal(union[0], [100, 90, 229, 399])


def overlapping_pair(frames: int) -> pd.DataFrame:
    """Two people walking together, IoU 0.63: person 1 in front (lower feet)."""
    rows = []
    for f in range(1, frames + 1):
        for pid, left, top in ((1, 100 + f, 100), (2, 120 + f, 90)):
            rows.append((f, pid, left, top, left + 99, top + 299, left, top, left + 99,
                         top + 299, 1.0))
    return pd.DataFrame(rows, columns=OBJECT_COLUMNS)


def test_detect_merge_rate_one_gives_one_box_covering_both():
    """merge_rate 1: nearly every frame has one box, as wide as the pair's union (120 px,
    against 100 px for one person) and overlapping both people at IoU >= 0.3."""
    frames = 200
    objects = overlapping_pair(frames)
    profile = dataclasses.replace(PROFILES["FRCNN"], merge_rate=1.0, **QUIET)
    det = detect(objects, camera(frames), frames, profile, np.random.default_rng(1), 30.0)
    per_frame = det.groupby("frame").size().reindex(range(1, frames + 1), fill_value=0)
    assert (per_frame == 1).mean() >= 0.9
    assert (per_frame <= 1).all()
    assert det["w"].median() > 110
    assert merged_count(gt_of(objects), det) >= 0.9 * len(det)


def test_detect_merge_rate_zero_gives_two_boxes():
    """merge_rate 0 and no suppression: both people get their own, person-wide box in nearly
    every frame."""
    frames = 200
    objects = overlapping_pair(frames)
    profile = dataclasses.replace(PROFILES["FRCNN"], merge_rate=0.0, nms_iou=1.0, **QUIET)
    det = detect(objects, camera(frames), frames, profile, np.random.default_rng(1), 30.0)
    per_frame = det.groupby("frame").size().reindex(range(1, frames + 1), fill_value=0)
    assert (per_frame == 2).mean() >= 0.85
    assert det["w"].median() < 106
    assert statistics([match_sequence(gt_of(objects), det, -np.inf)])["recall"] > 0.85


# --- detect ---------------------------------------------------------------------------------

def _low_recall_profile(**changes):
    return dataclasses.replace(PROFILES["FRCNN"], max_recall=0.6, miss_memory_s=1.0,
                               merge_rate=0.0, **QUIET, **changes)


def _miss_stats(fps: float, seed: int) -> tuple[dict, np.ndarray]:
    frames = 500
    objects = walkers(4, frames)
    det = detect(objects, camera(frames), frames, _low_recall_profile(),
                 np.random.default_rng(seed), fps)
    m = match_sequence(gt_of(objects), det, -np.inf)
    hit = m.gt.sort_values(["id", "frame"])["det_row"].to_numpy() >= 0
    return statistics([m]), hit


def test_detect_misses_come_in_runs():
    """Recall ~0.6 per frame, yet misses last: an independent (Bernoulli) miss with the same
    recall r gives geometric runs of mean 1/r (~1.7 here; over ~800 missed frames its sample
    mean stays well below 2/r); the hit indicator also correlates frame to frame."""
    s, hit = _miss_stats(30.0, 0)
    r = s["recall"]
    assert 0.4 < r < 0.8  # the copula keeps the per-frame recall near max_recall 0.6
    assert s["miss_run_mean"] > 2.0 / r
    per_track = hit.reshape(4, -1).astype(float)
    assert np.mean([lag_corr(t, 1) for t in per_track]) > 0.5  # independent: ~0 (sd 0.05)


def test_detect_frame_rate_matters():
    """Memory is in seconds: at 30 fps the same 1 s memory spans 4x the frames of 7.5 fps, so
    miss runs (in frames) are clearly longer; a per-frame memory would give equal runs."""
    slow = np.mean([_miss_stats(7.5, seed)[0]["miss_run_mean"] for seed in (0, 1)])
    fast = np.mean([_miss_stats(30.0, seed)[0]["miss_run_mean"] for seed in (0, 1)])
    assert fast > 1.4 * slow


def test_detect_recall_order_sdp_frcnn_dpm_when_occluded():
    """Half-hidden people (visibility 0.45): SDP finds more than FRCNN, FRCNN than DPM."""
    frames = 300
    objects = walkers(3, frames, visibility=0.45, spacing=220.0)
    recall = {}
    for name in ("DPM", "FRCNN", "SDP"):
        det = detect(objects, camera(frames), frames, PROFILES[name], np.random.default_rng(0),
                     30.0)
        recall[name] = statistics([match_sequence(gt_of(objects), det, -np.inf)])["recall"]
    assert recall["SDP"] > recall["FRCNN"] + 0.03
    assert recall["FRCNN"] > recall["DPM"] + 0.2


def _edge_walkers(frames: int) -> pd.DataFrame:
    """People crossing the image from beyond the left edge to beyond the right one, feet below
    the bottom edge: visible box and visibility clipped to the image."""
    objects = walkers(2, frames, spacing=300.0, x0=-150.0, speed=1100.0 / frames, top=300.0)
    for lo, hi, size in (("vis_left", "vis_right", WIDTH), ("vis_top", "vis_bottom", HEIGHT)):
        objects[lo] = objects[lo].clip(0, size - 1)
        objects[hi] = objects[hi].clip(0, size - 1)
    area = (objects["right"] - objects["left"] + 1) * (objects["bottom"] - objects["top"] + 1)
    visible = (objects["vis_right"] - objects["vis_left"] + 1).clip(lower=0) \
        * (objects["vis_bottom"] - objects["vis_top"] + 1).clip(lower=0)
    objects["visibility"] = visible / area
    gone = (objects["left"] > WIDTH - 1) | (objects["right"] < 0)
    objects.loc[gone, "visibility"] = 0.0
    objects.loc[gone, ["vis_left", "vis_top", "vis_right", "vis_bottom"]] = np.nan
    return objects


def test_detect_boxes_inside_the_image_and_frames_in_range():
    """Clipped 1-based boxes: x >= 1, x + w - 1 <= width (some touch an edge), frames 1..n,
    probability scores in (0, 1), sorted by frame."""
    frames = 200
    det = detect(_edge_walkers(frames), camera(frames), frames, PROFILES["FRCNN"],
                 np.random.default_rng(4), 30.0)
    assert len(det) > 100
    assert (det["x"] >= 1).all() and (det["y"] >= 1).all()
    assert (det["x"] + det["w"] - 1 <= WIDTH + 1e-9).all()
    assert (det["y"] + det["h"] - 1 <= HEIGHT + 1e-9).all()
    assert (det["x"] == 1).any() and np.isclose(det["y"] + det["h"] - 1, HEIGHT).any()
    assert det["frame"].between(1, frames).all()
    assert det["frame"].is_monotonic_increasing
    assert ((det["score"] > 0) & (det["score"] < 1)).all()


def test_detect_is_deterministic_given_the_seed():
    """Same seed, same table (clutter and false alarms included); another seed differs."""
    frames = 150
    objects = walkers(3, frames, visibility=0.7, spacing=200.0, speed=1.0)
    run = lambda seed: detect(objects, camera(frames), frames, PROFILES["DPM"],  # noqa: E731
                              np.random.default_rng(seed), 30.0)
    first = run(7)
    pd.testing.assert_frame_equal(first, run(7))
    other = run(8)
    assert len(first) != len(other) or not np.allclose(first[["x", "y"]], other[["x", "y"]])
