"""Appearance features of every detection of a sequence's detector copies, embedded once.

The appearance trackers (msdoas, ssdoas) of all three detector copies of a sequence need the
same kind of features; embedding them in one job per sequence decodes each frame once for
all copies' boxes and keeps torch out of the tracking jobs. Every detection of ``det.txt``
is embedded (not only those above a tracker's score threshold), so a tracker setting never
re-embeds anything.

File layout and schema: :mod:`msdoas.features` (``results/detections/<base>/<sequence>.parquet``).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd

from msdoas.errors import MsdoasError
from msdoas.features import BOX_COLUMNS
from msdoas.mot.sequences import Sequence, load_sequence

log = logging.getLogger(__name__)


def check_shared_images(copies: list[Sequence]) -> None:
    """Detector copies of one sequence must show the same frames (MOT17 copies do)."""
    first = copies[0]
    for seq in copies[1:]:
        if (seq.info.seq_length, seq.info.im_width, seq.info.im_height) != (
                first.info.seq_length, first.info.im_width, first.info.im_height):
            raise MsdoasError(f"{seq.path}: seqinfo.ini differs from {first.path} "
                              "(length or image size); detector copies must share frames")


def crop_all_copies(copies: list[Sequence], progress: bool = False
                    ) -> tuple[list[pd.DataFrame], np.ndarray]:
    """Each copy's det table and the (n, 128, 64, 3) crops of all of them, in order."""
    from msdoas.crops import crops_by_frame
    check_shared_images(copies)
    dets = [seq.read_det().reset_index(drop=True) for seq in copies]
    frames = np.concatenate([d["frame"].to_numpy() for d in dets]) if dets else np.zeros(0)
    boxes = np.concatenate([d[BOX_COLUMNS].to_numpy(np.float64) for d in dets]) \
        if dets else np.zeros((0, 4))
    pixels = crops_by_frame(copies[0], frames, boxes, progress,
                            desc=f"det crops {copies[0].base}")
    return dets, pixels


def embed_detections(model_path: Path, sequence_dirs: list[Path], outs: list[Path],
                     settings, device_name: str = "auto", progress: bool = True) -> None:
    """Stage embed-detections: the features of every detection of one sequence's detector
    copies, one file per copy (``settings``: :class:`embedding.inference.InferenceSettings`)."""
    from msdoas.embedding.inference import embed_with_settings, resolve_device
    from msdoas.embedding.net import load_model
    from msdoas.features import write_detection_features
    if len(outs) != len(sequence_dirs):
        raise MsdoasError("give one --out file per --sequence-dirs folder")
    device = resolve_device(device_name)
    model = load_model(model_path, device, expected=settings.arch)
    copies = [load_sequence(d) for d in sequence_dirs]
    dets, pixels = crop_all_copies(copies, progress=progress)
    features, bf16, compiled = embed_with_settings(model, pixels, device, settings,
                                                   progress=progress)
    start = 0
    for det, out in zip(dets, outs):
        write_detection_features(out, det, features[start:start + len(det)])
        start += len(det)
    log.info("%s: %d detections of %d copies embedded (bf16 %s, compiled %s)", copies[0].base,
             len(pixels), len(copies), bf16, compiled)
