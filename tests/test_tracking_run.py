"""The track stage (msdoas.tracking.run): a real sequence's scores pinned, MOTChallenge
folders through the CLI, bad inputs refused naming the line or file, detection features."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from msdoas.head.model import HeadArch, MSDoASHead
from msdoas.metrics.scoring import mot_summary
from msdoas.mot.formats import read_results, write_results
from msdoas.mot.sequences import load_sequence
from msdoas.tracking.run import track_detections
from msdoas.tracking.settings import TrackerSettings
from msdoas.tracking.tracker import Tracker

from conftest import tiny_sequence


def test_tracking_a_real_sequence(real_root, tmp_path):
    """The motion tracker on TUD-Campus, through its results file, scores what it scored
    when this was written: a change of association or track life shows here."""
    seq = load_sequence(real_root / "TUD-Campus")
    det = seq.read_det()
    tracker = Tracker(TrackerSettings(high_score=0.5, low_score=0.1), "motion")
    results = track_detections(tracker, det, None, seq.info.seq_length)
    write_results(tmp_path / "TUD-Campus.txt", results)
    back = read_results(tmp_path / "TUD-Campus.txt", seq.info.seq_length)
    row = mot_summary({"TUD-Campus": (seq.read_gt(), back)}).loc["TUD-Campus"]
    # Motion only: no torch features, so no numeric mode; abs=1e-6 covers float rounding.
    assert row["HOTA"] == pytest.approx(0.467664, abs=1e-6), row
    assert row["IDF1"] == pytest.approx(0.652106, abs=1e-6), row
    assert (row["IDsw"], row["FP"], row["FN"]) == (4, 35, 112), row


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "msdoas", *args], capture_output=True,
                          text=True, timeout=300)



# Without coasting: a frame without detections reports nothing.
SETTINGS = '{"low_score": 0.1, "high_score": 0.5, "min_hits": 1, "coast_frames": 0}'


def test_tracking_handles_empty_frames_outside_boxes_and_one_frame(tmp_path):
    # Frame 2 has no detections; a box reaches past the right edge; another starts left of it.
    lines = ["1,-1,10,10,12,20,0.9", "1,-1,58,20,12,20,0.9", "3,-1,11,10,12,20,0.9",
             "3,-1,-5,5,12,20,0.8"]
    folder = tiny_sequence(tmp_path, "EDGE", 3, lines)
    out = tmp_path / "edge.txt"
    done = _run_cli("track", "--variant", "motion", "--sequence-dir", str(folder),
                    "--settings", SETTINGS, "--out", str(out))
    assert done.returncode == 0, done.stderr
    results = read_results(out)
    assert sorted(results["frame"].unique()) == [1, 3]  # nothing invented in frame 2
    assert results[results["frame"] == 1]["id"].nunique() == 2
    single = tiny_sequence(tmp_path, "ONE", 1, ["1,-1,10,10,12,20,0.9"])
    out = tmp_path / "one.txt"
    done = _run_cli("track", "--variant", "motion", "--sequence-dir", str(single),
                    "--settings", SETTINGS, "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert len(read_results(out)) == 1


@pytest.mark.parametrize("line, problem", [
    ("2,-1,nan,10,12,20,0.9", "replace NaN/inf with a finite number"),
    ("2,-1,10,10,inf,20,0.9", "replace NaN/inf with a finite number"),
    ("2,-1,10,10,0,20,0.9", "box width w <= 0"),
    ("2,-1,500,400,12,20,0.9", "entirely outside the 64x48 image"),
])
def test_tracking_refuses_bad_detections_naming_the_line(tmp_path, line, problem):
    folder = tiny_sequence(tmp_path, "BAD", 3, ["1,-1,10,10,12,20,0.9", line])
    done = _run_cli("track", "--variant", "motion", "--sequence-dir", str(folder),
                    "--settings", SETTINGS, "--out", str(tmp_path / "bad.txt"))
    assert done.returncode != 0
    assert f"{folder / 'det' / 'det.txt'}:2" in done.stderr and problem in done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "bad.txt").exists()


def test_appearance_tracking_reads_the_detection_features(tmp_path):
    """The track stage with the features file embed-detections writes: ssdoas tracks as the
    in-process tracker does; msdoas needs a head, appearance needs features."""
    from msdoas.features import write_detection_features
    from msdoas.head.model import save_head
    from msdoas.tracking.run import track_sequence
    lines = [f"{f},-1,{10 + 2 * f},10,12,20,0.9" for f in range(1, 6)] + \
            [f"{f},-1,{40 - f},20,12,20,0.8" for f in range(1, 6)]
    folder = tiny_sequence(tmp_path, "FEAT", 5, lines)
    det = load_sequence(folder).read_det()
    rng = np.random.default_rng(0)
    features = (rng.normal(0, 0.01, (len(det), 1000))
                + np.where(det["x"].to_numpy() < 30, 0.05, -0.05)[:, None]).astype(np.float32)
    write_detection_features(tmp_path / "FEAT.parquet", det, features)
    out = tmp_path / "ss.txt"
    done = _run_cli("track", "--variant", "ssdoas", "--sequence-dir", str(folder),
                    "--detections", str(tmp_path / "FEAT.parquet"), "--settings", SETTINGS,
                    "--out", str(out))
    assert done.returncode == 0, done.stderr
    settings = TrackerSettings.from_config({"low_score": 0.1, "high_score": 0.5, "min_hits": 1})
    want = track_detections(Tracker(settings, "ssdoas"), det, features, 5)
    got = read_results(out)
    assert len(got) == len(want) == 10 and got["id"].nunique() == 2
    np.testing.assert_allclose(got[["x", "y", "w", "h"]].to_numpy(),
                               want.sort_values(["frame", "id"])[["x", "y", "w", "h"]],
                               atol=0.01)
    # In process, the stage entry writes the same file.
    track_sequence(folder, tmp_path / "again.txt", "ssdoas", settings,
                   features_file=tmp_path / "FEAT.parquet", progress=False)
    assert (tmp_path / "again.txt").read_bytes() == out.read_bytes()
    done = _run_cli("track", "--variant", "msdoas", "--sequence-dir", str(folder),
                    "--detections", str(tmp_path / "FEAT.parquet"), "--settings", SETTINGS,
                    "--out", str(tmp_path / "ms.txt"))
    assert done.returncode == 2 and "needs --head" in done.stderr
    assert "Traceback" not in done.stderr
    done = _run_cli("track", "--variant", "ssdoas", "--sequence-dir", str(folder),
                    "--settings", SETTINGS, "--out", str(tmp_path / "none.txt"))
    assert done.returncode == 2 and "needs --detections" in done.stderr
    # With a head, msdoas runs on the same features.
    torch.manual_seed(0)
    save_head(tmp_path / "head.pt", MSDoASHead(HeadArch(feature_dim=1000, hidden=8)).eval())
    done = _run_cli("track", "--variant", "msdoas", "--sequence-dir", str(folder),
                    "--detections", str(tmp_path / "FEAT.parquet"), "--head",
                    str(tmp_path / "head.pt"), "--settings", SETTINGS,
                    "--out", str(tmp_path / "ms.txt"))
    assert done.returncode == 0, done.stderr
    assert read_results(tmp_path / "ms.txt")["frame"].tolist() == sorted([*range(1, 6)] * 2)
