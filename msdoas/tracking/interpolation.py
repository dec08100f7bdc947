"""Offline gap interpolation of a tracker's output, reported as a variant of its own.

An online tracker cannot report a person while nothing matches it; once the track is matched
again, the frames between its two reported boxes are a gap whose both ends are known. Filling
each gap of at most ``max_gap`` frames with the boxes linearly between them is the
post-process that ByteTrack (``tools/interpolation.py``, 20 frames) and BoT-SORT report as
their offline numbers. It needs the future, so it is never the online variant's result: the
pipeline writes it as ``<variant>-interpolated`` (``interpolation.variants``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from msdoas.config import StageSettings
from msdoas.mot.formats import read_results, write_results

log = logging.getLogger(__name__)

#: the name suffix of an interpolated variant (``msdoas`` -> ``msdoas-interpolated``)
INTERPOLATED_SUFFIX = "-interpolated"


@dataclass(frozen=True)
class InterpolationSettings(StageSettings):
    """One interpolate job: gaps of up to ``max_gap`` missing frames are filled (0: none)."""

    max_gap: int = 30

    def __post_init__(self) -> None:
        if isinstance(self.max_gap, bool) or not isinstance(self.max_gap, int) \
                or self.max_gap < 0:
            raise ValueError(f"interpolation.max_gap must be an integer >= 0, not "
                             f"{self.max_gap!r}")


def interpolate_gaps(results: pd.DataFrame, max_gap: int) -> pd.DataFrame:
    """``results`` (``msdoas.mot.formats.RESULT_COLUMNS``) plus, for every track, boxes in
    each run of at most ``max_gap`` frames it skips between two reported frames: x, y, w, h
    linear in the frame number, the score of the box before the gap. Sorted by frame, then
    id."""
    rows = results.sort_values(["id", "frame"], kind="stable").reset_index(drop=True)
    frame = rows["frame"].to_numpy(np.int64)
    same_track = rows["id"].to_numpy()[1:] == rows["id"].to_numpy()[:-1]
    missing = frame[1:] - frame[:-1] - 1
    before = np.flatnonzero(same_track & (missing >= 1) & (missing <= max_gap))
    if not len(before):
        return results.sort_values(["frame", "id"], kind="stable").reset_index(drop=True)
    counts = missing[before]
    start = np.repeat(before, counts)  # the row before the gap, once per filled frame
    step = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts) + 1
    weight = step / (counts + 1).repeat(counts)
    boxes = rows[["x", "y", "w", "h"]].to_numpy(np.float64)
    filled = pd.DataFrame({
        "frame": (frame[start] + step).astype(rows["frame"].dtype),
        "id": rows["id"].to_numpy()[start],
        **{c: boxes[start, k] + weight * (boxes[start + 1, k] - boxes[start, k])
           for k, c in enumerate(("x", "y", "w", "h"))},
        "score": rows["score"].to_numpy()[start],
    })
    combined = pd.concat([rows, filled], ignore_index=True)
    return combined.sort_values(["frame", "id"], kind="stable").reset_index(drop=True)


def interpolate_job(results: Path, out: Path, settings: InterpolationSettings
                    ) -> pd.DataFrame:
    """Stage interpolate: one sequence's track file with its gaps filled (module doc)."""
    table = read_results(results)
    filled = interpolate_gaps(table, settings.max_gap)
    write_results(out, filled)
    log.info("%s: %d boxes, %d filled in gaps of up to %d frames", results, len(filled),
             len(filled) - len(table), settings.max_gap)
    return filled
