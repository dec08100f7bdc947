"""Feature-tracklet sets of the paper's five formulations (Sec. 4-5, Eqs. 1-12).

A tracklet X = (x0, x1, ..., xT): x0 is the query detection, x1..xT the agent's history,
most recent first (f(x1) > f(x2) > ...). Its label is y = 1 iff ID(x0) is the mode of
ID(x1..xT). Every set is balanced (as many positives as negatives) and shuffled, and is drawn
from the identities of one split only. With d_n = f(x_n) - f(x_{n+1}):

* I   positive: one identity, every d_n = 1 (n = 0..T-1). Negative: x1..xT as a positive's
      history (d_n = 1, n = 1..T-1), x0 a crop of another identity.
* II  positive: as I but 1 <= d_0 <= F (a re-identification after a short occlusion).
      Negative: as I.
* III up to S time steps (d_n in 2..F) anywhere in the agent's part of the tracklet (for
      positives d_0 too), every other d_n = 1. Each tracklet draws 1..S steps, so every III
      tracklet has at least one.
* IV  as I, then 1..N positions of x1..xT replaced by intruders of other identities (N < T/2,
      so the agent stays the strict mode). In negatives, x0 takes the identity of one of the
      intruders with probability ``x0_from_intruder`` (the harder case the paper notes):
      another crop of that person, never one of the tracklet's own history crops (no
      negative's x0 is a crop of its history).
* V   III plus the intruders of IV.

Negatives' x0 and intruders are crops of any sequence of the same split (cross-sequence);
an intruder is, with probability ``same_frame_intruders``, another person present in the
replaced crop's own frame (what an identity switch in a tracker looks like).

Tracklets index crops, not features: the row ``crop_index`` of an element is its row in
``results/crops/<seq>.parquet`` and ``results/features/<seq>.parquet`` alike, so a new
embedding does not change the tracklet sets.

Parquet schema of ``results/tracklets/{TR,VAL,TS}{1..5}.parquet``, one row per tracklet:

=============  ==================================  ==========================================
column         type                                meaning
=============  ==================================  ==========================================
label          int8                                y: 1 positive, 0 negative
seq            fixed_size_list<string>[T+1]        sequence of x0..xT
crop_index     fixed_size_list<int64>[T+1]         row of x0..xT in that sequence's file
frame          fixed_size_list<int32>[T+1]         f(x0)..f(xT)
id             fixed_size_list<int32>[T+1]         gt identity of x0..xT (within its seq)
intruders      int8                                number of intruders among x1..xT
steps          int8                                d_n > 1 in the agent's run (before intruders)
gap0           int32                               f(x0) - f(x1) of positives whose x1 is not
                                                   an intruder; 0 otherwise
=============  ==================================  ==========================================
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from itertools import combinations
from math import comb
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from msdoas.atomic import atomic_path
from msdoas.config import settings_from_section
from msdoas.errors import MsdoasError

FORMULATIONS = (1, 2, 3, 4, 5)
SET_SPLITS = {"TR": "train", "VAL": "val", "TS": "test"}
_BIG = np.int64(1 << 32)  # sort key = identity * _BIG + frame
_SUBSET_TABLE_LIMIT = 100_000  # rows of a table of all subsets (see _distinct_slots)


class TrackletError(MsdoasError):
    """The identities of a split cannot supply the tracklets a formulation asks for."""


@dataclass(frozen=True)
class TrackletSettings:
    """The ``tracklets`` section of config.yaml."""

    T: int = 15
    F: int = 16
    S: int = 3
    N: int = 4
    # sorted by split name, as from_config stores them
    sizes: tuple[tuple[str, int], ...] = (("test", 10000), ("train", 20000), ("val", 4000))
    same_frame_intruders: float = 0.5
    x0_from_intruder: float = 0.5

    @classmethod
    def from_config(cls, section: dict[str, Any]) -> "TrackletSettings":
        values = dict(section)
        if "sizes" in values:
            values["sizes"] = tuple(sorted(dict(values["sizes"]).items()))
        return settings_from_section(cls, values)

    def size(self, split: str) -> int:
        return dict(self.sizes)[split]


@dataclass(frozen=True)
class CropIndex:
    """The crops of one split, sorted by (identity, frame), with lookup tables.

    Every lookup the generator makes is a gather in a dense table (no binary search):
    ``dense`` maps (identity rank, frame) to a position, ``back_run`` says how many
    consecutive frames of its identity end at a position, ``rank_start``/``rank_stop`` bound
    an identity's positions and ``frame_start``/``frame_stop`` the slice of ``frame_order``
    holding one (sequence, frame).
    """

    seq_names: tuple[str, ...]
    seq: np.ndarray  # int32 code into seq_names
    crop_index: np.ndarray  # int64 row in the sequence's crops/features file
    frame: np.ndarray  # int32
    id: np.ndarray  # int32 gt id within the sequence
    rank: np.ndarray  # int32 dense rank of each position's identity, 0..identities-1
    stride: int  # frames per row of the dense tables (the largest frame + 1)
    dense: np.ndarray  # int32 position of (rank * stride + frame), -1 where no crop
    back_run: np.ndarray  # int32 consecutive frames of the identity ending here (>= 1)
    rank_start: np.ndarray  # int32 first position of each identity rank
    rank_stop: np.ndarray  # int32 one past its last position
    frame_order: np.ndarray  # int32 positions sorted by (seq, frame)
    frame_start: np.ndarray  # int32 slice of frame_order for (seq * stride + frame)
    frame_stop: np.ndarray  # int32

    def __len__(self) -> int:
        return len(self.frame)


def build_index(crops: pd.DataFrame, split_table: pd.DataFrame, split: str) -> CropIndex:
    """``crops``: columns seq, frame, id, crop_index of every sequence (any order)."""
    wanted = split_table[split_table["split"] == split]
    if wanted.empty:
        raise TrackletError(f"the identity split has no {split!r} identities")
    keep = pd.MultiIndex.from_frame(crops[["seq", "id"]]).isin(
        pd.MultiIndex.from_frame(wanted[["seq", "id"]]))
    rows = crops[keep]
    seq_names = tuple(sorted(rows["seq"].unique()))
    seq = pd.Categorical(rows["seq"], categories=seq_names).codes.astype(np.int32)
    ident = rows["id"].to_numpy(np.int64)
    identity = seq.astype(np.int64) * (1 << 24) + ident
    frame = rows["frame"].to_numpy(np.int32)
    key = identity * _BIG + frame
    order = np.argsort(key, kind="stable")
    seq, identity, frame, key = seq[order], identity[order], frame[order], key[order]
    if len(key) and (np.diff(key) == 0).any():
        raise TrackletError("two crops of one identity in one frame: the crops are corrupt")
    n = len(frame)
    positions = np.arange(n, dtype=np.int32)
    new_identity = np.r_[True, identity[1:] != identity[:-1]] if n else np.zeros(0, bool)
    rank = (np.cumsum(new_identity) - 1).astype(np.int32)
    identities = int(rank[-1]) + 1 if n else 0
    stride = int(frame.max()) + 1 if n else 1
    # identities x frames int32 each: 2 MB for 500 identities x 1050 frames.
    dense = np.full(identities * stride, -1, np.int32)
    dense[rank.astype(np.int64) * stride + frame] = positions
    run_begins = np.r_[True, np.diff(key) != 1] if n else np.zeros(0, bool)
    back_run = positions - np.maximum.accumulate(np.where(run_begins, positions, 0)) + 1
    rank_start = positions[new_identity]
    rank_stop = np.r_[rank_start[1:], n].astype(np.int32)
    frame_slot = seq.astype(np.int64) * stride + frame
    frame_order = np.argsort(frame_slot, kind="stable").astype(np.int32)
    counts = np.bincount(frame_slot, minlength=len(seq_names) * stride)
    frame_stop = np.cumsum(counts).astype(np.int32)
    return CropIndex(seq_names=seq_names, seq=seq,
                     crop_index=rows["crop_index"].to_numpy(np.int64)[order], frame=frame,
                     id=rows["id"].to_numpy(np.int32)[order], rank=rank,
                     stride=stride, dense=dense, back_run=back_run.astype(np.int32),
                     rank_start=rank_start, rank_stop=rank_stop, frame_order=frame_order,
                     frame_start=(frame_stop - counts).astype(np.int32),
                     frame_stop=frame_stop)


@lru_cache(maxsize=64)
def _subsets(slots: int, size: int) -> np.ndarray:
    """(C(slots, size), size) int32: every sorted subset of ``size`` of range(slots)."""
    return np.array(list(combinations(range(slots), size)), np.int32).reshape(-1, size)


def _distinct_slots(rng: np.random.Generator, slots: int, counts: np.ndarray,
                    width: int) -> np.ndarray:
    """(width, len(counts)) slots, sorted down each column: ``counts[i]`` distinct uniformly
    chosen ones for row i, then the sentinel ``slots`` (which sorts last).

    A uniform index into the table of all subsets of each size (C(15, 4) = 1365 rows for
    the defaults); where that table would be large, one slot at a time, redrawing
    collisions.
    """
    chosen = np.full((width, len(counts)), slots, np.int32)
    for size in range(1, min(width, int(counts.max()) if len(counts) else 0) + 1):
        rows = np.flatnonzero(counts == size)
        if comb(slots, size) <= _SUBSET_TABLE_LIMIT:
            table = _subsets(slots, size)
            chosen[:size, rows] = table[rng.integers(len(table), size=len(rows))].T
            continue
        for j in range(size):
            todo = rows
            while len(todo):
                pick = rng.integers(slots, size=len(todo), dtype=np.int32)
                clash = (chosen[:j, todo] == pick).any(axis=0)
                chosen[j, todo[~clash]] = pick[~clash]
                todo = todo[clash]
        chosen[:, rows] = np.sort(chosen[:, rows], axis=0)
    return chosen


@dataclass(frozen=True)
class _Jumps:
    """Frame steps of agent runs: ``slot[k, i]`` is the index n of a d_n of run i (sorted
    down the column; the sentinel ``length - 1`` where unused), ``gap[k, i]`` that d_n."""

    slot: np.ndarray  # (K, count) int32
    gap: np.ndarray  # (K, count) int32, 1 where unused


def _has_jumps(formulation: int, positive: bool) -> bool:
    return formulation in (3, 5) or (formulation == 2 and positive)


def _jumps(count: int, length: int, formulation: int, positive: bool,
           settings: TrackletSettings, rng: np.random.Generator) -> _Jumps:
    """The random frame steps of ``count`` agent runs of ``length`` crops (formulations
    with steps only, see :func:`_has_jumps`).

    For positives the run is x0..xT (d_0 first), for negatives x1..xT.
    """
    slots = length - 1
    if formulation == 2 and positive:
        return _Jumps(slot=np.zeros((1, count), np.int32),
                      gap=rng.integers(1, settings.F + 1, size=(1, count), dtype=np.int32))
    width = min(settings.S, slots)
    steps = rng.integers(1, width + 1, size=count)
    slot = _distinct_slots(rng, slots, steps, width)
    gap = rng.integers(2, settings.F + 1, size=(width, count), dtype=np.int32)
    gap[slot == slots] = 1
    return _Jumps(slot=slot, gap=gap)


def _run_positions(start: np.ndarray, length: int, bases: list[np.ndarray] | None = None,
                   offsets: np.ndarray | None = None) -> np.ndarray:
    """(count, length) int32 positions of runs whose x at element 0 is ``start``.

    A segment of consecutive frames holds consecutive positions: element e of the segment
    that begins at element ``offsets[k]`` is at ``bases[k] - e`` (segment 0: ``start``).
    Unused segments begin at ``length``; each segment adds its change of base from its
    first element on (one scatter, one running sum).
    """
    column = np.arange(length, dtype=np.int32)
    if not bases:
        return start[:, None] - column
    steps = np.zeros((len(start), length + 1), np.int32)
    steps[:, 0] = start
    row_begins = np.arange(0, steps.size, length + 1)
    flat_steps = steps.reshape(-1)
    previous = start
    for base, offset in zip(bases, offsets):
        flat_steps[row_begins + offset] = base - previous
        previous = base
    return np.cumsum(steps[:, :length], axis=1, dtype=np.int32) - column


def _agent_runs(index: CropIndex, count: int, length: int, formulation: int, positive: bool,
                settings: TrackletSettings, rng: np.random.Generator,
                what: str) -> tuple[np.ndarray, np.ndarray]:
    """(count, length) int32 positions of runs of one identity with the formulation's frame
    steps, most recent first, and each run's number of steps d_n > 1.

    Runs without steps are drawn uniformly from the positions that end ``length``
    consecutive frames. Runs with steps are rejection-sampled (a uniform first crop and
    random steps, kept when every segment of consecutive frames exists): a check costs one
    gather per segment, not per element. Raises :class:`TrackletError` when the split
    cannot supply them.
    """
    def fail(detail: str) -> TrackletError:
        return TrackletError(
            f"formulation {_roman(formulation)} needs {what}: runs of {length} crops of "
            f"one identity (T={settings.T}, frame steps up to F={settings.F}); {detail}. "
            f"The longest run of consecutive frames here is {_longest_run(index)}: lower "
            "tracklets.T or crops.min_visibility, or use longer sequences")

    if not _has_jumps(formulation, positive):
        valid = np.flatnonzero(index.back_run >= length).astype(np.int32)
        if len(valid) == 0:
            raise fail("there is none")
        start = valid[rng.integers(len(valid), size=count)]
        return _run_positions(start, length), np.zeros(count, np.int8)
    found: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    have, tries, drawn = 0, 0, 0
    while have < count:
        rate = have / drawn if have else 0.5
        batch = max(1024, int(1.1 * (count - have) / rate))
        start = rng.integers(len(index), size=batch, dtype=np.int32)
        jumps = _jumps(batch, length, formulation, positive, settings, rng)
        offsets = jumps.slot + 1  # the element each later segment begins with
        row = index.rank[start] * np.int32(index.stride)
        frame = index.frame[start]
        ok = index.back_run[start] >= offsets[0]
        bases = np.empty_like(offsets)
        for k in range(len(offsets)):
            end = offsets[k + 1] if k + 1 < len(offsets) else length
            frame = frame - jumps.gap[k]  # f0 less the steps d_n > 1 up to segment k
            top_frame = frame - (offsets[k] - (k + 1))  # and the steps of one frame before it
            used = end > offsets[k]
            top = index.dense[row + np.where(used, np.maximum(top_frame, 0), 0)]
            ok &= ~used | ((top_frame >= 1) & (top >= 0)
                           & (index.back_run[top] >= end - offsets[k]))
            bases[k] = top + offsets[k]
        keep = np.flatnonzero(ok)
        steps = (jumps.gap[:, keep] > 1).sum(axis=0).astype(np.int8)
        found.append((start[keep], bases[:, keep], offsets[:, keep], steps))
        have += len(keep)
        drawn += batch
        tries += 1
        if tries >= 200 or (tries >= 5 and have == 0):
            raise fail(f"only {have} of {drawn} random draws fit")
    start = np.concatenate([part[0] for part in found])[:count]
    bases = np.concatenate([part[1] for part in found], axis=1)[:, :count]
    offsets = np.concatenate([part[2] for part in found], axis=1)[:, :count]
    steps = np.concatenate([part[3] for part in found])[:count]
    return _run_positions(start, length, list(bases), offsets), steps


def _longest_run(index: CropIndex) -> int:
    return int(index.back_run.max()) if len(index) else 0


def _other_identity(index: CropIndex, avoid: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A uniformly drawn crop whose identity rank differs from ``avoid`` (element-wise)."""
    if len(index.rank_start) < 2:
        raise TrackletError("negatives and intruders need at least two identities in the split")
    pick = rng.integers(len(index), size=avoid.shape, dtype=np.int32)
    clash = np.flatnonzero(index.rank[pick] == avoid)
    while len(clash):
        pick[clash] = rng.integers(len(index), size=len(clash), dtype=np.int32)
        clash = clash[index.rank[pick[clash]] == avoid[clash]]
    return pick


def _same_frame_other(index: CropIndex, like: np.ndarray, avoid: np.ndarray,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A crop of another identity in the same sequence and frame as ``like`` (if any)."""
    slot = index.seq[like].astype(np.int64) * index.stride + index.frame[like]
    lo, hi = index.frame_start[slot], index.frame_stop[slot]
    pick = np.full(like.shape, -1, np.int32)
    todo = np.arange(len(like))
    for _ in range(4):
        if not len(todo):
            break
        choice = lo[todo] + (rng.random(len(todo)) * (hi[todo] - lo[todo])).astype(np.int32)
        candidate = index.frame_order[choice]
        good = index.rank[candidate] != avoid[todo]
        pick[todo[good]] = candidate[good]
        todo = todo[~good]
    return pick, pick >= 0


def _roman(formulation: int) -> str:
    return ("I", "II", "III", "IV", "V")[formulation - 1]


@dataclass(frozen=True)
class TrackletArrays:
    positions: np.ndarray  # (M, T+1) int32 positions into the CropIndex
    label: np.ndarray  # (M,) int8
    intruders: np.ndarray  # (M,) int8
    steps: np.ndarray  # (M,) int8
    gap0: np.ndarray  # (M,) int32


def generate(index: CropIndex, formulation: int, size: int, settings: TrackletSettings,
             rng: np.random.Generator) -> TrackletArrays:
    """A balanced, shuffled set of ``size`` tracklets (``size // 2`` of each label)."""
    if formulation not in FORMULATIONS:
        raise ValueError(f"formulation must be one of {FORMULATIONS}")
    T = settings.T
    n_pos = size // 2
    n_neg = size - n_pos
    positives, pos_steps = _agent_runs(index, n_pos, T + 1, formulation, True, settings, rng,
                                       "positive tracklets")
    history, neg_steps = _agent_runs(index, n_neg, T, formulation, False, settings, rng,
                                     "negative tracklets' agent histories")
    positions = np.empty((size, T + 1), np.int32)
    positions[:n_pos] = positives
    positions[n_pos:, 1:] = history
    agent = index.rank[positions[:, 1]]  # the agent of every row, before any intruder
    positions[n_pos:, 0] = _other_identity(index, agent[n_pos:], rng)
    steps = np.concatenate([pos_steps, neg_steps])
    is_positive = np.r_[np.ones(n_pos, bool), np.zeros(n_neg, bool)]
    intruders = np.zeros(size, np.int8)
    intruder_at_x1 = np.zeros(size, bool)
    intruder_cells = np.zeros(0, np.int64)
    if formulation in (4, 5):
        count = rng.integers(1, settings.N + 1, size=size)
        chosen = _distinct_slots(rng, T, count, settings.N)
        used = chosen < T
        rows = np.nonzero(used)[1]
        flat_positions = positions.reshape(-1)  # a view: (row, column) is row * (T+1) + column
        cells = rows * (T + 1) + chosen[used] + 1  # x1..xT
        intruders = count.astype(np.int8)
        intruder_at_x1 = chosen[0] == 0
        avoid = agent[rows]
        replacement = _other_identity(index, avoid, rng)
        same = np.flatnonzero(rng.random(len(rows)) < settings.same_frame_intruders)
        if len(same):
            near, ok = _same_frame_other(index, flat_positions[cells[same]], avoid[same], rng)
            replacement[same[ok]] = near[ok]
        flat_positions[cells] = replacement
        intruder_cells = cells
        # Negatives may ask about one of their own intruders (a different crop of that
        # person): the x0 shares an identity with an intruder.
        neg_rows = np.flatnonzero(~is_positive & (rng.random(size) < settings.x0_from_intruder))
        if len(neg_rows):
            _x0_from_intruders(index, positions, neg_rows, chosen[0, neg_rows], agent, rng)
        # An intruder may have been drawn as the very crop another negative asks about.
        _x0_outside_history(index, positions, np.flatnonzero(~is_positive), agent, rng)
    _check_labels(index, positions, agent, is_positive, intruder_cells, T)
    gap0 = np.where(is_positive & ~intruder_at_x1,
                    index.frame[positions[:, 0]] - index.frame[positions[:, 1]], 0)
    order = rng.permutation(size)
    return TrackletArrays(positions=np.take(positions, order, axis=0),
                          label=is_positive.astype(np.int8)[order], intruders=intruders[order],
                          steps=steps[order], gap0=gap0.astype(np.int32)[order])


def _x0_from_intruders(index: CropIndex, positions: np.ndarray, rows: np.ndarray,
                       first_slot: np.ndarray, agent: np.ndarray,
                       rng: np.random.Generator) -> None:
    """x0 of the negatives ``rows``: a crop of the identity of their first intruder (at
    history slot ``first_slot``) that is none of the row's history crops, so the query is a
    different observation of that person, not the intruder's own crop again. An identity
    whose every crop is in the history gives another identity's crop instead."""
    intruder_rank = index.rank[positions[rows, first_slot + 1]]
    lo, hi = index.rank_start[intruder_rank], index.rank_stop[intruder_rank]
    positions[rows, 0] = lo + (rng.random(len(rows)) * (hi - lo)).astype(np.int32)
    todo = np.arange(len(rows))
    for attempt in range(16):
        todo = todo[(positions[rows[todo], 1:] == positions[rows[todo], :1]).any(axis=1)]
        if not len(todo):
            return
        if attempt < 8:
            draw = (rng.random(len(todo)) * (hi[todo] - lo[todo])).astype(np.int32)
            positions[rows[todo], 0] = lo[todo] + draw
        else:  # every crop of that identity may be in the history
            positions[rows[todo], 0] = _other_identity(index, agent[rows[todo]], rng)
    raise TrackletError("could not draw an x0 outside the history of "  # pragma: no cover
                        f"{len(todo)} negatives")


def _x0_outside_history(index: CropIndex, positions: np.ndarray, rows: np.ndarray,
                        agent: np.ndarray, rng: np.random.Generator) -> None:
    """Negatives ``rows`` whose x0 is one of their own history crops get another
    identity's crop as x0 (a query is never an observation the agent already holds)."""
    clash = rows[(positions[rows, 1:] == positions[rows, :1]).any(axis=1)]
    for _ in range(16):
        if not len(clash):
            return
        positions[clash, 0] = _other_identity(index, agent[clash], rng)
        clash = clash[(positions[clash, 1:] == positions[clash, :1]).any(axis=1)]
    raise TrackletError("could not draw an x0 outside the history of "  # pragma: no cover
                        f"{len(clash)} negatives")


def _check_labels(index: CropIndex, positions: np.ndarray, agent: np.ndarray,
                  is_positive: np.ndarray, intruder_cells: np.ndarray, T: int) -> None:
    """The mode rule holds. Runs are of the agent alone by construction, so it suffices that
    no intruder is the agent, fewer than T/2 elements are intruders (the agent is the strict
    mode) and x0 is the agent exactly in positives. A generator bug, not bad input, if not.
    """
    rows = intruder_cells // (T + 1)
    intruder_rank = index.rank[positions.reshape(-1)[intruder_cells]]
    if (2 * np.bincount(rows, minlength=len(positions)).max(initial=0) >= T
            or (intruder_rank == agent[rows]).any()
            or ((index.rank[positions[:, 0]] == agent) != is_positive).any()):
        raise AssertionError("generated labels disagree with the mode rule")  # pragma: no cover


def to_table(index: CropIndex, arrays: TrackletArrays) -> pa.Table:
    width = arrays.positions.shape[1]
    flat = arrays.positions.ravel()
    seq_names = np.asarray(index.seq_names, dtype=object)

    def fixed(values: np.ndarray, kind: pa.DataType) -> pa.FixedSizeListArray:
        return pa.FixedSizeListArray.from_arrays(pa.array(values, type=kind), width)

    return pa.table({
        "label": pa.array(arrays.label, pa.int8()),
        "seq": fixed(seq_names[index.seq[flat]], pa.string()),
        "crop_index": fixed(index.crop_index[flat], pa.int64()),
        "frame": fixed(index.frame[flat], pa.int32()),
        "id": fixed(index.id[flat], pa.int32()),
        "intruders": pa.array(arrays.intruders, pa.int8()),
        "steps": pa.array(arrays.steps, pa.int8()),
        "gap0": pa.array(arrays.gap0, pa.int32()),
    })


def write_tracklets(path: str | Path, table: pa.Table) -> None:
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def read_tracklets(path: str | Path) -> pd.DataFrame:
    return pq.read_table(path).to_pandas()


def set_seed(seed: int, set_name: str) -> np.random.SeedSequence:
    """Each set (e.g. TR4) has its own stream: one set can be rebuilt alone, identically."""
    kind = "".join(c for c in set_name if c.isalpha())
    formulation = int(set_name[len(kind):])
    return np.random.SeedSequence([seed, list(SET_SPLITS).index(kind), formulation, 0x7C])


def summarise(name: str, table: pd.DataFrame, settings: TrackletSettings) -> dict[str, Any]:
    """One row of results/tracklets/summary.csv."""
    frames = np.stack(table["frame"].to_numpy())
    seqs = np.stack(table["seq"].to_numpy())
    ids = np.stack(table["id"].to_numpy())
    same_seq = seqs[:, :-1] == seqs[:, 1:]
    same_id = same_seq & (ids[:, :-1] == ids[:, 1:])
    gaps = (frames[:, :-1] - frames[:, 1:])[same_id]
    identities = len(set(zip(seqs.ravel(), ids.ravel())))
    row: dict[str, Any] = {
        "set": name, "tracklets": len(table), "positives": int((table["label"] == 1).sum()),
        "negatives": int((table["label"] == 0).sum()), "identities": identities,
        "sequences": len(set(seqs.ravel())),
        "cross_sequence": int((seqs != seqs[:, 1:2]).any(axis=1).sum()),
        "gap_1": int((gaps == 1).sum()), "gap_2_4": int(((gaps >= 2) & (gaps <= 4)).sum()),
        "gap_5_8": int(((gaps >= 5) & (gaps <= 8)).sum()),
        "gap_9_F": int(((gaps >= 9) & (gaps <= settings.F)).sum()),
    }
    for k in range(settings.N + 1):
        row[f"intruders_{k}"] = int((table["intruders"] == k).sum())
    for k in range(settings.S + 1):
        row[f"steps_{k}"] = int((table["steps"] == k).sum())
    return row


def load_crop_table(crop_paths: list[str | Path]) -> pd.DataFrame:
    """seq, frame, id, crop_index of every crop of the given sequences' crops files."""
    from msdoas.crops import read_crop_meta
    parts = []
    for path in crop_paths:
        meta = read_crop_meta(path)[["seq", "frame", "id"]]
        meta["crop_index"] = np.arange(len(meta), dtype=np.int64)
        parts.append(meta)
    return pd.concat(parts, ignore_index=True)


def build_set(set_name: str, crops: pd.DataFrame, split_table: pd.DataFrame,
              settings: TrackletSettings, seed: int) -> pa.Table:
    """One named set, e.g. ``TR4``: formulation IV from the train identities."""
    kind = "".join(c for c in set_name if c.isalpha())
    if kind not in SET_SPLITS or not set_name[len(kind):].isdigit():
        raise ValueError(f"set names are TR1..TR5, VAL1..VAL5, TS1..TS5, not {set_name!r}")
    formulation = int(set_name[len(kind):])
    split = SET_SPLITS[kind]
    index = build_index(crops, split_table, split)
    try:
        arrays = generate(index, formulation, settings.size(split), settings,
                          np.random.default_rng(set_seed(seed, set_name)))
    except TrackletError as exc:
        raise TrackletError(f"{set_name} ({split} identities): {exc}") from None
    return to_table(index, arrays)


# --------------------------------------------------------------------------- stage entries


def make_tracklet_set(set_name: str, crop_paths: list[Path], split_path: Path, out: Path,
                      settings: TrackletSettings, seed: int) -> pa.Table:
    """Stage tracklets: one named set (e.g. TR4) from the crops files, to Parquet."""
    import logging
    import time
    crops = load_crop_table(crop_paths)
    split = pd.read_parquet(split_path)
    started = time.perf_counter()
    table = build_set(set_name, crops, split, settings, seed)
    elapsed = time.perf_counter() - started
    write_tracklets(out, table)
    logging.getLogger(__name__).info(
        "%s: %d tracklets (%d positive) in %.2f s, %.0f tracklets/s", set_name,
        table.num_rows, int(pd.Series(table.column("label").to_numpy()).sum()), elapsed,
        table.num_rows / max(elapsed, 1e-9))
    return table


def summarise_sets(set_paths: list[Path], out: Path, settings: TrackletSettings
                   ) -> pd.DataFrame:
    """Stage tracklet-summary: one row per set (counts, balance, gaps, intruders, steps)."""
    summary = pd.DataFrame([summarise(Path(p).stem, read_tracklets(p), settings)
                            for p in set_paths])
    with atomic_path(out) as tmp:
        summary.to_csv(tmp, index=False)
    return summary
