"""MOTChallenge file formats: round trips, the tolerated spellings and every error class."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from msdoas.errors import MotFormatError
from msdoas.mot.formats import (RESULT_COLUMNS, SeqInfo, read_det, read_gt, read_results,
                                read_seqinfo, write_det, write_gt, write_results, write_seqinfo)
from msdoas.mot.sequences import load_sequence


def _write(tmp_path: Path, text: str | bytes, name: str = "gt.txt") -> Path:
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


def _gt_frame() -> pd.DataFrame:
    return pd.DataFrame({
        "frame": np.array([1, 1, 2, 3], np.int32), "id": np.array([1, 2, 1, 2], np.int32),
        "x": [10.5, 200.25, 12.0, -5.0], "y": [20.0, 30.0, 21.5, 40.0],
        "w": [30.0, 40.0, 30.0, 50.0], "h": [80.0, 100.0, 80.0, 120.0],
        "consider": np.array([1, 0, 1, 1], np.int8), "class": np.array([1, 7, 1, 1], np.int16),
        "visibility": np.array([1.0, 0.5, 0.25, 0.0], np.float32)})


def test_gt_round_trip(tmp_path):
    gt = _gt_frame()
    path = tmp_path / "gt.txt"
    write_gt(path, gt)
    back = read_gt(path, seq_length=3, image_size=(640, 480))
    # The writer sorts by identity then frame, as MOT17 ships gt.
    expected = gt.sort_values(["id", "frame"], kind="stable").reset_index(drop=True)
    pd.testing.assert_frame_equal(back, expected)
    assert path.read_text().splitlines()[0] == "1,1,10.50,20.00,30.00,80.00,1,1,1.00000"


def test_det_and_results_round_trip(tmp_path):
    det = pd.DataFrame({"frame": np.array([1, 2, 2], np.int32), "x": [1.0, 2.5, 3.0],
                        "y": [4.0, 5.0, 6.0], "w": [7.0, 8.0, 9.0], "h": [10.0, 11.0, 12.0],
                        "score": [0.9, -0.3, 1.7]})
    write_det(tmp_path / "det.txt", det)
    assert len((tmp_path / "det.txt").read_text().splitlines()[0].split(",")) == 10
    pd.testing.assert_frame_equal(read_det(tmp_path / "det.txt"), det)

    res = pd.DataFrame({"frame": np.array([1, 1, 2], np.int32),
                        "id": np.array([3, 1, 1], np.int32), "x": [1.0, 2.0, 3.0],
                        "y": [4.0, 5.0, 6.0], "w": [7.0, 8.0, 9.0], "h": [10.0, 11.0, 12.0],
                        "score": [1.0, 0.5, 0.25]})
    write_results(tmp_path / "res.txt", res)
    back = read_results(tmp_path / "res.txt")
    expected = res.sort_values(["frame", "id"]).reset_index(drop=True)
    pd.testing.assert_frame_equal(back, expected)


def test_empty_det_and_results_are_empty_tables(tmp_path):
    assert len(read_det(_write(tmp_path, "", "det.txt"))) == 0
    assert list(read_results(_write(tmp_path, "\n", "r.txt")).columns) == RESULT_COLUMNS
    write_results(tmp_path / "none.txt", pd.DataFrame(columns=RESULT_COLUMNS))
    assert (tmp_path / "none.txt").read_text() == ""


def test_seqinfo_round_trip(tmp_path):
    info = SeqInfo("SEQ-1", "img1", 14.0, 600, 1920, 1080, ".jpg")
    write_seqinfo(tmp_path / "seqinfo.ini", info)
    assert read_seqinfo(tmp_path / "seqinfo.ini") == info


def test_mot15_gt_reads_as_pedestrians_with_full_visibility(tmp_path):
    path = _write(tmp_path, "1,1,399,182,121,229,1,-1,-1,-1\n2,1,400,182,121,229,0,4.4,5.5,0\n")
    gt = read_gt(path)
    assert gt["class"].tolist() == [1, 1]
    assert gt["visibility"].tolist() == [1.0, 1.0]
    assert gt["consider"].tolist() == [1, 0]


def test_det_accepts_7_and_10_columns(tmp_path):
    seven = read_det(_write(tmp_path, "2,-1,915.8,481.4,93.5,113.6,1\n", "a.txt"))
    ten = read_det(_write(tmp_path, "2,-1,915.8,481.4,93.5,113.6,1,-1,-1,-1\n", "b.txt"))
    pd.testing.assert_frame_equal(seven, ten)
    assert seven.loc[0, "x"] == pytest.approx(915.8)


def test_tolerated_encodings_parse_to_the_same_values(tmp_path):
    plain = "1,1,10,20,30,40,1,1,0.5\n2,1,11,20,30,40,1,1,0.5\n"
    reference = read_gt(_write(tmp_path, plain, "plain.txt"))
    variants = {
        "bom": b"\xef\xbb\xbf" + plain.encode(),
        "crlf": plain.replace("\n", "\r\n").encode(),
        "trailing_comma": plain.replace("\n", ",\n").encode(),
        "blank_lines_and_spaces": ("\n" + plain.replace(",", " , ") + "\n\n").encode(),
    }
    for name, data in variants.items():
        pd.testing.assert_frame_equal(read_gt(_write(tmp_path, data, name)), reference)


GOOD = "1,1,10,20,30,40,1,1,0.5"
BAD_GT = [
    ("1,1,10,20,30,40,1,1", 1, "8 columns"),
    (GOOD + "\n2,1,10,20,30,40,1,1", 2, "8 columns where the first line has 9"),
    (GOOD + "\n2,1,abc,20,30,40,1,1,0.5", 2, "'abc', not a number"),
    (GOOD + "\n2,1,nan,20,30,40,1,1,0.5", 2, "column 3 (x) is 'nan'"),
    (GOOD + "\n2,1,10,inf,30,40,1,1,0.5", 2, "column 4 (y) is 'inf'"),
    (GOOD + "\n11,1,10,20,30,40,1,1,0.5", 2, "beyond seqLength=10"),
    ("0,1,10,20,30,40,1,1,0.5", 1, "frame is below 1"),
    ("1.5,1,10,20,30,40,1,1,0.5", 1, "frame is not an integer"),
    (GOOD + "\n2,1,10,20,0,40,1,1,0.5", 2, "width w <= 0"),
    (GOOD + "\n2,1,10,20,30,-4,1,1,0.5", 2, "height h <= 0"),
    (GOOD + "\n2,0,10,20,30,40,1,1,0.5", 2, "id is below 1"),
    (GOOD + "\n2,1,10,20,30,40,2,1,0.5", 2, "consider flag is not 0 or 1"),
    (GOOD + "\n2,1,10,20,30,40,1,1,1.5", 2, "visibility is outside [0, 1]"),
    (GOOD + "\n" + GOOD, 2, "identity 1 appears twice in frame 1 (first on line 1)"),
    (GOOD + "\n2,1,700,20,30,40,1,1,0.5", 2, "entirely outside the 640x480 image"),
    (GOOD + "\n2,1,-50,20,30,40,1,1,0.5", 2, "entirely outside the 640x480 image"),
    ("", None, "empty file"),
]


@pytest.mark.parametrize("text, line, message", BAD_GT)
def test_malformed_gt_names_file_line_and_fix(tmp_path, text, line, message):
    path = _write(tmp_path, text)
    with pytest.raises(MotFormatError) as info:
        read_gt(path, seq_length=10, image_size=(640, 480))
    error = info.value
    assert error.path == path and error.line == line
    assert message in str(error)
    assert str(error).startswith(f"{path}:{line}" if line else str(path))
    assert "Fix: " in str(error) and error.fix


def test_not_utf8_and_missing_file(tmp_path):
    with pytest.raises(MotFormatError, match="not UTF-8"):
        read_gt(_write(tmp_path, b"1,1,10,20,30,40,1,1,0.5\n\xff\xfe\n"))
    with pytest.raises(MotFormatError, match="file not found"):
        read_det(tmp_path / "nope.txt")


def test_results_reject_duplicate_ids_and_bad_ids(tmp_path):
    row = "1,4,10,20,30,40,1,-1,-1,-1"
    with pytest.raises(MotFormatError, match="appears twice"):
        read_results(_write(tmp_path, row + "\n" + row + "\n", "r.txt"))
    with pytest.raises(MotFormatError, match="id is not an integer"):
        read_results(_write(tmp_path, "1,4.5,10,20,30,40,1,-1,-1,-1\n", "r2.txt"))


SEQINFO = "[Sequence]\nname=S\nimDir=img1\nframeRate=25\nseqLength=3\nimWidth=64\nimHeight=48\nimExt=.jpg\n"


@pytest.mark.parametrize("text, message, line", [
    (SEQINFO.replace("seqLength=3\n", ""), "missing key 'seqLength'", None),
    (SEQINFO.replace("imExt=.jpg\n", "imExt=\n"), "missing key 'imExt'", None),
    (SEQINFO.replace("seqLength=3", "seqLength=three"), "seqLength='three' is not", 5),
    (SEQINFO.replace("imWidth=64", "imWidth=-64"), "imWidth='-64' is not", 6),
    (SEQINFO.replace("[Sequence]", "[Other]"), "no [Sequence] section", None),
    ("name=S\n", "not a valid ini file", 1),
])
def test_malformed_seqinfo(tmp_path, text, message, line):
    path = _write(tmp_path, text, "seqinfo.ini")
    with pytest.raises(MotFormatError) as info:
        read_seqinfo(path)
    assert message in str(info.value) and info.value.line == line


def test_real_gt_round_trips_through_the_writer(real_root, tmp_path):
    seq = load_sequence(real_root / "MOT17-02-FRCNN-mini")
    gt = seq.read_gt()
    write_gt(tmp_path / "gt.txt", gt)
    back = read_gt(tmp_path / "gt.txt")
    key = ["id", "frame"]
    pd.testing.assert_frame_equal(back, gt.sort_values(key).reset_index(drop=True),
                                  check_exact=False, atol=0.005)
