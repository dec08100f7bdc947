"""What the Snakemake rules need to know about the dataset, decided from the config alone.

The synthetic default is planned (names, splits, detector copies) without generating it, so
the DAG is known before any job runs; a real root is discovered on disk. Either way the later
rules see the same :class:`SequenceRef` list and the same MOTChallenge paths.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from msdoas import mot
from msdoas.synth import VAL_SPLIT, SynthSettings, job_to_json, plan_sequences

SYNTH_ROOT = "results/data/SYN17"


@dataclass(frozen=True)
class SequenceRef:
    """One sequence folder as the workflow sees it (it may not exist yet)."""

    split: str
    name: str  # folder name, e.g. SYN-03-FRCNN or MOT17-02-FRCNN
    base: str  # the sequence without detector, e.g. SYN-03
    detector: str | None
    path: str  # the folder, relative to the working directory or absolute
    has_gt: bool = True  # a real test sequence (MOT17's, MOT20's) may have no gt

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
    found = mot.discover_sequences(config["dataset"]["root"], config["dataset"]["splits"])
    return [_ref(s) for s in found]


def _ref(seq: mot.Sequence, split: str | None = None) -> SequenceRef:
    return SequenceRef(split=seq.split if split is None else split, name=seq.name,
                       base=seq.base, detector=seq.detector, path=str(seq.path),
                       has_gt=seq.has_gt)


def unique_sequences(config: dict[str, Any]) -> list[SequenceRef]:
    """One copy per sequence (the copies share images and gt): what crops are taken from."""
    if is_synthetic(config):
        primary = mot.preferred_detector(synth_settings(config).detectors)
        return [ref for ref in sequences(config) if ref.detector == primary]
    found = mot.discover_sequences(config["dataset"]["root"], config["dataset"]["splits"])
    return [_ref(s) for s in mot.unique_sequences(found)]


def learning_sequences(config: dict[str, Any]) -> list[SequenceRef]:
    """The unique sequences with gt: what crops, the identity split and everything learnt
    are made from (a sequence without gt is only tracked; the synthetic val/ sequences
    only tune the tracker)."""
    return [ref for ref in unique_sequences(config) if ref.has_gt and ref.split != VAL_SPLIT]


def validation_sequences(config: dict[str, Any]) -> list[SequenceRef]:
    """Every detector copy of the tracker's validation sequences (the synthetic val/):
    what the ``tune`` target tracks to choose the tracker's settings."""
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
    """Every detector copy of the sequences in ``tracker.splits``, plus the real sequences
    named in ``tracker.real_sequences`` (scored against their own gt)."""
    refs = [ref for ref in sequences(config) if ref.split in config["tracker"]["splits"]]
    for folder in config["tracker"]["real_sequences"]:
        refs.append(_ref(mot.load_sequence(folder), split="real"))
    names = [ref.name for ref in refs]
    duplicated = sorted({n for n in names if names.count(n) > 1})
    if duplicated:
        raise ValueError(f"tracked sequences share names {duplicated}: rename one folder")
    return refs
