"""The online tracker's frame (msdoas.tracking.tracker): identities kept, births and their
confirmation, coasting, the reported box, track ends, the low-score stage, re-identification
and the skipped settled pairs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from msdoas.head.model import HeadArch, MSDoASHead
from msdoas.metrics.scoring import mot_summary
from msdoas.tracking.matching import settled_pairs
from msdoas.tracking.run import track_detections
from msdoas.tracking.settings import TrackerSettings
from msdoas.tracking.tracker import Tracker
from tracking_helpers import walkers


@pytest.mark.parametrize("coast_frames", [0, 4])
def test_motion_tracker_keeps_identities_through_a_short_miss(coast_frames):
    detections = walkers()
    settings = TrackerSettings(min_hits=3, max_age=10, coast_frames=coast_frames,
                               confirm_first_frame=False)
    results = track_detections(Tracker(settings, "motion"), detections, None, 40)
    # Confirmed after min_hits frames, then every detection's box is reported as it is.
    assert results[results["frame"] < 3].empty
    reported = results.merge(detections, on=["frame", "x", "y", "w", "h"])
    assert len(reported) == len(detections[detections["frame"] >= 3])
    # The person missed in frames 20-23 is still in the gt there (an occlusion): coasting
    # reports the track's prediction, exact for a straight walk; without it, 4 FN.
    gt = walkers(miss=False).assign(consider=1, **{"class": 1}, visibility=1.0)
    summary = mot_summary({"walk": (gt, results)}).loc["walk"]
    assert summary["IDsw"] == 0 and summary["FP"] == 0
    assert results["id"].nunique() == 3
    assert summary["FN"] == 3 * 2 + (4 if coast_frames == 0 else 0)


def test_tracks_born_on_the_first_frame_are_reported_at_once():
    """confirm_first_frame: the people of the first frame tracked are reported from it on;
    one who walks in later still waits min_hits matches, and without the key all wait."""
    people = walkers(frames=12, miss=False)
    late = people[people["id"] == 3].assign(id=4, y=400.0)
    detections = pd.concat([people, late[late["frame"] >= 5]], ignore_index=True)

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


def test_skipping_settled_pairs_gives_the_same_tracks(monkeypatch, lstm_batches):
    """The DoAS of a settled pair is never computed; scoring every pair must give the very
    same tracks on a scene with crossings, a miss and a false alarm."""
    torch.manual_seed(0)
    head = MSDoASHead(HeadArch(feature_dim=8, hidden=4)).eval()
    rng = np.random.default_rng(3)
    truth = walkers(60)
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
