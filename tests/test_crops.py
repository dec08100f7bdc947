"""Crops (msdoas.crops): which gt rows, clipping, pixels, the Parquet schema and the stage."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from msdoas.crops import (CROP_BYTES, CropSettings, clip_boxes, crop_sequence,
                          extract_crops, read_crop_meta, read_crop_pixels, select_rows,
                          write_crops)
from msdoas.errors import MotFormatError
from msdoas.mot.formats import GT_COLUMNS
from msdoas.mot.sequences import load_sequence


def _gt(rows: list[tuple]) -> pd.DataFrame:
    return pd.DataFrame(rows, columns=GT_COLUMNS)


def test_select_rows_rule():
    gt = _gt([(1, 1, 1, 1, 10, 20, 1, 1, 0.3),   # kept: pedestrian at the threshold
              (1, 2, 1, 1, 10, 20, 1, 1, 0.2999),  # dropped: just below
              (1, 3, 1, 1, 10, 20, 0, 1, 1.0),   # dropped: pedestrian not considered
              (1, 4, 1, 1, 10, 20, 0, 7, 1.0),   # static person: only if class 7 is asked
              (1, 5, 1, 1, 10, 20, 1, 2, 1.0)])  # person on vehicle: never asked here
    assert select_rows(gt, [1], 0.3)["id"].tolist() == [1]
    assert select_rows(gt, [1, 7], 0.3)["id"].tolist() == [1, 4]
    assert select_rows(gt, [1], 0.0)["id"].tolist() == [1, 2]


def test_clip_boxes_to_the_image():
    boxes = clip_boxes(np.array([1.0, -9.0, 95.5]), np.array([1.0, 5.0, 40.0]),
                       np.array([10.0, 20.0, 30.0]), np.array([20.0, 10.0, 100.0]), 100, 50)
    # 1-based x=1 is column 0; the second box starts left of the image, the third runs off
    # the right and bottom borders.
    assert boxes.tolist() == [[0, 0, 10, 20], [0, 4, 10, 14], [94, 39, 100, 50]]


@pytest.fixture(scope="module")
def train_crops(small_synth):
    root, _, plans, _ = small_synth
    seq = load_sequence(root / "train" / f"{plans[0].name}-FRCNN")
    meta, pixels = extract_crops(seq, [1], 0.25, progress=False)
    return seq, meta, pixels


def test_crops_match_the_kept_gt_rows_and_their_pixels(train_crops, tmp_path):
    seq, meta, pixels = train_crops
    kept = select_rows(seq.read_gt(), [1], 0.25)
    assert len(meta) == len(kept) and len(meta) > 100
    assert (meta["visibility"] >= 0.25).all() and meta["seq"].unique().tolist() == [seq.base]
    assert pixels.shape == (len(meta), 128, 64, 3) and pixels.dtype == np.uint8
    # Re-cut one crop by hand: same box, same frame, RGB.
    k = len(meta) // 2
    row = meta.iloc[k]
    image = cv2.imread(str(seq.image_path(int(row["frame"]))))
    x0, y0, x1, y1 = clip_boxes(*(np.array([row[c]]) for c in "xywh"), seq.info.im_width,
                                seq.info.im_height)[0]
    expected = cv2.cvtColor(cv2.resize(image[y0:y1, x0:x1], (64, 128),
                                       interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(pixels[k], expected)

    path = tmp_path / "crops.parquet"
    write_crops(path, meta, pixels)
    schema = pq.read_schema(path)
    assert schema.names == ["seq", "frame", "id", "x", "y", "w", "h", "visibility", "pixels"]
    assert schema.field("pixels").type == pa.binary(CROP_BYTES)
    assert schema.field("frame").type == pa.int32()
    pd.testing.assert_frame_equal(read_crop_meta(path), meta)
    np.testing.assert_array_equal(read_crop_pixels(path), pixels)
    np.testing.assert_array_equal(read_crop_pixels(path, np.array([3, 1])), pixels[[3, 1]])
    assert len(pd.read_parquet(path)) == len(meta)  # plain pandas reads it too


def test_missing_frame_image_is_named(small_synth, tmp_path):
    import shutil
    root, _, plans, _ = small_synth
    copy = tmp_path / "SEQ-FRCNN"
    shutil.copytree(root / "train" / f"{plans[0].name}-FRCNN", copy)
    (copy / "img1" / "000007.jpg").unlink()
    with pytest.raises(MotFormatError, match="000007.jpg"):
        extract_crops(load_sequence(copy), [1], 0.0, progress=False)


def test_crop_sequence_cuts_what_its_settings_ask(small_synth, tmp_path):
    root, _, plans, _ = small_synth
    folder = root / "train" / f"{plans[0].name}-FRCNN"
    settings = CropSettings.from_config({"classes": [1], "min_visibility": 0.6})
    assert settings == CropSettings(classes=(1,), min_visibility=0.6)
    meta = crop_sequence(folder, tmp_path / "c.parquet", settings, progress=False)
    want, pixels = extract_crops(load_sequence(folder), [1], 0.6, progress=False)
    pd.testing.assert_frame_equal(meta, want)
    pd.testing.assert_frame_equal(read_crop_meta(tmp_path / "c.parquet"), want)
    np.testing.assert_array_equal(read_crop_pixels(tmp_path / "c.parquet"), pixels)
    assert (meta["visibility"] >= 0.6).all()
