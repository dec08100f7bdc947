"""How the metrics are written out (msdoas.metrics.export): the markdown tables, the
variants' comparison, and the TrackEval layout that TrackEval's own evaluator scores to
our numbers."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from msdoas.metrics.export import compare_variants, export_trackeval, to_markdown
from msdoas.metrics.scoring import COLUMNS, mot_summary
from msdoas.mot.formats import read_gt, read_results, write_results
from msdoas.mot.sequences import load_sequence


def test_to_markdown_formats_percentages_counts_and_the_row_label(tud_campus):
    gt = read_gt(tud_campus[0])
    summary = mot_summary({"TUD-Campus": (gt, read_results(tud_campus[1]))})
    text = to_markdown(summary, "Tracking")
    lines = text.splitlines()
    assert lines[0] == "# Tracking" and lines[2].startswith("| sequence | MOTA | FP |")
    assert "| TUD-Campus | 52.6% | 13 | 150 | 7 |" in text
    assert lines[-1].startswith("| **OVERALL** |")
    assert to_markdown(summary, "T", row_label="tracker").splitlines()[2].startswith(
        "| tracker |")
    # MOTP (a mean IoU) to 3 decimals, large counts with thousands separators.
    big = pd.DataFrame({"FP": [12345], "MOTP": [0.74449]}, index=["s"])
    assert to_markdown(big, "B").splitlines()[-1] == "| s | 12,345 | 0.744 |"


def test_compare_variants_puts_the_overall_rows_side_by_side(tmp_path, tud_campus):
    """One row per variant (named by its table, ``mot_`` dropped); a table without an
    OVERALL row (no tracked sequence with gt) is left out."""
    gt = read_gt(tud_campus[0])
    mot_summary({"TUD-Campus": (gt, read_results(tud_campus[1]))}).to_csv(
        tmp_path / "mot_a.csv")
    mot_summary({"TUD-Campus": (gt, gt.assign(score=1.0))}).to_csv(tmp_path / "mot_b.csv")
    pd.DataFrame(columns=COLUMNS, index=pd.Index([], name="sequence")).to_csv(
        tmp_path / "mot_none.csv")
    tables = [tmp_path / f"mot_{v}.csv" for v in ("a", "none", "b")]
    comparison = compare_variants(tables, tmp_path / "cmp.csv", tmp_path / "cmp.md")
    assert comparison.index.tolist() == ["a", "b"] and comparison.index.name == "tracker"
    assert comparison.loc["b", "MOTA"] == 1.0
    assert comparison.loc["a", "MOTA"] == pytest.approx(0.526462, abs=1e-5)
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "cmp.csv", index_col=0), comparison)
    assert "| tracker |" in (tmp_path / "cmp.md").read_text()
    empty = compare_variants(tables[1:2], tmp_path / "c.csv", tmp_path / "c.md")
    assert empty.empty and (tmp_path / "c.md").read_text().startswith("# Tracker variants")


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
    from msdoas.tracking.run import track_detections
    from msdoas.tracking.settings import TrackerSettings
    from msdoas.tracking.tracker import Tracker
    folders = [real_root / "TUD-Campus", real_root / "TUD-Stadtmitte"]
    pairs, paths = {}, []
    for folder in folders:
        seq = load_sequence(folder)
        tracker = Tracker(TrackerSettings(high_score=0.5, low_score=0.1), "motion")
        results = track_detections(tracker, seq.read_det(), None, seq.info.seq_length)
        paths.append(tmp_path / f"{seq.name}.txt")
        write_results(paths[-1], results)
        pairs[seq.name] = (seq.read_gt(), read_results(paths[-1], seq.info.seq_length))
    ours = mot_summary(pairs)
    export = export_trackeval({"motion": paths}, folders, tmp_path / "export", "MOT15")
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


def test_the_export_leaves_out_sequences_without_gt_and_cuts_the_gt(real_root, tmp_path):
    """Only sequences with gt are exported; a frame range cuts the gt (frame numbers and
    seqinfo.ini kept) but not the results files, which are copied as they are."""
    import shutil
    no_gt = tmp_path / "MOT17-02-FRCNN"
    shutil.copytree(real_root / "MOT17-02-FRCNN-mini", no_gt)
    shutil.rmtree(no_gt / "gt")
    folders = [real_root / "TUD-Campus", no_gt]
    paths = [tmp_path / "campus.txt", tmp_path / "nogt.txt"]
    for path in paths:
        path.write_text("5,1,10,10,20,40,1,-1,-1,-1\n")
    export = export_trackeval({"a": paths, "b": paths}, folders, tmp_path / "out", "MOT15",
                              split="half", frame_ranges=[(3, 40), None])
    root = export / "gt" / "mot_challenge"
    assert (root / "seqmaps" / "MOT15-half.txt").read_text() == "name\nTUD-Campus\n"
    assert sorted(p.name for p in (root / "MOT15-half").iterdir()) == ["TUD-Campus"]
    cut = read_gt(root / "MOT15-half" / "TUD-Campus" / "gt" / "gt.txt")
    assert (cut["frame"].min(), cut["frame"].max()) == (3, 40)
    assert (root / "MOT15-half" / "TUD-Campus" / "seqinfo.ini").read_bytes() == (
        real_root / "TUD-Campus" / "seqinfo.ini").read_bytes()
    for variant in ("a", "b"):
        data = export / "trackers" / "mot_challenge" / "MOT15-half" / variant / "data"
        assert [p.name for p in data.iterdir()] == ["TUD-Campus.txt"]
        assert (data / "TUD-Campus.txt").read_bytes() == paths[0].read_bytes()
