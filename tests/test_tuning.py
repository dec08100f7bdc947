"""Tracker tuning on validation sequences: the coordinate descent, a real tune job on a
tiny sequence, and the table and config snippet of the winners."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import yaml

from msdoas.config import load_config, validate_config
from msdoas.errors import MsdoasError
from msdoas.mot.formats import SeqInfo, write_seqinfo
from msdoas.mot.sequences import Sequence
from msdoas.tracking.settings import chosen_settings
from msdoas.tuning import (Domain, TuneSettings, _descend, single_key_changes,
                           spearman, transfer_check, transfer_table, tune_tracker, tuning_table)


def _fake_scores(settings: dict) -> dict:
    """A HOTA that peaks at a=2, b='y' (IDF1 breaks the tie between b='y' and b='z')."""
    hota = 0.5 - 0.1 * abs(settings["a"] - 2) + (0.05 if settings["b"] in "yz" else 0.0)
    idf1 = 0.6 if settings["b"] == "y" else 0.5
    return {"HOTA": hota, "IDF1": idf1, "MOTA": 0.0, "DetA": 0.0, "AssA": 0.0, "IDsw": 0}


def test_coordinate_descent_finds_the_best_and_records_every_trial_once():
    calls = []

    def evaluate(settings):
        calls.append(dict(settings))
        return _fake_scores(settings)

    rows, best = _descend(evaluate, {"a": 0, "b": "x"}, {"a": [0, 1, 2, 3], "b": ["x", "y", "z"]},
                          rounds=3)
    assert best == {"a": 2, "b": "y"}
    assert len(calls) == len({json.dumps(c, sort_keys=True) for c in calls})  # no repeats
    assert [r["trial"] for r in rows] == list(range(len(rows)))
    assert rows[0]["key"] == "" and json.loads(rows[0]["settings"]) == {"a": 0, "b": "x"}
    assert max(r["round"] for r in rows) == 2  # round 2 changed nothing: no round 3


def test_a_value_is_kept_only_where_it_raises_hota():
    rows, best = _descend(_fake_scores, {"a": 2, "b": "y"}, {"a": [1, 3], "b": ["x"]}, 2)
    assert best == {"a": 2, "b": "y"} and len(rows) == 4


def test_a_gain_within_min_gain_is_noise_and_moves_nothing():
    def scores(settings):  # a = 1 is 0.0005 better than a = 0, a = 2 is 0.02 better
        hota = {0: 0.5, 1: 0.5005, 2: 0.52}[settings["a"]]
        return {"HOTA": hota, "IDF1": 0.6, "MOTA": 0.0, "DetA": 0.0, "AssA": 0.0, "IDsw": 0}

    assert _descend(scores, {"a": 0}, {"a": [1]}, 2)[1] == {"a": 1}
    assert _descend(scores, {"a": 0}, {"a": [1]}, 2, min_gain=0.001)[1] == {"a": 0}
    assert _descend(scores, {"a": 0}, {"a": [1, 2]}, 2, min_gain=0.001)[1] == {"a": 2}


def _walk_sequence(root, name: str = "WALK") -> "Sequence":
    """Two people crossing, with gt and det (the det misses one of them for 3 frames)."""
    folder = root / name
    (folder / "det").mkdir(parents=True)
    (folder / "gt").mkdir()
    write_seqinfo(folder / "seqinfo.ini", SeqInfo(name, "img1", 25, 40, 640, 480,
                                                  ".jpg"))
    gt, det = [], []
    for f in range(1, 41):
        for ident, (x0, vx) in enumerate([(50, 6), (400, -5)], start=1):
            x = x0 + vx * f
            gt.append(f"{f},{ident},{x},200,40,100,1,1,1.0")
            if not (ident == 2 and 20 <= f <= 22):
                det.append(f"{f},-1,{x + 1},201,40,100,0.9")
    (folder / "gt" / "gt.txt").write_text("\n".join(gt) + "\n")
    (folder / "det" / "det.txt").write_text("\n".join(det) + "\n")
    return folder


def test_tune_tracker_writes_every_trial_and_one_winner(tmp_path):
    folder = _walk_sequence(tmp_path)
    settings = TuneSettings(sequences={"WALK": {"low_score": 0.1, "high_score": 0.5,
                                                "min_hits": 3, "coast_frames": 0}},
                            grid={"min_hits": [1, 3], "coast_frames": [0, 3],
                                  "appearance_weight": [0.2]}, rounds=2)
    out = tmp_path / "motion.csv"
    table = tune_tracker([folder], "motion", settings, out)
    written = pd.read_csv(out)
    assert list(written["trial"]) == list(range(len(written)))
    assert written["chosen"].sum() == 1 and (written["variant"] == "motion").all()
    assert "appearance_weight" not in set(written["key"].dropna())  # motion reads none
    chosen = json.loads(written.loc[written["chosen"], "settings"].iloc[0])
    assert chosen["coast_frames"] == 3  # the gap of 3 frames is covered: fewer FN
    assert written.loc[written["chosen"], "HOTA"].iloc[0] == written["HOTA"].max()
    assert table["IDsw"].dtype == np.int64


def test_tune_tracker_refuses_what_it_cannot_score(tmp_path):
    folder = _walk_sequence(tmp_path)
    settings = TuneSettings(sequences={"WALK": {"low_score": 0.1}}, grid={"max_age": [5]})
    with pytest.raises(MsdoasError, match="no validation sequences"):
        tune_tracker([], "motion", settings, tmp_path / "x.csv")
    with pytest.raises(MsdoasError, match="one --detections file per"):
        tune_tracker([folder], "ssdoas", settings, tmp_path / "x.csv")
    with pytest.raises(MsdoasError, match="needs --head"):
        tune_tracker([folder], "msdoas", settings, tmp_path / "x.csv", [tmp_path / "f"])
    (folder / "gt" / "gt.txt").unlink()
    with pytest.raises(MsdoasError, match="needs gt"):
        tune_tracker([folder], "motion", settings, tmp_path / "x.csv")


def test_tuning_table_joins_the_variants_and_writes_a_valid_config_snippet(tmp_path):
    paths = []
    for variant, winner in (("motion", {"max_cost": 0.8}), ("ssdoas", {"max_cost": 0.6})):
        rows = [{"variant": variant, "trial": k, "round": k, "key": "" if k == 0 else "max_cost",
                 "value": "" if k == 0 else "0.8", "settings": json.dumps(s), "HOTA": h,
                 "IDF1": 0.5, "MOTA": 0.4, "DetA": 0.4, "AssA": 0.5, "IDsw": 10,
                 "chosen": s == winner}
                for k, (s, h) in enumerate([({"max_cost": 0.7}, 0.4), (winner, 0.45)])]
        paths.append(tmp_path / f"{variant}.csv")
        pd.DataFrame(rows).to_csv(paths[-1], index=False)
    out = tmp_path / "tracker.csv"
    table = tuning_table(paths, out, tmp_path / "tracker.md", tmp_path / "best.yaml")
    assert len(table) == 4 and set(pd.read_csv(out)["variant"]) == {"motion", "ssdoas"}
    best = yaml.safe_load((tmp_path / "best.yaml").read_text())
    assert best == {"tracker": {"variant_settings": {"motion": {"max_cost": 0.8},
                                                     "ssdoas": {"max_cost": 0.6}}}}
    config = load_config()
    config["tracker"].update(best["tracker"])
    validate_config(config)  # the snippet pastes into config.yaml as it is
    assert "| motion | 2 | 45.0 |" in (tmp_path / "tracker.md").read_text()


def test_single_key_changes_leave_every_other_key_as_configured():
    changes = single_key_changes({"a": 1, "b": True}, {"a": [1, 2, 3], "b": [True, False]})
    assert changes == [("a", 2), ("a", 3), ("b", False)]


def test_transfer_check_scores_the_same_changes_on_both_domains(tmp_path):
    """Each change is tracked on the validation and on the real folder; change 0 (the
    configured settings) has zero deltas, and a change that bridges the real folder's gap
    raises its HOTA there."""
    val = _walk_sequence(tmp_path, "VAL")
    real = _walk_sequence(tmp_path, "REAL")
    track = {"low_score": 0.1, "high_score": 0.5, "min_hits": 3, "coast_frames": 0}
    settings = TuneSettings(sequences={"VAL": track, "REAL": track},
                            grid={"coast_frames": [0, 3], "min_hits": [1, 3, 5]})
    out = tmp_path / "transfer.csv"
    table = transfer_check(Domain([val], None), Domain([real], None), "motion", settings, out)
    assert list(table["change"]) == [0, 1, 2, 3]
    assert list(zip(table["key"], table["value"]))[1:] == [
        ("coast_frames", "3"), ("min_hits", "1"), ("min_hits", "5")]
    assert table.loc[0, "val_delta"] == table.loc[0, "real_delta"] == 0
    coasted = table[table["key"] == "coast_frames"].iloc[0]
    assert coasted["real_delta"] > 0 and coasted["val_delta"] > 0
    assert pd.read_csv(out, keep_default_na=False)["key"].tolist() == table["key"].tolist()


def test_spearman_ranks_the_changes_and_the_table_reports_it(tmp_path):
    rows = [{"variant": "motion", "change": k, "key": "" if k == 0 else "max_age",
             "value": "" if k == 0 else str(k), "val_HOTA": 0.5 + d, "real_HOTA": 0.4 + r,
             "val_delta": d, "real_delta": r, "val_IDF1": 0.5, "real_IDF1": 0.5,
             "real_MOTA": 0.5, "real_IDsw": 3}
            for k, (d, r) in enumerate([(0, 0), (0.01, 0.02), (0.02, 0.03), (-0.01, -0.02),
                                        (0.03, 0.01)])]
    table = pd.DataFrame(rows)
    assert spearman(table) == pytest.approx(0.4)  # ranks 2,3,1,4 against 3,4,1,2
    assert spearman(table.assign(real_delta=-table["real_delta"])) == pytest.approx(-0.4)
    assert np.isnan(spearman(table.iloc[:3]))  # two changes rank nothing
    path = tmp_path / "transfer-motion.csv"
    table.to_csv(path, index=False)
    transfer_table([path], tmp_path / "t.csv", tmp_path / "t.md", tmp_path / "t.png")
    assert "| motion | 4 | 0.40 | 50.0 | 40.0 |" in (tmp_path / "t.md").read_text()
    assert (tmp_path / "t.png").read_bytes()[:4] == b"\x89PNG"


def test_chosen_settings_reads_the_one_winner_or_says_how_to_fix_it(tmp_path):
    path = tmp_path / "msdoas.csv"
    rows = [{"variant": "msdoas", "trial": 0, "settings": json.dumps({"max_age": 30}),
             "chosen": False},
            {"variant": "msdoas", "trial": 1, "settings": json.dumps({"max_age": 60}),
             "chosen": True}]
    pd.DataFrame(rows).to_csv(path, index=False)
    assert chosen_settings(path, "msdoas") == {"max_age": 60}
    with pytest.raises(MsdoasError, match="0 chosen rows for ssdoas.*rerun the tune target"):
        chosen_settings(path, "ssdoas")
