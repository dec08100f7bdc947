"""MOTChallenge tracking metrics (paper Table 4), counted as the official devkit and
TrackEval count them.

Preprocessing follows the official MOT17 evaluation: per frame, tracker boxes matched
(Hungarian, IoU >= 0.5) to gt boxes of distractor classes (2 person on vehicle, 7 static
person, 8 distractor, 12 reflection) are dropped; gt is kept where ``consider != 0`` and
class = 1 (MOT15 gt reads as class 1); visibility is not used. The metrics are TrackEval's
own classes (the reference implementation) on those boxes: ``CLEAR`` (MOTA, FP, FN, IDsw,
MT/ML, MOTP, detection precision and recall), ``Identity`` (IDF1 and the paper's P/R:
identity precision IDP and recall IDR) and ``HOTA`` (HOTA, DetA, AssA, averaged over its 19
IoU thresholds). An ID switch is counted against a gt's match in the previous frame it was
matched in, as the devkit does; py-motmetrics 1.4 counts against any earlier match
(py-motmetrics issue 132) and finds fewer, so it is only a cross-check here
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
from scipy.optimize import linear_sum_assignment

from msdoas.atomic import atomic_dir, atomic_path, write_text_atomic
from msdoas.boxes import iou

log = logging.getLogger(__name__)

DISTRACTOR_CLASSES = (2, 7, 8, 12)
IOU_THRESHOLD = 0.5

#: (TrackEval metric class, field, column of our tables); MT and ML become shares of GT.
FIELDS = [("CLEAR", "MOTA", "MOTA"), ("CLEAR", "CLR_FP", "FP"), ("CLEAR", "CLR_FN", "FN"),
          ("CLEAR", "IDSW", "IDsw"), ("Identity", "IDF1", "IDF1"), ("Identity", "IDP", "IDP"),
          ("Identity", "IDR", "IDR"), ("CLEAR", "MT", "MT"), ("CLEAR", "ML", "ML"),
          ("CLEAR", "CLR_Pr", "DetPr"), ("CLEAR", "CLR_Re", "DetRe"), ("CLEAR", "MOTP", "MOTP"),
          ("HOTA", "HOTA", "HOTA"), ("HOTA", "DetA", "DetA"), ("HOTA", "AssA", "AssA")]
COLUMNS = [c for _, _, c in FIELDS[:11]] + ["GT"] + [c for _, _, c in FIELDS[11:]]
PERCENT = {"MOTA", "IDF1", "IDP", "IDR", "DetPr", "DetRe", "MT", "ML", "HOTA", "DetA", "AssA"}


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
                   out_md: Path, title: str, frame_ranges: list | None = None
                   ) -> pd.DataFrame:
    """Stage mot-metrics: Table 4 of the paper for one variant's results (sequences without
    gt are left out), per sequence and OVERALL; ``frame_ranges``: the frames scored of each
    sequence (its gt cut to them: the tracked half of the half protocol), None for all."""
    from msdoas import mot
    frame_ranges = frame_ranges or [None] * len(sequence_dirs)
    if not len(result_paths) == len(sequence_dirs) == len(frame_ranges):
        raise ValueError("give one --sequence-dirs entry (and frame range) per results file")
    pairs = {}
    for result, folder, frames in zip(result_paths, sequence_dirs, frame_ranges):
        seq = mot.load_sequence(folder)
        if not seq.has_gt:
            log.info("%s: no gt, not scored", seq.name)
            continue
        pairs[seq.name] = (mot.cut_frames(seq.read_gt(), frames),
                           mot.cut_frames(mot.read_results(result, seq.info.seq_length),
                                          frames))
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


def compare_variants(table_paths: list[Path], out_csv: Path, out_md: Path) -> pd.DataFrame:
    """Stage mot-comparison: the OVERALL rows of the variants' tables side by side."""
    rows = []
    for path in table_paths:
        table = pd.read_csv(path, index_col=0)
        if "OVERALL" not in table.index:  # no tracked sequence with gt
            continue
        row = table.loc["OVERALL"].copy()
        row.name = Path(path).stem.removeprefix("mot_")
        rows.append(row)
    comparison = pd.DataFrame(rows)
    comparison.index.name = "tracker"
    with atomic_path(out_csv) as tmp:
        comparison.to_csv(tmp)
    write_text_atomic(out_md, to_markdown(comparison, "Tracker variants, all test sequences "
                                          "and detectors", row_label="tracker"))
    return comparison


def export_trackeval(tracker_results: Mapping[str, list[Path]], sequence_dirs: list[Path],
                     out_dir: Path, benchmark: str, split: str = "tracked",
                     frame_ranges: list | None = None) -> Path:
    """Stage trackeval-export: the tracked sequences' gt and every variant's results in
    TrackEval's layout, so TrackEval's own ``run_mot_challenge.py`` (or its ``Evaluator``)
    scores the same results and gives the same HOTA:

    ``<out>/gt/mot_challenge/<BENCH>-<split>/<SEQ>/{gt/gt.txt, seqinfo.ini}``,
    ``<out>/gt/mot_challenge/seqmaps/<BENCH>-<split>.txt`` and
    ``<out>/trackers/mot_challenge/<BENCH>-<split>/<variant>/data/<SEQ>.txt``.
    ``tracker_results``: variant -> one results file per sequence folder (in their order);
    sequences without gt are left out, as the tables leave them out. ``frame_ranges``: the
    frames scored of each sequence (the gt is cut to them, frame numbers and seqLength
    kept: TrackEval's empty timesteps count for nothing), None for all."""
    import shutil

    from msdoas import mot
    name = f"{benchmark}-{split}"
    frame_ranges = frame_ranges or [None] * len(sequence_dirs)
    with atomic_dir(out_dir) as staging:
        gt_root, scored = staging / "gt" / "mot_challenge" / name, []
        for folder, frames in zip(sequence_dirs, frame_ranges):
            seq = mot.load_sequence(folder)
            if not seq.has_gt:
                continue
            (gt_root / seq.name / "gt").mkdir(parents=True)
            # As read (a MOT15 gt in MOT17's 9 columns, class 1, as the tables score it, so
            # that TrackEval's MOT17 preprocessing accepts it), cut to the scored frames.
            mot.write_gt(gt_root / seq.name / "gt" / "gt.txt",
                         mot.cut_frames(seq.read_gt(), frames))
            shutil.copyfile(seq.path / "seqinfo.ini", gt_root / seq.name / "seqinfo.ini")
            scored.append(seq.name)
        staging_seqmaps = staging / "gt" / "mot_challenge" / "seqmaps"
        staging_seqmaps.mkdir(parents=True)
        (staging_seqmaps / f"{name}.txt").write_text(
            "name\n" + "".join(f"{s}\n" for s in scored))
        for variant, paths in tracker_results.items():
            data = staging / "trackers" / "mot_challenge" / name / variant / "data"
            data.mkdir(parents=True)
            for path, folder in zip(paths, sequence_dirs):
                if Path(folder).name in scored:
                    shutil.copyfile(path, data / f"{Path(folder).name}.txt")
    return Path(out_dir)
