"""Track state as a struct of arrays: one row per live track, in birth order.

A frame is then a few array operations over all tracks, never a loop over track objects.
:class:`RowArrays` gives any such table (the tracks' motion and life, an appearance
strategy's memory) the same ``select`` and ``extend``, so they stay row-aligned.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import numpy as np

from msdoas.boxes import xyah_to_xywh
from msdoas.tracking.settings import TrackerSettings

if TYPE_CHECKING:
    from msdoas.tracking.kalman import KalmanFilter

MIN_COASTED_SIZE = 1.0  # pixels: the smallest width and height a coasted box is reported at


class RowArrays:
    """A dataclass of arrays that share their first axis (one row per track)."""

    def __len__(self) -> int:
        return len(getattr(self, fields(self)[0].name))

    def select(self, keep: np.ndarray):
        """The rows ``keep`` (a mask or indices), as a new table."""
        return type(self)(*(getattr(self, f.name)[keep] for f in fields(self)))

    def extend(self, new):
        """These rows, then ``new``'s (with none yet, the new rows set the widths)."""
        if not len(self):
            return new
        return type(self)(*(np.concatenate([getattr(self, f.name), getattr(new, f.name)])
                            for f in fields(self)))


@dataclass
class TrackState(RowArrays):
    """Every track's motion and life cycle (appearance lives in the appearance strategy)."""

    ids: np.ndarray  # (A,) track ids
    mean: np.ndarray  # (A, 8) Kalman means
    cov: np.ndarray  # (A, 8, 8) Kalman covariances
    streak: np.ndarray  # (A,) consecutive matches up to the last frame
    hits: np.ndarray  # (A,) matches over the track's life
    since_update: np.ndarray  # (A,) frames since the last match
    confirmed: np.ndarray  # (A,) bool: reported
    score: np.ndarray  # (A,) score of the last matched detection
    box: np.ndarray  # (A, 4) x y w h box of the last matched detection

    @classmethod
    def empty(cls) -> "TrackState":
        count = np.zeros(0, np.int64)
        return cls(count, np.zeros((0, 8)), np.zeros((0, 8, 8)), count, count, count,
                   np.zeros(0, bool), np.zeros(0), np.zeros((0, 4)))

    @classmethod
    def born(cls, ids: np.ndarray, mean: np.ndarray, cov: np.ndarray, scores: np.ndarray,
             boxes: np.ndarray, confirmed: bool) -> "TrackState":
        """New tracks after their first match (``confirmed``: reported from now on)."""
        n = len(ids)
        return cls(ids, mean, cov, np.ones(n, np.int64), np.ones(n, np.int64),
                   np.zeros(n, np.int64), np.full(n, confirmed), scores, boxes)

    def record_hits(self, rows: np.ndarray, scores: np.ndarray, boxes: np.ndarray,
                    min_hits: int) -> None:
        """Rows matched this frame to detections with ``scores`` and ``boxes``; confirmed
        once ``min_hits`` matches in a row."""
        self.streak[rows] += 1
        self.hits[rows] += 1
        self.since_update[rows] = 0
        self.score[rows], self.box[rows] = scores, boxes
        self.confirmed[rows] |= self.streak[rows] >= min_hits

    def alive(self, max_age: int) -> np.ndarray:
        """Rows that live on: lost for at most ``max_age`` frames, and tentative ones only
        while matched."""
        return (self.since_update <= max_age) & (self.confirmed | (self.since_update == 0))

    def record_misses(self, rows: np.ndarray) -> None:
        """Rows unmatched this frame."""
        self.since_update[rows] += 1
        self.streak[rows] = 0

    def predict(self, kalman: "KalmanFilter") -> np.ndarray | None:
        """Kalman-predict every track; their projected covariances (None without tracks)."""
        if not len(self):
            return None
        self.mean, self.cov = kalman.predict(self.mean, self.cov)
        return kalman.projected_cov(self.mean, self.cov)

    def reported(self, settings: TrackerSettings, coast: bool = True,
                 frame_size: tuple[int, int] | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(R,) ids, (R, 4) x y w h boxes and (R,) scores of the confirmed tracks matched in
        this frame (their detections' boxes under ``report_box: detection``, else the Kalman
        means) and, if ``coast``, of those lost for up to ``coast_frames`` frames and matched
        at least ``coast_min_hits`` times, at their predictions: the gt goes on through an
        occlusion, and most people come out of it where predicted. With ``frame_size``
        (width, height), a coasted prediction that reaches the left or right side is left out
        unless ``coast_at_border``: such a person has mostly walked out of the view."""
        coasted = ((self.since_update <= settings.coast_frames)
                   & (self.hits >= settings.coast_min_hits)) if coast else False
        shown = np.flatnonzero(self.confirmed & ((self.since_update == 0) | coasted))
        matched = self.since_update[shown] == 0
        boxes = xyah_to_xywh(self.mean[shown])
        if settings.report_box == "detection":
            boxes[matched] = self.box[shown][matched]
        # A prediction whose size the velocities drove under a pixel is no person's box.
        sized = matched | (boxes[:, 2:] >= MIN_COASTED_SIZE).all(axis=1)
        if frame_size is not None and not settings.coast_at_border:
            # A lost track whose prediction reaches a side of the image has mostly left it.
            inside = (boxes[:, 0] >= 1) & (boxes[:, 0] + boxes[:, 2] - 1 <= frame_size[0])
            sized &= matched | inside
        shown, boxes = shown[sized], boxes[sized]
        return self.ids[shown], boxes, self.score[shown]


@dataclass
class CoastingRecord:
    """How the sequence's coasting has gone so far, to coast only where it pays.

    A confirmed track lost for g <= coast_frames frames and then matched again bridged its
    g coasted frames (its person was there); one lost for more than coast_frames frames had
    coast_frames coasted boxes that no match confirmed. The share of bridged frames
    estimates the coasted boxes' precision, mostly from below: 0.63-0.71 on three synthetic
    val/ sequences (whose coasted boxes hit the gt 60-84% of the time), 0.15-0.31 on TUD
    (28-37%), where most people a track loses have left the scene or were never there.
    """

    bridged: int = 0  # coasted frames that a later match within coast_frames confirmed
    failed: int = 0  # confirmed tracks lost for more than coast_frames frames

    def matched(self, state: TrackState, rows: np.ndarray, settings: TrackerSettings
                ) -> None:
        """Tracks ``rows`` of ``state`` are matched now (before their ``since_update``
        is reset): the confirmed ones lost up to ``coast_frames`` frames bridged them."""
        lost = _confirmed_lost(state, rows)
        self.bridged += int(lost[lost <= settings.coast_frames].sum())

    def missed(self, state: TrackState, rows: np.ndarray, settings: TrackerSettings
               ) -> None:
        """Tracks ``rows`` of ``state`` missed now (``since_update`` already counts it):
        the confirmed ones just lost longer than ``coast_frames`` failed."""
        lost = _confirmed_lost(state, rows)
        self.failed += int(np.count_nonzero(lost == settings.coast_frames + 1))

    def pays(self, settings: TrackerSettings) -> bool:
        """Whether lost tracks are coasted now: :meth:`precision` >= coast_min_precision."""
        return self.precision(settings.coast_frames) >= settings.coast_min_precision

    def precision(self, coast_frames: int) -> float:
        """The share of bridged coasted frames, starting from one bridged gap of
        ``coast_frames`` frames (so a sequence starts by coasting)."""
        bridged = self.bridged + coast_frames
        return bridged / max(bridged + coast_frames * self.failed, 1)


def _confirmed_lost(state: TrackState, rows: np.ndarray) -> np.ndarray:
    """Frames without a match of the confirmed tracks among ``rows``."""
    return state.since_update[rows][state.confirmed[rows]]
