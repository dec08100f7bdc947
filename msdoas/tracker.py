"""Online tracking-by-detection whose association uses MS-DoAS with motion cues (Sec. 6.3).

Kept apart as in ByteTrack: :class:`KalmanFilter` (constant velocity on centre, aspect and
height), the association (:func:`associate`, scipy's ``linear_sum_assignment``) and the
track state (:class:`Track`). :meth:`Tracker.update` takes one frame's detections with their
appearance features and returns the confirmed tracks.

Per frame:

1. Predict every track with its Kalman filter.
2. First stage: tracks against detections with ``score >= high_score``. The cost is
   ``appearance_weight * (1 - A) + (1 - appearance_weight) * (1 - IoU)``, where A is the
   MS-DoAS of the track's last T features (LSTM over each track once per frame, all pairs in
   one call) and the detection's feature. Tracks with fewer than T observations use the
   single-shot DoAS against their most recent feature (the paper's hint for young tracks).
   Pairs outside the Kalman gate (squared Mahalanobis distance of the box above the chi-square
   95% quantile, 4 dof) or with IoU below ``min_iou`` are forbidden; a match needs
   ``cost <= max_cost``.
3. Second stage: tracks left over against the low-score detections
   (``low_score <= score < high_score``) by IoU alone (``iou_threshold``), as ByteTrack does.
4. Unmatched high-score detections start tentative tracks; a track is confirmed after
   ``min_hits`` consecutive matches and removed after ``max_age`` frames without one.

Variants under the same loop: ``msdoas`` (default), ``ssdoas`` (single-shot appearance
against the most recent feature, for every track) and ``motion`` (no appearance: IoU only).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from msdoas.config import settings_from_section
from msdoas.embedding import single_shot_doas
from msdoas.metrics import iou
from msdoas.modelio import fast_float_mode

CHI2_95_4DOF = 9.4877
VARIANTS = ("msdoas", "ssdoas", "motion")


# --------------------------------------------------------------------------- Kalman filter


class KalmanFilter:
    """Constant-velocity filter on (cx, cy, a, h) and their velocities (as in SORT/ByteTrack).

    Noise scales with the box height, so small and large people are treated alike.
    """

    std_position = 1.0 / 20
    std_velocity = 1.0 / 160

    def __init__(self) -> None:
        self.motion = np.eye(8)
        self.motion[:4, 4:] = np.eye(4)
        self.observe = np.eye(4, 8)

    def initiate(self, measurement: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean = np.r_[measurement, np.zeros(4)]
        h = measurement[3]
        std = [2 * self.std_position * h, 2 * self.std_position * h, 1e-2,
               2 * self.std_position * h, 10 * self.std_velocity * h,
               10 * self.std_velocity * h, 1e-5, 10 * self.std_velocity * h]
        return mean, np.diag(np.square(std))

    def predict(self, mean: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h = mean[3]
        std = [self.std_position * h, self.std_position * h, 1e-2, self.std_position * h,
               self.std_velocity * h, self.std_velocity * h, 1e-5, self.std_velocity * h]
        mean = self.motion @ mean
        cov = self.motion @ cov @ self.motion.T + np.diag(np.square(std))
        return mean, cov

    def project(self, mean: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h = mean[3]
        std = [self.std_position * h, self.std_position * h, 1e-1, self.std_position * h]
        return self.observe @ mean, self.observe @ cov @ self.observe.T + np.diag(np.square(std))

    def update(self, mean: np.ndarray, cov: np.ndarray, measurement: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        projected, projected_cov = self.project(mean, cov)
        gain = np.linalg.solve(projected_cov, (cov @ self.observe.T).T).T
        mean = mean + gain @ (measurement - projected)
        cov = cov - gain @ projected_cov @ gain.T
        return mean, cov

    def gating_matrix(self, means: np.ndarray, covs: np.ndarray,
                      measurements: np.ndarray) -> np.ndarray:
        """(A, N) squared Mahalanobis distances of N (cx, cy, a, h) boxes to A tracks.

        Batched over tracks (one NumPy solve per frame, not one per track).
        """
        h = means[:, 3]
        std = np.stack([self.std_position * h, self.std_position * h, np.full_like(h, 1e-1),
                        self.std_position * h], axis=1)
        projected = means[:, :4]
        projected_cov = covs[:, :4, :4] + np.einsum("ai,ij->aij", np.square(std), np.eye(4))
        d = measurements[None, :, :] - projected[:, None, :]  # (A, N, 4)
        solved = np.linalg.solve(projected_cov, np.transpose(d, (0, 2, 1)))  # (A, 4, N)
        return np.einsum("ani,ain->an", d, solved)


def xywh_to_xyah(boxes: np.ndarray) -> np.ndarray:
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    return np.c_[boxes[:, 0] + boxes[:, 2] / 2, boxes[:, 1] + boxes[:, 3] / 2,
                 boxes[:, 2] / boxes[:, 3], boxes[:, 3]]


def xyah_to_xywh(state: np.ndarray) -> np.ndarray:
    cx, cy, a, h = state[:4]
    w = a * h
    return np.array([cx - w / 2, cy - h / 2, w, h])


# --------------------------------------------------------------------------- tracks


@dataclass
class Track:
    """One agent: its Kalman state and the features of its last T observations."""

    track_id: int
    mean: np.ndarray
    cov: np.ndarray
    memory: int
    features: deque = field(default_factory=deque)  # most recent first
    hits: int = 1
    streak: int = 1
    since_update: int = 0
    confirmed: bool = False
    score: float = 1.0

    @property
    def box(self) -> np.ndarray:
        return xyah_to_xywh(self.mean)

    def remember(self, feature: np.ndarray | None) -> None:
        if feature is not None:
            self.features.appendleft(feature)
            while len(self.features) > self.memory:
                self.features.pop()


@dataclass(frozen=True)
class TrackerSettings:
    """The ``tracker`` section of config.yaml."""

    high_score: float = 0.5
    low_score: float = 0.1
    appearance_weight: float = 0.6
    max_cost: float = 0.7
    min_iou: float = 0.1
    iou_threshold: float = 0.5
    min_hits: int = 3
    max_age: int = 30
    gating: bool = True

    @classmethod
    def from_config(cls, section: dict[str, Any]) -> "TrackerSettings":
        return settings_from_section(cls, section, strict=False)


def associate(cost: np.ndarray, max_cost: float) -> tuple[list[tuple[int, int]], list[int],
                                                          list[int]]:
    """Minimum-cost one-to-one matches with ``cost <= max_cost`` (inf = forbidden)."""
    n_rows, n_cols = cost.shape
    if n_rows == 0 or n_cols == 0:
        return [], list(range(n_rows)), list(range(n_cols))
    bounded = np.where(np.isfinite(cost), cost, 1e6)
    rows, cols = linear_sum_assignment(bounded)
    matches = [(r, c) for r, c in zip(rows, cols) if bounded[r, c] <= max_cost]
    matched_rows = {r for r, _ in matches}
    matched_cols = {c for _, c in matches}
    return (matches, [r for r in range(n_rows) if r not in matched_rows],
            [c for c in range(n_cols) if c not in matched_cols])


class Tracker:
    """``update(frame, boxes, scores, features) -> [(track_id, box, score)]`` per frame."""

    def __init__(self, settings: TrackerSettings, variant: str = "msdoas", head=None,
                 memory: int = 15) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"tracker variant must be one of {VARIANTS}, not {variant!r}")
        if variant == "msdoas" and head is None:
            raise ValueError("the msdoas variant needs a trained MS-DoAS head")
        self.settings = settings
        self.variant = variant
        self.head = head
        self.memory = memory
        self.kalman = KalmanFilter()
        self.tracks: list[Track] = []
        self.next_id = 1
        if head is not None:
            fast_float_mode()

    # ---------------------------------------------------------------- appearance
    def appearance(self, tracks: list[Track], features: np.ndarray) -> np.ndarray:
        """(len(tracks), n) DoAS of each track against each detection feature."""
        n = len(features)
        similarity = np.zeros((len(tracks), n))
        if not tracks or n == 0:
            return similarity
        latest = np.stack([t.features[0] for t in tracks])
        similarity[:] = single_shot_doas(latest[:, None, :], features[None, :, :])
        if self.variant == "msdoas":
            mature = [k for k, t in enumerate(tracks) if len(t.features) >= self.memory]
            if mature:
                history = torch.from_numpy(np.stack([np.stack(tracks[k].features)
                                                     for k in mature]))
                with torch.no_grad():
                    agents = self.head.encode_agents(history)  # once per track and frame
                    doas = self.head.doas_matrix(torch.from_numpy(features), agents).numpy()
                similarity[mature] = doas
        return similarity

    # ---------------------------------------------------------------- loop
    def update(self, boxes: np.ndarray, scores: np.ndarray,
               features: np.ndarray | None = None) -> list[tuple[int, np.ndarray, float]]:
        s = self.settings
        boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
        scores = np.asarray(scores, np.float64).reshape(-1)
        if features is None:
            features = np.zeros((len(boxes), 1), np.float32)
        for track in self.tracks:
            track.mean, track.cov = self.kalman.predict(track.mean, track.cov)
        high = np.flatnonzero(scores >= s.high_score)
        low = np.flatnonzero((scores >= s.low_score) & (scores < s.high_score))

        tracks = self.tracks
        track_boxes = np.stack([t.box for t in tracks]) if tracks else np.zeros((0, 4))
        overlap = iou(track_boxes, boxes[high])
        if self.variant == "motion":
            cost = 1 - overlap
        else:
            similarity = self.appearance(tracks, features[high])
            w = s.appearance_weight
            cost = w * (1 - similarity) + (1 - w) * (1 - overlap)
        cost = np.where(overlap >= s.min_iou, cost, np.inf)
        if s.gating and len(high) and tracks:
            gate = self.kalman.gating_matrix(np.stack([t.mean for t in tracks]),
                                             np.stack([t.cov for t in tracks]),
                                             xywh_to_xyah(boxes[high]))
            cost[gate > CHI2_95_4DOF] = np.inf
        matches, left_tracks, left_high = associate(cost, s.max_cost)
        for k, j in matches:
            self._hit(tracks[k], boxes[high[j]], scores[high[j]], features[high[j]])

        # Second stage: leftover tracks against low-score detections, by IoU only.
        rest = [tracks[k] for k in left_tracks]
        rest_boxes = np.stack([t.box for t in rest]) if rest else np.zeros((0, 4))
        low_overlap = iou(rest_boxes, boxes[low])
        low_cost = np.where(low_overlap >= s.iou_threshold, 1 - low_overlap, np.inf)
        low_matches, still_left, _ = associate(low_cost, 1 - s.iou_threshold)
        for k, j in low_matches:
            self._hit(rest[k], boxes[low[j]], scores[low[j]], features[low[j]])
        for k in still_left:
            rest[k].since_update += 1
            rest[k].streak = 0

        for j in left_high:
            self._birth(boxes[high[j]], scores[high[j]], features[high[j]])
        self.tracks = [t for t in self.tracks
                       if t.since_update <= s.max_age and (t.confirmed or t.since_update == 0)]
        return [(t.track_id, t.box, t.score) for t in self.tracks
                if t.confirmed and t.since_update == 0]

    def _hit(self, track: Track, box: np.ndarray, score: float, feature: np.ndarray) -> None:
        track.mean, track.cov = self.kalman.update(track.mean, track.cov,
                                                   xywh_to_xyah(box)[0])
        track.remember(feature if self.variant != "motion" else None)
        track.hits += 1
        track.streak += 1
        track.since_update = 0
        track.score = float(score)
        if track.streak >= self.settings.min_hits:
            track.confirmed = True

    def _birth(self, box: np.ndarray, score: float, feature: np.ndarray) -> None:
        mean, cov = self.kalman.initiate(xywh_to_xyah(box)[0])
        track = Track(track_id=self.next_id, mean=mean, cov=cov, memory=self.memory,
                      score=float(score), confirmed=self.settings.min_hits <= 1)
        track.remember(feature if self.variant != "motion" else None)
        self.next_id += 1
        self.tracks.append(track)


# --------------------------------------------------------------------------- sequences


def score_thresholds(section: dict[str, Any], detector: str | None) -> dict[str, float]:
    """The [low, high] detection-score thresholds of a detector (DPM scores are margins)."""
    table = section.get("detector_scores", {})
    low, high = table.get(detector or "default", table.get("default", [0.1, 0.5]))
    return {"low_score": float(low), "high_score": float(high)}


def track_sequence(tracker: Tracker, det, features: np.ndarray | None, n_frames: int,
                   progress: bool = False, desc: str = "track"):
    """Run ``tracker`` frame by frame; returns MOT results (frame, id, x, y, w, h, score)."""
    import pandas as pd
    from tqdm import tqdm

    boxes = det[["x", "y", "w", "h"]].to_numpy(np.float64)
    scores = det["score"].to_numpy(np.float64)
    by_frame = det.groupby("frame").indices
    rows = []
    for frame in tqdm(range(1, n_frames + 1), desc=desc, unit="frame", disable=not progress,
                      mininterval=2.0):
        take = by_frame.get(frame, np.zeros(0, np.int64))
        out = tracker.update(boxes[take], scores[take],
                             None if features is None else features[take])
        rows += [(frame, tid, *box, score) for tid, box, score in out]
    return pd.DataFrame(rows, columns=["frame", "id", "x", "y", "w", "h", "score"]).astype(
        {"frame": np.int32, "id": np.int32})
