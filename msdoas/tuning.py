"""Choosing the tracker's settings on validation sequences (the ``tune`` target).

The train sequences' people trained the embedding and the heads, so settings chosen on them
would over-trust appearance; the test sequences are never looked at. :func:`tune_tracker`
tracks the validation sequences (the synthetic ``val/`` folder: people no model learnt
from) with one variant, changing one ``tuning.grid`` key at a time from the configured
settings (coordinate descent, ``tuning.rounds`` passes; a value is kept only where it raises
HOTA by more than ``tuning.min_gain``, IDF1 breaking exact ties: a gain a few hundredths of
a point on three sequences is their noise, and chasing it moves settings that other
sequences then pay for) and writes every setting tried with its scores. Every variant gets
the same grid and the same budget, but for the keys it does not read (motion only reads no
appearance key), so msdoas is not the only one tuned.

``results/tuning/<variant>.csv``, one row per setting tried, in the order tried:
``variant`` (string), ``trial`` (int: 0 is the configured settings), ``round`` (int),
``key`` and ``value`` (string: the key changed from the best so far and its value; empty
for trial 0), ``settings`` (string: JSON of every grid key's value), ``HOTA``, ``IDF1``,
``MOTA``, ``DetA``, ``AssA`` (float, fractions), ``IDsw`` (int) and ``chosen`` (bool: the
winner, one row); each trial's time is in the log, so that a rerun writes the same bytes. :func:`tuning_table` joins them into
``results/tuning/tracker.csv`` (same columns) and writes the winners as the config
snippet ``results/tuning/best.yaml`` (``tracker.variant_settings``) and a Markdown table.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from msdoas.atomic import atomic_path, write_text_atomic
from msdoas.config import StageSettings
from msdoas.errors import MsdoasError

log = logging.getLogger(__name__)

SCORES = ("HOTA", "IDF1", "MOTA", "DetA", "AssA", "IDsw")


@dataclass(frozen=True)
class TuneSettings(StageSettings):
    """One tune job: each validation sequence's configured track settings (by folder name),
    the grid of values per tracker key, the number of coordinate-descent rounds and the
    HOTA gain (a fraction) a changed value must beat to be kept."""

    sequences: dict[str, dict[str, Any]] = field(default_factory=dict)
    grid: dict[str, list] = field(default_factory=dict)
    rounds: int = 2
    min_gain: float = 0.0

    def grid_for(self, variant: str) -> dict[str, list]:
        """The grid keys ``variant`` reads (motion: no appearance key)."""
        from msdoas.tracking.variants import reads_setting
        return {k: list(v) for k, v in self.grid.items() if reads_setting(variant, k)}


@dataclass
class _Validation:
    """The validation sequences, read once: gt, kept detections and their features."""

    names: list[str]
    gt: list[pd.DataFrame]
    det: list[pd.DataFrame]
    features: list[np.ndarray | None]
    frames: list[int]
    sizes: list[tuple[int, int]] = field(default_factory=list)  # (width, height) of each


def _load(sequence_dirs: list[Path], features_files: list[Path] | None, variant: str,
          settings: TuneSettings, frame_ranges: list) -> _Validation:
    from msdoas.features import read_detection_features
    from msdoas.mot.sequences import cut_frames, load_sequence
    from msdoas.tracking.run import tracked_rows
    from msdoas.tracking.variants import needs_of
    data = _Validation([], [], [], [], [])
    for k, folder in enumerate(sequence_dirs):
        seq = load_sequence(folder)
        if not seq.has_gt:
            raise MsdoasError(f"{folder}: a validation sequence needs gt/gt.txt to score it")
        if seq.name not in settings.sequences:
            raise MsdoasError(f"--settings names no track settings for {seq.name}")
        det = seq.read_det()
        keep, (_, last) = tracked_rows(det, settings.sequences[seq.name]["low_score"],
                                       frame_ranges[k], seq.info.seq_length)
        features = None
        if needs_of(variant).features:
            features = read_detection_features(features_files[k], det)[keep]
        data.names.append(seq.name)
        data.gt.append(cut_frames(seq.read_gt(), frame_ranges[k]))
        data.det.append(det[keep].reset_index(drop=True))
        data.features.append(features)
        data.frames.append(last)
        data.sizes.append((seq.info.im_width, seq.info.im_height))
    return data


def _score(data: _Validation, variant: str, settings: TuneSettings, trial: dict[str, Any],
           head) -> dict[str, float]:
    """Track every validation sequence with ``trial`` over the configured settings."""
    from msdoas.metrics.scoring import mot_summary
    from msdoas.tracking.run import track_detections
    from msdoas.tracking.settings import TrackerSettings
    from msdoas.tracking.tracker import Tracker
    pairs = {}
    for k, name in enumerate(data.names):
        tracker_settings = TrackerSettings.from_config({**settings.sequences[name], **trial})
        tracker = Tracker(tracker_settings, variant, head, data.sizes[k])
        results = track_detections(tracker, data.det[k], data.features[k], data.frames[k])
        pairs[name] = (data.gt[k], results)
    overall = mot_summary(pairs).loc["OVERALL"]
    return {key: float(overall[key]) for key in SCORES}


def _better(scores: dict[str, float], best: dict[str, float], min_gain: float = 0.0) -> bool:
    """A HOTA more than ``min_gain`` higher, or the same HOTA and a higher IDF1."""
    gain = scores["HOTA"] - best["HOTA"]
    return gain > min_gain or (gain == 0 and scores["IDF1"] > best["IDF1"])


def _descend(evaluate, start: dict[str, Any], grid: dict[str, list], rounds: int,
             min_gain: float = 0.0) -> tuple[list[dict], dict[str, Any]]:
    """Coordinate descent from ``start`` over ``grid``; every trial's row, and the best."""
    rows: list[dict] = []
    tried: dict[str, dict] = {}

    def trial(settings: dict[str, Any], round_: int, key: str, value: Any) -> dict:
        text = json.dumps(settings, sort_keys=True)
        if text not in tried:
            started = time.perf_counter()
            scores = evaluate(settings)
            tried[text] = {"trial": len(rows), "round": round_, "key": key,
                           "value": "" if key == "" else json.dumps(value),
                           "settings": text, **scores}
            rows.append(tried[text])
            log.info("trial %d %s: HOTA %.4f IDF1 %.4f IDsw %d (%.1f s)", len(rows) - 1,
                     f"{key}={value}" if key else "(the configured settings)",
                     scores["HOTA"], scores["IDF1"], scores["IDsw"],
                     time.perf_counter() - started)
        return tried[text]

    best_settings = dict(start)
    best = trial(best_settings, 0, "", None)
    for round_ in range(1, rounds + 1):
        changed = False
        for key, values in grid.items():
            for value in values:
                row = trial({**best_settings, key: value}, round_, key, value)
                if _better(row, best, min_gain):
                    best, best_settings, changed = row, {**best_settings, key: value}, True
        if not changed:
            break
    return rows, best_settings


def _head_of(variant: str, head_file: Path | None):
    """The variant's MS-DoAS head, or None where it needs none."""
    from msdoas.tracking.variants import needs_of
    if not needs_of(variant).head:
        return None
    if head_file is None:
        raise MsdoasError(f"the {variant} variant needs --head (an MS-DoAS head file)")
    from msdoas.tracking.run import load_tracking_head
    return load_tracking_head(Path(head_file))


def tune_tracker(sequence_dirs: list[Path], variant: str, settings: TuneSettings, out: Path,
                 features_files: list[Path] | None = None, head_file: Path | None = None,
                 frame_ranges: list | None = None) -> pd.DataFrame:
    """Stage tune: one variant's settings tried on the validation sequences (module doc);
    ``frame_ranges``: the frames of each that are tracked and scored (None: all)."""
    from msdoas.tracking.variants import needs_of
    needs = needs_of(variant)
    if not sequence_dirs:
        raise MsdoasError("no validation sequences to tune on: the synthetic default has "
                          "them in val/ (synth.val_sequences), the half protocol in each "
                          "train sequence's learning half")
    if needs.features and (features_files is None
                              or len(features_files) != len(sequence_dirs)):
        raise MsdoasError("give one --detections file per --sequence-dirs entry")
    head = _head_of(variant, head_file)
    frame_ranges = frame_ranges or [None] * len(sequence_dirs)
    if len(frame_ranges) != len(sequence_dirs):
        raise MsdoasError("give one --frame-ranges entry per --sequence-dirs entry")
    data = _load(sequence_dirs, features_files, variant, settings, frame_ranges)
    grid = settings.grid_for(variant)
    from msdoas.tracking.settings import TrackerSettings
    configured = TrackerSettings.from_config(settings.sequences[data.names[0]])
    start = {key: getattr(configured, key) for key in grid}  # a key left out: its default
    rows, best = _descend(lambda trial: _score(data, variant, settings, trial, head),
                          start, grid, settings.rounds, settings.min_gain)
    table = pd.DataFrame(rows)
    table.insert(0, "variant", variant)
    table["IDsw"] = table["IDsw"].astype(np.int64)
    table["chosen"] = table["settings"] == json.dumps(best, sort_keys=True)
    with atomic_path(out) as tmp:
        table.to_csv(tmp, index=False)
    log.info("%s: best of %d trials %s", variant, len(table), best)
    return table


TRANSFER_COLUMNS = ("variant", "change", "key", "value", "val_HOTA", "real_HOTA",
                    "val_delta", "real_delta", "val_IDF1", "real_IDF1", "real_MOTA",
                    "real_IDsw")


@dataclass(frozen=True)
class Domain:
    """Sequences of one domain of the transfer check: folders, features, tracked frames."""

    dirs: list[Path]
    features: list[Path] | None
    frames: list | None = None


def single_key_changes(start: dict[str, Any], grid: dict[str, list]) -> list[tuple[str, Any]]:
    """Every grid value of one key other than ``start``'s, the other keys as in ``start``."""
    return [(key, value) for key, values in grid.items() for value in values
            if value != start[key]]


def transfer_check(val: Domain, real: Domain, variant: str, settings: TuneSettings, out: Path,
                   head_file: Path | None = None) -> pd.DataFrame:
    """Stage transfer: the same single-key changes around ``variant``'s configured settings
    scored on the validation sequences and on real ones; their HOTA deltas side by side
    (``TRANSFER_COLUMNS``; change 0 is the configured settings). Settings chosen on the
    validation sequences transfer where the two deltas rank the changes alike."""
    head = _head_of(variant, head_file)
    domains = [_load(d.dirs, d.features, variant, settings, d.frames or [None] * len(d.dirs))
               for d in (val, real)]
    grid = settings.grid_for(variant)
    from msdoas.tracking.settings import TrackerSettings
    configured = TrackerSettings.from_config(settings.sequences[domains[0].names[0]])
    start = {key: getattr(configured, key) for key in grid}
    rows = []
    for change, (key, value) in enumerate([("", None), *single_key_changes(start, grid)]):
        trial = start if key == "" else {**start, key: value}
        scores = [_score(data, variant, settings, trial, head) for data in domains]
        rows.append({"variant": variant, "change": change, "key": key,
                     "value": "" if key == "" else json.dumps(value),
                     "val_HOTA": scores[0]["HOTA"], "real_HOTA": scores[1]["HOTA"],
                     "val_IDF1": scores[0]["IDF1"], "real_IDF1": scores[1]["IDF1"],
                     "real_MOTA": scores[1]["MOTA"], "real_IDsw": int(scores[1]["IDsw"])})
        log.info("change %d %s: HOTA val %.4f real %.4f", change, f"{key}={value}" if key
                 else "(configured)", scores[0]["HOTA"], scores[1]["HOTA"])
    table = pd.DataFrame(rows)
    table["val_delta"] = table["val_HOTA"] - table.loc[0, "val_HOTA"]
    table["real_delta"] = table["real_HOTA"] - table.loc[0, "real_HOTA"]
    table = table[list(TRANSFER_COLUMNS)]
    with atomic_path(out) as tmp:
        table.to_csv(tmp, index=False)
    return table


def spearman(table: pd.DataFrame) -> float:
    """Rank correlation of the validation and real HOTA deltas of the changes."""
    from scipy.stats import spearmanr
    changes = table[table["change"] > 0]
    if len(changes) < 3:
        return float("nan")
    return float(spearmanr(changes["val_delta"], changes["real_delta"]).statistic)


def transfer_table(tables: list[Path], out_csv: Path, out_md: Path, out_png: Path
                   ) -> pd.DataFrame:
    """Stage transfer-table: every variant's changes in one CSV, the Spearman correlation
    of each variant's deltas in Markdown, and a scatter of the deltas."""
    table = pd.concat([pd.read_csv(p, keep_default_na=False) for p in tables],
                      ignore_index=True)
    with atomic_path(out_csv) as tmp:
        table.to_csv(tmp, index=False)
    lines = ["# Do settings chosen on val/ transfer to real sequences?", "",
             "| variant | changes | Spearman (HOTA deltas) | val HOTA | real HOTA |",
             "|---|---|---|---|---|"]
    for variant, part in table.groupby("variant", sort=False):
        base = part[part["change"] == 0].iloc[0]
        lines.append(f"| {variant} | {int((part['change'] > 0).sum())} | "
                     f"{spearman(part):.2f} | {100 * base.val_HOTA:.1f} | "
                     f"{100 * base.real_HOTA:.1f} |")
    write_text_atomic(out_md, "\n".join(lines) + "\n")
    _transfer_figure(table, out_png)
    return table


def _transfer_figure(table: pd.DataFrame, out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 5))
    for variant, part in table[table["change"] > 0].groupby("variant", sort=False):
        ax.scatter(100 * part["val_delta"], 100 * part["real_delta"],
                   label=f"{variant} (Spearman {spearman(table[table.variant == variant]):.2f})")
    ax.axhline(0, color="grey", lw=0.5)
    ax.axvline(0, color="grey", lw=0.5)
    ax.set_xlabel("HOTA change on val/ (points)")
    ax.set_ylabel("HOTA change on the real sequences (points)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def tuning_table(tables: list[Path], out_csv: Path, out_md: Path, out_yaml: Path
                 ) -> pd.DataFrame:
    """Stage tuning-table: every variant's trials in one CSV, the winners as a Markdown
    table and as the ``tracker.variant_settings`` config snippet."""
    import yaml
    table = pd.concat([pd.read_csv(path, keep_default_na=False) for path in tables],
                      ignore_index=True)
    with atomic_path(out_csv) as tmp:
        table.to_csv(tmp, index=False)
    chosen = table[table["chosen"].astype(str) == "True"]
    winners = {row.variant: json.loads(row.settings) for row in chosen.itertuples()}
    write_text_atomic(out_yaml, "# the tune target's winners (results/tuning/tracker.csv):\n"
                      + yaml.safe_dump({"tracker": {"variant_settings": winners}},
                                       sort_keys=True))
    lines = ["# Tracker settings chosen on the validation sequences", "",
             "| variant | trials | HOTA | IDF1 | MOTA | IDsw | settings |",
             "|---|---|---|---|---|---|---|"]
    for row in chosen.itertuples():
        trials = int((table["variant"] == row.variant).sum())
        lines.append(f"| {row.variant} | {trials} | {100 * row.HOTA:.1f} | "
                     f"{100 * row.IDF1:.1f} | {100 * row.MOTA:.1f} | {row.IDsw} | "
                     f"`{row.settings}` |")
    write_text_atomic(out_md, "\n".join(lines) + "\n")
    return table
