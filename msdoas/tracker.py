"""Online tracking-by-detection whose association uses MS-DoAS with motion cues (Sec. 6.3).

Kept apart as in ByteTrack: :class:`KalmanFilter` (constant velocity on centre, aspect and
height), the association (:func:`assign`, scipy's ``linear_sum_assignment``) and the track
state (:class:`TrackState`, one row of arrays per track). :meth:`Tracker.update` takes
one frame's detections with their appearance features and returns the confirmed tracks.

Per frame:

1. Predict every track with its Kalman filter.
2. First stage: tracks against detections with ``score >= high_score``. The cost is
   ``appearance_weight * (1 - A) + (1 - appearance_weight) * (1 - IoU)``, where A is the
   MS-DoAS of the track's last T features (LSTM over each track once per frame, all pairs in
   one call) and the detection's feature. Tracks with fewer than T observations use the
   single-shot DoAS against their most recent feature (the paper's hint for young tracks).
   Pairs outside the Kalman gate (squared Mahalanobis distance of the box above the chi-square
   95% quantile, 4 dof) or with IoU below ``min_iou`` are forbidden; a match needs
   ``cost <= max_cost``. A pair that is the only feasible one of its track and of its
   detection, and whose match the motion term alone decides (:func:`settled_pairs`), is not
   scored: the matches are the same, and in most frames few tracks need the LSTM.
3. Second stage: tracks left over against the low-score detections
   (``low_score <= score < high_score``) by IoU alone (``iou_threshold``), as ByteTrack does.
4. Unmatched high-score detections start tentative tracks; a track is confirmed after
   ``min_hits`` consecutive matches and removed after ``max_age`` frames without one.

Variants under the same loop: ``msdoas`` (default), ``ssdoas`` (single-shot appearance
against the most recent feature, for every track) and ``motion`` (no appearance: IoU only).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from msdoas.config import settings_from_section
from msdoas.doas import single_shot_doas_matrix
from msdoas.metrics import iou

CHI2_95_4DOF = 9.4877
VARIANTS = ("msdoas", "ssdoas", "motion")
DIAGONAL_8, DIAGONAL_4 = np.arange(8), np.arange(4)  # covariance diagonal indices


# --------------------------------------------------------------------------- Kalman filter


class KalmanFilter:
    """Constant-velocity filter on (cx, cy, a, h) and their velocities (as in SORT/ByteTrack).

    Noise scales with the box height, so small and large people are treated alike. Every
    step takes A tracks at once ((A, 8) means, (A, 8, 8) covariances), or one track.
    """

    std_position = 1.0 / 20
    std_velocity = 1.0 / 160

    def __init__(self) -> None:
        self.motion = np.eye(8)
        self.motion[:4, 4:] = np.eye(4)
        p, v = self.std_position, self.std_velocity
        # Noise standard deviations as scale * h + floor, per state (or box) entry: one
        # product and one sum for all tracks, the same values as entry by entry.
        self.initial_noise = (np.array([2 * p, 2 * p, 0, 2 * p, 10 * v, 10 * v, 0, 10 * v]),
                              np.array([0, 0, 1e-2, 0, 0, 0, 1e-5, 0]))
        self.process_noise = (np.array([p, p, 0, p, v, v, 0, v]),
                              np.array([0, 0, 1e-2, 0, 0, 0, 1e-5, 0]))
        self.measurement_noise = (np.array([p, p, 0, p]), np.array([0, 0, 1e-1, 0]))

    @staticmethod
    def _variance(h: np.ndarray, noise: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """(A, k) variances of A tracks of heights ``h`` (A,) for a (scale, floor) noise."""
        scale, floor = noise
        return np.square(h[:, None] * scale + floor)

    def initiate(self, measurements: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """New tracks at (A, 4) (cx, cy, a, h) boxes (or one (4,) box), at rest."""
        if measurements.ndim == 1:
            mean, cov = self.initiate(measurements[None])
            return mean[0], cov[0]
        covs = np.zeros((len(measurements), 8, 8))
        covs[:, DIAGONAL_8, DIAGONAL_8] = self._variance(measurements[:, 3], self.initial_noise)
        return np.concatenate([measurements, np.zeros_like(measurements)], axis=1), covs

    def predict(self, means: np.ndarray, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predict (A, 8) means and (A, 8, 8) covariances of A tracks in one batched step
        (or one (8,) mean and (8, 8) covariance).

        With F = [[I, I], [0, I]], F P F^T is two block sums: the same single roundings as
        the matrix products (whose other terms are exact zeros), in 3 array operations.
        """
        if means.ndim == 1:
            mean, cov = self.predict(means[None], covs[None])
            return mean[0], cov[0]
        variance = self._variance(means[:, 3], self.process_noise)
        means = means @ self.motion.T
        covs = covs.copy()
        covs[:, :4] += covs[:, 4:]  # F P
        covs[:, :, :4] += covs[:, :, 4:]  # (F P) F^T
        covs[:, DIAGONAL_8, DIAGONAL_8] += variance
        return means, covs

    def project(self, mean: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One track's predicted measurement (cx, cy, a, h) and its covariance."""
        return mean[:4], self.projected_cov(mean[None], cov[None])[0]

    def projected_cov(self, means: np.ndarray, covs: np.ndarray) -> np.ndarray:
        """(A, 4, 4) covariances of A tracks' predicted measurements (with measurement noise)."""
        projected_cov = covs[:, :4, :4].copy()
        variance = self._variance(means[:, 3], self.measurement_noise)
        projected_cov[:, DIAGONAL_4, DIAGONAL_4] += variance
        return projected_cov

    def update(self, means: np.ndarray, covs: np.ndarray, measurements: np.ndarray,
               projected_cov: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Correct M tracks with their (M, 4) matched (cx, cy, a, h) boxes, batched.

        ``projected_cov``: their :meth:`projected_cov` if known (the tracker computes it once
        a frame, for the gate and this update).
        """
        if means.ndim == 1:
            mean, cov = self.update(means[None], covs[None], measurements[None])
            return mean[0], cov[0]
        if projected_cov is None:
            projected_cov = self.projected_cov(means, covs)
        cross = covs[:, :, :4]  # cov @ H.T with H = [I 0]
        gain = np.transpose(np.linalg.solve(projected_cov, np.transpose(cross, (0, 2, 1))),
                            (0, 2, 1))  # (M, 8, 4)
        innovation = measurements - means[:, :4]
        means = means + np.einsum("mij,mj->mi", gain, innovation)
        covs = covs - gain @ projected_cov @ np.transpose(gain, (0, 2, 1))
        return means, covs

    def gating_matrix(self, means: np.ndarray, covs: np.ndarray, measurements: np.ndarray,
                      projected_cov: np.ndarray | None = None) -> np.ndarray:
        """(A, N) squared Mahalanobis distances of N (cx, cy, a, h) boxes to A tracks.

        Batched over tracks (one NumPy solve per frame, not one per track); ``projected_cov``
        as in :meth:`update`.
        """
        if projected_cov is None:
            projected_cov = self.projected_cov(means, covs)
        d = measurements[None, :, :] - means[:, None, :4]  # (A, N, 4)
        solved = np.linalg.solve(projected_cov, np.transpose(d, (0, 2, 1)))  # (A, 4, N)
        return np.einsum("ani,ain->an", d, solved)


def xywh_to_xyah(boxes: np.ndarray) -> np.ndarray:
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    wh = boxes[:, 2:]
    return np.concatenate([boxes[:, :2] + wh / 2, wh[:, :1] / wh[:, 1:], wh[:, 1:]], axis=1)


def xyah_to_xywh(states: np.ndarray) -> np.ndarray:
    """(..., >=4) Kalman states -> (..., 4) x, y, w, h boxes."""
    h = states[..., 3:4]
    wh = np.concatenate([states[..., 2:3] * h, h], axis=-1)
    return np.concatenate([states[..., :2] - wh / 2, wh], axis=-1)


# --------------------------------------------------------------------------- tracks


@dataclass
class TrackState:
    """Every track as one row of these arrays, in birth order (a struct of arrays): a frame
    is then a few array operations over all tracks, never a loop over track objects.

    ``history`` holds the head's projections of each track's last T features, most recent
    first, shifted on each hit: the LSTM input of a frame is one gather, and no feature is
    projected twice (for a bf16 LSTM, as bf16 bit patterns: see
    :meth:`Tracker._frame_appearance`). ``latest`` is read for young tracks only, so the
    msdoas variant stops updating it once a track is mature. ``agent`` keeps the LSTM's F(a)
    of the current history while ``agent_fresh``: a track that was not matched keeps its
    history, so it is not encoded again. Without appearance ``latest`` has width 0; without
    a head, ``history`` and ``agent``.
    """

    ids: np.ndarray  # (A,) track ids
    mean: np.ndarray  # (A, 8) Kalman means
    cov: np.ndarray  # (A, 8, 8) Kalman covariances
    latest: np.ndarray  # (A, D) float32 latest features
    history: np.ndarray  # (A, T, H) projections of the last T features (float32, or bf16 bits)
    observed: np.ndarray  # (A,) features seen
    streak: np.ndarray  # (A,) consecutive matches up to the last frame
    since_update: np.ndarray  # (A,) frames since the last match
    confirmed: np.ndarray  # (A,) bool: reported
    score: np.ndarray  # (A,) score of the last matched detection
    agent: np.ndarray  # (A, H) float32 F(a) of the history, valid where agent_fresh
    agent_fresh: np.ndarray  # (A,) bool

    @classmethod
    def empty(cls, memory: int) -> "TrackState":
        count = np.zeros(0, np.int64)
        return cls(count, np.zeros((0, 8)), np.zeros((0, 8, 8)), np.zeros((0, 0), np.float32),
                   np.zeros((0, memory, 0), np.float32), count, count, count,
                   np.zeros(0, bool), np.zeros(0), np.zeros((0, 0), np.float32),
                   np.zeros(0, bool))

    def __len__(self) -> int:
        return len(self.ids)

    def select(self, keep: np.ndarray) -> "TrackState":
        return TrackState(*(getattr(self, f.name)[keep] for f in fields(self)))

    def extend(self, new: "TrackState") -> "TrackState":
        """These tracks, then ``new``'s (with none yet, the new rows set the widths)."""
        if not len(self):
            return new
        return TrackState(*(np.concatenate([getattr(self, f.name), getattr(new, f.name)])
                            for f in fields(self)))


@dataclass(frozen=True)
class Track:
    """One track as seen from outside (row ``row`` of the tracker's :class:`TrackState`)."""

    row: int
    track_id: int
    observed: int
    memory: int

    @property
    def mature(self) -> bool:
        """Has T observations: the multi-shot DoAS applies (else the single-shot one)."""
        return self.observed >= self.memory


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
    rows, cols, left_rows, left_cols = assign(cost, max_cost)
    return list(zip(rows.tolist(), cols.tolist())), left_rows.tolist(), left_cols.tolist()


def settled_pairs(feasible: np.ndarray, overlap: np.ndarray, appearance_weight: float,
                  max_cost: float) -> np.ndarray:
    """(A, N) bool: the feasible pairs whose match no appearance value can change.

    Such a pair is the only feasible one of its track and of its detection, so the
    assignment takes it if and only if its cost is within ``max_cost``; and that holds for
    every DoAS in [0, 1] (the motion term alone is low enough: IoU >= 0.75 at the default
    settings) or for none (it is too high even at DoAS 1). The cost
    :func:`association_cost` rounds monotonically in the DoAS, so its values at DoAS 0 and
    1 bound the rounded costs too.
    """
    lone = (feasible & (feasible.sum(axis=1, keepdims=True) == 1)
            & (feasible.sum(axis=0, keepdims=True) == 1))
    always = association_cost(0.0, overlap, appearance_weight) <= max_cost
    never = association_cost(1.0, overlap, appearance_weight) > max_cost
    return lone & (always | never)


def association_cost(similarity: np.ndarray | float, overlap: np.ndarray,
                     appearance_weight: float) -> np.ndarray:
    """The first stage's cost ``w (1 - DoAS) + (1 - w) (1 - IoU)``."""
    return (appearance_weight * (1 - similarity)
            + (1 - appearance_weight) * (1 - overlap))


def assign(cost: np.ndarray, max_cost: float) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                       np.ndarray]:
    """:func:`associate` as index arrays (what the tracker indexes with): matched rows, their
    columns, rows left and columns left."""
    n_rows, n_cols = cost.shape
    rows = cols = np.zeros(0, np.intp)
    if n_rows and n_cols:
        bounded = np.where(np.isfinite(cost), cost, 1e6)
        rows, cols = linear_sum_assignment(bounded)
        kept = bounded[rows, cols] <= max_cost
        rows, cols = rows[kept], cols[kept]
    left_rows, left_cols = np.ones(n_rows, bool), np.ones(n_cols, bool)
    left_rows[rows] = False
    left_cols[cols] = False
    return rows, cols, np.flatnonzero(left_rows), np.flatnonzero(left_cols)


class Tracker:
    """``update(boxes, scores, features) -> [(track_id, box, score)]`` per frame."""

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
        self.state = TrackState.empty(memory)
        self.next_id = 1
        self.scorer = None
        if head is not None and variant == "msdoas":
            # torch only for the MS-DoAS head: the other variants start faster.
            import torch

            from msdoas.head import HeadInference
            from msdoas.modelio import fast_float_mode, use_bf16
            fast_float_mode()
            # The LSTM over every track is most of a frame's work; in bf16 it runs 2.5x
            # faster (AMX). The projection and the contrast layer stay fp32.
            self.scorer = HeadInference(head, bf16=use_bf16(settings.bf16,
                                                            torch.device("cpu")))

    @property
    def tracks(self) -> list[Track]:
        """The live tracks, in birth order."""
        state = self.state
        return [Track(row, track_id, observed, self.memory) for row, (track_id, observed)
                in enumerate(zip(state.ids.tolist(), state.observed.tolist()))]

    # ---------------------------------------------------------------- appearance
    def encode(self, features: np.ndarray) -> np.ndarray | None:
        """The head's projection of each detection feature (once per detection)."""
        if self.scorer is None or len(features) == 0:
            return None
        return self.scorer.project(features)

    def appearance(self, tracks: Sequence[Track], features: np.ndarray,
                   encoded: np.ndarray | None, feasible: np.ndarray | None = None
                   ) -> np.ndarray:
        """(len(tracks), n) DoAS of each track against each detection feature (see
        :meth:`_similarity`)."""
        rows, cols = np.array([t.row for t in tracks], np.intp), np.arange(len(features))
        return self._similarity(rows, cols, features, encoded, feasible)

    def _frame_appearance(self, features: np.ndarray, high: np.ndarray, feasible: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray | None]:
        """This frame's DoAS of every track against the high-score detections, and the
        detections' entries for the track histories (msdoas; else None).

        A history keeps a bf16 LSTM's inputs as their bf16 bit patterns in int16 (see
        :meth:`HeadInference.history_entries`): each projection is rounded once, not in
        each of T frames, and a frame's LSTM input is a gather of half the bytes.
        """
        rows = np.arange(len(self.state))
        if self.scorer is None or not len(features):
            return self._similarity(rows, high, features, None, feasible), None
        encoded = self.encode(features)
        entries = self.scorer.history_entries(encoded)
        return self._similarity(rows, high, features, encoded, feasible), entries

    def _similarity(self, rows: np.ndarray, cols: np.ndarray, features: np.ndarray,
                    encoded: np.ndarray | None, feasible: np.ndarray | None) -> np.ndarray:
        """(len(rows), len(cols)) DoAS of the tracks ``rows`` against the detections ``cols``
        (rows of ``features`` and of their projections ``encoded``).

        With a ``feasible`` mask (pairs inside the gate), only those pairs are scored and
        only tracks with one are encoded: the others cost infinity whatever they look like.
        """
        similarity = np.zeros((len(rows), len(cols)))
        if not len(rows) or not len(cols):
            return similarity
        needed = feasible.any(axis=1) if feasible is not None else np.ones(len(rows), bool)
        mature = needed & (self.variant == "msdoas") & (self.state.observed[rows] >= self.memory)
        young = np.flatnonzero(needed & ~mature)
        if len(young):
            similarity[young] = single_shot_doas_matrix(self.state.latest[rows[young]],
                                                        features[cols])
        if mature.any():
            agent = np.flatnonzero(mature)
            self._encode_stale(rows[agent])
            agents = self.state.agent[rows[agent]]
            if feasible is None:
                similarity[agent] = self.scorer.doas_matrix(encoded[cols], agents)
            else:
                pair_rows, pair_cols = np.nonzero(feasible[agent])
                similarity[agent[pair_rows], pair_cols] = self.scorer.pair_doas(
                    encoded[cols[pair_cols]], agents[pair_rows])
        return similarity

    def _encode_stale(self, rows: np.ndarray) -> None:
        """F(a) of the tracks ``rows`` whose history changed since it was last encoded."""
        state = self.state
        stale = rows[~state.agent_fresh[rows]]
        if len(stale):
            state.agent[stale] = self.scorer.encode(state.history[stale])
            state.agent_fresh[stale] = True

    # ---------------------------------------------------------------- loop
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
        if not (len(scores) == len(boxes) and np.isfinite(scores).all()
                and np.isfinite(boxes).all() and (boxes[:, 2:] > 0).all()):
            bad = ~(np.isfinite(boxes).all(axis=1) & (boxes[:, 2] > 0) & (boxes[:, 3] > 0)
                    & np.isfinite(scores))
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
        state = self.state
        projected_cov = None
        if len(state):
            state.mean, state.cov = self.kalman.predict(state.mean, state.cov)
            projected_cov = self.kalman.projected_cov(state.mean, state.cov)
        high = np.flatnonzero(scores >= s.high_score)
        low = np.flatnonzero((scores >= s.low_score) & (scores < s.high_score))
        measured = xywh_to_xyah(boxes)

        track_boxes = xyah_to_xywh(state.mean)
        overlaps = iou(track_boxes, boxes)  # both stages' IoU in one go
        overlap = overlaps[:, high]
        feasible = overlap >= s.min_iou
        if s.gating and len(high) and len(state):
            feasible &= self.kalman.gating_matrix(state.mean, state.cov, measured[high],
                                                  projected_cov) <= CHI2_95_4DOF
        entries = None
        if appearance:
            w = s.appearance_weight
            # Pairs no DoAS could change are not scored (their DoAS stays 0, the worst
            # case): same matches, and most frames then need few or no LSTM passes.
            scored = feasible & ~settled_pairs(feasible, overlap, w, s.max_cost)
            similarity, entries = self._frame_appearance(features, high, scored)
            cost = association_cost(similarity, overlap, w)
        else:
            cost = 1 - overlap
        hit_rows, hit_cols, left_tracks, left_high = assign(np.where(feasible, cost, np.inf),
                                                            s.max_cost)
        hit_dets = high[hit_cols]

        # Second stage: leftover tracks against low-score detections, by IoU only.
        still_left = left_tracks
        if len(left_tracks) and len(low):
            low_overlap = overlaps[left_tracks][:, low]
            low_cost = np.where(low_overlap >= s.iou_threshold, 1 - low_overlap, np.inf)
            low_rows, low_cols, low_left, _ = assign(low_cost, 1 - s.iou_threshold)
            hit_rows = np.concatenate([hit_rows, left_tracks[low_rows]])
            hit_dets = np.concatenate([hit_dets, low[low_cols]])
            still_left = left_tracks[low_left]
        if len(hit_rows):
            self._hit(hit_rows, hit_dets, measured, projected_cov, scores,
                      features if appearance else None, entries)
        state.since_update[still_left] += 1
        state.streak[still_left] = 0

        if len(left_high):
            state = state.extend(self._births(high[left_high], measured, scores,
                                              features, entries, appearance))
        keep = (state.since_update <= s.max_age) & (state.confirmed | (state.since_update == 0))
        if not keep.all():
            state = state.select(keep)
        self.state = state
        shown = state.confirmed & (state.since_update == 0)
        return state.ids[shown], xyah_to_xywh(state.mean[shown]), state.score[shown]

    def _hit(self, rows: np.ndarray, dets: np.ndarray, measured: np.ndarray,
             projected_cov: np.ndarray, scores: np.ndarray, features: np.ndarray | None,
             entries: np.ndarray | None) -> None:
        """Kalman-correct the matched tracks ``rows`` with detections ``dets``, batched, and
        remember the detections' features (and history entries, for the msdoas LSTM)."""
        state = self.state
        state.mean[rows], state.cov[rows] = self.kalman.update(
            state.mean[rows], state.cov[rows], measured[dets], projected_cov[rows])
        if features is not None:
            state.observed[rows] += 1
            if entries is None:
                state.latest[rows] = features[dets]
            else:
                # Only young tracks read their latest feature here: copy it for those (rarely
                # any), not 1000 floats per match and frame.
                young = state.observed[rows] < self.memory
                state.latest[rows[young]] = features[dets[young]]
                state.history[rows, 1:] = state.history[rows, :-1]
                state.history[rows, 0] = entries[dets]
                state.agent_fresh[rows] = False
        state.streak[rows] += 1
        state.since_update[rows] = 0
        state.score[rows] = scores[dets]
        state.confirmed[rows] |= state.streak[rows] >= self.settings.min_hits

    def _births(self, dets: np.ndarray, measured: np.ndarray, scores: np.ndarray,
                features: np.ndarray, entries: np.ndarray | None, appearance: bool
                ) -> TrackState:
        """New tentative tracks at detections ``dets`` (confirmed at once if min_hits <= 1)."""
        n = len(dets)
        mean, cov = self.kalman.initiate(measured[dets])
        if entries is None:
            history = np.zeros((n, self.memory, 0), np.float32)
        else:
            history = np.zeros((n, self.memory, entries.shape[1]), entries.dtype)
            history[:, 0] = entries[dets]
        ids = np.arange(self.next_id, self.next_id + n)
        self.next_id += n
        hidden = self.scorer.hidden_size if entries is not None else 0
        return TrackState(ids, mean, cov, features[dets], history,
                          np.full(n, int(appearance)), np.ones(n, np.int64),
                          np.zeros(n, np.int64), np.full(n, self.settings.min_hits <= 1),
                          scores[dets], np.zeros((n, hidden), np.float32), np.zeros(n, bool))


# --------------------------------------------------------------------------- sequences


def score_thresholds(section: dict[str, Any], detector: str | None) -> dict[str, float]:
    """The [low, high] detection-score thresholds of a detector (DPM scores are margins)."""
    table = section.get("detector_scores", {})
    low, high = table.get(detector or "default", table.get("default", [0.1, 0.5]))
    return {"low_score": float(low), "high_score": float(high)}


def track_sequence(tracker: Tracker, det, features: np.ndarray | None, n_frames: int,
                   progress: bool = False, desc: str = "track"):
    """Run ``tracker`` frame by frame; returns MOT results (frame, id, x, y, w, h, score).

    The detections are sorted by frame once (stable: a frame keeps its order), so that each
    frame's boxes and features are slices, not copies.
    """
    import pandas as pd
    from tqdm import tqdm

    frame_of = det["frame"].to_numpy()
    order = np.argsort(frame_of, kind="stable")
    bounds = np.searchsorted(frame_of[order], np.arange(1, n_frames + 2))
    boxes = det[["x", "y", "w", "h"]].to_numpy(np.float64)[order]
    scores = det["score"].to_numpy(np.float64)[order]
    if features is not None:
        features = features[order]
    out = [(np.zeros(0, np.int32), np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros(0))]
    for frame in tqdm(range(1, n_frames + 1), desc=desc, unit="frame", disable=not progress,
                      mininterval=2.0):
        take = slice(bounds[frame - 1], bounds[frame])
        ids, shown, shown_scores = tracker.step(boxes[take], scores[take],
                                                None if features is None else features[take])
        out.append((np.full(len(ids), frame, np.int32), ids, shown, shown_scores))
    frames, ids, shown, shown_scores = (np.concatenate(parts) for parts in zip(*out))
    return pd.DataFrame({"frame": frames, "id": ids.astype(np.int32), "x": shown[:, 0],
                         "y": shown[:, 1], "w": shown[:, 2], "h": shown[:, 3],
                         "score": shown_scores})
