"""Appearance features of every detection of a sequence's detector copies, embedded once.

The appearance trackers (msdoas, ssdoas) of all three detector copies of a sequence need the
same kind of features; embedding them in one job per sequence decodes each frame once for
all copies' boxes and keeps torch out of the tracking jobs. Every detection of ``det.txt``
is embedded (not only those above a tracker's score threshold), so a tracker setting never
re-embeds anything.

File ``results/detections/<base>/<sequence>.parquet``, one row per det.txt line, in file order:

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

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from msdoas import mot
from msdoas.atomic import atomic_path
from msdoas.errors import MsdoasError

FEATURE_DIM = 1000  # embedding.FEATURE_DIM, not imported: tracking reads these without torch
BOX_COLUMNS = ["x", "y", "w", "h"]
SCHEMA = pa.schema([("det_row", pa.int64()), ("frame", pa.int32()), ("x", pa.float64()),
                    ("y", pa.float64()), ("w", pa.float64()), ("h", pa.float64()),
                    ("score", pa.float64()),
                    ("feature", pa.list_(pa.float32(), FEATURE_DIM))])


def check_shared_images(copies: list[mot.Sequence]) -> None:
    """Detector copies of one sequence must show the same frames (MOT17 copies do)."""
    first = copies[0]
    for seq in copies[1:]:
        if (seq.info.seq_length, seq.info.im_width, seq.info.im_height) != (
                first.info.seq_length, first.info.im_width, first.info.im_height):
            raise MsdoasError(f"{seq.path}: seqinfo.ini differs from {first.path} "
                              "(length or image size); detector copies must share frames")


def crop_all_copies(copies: list[mot.Sequence], progress: bool = False
                    ) -> tuple[list[pd.DataFrame], np.ndarray]:
    """Each copy's det table and the (n, 128, 64, 3) crops of all of them, in order."""
    from msdoas.crops import crops_by_frame
    check_shared_images(copies)
    dets = [seq.read_det().reset_index(drop=True) for seq in copies]
    frames = np.concatenate([d["frame"].to_numpy() for d in dets]) if dets else np.zeros(0)
    boxes = np.concatenate([d[BOX_COLUMNS].to_numpy(np.float64) for d in dets]) \
        if dets else np.zeros((0, 4))
    pixels = crops_by_frame(copies[0], frames, boxes, progress,
                            desc=f"det crops {copies[0].base}")
    return dets, pixels


def write_detection_features(path: str | Path, det: pd.DataFrame, features: np.ndarray
                             ) -> None:
    if features.shape != (len(det), FEATURE_DIM):
        raise ValueError(f"features must be ({len(det)}, {FEATURE_DIM}), got {features.shape}")
    flat = pa.array(np.ascontiguousarray(features, np.float32).reshape(-1), type=pa.float32())
    table = pa.table({
        "det_row": pa.array(np.arange(len(det), dtype=np.int64)),
        "frame": pa.array(det["frame"].to_numpy(np.int32)),
        **{c: pa.array(det[c].to_numpy(np.float64)) for c in [*BOX_COLUMNS, "score"]},
        "feature": pa.FixedSizeListArray.from_arrays(flat, FEATURE_DIM),
    }, schema=SCHEMA)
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
    if table.schema.names != SCHEMA.names:
        raise MsdoasError(f"{path}: columns {table.schema.names}, expected {SCHEMA.names}; "
                          "delete it and rerun embed_detections")
    stored = table.drop(["feature"]).to_pandas()
    same = (len(stored) == len(det)
            and np.array_equal(stored["frame"].to_numpy(), det["frame"].to_numpy())
            and np.allclose(stored[BOX_COLUMNS].to_numpy(), det[BOX_COLUMNS].to_numpy()))
    if not same:
        raise MsdoasError(f"{path}: its boxes are not those of the det.txt given; the det "
                          "file changed after embedding: rerun embed_detections")
    column = table.column("feature").combine_chunks()
    return column.flatten().to_numpy(zero_copy_only=False).reshape(-1, FEATURE_DIM)
