"""MOTChallenge sequences: folders, discovery, detector copies, frame ranges and halves."""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd
import pytest

from msdoas.errors import MotFormatError
from msdoas.mot.sequences import (DETECTORS, cut_frames, discover_sequences, format_frame_range,
                                  halves, load_sequence, parse_frame_range, preferred_detector,
                                  split_detector, unique_sequences)

SEQINFO = "[Sequence]\nname=S\nimDir=img1\nframeRate=25\nseqLength=3\nimWidth=64\nimHeight=48\nimExt=.jpg\n"


def _make_sequence(folder: Path, frames: int = 3, gt: str = "1,1,1,1,10,20,1,1,1\n",
                   images: int | None = None) -> Path:
    (folder / "img1").mkdir(parents=True)
    (folder / "gt").mkdir()
    (folder / "det").mkdir()
    (folder / "seqinfo.ini").write_text(SEQINFO.replace("seqLength=3", f"seqLength={frames}")
                                        .replace("name=S", f"name={folder.name}"))
    (folder / "gt" / "gt.txt").write_text(gt)
    (folder / "det" / "det.txt").write_text("1,-1,1,1,10,20,0.9\n")
    for f in range(1, (frames if images is None else images) + 1):
        (folder / "img1" / f"{f:06d}.jpg").write_bytes(b"jpeg")
    return folder


def test_missing_image_is_named(tmp_path):
    seq = load_sequence(_make_sequence(tmp_path / "S", frames=5, images=2))
    with pytest.raises(MotFormatError) as info:
        seq.check_images()
    assert info.value.path.name == "000003.jpg"
    assert "3 of 5 frames missing" in str(info.value)
    shutil.rmtree(tmp_path / "S" / "img1")
    with pytest.raises(MotFormatError, match="image folder is missing"):
        seq.check_images()


def test_discovery_and_detector_dedup(tmp_path):
    for det in DETECTORS:
        _make_sequence(tmp_path / "train" / f"FOO-02-{det}")
    _make_sequence(tmp_path / "test" / "FOO-01-SDP")
    _make_sequence(tmp_path / "test" / "BAR")
    found = discover_sequences(tmp_path)
    assert [(s.split, s.name) for s in found] == [
        ("train", "FOO-02-DPM"), ("train", "FOO-02-FRCNN"), ("train", "FOO-02-SDP"),
        ("test", "BAR"), ("test", "FOO-01-SDP")]
    assert found[0].base == "FOO-02" and found[0].detector == "DPM"
    unique = unique_sequences(found)
    assert sorted((s.split, s.name) for s in unique) == [
        ("test", "BAR"), ("test", "FOO-01-SDP"), ("train", "FOO-02-FRCNN")]
    assert split_detector("TUD-Campus") == ("TUD-Campus", None)


def test_dedup_refuses_copies_with_different_gt(tmp_path):
    _make_sequence(tmp_path / "train" / "FOO-02-DPM")
    _make_sequence(tmp_path / "train" / "FOO-02-SDP", gt="1,1,1,1,10,21,1,1,1\n")
    with pytest.raises(MotFormatError, match="gt differs"):
        unique_sequences(discover_sequences(tmp_path))


def test_discovery_errors(tmp_path):
    with pytest.raises(MotFormatError, match="dataset root is not a folder"):
        discover_sequences(tmp_path / "missing")
    with pytest.raises(MotFormatError, match="no sequence folders"):
        discover_sequences(tmp_path)


# ------------------------------------------------------------------ the real sample sequences


def test_real_sequences_read_strictly(real_root):
    found = {s.name: s for s in discover_sequences(real_root)}
    assert {"TUD-Campus", "TUD-Stadtmitte", "MOT17-02-FRCNN-mini"} <= set(found)
    for seq in found.values():
        seq.check_images()
        gt, det = seq.read_gt(), seq.read_det()
        assert len(gt) and len(det)
        assert gt["frame"].max() <= seq.info.seq_length
    campus = found["TUD-Campus"].read_gt()
    assert len(campus) == 359 and set(campus["class"]) == {1}
    assert set(campus["visibility"]) == {1.0}
    mot17 = found["MOT17-02-FRCNN-mini"]
    assert mot17.info.im_width == 1920 and mot17.info.seq_length == 4
    gt = mot17.read_gt()
    assert {1, 2, 7, 8} <= set(gt["class"])
    assert (gt.loc[gt["class"] != 1, "consider"] == 0).all()
    assert gt["visibility"].between(0, 1).all()
    assert len(mot17.read_det()) == 51
    # The flat folder has no split: every sequence is its own unique copy.
    assert len(unique_sequences(found.values())) == len(found)


def test_preferred_detector_ranks_frcnn_then_sdp_then_dpm():
    assert preferred_detector(["DPM", "SDP", "FRCNN"]) == "FRCNN"
    assert preferred_detector(["DPM", "SDP"]) == "SDP"
    assert preferred_detector([None, "DPM"]) == "DPM"
    assert preferred_detector(["OTHER", None]) is None


def test_halves_are_bytetracks_val_half_split():
    assert halves(71) == ((1, 36), (37, 71))  # TUD-Campus
    assert halves(600) == ((1, 301), (302, 600))  # MOT17-02: 0-based images 0..300 / 301..599
    with pytest.raises(ValueError, match="no halves"):
        halves(3)


def test_cut_frames_keeps_the_range_and_its_frame_numbers():
    table = pd.DataFrame({"frame": [1, 2, 3, 4, 5], "id": [1, 1, 2, 2, 3]})
    cut = cut_frames(table, (2, 4))
    assert cut["frame"].tolist() == [2, 3, 4] and cut["id"].tolist() == [1, 2, 2]
    assert cut_frames(table, None) is table


@pytest.mark.parametrize("text, expected", [("3:10", (3, 10)), ("all", None), ("5:5", (5, 5))])
def test_frame_ranges_parse_as_the_rules_write_them(text, expected):
    assert parse_frame_range(text) == expected
    assert format_frame_range(expected) == text


@pytest.mark.parametrize("text", ["10:3", "0:4", "3-10", "a:b", ""])
def test_bad_frame_ranges_are_refused(text):
    with pytest.raises(ValueError, match="FIRST:LAST"):
        parse_frame_range(text)
