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
      intruders with probability ``x0_from_intruder`` (the harder case the paper notes).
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

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from msdoas.atomic import atomic_path
from msdoas.errors import MsdoasError

log = logging.getLogger(__name__)

FORMULATIONS = (1, 2, 3, 4, 5)
SET_SPLITS = {"TR": "train", "VAL": "val", "TS": "test"}
_BIG = np.int64(1 << 32)  # key = code * _BIG + frame


class TrackletError(MsdoasError):
    """The identities of a split cannot supply the tracklets a formulation asks for."""


@dataclass(frozen=True)
class TrackletSettings:
    """The ``tracklets`` section of config.yaml."""

    T: int = 15
    F: int = 16
    S: int = 3
    N: int = 4
    sizes: tuple[tuple[str, int], ...] = (("train", 20000), ("val", 4000), ("test", 10000))
    same_frame_intruders: float = 0.5
    x0_from_intruder: float = 0.5

    @classmethod
    def from_config(cls, section: dict[str, Any]) -> "TrackletSettings":
        values = dict(section)
        if "sizes" in values:
            values["sizes"] = tuple(sorted(dict(values["sizes"]).items()))
        return cls(**values)

    def size(self, split: str) -> int:
        return dict(self.sizes)[split]


@dataclass(frozen=True)
class CropIndex:
    """The crops of one split, sorted by (identity, frame), with lookup keys."""

    seq_names: tuple[str, ...]
    seq: np.ndarray  # int32 code into seq_names
    crop_index: np.ndarray  # int64 row in the sequence's crops/features file
    frame: np.ndarray  # int32
    id: np.ndarray  # int32 gt id within the sequence
    identity: np.ndarray  # int64 global identity code (seq, id)
    key: np.ndarray  # identity * _BIG + frame, sorted ascending
    frame_order: np.ndarray  # positions sorted by (seq, frame)
    frame_key: np.ndarray  # (seq * _BIG + frame)[frame_order]
    rank: np.ndarray  # int64 dense rank of each position's identity, 0..identities-1
    stride: int  # frames per identity row of ``dense`` (the largest frame + 1)
    dense: np.ndarray  # int32 position of (rank * stride + frame), -1 where no crop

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
    frame_key_all = seq.astype(np.int64) * _BIG + frame
    frame_order = np.argsort(frame_key_all, kind="stable")
    # A dense (identity, frame) -> position table: run lookups are one gather, not a
    # binary search per element (identities x frames int32: 2 MB for 500 x 1050).
    rank = np.cumsum(np.r_[False, identity[1:] != identity[:-1]]).astype(np.int64)
    stride = int(frame.max()) + 1 if len(frame) else 1
    dense = np.full((int(rank[-1]) + 1 if len(rank) else 0) * stride, -1, np.int32)
    dense[rank * stride + frame] = np.arange(len(frame), dtype=np.int32)
    return CropIndex(seq_names=seq_names, seq=seq,
                     crop_index=rows["crop_index"].to_numpy(np.int64)[order], frame=frame,
                     id=rows["id"].to_numpy(np.int32)[order], identity=identity, key=key,
                     frame_order=frame_order, frame_key=frame_key_all[frame_order],
                     rank=rank, stride=stride, dense=dense)


def _random_subsets(rng: np.random.Generator, slots: int, counts: np.ndarray) -> np.ndarray:
    """(len(counts), slots) mask with ``counts[i]`` distinct uniformly chosen slots per row.

    Draws one slot at a time and redraws collisions: for the few slots chosen here (S, N) it
    is several times cheaper than ranking a random matrix row by row.
    """
    mask = np.zeros((len(counts), slots), bool)
    for j in range(int(counts.max()) if len(counts) else 0):
        rows = np.flatnonzero(counts > j)
        while len(rows):
            pick = rng.integers(slots, size=len(rows))
            free = ~mask[rows, pick]
            mask[rows[free], pick[free]] = True
            rows = rows[~free]
    return mask


def _diffs(count: int, length: int, formulation: int, positive: bool,
           settings: TrackletSettings, rng: np.random.Generator) -> np.ndarray:
    """Frame differences between consecutive elements of the agent's run (count x length-1).

    For positives the run is x0..xT (d_0 first), for negatives x1..xT.
    """
    diffs = np.ones((count, length - 1), np.int32)
    if formulation == 2 and positive:
        diffs[:, 0] = rng.integers(1, settings.F + 1, size=count, dtype=np.int32)
    elif formulation in (3, 5):
        slots = length - 1
        steps = rng.integers(1, min(settings.S, slots) + 1, size=count)
        chosen = _random_subsets(rng, slots, steps)
        diffs[chosen] = rng.integers(2, settings.F + 1, size=int(chosen.sum()), dtype=np.int32)
    return diffs


def _agent_runs(index: CropIndex, count: int, length: int, formulation: int, positive: bool,
                settings: TrackletSettings, rng: np.random.Generator, what: str) -> np.ndarray:
    """(count, length) positions of runs of one identity with the formulation's frame steps.

    Rejection sampling: draw a first (most recent) crop and the steps, keep the draws whose
    every element exists (one gather in the dense (identity, frame) table). Raises
    :class:`TrackletError` when the split cannot supply them.
    """
    found: list[np.ndarray] = []
    have, tries, drawn, accepted = 0, 0, 0, 0
    while have < count:
        rate = accepted / drawn if accepted else 0.5
        batch = max(1024, int(1.1 * (count - have) / rate))
        start = rng.integers(len(index), size=batch)
        diffs = _diffs(batch, length, formulation, positive, settings, rng)
        frames = np.empty((batch, length), np.int64)
        frames[:, 0] = index.frame[start]
        frames[:, 1:] = frames[:, :1] - np.cumsum(diffs, axis=1)
        inside = frames[:, -1] >= 1  # frames decrease along the run
        flat = index.rank[start][:, None] * index.stride + np.maximum(frames, 0)
        pos = index.dense[flat]
        ok = inside & (pos >= 0).all(axis=1)
        found.append(pos[ok].astype(np.int64))
        have += int(ok.sum())
        accepted += int(ok.sum())
        drawn += batch
        tries += 1
        if tries >= 200 or (tries >= 5 and have == 0):
            raise TrackletError(
                f"formulation {_roman(formulation)} needs {what}: runs of {length} crops of "
                f"one identity (T={settings.T}, frame steps up to F={settings.F}); only "
                f"{have} of {drawn} random draws fit. The longest run of consecutive frames "
                f"here is {_longest_run(index)}: lower tracklets.T or crops.min_visibility, "
                "or use longer sequences")
    return np.concatenate(found)[:count]


def _longest_run(index: CropIndex) -> int:
    if len(index) == 0:
        return 0
    breaks = np.flatnonzero(np.diff(index.key) != 1)
    bounds = np.r_[-1, breaks, len(index) - 1]
    return int(np.diff(bounds).max())


def _other_identity(index: CropIndex, avoid: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A uniformly drawn crop whose identity differs from ``avoid`` (element-wise)."""
    if len(np.unique(index.identity)) < 2:
        raise TrackletError("negatives and intruders need at least two identities in the split")
    pick = rng.integers(len(index), size=avoid.shape)
    clash = index.identity[pick] == avoid
    while clash.any():
        pick[clash] = rng.integers(len(index), size=int(clash.sum()))
        clash = index.identity[pick] == avoid
    return pick


def _same_frame_other(index: CropIndex, like: np.ndarray, avoid: np.ndarray,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A crop of another identity in the same sequence and frame as ``like`` (if any)."""
    wanted = index.seq[like].astype(np.int64) * _BIG + index.frame[like]
    lo = np.searchsorted(index.frame_key, wanted, side="left")
    hi = np.searchsorted(index.frame_key, wanted, side="right")
    pick = np.full(like.shape, -1, np.int64)
    for _ in range(4):
        todo = pick < 0
        if not todo.any():
            break
        choice = lo[todo] + np.floor(rng.random(int(todo.sum())) * (hi[todo] - lo[todo]))
        candidate = index.frame_order[choice.astype(np.int64)]
        good = index.identity[candidate] != avoid[todo]
        idx = np.flatnonzero(todo)[good]
        pick[idx] = candidate[good]
    return pick, pick >= 0


def _roman(formulation: int) -> str:
    return ("I", "II", "III", "IV", "V")[formulation - 1]


@dataclass(frozen=True)
class TrackletArrays:
    positions: np.ndarray  # (M, T+1) positions into the CropIndex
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
    positives = _agent_runs(index, n_pos, T + 1, formulation, True, settings, rng,
                            "positive tracklets")
    history = _agent_runs(index, n_neg, T, formulation, False, settings, rng,
                          "negative tracklets' agent histories")
    agent_neg = index.identity[history[:, 0]]
    x0_neg = _other_identity(index, agent_neg, rng)
    negatives = np.concatenate([x0_neg[:, None], history], axis=1)
    positions = np.concatenate([positives, negatives])
    run_frames = index.frame[positions]  # before intruders replace anything
    run_diffs = run_frames[:, :-1] - run_frames[:, 1:]
    run_diffs[n_pos:, 0] = 1  # a negative's x0 is not part of the agent's run
    steps = (run_diffs > 1).sum(axis=1).astype(np.int8)
    is_positive = np.r_[np.ones(n_pos, bool), np.zeros(n_neg, bool)]
    agent = index.identity[positions[:, 1]].copy()
    agent[:n_pos] = index.identity[positives[:, 0]]
    intruder_mask = np.zeros(positions.shape, bool)
    if formulation in (4, 5):
        count = rng.integers(1, settings.N + 1, size=size)
        intruder_mask[:, 1:] = _random_subsets(rng, T, count)
        rows, cols = np.nonzero(intruder_mask)
        avoid = agent[rows]
        replacement = _other_identity(index, avoid, rng)
        same = rng.random(len(rows)) < settings.same_frame_intruders
        if same.any():
            near, ok = _same_frame_other(index, positions[rows[same], cols[same]], avoid[same],
                                         rng)
            chosen = np.flatnonzero(same)[ok]
            replacement[chosen] = near[ok]
        positions[rows, cols] = replacement
        # Negatives may ask about one of their own intruders (a different crop of that
        # person): the x0 shares an identity with an intruder.
        neg_rows = np.flatnonzero(~is_positive & (rng.random(size) < settings.x0_from_intruder))
        if len(neg_rows):
            first = np.argmax(intruder_mask[neg_rows], axis=1)
            intruder_identity = index.identity[positions[neg_rows, first]]
            lo = np.searchsorted(index.key, intruder_identity * _BIG, side="left")
            hi = np.searchsorted(index.key, (intruder_identity + 1) * _BIG, side="left")
            pick = lo + np.floor(rng.random(len(neg_rows)) * (hi - lo)).astype(np.int64)
            positions[neg_rows, 0] = pick
    identity = index.identity[positions]
    label = (identity[:, 0] == _mode(identity[:, 1:])).astype(np.int8)
    expected = is_positive.astype(np.int8)
    if not (label == expected).all():  # pragma: no cover - a generator bug, not bad input
        raise AssertionError("generated labels disagree with the mode rule")
    frames = index.frame[positions]
    gap0 = np.where(is_positive & ~intruder_mask[:, 1], frames[:, 0] - frames[:, 1], 0)
    order = rng.permutation(size)
    return TrackletArrays(positions=positions[order], label=label[order],
                          intruders=intruder_mask.sum(axis=1).astype(np.int8)[order],
                          steps=steps[order], gap0=gap0.astype(np.int32)[order])


def _mode(identity: np.ndarray) -> np.ndarray:
    """Row-wise mode (ties: the smallest code; with N < T/2 the agent never ties)."""
    sorted_ids = np.sort(identity, axis=1)
    n, t = sorted_ids.shape
    # A value held by more than half of a row sits in its sorted middle: the usual case
    # (N < T/2), in one comparison instead of run counting.
    middle = sorted_ids[:, t // 2]
    if ((identity == middle[:, None]).sum(axis=1) * 2 > t).all():
        return middle
    starts = np.ones((n, t), bool)
    starts[:, 1:] = sorted_ids[:, 1:] != sorted_ids[:, :-1]
    run_id = np.cumsum(starts, axis=1) - 1
    counts = np.zeros((n, t), np.int64)
    np.add.at(counts, (np.repeat(np.arange(n), t), run_id.ravel()), 1)
    best_run = np.argmax(counts, axis=1)
    first_of_run = np.argmax(run_id == best_run[:, None], axis=1)
    return sorted_ids[np.arange(n), first_of_run]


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
