"""The online tracker (msdoas.tracking): Kalman filter, assignment, track life, the
appearance strategies, and the track stage on MOTChallenge folders."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import torch

from msdoas import metrics, mot
from msdoas.doas import single_shot_doas_matrix
from msdoas.head import HeadArch, MSDoASHead
from msdoas.tracking import VARIANTS, make_appearance
from msdoas.tracking.appearance import MotionOnly, MultiShot, SingleShot
from msdoas.tracking.head_inference import HeadInference
from msdoas.tracking.kalman import CHI2_95_4DOF, KalmanFilter
from msdoas.tracking.matching import assign, association_cost, settled_pairs
from msdoas.tracking.run import track_detections
from msdoas.tracking.tracker import Tracker, TrackerSettings


def test_kalman_follows_constant_velocity():
    kf = KalmanFilter()
    box = np.array([100.0, 200.0, 0.4, 80.0])
    mean, cov = kf.initiate(box)
    for step in range(1, 15):
        mean, cov = kf.predict(mean, cov)
        mean, cov = kf.update(mean, cov, box + np.array([3.0 * step, -1.0 * step, 0, 0]))
    predicted, _ = kf.predict(mean, cov)
    np.testing.assert_allclose(predicted[:2], box[:2] + [3.0 * 15, -15.0], atol=0.5)
    np.testing.assert_allclose(predicted[4:6], [3.0, -1.0], atol=0.1)


def test_a_track_born_on_a_wrong_aspect_takes_its_persons_aspect_and_keeps_it_in_the_gate():
    """A track born on a merged box (aspect 0.65) whose person measures 0.32 from then on:
    its aspect moves more than halfway to the person's within three boxes (the first box
    weighs as one measurement), and every box stays inside the gate."""
    kf = KalmanFilter()
    person = np.array([300.0, 200.0, 0.32, 270.0])
    mean, cov = kf.initiate(np.array([300.0, 200.0, 0.65, 270.0]))
    for step in range(6):
        mean, cov = kf.predict(mean, cov)
        projected = kf.projected_cov(mean[None], cov[None])
        distance = kf.gating_pairs(mean[None], projected, person[None], np.array([0]),
                                   np.array([0]))[0]
        assert distance <= CHI2_95_4DOF, (step, distance)
        mean, cov = kf.update(mean, cov, person)
        if step >= 2:
            assert mean[2] < (0.65 + 0.32) / 2, (step, mean[2])


def test_gating_distances_match_the_textbook_mahalanobis_distance():
    kf = KalmanFilter()
    rng = np.random.default_rng(0)
    means, covs = zip(*[kf.predict(*kf.initiate(np.array([x, 50.0, 0.5, h])))
                        for x, h in [(10, 40), (80, 90), (200, 60)]])
    means, covs = np.stack(means), np.stack(covs)
    boxes = np.c_[rng.uniform(0, 220, 5), rng.uniform(30, 70, 5), np.full(5, 0.5),
                  rng.uniform(40, 90, 5)]
    rows, cols = np.divmod(np.arange(15), 5)
    pairs = kf.gating_pairs(means, kf.projected_cov(means, covs), boxes, rows, cols)
    matrix = pairs.reshape(3, 5)
    for a in range(3):
        projected, s = kf.project(means[a], covs[a])
        for n in range(5):
            d = boxes[n] - projected
            assert matrix[a, n] == pytest.approx(d @ np.linalg.inv(s) @ d, rel=1e-6)


def test_batched_kalman_steps_equal_one_track_at_a_time():
    kf = KalmanFilter()
    rng = np.random.default_rng(3)
    states = [kf.initiate(np.array([rng.uniform(0, 500), rng.uniform(0, 300), 0.4,
                                    rng.uniform(50, 200)])) for _ in range(4)]
    means, covs = (np.stack(x) for x in zip(*states))
    measurements = means[:, :4] + rng.normal(0, 2, (4, 4)) * [1, 1, 0.01, 1]
    batch_pred = kf.predict(means, covs)
    batch_upd = kf.update(*batch_pred, measurements)
    for k, (mean, cov) in enumerate(states):
        pred = kf.predict(mean, cov)
        upd = kf.update(*pred, measurements[k])
        np.testing.assert_allclose(batch_pred[0][k], pred[0])
        np.testing.assert_allclose(batch_upd[0][k], upd[0], rtol=1e-10)
        np.testing.assert_allclose(batch_upd[1][k], upd[1], rtol=1e-10, atol=1e-12)
        # The textbook gain P H^T S^-1, written out.
        projected, s = kf.project(*pred)
        gain = pred[1][:, :4] @ np.linalg.inv(s)
        np.testing.assert_allclose(upd[0], pred[0] + gain @ (measurements[k] - projected),
                                   rtol=1e-8)


# ------------------------------------------------------------------ matching


def _lists(*arrays: np.ndarray) -> tuple[list[int], ...]:
    return tuple(a.tolist() for a in arrays)


def test_assign_respects_forbidden_pairs_and_the_cost_bound():
    cost = np.array([[0.1, 0.9, np.inf], [0.2, np.inf, 0.8], [np.inf, np.inf, np.inf]])
    rows, cols, left_rows, left_cols = assign(cost, max_cost=0.85)
    assert list(zip(rows.tolist(), cols.tolist())) == [(0, 0), (1, 2)]
    assert left_rows.tolist() == [2] and left_cols.tolist() == [1]
    rows, cols, left_rows, left_cols = assign(cost, max_cost=0.5)
    assert list(zip(rows.tolist(), cols.tolist())) == [(0, 0)]
    assert left_rows.tolist() == [1, 2] and left_cols.tolist() == [1, 2]
    assert _lists(*assign(np.zeros((0, 3)), 1.0)) == ([], [], [], [0, 1, 2])
    assert _lists(*assign(np.zeros((2, 0)), 1.0)) == ([], [], [0, 1], [])


def test_association_cost_mixes_appearance_and_motion():
    similarity = np.array([[1.0, 0.0], [0.5, 0.25]])
    overlap = np.array([[0.0, 1.0], [0.5, 0.75]])
    want = 0.6 * (1 - similarity) + 0.4 * (1 - overlap)
    np.testing.assert_allclose(association_cost(similarity, overlap, 0.6), want)
    np.testing.assert_allclose(association_cost(similarity, overlap, 0.0), 1 - overlap)


def test_settled_pairs_are_the_lone_pairs_whose_cost_bound_decides():
    feasible = np.array([[1, 0, 0, 0],
                         [0, 1, 1, 0],
                         [0, 0, 0, 1],
                         [0, 0, 0, 0]], bool)
    overlap = np.array([[0.9, 0.0, 0.0, 0.0],
                        [0.0, 0.9, 0.9, 0.0],
                        [0.0, 0.0, 0.0, 0.5],
                        [0.0, 0.0, 0.0, 0.0]])
    # w = 0.6, max_cost = 0.7: a lone pair is settled in at IoU >= 0.75 (0.6 + 0.4 * 0.25).
    settled = settled_pairs(feasible, overlap, 0.6, 0.7)
    np.testing.assert_array_equal(np.flatnonzero(settled), [0])  # row 1 has two pairs
    # At IoU 0.5 the motion term is 0.2: decided by the DoAS, unless max_cost < 0.2 (out).
    assert not settled[2, 3] and settled_pairs(feasible, overlap, 0.6, 0.15)[2, 3]
    assert not settled_pairs(feasible, overlap, 0.9, 0.7).any()  # 0.9 + 0.1 (1 - IoU) > 0.7


# ------------------------------------------------------------------ the tracker


def _walkers(frames: int = 40, miss: bool = True) -> pd.DataFrame:
    """Three people walking straight, one of them missed in frames 20-23 (``miss``)."""
    rows = []
    for f in range(1, frames + 1):
        for ident, (x0, vx) in enumerate([(50, 4), (300, -3), (150, 0.5)], start=1):
            if miss and ident == 2 and 20 <= f <= 23:
                continue
            rows.append((f, ident, x0 + vx * f, 100.0 + 20 * ident, 40.0, 100.0, 0.9))
    return pd.DataFrame(rows, columns=["frame", "id", "x", "y", "w", "h", "score"])


@pytest.mark.parametrize("coast_frames", [0, 4])
def test_motion_tracker_keeps_identities_through_a_short_miss(coast_frames):
    detections = _walkers()
    settings = TrackerSettings(min_hits=3, max_age=10, coast_frames=coast_frames,
                               confirm_first_frame=False)
    results = track_detections(Tracker(settings, "motion"), detections, None, 40)
    # Confirmed after min_hits frames, then every detection's box is reported as it is.
    assert results[results["frame"] < 3].empty
    reported = results.merge(detections, on=["frame", "x", "y", "w", "h"])
    assert len(reported) == len(detections[detections["frame"] >= 3])
    # The person missed in frames 20-23 is still in the gt there (an occlusion): coasting
    # reports the track's prediction, exact for a straight walk; without it, 4 FN.
    gt = _walkers(miss=False).assign(consider=1, **{"class": 1}, visibility=1.0)
    summary = metrics.mot_summary({"walk": (gt, results)}).loc["walk"]
    assert summary["IDsw"] == 0 and summary["FP"] == 0
    assert results["id"].nunique() == 3
    assert summary["FN"] == 3 * 2 + (4 if coast_frames == 0 else 0)


def test_tracks_born_on_the_first_frame_are_reported_at_once():
    """confirm_first_frame: the people of the first frame tracked are reported from it on;
    one who walks in later still waits min_hits matches, and without the key all wait."""
    walkers = _walkers(frames=12, miss=False)
    late = walkers[walkers["id"] == 3].assign(id=4, y=400.0)
    detections = pd.concat([walkers, late[late["frame"] >= 5]], ignore_index=True)

    def first_reported(confirm_first_frame: bool) -> dict[int, int]:
        settings = TrackerSettings(min_hits=3, confirm_first_frame=confirm_first_frame)
        results = track_detections(Tracker(settings, "motion"), detections, None, 12)
        # each person's first reported frame, by where the track is (rows of y)
        return results.groupby("y")["frame"].min().to_dict()

    assert first_reported(True) == {120.0: 1, 140.0: 1, 160.0: 1, 400.0: 7}
    assert first_reported(False) == {120.0: 3, 140.0: 3, 160.0: 3, 400.0: 7}
    # A first frame without detections: the first births come later and wait min_hits.
    empty_start = detections.assign(frame=detections["frame"] + 1)
    settings = TrackerSettings(min_hits=3)
    results = track_detections(Tracker(settings, "motion"), empty_start, None, 13)
    assert results["frame"].min() == 4


def test_a_lost_track_is_reported_at_its_prediction_for_coast_frames_only():
    tracker = Tracker(TrackerSettings(min_hits=1, max_age=10, coast_frames=2), "motion")
    for step in range(3):  # walking right, 5 px a frame
        tracker.update(np.array([[10.0 + 5 * step, 10, 20, 50]]), np.array([0.9]))
    coasted = [tracker.update(np.zeros((0, 4)), np.zeros(0)) for _ in range(3)]
    assert [[t for t, _, _ in frame] for frame in coasted] == [[1], [1], []]
    # Moved on as predicted (the velocity estimate still growing towards 5 px a frame).
    assert 20.0 < coasted[0][0][1][0] < coasted[1][0][1][0] < 30.0
    assert len(tracker.state) == 1  # still kept (max_age), only no longer reported
    # A shrinking person: the coasted prediction's height would go below a pixel; it is
    # not reported (a box must have a positive size), the track lives on.
    shrinking = Tracker(TrackerSettings(min_hits=1, coast_frames=10, max_age=20), "motion")
    for h in np.arange(60.0, 10.0, -4.0):  # 4 px smaller every frame
        shrinking.update(np.array([[10.0, 10, 0.4 * h, h]]), np.array([0.9]))
    coasted = [shrinking.update(np.zeros((0, 4)), np.zeros(0)) for _ in range(10)]
    assert [len(frame) for frame in coasted] == [1, 1] + [0] * 8
    assert all((box[2:] >= 1.0).all() for frame in coasted for _, box, _ in frame)
    assert len(shrinking.state) == 1


def test_coast_min_hits_coasts_only_tracks_matched_that_often():
    def coasted_after(matches: int) -> list[list[int]]:
        tracker = Tracker(TrackerSettings(min_hits=1, max_age=10, coast_frames=2,
                                          coast_min_hits=4), "motion")
        for step in range(matches):
            tracker.update(np.array([[10.0 + 5 * step, 10, 20, 50]]), np.array([0.9]))
        return [[t for t, _, _ in tracker.update(np.zeros((0, 4)), np.zeros(0))]
                for _ in range(3)]

    assert coasted_after(3) == [[], [], []]  # a young track is not extrapolated
    assert coasted_after(4) == [[1], [1], []]  # an established one is, coast_frames long
    # Matched tracks are reported whatever their age.
    young = Tracker(TrackerSettings(min_hits=1, coast_min_hits=50), "motion")
    assert [t for t, _, _ in young.update(np.array([[10.0, 10, 20, 50]]), np.array([0.9]))] == [1]


def test_coast_min_precision_stops_coasting_where_lost_tracks_do_not_come_back():
    """Three people 300 px apart; person 1 leaves for good, then person 2: two tracks lost
    for more than coast_frames, no bridged gap. With coast_min_precision 0.5 the third lost
    track is no longer coasted; with 0 (always) it is."""
    people = np.array([[10.0, 10, 20, 50], [300.0, 10, 20, 50], [600.0, 10, 20, 50]])
    present = [[0, 1, 2]] * 3 + [[1, 2]] * 4 + [[2]] * 4 + [[]]

    def reported(min_precision: float) -> tuple[list[list[int]], Tracker]:
        tracker = Tracker(TrackerSettings(min_hits=1, max_age=20, coast_frames=2,
                                          coast_min_precision=min_precision), "motion")
        frames = [[t for t, _, _ in tracker.update(people[who], np.full(len(who), 0.9))]
                  for who in present]
        return frames, tracker

    always, tracker = reported(0.0)
    adaptive, adaptive_tracker = reported(0.5)
    assert always[3] == adaptive[3] == [1, 2, 3]  # a sequence starts by coasting
    assert always[-1] == [3] and adaptive[-1] == []  # after two failures it stops
    assert (adaptive_tracker.coasting.bridged, adaptive_tracker.coasting.failed) == (0, 2)
    assert adaptive_tracker.coasting.precision(2) == pytest.approx(2 / 6)
    assert always[:-1] == adaptive[:-1]  # only the reporting changes, never the matching
    assert tracker.state.ids.tolist() == adaptive_tracker.state.ids.tolist()


def test_a_bridged_gap_counts_its_coasted_frames():
    tracker = Tracker(TrackerSettings(min_hits=1, max_age=20, coast_frames=3,
                                      coast_min_precision=0.5), "motion")
    box = np.array([[10.0, 10, 20, 50]])
    for seen in [True] * 3 + [False] * 2 + [True] * 2:
        frame = tracker.update(box if seen else np.zeros((0, 4)), np.full(int(seen), 0.9))
        assert [t for t, _, _ in frame] == [1]  # coasted through the gap, then matched
    assert (tracker.coasting.bridged, tracker.coasting.failed) == (2, 0)
    assert tracker.coasting.precision(3) == 1.0


def test_report_box_detection_gives_the_matched_box_kalman_the_filtered_one():
    boxes = [np.array([[10.0 + 5 * k + (3 if k == 3 else 0), 10, 20, 50]]) for k in range(4)]
    reported = {}
    for report_box in ("detection", "kalman"):
        tracker = Tracker(TrackerSettings(min_hits=1, report_box=report_box), "motion")
        reported[report_box] = [tracker.update(b, np.array([0.9]))[0][1] for b in boxes]
    np.testing.assert_array_equal(reported["detection"][3], boxes[3][0])
    assert not np.allclose(reported["kalman"][3], boxes[3][0])  # a jump is smoothed
    with pytest.raises(ValueError, match="report_box"):
        TrackerSettings(report_box="mean")


def test_empty_frames_age_and_end_tracks():
    settings = TrackerSettings(min_hits=1, max_age=2, coast_frames=0)
    tracker = Tracker(settings, "motion")
    box = np.array([[10.0, 10.0, 20.0, 50.0]])
    assert [t for t, _, _ in tracker.update(box, np.array([0.9]))] == [1]
    for _ in range(3):
        assert tracker.update(np.zeros((0, 4)), np.zeros(0)) == []
    assert len(tracker.state) == 0 and tracker.state.ids.tolist() == []
    assert [t for t, _, _ in tracker.update(box, np.array([0.9]))] == [2]


def test_a_tentative_track_never_takes_a_confirmed_tracks_detection():
    """Track 1 is confirmed; track 2 is born next to it. The one detection of the next frame
    overlaps track 2 more (IoU 0.9 against 0.6), but the confirmed track is matched first."""
    tracker = Tracker(TrackerSettings(min_hits=3, coast_frames=0), "motion")
    for _ in range(3):
        tracker.update(np.array([[10.0, 10, 20, 50]]), np.array([0.9]))
    tracker.update(np.array([[10.0, 10, 20, 50], [16.0, 10, 20, 50]]), np.array([0.9, 0.9]))
    assert tracker.state.ids.tolist() == [1, 2] and not tracker.state.confirmed[1]
    out = tracker.update(np.array([[15.0, 10, 20, 50]]), np.array([0.9]))
    assert [t for t, _, _ in out] == [1]
    assert tracker.state.ids.tolist() == [1]  # the tentative track missed: it ends


def test_low_score_detections_only_continue_tracks():
    settings = TrackerSettings(min_hits=1, high_score=0.5, low_score=0.1)
    tracker = Tracker(settings, "motion")
    assert tracker.update(np.array([[10.0, 10, 20, 50]]), np.array([0.3])) == []  # no birth
    tracker.update(np.array([[10.0, 10, 20, 50]]), np.array([0.9]))
    out = tracker.update(np.array([[11.0, 10, 20, 50]]), np.array([0.3]))  # continues
    assert [t for t, _, _ in out] == [1]


def test_tracker_update_refuses_non_finite_boxes():
    tracker = Tracker(TrackerSettings(), "motion")
    with pytest.raises(ValueError, match="not finite or not positive"):
        tracker.update(np.array([[1.0, 2.0, np.nan, 4.0]]), np.array([0.9]))


def test_tracker_settings_are_strict_and_carry_the_memory():
    settings = TrackerSettings.from_config({"low_score": -1.0, "high_score": 0.3, "memory": 7})
    assert (settings.low_score, settings.high_score, settings.memory) == (-1.0, 0.3, 7)
    assert settings.min_hits == TrackerSettings().min_hits  # left out: the default
    from msdoas.errors import ConfigError
    with pytest.raises(ConfigError, match=r"unknown settings \['detector_scores'\]"):
        TrackerSettings.from_config({"detector_scores": {"default": [0.1, 0.5]}})


# ------------------------------------------------------------------ appearance strategies


def test_variants_name_the_strategies():
    assert set(VARIANTS) == {"msdoas", "ssdoas", "motion"} and VARIANTS[0] == "msdoas"
    assert type(make_appearance("motion")) is MotionOnly
    assert type(make_appearance("ssdoas")) is SingleShot
    head = MSDoASHead(HeadArch(feature_dim=8, hidden=4)).eval()
    multi = make_appearance("msdoas", head, memory=4, bf16=False)
    assert type(multi) is MultiShot and multi.memory_length == 4
    assert isinstance(multi.scorer, HeadInference) and not multi.scorer.bf16
    with pytest.raises(ValueError, match="needs a trained MS-DoAS head"):
        make_appearance("msdoas")
    with pytest.raises(ValueError, match="tracker variant must be one of"):
        make_appearance("colour")
    tracker = Tracker(TrackerSettings(memory=6, bf16=False), "msdoas", head)
    assert tracker.appearance.memory_length == 6  # T comes from the settings


def test_appearance_variants_need_features():
    box = np.array([[10.0, 10.0, 20.0, 50.0]])
    for variant in ("ssdoas", "msdoas"):
        head = MSDoASHead(HeadArch(feature_dim=8, hidden=4)).eval()
        tracker = Tracker(TrackerSettings(bf16=False), variant, head)
        with pytest.raises(ValueError, match="uses appearance"):
            tracker.update(box, np.array([0.9]))
        with pytest.raises(ValueError, match="1 boxes but 2 features"):
            tracker.update(box, np.array([0.9]), np.zeros((2, 8), np.float32))
    # The motion tracker ignores features.
    assert len(Tracker(TrackerSettings(min_hits=1), "motion").update(
        box, np.array([0.9]), np.zeros((5, 8), np.float32))) == 1


def test_single_shot_strategy_compares_each_tracks_latest_feature():
    rng = np.random.default_rng(5)
    tracker = Tracker(TrackerSettings(min_hits=1, gating=False, min_iou=0.0), "ssdoas")
    boxes = np.array([[10.0, 10, 20, 50], [100.0, 10, 20, 50]])
    latest = None
    for frame in range(3):
        latest = rng.normal(size=(2, 6)).astype(np.float32)
        tracker.update(boxes + frame, np.full(2, 0.9), latest)
    strategy = tracker.appearance
    np.testing.assert_array_equal(strategy.latest, latest)  # one row per track, in order
    detections = rng.normal(size=(3, 6)).astype(np.float32)
    strategy.begin_frame(detections)
    feasible = np.array([[True, True, False], [False, False, False]])
    got = strategy.similarity(feasible, np.arange(3))
    np.testing.assert_allclose(got[0], single_shot_doas_matrix(latest[:1], detections)[0])
    assert not got[1].any()  # a track with no feasible pair is not scored


@pytest.mark.parametrize("same_person", [True, False])
def test_a_lost_track_is_re_identified_by_appearance_outside_the_gate(same_person):
    """A person lost for 3 frames comes back 60 px from where they were (IoU 0, outside the
    Kalman gate): the same looks take the old id, other looks a new one."""
    rng = np.random.default_rng(2)
    looks = rng.normal(size=(2, 8)).astype(np.float32)
    settings = TrackerSettings(min_hits=1, coast_frames=0, reid_similarity=0.9)
    tracker = Tracker(settings, "ssdoas")
    for frame in range(5):
        tracker.update(np.array([[10.0, 10, 20, 50]]), np.array([0.9]), looks[:1])
    for _ in range(3):
        tracker.update(np.zeros((0, 4)), np.zeros(0), np.zeros((0, 8), np.float32))
    back = looks[:1] if same_person else looks[1:]
    out = tracker.update(np.array([[70.0, 10, 20, 50]]), np.array([0.9]), back)
    assert [t for t, _, _ in out] == ([1] if same_person else [2])
    # Beyond reid_radius track heights it is a new track whatever it looks like.
    far = Tracker(TrackerSettings(min_hits=1, coast_frames=0, reid_radius=1.0), "ssdoas")
    for frame in range(5):
        far.update(np.array([[10.0, 10, 20, 50]]), np.array([0.9]), looks[:1])
    far.update(np.zeros((0, 4)), np.zeros(0), np.zeros((0, 8), np.float32))
    assert [t for t, _, _ in far.update(np.array([[70.0, 10, 20, 50]]), np.array([0.9]),
                                        looks[:1])] == [2]


def test_reid_candidates_are_near_and_of_a_like_height():
    from msdoas.tracking.matching import reid_candidates
    lost = np.array([[100.0, 100, 0.4, 50]])  # cx, cy, a, h
    dets = np.array([[190.0, 100, 0.4, 50], [220.0, 100, 0.4, 50], [110.0, 100, 0.4, 100],
                     [110.0, 100, 0.4, 40]])
    assert reid_candidates(lost, dets, 2.0).tolist() == [[True, False, False, True]]


def test_young_tracks_use_the_single_shot_doas():
    """Until a track has T observations the multi-shot strategy falls back on the
    single-shot DoAS of its latest feature (the paper's hint for young tracks)."""
    torch.manual_seed(0)
    head = MSDoASHead(HeadArch(feature_dim=8, hidden=4)).eval()
    rng = np.random.default_rng(2)
    tracker = Tracker(TrackerSettings(min_hits=1, gating=False, min_iou=0.0, bf16=False,
                                      memory=5), "msdoas", head)
    boxes = np.array([[10.0, 10, 20, 50], [100.0, 10, 20, 50]])
    for frame in range(2):
        last = rng.normal(size=(2, 8)).astype(np.float32)
        tracker.update(boxes + frame, np.full(2, 0.9), last)
    memory = tracker.appearance.memory
    assert memory.observed.tolist() == [2, 2] and len(memory) == len(tracker.state) == 2
    np.testing.assert_array_equal(memory.latest, last)
    detections = rng.normal(size=(3, 8)).astype(np.float32)
    tracker.appearance.begin_frame(detections)
    got = tracker.appearance.similarity(np.ones((2, 3), bool), np.arange(3))
    np.testing.assert_allclose(got, single_shot_doas_matrix(last, detections), rtol=1e-6)


@pytest.fixture
def lstm_batches(monkeypatch) -> list[int]:
    """The batch sizes (padded) of every tracking-time LSTM call, as they happen."""
    batches: list[int] = []
    encode = HeadInference.encode

    def counted(self, histories):
        batches.append(-(-len(histories) // 8) * 8)
        return encode(self, histories)

    monkeypatch.setattr("msdoas.tracking.head_inference.HeadInference.encode", counted)
    return batches


def _all_pairs(tracker: Tracker, detections: np.ndarray) -> np.ndarray:
    """The DoAS of every track against every detection, as the tracker's strategy gives it."""
    tracker.appearance.begin_frame(detections)
    return tracker.appearance.similarity(np.ones((len(tracker.state), len(detections)), bool),
                                         np.arange(len(detections)))


def test_msdoas_variant_encodes_each_track_once_per_frame(lstm_batches):
    torch.manual_seed(0)
    head = MSDoASHead(HeadArch(feature_dim=8, hidden=4)).eval()
    truth = _walkers(30)
    features = np.random.default_rng(0).normal(0, 0.05, size=(len(truth), 8))
    features += truth["id"].to_numpy()[:, None] * 2.0  # identity-coloured features
    lstm_batches.clear()
    # With appearance weight 0.9 > max_cost no pair is settled by motion alone (see
    # settled_pairs): every mature track is scored in every frame.
    settings = TrackerSettings(min_hits=1, appearance_weight=0.9, max_cost=0.85, memory=5)
    tracker = Tracker(settings, "msdoas", head)
    track_detections(tracker, truth, features, 30)
    # One batched LSTM call per frame once tracks have 5 observations, with every mature
    # track in it (3 people, padded to a batch of 8), never one call per pair.
    assert lstm_batches and set(lstm_batches) == {8}
    assert len(lstm_batches) <= 30
    with pytest.raises(ValueError, match="needs a trained MS-DoAS head"):
        Tracker(TrackerSettings(), "msdoas")


def test_skipping_settled_pairs_gives_the_same_tracks(monkeypatch, lstm_batches):
    """The DoAS of a settled pair is never computed; scoring every pair must give the very
    same tracks on a scene with crossings, a miss and a false alarm."""
    torch.manual_seed(0)
    head = MSDoASHead(HeadArch(feature_dim=8, hidden=4)).eval()
    rng = np.random.default_rng(3)
    truth = _walkers(60)
    truth[["x", "y"]] += rng.normal(0, 2.0, size=(len(truth), 2))
    clutter = pd.DataFrame({"frame": [30, 31], "id": [9, 9], "x": [205.0, 207.0],
                            "y": [150.0, 151.0], "w": [40.0, 40.0], "h": [100.0, 100.0],
                            "score": [0.8, 0.8]})
    det = pd.concat([truth, clutter], ignore_index=True)
    features = rng.normal(size=(len(det), 8)).astype(np.float32)
    features += det["id"].to_numpy()[:, None] * 0.5
    settings = TrackerSettings(min_hits=2, bf16=False, memory=5)
    skipping = track_detections(Tracker(settings, "msdoas", head), det, features, 60)
    skipped_batches = sum(lstm_batches)
    seen = []

    def none_settled(feasible, overlap, weight, max_cost):
        seen.append(int(settled_pairs(feasible, overlap, weight, max_cost).sum()))
        return np.zeros_like(feasible)

    monkeypatch.setattr("msdoas.tracking.tracker.settled_pairs", none_settled)
    lstm_batches.clear()
    scoring = track_detections(Tracker(settings, "msdoas", head), det, features, 60)
    pd.testing.assert_frame_equal(skipping, scoring)
    assert sum(seen) >= 30  # pairs were settled (39 of them here)
    assert 0 < skipped_batches < sum(lstm_batches)  # and the LSTM still ran where needed


def test_unchanged_histories_are_not_encoded_again(lstm_batches):
    torch.manual_seed(0)
    head = MSDoASHead(HeadArch(feature_dim=8, hidden=4)).eval()
    rng = np.random.default_rng(0)
    tracker = Tracker(TrackerSettings(min_hits=1, gating=False, min_iou=0.0, bf16=False,
                                      memory=3), "msdoas", head)
    boxes = np.array([[10.0, 10, 20, 50], [100.0, 10, 20, 50], [200.0, 10, 20, 50]])
    for frame in range(4):
        tracker.update(boxes + frame, np.full(3, 0.9), rng.normal(size=(3, 8)).astype(np.float32))
    detections = rng.normal(size=(4, 8)).astype(np.float32)
    lstm_batches.clear()
    first = _all_pairs(tracker, detections)
    again = _all_pairs(tracker, detections)
    assert lstm_batches == [8]  # the 3 tracks once (padded to 8), then from the cache
    np.testing.assert_array_equal(first, again)
    # A frame that sees only the first two people: the third keeps its history, and its
    # cached F(a) is still what encoding that history gives.
    tracker.update(boxes[:2] + 4, np.full(2, 0.9), rng.normal(size=(2, 8)).astype(np.float32))
    memory = tracker.appearance.memory
    np.testing.assert_array_equal(memory.agent_fresh, [False, False, True])
    with torch.no_grad():
        fresh = head.encode_projected(torch.from_numpy(memory.history[2:3])).numpy()
    np.testing.assert_allclose(memory.agent[2:3], fresh, rtol=1e-6, atol=1e-7)
    lstm_batches.clear()
    _all_pairs(tracker, detections)
    assert lstm_batches == [8]  # one batch for the two matched tracks


@pytest.mark.parametrize("contrast", ["coherence", "evidence", "interaction", "concat"])
def test_cached_projections_give_the_heads_own_doas(contrast):
    """The tracker keeps projected features (and, for the evidence contrasts, the raw last
    T features and their norms; for the coherence one, their squared distances, updated a
    slot at a time as the ring wraps) and splits the FC layers; the DoAS it uses must equal
    the head's plain forward pass over the raw last-T features."""
    torch.manual_seed(1)
    head = MSDoASHead(HeadArch(feature_dim=12, hidden=6, contrast=contrast,
                               contrast_hidden=5, memory=4, evidence_hidden=3,
                               coherence_hidden=4)).eval()
    if contrast in ("evidence", "coherence"):
        with torch.no_grad():  # its LSTM branch starts silent: give it weights
            torch.nn.init.normal_(head.fc[2].weight)
    rng = np.random.default_rng(1)
    tracker = Tracker(TrackerSettings(min_hits=1, gating=False, min_iou=0.0, bf16=False,
                                      memory=4), "msdoas", head)
    raw: dict[int, list[np.ndarray]] = {}
    boxes = np.array([[10.0, 10, 20, 50], [100.0, 10, 20, 50], [200.0, 10, 20, 50]])
    for frame in range(6):
        feats = rng.normal(size=(3, 12)).astype(np.float32) / 3  # distances not saturated
        out = tracker.update(boxes + frame, np.full(3, 0.9), feats)
        for (tid, _, _), f in zip(sorted(out, key=lambda o: o[0]), feats):
            raw.setdefault(tid, []).insert(0, f)
    memory = tracker.appearance.memory
    assert (memory.observed >= 4).all()  # every track is mature
    detections = rng.normal(size=(5, 12)).astype(np.float32) / 3
    got = _all_pairs(tracker, detections)
    for a, track_id in enumerate(tracker.state.ids.tolist()):
        history = torch.from_numpy(np.stack(raw[track_id][:4]))
        with torch.no_grad():
            want = head.doas(torch.from_numpy(detections),
                             history.unsqueeze(0).expand(5, -1, -1)).numpy()
        np.testing.assert_allclose(got[a], want, rtol=1e-4, atol=1e-5)
    # The bf16 LSTM (where the CPU has it) stays within bf16 rounding of the fp32 values
    # (the cached fp32 F(a) dropped, so that the bf16 copy encodes them again).
    tracker.appearance.scorer = HeadInference(head, bf16=True)
    tracker.appearance.memory.agent_fresh[:] = False
    rounded = _all_pairs(tracker, detections)
    np.testing.assert_allclose(rounded, got, atol=0.03)


# ------------------------------------------------------------------ a real sequence


def test_tracking_a_real_sequence(real_root, tmp_path):
    seq = mot.load_sequence(real_root / "TUD-Campus")
    det = seq.read_det()
    tracker = Tracker(TrackerSettings(high_score=0.5, low_score=0.1), "motion")
    results = track_detections(tracker, det, None, seq.info.seq_length)
    mot.write_results(tmp_path / "TUD-Campus.txt", results)
    back = mot.read_results(tmp_path / "TUD-Campus.txt", seq.info.seq_length)
    row = metrics.mot_summary({"TUD-Campus": (seq.read_gt(), back)}).loc["TUD-Campus"]
    assert row["MOTA"] > 0.4 and row["IDF1"] > 0.4, row


# ------------------------------------------------------------------ bad tracking inputs


def _sequence(root, name: str, frames: int, det_lines: list[str], images: bool = True):
    """A tiny MOTChallenge folder: grey 64x48 frames and the given det.txt lines."""
    import cv2
    folder = root / name
    (folder / "det").mkdir(parents=True)
    (folder / "img1").mkdir()
    mot.write_seqinfo(folder / "seqinfo.ini", mot.SeqInfo(name, "img1", 25, frames, 64, 48,
                                                          ".jpg"))
    (folder / "det" / "det.txt").write_text("".join(line + "\n" for line in det_lines))
    if images:
        for frame in range(1, frames + 1):
            cv2.imwrite(str(folder / "img1" / f"{frame:06d}.jpg"),
                        np.full((48, 64, 3), 40 * frame % 255, np.uint8))
    return folder


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "msdoas", *args], capture_output=True,
                          text=True, timeout=300)


# Without coasting: a frame without detections reports nothing.
SETTINGS = '{"low_score": 0.1, "high_score": 0.5, "min_hits": 1, "coast_frames": 0}'


def test_tracking_handles_empty_frames_outside_boxes_and_one_frame(tmp_path):
    # Frame 2 has no detections; a box reaches past the right edge; another starts left of it.
    lines = ["1,-1,10,10,12,20,0.9", "1,-1,58,20,12,20,0.9", "3,-1,11,10,12,20,0.9",
             "3,-1,-5,5,12,20,0.8"]
    folder = _sequence(tmp_path, "EDGE", 3, lines)
    out = tmp_path / "edge.txt"
    done = _run_cli("track", "--variant", "motion", "--sequence-dir", str(folder),
                    "--settings", SETTINGS, "--out", str(out))
    assert done.returncode == 0, done.stderr
    results = mot.read_results(out)
    assert sorted(results["frame"].unique()) == [1, 3]  # nothing invented in frame 2
    assert results[results["frame"] == 1]["id"].nunique() == 2
    single = _sequence(tmp_path, "ONE", 1, ["1,-1,10,10,12,20,0.9"])
    out = tmp_path / "one.txt"
    done = _run_cli("track", "--variant", "motion", "--sequence-dir", str(single),
                    "--settings", SETTINGS, "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert len(mot.read_results(out)) == 1


@pytest.mark.parametrize("line, problem", [
    ("2,-1,nan,10,12,20,0.9", "replace NaN/inf with a finite number"),
    ("2,-1,10,10,inf,20,0.9", "replace NaN/inf with a finite number"),
    ("2,-1,10,10,0,20,0.9", "box width w <= 0"),
    ("2,-1,500,400,12,20,0.9", "entirely outside the 64x48 image"),
])
def test_tracking_refuses_bad_detections_naming_the_line(tmp_path, line, problem):
    folder = _sequence(tmp_path, "BAD", 3, ["1,-1,10,10,12,20,0.9", line])
    done = _run_cli("track", "--variant", "motion", "--sequence-dir", str(folder),
                    "--settings", SETTINGS, "--out", str(tmp_path / "bad.txt"))
    assert done.returncode != 0
    assert f"{folder / 'det' / 'det.txt'}:2" in done.stderr and problem in done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "bad.txt").exists()


def test_appearance_tracking_stops_on_a_missing_image(tmp_path):
    from msdoas.embedding import EmbeddingArch, VGG11Embedding, save_model
    folder = _sequence(tmp_path, "NOIMG", 3, ["1,-1,10,10,12,20,0.9", "3,-1,11,10,12,20,0.9"])
    (folder / "img1" / "000003.jpg").unlink()
    save_model(tmp_path / "model.pt", VGG11Embedding(EmbeddingArch(0.0625, 16, True)))
    settings = '{"width": 0.0625, "fc": 16, "batch_norm": true, "bf16": false}'
    done = _run_cli("embed-detections", "--model", str(tmp_path / "model.pt"),
                    "--sequence-dirs", str(folder), "--settings", settings,
                    "--out", str(tmp_path / "d.parquet"))
    assert done.returncode != 0
    assert "000003.jpg: frame image missing or unreadable" in done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "d.parquet").exists()


def test_appearance_tracking_reads_the_detection_features(tmp_path):
    """The track stage with the features file embed-detections writes: ssdoas tracks as the
    in-process tracker does; msdoas needs a head, appearance needs features."""
    from msdoas.features import write_detection_features
    from msdoas.head import save_head
    from msdoas.tracking.run import track_sequence
    lines = [f"{f},-1,{10 + 2 * f},10,12,20,0.9" for f in range(1, 6)] + \
            [f"{f},-1,{40 - f},20,12,20,0.8" for f in range(1, 6)]
    folder = _sequence(tmp_path, "FEAT", 5, lines)
    det = mot.load_sequence(folder).read_det()
    rng = np.random.default_rng(0)
    features = (rng.normal(0, 0.01, (len(det), 1000))
                + np.where(det["x"].to_numpy() < 30, 0.05, -0.05)[:, None]).astype(np.float32)
    write_detection_features(tmp_path / "FEAT.parquet", det, features)
    out = tmp_path / "ss.txt"
    done = _run_cli("track", "--variant", "ssdoas", "--sequence-dir", str(folder),
                    "--detections", str(tmp_path / "FEAT.parquet"), "--settings", SETTINGS,
                    "--out", str(out))
    assert done.returncode == 0, done.stderr
    settings = TrackerSettings.from_config({"low_score": 0.1, "high_score": 0.5, "min_hits": 1})
    want = track_detections(Tracker(settings, "ssdoas"), det, features, 5)
    got = mot.read_results(out)
    assert len(got) == len(want) == 10 and got["id"].nunique() == 2
    np.testing.assert_allclose(got[["x", "y", "w", "h"]].to_numpy(),
                               want.sort_values(["frame", "id"])[["x", "y", "w", "h"]],
                               atol=0.01)
    # In process, the stage entry writes the same file.
    track_sequence(folder, tmp_path / "again.txt", "ssdoas", settings,
                   features_file=tmp_path / "FEAT.parquet", progress=False)
    assert (tmp_path / "again.txt").read_bytes() == out.read_bytes()
    done = _run_cli("track", "--variant", "msdoas", "--sequence-dir", str(folder),
                    "--detections", str(tmp_path / "FEAT.parquet"), "--settings", SETTINGS,
                    "--out", str(tmp_path / "ms.txt"))
    assert done.returncode == 2 and "needs --head" in done.stderr
    assert "Traceback" not in done.stderr
    done = _run_cli("track", "--variant", "ssdoas", "--sequence-dir", str(folder),
                    "--settings", SETTINGS, "--out", str(tmp_path / "none.txt"))
    assert done.returncode == 2 and "needs --detections" in done.stderr
    # With a head, msdoas runs on the same features.
    torch.manual_seed(0)
    save_head(tmp_path / "head.pt", MSDoASHead(HeadArch(feature_dim=1000, hidden=8)).eval())
    done = _run_cli("track", "--variant", "msdoas", "--sequence-dir", str(folder),
                    "--detections", str(tmp_path / "FEAT.parquet"), "--head",
                    str(tmp_path / "head.pt"), "--settings", SETTINGS,
                    "--out", str(tmp_path / "ms.txt"))
    assert done.returncode == 0, done.stderr
    assert mot.read_results(tmp_path / "ms.txt")["frame"].tolist() == sorted([*range(1, 6)] * 2)
