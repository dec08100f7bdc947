"""Person crops from gt boxes: 64x128 (W x H) RGB, stored in Parquet.

Which rows: pedestrians (class 1) with ``consider != 0``; other classes listed in
``crops.classes`` (e.g. 7, static person, which MOT17 marks ``consider = 0``) are taken
whatever their flag. Rows below ``crops.min_visibility`` are dropped.

Boxes are clipped to the image and the clipped part is resized to 64x128 (no padding):
a person cut by the border keeps what was seen, at the cost of an aspect change. Boxes whose
clipped part is under 2 pixels wide or high are dropped and counted in the log.

Parquet schema of ``results/crops/<seq>.parquet`` (one row per crop, sorted by frame, id):

===========  ==========================  ====================================================
column       type                        meaning
===========  ==========================  ====================================================
seq          string                      sequence (without detector suffix), e.g. SYN-03
frame        int32                       frame number (1-based)
id           int32                       gt identity within the sequence
x, y, w, h   float64                     the gt box as in gt.txt (1-based pixels, unclipped)
visibility   float32                     gt visibility
pixels       fixed_size_binary[24576]    uint8 RGB, row-major shape (128, 64, 3)
===========  ==========================  ====================================================
"""

from __future__ import annotations

import logging
from collections.abc import Sequence as SequenceType
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from msdoas.atomic import atomic_path
from msdoas.config import StageSettings
from msdoas.errors import MotFormatError
from msdoas.mot.formats import PEDESTRIAN
from msdoas.mot.sequences import FrameRange, Sequence, cut_frames, load_sequence

log = logging.getLogger(__name__)

CROP_WIDTH, CROP_HEIGHT = 64, 128
CROP_BYTES = CROP_WIDTH * CROP_HEIGHT * 3
META_COLUMNS = ["seq", "frame", "id", "x", "y", "w", "h", "visibility"]

CROP_SCHEMA = pa.schema([
    ("seq", pa.string()), ("frame", pa.int32()), ("id", pa.int32()),
    ("x", pa.float64()), ("y", pa.float64()), ("w", pa.float64()), ("h", pa.float64()),
    ("visibility", pa.float32()), ("pixels", pa.binary(CROP_BYTES)),
])


@dataclass(frozen=True)
class CropSettings(StageSettings):
    """The ``crops`` section: gt classes cut, and the least visibility kept."""

    classes: tuple[int, ...] = (1,)
    min_visibility: float = 0.3



def crop_sequence(sequence_dir: Path, out: Path, settings: CropSettings,
                  progress: bool = True, frames: FrameRange | None = None) -> pd.DataFrame:
    """Stage crops: the 64x128 crops of one sequence's kept gt rows (of ``frames`` only:
    the learning half of the half protocol), to Parquet."""
    seq = load_sequence(sequence_dir)
    meta, pixels = extract_crops(seq, settings.classes, settings.min_visibility, progress,
                                 frames)
    write_crops(out, meta, pixels)
    log.info("%s: %d crops of %d identities written to %s", seq.base, len(meta),
             meta["id"].nunique(), out)
    return meta


def select_rows(gt: pd.DataFrame, classes: SequenceType[int], min_visibility: float
                ) -> pd.DataFrame:
    """The gt rows that become crops (see the module docstring for the rule)."""
    cls = gt["class"].to_numpy()
    wanted = np.isin(cls, list(classes))
    considered = (gt["consider"].to_numpy() != 0) | (cls != PEDESTRIAN)
    visible = gt["visibility"].to_numpy(np.float64) >= float(min_visibility)
    return gt[wanted & considered & visible]


def clip_boxes(x: np.ndarray, y: np.ndarray, w: np.ndarray, h: np.ndarray, width: int,
               height: int) -> np.ndarray:
    """1-based MOT boxes -> 0-based [x0, y0, x1, y1) integer pixel ranges inside the image."""
    x0 = np.clip(np.floor(x - 1), 0, width).astype(np.int64)
    y0 = np.clip(np.floor(y - 1), 0, height).astype(np.int64)
    x1 = np.clip(np.ceil(x - 1 + w), 0, width).astype(np.int64)
    y1 = np.clip(np.ceil(y - 1 + h), 0, height).astype(np.int64)
    return np.stack([x0, y0, x1, y1], axis=1)


def extract_crops(seq: Sequence, classes: SequenceType[int], min_visibility: float,
                  progress: bool = True, frames: FrameRange | None = None
                  ) -> tuple[pd.DataFrame, np.ndarray]:
    """Read each frame once and cut all its crops: (meta columns, (n, 128, 64, 3) pixels)."""
    gt = cut_frames(seq.read_gt(), frames)
    rows = select_rows(gt, classes, min_visibility).sort_values(["frame", "id"])
    boxes = clip_boxes(rows["x"].to_numpy(), rows["y"].to_numpy(), rows["w"].to_numpy(),
                       rows["h"].to_numpy(), seq.info.im_width, seq.info.im_height)
    large = ((boxes[:, 2] - boxes[:, 0]) >= 2) & ((boxes[:, 3] - boxes[:, 1]) >= 2)
    if (~large).any():
        log.info("%s: %d boxes dropped (under 2 pixels inside the image)", seq.name,
                 int((~large).sum()))
    rows, boxes = rows[large], boxes[large]
    pixels = crops_by_frame(seq, rows["frame"].to_numpy(),
                            rows[["x", "y", "w", "h"]].to_numpy(np.float64), progress,
                            desc=f"crops {seq.base}")
    meta = rows[["frame", "id", "x", "y", "w", "h", "visibility"]].reset_index(drop=True)
    meta.insert(0, "seq", seq.base)
    return meta, pixels


def cut_boxes(image: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """64x128 RGB crops of 0-based [x0, y0, x1, y1) boxes of one decoded BGR frame."""
    out = np.empty((len(boxes), CROP_HEIGHT, CROP_WIDTH, 3), np.uint8)
    for k, (x0, y0, x1, y1) in enumerate(boxes):
        patch = cv2.resize(image[y0:y1, x0:x1], (CROP_WIDTH, CROP_HEIGHT),
                           interpolation=cv2.INTER_AREA)
        out[k] = cv2.cvtColor(patch, cv2.COLOR_BGR2RGB)
    return out


def read_frame(seq: Sequence, frame: int) -> np.ndarray:
    """Decode one frame (BGR), checking it exists and has the size seqinfo.ini gives."""
    path = seq.image_path(frame)
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise MotFormatError(path, None, "frame image missing or unreadable",
                             "restore the image (every frame with boxes needs one)")
    if image.shape[:2] != (seq.info.im_height, seq.info.im_width):
        raise MotFormatError(path, None, f"image is {image.shape[1]}x{image.shape[0]}, "
                             f"seqinfo.ini says {seq.info.im_width}x{seq.info.im_height}",
                             "fix imWidth/imHeight in seqinfo.ini")
    return image


def crops_by_frame(seq: Sequence, frames: np.ndarray, boxes: np.ndarray,
                   progress: bool = False, desc: str = "crops") -> np.ndarray:
    """Crops of 1-based MOT boxes listed with their frames; each frame is decoded once.

    Boxes are clipped to the image; a box with nothing inside keeps a black crop.
    """
    frames = np.asarray(frames)
    clipped = clip_boxes(boxes[:, 0], boxes[:, 1], boxes[:, 2], boxes[:, 3],
                         seq.info.im_width, seq.info.im_height)
    empty = (clipped[:, 2] <= clipped[:, 0]) | (clipped[:, 3] <= clipped[:, 1])
    pixels = np.zeros((len(frames), CROP_HEIGHT, CROP_WIDTH, 3), np.uint8)
    order = np.argsort(frames, kind="stable")
    sorted_frames = frames[order]
    starts = np.flatnonzero(np.r_[True, sorted_frames[1:] != sorted_frames[:-1]]) \
        if len(frames) else np.zeros(0, int)
    ends = np.r_[starts[1:], len(frames)].astype(int)
    for start, end in tqdm(list(zip(starts, ends)), desc=desc, unit="frame",
                           disable=not progress, mininterval=2.0):
        image = read_frame(seq, int(sorted_frames[start]))
        rows = order[start:end]
        rows = rows[~empty[rows]]
        pixels[rows] = cut_boxes(image, clipped[rows])
    return pixels


def write_crops(path: str | Path, meta: pd.DataFrame, pixels: np.ndarray) -> None:
    if pixels.shape != (len(meta), CROP_HEIGHT, CROP_WIDTH, 3) or pixels.dtype != np.uint8:
        raise ValueError(f"pixels must be uint8 of shape ({len(meta)}, 128, 64, 3), "
                         f"got {pixels.dtype} {pixels.shape}")
    columns = {c: pa.array(meta[c].to_numpy(), type=CROP_SCHEMA.field(c).type)
               for c in META_COLUMNS}
    columns["pixels"] = pa.FixedSizeBinaryArray.from_buffers(
        pa.binary(CROP_BYTES), len(meta), [None, pa.py_buffer(np.ascontiguousarray(pixels))])
    table = pa.table(columns, schema=CROP_SCHEMA)
    with atomic_path(path) as tmp:
        # Pixels barely compress (noise, JPEG): LZ4 without a dictionary reads 4-7x
        # faster than zstd for 20% more disk; the small meta columns keep zstd.
        pq.write_table(table, tmp, row_group_size=4096,
                       compression={c: "zstd" for c in META_COLUMNS} | {"pixels": "lz4"},
                       use_dictionary=["seq"])


def read_crop_meta(path: str | Path) -> pd.DataFrame:
    """The crop table without pixels (cheap)."""
    return pq.read_table(path, columns=META_COLUMNS).to_pandas()


def read_crop_pixels(path: str | Path, rows: np.ndarray | None = None) -> np.ndarray:
    """Pixels as a (n, 128, 64, 3) uint8 array, optionally only the given row positions."""
    column = pq.read_table(path, columns=["pixels"]).column("pixels").combine_chunks()
    n = len(column)
    data = np.frombuffer(column.buffers()[1], np.uint8, count=n * CROP_BYTES,
                         offset=column.offset * CROP_BYTES)
    pixels = data.reshape(n, CROP_HEIGHT, CROP_WIDTH, 3)
    return pixels[rows] if rows is not None else pixels.copy()
