"""TrackEval's counting (msdoas.metrics.scoring): motmetrics' published values, the
py-motmetrics cross-check, global accumulation, HOTA, and the mot-metrics stage's tables."""

from __future__ import annotations

import shutil

import motmetrics
import pandas as pd
import pytest

from msdoas.metrics.preprocessing import preprocess
from msdoas.metrics.scoring import COLUMNS, accumulate, mot_summary, score_tracking
from msdoas.mot.formats import (SeqInfo, read_gt, read_results, write_gt, write_results,
                                write_seqinfo)


def test_ground_truth_scores_perfectly(tud_campus):
    gt = read_gt(tud_campus[0])
    summary = mot_summary({"TUD-Campus": (gt, gt.assign(score=1.0))})
    row = summary.loc["OVERALL"]
    assert row["MOTA"] == 1.0 and row["IDF1"] == 1.0 and row["FP"] == row["FN"] == 0
    assert row["MT"] == 1.0 and row["ML"] == 0.0


def test_motmetrics_tud_campus_published_values(tud_campus):
    """motmetrics ships a TUD-Campus tracker output with its published scores."""
    gt, results = read_gt(tud_campus[0]), read_results(tud_campus[1])
    row = mot_summary({"TUD-Campus": (gt, results)}).loc["TUD-Campus"]
    assert row["MOTA"] == pytest.approx(0.526462, abs=1e-5)
    assert row["IDF1"] == pytest.approx(0.557659, abs=1e-5)
    assert row["DetPr"] == pytest.approx(0.941441, abs=1e-5)  # detection precision
    assert row["DetRe"] == pytest.approx(0.582173, abs=1e-5)  # and recall
    assert (row["FP"], row["FN"], row["IDsw"], row["GT"]) == (13, 150, 7, 8)
    assert row["MT"] == pytest.approx(1 / 8) and row["ML"] == pytest.approx(1 / 8)
    # The paper's P/R are identity precision and recall: IDF1 is their harmonic mean.
    assert row["IDF1"] == pytest.approx(2 * row["IDP"] * row["IDR"] / (row["IDP"] + row["IDR"]))
    assert row["IDP"] != pytest.approx(row["DetPr"]) and 0 < row["IDR"] < row["DetRe"]


def test_motmetrics_agrees_on_the_detection_counts(tud_campus):
    """py-motmetrics (the cross-check) finds the same FP and FN on the same boxes."""
    gt, results = read_gt(tud_campus[0]), read_results(tud_campus[1])
    summary = mot_summary({"s": (gt, results)}).loc["s"]
    acc = accumulate(*preprocess(gt, results))
    counts = motmetrics.metrics.create().compute(
        acc, metrics=["num_false_positives", "num_misses"], name="s").loc["s"]
    assert (counts["num_false_positives"], counts["num_misses"]) == (summary["FP"],
                                                                     summary["FN"])


def test_global_values_accumulate_counts(tud_campus):
    gt, results = read_gt(tud_campus[0]), read_results(tud_campus[1])
    half = results[results["frame"] <= 35]
    summary = mot_summary({"a": (gt, results), "b": (gt, half)})
    overall = summary.loc["OVERALL"]
    assert overall["FN"] == summary.loc["a", "FN"] + summary.loc["b", "FN"]
    expected = 1 - (summary.loc[["a", "b"], ["FN", "FP", "IDsw"]].sum().sum()
                    / (2 * len(gt)))
    assert overall["MOTA"] == pytest.approx(expected)


def test_hota_is_perfect_on_gt_and_penalises_identity_swaps(tud_campus):
    gt = read_gt(tud_campus[0])
    perfect = mot_summary({"s": (gt, gt.assign(score=1.0))}).loc["s"]
    assert perfect["HOTA"] == perfect["DetA"] == perfect["AssA"] == 1.0
    # Swap two identities from the middle on: detection is untouched, association is not.
    swapped = gt.assign(score=1.0)
    late = swapped["frame"] > 35
    a = swapped.loc[late & (swapped["id"] == 1)].index
    b = swapped.loc[late & (swapped["id"] == 2)].index
    swapped.loc[a, "id"], swapped.loc[b, "id"] = 2, 1
    row = mot_summary({"s": (gt, swapped)}).loc["s"]
    assert row["DetA"] == 1.0 and row["AssA"] < 0.95 and row["HOTA"] < 1.0
    assert row["AssA"] <= row["HOTA"] <= row["DetA"]
    sample = read_results(tud_campus[1])
    row = mot_summary({"s": (gt, sample)}).loc["s"]
    assert 0.3 < row["HOTA"] < 0.5 and min(row["DetA"], row["AssA"]) <= row["HOTA"]


def _sequence_with_gt(root, name: str, gt_path):
    """A MOTChallenge folder holding motmetrics' TUD-Campus gt (no images: not read)."""
    folder = root / name
    (folder / "gt").mkdir(parents=True)
    gt = read_gt(gt_path)
    write_seqinfo(folder / "seqinfo.ini", SeqInfo(name, "img1", 25, int(gt["frame"].max()),
                                                  640, 480, ".jpg"))
    write_gt(folder / "gt" / "gt.txt", gt)
    return folder


def test_a_frame_range_scores_only_those_frames(tmp_path, tud_campus):
    """The tracked half of the half protocol: gt and results cut to the frames, the frame
    numbers kept; the same numbers as scoring the cut tables directly."""
    folder = _sequence_with_gt(tmp_path, "TUD-Campus", tud_campus[0])
    gt = read_gt(tud_campus[0])
    perfect = tmp_path / "perfect.txt"
    write_results(perfect, gt[gt["frame"] <= 60].assign(score=1.0))
    summary = score_tracking([perfect], [folder], tmp_path / "m.csv", tmp_path / "m.md", "half",
                             [(37, 71)])
    row = summary.loc["TUD-Campus"]
    assert row["GT"] == gt[gt["frame"] >= 37]["id"].nunique()
    assert row["FP"] == 0 and row["FN"] == ((gt["frame"] > 60) & (gt["consider"] != 0)).sum()
    whole = score_tracking([perfect], [folder], tmp_path / "w.csv", tmp_path / "w.md", "all")
    assert whole.loc["TUD-Campus", "FN"] == row["FN"]  # frames 1..36 were all found


def test_score_tracking_writes_its_tables(tmp_path, tud_campus):
    folder = _sequence_with_gt(tmp_path, "TUD-Campus", tud_campus[0])
    results = tmp_path / "TUD-Campus.txt"
    write_results(results, read_results(tud_campus[1]))
    summary = score_tracking([results], [folder], tmp_path / "mot_a.csv",
                             tmp_path / "mot_a.md", "Tracker a")
    assert summary.loc["TUD-Campus", "MOTA"] == pytest.approx(0.526462, abs=1e-5)
    back = pd.read_csv(tmp_path / "mot_a.csv", index_col=0)
    assert list(back.index) == ["TUD-Campus", "OVERALL"] and list(back.columns) == COLUMNS
    assert (tmp_path / "mot_a.md").read_text().startswith("# Tracker a\n")
    with pytest.raises(ValueError, match=r"one --sequence-dirs entry \(and frame range\) per"):
        score_tracking([results, results], [folder], tmp_path / "x.csv", tmp_path / "x.md",
                       "x")


def test_tracking_without_any_gt_gives_empty_tables(real_root, tmp_path):
    """Tracked sequences without gt (a MOT17 test split) are left out of the scores; with
    none scored the tables are empty, not an error."""
    folder = tmp_path / "MOT17-02-FRCNN"
    shutil.copytree(real_root / "MOT17-02-FRCNN-mini", folder)
    shutil.rmtree(folder / "gt")
    results = tmp_path / "r.txt"
    results.write_text("1,1,10,10,20,40,1\n")
    table = score_tracking([results], [folder], tmp_path / "mot_x.csv", tmp_path / "t.md",
                           "Tracker x")
    assert table.empty and list(table.columns) == COLUMNS
    assert list(pd.read_csv(tmp_path / "mot_x.csv", index_col=0).columns) == COLUMNS
    assert (tmp_path / "t.md").read_text().startswith("# Tracker x\n")
