"""Appearance features on disk and in memory: the crop features, the detection features and
the feature bank the heads read tracklets from.

NumPy and pyarrow only at import (torch is imported by :class:`FeatureBank` alone), so the
tracking jobs read detection features without loading torch.

``results/features/<seq>.parquet``, one row per crop, in the order of
``results/crops/<seq>.parquet``:

=========== ================ ==================================================
column      type             meaning
=========== ================ ==================================================
seq ... visibility           the crop columns without pixels (see crops.py)
crop_index  int64            row of the crop in the crops file
split       string           train, val or test (the identity split)
feature     float32[1000]    the embedding of the crop
=========== ================ ==================================================

``results/detections/<base>/<sequence>.parquet``, one row per det.txt line, in file order:

=========== ================ ==================================================
column      type             meaning
=========== ================ ==================================================
det_row     int64            0-based row of the detection in det.txt (as read)
frame       int32            1-based frame
x, y, w, h  float64          the box, MOTChallenge 1-based pixels
score       float64          the detector's score
feature     float32[1000]    the embedding of the box's 64x128 crop
=========== ================ ==================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from msdoas.atomic import atomic_path
from msdoas.errors import MsdoasError

FEATURE_DIM = 1000  # FC-8 of the embedding (paper Table 1)
BOX_COLUMNS = ["x", "y", "w", "h"]
FEATURE_FIELD = ("feature", pa.list_(pa.float32(), FEATURE_DIM))
FEATURE_SCHEMA_EXTRA = [("crop_index", pa.int64()), ("split", pa.string()), FEATURE_FIELD]
DETECTION_SCHEMA = pa.schema([("det_row", pa.int64()), ("frame", pa.int32()),
                              *((c, pa.float64()) for c in BOX_COLUMNS),
                              ("score", pa.float64()), FEATURE_FIELD])


def _feature_column(features: np.ndarray, rows: int) -> pa.FixedSizeListArray:
    if features.shape != (rows, FEATURE_DIM):
        raise ValueError(f"features must be ({rows}, {FEATURE_DIM}), got {features.shape}")
    flat = pa.array(np.ascontiguousarray(features, np.float32).reshape(-1), type=pa.float32())
    return pa.FixedSizeListArray.from_arrays(flat, FEATURE_DIM)


def _feature_matrix(table: pa.Table) -> np.ndarray:
    """The ``feature`` column as an (n, 1000) float32 array."""
    column = table.column("feature").combine_chunks()
    return column.flatten().to_numpy(zero_copy_only=False).reshape(-1, FEATURE_DIM)


# --------------------------------------------------------------------------- crop features


def write_features(path: str | Path, meta: pd.DataFrame, split: np.ndarray,
                   features: np.ndarray) -> None:
    from msdoas.crops import CROP_SCHEMA, META_COLUMNS
    feature = _feature_column(features, len(meta))
    columns = {c: pa.array(meta[c].to_numpy(), type=CROP_SCHEMA.field(c).type)
               for c in META_COLUMNS}
    columns["crop_index"] = pa.array(np.arange(len(meta), dtype=np.int64))
    columns["split"] = pa.array(split.astype(str), type=pa.string())
    columns["feature"] = feature
    schema = pa.schema([CROP_SCHEMA.field(c) for c in META_COLUMNS] + FEATURE_SCHEMA_EXTRA)
    with atomic_path(path) as tmp:
        pq.write_table(pa.table(columns, schema=schema), tmp, row_group_size=8192)


def read_features(path: str | Path) -> tuple[pd.DataFrame, np.ndarray]:
    """(meta columns, (n, 1000) float32 features) of a features Parquet file."""
    table = pq.read_table(path)
    return table.drop(["feature"]).to_pandas(), _feature_matrix(table)


# --------------------------------------------------------------------------- detection features


def write_detection_features(path: str | Path, det: pd.DataFrame, features: np.ndarray
                             ) -> None:
    feature = _feature_column(features, len(det))
    table = pa.table({
        "det_row": pa.array(np.arange(len(det), dtype=np.int64)),
        "frame": pa.array(det["frame"].to_numpy(np.int32)),
        **{c: pa.array(det[c].to_numpy(np.float64)) for c in [*BOX_COLUMNS, "score"]},
        "feature": feature,
    }, schema=DETECTION_SCHEMA)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def read_detection_features(path: str | Path, det: pd.DataFrame) -> np.ndarray:
    """(len(det), 1000) features of ``det`` (read from the same det.txt), checked to match."""
    path = Path(path)
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise MsdoasError(f"{path}: not a detection features file ({exc}); delete it and "
                          "rerun its rule (embed_detections)") from exc
    if table.schema.names != DETECTION_SCHEMA.names:
        raise MsdoasError(f"{path}: columns {table.schema.names}, expected "
                          f"{DETECTION_SCHEMA.names}; delete it and rerun embed_detections")
    stored = table.drop(["feature"]).to_pandas()
    same = (len(stored) == len(det)
            and np.array_equal(stored["frame"].to_numpy(), det["frame"].to_numpy())
            and np.allclose(stored[BOX_COLUMNS].to_numpy(), det[BOX_COLUMNS].to_numpy()))
    if not same:
        raise MsdoasError(f"{path}: its boxes are not those of the det.txt given; the det "
                          "file changed after embedding: rerun embed_detections")
    return _feature_matrix(table)


# --------------------------------------------------------------------------- feature bank


@dataclass(frozen=True)
class TrackletFeatures:
    """A tracklet set resolved to rows of one feature matrix: (M, T+1) rows and labels."""

    rows: np.ndarray
    label: np.ndarray


class FeatureBank:
    """The features of many sequences in one matrix, addressed by (seq, crop_index)."""

    def __init__(self, features: dict[str, np.ndarray]) -> None:
        import torch
        names = sorted(features)
        self.offset = dict(zip(names, np.cumsum([0] + [len(features[n]) for n in names[:-1]])))
        self.matrix = torch.from_numpy(np.concatenate([features[n] for n in names]))

    @classmethod
    def from_files(cls, paths: list[str | Path], only: set[str] | None = None) -> "FeatureBank":
        features = {}
        for path in paths:
            seq = Path(path).stem
            if only is None or seq in only:
                features[seq] = read_features(path)[1]
        return cls(features)

    def resolve(self, tracklets: pd.DataFrame) -> TrackletFeatures:
        seq = np.stack(tracklets["seq"].to_numpy())
        crop = np.stack(tracklets["crop_index"].to_numpy())
        missing = set(np.unique(seq)) - set(self.offset)
        if missing:
            raise ValueError(f"features missing for sequences {sorted(missing)}")
        offsets = np.vectorize(self.offset.__getitem__, otypes=[np.int64])(seq)
        return TrackletFeatures(rows=offsets + crop,
                                label=tracklets["label"].to_numpy(np.int64))

    def gather(self, rows: np.ndarray):
        """(B, T+1) rows -> x0 features (B, D) and history x1..xT (B, T, D)."""
        import torch
        x = self.matrix[torch.from_numpy(rows)]
        return x[:, 0], x[:, 1:]


def _sequences_named(seq_column) -> set[str]:
    """The distinct sequences of a tracklet table's ``seq`` column (lists of names)."""
    return set(np.unique(seq_column.combine_chunks().flatten().to_numpy(zero_copy_only=False)))


def tracklet_sequences(paths: list[str | Path]) -> set[str]:
    """The sequences whose features some tracklet of these sets names."""
    seqs: set[str] = set()
    for path in paths:
        seqs |= _sequences_named(pq.read_table(path, columns=["seq"]).column("seq"))
    return seqs


def load_tracklet_features(tracklet_paths: list[str | Path], feature_paths: list[str | Path]
                           ) -> tuple[FeatureBank, list[TrackletFeatures]]:
    """A bank of the features these tracklet sets use, and each set resolved to its rows
    (each file read once, only the columns that name features; schema in
    :mod:`msdoas.tracklets`)."""
    tables = [pq.read_table(p, columns=["seq", "crop_index", "label"]) for p in tracklet_paths]
    named = set().union(*(_sequences_named(t.column("seq")) for t in tables))
    bank = FeatureBank.from_files(feature_paths, named)
    return bank, [bank.resolve(t.to_pandas()) for t in tables]
