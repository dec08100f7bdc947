"""Code versions of the rules and the benchmark table: what makes incremental rebuilds and
the performance figures trustworthy."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from msdoas import benchmarks, detections
from msdoas.errors import MsdoasError
from msdoas.provenance import PACKAGE_DIR, code_version, stage_modules


@pytest.fixture()
def package_copy(tmp_path) -> Path:
    target = tmp_path / "msdoas"
    shutil.copytree(PACKAGE_DIR, target, ignore=shutil.ignore_patterns("__pycache__"))
    return target


def test_stage_modules_follow_imports_and_leave_unused_modules_out():
    track = stage_modules("track")
    assert {"msdoas.tracker", "msdoas.metrics", "msdoas.mot", "msdoas.doas"} <= set(track)
    assert "msdoas.synth" not in track and "msdoas.plots" not in track
    synth = stage_modules("synth")
    assert {"msdoas.synth", "msdoas.synth.render", "msdoas.synth.world"} <= set(synth)
    assert "msdoas.tracker" not in synth
    with pytest.raises(KeyError, match="no command 'nonsense'"):
        code_version("nonsense")


def test_code_version_changes_with_code_not_with_comments(package_copy):
    before = {c: code_version(c, package_copy) for c in ("track", "synth", "tables")}
    assert before == {c: code_version(c) for c in before}  # a copy hashes the same
    tracker = package_copy / "tracker.py"
    tracker.write_text(tracker.read_text() + "\n# only a comment\n")
    assert code_version("track", package_copy) == before["track"]
    tracker.write_text(tracker.read_text() + "\nEDITED = 1\n")
    assert code_version("track", package_copy) != before["track"]
    assert code_version("synth", package_copy) == before["synth"]
    # An edit of the command's own CLI function counts too.
    cli = package_copy / "cli.py"
    cli.write_text(cli.read_text().replace("def cmd_tables(args: argparse.Namespace) -> None:\n",
                                           "def cmd_tables(args: argparse.Namespace) -> None:\n"
                                           "    print('edited')\n"))
    assert code_version("tables", package_copy) != before["tables"]


def _record(path: Path, seconds: float, rss: float) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("s\th:m:s\tmax_rss\tmax_vms\tmax_uss\tmax_pss\tio_in\tio_out\tmean_load"
                    f"\tcpu_time\n{seconds}\t0:00:01\t{rss}\t1\t1\t1\t0\t0\t50\t{seconds / 2}\n")


def test_benchmark_table_sums_per_rule(tmp_path):
    root = tmp_path / "benchmarks"
    _record(root / "tracking" / "msdoas" / "SYN-08-DPM.tsv", 2.0, 300.0)
    _record(root / "tracking" / "motion" / "SYN-08-DPM.tsv", 1.0, 100.0)
    _record(root / "tracking" / "metrics_msdoas.tsv", 5.0, 200.0)
    _record(root / "heads" / "concat-TR5.tsv", 7.0, 900.0)
    _record(root / "heads" / "TR1.tsv", 3.0, 800.0)
    table = benchmarks.write_table(root, tmp_path / "b.csv", tmp_path / "b.md")
    rows = table.set_index("rule")
    assert rows.loc["track", "jobs"] == 2 and rows.loc["track", "wall_s"] == 3.0
    assert rows.loc["track", "max_rss_mb"] == 300.0 and rows.loc["track", "cpu_s"] == 1.5
    assert rows.loc["mot_metrics", "jobs"] == 1
    assert rows.loc["train_literal_head", "wall_s"] == 7.0
    assert rows.loc["train_head", "wall_s"] == 3.0
    assert table["rule"].iloc[-1] == "TOTAL" and rows.loc["TOTAL", "wall_s"] == 18.0
    assert pd.read_csv(tmp_path / "b.csv").shape == table.shape
    assert "| train_literal_head | 1 | 7.0 |" in (tmp_path / "b.md").read_text()
    (root / "broken.tsv").write_text("not a record\n")
    with pytest.raises(MsdoasError, match="broken.tsv: not a Snakemake benchmark record"):
        benchmarks.read_records(root)


def test_detection_features_round_trip_and_refuse_another_det_file(tmp_path):
    det = pd.DataFrame({"frame": [1, 1, 2], "id": -1, "x": [1.0, 5.0, 2.0],
                        "y": [1.0, 2.0, 3.0], "w": [10.0, 12.0, 10.0],
                        "h": [20.0, 24.0, 20.0], "score": [0.9, 0.2, 0.8]})
    features = np.random.default_rng(0).normal(size=(3, 1000)).astype(np.float32)
    path = tmp_path / "d.parquet"
    detections.write_detection_features(path, det, features)
    stored = pd.read_parquet(path)
    assert stored["det_row"].tolist() == [0, 1, 2]
    np.testing.assert_array_equal(detections.read_detection_features(path, det), features)
    moved = det.assign(x=det["x"] + 1)
    with pytest.raises(MsdoasError, match="not those of the det.txt"):
        detections.read_detection_features(path, moved)
    with pytest.raises(MsdoasError, match="not a detection features file"):
        (tmp_path / "bad.parquet").write_bytes(b"PAR1 nothing")
        detections.read_detection_features(tmp_path / "bad.parquet", det)


def test_detections_feature_size_is_the_embeddings():
    from msdoas.embedding import FEATURE_DIM
    assert detections.FEATURE_DIM == FEATURE_DIM
