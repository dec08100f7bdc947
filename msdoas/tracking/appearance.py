"""Appearance strategies of the tracker: what a track remembers of its detections and how
alike a track and a detection look. The tracker has no variant switches; a variant is one of
these objects (:data:`STRATEGIES`, built by :func:`make_appearance`).

Each keeps a memory with one row per track, aligned with the tracker's
:class:`~msdoas.tracking.state.TrackState`, and answers, per frame:

* :meth:`begin_frame` the frame's detection features (projected once, where a head needs it);
* :meth:`similarity` the (A, N) DoAS of every track against the high-score detections,
  computed only for tracks with a ``feasible`` pair (the others cost infinity anyway);
* :meth:`remember` the matched detections of some tracks; :meth:`born` new tracks;
  :meth:`keep` the tracks that live on.

``MotionOnly`` has no memory and no similarity (the cost is 1 - IoU); ``SingleShot`` keeps
each track's latest feature (single-shot DoAS); ``MultiShot`` runs the MS-DoAS head over the
last T projections of each track, and the single-shot DoAS for tracks with fewer than T
observations (the paper's hint for young tracks).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msdoas.doas import ORDERED_EVIDENCE, single_shot_doas_matrix, squared_norms
from msdoas.tracking import kernels
from msdoas.tracking.head_inference import CoherenceInputs, HeadInference
from msdoas.tracking.state import RowArrays
from msdoas.tracking.variants import MOTION, MULTI_SHOT, NEEDS, SINGLE_SHOT, needs_of, strategy_of



class MotionOnly:
    """No appearance: the first stage's cost is 1 - IoU. What each strategy needs is
    declared in :data:`msdoas.tracking.variants.NEEDS`, which it reads."""

    uses_features = NEEDS[MOTION].features

    def begin_frame(self, features: np.ndarray | None) -> None:
        pass

    def similarity(self, feasible: np.ndarray, high: np.ndarray) -> np.ndarray | None:
        return None

    def remember(self, rows: np.ndarray, dets: np.ndarray) -> None:
        pass

    def born(self, dets: np.ndarray) -> None:
        pass

    def keep(self, keep: np.ndarray) -> None:
        pass


def _feature_rows(features: np.ndarray | None) -> np.ndarray:
    if features is None:
        raise ValueError("this tracker variant uses appearance: give each frame's detection "
                         "features (one row per box)")
    return np.ascontiguousarray(features, np.float32)


class SingleShot(MotionOnly):
    """Single-shot DoAS of each track's latest feature against each detection feature."""

    uses_features = NEEDS[SINGLE_SHOT].features

    def __init__(self) -> None:
        self.latest = np.zeros((0, 0), np.float32)  # (A, D): the first births set D
        self.features = np.zeros((0, 0), np.float32)

    def begin_frame(self, features: np.ndarray | None) -> None:
        self.features = _feature_rows(features)

    def similarity(self, feasible: np.ndarray, high: np.ndarray) -> np.ndarray:
        similarity = np.zeros(feasible.shape)
        needed = np.flatnonzero(feasible.any(axis=1)) if feasible.size else np.zeros(0, int)
        if len(needed):
            similarity[needed] = single_shot_doas_matrix(self.latest[needed],
                                                         self.features[high])
        return similarity

    def remember(self, rows: np.ndarray, dets: np.ndarray) -> None:
        self.latest[rows] = self.features[dets]

    def born(self, dets: np.ndarray) -> None:
        new = self.features[dets]
        self.latest = np.concatenate([self.latest, new]) if len(self.latest) else new

    def keep(self, keep: np.ndarray) -> None:
        self.latest = self.latest[keep]


@dataclass
class AgentMemory(RowArrays):
    """What the multi-shot strategy keeps per track.

    ``history`` holds the head's projections of the last T features, most recent first,
    shifted on each hit: the LSTM input of a frame is one gather, and no feature is
    projected twice (for a bf16 LSTM, as bf16 bit patterns, see
    :meth:`HeadInference.history_entries`). ``latest`` is read for young tracks only, so it
    is not updated once a track is mature. ``within`` keeps the tanh distances 1 - DoAS
    between the ring's slots. A hit of a pair scored this frame writes its slot's row and
    column from the pair's distances; any other hit only marks its slot ``stale``, rewritten
    when the track is next scored (most matches are settled by motion and never scored: no
    ring is read for them). ``agent`` (the LSTM's F(a)) and ``coherence`` (the coherence
    branch's first-layer terms of each element's agreement with the rest of the history,
    :meth:`HeadInference.ring_track_terms`) are kept while ``agent_fresh``: an
    unmatched track keeps its history, so neither is computed again.
    """

    latest: np.ndarray  # (A, D) float32 latest features (young tracks)
    history: np.ndarray  # (A, T, H) projections of the last T features (float32, or bf16 bits)
    raw: np.ndarray  # (A, T, D) float32 last T features, a ring (width 0 without evidence)
    raw_norm: np.ndarray  # (A, T) float32 their squared norms
    within: np.ndarray  # (A, T, T) float32 tanh distances between ring slots (coherence)
    stale: np.ndarray  # (A, T) bool: ring slots whose ``within`` row is out of date
    newest: np.ndarray  # (A,) the ring slot of the most recent feature
    observed: np.ndarray  # (A,) features seen
    agent: np.ndarray  # (A, hidden) float32 F(a) of the history, valid where agent_fresh
    coherence: np.ndarray  # (A, T, C) float32 the element layer's history terms, slot order
    agent_fresh: np.ndarray  # (A,) bool

    @classmethod
    def born(cls, features: np.ndarray, entries: np.ndarray, norms: np.ndarray | None,
             length: int, coherence: bool, hidden: int, width: int = 0) -> "AgentMemory":
        """New tracks' memory from their first (N, D) features and history entries;
        ``norms`` (the features' squared norms) where the head reads the raw ring; ``width``
        the coherence branch's element layer."""
        n = len(features)
        history = np.zeros((n, length, entries.shape[1]), entries.dtype)
        history[:, 0] = entries
        raw = np.zeros((n, length, features.shape[1] if norms is not None else 0), np.float32)
        raw_norm = np.zeros((n, length), np.float32)
        if norms is not None:
            raw[:, 0], raw_norm[:, 0] = features, norms
        ring = length if coherence else 0
        stale = np.zeros((n, ring), bool)
        stale[:, :1] = True  # the first feature's row
        return cls(features, history, raw, raw_norm, np.zeros((n, ring, ring), np.float32),
                   stale, np.zeros(n, np.int64), np.ones(n, np.int64),
                   np.zeros((n, hidden), np.float32), np.zeros((n, ring, width), np.float32),
                   np.zeros(n, bool))


class ScoredPairs:
    """The (track, detection) pairs scored in this frame and their (P, T) tanh distances
    to the track's ring, in slot order: a matched pair's distances are its new slot's ring
    distances (:func:`~msdoas.tracking.kernels.remember_rings`), so a hit of a scored
    track costs no second product. A pair scored twice takes its latest distances."""

    def __init__(self, length: int) -> None:
        self.parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.length = length

    def add(self, tracks: np.ndarray, dets: np.ndarray, distance: np.ndarray) -> None:
        """Pairs (tracks, dets) and their (P, T) distances."""
        self.parts.append((tracks, dets, distance))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The scored pairs' tracks, detections and distances, in the order scored."""
        if not self.parts:
            empty = np.zeros(0, np.int64)
            return empty, empty, np.zeros((0, self.length), np.float32)
        if len(self.parts) == 1:
            return self.parts[0]
        tracks, dets, distance = zip(*self.parts)
        return np.concatenate(tracks), np.concatenate(dets), np.concatenate(distance)


class MultiShot(MotionOnly):
    """MS-DoAS of each mature track's last T features (the head: its distance branches, and its
    LSTM and contrast layer where it has them)
    against each detection; the single-shot DoAS for young tracks."""

    uses_features = NEEDS[MULTI_SHOT].features

    def __init__(self, head, memory: int, bf16: bool = False) -> None:
        self.features = np.zeros((0, 0), np.float32)
        self.scorer = HeadInference(head, bf16=bf16)
        self.memory_length = memory
        self.memory: AgentMemory | None = None
        self.encoded = self.entries = None
        self.evidence = self.scorer.arch.uses_evidence
        self.coherence = self.scorer.arch.uses_coherence
        self.norms = np.zeros(0, np.float32)

    def begin_frame(self, features: np.ndarray | None) -> None:
        """Project the frame's detections once, and round them once for the histories."""
        self.features = _feature_rows(features)
        self.encoded = self.entries = None
        self.scored = ScoredPairs(self.memory_length)
        if len(self.features):
            self.encoded = self.scorer.project(self.features)
            self.entries = self.scorer.history_entries(self.encoded)
            if self.evidence:
                self.norms = squared_norms(self.features)

    def similarity(self, feasible: np.ndarray, high: np.ndarray) -> np.ndarray:
        similarity = np.zeros(feasible.shape)
        if not feasible.size:
            return similarity
        memory = self.memory
        needed = np.logical_or.reduce(feasible, axis=1)
        mature = needed & (memory.observed >= self.memory_length)
        young = np.flatnonzero(needed ^ mature)
        if len(young):
            similarity[young] = single_shot_doas_matrix(memory.latest[young],
                                                        self.features[high])
        agent = np.flatnonzero(mature)
        if len(agent):
            pair_rows, pair_cols = np.nonzero(feasible[agent])
            tracks, dets = agent[pair_rows], high[pair_cols]
            distance = None
            if self.evidence:
                distance = ring_distances(memory, agent, tracks, self.features, dets,
                                          self.norms, self.coherence)
                if self.coherence:
                    self.scored.add(tracks, dets, distance)
            self._encode_stale(agent)
            similarity[tracks, pair_cols] = self.scorer.pair_doas(
                self.encoded[dets], memory.agent[tracks], *self._evidence(tracks, distance))
        return similarity

    def _evidence(self, tracks: np.ndarray, distance: np.ndarray | None
                  ) -> tuple[np.ndarray | None, CoherenceInputs | None]:
        """(P, T + 3) evidence and the coherence inputs of the pairs (None where the head
        reads none), from the tanh distances of each pair's detection to its track's ring,
        in slot order: the evidence sorts them and reads the most recent in order; the
        coherence branch pools over the elements, so it reads them in slot order, as its
        track terms are kept."""
        if distance is None:
            return None, None
        pairs, length = distance.shape
        evidence = kernels.ring_evidence(
            distance, self.memory.newest[tracks], ORDERED_EVIDENCE,
            np.empty((pairs, length + ORDERED_EVIDENCE), np.float32))
        return evidence, (
            CoherenceInputs(distance, self.memory.coherence, tracks) if self.coherence
            else None)

    def _encode_stale(self, rows: np.ndarray) -> None:
        """F(a) and the history coherence of the tracks ``rows`` whose history changed
        since they were last computed."""
        memory = self.memory
        stale = rows[~memory.agent_fresh[rows]]
        if not len(stale):
            return
        if self.scorer.hidden_size:
            memory.agent[stale] = self.scorer.encode(memory.history[stale])
        if self.coherence:
            self.scorer.ring_track_terms(memory.within, memory.newest, stale,
                                         memory.coherence)
        memory.agent_fresh[stale] = True

    def remember(self, rows: np.ndarray, dets: np.ndarray) -> None:
        memory = self.memory
        memory.observed[rows] += 1
        # Only young tracks read their latest feature: copy it for those (rarely any), not
        # 1000 floats per match and frame.
        young = memory.observed[rows] < self.memory_length
        if young.any():
            memory.latest[rows[young]] = self.features[dets[young]]
        if memory.history.shape[2]:  # the LSTM's inputs (none without an LSTM)
            memory.history[rows, 1:] = memory.history[rows, :-1]
            memory.history[rows, 0] = self.entries[dets]
        if self.evidence:  # the new slot's ring distances: scored now, or marked stale
            kernels.remember_rings(memory.raw, memory.raw_norm, memory.newest, memory.within,
                                   memory.stale, rows, dets, self.features, self.norms,
                                   *self.scored.arrays())
        memory.agent_fresh[rows] = False

    def born(self, dets: np.ndarray) -> None:
        new = AgentMemory.born(self.features[dets], self.entries[dets],
                               self.norms[dets] if self.evidence else None,
                               self.memory_length, self.coherence, self.scorer.hidden_size,
                               self.scorer.coherence_width)
        self.memory = new if self.memory is None else self.memory.extend(new)

    def keep(self, keep: np.ndarray) -> None:
        if self.memory is not None:
            self.memory = self.memory.select(keep)


def ring_distances(memory: AgentMemory, agent: np.ndarray, tracks: np.ndarray,
                   features: np.ndarray, dets: np.ndarray, norms: np.ndarray,
                   coherence: bool) -> np.ndarray:
    """(P, T) tanh distances 1 - DoAS of each pair's detection (row ``dets`` of the frame's
    (N, D) ``features``, of squared norms ``norms``) to its track's ring, in slot order;
    with ``coherence``, the stale ``within`` rows of the ``agent`` tracks rewritten in the
    same pass (:func:`~msdoas.tracking.kernels.ring_tanh_distances`: each ring is read
    once, with no gathered copy of rings or queries)."""
    length = memory.raw.shape[1]
    stale_rows, slots = (np.nonzero(memory.stale[agent]) if coherence
                         else (np.zeros(0, np.intp), np.zeros(0, np.intp)))
    stale_tracks = agent[stale_rows]
    stale = np.empty((len(stale_tracks), length), np.float32)
    distance = kernels.ring_tanh_distances(
        memory.raw, memory.raw_norm, stale_tracks, slots, stale, tracks, features, dets,
        norms, np.empty((len(tracks), length), np.float32))
    if len(stale_tracks):
        kernels.write_ring_rows(memory.within, stale_tracks, slots, stale)
        memory.stale[agent] = False
    return distance


STRATEGIES = {MULTI_SHOT: MultiShot, SINGLE_SHOT: SingleShot, MOTION: MotionOnly}


def make_appearance(variant: str, head=None, memory: int = 15, bf16: str | bool = "auto"):
    """The appearance strategy of a tracker variant (``msdoas`` needs a trained head).

    ``bf16`` (auto, true, false): the head's LSTM over every track is most of a frame's
    work; in bf16 it runs 2.5x faster (AMX). The projection and the contrast stay fp32.
    """
    needs = needs_of(variant)  # an unknown variant: an error naming them
    strategy = STRATEGIES[strategy_of(variant)]
    if not needs.head:
        return strategy()
    if head is None:
        raise ValueError("the msdoas variant needs a trained MS-DoAS head")
    if not head.arch.uses_lstm:  # NumPy only: no torch, nothing to run in bf16
        return strategy(head, memory, False)
    import torch

    from msdoas.modelio import fast_float_mode, use_bf16
    fast_float_mode()
    return strategy(head, memory, use_bf16(bf16, torch.device("cpu")))
