"""One tracking job's settings (:class:`TrackerSettings`), apart from the tracker so that the
track state and the tracker both read them without importing each other."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from msdoas.config import StageSettings
from msdoas.errors import MsdoasError

#: what a matched track reports: its matched detection's box, or the Kalman-corrected box
#: (which lags a detection it was matched to at a low IoU)
REPORT_BOXES = ("detection", "kalman")
#: how a DoAS is read: as the embedding gives it, or rescaled so that the sequence's own
#: same-frame detection pairs (different people) read as the N2M loss's negative margin
APPEARANCE_SCALES = ("none", "negatives")


@dataclass(frozen=True)
class TrackerSettings(StageSettings):
    """One tracking job's settings: the ``tracker`` section with the thresholds of the
    sequence's detector resolved, and T (``tracklets.T``, the features a track keeps)."""

    high_score: float = 0.5
    low_score: float = 0.1
    appearance_weight: float = 0.6
    max_cost: float = 0.7
    min_iou: float = 0.1
    iou_threshold: float = 0.5
    min_hits: int = 3
    confirm_first_frame: bool = False
    tentative_iou: float = 0.3
    max_age: int = 30
    gating: bool = True
    report_box: str = "detection"
    coast_frames: int = 5
    coast_min_hits: int = 0
    coast_min_precision: float = 0.5
    coast_at_border: bool = False
    reid: bool = True
    reid_similarity: float = 0.9
    reid_radius: float = 2.0
    appearance_scale: str = "negatives"
    bf16: str | bool = "auto"
    memory: int = 15

    def __post_init__(self) -> None:
        if self.appearance_scale not in APPEARANCE_SCALES:
            raise ValueError(f"appearance_scale must be one of {APPEARANCE_SCALES}, not "
                             f"{self.appearance_scale!r}")
        if self.report_box not in REPORT_BOXES:
            raise ValueError(f"report_box must be one of {REPORT_BOXES}, not "
                             f"{self.report_box!r}")


def chosen_settings(table_path: Path, variant: str) -> dict[str, Any]:
    """The winner of a tune table (one variant's ``results/tuning/<variant>.csv``)."""
    import pandas as pd
    table = pd.read_csv(table_path, keep_default_na=False)
    chosen = table[(table["chosen"].astype(str) == "True") & (table["variant"] == variant)]
    if len(chosen) != 1:
        raise MsdoasError(f"{table_path}: {len(chosen)} chosen rows for {variant}, not 1: "
                          "rerun the tune target (snakemake --cores 2 tune)")
    return json.loads(chosen["settings"].iloc[0])
