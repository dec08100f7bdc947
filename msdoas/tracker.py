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

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from msdoas.config import settings_from_section
from msdoas.doas import single_shot_doas_matrix
from msdoas.metrics import iou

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

    def predict(self, means: np.ndarray, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predict (A, 8) means and (A, 8, 8) covariances of A tracks in one batched step
        (or one (8,) mean and (8, 8) covariance)."""
        if means.ndim == 1:
            mean, cov = self.predict(means[None], covs[None])
            return mean[0], cov[0]
        h = means[:, 3]
        std = np.stack([self.std_position * h, self.std_position * h, np.full_like(h, 1e-2),
                        self.std_position * h, self.std_velocity * h, self.std_velocity * h,
                        np.full_like(h, 1e-5), self.std_velocity * h], axis=1)
        means = means @ self.motion.T
        covs = self.motion @ covs @ self.motion.T
        covs[:, np.arange(8), np.arange(8)] += np.square(std)
        return means, covs

    def project(self, mean: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One track's predicted measurement (cx, cy, a, h) and its covariance."""
        return mean[:4], self._projected_cov(mean[None], cov[None])[0]

    def _projected_cov(self, means: np.ndarray, covs: np.ndarray) -> np.ndarray:
        h = means[:, 3]
        std = np.stack([self.std_position * h, self.std_position * h, np.full_like(h, 1e-1),
                        self.std_position * h], axis=1)
        projected_cov = covs[:, :4, :4].copy()
        projected_cov[:, np.arange(4), np.arange(4)] += np.square(std)
        return projected_cov

    def update(self, means: np.ndarray, covs: np.ndarray, measurements: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """Correct M tracks with their (M, 4) matched (cx, cy, a, h) boxes, batched."""
        if means.ndim == 1:
            mean, cov = self.update(means[None], covs[None], measurements[None])
            return mean[0], cov[0]
        projected_cov = self._projected_cov(means, covs)
        cross = covs[:, :, :4]  # cov @ H.T with H = [I 0]
        gain = np.transpose(np.linalg.solve(projected_cov, np.transpose(cross, (0, 2, 1))),
                            (0, 2, 1))  # (M, 8, 4)
        innovation = measurements - means[:, :4]
        means = means + np.einsum("mij,mj->mi", gain, innovation)
        covs = covs - gain @ projected_cov @ np.transpose(gain, (0, 2, 1))
        return means, covs

    def gating_matrix(self, means: np.ndarray, covs: np.ndarray,
                      measurements: np.ndarray) -> np.ndarray:
        """(A, N) squared Mahalanobis distances of N (cx, cy, a, h) boxes to A tracks.

        Batched over tracks (one NumPy solve per frame, not one per track).
        """
        projected = means[:, :4]
        projected_cov = self._projected_cov(means, covs)
        d = measurements[None, :, :] - projected[:, None, :]  # (A, N, 4)
        solved = np.linalg.solve(projected_cov, np.transpose(d, (0, 2, 1)))  # (A, 4, N)
        return np.einsum("ani,ain->an", d, solved)


def xywh_to_xyah(boxes: np.ndarray) -> np.ndarray:
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    x, y, w, h = boxes.T
    return np.stack([x + w / 2, y + h / 2, w / h, h], axis=1)


def xyah_to_xywh(states: np.ndarray) -> np.ndarray:
    """(..., >=4) Kalman states -> (..., 4) x, y, w, h boxes."""
    cx, cy, a, h = (states[..., k] for k in range(4))
    w = a * h
    return np.stack([cx - w / 2, cy - h / 2, w, h], axis=-1)


# --------------------------------------------------------------------------- tracks


@dataclass
class Track:
    """One agent: its Kalman state, its latest feature and its last T encoded observations.

    ``history`` holds the head's projections of the last ``memory`` features, most recent
    first, in a fixed (memory, H) array shifted on each hit: the LSTM input of all tracks
    is then one ``np.stack`` per frame, and no feature is projected twice.
    """

    track_id: int
    mean: np.ndarray
    cov: np.ndarray
    memory: int
    latest: np.ndarray | None = None
    history: np.ndarray | None = None
    observed: int = 0
    hits: int = 1
    streak: int = 1
    since_update: int = 0
    confirmed: bool = False
    score: float = 1.0

    @property
    def mature(self) -> bool:
        """Has T observations: the multi-shot DoAS applies (else the single-shot one)."""
        return self.observed >= self.memory

    def remember(self, feature: np.ndarray | None, encoded: np.ndarray | None) -> None:
        if feature is None:
            return
        self.latest = feature
        self.observed += 1
        if encoded is not None:
            if self.history is None:
                self.history = np.zeros((self.memory, len(encoded)), np.float32)
            self.history[1:] = self.history[:-1]
            self.history[0] = encoded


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
    bf16: str | bool = "auto"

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
        self.encoder = head
        if head is not None:  # torch only for the MS-DoAS head: the others start faster
            import copy

            import torch

            from msdoas.modelio import fast_float_mode, use_bf16
            fast_float_mode()
            if use_bf16(settings.bf16, torch.device("cpu")):
                # The LSTM over every track is most of a frame's work; in bf16 it runs
                # 2.5x faster (AMX). The contrast layer stays fp32.
                self.encoder = copy.deepcopy(head).to(torch.bfloat16)

    # ---------------------------------------------------------------- appearance
    def encode(self, features: np.ndarray) -> np.ndarray | None:
        """The head's projection of each detection feature (once per detection)."""
        if self.variant != "msdoas" or len(features) == 0:
            return None
        import torch
        with torch.inference_mode():
            return self.head.project(torch.from_numpy(features)).numpy()

    def appearance(self, tracks: list[Track], features: np.ndarray,
                   encoded: np.ndarray | None, feasible: np.ndarray | None = None
                   ) -> np.ndarray:
        """(len(tracks), n) DoAS of each track against each detection feature.

        With a ``feasible`` mask (pairs inside the gate), only those pairs are scored and
        only tracks with one are encoded: the others cost infinity whatever they look like.
        """
        n = len(features)
        similarity = np.zeros((len(tracks), n))
        if not tracks or n == 0:
            return similarity
        needed = feasible.any(axis=1) if feasible is not None else np.ones(len(tracks), bool)
        mature = needed & np.array([self.variant == "msdoas" and t.mature for t in tracks])
        young = np.flatnonzero(needed & ~mature)
        if len(young):
            latest = np.stack([tracks[k].latest for k in young])
            similarity[young] = single_shot_doas_matrix(latest, features)
        if mature.any():
            import torch
            rows = np.flatnonzero(mature)
            # Pad the batch to a multiple of 8 tracks: oneDNN builds a kernel per shape, and
            # a new one for each track count would cost more than the padding rows.
            padded = np.zeros((-(-len(rows) // 8) * 8, *tracks[rows[0]].history.shape),
                              np.float32)
            padded[:len(rows)] = np.stack([tracks[k].history for k in rows])
            with torch.inference_mode():
                history = torch.from_numpy(padded).to(next(self.encoder.parameters()).dtype)
                agents = self.encoder.encode_projected(history)[:len(rows)].float()
                p = torch.from_numpy(encoded)
                if feasible is None:
                    similarity[rows] = self.head.doas_matrix_projected(p, agents).numpy()
                else:
                    pair_rows, pair_cols = np.nonzero(feasible[rows])
                    similarity[rows[pair_rows], pair_cols] = self.head.doas_projected(
                        p[pair_cols], agents[pair_rows]).numpy()
        return similarity

    # ---------------------------------------------------------------- loop
    def update(self, boxes: np.ndarray, scores: np.ndarray,
               features: np.ndarray | None = None) -> list[tuple[int, np.ndarray, float]]:
        s = self.settings
        boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
        scores = np.asarray(scores, np.float64).reshape(-1)
        bad = ~(np.isfinite(boxes).all(axis=1) & (boxes[:, 2] > 0) & (boxes[:, 3] > 0)
                & np.isfinite(scores))
        if bad.any() or len(scores) != len(boxes):
            raise ValueError(f"detection {int(np.argmax(bad))} of this frame has a box "
                             f"{boxes[np.argmax(bad)].tolist()} / score that is not finite or "
                             "not positive in size (or boxes and scores differ in length); "
                             "mot.read_det rejects such lines with their file and line")
        appearance = self.variant != "motion" and features is not None
        if appearance and features.shape[0] != len(boxes):
            raise ValueError(f"{len(boxes)} boxes but {features.shape[0]} features")
        if not appearance:
            features = np.zeros((len(boxes), 0), np.float32)
        features = np.ascontiguousarray(features, np.float32)
        tracks = self.tracks
        if tracks:
            means, covs = self.kalman.predict(np.stack([t.mean for t in tracks]),
                                              np.stack([t.cov for t in tracks]))
            for k, track in enumerate(tracks):
                track.mean, track.cov = means[k], covs[k]
        else:
            means, covs = np.zeros((0, 8)), np.zeros((0, 8, 8))
        high = np.flatnonzero(scores >= s.high_score)
        low = np.flatnonzero((scores >= s.low_score) & (scores < s.high_score))
        encoded = self.encode(features) if appearance else None

        track_boxes = xyah_to_xywh(means)
        overlap = iou(track_boxes, boxes[high])
        feasible = overlap >= s.min_iou
        if s.gating and len(high) and tracks:
            feasible &= self.kalman.gating_matrix(means, covs,
                                                  xywh_to_xyah(boxes[high])) <= CHI2_95_4DOF
        if appearance:
            similarity = self.appearance(tracks, features[high],
                                         None if encoded is None else encoded[high], feasible)
            w = s.appearance_weight
            cost = w * (1 - similarity) + (1 - w) * (1 - overlap)
        else:
            cost = 1 - overlap
        cost = np.where(feasible, cost, np.inf)
        matches, left_tracks, left_high = associate(cost, s.max_cost)
        hits = [(k, high[j]) for k, j in matches]

        # Second stage: leftover tracks against low-score detections, by IoU only.
        low_overlap = iou(track_boxes[left_tracks], boxes[low])
        low_cost = np.where(low_overlap >= s.iou_threshold, 1 - low_overlap, np.inf)
        low_matches, still_left, _ = associate(low_cost, 1 - s.iou_threshold)
        hits += [(left_tracks[k], low[j]) for k, j in low_matches]
        self._hit(hits, boxes, scores, features if appearance else None, encoded)
        for k in still_left:
            tracks[left_tracks[k]].since_update += 1
            tracks[left_tracks[k]].streak = 0

        for j in left_high:
            d = high[j]
            self._birth(boxes[d], scores[d], features[d] if appearance else None,
                        None if encoded is None else encoded[d])
        self.tracks = [t for t in self.tracks
                       if t.since_update <= s.max_age and (t.confirmed or t.since_update == 0)]
        shown = [t for t in self.tracks if t.confirmed and t.since_update == 0]
        shown_boxes = xyah_to_xywh(np.stack([t.mean for t in shown])) if shown else []
        return [(t.track_id, box, t.score) for t, box in zip(shown, shown_boxes)]

    def _hit(self, hits: list[tuple[int, int]], boxes: np.ndarray, scores: np.ndarray,
             features: np.ndarray | None, encoded: np.ndarray | None) -> None:
        """Kalman-correct every matched track in one batched update, then remember."""
        if not hits:
            return
        rows = [k for k, _ in hits]
        dets = np.array([d for _, d in hits])
        means, covs = self.kalman.update(np.stack([self.tracks[k].mean for k in rows]),
                                         np.stack([self.tracks[k].cov for k in rows]),
                                         xywh_to_xyah(boxes[dets]))
        for m, (k, d) in enumerate(hits):
            track = self.tracks[k]
            track.mean, track.cov = means[m], covs[m]
            track.remember(None if features is None else features[d],
                           None if encoded is None else encoded[d])
            track.hits += 1
            track.streak += 1
            track.since_update = 0
            track.score = float(scores[d])
            if track.streak >= self.settings.min_hits:
                track.confirmed = True

    def _birth(self, box: np.ndarray, score: float, feature: np.ndarray | None,
               encoded: np.ndarray | None) -> None:
        mean, cov = self.kalman.initiate(xywh_to_xyah(box)[0])
        track = Track(track_id=self.next_id, mean=mean, cov=cov, memory=self.memory,
                      score=float(score), confirmed=self.settings.min_hits <= 1)
        track.remember(feature, encoded)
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
