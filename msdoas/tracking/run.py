"""The tracking stage: one sequence's det.txt through the tracker to MOT results.

:func:`track_sequence` is what ``python -m msdoas track`` and the ``track`` rule run: read
the sequence, keep the detections above the low score threshold, take their features (from
the ``embed_detections`` file, or embedded here from a model file when run by hand), run
the tracker frame by frame (:func:`track_detections`) and write the results atomically.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from msdoas.errors import MsdoasError
from msdoas.mot.formats import write_results
from msdoas.mot.sequences import FrameRange, Sequence, load_sequence
from msdoas.tracking.variants import needs_of
from msdoas.tracking.settings import TrackerSettings
from msdoas.tracking.tracker import Tracker

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EmbedHere:
    """Embed the kept detections in the tracking job (by hand, without embed_detections)."""

    model: Path
    bf16: str | bool = "auto"
    compile: str | bool = "auto"
    device: str = "auto"


def track_detections(tracker: Tracker, det: pd.DataFrame, features: np.ndarray | None,
                     n_frames: int, progress: bool = False, desc: str = "track"
                     ) -> pd.DataFrame:
    """Run ``tracker`` frame by frame; returns MOT results (frame, id, x, y, w, h, score).

    The detections are sorted by frame once (stable: a frame keeps its order), so that each
    frame's boxes and features are slices, not copies.
    """
    from tqdm import tqdm

    frame_of = det["frame"].to_numpy()
    order = np.argsort(frame_of, kind="stable")
    bounds = np.searchsorted(frame_of[order], np.arange(1, n_frames + 2))
    boxes = det[["x", "y", "w", "h"]].to_numpy(np.float64)[order]
    scores = det["score"].to_numpy(np.float64)[order]
    if features is not None:
        features = features[order]
    out = [(np.zeros(0, np.int32), np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros(0))]
    for frame in tqdm(range(1, n_frames + 1), desc=desc, unit="frame", disable=not progress,
                      mininterval=2.0):
        take = slice(bounds[frame - 1], bounds[frame])
        ids, shown, shown_scores = tracker.step(boxes[take], scores[take],
                                                None if features is None else features[take])
        out.append((np.full(len(ids), frame, np.int32), ids, shown, shown_scores))
    frames, ids, shown, shown_scores = (np.concatenate(parts) for parts in zip(*out))
    return pd.DataFrame({"frame": frames, "id": ids.astype(np.int32), "x": shown[:, 0],
                         "y": shown[:, 1], "w": shown[:, 2], "h": shown[:, 3],
                         "score": shown_scores})


def tracked_rows(det: pd.DataFrame, low_score: float, frames: FrameRange | None,
                 seq_length: int) -> tuple[np.ndarray, FrameRange]:
    """The det rows a tracking run sees (score >= ``low_score``, inside ``frames``) as a
    mask, and the frame range it runs over (all of the sequence for None)."""
    first, last = frames or (1, seq_length)
    frame = det["frame"].to_numpy()
    return ((det["score"].to_numpy() >= low_score) & (frame >= first) & (frame <= last),
            (first, last))


def _kept_features(seq: Sequence, det: pd.DataFrame, keep: np.ndarray,
                   features_file: Path | None, embed_here: EmbedHere | None,
                   progress: bool) -> np.ndarray:
    """Features of the detections ``keep`` of ``det``: read, or embedded here."""
    if features_file is not None:  # what the rule passes: embedded once per sequence
        from msdoas.features import read_detection_features
        return read_detection_features(features_file, det)[keep]
    if embed_here is None:
        raise MsdoasError("an appearance tracker needs --detections (features from "
                          "embed-detections) or --embedding (a model file)")
    from msdoas.crops import crops_by_frame
    from msdoas.embedding.inference import embed, resolve_device, use_compile
    from msdoas.embedding.net import load_model
    from msdoas.modelio import use_bf16
    device = resolve_device(embed_here.device)
    kept = det[keep]  # only the detections the tracker will see, cut from det read once
    pixels = crops_by_frame(seq, kept["frame"].to_numpy(),
                            kept[["x", "y", "w", "h"]].to_numpy(float), progress=progress,
                            desc=f"det crops {seq.name}")
    model = load_model(embed_here.model, device)
    return embed(model, pixels, device, bf16=use_bf16(embed_here.bf16, device),
                 compiled=use_compile(embed_here.compile, device, len(pixels), model.arch))


def load_tracking_head(path: Path, threads: int = 1):
    """A head's weights file (.npz, :func:`~msdoas.tracking.head_inference.save_head_weights`:
    no torch unless the head has an LSTM) or its model file (.pt, loaded with torch)."""
    if path.suffix == ".npz":
        from msdoas.tracking.head_inference import load_head_weights
        weights = load_head_weights(path)
        if weights.arch.uses_lstm:
            _torch_threads(threads)
        return weights
    _torch_threads(threads)
    from msdoas.head.model import load_head
    return load_head(path)


def _torch_threads(threads: int) -> None:
    import torch
    torch.set_num_threads(max(1, threads))


def track_sequence(sequence_dir: Path, out: Path, variant: str, settings: TrackerSettings,
                   features_file: Path | None = None, head: Path | None = None,
                   embed_here: EmbedHere | None = None, threads: int = 1,
                   progress: bool = True, frames: FrameRange | None = None
                   ) -> pd.DataFrame:
    """Track one sequence folder with one variant and write ``out`` (MOTChallenge results);
    ``frames``: only those (the tracked half of the half protocol), frame numbers kept."""
    started = time.perf_counter()
    seq = load_sequence(sequence_dir)
    det = seq.read_det()
    keep, (first, last) = tracked_rows(det, settings.low_score, frames, seq.info.seq_length)
    needs = needs_of(variant)
    features = None
    if needs.features:
        features = _kept_features(seq, det, keep, features_file, embed_here, progress)
    det = det[keep].reset_index(drop=True)
    model = None
    if needs.head:
        if head is None:
            raise MsdoasError(f"the {variant} tracker needs --head (an MS-DoAS head file)")
        model = load_tracking_head(Path(head), threads)
    embedded = time.perf_counter()
    tracker = Tracker(settings, variant, model, (seq.info.im_width, seq.info.im_height))
    results = track_detections(tracker, det, features, last, progress=progress,
                               desc=f"{variant} {seq.name}")
    done = time.perf_counter()
    write_results(out, results)
    # The frames before ``first`` have no detections: no tracks, next to no time.
    log.info("%s %s: %d frames, %d detections, %d result boxes, %d tracks; association "
             "%.0f frames/s (%.1f s before it)", variant, seq.name, last - first + 1,
             len(det), len(results), results["id"].nunique(),
             (last - first + 1) / max(done - embedded, 1e-9), embedded - started)
    return results
