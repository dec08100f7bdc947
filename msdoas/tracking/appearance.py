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

from msdoas.doas import (ORDERED_EVIDENCE, coherence_from_distances, evidence_from_parts,
                         single_shot_doas_matrix, tanh_distance)
from msdoas.tracking.head_inference import CoherenceInputs, HeadInference
from msdoas.tracking.state import RowArrays
from msdoas.tracking.variants import MOTION, MULTI_SHOT, NEEDS, SINGLE_SHOT, needs_of, strategy_of


VECTOR_PRODUCTS = 3  # a track's ring distances: vector products up to this many queries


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
    :meth:`HeadInference.coherence_track_part`) are kept while ``agent_fresh``: an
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
    """The (track, detection) pairs scored in this frame and their tanh distances to the
    track's ring, in slot order: a matched pair's distances are its new slot's ring
    distances (the slot it replaces set to zero), so a hit of a scored track costs no
    second product. A frame scores a few pairs to a hundred: a dict finds them faster
    than an (A, N) index table is filled."""

    def __init__(self) -> None:
        self.rows: dict[tuple[int, int], int] = {}  # (track, detection) -> row of distance
        self.distance: list[np.ndarray] = []
        self.count = 0  # rows of distance (a pair scored again takes its new row)

    def add(self, tracks: np.ndarray, dets: np.ndarray, distance: np.ndarray) -> None:
        """Pairs (tracks, dets) and their (P, T) distances."""
        self.rows.update(zip(zip(tracks.tolist(), dets.tolist()),
                             range(self.count, self.count + len(tracks))))
        self.count += len(tracks)
        self.distance.append(distance)

    def find(self, rows: np.ndarray, dets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R,) bool: which of the pairs (rows, dets) were scored; and their (found, T)
        tanh distances (copies)."""
        if not self.rows:
            return np.zeros(len(rows), bool), np.zeros((0, 0), np.float32)
        lookup = self.rows.get
        where = np.array([lookup(pair, -1) for pair in zip(rows.tolist(), dets.tolist())],
                         np.intp)
        found = where >= 0
        distance = (self.distance[0] if len(self.distance) == 1
                    else np.concatenate(self.distance))
        return found, distance[where[found]]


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
        self.scored = ScoredPairs()
        if len(self.features):
            self.encoded = self.scorer.project(self.features)
            self.entries = self.scorer.history_entries(self.encoded)
            if self.evidence:
                self.norms = np.square(self.features).sum(axis=1)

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
                distance = tanh_distance(ring_distances(
                    memory, agent, tracks, self.features, dets, self.norms, self.coherence))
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
        slots = _recent_first(self.memory.newest[tracks], length, ORDERED_EVIDENCE)
        slots += np.arange(0, pairs * length, length)[:, None]
        recent = distance.ravel()[slots]
        return evidence_from_parts(distance, recent), (
            CoherenceInputs(distance, self.memory.coherence[tracks]) if self.coherence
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
            memory.coherence[stale] = self.scorer.coherence_track_part(
                ring_coherence(memory, stale))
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
        if self.evidence:
            slot = memory.newest[rows] = (memory.newest[rows] + 1) % self.memory_length
            memory.raw[rows, slot] = self.features[dets]
            memory.raw_norm[rows, slot] = self.norms[dets]
            if self.coherence:  # the new slot's ring distances: scored now, or later
                found, distance = self.scored.find(rows, dets)
                if found.any():
                    rewrite_ring_rows(memory, rows[found], slot[found], distance)
                memory.stale[rows[~found], slot[~found]] = True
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


def _recent_first(newest: np.ndarray, length: int, count: int | None = None) -> np.ndarray:
    """(A, count) ring slots of each track, most recent first (count: all T)."""
    return (newest[:, None] - np.arange(length if count is None else count)) % length


def ring_distances(memory: AgentMemory, agent: np.ndarray, tracks: np.ndarray,
                   features: np.ndarray, dets: np.ndarray, norms: np.ndarray,
                   coherence: bool) -> np.ndarray:
    """(P, T) squared distances of each pair's detection (row ``dets`` of the frame's
    (N, D) ``features``, of squared norms ``norms``) to its track's ring, in slot order
    (``tracks`` sorted); with ``coherence``, the stale ``within`` rows of the ``agent``
    tracks rewritten first."""
    if coherence:
        rewrite_stale_rows(memory, agent)
    return ring_squared(memory, tracks, features, dets, norms)


def rewrite_stale_rows(memory: AgentMemory, agent: np.ndarray) -> None:
    """The ``within`` rows of the ``agent`` tracks' stale slots, from their rings."""
    stale_rows, slots = np.nonzero(memory.stale[agent])
    if not len(stale_rows):
        return
    tracks = agent[stale_rows]
    length, width = memory.raw.shape[1:]
    squared = ring_squared(memory, tracks, memory.raw.reshape(-1, width),
                           tracks * length + slots, memory.raw_norm.reshape(-1))
    rewrite_ring_rows(memory, tracks, slots, tanh_distance(squared))
    memory.stale[agent] = False


def ring_squared(memory: AgentMemory, tracks: np.ndarray, queries: np.ndarray,
                 rows: np.ndarray, norms: np.ndarray) -> np.ndarray:
    """(Q, T) squared distances ||x||^2 + ||q||^2 - 2 x.q of each query (row ``rows[k]``
    of ``queries``, its squared norm ``norms[rows[k]]``) to the ring of ``tracks[k]``, in
    slot order. ``tracks`` sorted, so each track's queries are multiplied with its ring in
    place, with no gathered copy of rings or queries (at a hundred tracks the copies cost
    more than the products): one (T, D) x (D,) product per query for up to
    :data:`VECTOR_PRODUCTS` queries (BLAS's small matrix products cost as much as three
    vector ones), one matrix product for more."""
    dots = np.empty((len(tracks), memory.raw.shape[1]), np.float32)
    raw = memory.raw
    row_list = rows.tolist()
    for track, start, stop in _runs(tracks):
        ring = raw[track]
        if stop - start > VECTOR_PRODUCTS:
            np.matmul(queries[rows[start:stop]], ring.T, out=dots[start:stop])
            continue
        for query in range(start, stop):
            np.dot(ring, queries[row_list[query]], out=dots[query])
    dots *= -2.0
    dots += memory.raw_norm[tracks]
    dots += norms[rows][:, None]
    return dots


def _runs(values: np.ndarray) -> list[tuple[int, int, int]]:
    """(value, start, stop) of each run of equal ``values`` (sorted), as Python ints."""
    cuts = (np.flatnonzero(values[1:] != values[:-1]) + 1).tolist()
    starts = [0, *cuts] if len(values) else []
    return list(zip(values[starts].tolist(), starts, [*cuts, len(values)]))


def rewrite_ring_rows(memory: AgentMemory, tracks: np.ndarray, slots: np.ndarray,
                      distance: np.ndarray) -> None:
    """``memory.within`` with the row and column of each (track, slot) set to its (T,)
    tanh ``distance`` to that track's ring (zero to itself)."""
    distance[np.arange(len(slots)), slots] = 0.0
    memory.within[tracks, slots] = distance
    memory.within[tracks, :, slots] = distance


def ring_coherence(memory: AgentMemory, rows: np.ndarray) -> np.ndarray:
    """(M, T, 3) history coherence of ``rows`` from their ring distances, in slot order:
    :func:`msdoas.doas.history_coherence_from_squared` of each ring, each slot with its
    recency."""
    length = memory.within.shape[1]
    recency = _recent_first(memory.newest[rows], length).astype(np.float32) / length
    return coherence_from_distances(memory.within[rows], recency)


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
