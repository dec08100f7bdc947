"""bench/peers.py without its peers venv: frame ranges, --root, and scoring cut to a range."""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

PEERS_FILE = Path(__file__).resolve().parent.parent / "bench" / "peers.py"


@pytest.fixture(scope="module")
def peers():
    spec = importlib.util.spec_from_file_location("bench_peers", PEERS_FILE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop(spec.name, None)


@pytest.fixture()
def mot17(tmp_path, real_root) -> Path:
    """MOT17 as downloaded: train/ with gt, test/ without."""
    root = tmp_path / "MOT17"
    for name in ("TUD-Campus", "TUD-Stadtmitte"):
        shutil.copytree(real_root / name, root / "train" / name)
    shutil.copytree(real_root / "MOT17-02-FRCNN-mini", root / "test" / "MOT17-02-FRCNN")
    shutil.rmtree(root / "test" / "MOT17-02-FRCNN" / "gt")
    return root


# --------------------------------------------------------------------------- the peers role


@pytest.mark.parametrize("text", ["37:71", "1:1", "all", "0:5", "5:3", "3", "a:b", "-1:4",
                                  "3:", ":7", "1:2:3", "ALL", " 1:2"])
def test_the_peers_role_parses_ranges_as_msdoas_does(peers, text):
    from msdoas.mot.sequences import parse_frame_range
    try:
        expected = parse_frame_range(text)
    except ValueError:
        with pytest.raises(ValueError, match="FIRST:LAST"):
            peers.parse_range(text)
    else:
        assert peers.parse_range(text) == expected
        assert peers.format_range(expected) == text


def test_the_peers_role_reads_its_ranges_without_msdoas(tmp_path):
    """The venv role gets plain strings and parses them with no msdoas importable."""
    code = (
        "import importlib.util, sys\n"
        "sys.modules['msdoas'] = None  # any import of msdoas now fails\n"
        f"spec = importlib.util.spec_from_file_location('p', {str(PEERS_FILE)!r})\n"
        "m = importlib.util.module_from_spec(spec); sys.modules['p'] = m\n"
        "spec.loader.exec_module(m)\n"
        "a = m.parse_args(['--run-peers', '--sequence-dirs', 'A', 'B', 'C',\n"
        "                  '--frame-ranges', '37:71', 'all', '2:9'])\n"
        "print(m.ranges_of(a))\n"
        "print(m.range_rows(m.np.array([[5.0], [1.0], [9.0]]), (2, 9)).tolist())\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split("\n")[:2] == ["[(37, 71), None, (2, 9)]", "[0, 2]"]


def test_a_bad_or_miscounted_range_is_refused(peers, capsys):
    with pytest.raises(SystemExit):
        peers.parse_args(["--run-peers", "--sequence-dirs", "A", "--frame-ranges", "9:3"])
    assert "FIRST:LAST" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        peers.parse_args(["--run-peers", "--sequence-dirs", "A", "B", "--frame-ranges", "1:3"])
    assert "one each" in capsys.readouterr().err


def test_range_rows_keep_det_order_and_feature_alignment(peers):
    frames = [3, 1, 2, 2, 5, 3, 4, 1, 3]
    det = np.column_stack([frames, -np.ones(9), np.arange(9) * 10.0, np.zeros(9),
                           np.full(9, 5.0), np.full(9, 8.0), np.linspace(0.1, 0.9, 9)])
    features = np.arange(9)[:, None] * np.ones((1, 4))  # feature row i encodes det line i
    keep = peers.range_rows(det, (2, 3))
    assert keep.tolist() == [0, 2, 3, 5, 8]  # file order, not frame order
    assert np.array_equal(features[keep][:, 0], det[keep][:, 2] / 10)  # still aligned
    assert peers.range_rows(det, (6, 9)).size == 0


class Recorder:
    """A fake tracking library: remembers each frame it is fed, writes every box."""

    calls: list = []

    def __init__(self, peer, frame_rate):
        Recorder.calls = []

    def prepare(self, boxes, scores, features):
        return boxes, features

    def update(self, prepared, image):
        Recorder.calls.append(prepared)
        return prepared[0]

    @staticmethod
    def parse(boxes):
        return np.arange(len(boxes), dtype=np.int64), boxes, np.ones(len(boxes))


def test_a_peer_is_fed_only_the_frames_of_its_range(peers, tmp_path, monkeypatch):
    """Fresh at FIRST, every frame to LAST (empty ones too), the det rows and their own
    features; results keep the original frame numbers."""
    from msdoas.features import write_detection_features
    from msdoas.mot.formats import read_det
    folder = tmp_path / "seq" / "TINY-01"
    (folder / "det").mkdir(parents=True)
    (folder / "seqinfo.ini").write_text(
        "[Sequence]\nname=TINY-01\nimDir=img1\nframeRate=10\nseqLength=8\nimWidth=100\n"
        "imHeight=100\nimExt=.jpg\n")
    frames = [6, 1, 3, 3, 5, 8, 3, 2, 6]  # nothing in frame 4 or 7
    (folder / "det" / "det.txt").write_text("".join(
        f"{f},-1,{1 + 7 * i},{2 + i},10,20,0.9,-1,-1,-1\n" for i, f in enumerate(frames)))
    features = np.zeros((len(frames), peers.FEATURE_DIM), np.float32)
    features[np.arange(len(frames)), np.arange(len(frames))] = 3.0  # det line i -> axis i
    detections = tmp_path / "detections"
    write_detection_features(detections / "TINY-01" / "TINY-01.parquet",
                             read_det(folder / "det" / "det.txt"), features)
    monkeypatch.setitem(peers.PEERS, "fake", peers.Peer("fake", peers.REID, "fake", "Fake",
                                                        embeddings=True))
    monkeypatch.setitem(peers.ADAPTERS, "fake", Recorder)
    out = tmp_path / "bench"

    n, _ = peers.track_sequence("fake", folder, detections, out, (3, 7))

    assert n == 5 and len(Recorder.calls) == 5  # frames 3, 4, 5, 6, 7
    fed_lines = [np.argmax(f, axis=1).tolist() for _, f in Recorder.calls]
    assert fed_lines == [[2, 3, 6], [], [4], [0, 8], []]
    for (boxes, _), lines in zip(Recorder.calls, fed_lines):  # boxes of those same lines
        assert boxes[:, 0].tolist() == [7 * i for i in lines]
    written = np.loadtxt(out / "results" / "fake" / "TINY-01.txt", delimiter=",")
    assert written[:, 0].tolist() == [3, 3, 3, 5, 6, 6]
    # no range: every frame from 1, as before
    n, _ = peers.track_sequence("fake", folder, detections, out)
    assert n == 8 and [np.argmax(f, axis=1).tolist() for _, f in Recorder.calls][:2] == \
        [[1], [7]]
    with pytest.raises(SystemExit, match="past its seqLength"):
        peers.track_sequence("fake", folder, detections, out, (3, 9))


# --------------------------------------------------------------------------- the project role


def test_root_takes_the_pipelines_tracked_halves(peers, mot17, monkeypatch):
    args = peers.parse_args(["--root", str(mot17), "--out", str(mot17.parent / "bench")])
    assert [p.name for p in args.sequence_dirs] == ["TUD-Campus", "TUD-Stadtmitte"]  # gt only
    assert args.sequence_dirs[0] == mot17 / "train" / "TUD-Campus"
    assert args.frame_ranges == [(37, 71), (91, 179)]
    commands = []
    monkeypatch.setattr(peers.subprocess, "run", lambda command, **_: commands.append(command))
    peers.run_in_venv(Path("python"), args)
    command = commands[0]
    assert command[command.index("--frame-ranges") + 1:] == ["37:71", "91:179"]
    assert "--root" not in command
    with pytest.raises(SystemExit):
        peers.parse_args(["--root", str(mot17), "--sequence-dirs", str(mot17)])


def test_no_range_hands_the_venv_role_no_ranges(peers, tmp_path, monkeypatch):
    args = peers.parse_args(["--sequence-dirs", str(tmp_path), "--frame-ranges", "all"])
    assert args.frame_ranges is None
    commands = []
    monkeypatch.setattr(peers.subprocess, "run", lambda command, **_: commands.append(command))
    peers.run_in_venv(Path("python"), args)
    assert "--frame-ranges" not in commands[0]


def _score_args(peers, mot17, ours, ranges):
    return argparse.Namespace(sequence_dirs=[mot17 / "train" / "TUD-Campus",
                                             mot17 / "train" / "TUD-Stadtmitte"],
                              frame_ranges=ranges, out=mot17.parent / "bench", ours=ours,
                              peers=[], threads=1)


def test_ours_is_scored_on_the_tracked_half_only(peers, mot17, tmp_path):
    """A result covering only the second halves (the gt there, as a perfect tracker) scores
    no misses for the first halves, and agrees with the pipeline's score table."""
    from msdoas.metrics.scoring import score_tracking
    from msdoas.mot.formats import write_results
    from msdoas.mot.sequences import cut_frames, load_sequence
    ours = tmp_path / "results" / "tracking"
    ranges = [(37, 71), (91, 179)]
    paths = []
    for name, frames in zip(("TUD-Campus", "TUD-Stadtmitte"), ranges):
        gt = cut_frames(load_sequence(mot17 / "train" / name).read_gt(), frames)
        result = gt.assign(score=1.0)[["frame", "id", "x", "y", "w", "h", "score"]]
        write_results(ours / "oracle" / f"{name}.txt", result)
        paths.append(ours / "oracle" / f"{name}.txt")

    rows, sequences, cut = peers.score_all(_score_args(peers, mot17, ours, ranges))
    assert [row["key"] for row in rows] == ["oracle"]
    assert rows[0]["MOTA"] == pytest.approx(1.0) and rows[0]["IDF1"] == pytest.approx(1.0)
    assert cut == {"TUD-Campus": (37, 71), "TUD-Stadtmitte": (91, 179)}
    table = score_tracking(paths, [s.path for s in sequences], tmp_path / "t.csv",
                           tmp_path / "t.md", "oracle", ranges).loc["OVERALL"]
    for metric in peers.METRICS:
        assert rows[0][metric] == pytest.approx(float(table[metric]))

    whole, _, _ = peers.score_all(_score_args(peers, mot17, ours, None))
    assert whole[0]["MOTA"] < 0.7  # uncut, the first halves count as misses

    peers.write_markdown(tmp_path / "ranged.md", rows, sequences, 1, cut)
    assert "tracked frames: second halves (half protocol" in (tmp_path / "ranged.md").read_text()
    peers.write_markdown(tmp_path / "whole.md", whole, sequences, 1, {})
    text = (tmp_path / "whole.md").read_text()
    assert "each tracker fed the whole det.txt;" in text and "tracked frames" not in text


def test_other_ranges_are_named_in_the_table(peers, mot17):
    from msdoas.mot.sequences import load_sequence
    sequences = [load_sequence(mot17 / "train" / n) for n in ("TUD-Campus", "TUD-Stadtmitte")]
    note = peers.tracked_frames(sequences, {"TUD-Campus": (1, 10), "TUD-Stadtmitte": None})
    assert note == "TUD-Campus 1:10, TUD-Stadtmitte all"
