"""The multi-shot tracker's per-pair maths, compiled with numba: each track's ring of its
last T features, the distances to it and between its slots, and the head's coherence
branch over them. A frame scores a few to a hundred (track, detection) pairs; in NumPy
each step is a call on arrays of a few pairs that costs more in dispatch than in arithmetic,
and the ring products are one call per query. Here each is one loop over the pairs.

The kernels compute what :mod:`msdoas.doas` computes for training (its functions are the
reference the tests compare against); only the order of the additions differs. They are
compiled on first use (about 5 s) and cached next to this file (numba's ``cache``): a later
process loads them, paying only numba's own start (0.3-0.6 s a process here).
"""

from __future__ import annotations

import numba
import numpy as np

# Reassociation lets LLVM vectorize the dot products' sums; no other fast-math assumption
# (NaN or infinity) is made.
_COMPILE = {"cache": True, "nogil": True, "fastmath": {"reassoc", "contract"}}


@numba.njit(**_COMPILE)
def _tanh_distance(x, q, x_norm, q_norm):
    """tanh(max(d, 0) / 2) of the squared distance d = ||x||^2 + ||q||^2 - 2 x.q."""
    dot = np.float32(0.0)
    for d in range(x.shape[0]):
        dot += x[d] * q[d]
    squared = x_norm + q_norm - np.float32(2.0) * dot
    return np.tanh(np.float32(0.5) * max(squared, np.float32(0.0)))


@numba.njit(**_COMPILE)
def _run_end(values, start, value):
    """The end of the run of ``value`` at ``start`` in ``values`` (``start`` if none)."""
    stop = start
    while stop < values.shape[0] and values[stop] == value:
        stop += 1
    return stop


@numba.njit(**_COMPILE)
def ring_tanh_distances(raw, raw_norm, inner_tracks, inner_slots, inner_out,
                        tracks, queries, rows, norms, out):
    """1 - DoAS, :func:`msdoas.doas.tanh_distance`, of queries to the ring (A, T, D) ``raw``
    (squared norms ``raw_norm``) of a track, in slot order: ``out[k]`` of the query
    ``queries[rows[k]]`` (squared norm ``norms[rows[k]]``) to the ring of ``tracks[k]``,
    and ``inner_out[k]`` of the ring's own slot ``inner_slots[k]`` of ``inner_tracks[k]``.
    A track's queries of both kinds are taken together, slot by slot, so that each ring is
    read once; sorted tracks make the runs longest (any order gives the same values)."""
    length = raw.shape[1]
    pair, inner = 0, 0
    end = np.iinfo(np.int64).max
    while pair < tracks.shape[0] or inner < inner_tracks.shape[0]:
        track = min(tracks[pair] if pair < tracks.shape[0] else end,
                    inner_tracks[inner] if inner < inner_tracks.shape[0] else end)
        pair_stop = _run_end(tracks, pair, track)
        inner_stop = _run_end(inner_tracks, inner, track)
        for slot in range(length):
            x, x_norm = raw[track, slot], raw_norm[track, slot]
            for k in range(inner, inner_stop):
                own = inner_slots[k]
                inner_out[k, slot] = _tanh_distance(x, raw[track, own], x_norm,
                                                    raw_norm[track, own])
            for k in range(pair, pair_stop):
                out[k, slot] = _tanh_distance(x, queries[rows[k]], x_norm, norms[rows[k]])
        pair, inner = pair_stop, inner_stop
    return out


@numba.njit(**_COMPILE)
def ring_evidence(distance, newest, ordered, out):
    """``out`` (P, T + ordered): each pair's (P, T) tanh distances in slot order sorted,
    then the ``ordered`` most recent of them (ring slot ``newest[k]`` first), as
    :func:`msdoas.doas.evidence_from_parts`."""
    length = distance.shape[1]
    for k in range(distance.shape[0]):
        for slot in range(length):  # insertion sort: T is a dozen values
            value, place = distance[k, slot], slot
            while place > 0 and out[k, place - 1] > value:
                out[k, place] = out[k, place - 1]
                place -= 1
            out[k, place] = value
        for age in range(ordered):
            out[k, length + age] = distance[k, (newest[k] - age + length) % length]
    return out


@numba.njit(**_COMPILE)
def _slot_coherence(within, newest, track, slot):
    """A ring slot's mean and least tanh distance to the ring's other slots (``within``,
    (A, T, T)) and its recency, age / T."""
    length = within.shape[1]
    total, least = np.float32(0.0), np.float32(np.inf)
    for other in range(length):
        if other != slot:
            value = within[track, slot, other]
            total += value
            least = min(least, value)
    age = (newest[track] - slot + length) % length
    return (total / np.float32(length - 1), least,
            np.float32(age) / np.float32(length))


@numba.njit(**_COMPILE)
def ring_track_terms(within, newest, rows, weight, bias, terms):
    """``terms[rows]`` (in place, (A, T, C)): the coherence branch's first-layer terms of
    each ring slot that depend on the track alone, ``bias + coherence @ weight`` of the
    slot's (mean, least, recency) and ``weight`` (3, C) (the rows of its distance-free
    inputs)."""
    width = bias.shape[0]
    for m in range(rows.shape[0]):
        track = rows[m]
        for slot in range(within.shape[1]):
            mean, least, recency = _slot_coherence(within, newest, track, slot)
            for c in range(width):
                terms[track, slot, c] = (bias[c] + mean * weight[0, c] + least * weight[1, c]
                                         + recency * weight[2, c])
    return terms


@numba.njit(**_COMPILE)
def remember_rings(raw, raw_norm, newest, within, stale, rows, dets, features, norms,
                   scored_tracks, scored_dets, scored_distance):
    """Each hit (``rows[k]``, ``dets[k]``) into its track's ring, in place: the next slot
    takes the detection's feature and squared norm; where ``within`` is kept (T wide), the
    slot's row and column are the pair's tanh distances when the pair was scored this
    frame (``scored_*``, the latest scoring of a pair wins), else the slot is marked
    ``stale``."""
    length = raw.shape[1]
    for k in range(rows.shape[0]):
        track, det = rows[k], dets[k]
        slot = (newest[track] + 1) % length
        newest[track] = slot
        for d in range(raw.shape[2]):
            raw[track, slot, d] = features[det, d]
        raw_norm[track, slot] = norms[det]
        if within.shape[1] == 0:
            continue
        found = -1
        for j in range(scored_tracks.shape[0] - 1, -1, -1):
            if scored_tracks[j] == track and scored_dets[j] == det:
                found = j
                break
        stale[track, slot] = found < 0
        if found >= 0:
            _write_ring_row(within, track, slot, scored_distance[found])


@numba.njit(**_COMPILE)
def _write_ring_row(within, track, slot, distance):
    """Row and column ``slot`` of ``within[track]`` set to the slot's (T,) tanh
    ``distance`` to its ring (zero to itself)."""
    for other in range(within.shape[1]):
        value = np.float32(0.0) if other == slot else distance[other]
        within[track, slot, other] = value
        within[track, other, slot] = value


@numba.njit(**_COMPILE)
def write_ring_rows(within, tracks, slots, distance):
    """Row and column ``slots[k]`` of ``within[tracks[k]]`` from ``distance[k]`` (the
    stale slots' distances of :func:`ring_tanh_distances`)."""
    for k in range(tracks.shape[0]):
        _write_ring_row(within, tracks[k], slots[k], distance[k])
    return within


@numba.njit(**_COMPILE)
def coherence_pooled(distance, terms, rows, weight, second_weight, second_bias, out):
    """``out`` (P, 2 W): the coherence branch's mean and max over the T elements of its
    second layer, ReLU(ReLU(d w + t) V + b), for each pair's (P, T) tanh distances d and
    its track's first-layer terms t = ``terms[rows[k]]`` (:meth:`CoherenceBranch.track_part`);
    ``weight`` (C,) the first layer's distance weights, ``second_weight`` (C, W). The
    second layer is one BLAS product over all (pair, element) rows."""
    pairs, length = distance.shape
    width, second = weight.shape[0], second_bias.shape[0]
    zero = np.float32(0.0)
    elements = np.empty((pairs * length, width), np.float32)
    for k in range(pairs):
        for t in range(length):
            for c in range(width):
                elements[k * length + t, c] = max(
                    distance[k, t] * weight[c] + terms[rows[k], t, c], zero)
    hidden = elements @ second_weight
    for k in range(pairs):
        for w in range(second):  # the ReLU's outputs are >= 0: zero starts sum and max
            out[k, w] = zero
            out[k, second + w] = zero
        for t in range(length):
            row = k * length + t
            for w in range(second):
                value = max(hidden[row, w] + second_bias[w], zero)
                out[k, w] += value
                out[k, second + w] = max(out[k, second + w], value)
        for w in range(second):
            out[k, w] /= np.float32(length)
    return out
