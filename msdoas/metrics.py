"""MOTChallenge tracking metrics (paper Table 4) with py-motmetrics.

Preprocessing follows the official MOT17 evaluation: per frame, tracker boxes matched
(Hungarian, IoU >= 0.5) to gt boxes of distractor classes (2 person on vehicle, 7 static
person, 8 distractor, 12 reflection) are dropped; gt is kept where ``consider != 0`` and
class = 1 (MOT15 gt reads as class 1); visibility is not used. Boxes then match at
IoU >= 0.5. Global values accumulate the counts over sequences, as the benchmark does
(not an average of per-sequence percentages).

The IoU matrix comes from :mod:`msdoas.boxes`: motmetrics 1.4.0's ``iou_matrix`` calls
``np.asfarray``, which NumPy 2 removed. HOTA, DetA and AssA come from TrackEval's ``HOTA`` metric class (the
reference implementation), fed with the same preprocessed boxes; TrackEval is installed with
``pip install --no-deps trackeval==1.3.0`` because its package metadata asks for
opencv-python, which would clash with opencv-python-headless (its metric classes need only
NumPy and SciPy). Global HOTA combines the sequences as TrackEval does.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path

import motmetrics as mm
import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from msdoas.atomic import atomic_path, write_text_atomic
from msdoas.boxes import iou

log = logging.getLogger(__name__)

DISTRACTOR_CLASSES = (2, 7, 8, 12)
IOU_THRESHOLD = 0.5

#: (motmetrics name, column name in our tables)
METRICS = [("mota", "MOTA"), ("num_false_positives", "FP"), ("num_misses", "FN"),
           ("num_switches", "IDsw"), ("idf1", "IDF1"), ("mostly_tracked", "MT"),
           ("mostly_lost", "ML"), ("precision", "P"), ("recall", "R"),
           ("num_unique_objects", "GT"), ("motp", "MOTP")]
PERCENT = {"MOTA", "IDF1", "P", "R", "MT", "ML", "HOTA", "DetA", "AssA"}
HOTA_FIELDS = ("HOTA", "DetA", "AssA")


def _hota_metric():
    import contextlib
    import io
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # TrackEval prints optional-import notes
            from trackeval.metrics import HOTA
    except ImportError as exc:
        raise ImportError("HOTA needs TrackEval: pip install --no-deps trackeval==1.3.0 "
                          "(see README)") from exc
    return HOTA(config={"PRINT_CONFIG": False})


def _by_frame(table: pd.DataFrame) -> tuple[dict, np.ndarray, np.ndarray]:
    """Row positions per frame, ids and boxes as arrays: per-frame work without pandas."""
    return (table.groupby("frame").indices, table["id"].to_numpy(),
            table[["x", "y", "w", "h"]].to_numpy(np.float64))


_NO_ROWS = np.zeros(0, np.int64)


def hota_data(gt: pd.DataFrame, results: pd.DataFrame) -> dict:
    """TrackEval's per-sequence input: ids relabelled 0..n-1, IoU per frame."""
    gt_by, gt_ids, gt_boxes = _by_frame(gt)
    tr_by, tr_ids, tr_boxes = _by_frame(results)
    frames = sorted(set(gt_by) | set(tr_by))
    gt_codes = np.unique(gt_ids, return_inverse=True)[1] if len(gt_ids) else gt_ids
    tr_codes = np.unique(tr_ids, return_inverse=True)[1] if len(tr_ids) else tr_ids
    data = {"gt_ids": [], "tracker_ids": [], "similarity_scores": [],
            "num_gt_dets": len(gt), "num_tracker_dets": len(results),
            "num_gt_ids": len(np.unique(gt_ids)), "num_tracker_ids": len(np.unique(tr_ids)),
            "num_timesteps": len(frames)}
    for frame in frames:
        g, r = gt_by.get(frame, _NO_ROWS), tr_by.get(frame, _NO_ROWS)
        data["gt_ids"].append(gt_codes[g].astype(int))
        data["tracker_ids"].append(tr_codes[r].astype(int))
        data["similarity_scores"].append(iou(gt_boxes[g], tr_boxes[r]))
    return data


def preprocess(gt: pd.DataFrame, results: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The MOTChallenge preprocessing (see the module docstring)."""
    keep = np.ones(len(results), bool)
    gt_class = gt["class"].to_numpy()
    distractor_frames = np.unique(gt["frame"].to_numpy()[np.isin(gt_class,
                                                                 DISTRACTOR_CLASSES)])
    if len(distractor_frames) and len(results):
        res_by_frame, _, res_boxes = _by_frame(results)
        gt_by_frame, _, gt_boxes = _by_frame(gt)
        for frame in distractor_frames:
            rows = res_by_frame.get(frame)
            if rows is None:
                continue
            # Match against every gt box of the frame, then drop the hypotheses whose match
            # is a distractor, as the official devkit does.
            g = gt_by_frame[frame]
            overlap = iou(gt_boxes[g], res_boxes[rows])
            cost = np.where(overlap >= IOU_THRESHOLD, 1 - overlap, 1e6)
            gi, hi = linear_sum_assignment(cost)
            ok = overlap[gi, hi] >= IOU_THRESHOLD
            is_distractor = np.isin(gt_class[g][gi[ok]], DISTRACTOR_CLASSES)
            keep[rows[hi[ok][is_distractor]]] = False
    kept_gt = gt[(gt["consider"] != 0) & (gt["class"] == 1)]
    return kept_gt, results[keep]


def accumulate(gt: pd.DataFrame, results: pd.DataFrame) -> mm.MOTAccumulator:
    """A motmetrics accumulator over every frame of gt or results."""
    acc = mm.MOTAccumulator(auto_id=False)
    gt_frames, gt_ids, gt_boxes = _by_frame(gt)
    res_frames, res_ids, res_boxes = _by_frame(results)
    for frame in sorted(set(gt_frames) | set(res_frames)):
        g, r = gt_frames.get(frame, _NO_ROWS), res_frames.get(frame, _NO_ROWS)
        overlap = iou(gt_boxes[g], res_boxes[r])
        distance = np.where(overlap >= IOU_THRESHOLD, 1 - overlap, np.nan)
        acc.update(gt_ids[g], res_ids[r], distance, frameid=int(frame))
    return acc


def mot_summary(sequences: Mapping[str, tuple[pd.DataFrame, pd.DataFrame]]) -> pd.DataFrame:
    """Per sequence and global (row "OVERALL") metrics of {name: (gt, results)}."""
    names, accs, hota_results = [], [], {}
    hota = _hota_metric()
    for name, (gt, results) in sequences.items():
        kept_gt, kept_results = preprocess(gt, results)
        names.append(name)
        accs.append(accumulate(kept_gt, kept_results))
        hota_results[name] = hota.eval_sequence(hota_data(kept_gt, kept_results))
    handler = mm.metrics.create()
    summary = handler.compute_many(accs, metrics=[m for m, _ in METRICS], names=names,
                                   generate_overall=len(accs) > 1)
    summary = summary.rename(columns=dict(METRICS))
    if len(accs) == 1:
        overall = summary.iloc[[0]].copy()
        overall.index = ["OVERALL"]
        summary = pd.concat([summary, overall])
    # MT and ML as shares of the gt trajectories, as the paper reports them.
    summary["MT"] = summary["MT"] / summary["GT"].clip(lower=1)
    summary["ML"] = summary["ML"] / summary["GT"].clip(lower=1)
    combined = dict(hota_results, OVERALL=hota.combine_sequences(hota_results))
    for field in HOTA_FIELDS:  # averaged over TrackEval's 19 IoU thresholds, as it reports
        summary[field] = [float(np.mean(combined[name][field])) for name in summary.index]
    summary.index.name = "sequence"
    return summary[[c for _, c in METRICS] + list(HOTA_FIELDS)]


def to_markdown(summary: pd.DataFrame, title: str, row_label: str = "sequence") -> str:
    columns = list(summary.columns)
    lines = [f"# {title}", "", f"| {row_label} | " + " | ".join(columns) + " |",
             "|---|" + "---|" * len(columns)]
    for name, row in summary.iterrows():
        cells = []
        for c in columns:
            value = row[c]
            if c in PERCENT:
                cells.append(f"{100 * value:.1f}%")
            elif c == "MOTP":
                cells.append(f"{value:.3f}")
            else:
                cells.append(f"{int(value):,}")
        label = f"**{name}**" if name == "OVERALL" else str(name)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- stage entries


def score_tracking(result_paths: list[Path], sequence_dirs: list[Path], out_csv: Path,
                   out_md: Path, title: str) -> pd.DataFrame:
    """Stage mot-metrics: Table 4 of the paper for one variant's results (sequences without
    gt are left out), per sequence and OVERALL."""
    from msdoas import mot
    if len(result_paths) != len(sequence_dirs):
        raise ValueError("give one --sequence-dirs entry per results file")
    pairs = {}
    for result, folder in zip(result_paths, sequence_dirs):
        seq = mot.load_sequence(folder)
        if not seq.has_gt:
            log.info("%s: no gt, not scored", seq.name)
            continue
        pairs[seq.name] = (seq.read_gt(), mot.read_results(result, seq.info.seq_length))
    summary = mot_summary(pairs)
    with atomic_path(out_csv) as tmp:
        summary.to_csv(tmp)
    write_text_atomic(out_md, to_markdown(summary, title))
    overall = summary.loc["OVERALL"]
    log.info("%s: MOTA %.3f IDF1 %.3f IDsw %d", title, overall["MOTA"], overall["IDF1"],
             overall["IDsw"])
    return summary


def compare_variants(table_paths: list[Path], out_csv: Path, out_md: Path) -> pd.DataFrame:
    """Stage mot-comparison: the OVERALL rows of the variants' tables side by side."""
    rows = []
    for path in table_paths:
        row = pd.read_csv(path, index_col=0).loc["OVERALL"].copy()
        row.name = Path(path).stem.removeprefix("mot_")
        rows.append(row)
    comparison = pd.DataFrame(rows)
    comparison.index.name = "tracker"
    with atomic_path(out_csv) as tmp:
        comparison.to_csv(tmp)
    write_text_atomic(out_md, to_markdown(comparison, "Tracker variants, all test sequences "
                                          "and detectors", row_label="tracker"))
    return comparison
