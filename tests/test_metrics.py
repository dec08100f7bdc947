"""MOTChallenge metrics (msdoas.metrics): motmetrics' published values, global accumulation,
the distractor preprocessing, HOTA, and the tables the stages write."""

from __future__ import annotations

import os

import motmetrics
import pandas as pd
import numpy as np
import pytest

from msdoas import metrics, mot

MOTMETRICS_DATA = os.path.join(os.path.dirname(motmetrics.__file__), "data")
TUD_GT = os.path.join(MOTMETRICS_DATA, "TUD-Campus", "gt.txt")
TUD_TEST = os.path.join(MOTMETRICS_DATA, "TUD-Campus", "test.txt")


def test_ground_truth_scores_perfectly():
    gt = mot.read_gt(TUD_GT)
    summary = metrics.mot_summary({"TUD-Campus": (gt, gt.assign(score=1.0))})
    row = summary.loc["OVERALL"]
    assert row["MOTA"] == 1.0 and row["IDF1"] == 1.0 and row["FP"] == row["FN"] == 0
    assert row["MT"] == 1.0 and row["ML"] == 0.0


def test_motmetrics_tud_campus_published_values():
    """motmetrics ships a TUD-Campus tracker output with its published scores."""
    gt = mot.read_gt(TUD_GT)
    results = mot.read_results(TUD_TEST)
    row = metrics.mot_summary({"TUD-Campus": (gt, results)}).loc["TUD-Campus"]
    assert row["MOTA"] == pytest.approx(0.526462, abs=1e-5)
    assert row["IDF1"] == pytest.approx(0.557659, abs=1e-5)
    assert row["DetPr"] == pytest.approx(0.941441, abs=1e-5)  # detection precision
    assert row["DetRe"] == pytest.approx(0.582173, abs=1e-5)  # and recall
    assert (row["FP"], row["FN"], row["IDsw"], row["GT"]) == (13, 150, 7, 8)
    assert row["MT"] == pytest.approx(1 / 8) and row["ML"] == pytest.approx(1 / 8)
    # The paper's P/R are identity precision and recall: IDF1 is their harmonic mean.
    assert row["IDF1"] == pytest.approx(2 * row["IDP"] * row["IDR"] / (row["IDP"] + row["IDR"]))
    assert row["IDP"] != pytest.approx(row["DetPr"]) and 0 < row["IDR"] < row["DetRe"]


def test_motmetrics_agrees_on_the_detection_counts():
    """py-motmetrics (the cross-check) finds the same FP and FN on the same boxes."""
    gt, results = mot.read_gt(TUD_GT), mot.read_results(TUD_TEST)
    summary = metrics.mot_summary({"s": (gt, results)}).loc["s"]
    acc = metrics.accumulate(*metrics.preprocess(gt, results))
    counts = motmetrics.metrics.create().compute(
        acc, metrics=["num_false_positives", "num_misses"], name="s").loc["s"]
    assert (counts["num_false_positives"], counts["num_misses"]) == (summary["FP"],
                                                                     summary["FN"])


def test_global_values_accumulate_counts():
    gt = mot.read_gt(TUD_GT)
    results = mot.read_results(TUD_TEST)
    half = results[results["frame"] <= 35]
    summary = metrics.mot_summary({"a": (gt, results), "b": (gt, half)})
    overall = summary.loc["OVERALL"]
    assert overall["FN"] == summary.loc["a", "FN"] + summary.loc["b", "FN"]
    expected = 1 - (summary.loc[["a", "b"], ["FN", "FP", "IDsw"]].sum().sum()
                    / (2 * len(gt)))
    assert overall["MOTA"] == pytest.approx(expected)


def test_preprocessing_drops_boxes_on_distractors():
    gt = pd.DataFrame({"frame": [1, 1], "id": [1, 2], "x": [0.0, 100.0], "y": [0.0, 0.0],
                       "w": [20.0, 20.0], "h": [50.0, 50.0], "consider": [1, 0],
                       "class": [1, 7], "visibility": [1.0, 1.0]})
    results = pd.DataFrame({"frame": [1, 1, 1], "id": [5, 6, 7], "x": [0.0, 101.0, 300.0],
                            "y": [0.0, 0.0, 0.0], "w": [20.0, 20.0, 20.0],
                            "h": [50.0, 50.0, 50.0], "score": [1.0, 1.0, 1.0]})
    kept_gt, kept = metrics.preprocess(gt, results)
    assert kept_gt["id"].tolist() == [1]
    assert kept["id"].tolist() == [5, 7]  # the box on the static person is not an FP
    row = metrics.mot_summary({"s": (gt, results)}).loc["s"]
    assert (row["FP"], row["FN"]) == (1, 0)


def test_hota_is_perfect_on_gt_and_penalises_identity_swaps():
    gt = mot.read_gt(TUD_GT)
    perfect = metrics.mot_summary({"s": (gt, gt.assign(score=1.0))}).loc["s"]
    assert perfect["HOTA"] == perfect["DetA"] == perfect["AssA"] == 1.0
    # Swap two identities from the middle on: detection is untouched, association is not.
    swapped = gt.assign(score=1.0)
    late = swapped["frame"] > 35
    a = swapped.loc[late & (swapped["id"] == 1)].index
    b = swapped.loc[late & (swapped["id"] == 2)].index
    swapped.loc[a, "id"], swapped.loc[b, "id"] = 2, 1
    row = metrics.mot_summary({"s": (gt, swapped)}).loc["s"]
    assert row["DetA"] == 1.0 and row["AssA"] < 0.95 and row["HOTA"] < 1.0
    assert row["AssA"] <= row["HOTA"] <= row["DetA"]
    sample = mot.read_results(TUD_TEST)
    row = metrics.mot_summary({"s": (gt, sample)}).loc["s"]
    assert 0.3 < row["HOTA"] < 0.5 and min(row["DetA"], row["AssA"]) <= row["HOTA"]


def test_to_markdown_formats_percentages_counts_and_the_row_label():
    gt = mot.read_gt(TUD_GT)
    summary = metrics.mot_summary({"TUD-Campus": (gt, mot.read_results(TUD_TEST))})
    text = metrics.to_markdown(summary, "Tracking")
    lines = text.splitlines()
    assert lines[0] == "# Tracking" and lines[2].startswith("| sequence | MOTA | FP |")
    assert "| TUD-Campus | 52.6% | 13 | 150 | 7 |" in text
    assert lines[-1].startswith("| **OVERALL** |")
    assert metrics.to_markdown(summary, "T", row_label="tracker").splitlines()[2].startswith(
        "| tracker |")


def _sequence_with_gt(root, name: str):
    """A MOTChallenge folder holding motmetrics' TUD-Campus gt (no images: not read)."""
    folder = root / name
    (folder / "gt").mkdir(parents=True)
    gt = mot.read_gt(TUD_GT)
    mot.write_seqinfo(folder / "seqinfo.ini", mot.SeqInfo(name, "img1", 25,
                                                          int(gt["frame"].max()), 640, 480,
                                                          ".jpg"))
    mot.write_gt(folder / "gt" / "gt.txt", gt)
    return folder


def test_a_frame_range_scores_only_those_frames(tmp_path):
    """The tracked half of the half protocol: gt and results cut to the frames, the frame
    numbers kept; the same numbers as scoring the cut tables directly."""
    folder = _sequence_with_gt(tmp_path, "TUD-Campus")
    gt = mot.read_gt(TUD_GT)
    perfect = tmp_path / "perfect.txt"
    mot.write_results(perfect, gt[gt["frame"] <= 60].assign(score=1.0))
    summary = metrics.score_tracking([perfect], [folder], tmp_path / "m.csv",
                                     tmp_path / "m.md", "half", [(37, 71)])
    row = summary.loc["TUD-Campus"]
    assert row["GT"] == gt[gt["frame"] >= 37]["id"].nunique()
    assert row["FP"] == 0 and row["FN"] == ((gt["frame"] > 60) & (gt["consider"] != 0)).sum()
    whole = metrics.score_tracking([perfect], [folder], tmp_path / "w.csv", tmp_path / "w.md",
                                   "all")
    assert whole.loc["TUD-Campus", "FN"] == row["FN"]  # frames 1..36 were all found


def test_score_tracking_and_compare_variants_write_their_tables(tmp_path):
    folder = _sequence_with_gt(tmp_path, "TUD-Campus")
    results = tmp_path / "TUD-Campus.txt"
    mot.write_results(results, mot.read_results(TUD_TEST))
    summary = metrics.score_tracking([results], [folder], tmp_path / "mot_a.csv",
                                     tmp_path / "mot_a.md", "Tracker a")
    assert summary.loc["TUD-Campus", "MOTA"] == pytest.approx(0.526462, abs=1e-5)
    back = pd.read_csv(tmp_path / "mot_a.csv", index_col=0)
    assert list(back.index) == ["TUD-Campus", "OVERALL"]
    assert (tmp_path / "mot_a.md").read_text().startswith("# Tracker a\n")
    perfect = tmp_path / "perfect.txt"
    mot.write_results(perfect, mot.read_gt(TUD_GT).assign(score=1.0))
    metrics.score_tracking([perfect], [folder], tmp_path / "mot_b.csv",
                           tmp_path / "mot_b.md", "Tracker b")
    comparison = metrics.compare_variants([tmp_path / "mot_a.csv", tmp_path / "mot_b.csv"],
                                          tmp_path / "cmp.csv", tmp_path / "cmp.md")
    assert comparison.index.tolist() == ["a", "b"] and comparison.index.name == "tracker"
    assert comparison.loc["b", "MOTA"] == 1.0
    assert comparison.loc["a", "MOTA"] == pytest.approx(0.526462, abs=1e-5)
    assert "| tracker |" in (tmp_path / "cmp.md").read_text()
    with pytest.raises(ValueError, match=r"one --sequence-dirs entry \(and frame range\) per"):
        metrics.score_tracking([results, perfect], [folder], tmp_path / "x.csv",
                               tmp_path / "x.md", "x")


def _trackeval_run(export, benchmark: str, tracker: str) -> dict:
    """TrackEval's own evaluator (datasets, preprocessing, metrics) on an export folder."""
    import contextlib
    import io
    with contextlib.redirect_stdout(io.StringIO()):
        import trackeval
        evaluator = trackeval.Evaluator({"USE_PARALLEL": False, "PRINT_RESULTS": False,
                                         "PRINT_CONFIG": False, "TIME_PROGRESS": False,
                                         "OUTPUT_SUMMARY": False, "OUTPUT_DETAILED": False,
                                         "PLOT_CURVES": False, "DISPLAY_LESS_PROGRESS": True})
        dataset = trackeval.datasets.MotChallenge2DBox({
            "GT_FOLDER": str(export / "gt" / "mot_challenge"),
            "TRACKERS_FOLDER": str(export / "trackers" / "mot_challenge"),
            "BENCHMARK": benchmark, "SPLIT_TO_EVAL": "tracked", "TRACKERS_TO_EVAL": [tracker],
            "PRINT_CONFIG": False, "SKIP_SPLIT_FOL": False})
        metric_list = [trackeval.metrics.HOTA({"PRINT_CONFIG": False}),
                       trackeval.metrics.CLEAR({"PRINT_CONFIG": False}),
                       trackeval.metrics.Identity({"PRINT_CONFIG": False})]
        output, _ = evaluator.evaluate([dataset], metric_list)
    return output["MotChallenge2DBox"][tracker]


def test_our_numbers_are_trackevals_on_the_shared_tud_sequences(real_root, tmp_path):
    """Tracked by our motion tracker, exported in TrackEval's layout and scored by TrackEval's
    own evaluator, TUD-Campus and TUD-Stadtmitte give the numbers of our tables (per
    sequence and combined, HOTA to 0.01 points and every count exactly)."""
    from msdoas.tracking import Tracker, TrackerSettings
    from msdoas.tracking.run import track_detections
    folders = [real_root / "TUD-Campus", real_root / "TUD-Stadtmitte"]
    pairs, paths = {}, []
    for folder in folders:
        seq = mot.load_sequence(folder)
        tracker = Tracker(TrackerSettings(high_score=0.5, low_score=0.1), "motion")
        results = track_detections(tracker, seq.read_det(), None, seq.info.seq_length)
        paths.append(tmp_path / f"{seq.name}.txt")
        mot.write_results(paths[-1], results)
        pairs[seq.name] = (seq.read_gt(), mot.read_results(paths[-1], seq.info.seq_length))
    ours = metrics.mot_summary(pairs)
    export = metrics.export_trackeval({"motion": paths}, folders, tmp_path / "export", "MOT15")
    assert (export / "gt" / "mot_challenge" / "seqmaps" / "MOT15-tracked.txt").read_text() \
        == "name\nTUD-Campus\nTUD-Stadtmitte\n"
    theirs = _trackeval_run(export, "MOT15", "motion")
    for name, row in (("TUD-Campus", "TUD-Campus"), ("TUD-Stadtmitte", "TUD-Stadtmitte"),
                      ("COMBINED_SEQ", "OVERALL")):
        got, want = ours.loc[row], theirs[name]["pedestrian"]
        assert 100 * got["HOTA"] == pytest.approx(100 * np.mean(want["HOTA"]["HOTA"]), abs=0.01)
        assert got["MOTA"] == pytest.approx(want["CLEAR"]["MOTA"], abs=1e-9)
        assert (got["IDsw"], got["FP"], got["FN"]) == (want["CLEAR"]["IDSW"],
                                                       want["CLEAR"]["CLR_FP"],
                                                       want["CLEAR"]["CLR_FN"])
        for field in ("IDF1", "IDP", "IDR"):
            assert got[field] == pytest.approx(want["Identity"][field], abs=1e-9)


def test_tracking_without_any_gt_gives_empty_tables(real_root, tmp_path):
    """Tracked sequences without gt (a MOT17 test split) are left out of the scores; with
    none scored the tables are empty, not an error."""
    import shutil
    folder = tmp_path / "MOT17-02-FRCNN"
    shutil.copytree(real_root / "MOT17-02-FRCNN-mini", folder)
    shutil.rmtree(folder / "gt")
    results = tmp_path / "r.txt"
    results.write_text("1,1,10,10,20,40,1\n")
    table = metrics.score_tracking([results], [folder], tmp_path / "t.csv", tmp_path / "t.md",
                                   "Tracker x")
    assert table.empty and list(table.columns) == metrics.COLUMNS
    comparison = metrics.compare_variants([tmp_path / "t.csv"], tmp_path / "c.csv",
                                          tmp_path / "c.md")
    assert comparison.empty and (tmp_path / "c.md").is_file()
