"""Offline gap interpolation (msdoas/tracking/interpolation.py): what is filled, what is not,
the job's files and its settings."""

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from msdoas.config import load_config, validate_config
from msdoas.errors import ConfigError, MsdoasError
from msdoas.mot.formats import RESULT_COLUMNS, read_results, write_results
from msdoas.settings import stage_settings
from msdoas.tracking.interpolation import (InterpolationSettings, interpolate_gaps,
                                           interpolate_job)


def _results(rows):
    """(frame, id, x, y, w, h, score) rows as a results table."""
    table = pd.DataFrame(rows, columns=RESULT_COLUMNS)
    return table.astype({"frame": np.int32, "id": np.int32})


def test_a_gap_is_filled_with_boxes_linear_between_its_two_ends():
    table = _results([(1, 7, 10.0, 20.0, 30.0, 60.0, 0.9), (4, 7, 40.0, 50.0, 60.0, 90.0, 0.5)])
    filled = interpolate_gaps(table, max_gap=2)
    assert filled["frame"].tolist() == [1, 2, 3, 4]
    assert (filled["id"] == 7).all()
    np.testing.assert_allclose(filled[["x", "y", "w", "h"]].to_numpy(),
                               [[10, 20, 30, 60], [20, 30, 40, 70], [30, 40, 50, 80],
                                [40, 50, 60, 90]])
    assert filled["score"].tolist() == [0.9, 0.9, 0.9, 0.5]  # the box before the gap


def test_longer_gaps_and_other_tracks_are_left_as_they_are():
    table = _results([(1, 1, 0.0, 0.0, 10.0, 10.0, 1.0), (5, 1, 40.0, 0.0, 10.0, 10.0, 1.0),
                      (2, 2, 0.0, 0.0, 10.0, 10.0, 1.0), (3, 3, 90.0, 0.0, 10.0, 10.0, 1.0)])
    assert len(interpolate_gaps(table, max_gap=2)) == 4  # 3 missing frames > 2
    assert len(interpolate_gaps(table, max_gap=0)) == 4
    filled = interpolate_gaps(table, max_gap=3)
    assert sorted(filled.loc[filled["id"] == 1, "frame"]) == [1, 2, 3, 4, 5]
    # tracks 2 and 3 follow each other in time but are different people: never joined
    assert filled.loc[filled["id"] != 1, "frame"].tolist() == [2, 3]
    assert filled.equals(filled.sort_values(["frame", "id"]).reset_index(drop=True))


def test_many_tracks_and_gaps_match_a_frame_by_frame_reference():
    rng = np.random.default_rng(3)
    rows = []
    for track in range(1, 9):
        frames = np.sort(rng.choice(np.arange(1, 80), size=25, replace=False))
        rows += [(f, track, *rng.uniform(0, 100, 2), *rng.uniform(10, 50, 2), 0.7)
                 for f in frames]
    table = _results(rows)
    filled = interpolate_gaps(table, max_gap=4)
    expected = []
    for track, part in table.groupby("id"):
        part = part.sort_values("frame").to_numpy()
        for a, b in zip(part[:-1], part[1:]):
            for frame in range(int(a[0]) + 1, int(b[0])) if b[0] - a[0] - 1 <= 4 else ():
                t = (frame - a[0]) / (b[0] - a[0])
                expected.append((frame, track, *(a[2:6] + t * (b[2:6] - a[2:6])), a[6]))
    reference = pd.concat([table, _results(expected)]).sort_values(["frame", "id"])
    np.testing.assert_allclose(filled.to_numpy(np.float64),
                               reference.to_numpy(np.float64), atol=1e-9)
    assert not filled.duplicated(["frame", "id"]).any()


def test_the_job_writes_the_filled_file_and_the_cli_writes_the_same(tmp_path):
    source = tmp_path / "SEQ.txt"
    write_results(source, _results([(1, 1, 10.0, 10.0, 20.0, 40.0, 0.8),
                                    (3, 1, 14.0, 10.0, 20.0, 40.0, 0.8)]))
    interpolate_job(source, tmp_path / "job.txt", InterpolationSettings(max_gap=20))
    written = read_results(tmp_path / "job.txt")
    assert written["frame"].tolist() == [1, 2, 3] and written["x"].tolist()[1] == 12.0
    subprocess.run([sys.executable, "-m", "msdoas", "interpolate", "--results", str(source),
                    "--settings", '{"max_gap": 20}', "--out", str(tmp_path / "cli.txt")],
                   check=True, capture_output=True)
    assert (tmp_path / "cli.txt").read_bytes() == (tmp_path / "job.txt").read_bytes()


def test_a_malformed_track_file_stops_the_job_naming_its_line(tmp_path):
    source = tmp_path / "SEQ.txt"
    source.write_text("1,1,10,10,20,40,0.8,-1,-1,-1\n2,1,10,10,nan,40,0.8,-1,-1,-1\n")
    with pytest.raises(MsdoasError, match=r"SEQ\.txt:2: column 5 \(w\)"):
        interpolate_job(source, tmp_path / "out.txt", InterpolationSettings())
    assert not (tmp_path / "out.txt").exists()


@pytest.mark.parametrize("bad", [-1, True, 2.5])
def test_max_gap_must_be_a_whole_number_of_frames(bad):
    with pytest.raises(ValueError, match="max_gap"):
        InterpolationSettings(max_gap=bad)


def test_the_config_gives_the_jobs_max_gap_and_the_section_is_optional():
    config = load_config()
    assert InterpolationSettings.from_config(stage_settings(config, "interpolate")) == \
        InterpolationSettings(max_gap=config["interpolation"]["max_gap"])
    config["interpolation"]["max_gap"] = -3
    with pytest.raises(ConfigError, match=r"interpolation\.max_gap"):
        validate_config(config)
    config["interpolation"] = {"variants": ["msdoas"], "max_gaps": 3}
    with pytest.raises(ConfigError, match=r"'interpolation\.max_gaps' is unknown"):
        validate_config(config)
    del config["interpolation"]
    assert stage_settings(validate_config(config), "interpolate") == {}  # the defaults
