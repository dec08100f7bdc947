"""The track state as arrays (msdoas.tracking.state): rows kept aligned through births and
ends, what a frame reports (matched, coasted, too small), and the coasting record that
decides whether coasting pays."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import pytest

from msdoas.boxes import xyah_to_xywh, xywh_to_xyah
from msdoas.tracking.kalman import KalmanFilter
from msdoas.tracking.settings import TrackerSettings
from msdoas.tracking.state import CoastingRecord, RowArrays, TrackState


def _born(ids: list[int], confirmed: bool = True) -> TrackState:
    """Tracks at rest, 50 px apart, their Kalman state from their (20 x 50) first boxes."""
    boxes = np.array([[10.0 + 50 * k, 10, 20, 50] for k in range(len(ids))])
    mean, cov = KalmanFilter().initiate(xywh_to_xyah(boxes))
    return TrackState.born(np.array(ids), mean, cov, np.linspace(0.5, 0.9, len(ids)), boxes,
                           confirmed)


@dataclass
class _Pairs(RowArrays):
    a: np.ndarray
    b: np.ndarray


def test_row_arrays_select_and_extend_every_column_together():
    table = _Pairs(np.arange(4), np.arange(8.0).reshape(4, 2))
    assert len(table) == 4
    kept = table.select(np.array([True, False, True, False]))
    assert kept.a.tolist() == [0, 2] and kept.b.tolist() == [[0, 1], [4, 5]]
    assert table.select(np.array([3, 1])).b.tolist() == [[6, 7], [2, 3]]
    both = kept.extend(_Pairs(np.array([9]), np.array([[9.0, 9.0]])))
    assert both.a.tolist() == [0, 2, 9] and both.b[:, 0].tolist() == [0, 4, 9]
    # With no rows yet, the new rows set the widths (an empty table's may be wrong).
    none = _Pairs(np.zeros(0, int), np.zeros((0, 0)))
    wide = _Pairs(np.array([1]), np.ones((1, 3)))
    assert none.extend(wide) is wide


def test_born_extend_and_select_keep_the_tracks_rows_aligned():
    first, late = _born([1, 2, 3]), _born([7], confirmed=False)
    assert (first.streak.tolist(), first.hits.tolist(), first.since_update.tolist()) == (
        [1, 1, 1], [1, 1, 1], [0, 0, 0])
    state = TrackState.empty().extend(first).extend(late)
    assert state.ids.tolist() == [1, 2, 3, 7]
    assert state.confirmed.tolist() == [True, True, True, False]
    assert all(len(getattr(state, f.name)) == 4 for f in fields(state))
    kept = state.select(np.array([False, True, False, True]))
    assert kept.ids.tolist() == [2, 7]
    for f in fields(state):  # every column's rows followed their track
        np.testing.assert_array_equal(getattr(kept, f.name), getattr(state, f.name)[[1, 3]])
    np.testing.assert_allclose(xyah_to_xywh(kept.mean), kept.box)


def test_predict_moves_every_track_and_gives_the_projected_covariances():
    assert TrackState.empty().predict(KalmanFilter()) is None
    kalman, state = KalmanFilter(), _born([1, 2])
    state.mean[:, 4] = [3.0, -2.0]  # walking in x
    want_mean, want_cov = kalman.predict(state.mean.copy(), state.cov.copy())
    projected = state.predict(kalman)
    np.testing.assert_array_equal(state.mean, want_mean)
    np.testing.assert_array_equal(state.cov, want_cov)
    np.testing.assert_array_equal(projected, kalman.projected_cov(want_mean, want_cov))
    assert (state.mean[:, 0] - xywh_to_xyah(state.box)[:, 0]).tolist() == [3.0, -2.0]


def _lost_scene() -> TrackState:
    """Six tracks: 1 matched; 2 lost 2 frames (5 hits); 3 lost 2 frames (1 hit); 4 matched
    but tentative; 5 lost 6 frames; 6 lost 1 frame at a height under a pixel."""
    state = _born([1, 2, 3, 4, 5, 6])
    state.since_update[:] = [0, 2, 2, 0, 6, 1]
    state.hits[:] = [9, 5, 1, 9, 9, 9]
    state.confirmed[3] = False
    state.mean[0, :4] += [2.0, 0, 0, 0]  # the filtered box lags behind the detection
    state.mean[5, 3] = 0.5
    return state


@pytest.mark.parametrize("report_box", ["detection", "kalman"])
def test_reported_shows_matched_and_coasted_confirmed_tracks(report_box):
    state = _lost_scene()
    settings = TrackerSettings(coast_frames=5, coast_min_hits=3, report_box=report_box)
    ids, boxes, scores = state.reported(settings)
    assert ids.tolist() == [1, 2]  # 3: too few hits; 4: tentative; 5: too long; 6: too small
    assert scores.tolist() == state.score[[0, 1]].tolist()
    matched = state.box[0] if report_box == "detection" else xyah_to_xywh(state.mean[0])
    np.testing.assert_array_equal(boxes[0], matched)
    np.testing.assert_array_equal(boxes[1], xyah_to_xywh(state.mean[1]))  # its prediction
    # Coasting off (it does not pay): the matched tracks only.
    assert state.reported(settings, coast=False)[0].tolist() == [1]
    # coast_min_hits 0 lets track 3 coast too; coast_frames 1 stops both.
    assert state.reported(TrackerSettings(coast_frames=5))[0].tolist() == [1, 2, 3]
    assert state.reported(TrackerSettings(coast_frames=1))[0].tolist() == [1]


def test_coasted_predictions_that_reach_a_side_of_the_image_are_not_reported():
    state = _lost_scene()  # tracks 1-3 span x 10-29, 60-79 and 110-129
    settings = TrackerSettings(coast_frames=5)
    assert state.reported(settings, frame_size=(200, 100))[0].tolist() == [1, 2, 3]
    # Track 3's prediction crosses the right side of a 125-px image; track 1 is matched,
    # so its box is reported even where it crosses.
    assert state.reported(settings, frame_size=(125, 100))[0].tolist() == [1, 2]
    assert state.reported(settings, frame_size=(25, 100))[0].tolist() == [1]
    state.mean[1, 0] = 5.0  # track 2's centre at x 5: its box starts left of the image
    assert state.reported(settings, frame_size=(200, 100))[0].tolist() == [1, 3]
    at_border = TrackerSettings(coast_frames=5, coast_at_border=True)
    assert state.reported(at_border, frame_size=(25, 100))[0].tolist() == [1, 2, 3]


def test_the_coasting_record_counts_bridged_frames_and_failed_tracks():
    settings = TrackerSettings(coast_frames=2, coast_min_precision=0.5)
    record, state = CoastingRecord(), _born([1, 2, 3, 4])
    state.confirmed[3] = False
    assert record.pays(settings) and record.precision(2) == 1.0  # a sequence starts coasting
    # Missed now (since_update already counts this frame): only a confirmed track just lost
    # longer than coast_frames fails, once.
    state.since_update[:] = [3, 3, 4, 3]
    record.missed(state, np.arange(4), settings)
    assert (record.bridged, record.failed) == (0, 2)  # tracks 1 and 2; 3 failed before, 4 is
    assert record.precision(2) == pytest.approx(2 / 6) and not record.pays(settings)
    # Matched again (before since_update is reset): gaps up to coast_frames were bridged.
    state.since_update[:] = [1, 2, 3, 2]
    record.matched(state, np.arange(4), settings)
    assert (record.bridged, record.failed) == (3, 2)  # 1 + 2; 3 lost too long; 4 tentative
    assert record.precision(2) == pytest.approx(5 / 9) and record.pays(settings)
    assert not record.pays(TrackerSettings(coast_frames=2, coast_min_precision=0.6))
