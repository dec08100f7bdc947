"""What the Snakemake rules need to know about the dataset, decided from the config alone.

The synthetic default is planned (names, splits, detector copies) without generating it, so
the DAG is known before any job runs; a real root is discovered on disk. Either way the later
rules see the same :class:`SequenceRef` list and the same MOTChallenge paths.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from msdoas.mot.sequences import (FrameRange, Sequence, discover_sequences, format_frame_range,
                                  halves, load_sequence, preferred_detector,
                                  unique_sequences as mot_unique_sequences)
from msdoas.synth import VAL_SPLIT, SynthSettings, job_to_json, plan_sequences

SYNTH_ROOT = "results/data/SYN17"
VAL_HALF = "val-half"  # the split label of a train sequence's tracked (or tuning) part


@dataclass(frozen=True)
class SequenceRef:
    """One sequence folder as the workflow sees it (it may not exist yet)."""

    split: str
    name: str  # folder name, e.g. SYN-03-FRCNN or MOT17-02-FRCNN
    base: str  # the sequence without detector, e.g. SYN-03
    detector: str | None
    path: str  # the folder, relative to the working directory or absolute
    has_gt: bool = True  # a real test sequence (MOT17's, MOT20's) may have no gt
    length: int = 0  # frames (seqinfo.ini's seqLength; 0 for a planned synthetic one)
    frames: FrameRange | None = None  # the frames this use of it reads (None: all)

    @property
    def frame_range(self) -> str:
        """:attr:`frames` as the rules pass it (``FIRST:LAST`` or ``all``)."""
        return format_frame_range(self.frames)

    @property
    def gt(self) -> str:
        return f"{self.path}/gt/gt.txt"

    @property
    def det(self) -> str:
        return f"{self.path}/det/det.txt"

    @property
    def seqinfo(self) -> str:
        return f"{self.path}/seqinfo.ini"


def is_synthetic(config: dict[str, Any]) -> bool:
    return config["dataset"]["root"] is None


def benchmark_name(config: dict[str, Any]) -> str:
    """The dataset's name in TrackEval's layout: SYN17, or the root folder's name (MOT17)."""
    return Path(dataset_root(config)).resolve().name if not is_synthetic(config) else "SYN17"


def dataset_root(config: dict[str, Any]) -> str:
    return SYNTH_ROOT if is_synthetic(config) else str(config["dataset"]["root"])


def synth_settings(config: dict[str, Any]) -> SynthSettings:
    return SynthSettings.from_config(config["synth"])


def sequences(config: dict[str, Any]) -> list[SequenceRef]:
    """Every sequence folder (each detector copy) of the configured dataset."""
    if is_synthetic(config):
        settings = synth_settings(config)
        return [SequenceRef(split=p.split, name=f"{p.name}-{d}", base=p.name, detector=d,
                            path=f"{SYNTH_ROOT}/{p.split}/{p.name}-{d}")
                for p in plan_sequences(settings, config["seed"]) for d in settings.detectors]
    found = _discovered(config)
    return [_ref(s) for s in found]


def _discovered(config: dict[str, Any]) -> list[Sequence]:
    """The real root's sequences: every question the DAG asks (what is learnt, tracked,
    tuned on, the protocol) reads the same folders, so they are read once."""
    return _discover(str(config["dataset"]["root"]), tuple(config["dataset"]["splits"]))


@functools.lru_cache(maxsize=8)
def _discover(root: str, splits: tuple[str, ...]) -> list[Sequence]:
    return discover_sequences(root, splits)


def _ref(seq: Sequence, split: str | None = None) -> SequenceRef:
    return SequenceRef(split=seq.split if split is None else split, name=seq.name,
                       base=seq.base, detector=seq.detector, path=str(seq.path),
                       has_gt=seq.has_gt, length=seq.info.seq_length)


#: the evaluation protocols (dataset.protocol): ``identity`` scores tracking on the test
#: folder's sequences (with gt: the synthetic default); ``half`` learns from the first
#: half of each train sequence and tracks the second ("MOT17 val-half")
IDENTITY, HALF = "identity", "half"


def uses_tuned_settings(config: dict[str, Any]) -> bool:
    """Whether the track jobs take the tune target's winners (``tracker.use_tuned``; auto:
    a real root under the half protocol, whose own learning halves choose its settings)."""
    setting = config["tracker"].get("use_tuned", "auto")
    if setting == "auto":
        return not is_synthetic(config) and protocol(config) == HALF
    return bool(setting)


def protocol(config: dict[str, Any]) -> str:
    """``dataset.protocol``, with ``auto`` resolved: the half split for a real root none of
    whose held-out (non-train) sequences has gt (MOT17, MOT20, MOT15 as downloaded)."""
    chosen = config["dataset"].get("protocol", "auto")
    if chosen != "auto":
        return chosen
    if is_synthetic(config):
        return IDENTITY
    held_out = [ref for ref in sequences(config) if ref.split != "train"]
    return IDENTITY if any(ref.has_gt for ref in held_out) else HALF


def _halves(ref: SequenceRef) -> tuple[FrameRange, FrameRange]:
    try:
        return halves(ref.length)
    except ValueError as exc:
        raise ValueError(f"{ref.path}: {exc} (the half protocol: dataset.protocol: identity "
                         "tracks the test folder instead)") from None


def _learning_half(ref: SequenceRef) -> SequenceRef:
    return replace(ref, frames=_halves(ref)[0])


def _tracking_half(ref: SequenceRef) -> SequenceRef:
    return replace(ref, split=VAL_HALF, frames=_halves(ref)[1])


def _tuning_part(ref: SequenceRef) -> SequenceRef:
    """The tracker's validation frames under the half protocol: the second half of the
    learning half, which the tracked half does not contain."""
    first, last = _halves(ref)[0]
    return replace(ref, split=VAL_HALF, frames=(first + (last - first + 1) // 2, last))


def _train_with_gt(config: dict[str, Any]) -> list[SequenceRef]:
    return [ref for ref in sequences(config) if ref.split == "train" and ref.has_gt]


def unique_sequences(config: dict[str, Any]) -> list[SequenceRef]:
    """One copy per sequence (the copies share images and gt): what crops are taken from."""
    if is_synthetic(config):
        primary = preferred_detector(synth_settings(config).detectors)
        return [ref for ref in sequences(config) if ref.detector == primary]
    found = _discovered(config)
    return [_ref(s) for s in mot_unique_sequences(found)]


def learning_sequences(config: dict[str, Any]) -> list[SequenceRef]:
    """The unique sequences with gt: what crops, the identity split and everything learnt
    are made from (a sequence without gt is only tracked; the synthetic val/ sequences
    only tune the tracker). Under the half protocol, the train sequences' first halves."""
    refs = [ref for ref in unique_sequences(config) if ref.has_gt and ref.split != VAL_SPLIT]
    if protocol(config) == HALF:
        return [_learning_half(ref) for ref in refs if ref.split == "train"]
    return refs


def validation_sequences(config: dict[str, Any]) -> list[SequenceRef]:
    """Every detector copy of the tracker's validation sequences: what the ``tune`` target
    tracks to choose the tracker's settings. The synthetic val/ folder; under the half
    protocol, the second half of each train sequence's learning half."""
    if protocol(config) == HALF:
        return [_tuning_part(ref) for ref in _train_with_gt(config)]
    return [ref for ref in sequences(config) if ref.split == VAL_SPLIT]


def synth_job(config: dict[str, Any], base: str) -> str:
    """JSON of exactly what determines one synthetic sequence (Snakemake reruns on change)."""
    settings = synth_settings(config)
    plan = next(p for p in plan_sequences(settings, config["seed"]) if p.name == base)
    return job_to_json(plan, settings, config["seed"])


def by_base(refs: list[SequenceRef]) -> dict[str, SequenceRef]:
    """Unique sequences keyed by their base name (the key of crops and features files)."""
    table: dict[str, SequenceRef] = {}
    for ref in refs:
        if ref.base in table:
            raise ValueError(f"two sequences are both called {ref.base} "
                             f"({table[ref.base].path} and {ref.path}): rename one")
        table[ref.base] = ref
    return table


def group_by_base(refs) -> dict[str, list[SequenceRef]]:
    """Tracked sequences by base name: the detector copies that share their frames."""
    groups: dict[str, list[SequenceRef]] = {}
    for ref in refs:
        groups.setdefault(ref.base, []).append(ref)
    return groups


def tracked_sequences(config: dict[str, Any]) -> list[SequenceRef]:
    """Every detector copy of the sequences in ``tracker.splits`` (under the half protocol
    also every train sequence's second half, scored against its gt there), plus the real
    sequences named in ``tracker.real_sequences`` (scored against their own gt)."""
    refs = [ref for ref in sequences(config) if ref.split in config["tracker"]["splits"]]
    if protocol(config) == HALF:
        refs = [_tracking_half(ref) for ref in _train_with_gt(config)] + \
            [ref for ref in refs if ref.split != "train"]
    for folder in config["tracker"]["real_sequences"]:
        refs.append(_ref(load_sequence(folder), split="real"))
    names = [ref.name for ref in refs]
    duplicated = sorted({n for n in names if names.count(n) > 1})
    if duplicated:
        raise ValueError(f"tracked sequences share names {duplicated}: rename one folder")
    return refs
