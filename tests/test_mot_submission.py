"""A MOTChallenge submission zip: its members, their bytes, and what it refuses."""

from __future__ import annotations

import zipfile

import pytest

from msdoas.errors import MotFormatError
from msdoas.mot.submission import pack_submission


def test_a_submission_holds_each_results_file_at_its_root(tmp_path):
    paths = []
    for name in ("MOT17-01-DPM", "MOT17-01-FRCNN"):
        paths.append(tmp_path / "tracking" / f"{name}.txt")
        paths[-1].parent.mkdir(exist_ok=True)
        paths[-1].write_text("1,1,10.0,20.0,30.0,60.0,1,-1,-1,-1\n")
    out = pack_submission(paths, tmp_path / "submission" / "msdoas.zip")
    with zipfile.ZipFile(out) as archive:
        assert archive.namelist() == ["MOT17-01-DPM.txt", "MOT17-01-FRCNN.txt"]
        assert archive.read("MOT17-01-DPM.txt") == paths[0].read_bytes()
    paths[1].write_text("1,1,10.0,20.0\n")  # malformed: stops, naming the file
    with pytest.raises(MotFormatError, match="MOT17-01-FRCNN.txt"):
        pack_submission(paths, tmp_path / "bad.zip")
    assert not (tmp_path / "bad.zip").exists()


def test_a_submission_sorts_its_members_and_refuses_two_files_of_one_name(tmp_path):
    rows = {"MOT17-02-SDP": "2,3,1.0,2.0,3.0,4.0,0.5,-1,-1,-1\n",
            "MOT17-02-DPM": "1,1,10.0,20.0,30.0,60.0,1,-1,-1,-1\n"}
    paths = []
    for name, text in rows.items():
        paths.append(tmp_path / f"{name}.txt")
        paths[-1].write_text(text)
    out = pack_submission(paths, tmp_path / "sorted.zip")
    with zipfile.ZipFile(out) as archive:
        assert archive.namelist() == ["MOT17-02-DPM.txt", "MOT17-02-SDP.txt"]
        assert {n: archive.read(n).decode() for n in archive.namelist()} == {
            f"{name}.txt": text for name, text in rows.items()}
    (tmp_path / "other").mkdir()
    twin = tmp_path / "other" / "MOT17-02-DPM.txt"
    twin.write_text(rows["MOT17-02-DPM"])
    with pytest.raises(MotFormatError, match="two results files share a name"):
        pack_submission([*paths, twin], tmp_path / "twins.zip")
    assert not (tmp_path / "twins.zip").exists()
