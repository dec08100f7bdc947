"""The one place that turns the config into each stage's settings.

Every rule passes its job ``--settings`` as :func:`settings_json` of its stage, and each
stage's typed settings class (in the stage's own module) reads that JSON strictly: a key it
does not know is an error, never dropped. So each job's params are exactly what it depends
on: a changed ``tracker.overlay_frames`` reruns only the overlay, a new sequence in
``tracker.real_sequences`` only its own track jobs and the tables.

============== ============================================ ============================
stage          settings (keys)                              typed settings
============== ============================================ ============================
preview        frames                                       (an int)
crops          classes, min_visibility                      crops.CropSettings
split          val_fraction, test_fraction, seed            splits.SplitSettings
train-embedding the embedding keys but compile,              embedding.training.TrainSettings
               inference_batch
embed          width, fc, batch_norm, bf16, compile,         embedding.inference.InferenceSettings
               inference_batch (also embed-detections)
tracklets      the tracklets section                        tracklets.TrackletSettings
train-head     the head keys with the set's per_set          head.training.HeadSettings
               overrides but seed (the job's --seed is
               :func:`head_seed`)
track          the tracker's association keys (with the     tracking.settings.TrackerSettings
               variant's variant_settings), the
               detector's score thresholds, memory = T
tune           sequences (each validation sequence's        tuning.TuneSettings
               track settings), tuning.grid, rounds
overlay        frames                                       (an int)
============== ============================================ ============================

Torch-free: the Snakefile imports it to build the DAG.
"""

from __future__ import annotations

import json
from typing import Any, Callable

from msdoas.config import TRACKER_WORKFLOW_KEYS
from msdoas.mot.sequences import split_detector
from msdoas.tracking.variants import reads_setting, settings_variant_of

#: embedding keys used only to compute features (a change reruns features, not training)
EMBEDDING_INFERENCE_KEYS = ("compile", "inference_batch")
EMBEDDING_ARCH_KEYS = ("width", "fc", "batch_norm")
DEFAULT_DETECTOR = "default"  # the detector_scores entry of sequences without a suffix
HEAD_SEED_STRIDE = 1000  # head run s trains TRi from seed + i + 1000 s (no two runs share one)


def _preview(config: dict[str, Any]) -> int:
    return config["preview"]["frames"]


def _crops(config: dict[str, Any]) -> dict[str, Any]:
    return dict(config["crops"])


def _split(config: dict[str, Any]) -> dict[str, Any]:
    return {**config["split"], "seed": config["seed"]}


def _train_embedding(config: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in config["embedding"].items() if k not in EMBEDDING_INFERENCE_KEYS}


def _embed(config: dict[str, Any]) -> dict[str, Any]:
    keys = EMBEDDING_ARCH_KEYS + ("bf16",) + EMBEDDING_INFERENCE_KEYS
    return {k: config["embedding"][k] for k in keys}


def _tracklets(config: dict[str, Any]) -> dict[str, Any]:
    return dict(config["tracklets"])


def _head_section(config: dict[str, Any], train_set: str) -> dict[str, Any]:
    """The shared ``head`` keys with the ``per_set`` overrides of ``train_set``."""
    section = {k: v for k, v in config["head"].items() if k != "per_set"}
    section.update(config["head"].get("per_set", {}).get(train_set, {}))
    return section


#: the reference heads of the tables, each the head section with these keys replaced: the
#: literal separable layer (the ablation), the distance-set baseline, the default with the
#: LSTM and interaction branches (what decided the default) and the paper's architecture
#: trained as the paper trains it (Adagrad, lr 0.05, weight decay 5e-4)
REFERENCE_HEADS: dict[str, dict[str, Any]] = {
    "concat": {"contrast": "concat"},
    "distances": {"contrast": "distances"},
    "lstm": {"contrast": "coherence"},
    "paper": {"contrast": "interaction", "optimizer": "adagrad", "lr": 0.05,
              "weight_decay": 0.0005},
}


def _train_head(config: dict[str, Any], train_set: str, reference: str | None = None
                ) -> dict[str, Any]:
    """The head settings of ``train_set`` (TR1..TR5) with its ``per_set`` overrides, so
    a change to one head's overrides reruns only that head; ``reference``: one of
    :data:`REFERENCE_HEADS` (the literal ``concat`` head trains
    ``evaluation.ablation_epochs``: it stays at chance however long it trains). The seed is
    not a setting: it is the job's --seed."""
    section = {k: v for k, v in _head_section(config, train_set).items() if k != "seed"}
    if reference is not None:
        section.update(REFERENCE_HEADS[reference])
    if reference == "concat":
        section["epochs"] = config["evaluation"]["ablation_epochs"]
    return section


def reference_heads(config: dict[str, Any]) -> list[str]:
    """The reference heads ``all`` trains, as model names (``concat-TR5``, ...): each of
    :data:`REFERENCE_HEADS` on its ``evaluation`` training sets."""
    evaluation = config["evaluation"]
    concat = evaluation["ablation_train_set"]
    sets = {"concat": [] if concat is None else [concat],
            "distances": [evaluation["baseline_train_set"]],
            "lstm": evaluation["lstm_train_sets"], "paper": evaluation["paper_train_sets"]}
    return [f"{name}-{train_set}" for name in REFERENCE_HEADS for train_set in sets[name]]


def head_seed(config: dict[str, Any], train_set: str, run: int | None = None) -> int:
    """The training seed of the head on ``train_set``: ``seed + i`` for TRi in run 0 (the
    default ``head.seed``), plus ``HEAD_SEED_STRIDE`` per run; ``run`` defaults to the set's
    ``head.seed`` (the seed_spread target passes each of ``evaluation.spread_seeds``)."""
    if run is None:
        run = _head_section(config, train_set)["seed"]
    return config["seed"] + int(train_set.removeprefix("TR")) + HEAD_SEED_STRIDE * int(run)


def score_thresholds(config: dict[str, Any], detector: str | None) -> dict[str, float]:
    """The [low, high] detection-score thresholds of a detector (DPM scores are margins)."""
    table = config["tracker"]["detector_scores"]
    low, high = table.get(detector or DEFAULT_DETECTOR, table[DEFAULT_DETECTOR])
    return {"low_score": float(low), "high_score": float(high)}


def _track(config: dict[str, Any], sequence: str, variant: str | None = None
           ) -> dict[str, Any]:
    """One track job: the association settings with ``variant``'s own values
    (``tracker.variant_settings``, the tune target's winners; ``ssdoas@msdoas``: msdoas's),
    the thresholds of
    ``sequence``'s detector (its folder name's suffix) and T, the features a track keeps.
    A variant's job gets only the keys it reads (motion: no appearance key), so a key it
    ignores never reruns it; without a variant (``tune``), every key."""
    tracker = config["tracker"]
    section = {k: v for k, v in tracker.items() if k not in TRACKER_WORKFLOW_KEYS}
    own = tracker.get("variant_settings", {}).get(
        None if variant is None else settings_variant_of(variant), {})
    settings = {**section, **own}
    if variant is not None:
        settings = {k: v for k, v in settings.items() if reads_setting(variant, k)}
    return {**settings, **score_thresholds(config, split_detector(sequence)[1]),
            "memory": config["tracklets"]["T"]}


def _tune(config: dict[str, Any], sequences: list[str]) -> dict[str, Any]:
    """One tune job (each variant's the same): the track settings of each validation
    sequence (folder names) without any variant's own values, so that the search and its
    winners do not depend on the winners pasted into ``tracker.variant_settings``; the grid
    and the rounds."""
    tuning = config.get("tuning", {})
    return {"sequences": {name: _track(config, name) for name in sequences},
            **{k: tuning[k] for k in ("grid", "rounds", "min_gain") if k in tuning}}


def _transfer(config: dict[str, Any], sequences: list[str], variant: str) -> dict[str, Any]:
    """One transfer job: like tune's, but each sequence's settings are ``variant``'s
    configured ones (its winners), the point the single-key changes move from."""
    return {**_tune(config, sequences),
            "sequences": {name: _track(config, name, variant) for name in sequences}}


def _interpolate(config: dict[str, Any]) -> dict[str, Any]:
    """One interpolate job: ``max_gap`` where the config sets it (else its dataclass
    default); which variants are interpolated is the workflow's business."""
    return {k: v for k, v in config.get("interpolation", {}).items() if k != "variants"}


def _overlay(config: dict[str, Any]) -> int:
    return config["tracker"]["overlay_frames"]


STAGES: dict[str, Callable[..., Any]] = {
    "preview": _preview, "crops": _crops, "split": _split,
    "train-embedding": _train_embedding, "embed": _embed, "embed-detections": _embed,
    "tracklets": _tracklets, "tracklet-summary": _tracklets, "train-head": _train_head,
    "track": _track, "tune": _tune, "transfer": _transfer, "interpolate": _interpolate,
    "overlay": _overlay,
}


def stage_settings(config: dict[str, Any], stage: str, **context: str) -> Any:
    """The settings of one job of ``stage`` (``context``: ``train_set`` for train-head,
    ``sequence`` and ``variant`` for track, ``sequences`` for tune)."""
    if stage not in STAGES:
        raise KeyError(f"no settings for stage {stage!r}; stages: {', '.join(STAGES)}")
    return STAGES[stage](config, **context)


def settings_json(config: dict[str, Any], stage: str, **context: str) -> str:
    """:func:`stage_settings` as the JSON a rule passes (sorted keys: a stable param)."""
    return json.dumps(stage_settings(config, stage, **context), sort_keys=True)
