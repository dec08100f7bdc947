"""MOTChallenge tracking metrics (paper Table 4), counted as the official devkit and
TrackEval count them, on the boxes :mod:`msdoas.metrics.preprocessing` keeps.

The metrics are TrackEval's own classes (the reference implementation): ``CLEAR`` (MOTA,
FP, FN, IDsw, MT/ML, MOTP, detection precision and recall), ``Identity`` (IDF1 and the
paper's P/R: identity precision IDP and recall IDR) and ``HOTA`` (HOTA, DetA, AssA, averaged
over its 19 IoU thresholds). An ID switch is counted against a gt's match in the previous
frame it was matched in, as the devkit does; py-motmetrics 1.4 counts against any earlier
match (py-motmetrics issue 132) and finds fewer, so it is only a cross-check here
(:func:`accumulate`, the FP and FN it agrees on). Global values combine the sequences as
TrackEval does (counts summed, not percentages averaged).

TrackEval is installed with ``pip install --no-deps trackeval==1.3.0`` because its package
metadata asks for opencv-python, which would clash with opencv-python-headless (its metric
classes need only NumPy and SciPy).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path

import motmetrics as mm
import numpy as np
import pandas as pd

from msdoas.atomic import atomic_path, write_text_atomic
from msdoas.boxes import iou
from msdoas.metrics.export import to_markdown
from msdoas.metrics.preprocessing import IOU_THRESHOLD, by_frame, preprocess

log = logging.getLogger(__name__)

#: (TrackEval metric class, field, column of our tables); MT and ML become shares of GT.
FIELDS = [("CLEAR", "MOTA", "MOTA"), ("CLEAR", "CLR_FP", "FP"), ("CLEAR", "CLR_FN", "FN"),
          ("CLEAR", "IDSW", "IDsw"), ("Identity", "IDF1", "IDF1"), ("Identity", "IDP", "IDP"),
          ("Identity", "IDR", "IDR"), ("CLEAR", "MT", "MT"), ("CLEAR", "ML", "ML"),
          ("CLEAR", "CLR_Pr", "DetPr"), ("CLEAR", "CLR_Re", "DetRe"), ("CLEAR", "MOTP", "MOTP"),
          ("HOTA", "HOTA", "HOTA"), ("HOTA", "DetA", "DetA"), ("HOTA", "AssA", "AssA")]
COLUMNS = [c for _, _, c in FIELDS[:11]] + ["GT"] + [c for _, _, c in FIELDS[11:]]


def _trackeval_metrics() -> dict:
    """TrackEval's CLEAR, Identity and HOTA metric classes at the MOTChallenge settings."""
    import contextlib
    import io
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # TrackEval prints optional-import notes
            from trackeval.metrics import CLEAR, HOTA, Identity
    except ImportError as exc:
        raise ImportError("the MOT metrics need TrackEval: pip install --no-deps "
                          "trackeval==1.3.0 (see README)") from exc
    quiet = {"PRINT_CONFIG": False}
    return {"CLEAR": CLEAR(dict(quiet, THRESHOLD=IOU_THRESHOLD)),
            "Identity": Identity(dict(quiet, THRESHOLD=IOU_THRESHOLD)), "HOTA": HOTA(quiet)}


_NO_ROWS = np.zeros(0, np.int64)


def hota_data(gt: pd.DataFrame, results: pd.DataFrame) -> dict:
    """TrackEval's per-sequence input: ids relabelled 0..n-1, IoU per frame."""
    gt_by, gt_ids, gt_boxes = by_frame(gt)
    tr_by, tr_ids, tr_boxes = by_frame(results)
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


def accumulate(gt: pd.DataFrame, results: pd.DataFrame) -> mm.MOTAccumulator:
    """A motmetrics accumulator over every frame of gt or results."""
    acc = mm.MOTAccumulator(auto_id=False)
    gt_frames, gt_ids, gt_boxes = by_frame(gt)
    res_frames, res_ids, res_boxes = by_frame(results)
    for frame in sorted(set(gt_frames) | set(res_frames)):
        g, r = gt_frames.get(frame, _NO_ROWS), res_frames.get(frame, _NO_ROWS)
        overlap = iou(gt_boxes[g], res_boxes[r])
        distance = np.where(overlap >= IOU_THRESHOLD, 1 - overlap, np.nan)
        acc.update(gt_ids[g], res_ids[r], distance, frameid=int(frame))
    return acc


def _row(results: dict) -> dict:
    """One table row from TrackEval's per-metric results of a sequence (or combined)."""
    row = {}
    for metric, field, column in FIELDS:
        value = results[metric][field]
        row[column] = float(np.mean(value)) if metric == "HOTA" else value
    clear = results["CLEAR"]
    row["GT"] = int(clear["MT"] + clear["PT"] + clear["ML"])
    row["MT"], row["ML"] = (clear[k] / max(row["GT"], 1) for k in ("MT", "ML"))
    return row


def mot_summary(sequences: Mapping[str, tuple[pd.DataFrame, pd.DataFrame]]) -> pd.DataFrame:
    """Per sequence and global (row "OVERALL") metrics of {name: (gt, results)}."""
    metrics = _trackeval_metrics()
    per_sequence: dict[str, dict] = {}
    for name, (gt, results) in sequences.items():
        data = hota_data(*preprocess(gt, results))
        per_sequence[name] = {m: metric.eval_sequence(data) for m, metric in metrics.items()}
    combined = {m: metric.combine_sequences({n: r[m] for n, r in per_sequence.items()})
                for m, metric in metrics.items()}
    rows = {name: _row(r) for name, r in per_sequence.items()}
    rows["OVERALL"] = _row(combined)
    summary = pd.DataFrame.from_dict(rows, orient="index")[COLUMNS]
    summary.index.name = "sequence"
    return summary


def score_tracking(result_paths: list[Path], sequence_dirs: list[Path], out_csv: Path,
                   out_md: Path, title: str, frame_ranges: list | None = None
                   ) -> pd.DataFrame:
    """Stage mot-metrics: Table 4 of the paper for one variant's results (sequences without
    gt are left out), per sequence and OVERALL; ``frame_ranges``: the frames scored of each
    sequence (its gt cut to them: the tracked half of the half protocol), None for all."""
    from msdoas.mot.formats import read_results
    from msdoas.mot.sequences import cut_frames, load_sequence
    frame_ranges = frame_ranges or [None] * len(sequence_dirs)
    if not len(result_paths) == len(sequence_dirs) == len(frame_ranges):
        raise ValueError("give one --sequence-dirs entry (and frame range) per results file")
    pairs = {}
    for result, folder, frames in zip(result_paths, sequence_dirs, frame_ranges):
        seq = load_sequence(folder)
        if not seq.has_gt:
            log.info("%s: no gt, not scored", seq.name)
            continue
        pairs[seq.name] = (cut_frames(seq.read_gt(), frames),
                           cut_frames(read_results(result, seq.info.seq_length), frames))
    if pairs:
        summary = mot_summary(pairs)
    else:  # every tracked sequence lacks gt (a MOT17 test split): nothing to score
        summary = pd.DataFrame(columns=COLUMNS, index=pd.Index([], name="sequence"))
    with atomic_path(out_csv) as tmp:
        summary.to_csv(tmp)
    write_text_atomic(out_md, to_markdown(summary, title))
    if pairs:
        overall = summary.loc["OVERALL"]
        log.info("%s: MOTA %.3f IDF1 %.3f IDsw %d", title, overall["MOTA"], overall["IDF1"],
                 overall["IDsw"])
    return summary
