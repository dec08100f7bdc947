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

from dataclasses import dataclass

import numpy as np

from msdoas.boxes import iou, xyah_to_xywh, xywh_to_xyah
from msdoas.config import StageSettings
from msdoas.tracking.appearance import make_appearance
from msdoas.tracking.kalman import CHI2_95_4DOF, KalmanFilter
from msdoas.tracking.matching import (assign, association_cost, match_by_iou,
                                      reid_candidates, settled_pairs)
from msdoas.tracking.state import TrackState


@dataclass(frozen=True)
class TrackerSettings(StageSettings):
    """One tracking job's settings: the ``tracker`` section with the thresholds of the
    sequence's detector resolved, and T (``tracklets.T``, the features a track keeps)."""

    high_score: float = 0.5
    low_score: float = 0.1
    appearance_weight: float = 0.6
    max_cost: float = 0.7
    min_iou: float = 0.1
    iou_threshold: float = 0.5
    min_hits: int = 3
    tentative_iou: float = 0.3
    max_age: int = 30
    gating: bool = True
    report_box: str = "detection"
    coast_frames: int = 5
    reid: bool = True
    reid_similarity: float = 0.9
    reid_radius: float = 2.0
    bf16: str | bool = "auto"
    memory: int = 15

    def __post_init__(self) -> None:
        if self.report_box not in REPORT_BOXES:
            raise ValueError(f"report_box must be one of {REPORT_BOXES}, not "
                             f"{self.report_box!r}")


#: what a matched track reports: its matched detection's box, or the Kalman-corrected box
#: (which lags a detection it was matched to at a low IoU: half of the FP on validation)
REPORT_BOXES = ("detection", "kalman")
MIN_COASTED_SIZE = 1.0  # pixels: the smallest width and height a coasted box is reported at



def _check_frame(boxes: np.ndarray, scores: np.ndarray, features: np.ndarray | None) -> None:
    """Refuse a frame the tracker cannot take (mot.read_det names the file and line)."""
    if features is not None and features.shape[0] != len(boxes):
        raise ValueError(f"{len(boxes)} boxes but {features.shape[0]} features")
    if (len(scores) == len(boxes) and np.isfinite(scores).all() and np.isfinite(boxes).all()
            and (boxes[:, 2:] > 0).all()):
        return
    bad = ~(np.isfinite(boxes).all(axis=1) & (boxes[:, 2] > 0) & (boxes[:, 3] > 0)
            & np.isfinite(scores))
    raise ValueError(f"detection {int(np.argmax(bad))} of this frame has a box "
                     f"{boxes[np.argmax(bad)].tolist()} / score that is not finite or "
                     "not positive in size (or boxes and scores differ in length); "
                     "mot.read_det rejects such lines with their file and line")


class Tracker:
    """``update(boxes, scores, features) -> [(track_id, box, score)]`` per frame;
    ``appearance``: a strategy of :mod:`~msdoas.tracking.appearance` or a variant name."""

    def __init__(self, settings: TrackerSettings, appearance="msdoas", head=None) -> None:
        if isinstance(appearance, str):
            appearance = make_appearance(appearance, head, settings.memory, settings.bf16)
        self.settings = settings
        self.appearance = appearance
        self.kalman = KalmanFilter()
        self.state = TrackState.empty()
        self.next_id = 1

    def update(self, boxes: np.ndarray, scores: np.ndarray,
               features: np.ndarray | None = None) -> list[tuple[int, np.ndarray, float]]:
        """One frame's detections in, its reported tracks out as (id, x y w h box, score)."""
        ids, shown, shown_scores = self.step(boxes, scores, features)
        return list(zip(ids.tolist(), shown, shown_scores.tolist()))

    def step(self, boxes: np.ndarray, scores: np.ndarray, features: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`update` as arrays: (R,) ids, (R, 4) boxes and (R,) scores."""
        s = self.settings
        boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
        scores = np.asarray(scores, np.float64).reshape(-1)
        _check_frame(boxes, scores, features if self.appearance.uses_features else None)
        # 1. Predict every track; project the detections' features once.
        projected_cov = self._predict()
        self.appearance.begin_frame(features)
        high = np.flatnonzero(scores >= s.high_score)
        low = np.flatnonzero((scores >= s.low_score) & (scores < s.high_score))
        measured = xywh_to_xyah(boxes)
        overlaps = iou(xyah_to_xywh(self.state.mean), boxes)  # both stages' IoU in one go
        # 2. First stage: confirmed tracks (lost ones too) against the high-score
        #    detections, by appearance and motion, inside the gate.
        feasible = self._feasible(overlaps[:, high], measured[high], projected_cov)
        feasible[~self.state.confirmed] = False
        cost = self._first_stage_cost(feasible, overlaps[:, high], high)
        rows, cols, left_tracks, left_high = assign(np.where(feasible, cost, np.inf),
                                                    s.max_cost)
        # 3. Tentative tracks against the high-score detections left, by IoU only: a track
        #    not yet confirmed never takes a confirmed track's detection.
        new_rows, new_dets, left_tracks, missed, left_high = self._tentative_stage(
            overlaps, left_tracks, high[left_high])
        # 4. Second stage: confirmed tracks left against low-score detections, by IoU only.
        low_rows, low_dets, still_left = self._second_stage(overlaps, left_tracks, low)
        # 5. Re-identification: lost tracks against the high-score detections still left,
        #    by appearance alone, within reid_radius track heights of the prediction.
        reid_rows, reid_dets, still_left, left_high = self._reidentify(
            still_left, left_high, measured)
        rows = np.concatenate([rows, new_rows, low_rows, reid_rows])
        dets = np.concatenate([high[cols], new_dets, low_dets, reid_dets])
        # 6. Correct the matched tracks; births from unmatched high-score detections.
        if len(rows):
            self._hit(rows, dets, measured, projected_cov, scores, boxes)
        if len(left_high):
            self._births(left_high, measured, scores, boxes)
        # 7. Age the unmatched tracks; end those lost too long (or tentative and missed).
        self._age_and_prune(np.concatenate([still_left, missed]))
        # 8. Report the confirmed tracks matched now, and those lost for up to coast_frames
        #    at their predicted boxes.
        return self._reported()

    def _tentative_stage(self, overlaps: np.ndarray, tracks: np.ndarray,
                         candidates: np.ndarray) -> tuple[np.ndarray, ...]:
        """Step 3 (as BoT-SORT's unconfirmed stage): the tentative ``tracks`` matched to the
        detections ``candidates`` with IoU >= ``tentative_iou``. Returns their rows, their
        detections, the confirmed tracks left, the tentative ones missed and the
        candidates left."""
        confirmed = self.state.confirmed[tracks]
        tentative, none = tracks[~confirmed], np.zeros(0, np.intp)
        if not (len(tentative) and len(candidates)):
            return none, none, tracks[confirmed], tentative, candidates
        rows, cols, left, _ = match_by_iou(overlaps[tentative][:, candidates],
                                           self.settings.tentative_iou)
        return (tentative[rows], candidates[cols], tracks[confirmed], tentative[left],
                np.delete(candidates, cols))

    def _reported(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Step 8. A lost track is reported at its prediction for ``coast_frames``: the gt
        goes on through an occlusion, and most people come out of it where predicted."""
        s, state = self.settings, self.state
        shown = np.flatnonzero(state.confirmed & (state.since_update <= s.coast_frames))
        matched = state.since_update[shown] == 0
        boxes = xyah_to_xywh(state.mean[shown])
        if s.report_box == "detection":
            boxes[matched] = state.box[shown][matched]
        # A prediction whose size the velocities drove under a pixel is no person's box.
        sized = matched | (boxes[:, 2:] >= MIN_COASTED_SIZE).all(axis=1)
        shown, boxes = shown[sized], boxes[sized]
        return state.ids[shown], boxes, state.score[shown]

    def _predict(self) -> np.ndarray | None:
        """Kalman-predict every track; returns their projected covariances (or None)."""
        if not len(self.state):
            return None
        s = self.state
        s.mean, s.cov = self.kalman.predict(s.mean, s.cov)
        return self.kalman.projected_cov(s.mean, s.cov)

    def _feasible(self, overlap: np.ndarray, measured: np.ndarray,
                  projected_cov: np.ndarray | None) -> np.ndarray:
        """(A, N) pairs with IoU >= min_iou, inside the Kalman chi-square gate if gating."""
        feasible = overlap >= self.settings.min_iou
        if self.settings.gating and feasible.any():
            rows, cols = np.nonzero(feasible)
            inside = self.kalman.gating_pairs(self.state.mean, projected_cov, measured, rows,
                                              cols) <= CHI2_95_4DOF
            feasible[rows[~inside], cols[~inside]] = False
        return feasible

    def _first_stage_cost(self, feasible: np.ndarray, overlap: np.ndarray, high: np.ndarray
                          ) -> np.ndarray:
        """``w (1 - DoAS) + (1 - w) (1 - IoU)``, or ``1 - IoU`` without appearance. Pairs
        no DoAS could change are not scored (DoAS 0): the same matches, few LSTM passes."""
        s = self.settings
        if not self.appearance.uses_features:
            return 1 - overlap
        scored = feasible & ~settled_pairs(feasible, overlap, s.appearance_weight, s.max_cost)
        similarity = self.appearance.similarity(scored, high)
        return association_cost(similarity, overlap, s.appearance_weight)

    def _second_stage(self, overlaps: np.ndarray, left_tracks: np.ndarray, low: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Matched track rows, their low-score detections, and the tracks still left."""
        if not (len(left_tracks) and len(low)):
            return np.zeros(0, np.intp), np.zeros(0, np.intp), left_tracks
        rows, cols, left, _ = match_by_iou(overlaps[left_tracks][:, low],
                                           self.settings.iou_threshold)
        return left_tracks[rows], low[cols], left_tracks[left]

    def _reidentify(self, tracks: np.ndarray, candidates: np.ndarray, measured: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step 5: confirmed tracks among ``tracks`` that missed a frame or more, matched
        to the detections ``candidates`` whose DoAS reaches ``reid_similarity`` (most alike
        first), where the Kalman gate no longer covers them. Returns the matched rows, their
        detections, the tracks and candidates still left."""
        s, state = self.settings, self.state
        none = np.zeros(0, np.intp)
        if not (s.reid and self.appearance.uses_features and len(tracks) and len(candidates)):
            return none, none, tracks, candidates
        lost = tracks[state.confirmed[tracks] & (state.since_update[tracks] >= 1)]
        near = reid_candidates(state.mean[lost, :4], measured[candidates], s.reid_radius)
        if not near.any():
            return none, none, tracks, candidates
        feasible = np.zeros((len(state), len(candidates)), bool)
        feasible[lost] = near
        similarity = self.appearance.similarity(feasible, candidates)[lost]
        alike = near & (similarity >= s.reid_similarity)
        rows, cols, _, _ = assign(np.where(alike, 1 - similarity, np.inf), 1.0)
        matched = lost[rows]
        return (matched, candidates[cols], tracks[~np.isin(tracks, matched)],
                np.delete(candidates, cols))

    def _hit(self, rows: np.ndarray, dets: np.ndarray, measured: np.ndarray,
             projected_cov: np.ndarray, scores: np.ndarray, boxes: np.ndarray) -> None:
        """Kalman-correct tracks ``rows`` with detections ``dets``; remember their looks."""
        state = self.state
        state.mean[rows], state.cov[rows] = self.kalman.update(
            state.mean[rows], state.cov[rows], measured[dets], projected_cov[rows])
        self.appearance.remember(rows, dets)
        state.streak[rows] += 1
        state.since_update[rows] = 0
        state.score[rows] = scores[dets]
        state.box[rows] = boxes[dets]
        state.confirmed[rows] |= state.streak[rows] >= self.settings.min_hits

    def _births(self, dets: np.ndarray, measured: np.ndarray, scores: np.ndarray,
                boxes: np.ndarray) -> None:
        """New tentative tracks at detections ``dets``."""
        mean, cov = self.kalman.initiate(measured[dets])
        ids = np.arange(self.next_id, self.next_id + len(dets))
        self.next_id += len(dets)
        self.state = self.state.extend(TrackState.born(ids, mean, cov, scores[dets], boxes[dets],
                                                       self.settings.min_hits <= 1))
        self.appearance.born(dets)

    def _age_and_prune(self, missed: np.ndarray) -> None:
        """Age the ``missed`` rows (births append after them); end lost and tentative ones."""
        state = self.state
        state.since_update[missed] += 1
        state.streak[missed] = 0
        keep = (state.since_update <= self.settings.max_age) & (
            state.confirmed | (state.since_update == 0))
        if not keep.all():
            self.state = state.select(keep)
            self.appearance.keep(keep)
