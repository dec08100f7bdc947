"""The online tracker: ByteTrack's two-stage association, then re-identification of lost
tracks by appearance, with an appearance strategy.

:meth:`Tracker.update` takes one frame's detections (with their appearance features) and
returns the confirmed tracks. The parts live apart: the Kalman filter
(:mod:`~msdoas.tracking.kalman`), the cost and the assignment
(:mod:`~msdoas.tracking.matching`), the track state (:mod:`~msdoas.tracking.state`) and what
a track looks like (:mod:`~msdoas.tracking.appearance`: motion only, single-shot or
multi-shot DoAS, one object per variant).
"""

from __future__ import annotations

from functools import partial

import numpy as np

from msdoas.boxes import iou, xyah_to_xywh, xywh_to_xyah
from msdoas.tracking.appearance import make_appearance
from msdoas.tracking.calibration import NegativeScale
from msdoas.tracking.kalman import KalmanFilter
from msdoas.tracking.matching import (assign, association_cost, feasible_pairs,
                                      match_by_iou_among, reidentify, settled_pairs)
from msdoas.tracking.settings import TrackerSettings
from msdoas.tracking.state import CoastingRecord, TrackState

NONE = np.zeros(0, np.intp)  # no rows (read only)
NONE.flags.writeable = False



def _check_frame(boxes: np.ndarray, scores: np.ndarray, features: np.ndarray | None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The frame's (N, 4) boxes and (N,) scores as float arrays; refuse a frame the tracker
    cannot take (msdoas.mot.formats.read_det names the file and line)."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    scores = np.asarray(scores, np.float64).reshape(-1)
    if features is not None and features.shape[0] != len(boxes):
        raise ValueError(f"{len(boxes)} boxes but {features.shape[0]} features")
    if (len(scores) == len(boxes) and np.isfinite(scores).all() and np.isfinite(boxes).all()
            and (boxes[:, 2:] > 0).all()):
        return boxes, scores
    bad = ~(np.isfinite(boxes).all(axis=1) & (boxes[:, 2] > 0) & (boxes[:, 3] > 0)
            & np.isfinite(scores))
    raise ValueError(f"detection {int(np.argmax(bad))} of this frame has a box "
                     f"{boxes[np.argmax(bad)].tolist()} / score that is not finite or "
                     "not positive in size (or boxes and scores differ in length); "
                     "msdoas.mot.formats.read_det rejects such lines with their file "
                     "and line")


def first_stage_cost(feasible: np.ndarray, overlap: np.ndarray, high: np.ndarray,
                     settings: TrackerSettings, similarity=None) -> np.ndarray:
    """``w (1 - DoAS) + (1 - w) (1 - IoU)``, or ``1 - IoU`` without appearance
    (``similarity`` None). Pairs no DoAS could change are not scored (DoAS 0): the same
    matches, few LSTM passes."""
    if similarity is None:
        return 1 - overlap
    scored = feasible & ~settled_pairs(feasible, overlap, settings.appearance_weight,
                                       settings.max_cost)
    return association_cost(similarity(scored, high), overlap, settings.appearance_weight)


class Tracker:
    """``update(boxes, scores, features) -> [(track_id, box, score)]`` per frame;
    ``appearance``: a strategy of :mod:`~msdoas.tracking.appearance` or a variant name."""

    def __init__(self, settings: TrackerSettings, appearance="msdoas", head=None,
                 frame_size: tuple[int, int] | None = None) -> None:
        if isinstance(appearance, str):
            appearance = make_appearance(appearance, head, settings.memory, settings.bf16)
        self.settings = settings
        self.appearance = appearance
        self.frame_size = frame_size  # (width, height): coasting stops at the image's sides
        self.scale = (NegativeScale() if settings.appearance_scale == "negatives"
                      and appearance.uses_features else None)
        self.kalman = KalmanFilter()
        self.state = TrackState.empty()
        self.coasting = CoastingRecord()
        self.next_id = 1
        self.on_first_frame = True  # births now may be confirmed at once (ByteTrack)

    def update(self, boxes: np.ndarray, scores: np.ndarray,
               features: np.ndarray | None = None) -> list[tuple[int, np.ndarray, float]]:
        """One frame's detections in, its reported tracks out as (id, x y w h box, score)."""
        ids, shown, shown_scores = self.step(boxes, scores, features)
        return list(zip(ids.tolist(), shown, shown_scores.tolist()))

    def step(self, boxes: np.ndarray, scores: np.ndarray, features: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`update` as arrays: (R,) ids, (R, 4) boxes and (R,) scores. Its numbered
        steps are the tracker's steps as the README and docs cite them ("step 5")."""
        s = self.settings
        boxes, scores = _check_frame(boxes, scores,
                                     features if self.appearance.uses_features else None)
        # 1. Predict every track; project the detections' features once.
        projected_cov = self.state.predict(self.kalman)
        self.appearance.begin_frame(features)
        high = np.flatnonzero(scores >= s.high_score)
        if self.scale is not None:
            self.scale.observe(np.asarray(features, np.float32)[high])
        low = np.flatnonzero((scores >= s.low_score) & (scores < s.high_score))
        measured = xywh_to_xyah(boxes)
        overlaps = iou(xyah_to_xywh(self.state.mean), boxes)  # both stages' IoU in one go
        # 2. First stage: confirmed tracks (lost ones too) against the high-score
        #    detections, by appearance and motion, inside the gate.
        feasible = feasible_pairs(overlaps[:, high], s.min_iou, s.gating and partial(
            self.kalman.gating_pairs, self.state.mean, projected_cov, measured[high]),
            self.state.confirmed)
        cost = first_stage_cost(feasible, overlaps[:, high], high, s,
                                self._similarity if self.appearance.uses_features else None)
        rows, cols, left_tracks, left_high = assign(np.where(feasible, cost, np.inf),
                                                    s.max_cost)
        # 3. Tentative tracks against the high-score detections left, by IoU only: a track
        #    not yet confirmed never takes a confirmed track's detection.
        confirmed = self.state.confirmed[left_tracks]
        new_rows, new_dets, missed, left_high = match_by_iou_among(
            overlaps, left_tracks[~confirmed], high[left_high], s.tentative_iou)
        # 4. Second stage: confirmed tracks left against low-score detections, by IoU only.
        low_rows, low_dets, still_left, _ = match_by_iou_among(
            overlaps, left_tracks[confirmed], low, s.iou_threshold)
        # 5. Re-identification: lost tracks against the high-score detections still left,
        #    by appearance alone, within reid_radius track heights of the prediction.
        reid_rows, reid_dets, still_left, left_high = (reidentify(
            self.state, self._similarity, still_left, left_high, measured,
            s.reid_radius, s.reid_similarity) if s.reid and self.appearance.uses_features
            else (NONE, NONE, still_left, left_high))
        rows = np.concatenate([rows, new_rows, low_rows, reid_rows])
        dets = np.concatenate([high[cols], new_dets, low_dets, reid_dets])
        # 6. Correct the matched tracks; births from unmatched high-score detections.
        if len(rows):
            self._hit(rows, dets, measured, projected_cov, scores, boxes)
        if len(left_high):
            self._births(left_high, measured, scores, boxes)
        # 7. Age the unmatched tracks; end those lost too long (or tentative and missed).
        self._age_and_prune(np.concatenate([still_left, missed]))
        # 8. Report the tracks matched now and, while coasting pays, the lost ones coasted.
        self.on_first_frame = False
        return self.state.reported(s, self.coasting.pays(s), self.frame_size)

    def _similarity(self, feasible: np.ndarray, high: np.ndarray) -> np.ndarray:
        """The strategy's DoAS of the ``feasible`` pairs (no other entry is read), on the
        sequence's own scale where ``appearance_scale`` says so
        (msdoas.tracking.calibration)."""
        similarity = self.appearance.similarity(feasible, high)
        if self.scale is not None:
            similarity[feasible] = self.scale.apply(similarity[feasible])
        return similarity

    def _hit(self, rows: np.ndarray, dets: np.ndarray, measured: np.ndarray,
             projected_cov: np.ndarray, scores: np.ndarray, boxes: np.ndarray) -> None:
        """Kalman-correct tracks ``rows`` with detections ``dets``; remember their looks."""
        state = self.state
        self.coasting.matched(state, rows, self.settings)
        state.mean[rows], state.cov[rows] = self.kalman.update(
            state.mean[rows], state.cov[rows], measured[dets], projected_cov[rows])
        self.appearance.remember(rows, dets)
        state.record_hits(rows, scores[dets], boxes[dets], self.settings.min_hits)

    def _births(self, dets: np.ndarray, measured: np.ndarray, scores: np.ndarray,
                boxes: np.ndarray) -> None:
        """New tracks at ``dets``, confirmed at once if ``min_hits <= 1`` or on the first
        frame under ``confirm_first_frame`` (ByteTrack: nothing explains a detection away)."""
        mean, cov = self.kalman.initiate(measured[dets])
        ids = np.arange(self.next_id, self.next_id + len(dets))
        self.next_id += len(dets)
        first = self.settings.confirm_first_frame and self.on_first_frame
        confirmed = self.settings.min_hits <= 1 or first
        self.state = self.state.extend(TrackState.born(ids, mean, cov, scores[dets],
                                                       boxes[dets], confirmed))
        self.appearance.born(dets)

    def _age_and_prune(self, missed: np.ndarray) -> None:
        """Age the ``missed`` rows (births append after them); end lost and tentative ones."""
        state = self.state
        state.record_misses(missed)
        self.coasting.missed(state, missed, self.settings)
        keep = state.alive(self.settings.max_age)
        if not keep.all():
            self.state = state.select(keep)
            self.appearance.keep(keep)
