"""``python -m msdoas <stage> ...``: every pipeline stage by hand, as the rules run it.

Each command only parses its arguments and calls its stage's entry function (named in
:data:`COMMANDS`). ``--settings`` is the JSON the rule passes (:mod:`msdoas.settings`); left
out, it is taken from ``--config`` (default: the project's config.yaml), so a stage can be
run by hand with the project's settings.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import logging
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from msdoas.errors import ConfigError, MsdoasError

log = logging.getLogger("msdoas")


# --------------------------------------------------------------------------- shared helpers


def _config(args: argparse.Namespace) -> dict:
    from msdoas.config import load_config
    return load_config(args.config)


def _settings(args: argparse.Namespace, cls: type | None = None, **context: str) -> Any:
    """The stage's settings: ``--settings`` JSON, else the config's (see msdoas.settings)."""
    from msdoas.settings import stage_settings
    if args.settings is None:
        section = stage_settings(_config(args), args.command, **context)
    else:
        try:
            section = json.loads(args.settings)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"--settings is not valid JSON ({exc}): {args.settings!r}")
    return section if cls is None else cls.from_config(section)


def _progress(args: argparse.Namespace) -> bool:
    return not args.quiet


# --------------------------------------------------------------------------- commands


def cmd_validate_config(args: argparse.Namespace) -> None:
    _config(args)
    print(f"{args.config or 'config.yaml'}: valid")


def cmd_sequences(args: argparse.Namespace) -> None:
    from msdoas import pipeline
    config = _config(args)
    refs = pipeline.unique_sequences(config) if args.unique else pipeline.sequences(config)
    for ref in refs:
        print(f"{ref.split or '-'}\t{ref.name}\t{ref.base}\t{ref.detector or '-'}\t{ref.path}")


def cmd_synth(args: argparse.Namespace) -> None:
    from msdoas.synth import generate_job, generate_named
    if args.job is not None:  # what the Snakemake rule passes: one fully planned sequence
        generate_job(args.job, args.root, progress=_progress(args))
    else:
        generate_named(_config(args), args.root, args.sequence, args.seed, _progress(args))


def cmd_preview(args: argparse.Namespace) -> None:
    from msdoas.plots import render_preview
    frames = args.frames if args.frames is not None else _settings(args)
    log.info("preview written to %s", render_preview(args.sequence_dir, args.out, frames))


def cmd_crops(args: argparse.Namespace) -> None:
    from msdoas.crops import CropSettings, crop_sequence
    crop_sequence(args.sequence_dir, args.out, _settings(args, CropSettings), _progress(args),
                  args.frame_range)


def cmd_split(args: argparse.Namespace) -> None:
    from msdoas.splits import SplitSettings, split_identities
    split_identities(args.crops, args.folders, args.out, _settings(args, SplitSettings))


def cmd_train_embedding(args: argparse.Namespace) -> None:
    from msdoas.embedding.training import TrainSettings, train_model
    train_model(args.crops, args.split, args.out_model, args.out_history,
                _settings(args, TrainSettings), args.seed, args.device, _progress(args))


def cmd_embed(args: argparse.Namespace) -> None:
    from msdoas.embedding.inference import InferenceSettings, embed_sequence
    embed_sequence(args.model, args.crops, args.split, args.out,
                   _settings(args, InferenceSettings), args.device, _progress(args))


def cmd_tracklets(args: argparse.Namespace) -> None:
    from msdoas.tracklets import TrackletSettings, make_tracklet_set
    make_tracklet_set(args.set, args.crops, args.split, args.out,
                      _settings(args, TrackletSettings), args.seed)


def cmd_tracklet_summary(args: argparse.Namespace) -> None:
    from msdoas.tracklets import TrackletSettings, summarise_sets
    summarise_sets(args.sets, args.out, _settings(args, TrackletSettings))


def cmd_train_head(args: argparse.Namespace) -> None:
    from msdoas.head.training import HeadSettings, fit_head
    from msdoas.settings import head_seed
    train_set = Path(args.train).stem
    settings = _settings(args, HeadSettings, train_set=train_set)
    seed = args.seed if args.seed is not None else head_seed(_config(args), train_set)
    fit_head(args.train, args.val, args.features, args.out_model, args.out_history, settings,
             seed, _progress(args))


def cmd_head_weights(args: argparse.Namespace) -> None:
    from msdoas.tracking.head_inference import export_head_weights
    export_head_weights(args.model, args.out)


def cmd_evaluate(args: argparse.Namespace) -> None:
    from msdoas.evaluation import SINGLE_SHOT, evaluate_head, evaluate_single_shot
    if args.model == SINGLE_SHOT:
        evaluate_single_shot(args.tracklets, args.features, args.out)
    else:
        evaluate_head(Path(args.model), args.tracklets, args.features, args.out)


def cmd_tables(args: argparse.Namespace) -> None:
    from msdoas.evaluation import write_tables
    write_tables(args.rocs, args.out_dir)


def cmd_seed_spread(args: argparse.Namespace) -> None:
    from msdoas.evaluation import seed_spread
    seed_spread(args.rocs, args.out_csv, args.out_md)


def cmd_roc_figures(args: argparse.Namespace) -> None:
    from msdoas.evaluation import roc_figures
    roc_figures(args.rocs, args.out_dir)


def cmd_embed_detections(args: argparse.Namespace) -> None:
    from msdoas.detections import embed_detections
    from msdoas.embedding.inference import InferenceSettings
    embed_detections(args.model, args.sequence_dirs, args.out,
                     _settings(args, InferenceSettings), args.device, _progress(args))


def cmd_track(args: argparse.Namespace) -> None:
    from msdoas.tracking.run import EmbedHere, track_sequence
    from msdoas.tracking.settings import TrackerSettings
    section = _settings(args, sequence=Path(args.sequence_dir).name, variant=args.variant)
    if args.tuned is not None:
        from msdoas.tracking.settings import chosen_settings
        from msdoas.tracking.variants import settings_variant_of
        section = {**section, **chosen_settings(args.tuned, settings_variant_of(args.variant))}
    settings = TrackerSettings.from_config(section)
    embed_here = None
    if args.embedding is not None:
        embed_here = EmbedHere(args.embedding, args.bf16, args.compile, args.device)
    track_sequence(args.sequence_dir, args.out, args.variant, settings, args.detections,
                   args.head, embed_here, args.threads or 1, _progress(args),
                   args.frame_range)


def cmd_interpolate(args: argparse.Namespace) -> None:
    from msdoas.tracking.interpolation import InterpolationSettings, interpolate_job
    interpolate_job(args.results, args.out, _settings(args, InterpolationSettings))


def cmd_tune(args: argparse.Namespace) -> None:
    import torch

    from msdoas.tuning import TuneSettings, tune_tracker
    torch.set_num_threads(max(1, args.threads or 1))
    settings = _settings(args, TuneSettings,
                         sequences=[Path(folder).name for folder in args.sequence_dirs])
    tune_tracker(args.sequence_dirs, args.variant, settings, args.out, args.detections,
                 args.head, args.frame_ranges)


def cmd_tuning_table(args: argparse.Namespace) -> None:
    from msdoas.tuning import tuning_table
    tuning_table(args.tables, args.out_csv, args.out_md, args.out_yaml)


def cmd_mot_metrics(args: argparse.Namespace) -> None:
    from msdoas.metrics.scoring import score_tracking
    score_tracking(args.results, args.sequence_dirs, args.out_csv, args.out_md, args.title,
                   args.frame_ranges)


def cmd_transfer(args: argparse.Namespace) -> None:
    import torch

    from msdoas.tuning import Domain, TuneSettings, transfer_check
    torch.set_num_threads(max(1, args.threads or 1))
    folders = [*args.sequence_dirs, *args.real_dirs]
    settings = _settings(args, TuneSettings, sequences=[Path(f).name for f in folders],
                         variant=args.variant)
    transfer_check(Domain(args.sequence_dirs, args.detections, args.frame_ranges),
                   Domain(args.real_dirs, args.real_detections), args.variant, settings,
                   args.out, args.head)


def cmd_transfer_table(args: argparse.Namespace) -> None:
    from msdoas.tuning import transfer_table
    transfer_table(args.tables, args.out_csv, args.out_md, args.out_png)


def cmd_trackeval_export(args: argparse.Namespace) -> None:
    from msdoas.errors import MsdoasError
    from msdoas.metrics.export import export_trackeval
    per_variant = len(args.sequence_dirs)
    if len(args.results) != per_variant * len(args.variants):
        raise MsdoasError("give one --results file per variant and sequence, variant by "
                          "variant in --variants order")
    results = {v: args.results[k * per_variant:(k + 1) * per_variant]
               for k, v in enumerate(args.variants)}
    export_trackeval(results, args.sequence_dirs, args.out, args.benchmark,
                     frame_ranges=args.frame_ranges)


def cmd_submission(args: argparse.Namespace) -> None:
    from msdoas.mot.submission import pack_submission
    log.info("submission written to %s", pack_submission(args.results, args.out))


def cmd_mot_comparison(args: argparse.Namespace) -> None:
    from msdoas.metrics.export import compare_variants
    compare_variants(args.tables, args.out_csv, args.out_md)


def cmd_overlay(args: argparse.Namespace) -> None:
    from msdoas.mot.formats import read_results
    from msdoas.plots import tracking_video
    frames = args.frames if args.frames is not None else _settings(args)
    log.info("overlay written to %s", tracking_video(
        args.sequence_dir, read_results(args.results), args.out, frames=frames,
        first=args.first_frame))


def cmd_benchmark_table(args: argparse.Namespace) -> None:
    from msdoas.benchmarks import write_table
    table = write_table(args.dir, args.out_csv, args.out_md)
    log.info("%d rules, %d job records gathered into %s", len(table) - 1,
             int(table["jobs"].iloc[-1]) if len(table) else 0, args.out_csv)


# --------------------------------------------------------------------------- the table


def _auto_or_bool(value: str) -> str | bool:
    if value not in ("auto", "true", "false"):
        raise argparse.ArgumentTypeError(f"{value!r}: give auto, true or false")
    return value if value == "auto" else value == "true"


def _path(flag: str, help: str | None = None, required: bool = True) -> tuple:
    return (flag,), {"type": Path, "required": required, "help": help}


def _paths(flag: str, help: str | None = None) -> tuple:
    return (flag,), {"type": Path, "nargs": "+", "required": True, "help": help}


SETTINGS = (("--settings",), {"default": None, "help": "the stage's settings as JSON, as the "
                                                        "rule passes them (default: --config's)"})
CONFIG = (("--config",), {"type": Path, "default": None,
                          "help": "config file (default: the project's config.yaml)"})
SEED = (("--seed",), {"type": int, "default": 0})
HEAD_SEED = (("--seed",), {"type": int, "default": None,
                          "help": "default: the config's head seed of the TR set (head.seed)"})
DEVICE = (("--device",), {"default": "auto", "help": "auto, cpu or cuda"})
QUIET = (("--quiet",), {"action": "store_true", "help": "no progress bar"})
THREADS = (("--threads",), {"type": int, "default": None,
                            "help": "CPU threads (the rule's threads); default: all"})
FRAMES = (("--frames",), {"type": int, "default": None, "help": "default: --config's"})


def _frame_range(text: str):
    from msdoas.mot.sequences import parse_frame_range
    try:
        return parse_frame_range(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


FRAME_RANGE = (("--frame-range",), {"type": _frame_range, "default": None,
                                    "help": "FIRST:LAST: only those frames (default: all)"})
FRAME_RANGES = (("--frame-ranges",), {"type": _frame_range, "nargs": "+", "default": None,
                                      "help": "FIRST:LAST or all, one per --sequence-dirs "
                                              "entry (default: all frames of each)"})


@dataclass(frozen=True)
class Command:
    """One ``python -m msdoas`` command: its name, help, function and options."""

    name: str
    help: str
    run: Callable[[argparse.Namespace], None]
    options: tuple[tuple, ...] = field(default=())


def _commands() -> list[Command]:
    """Every command, in the order of the stages."""
    return _learning_commands() + _tracking_commands()


def _learning_commands() -> list[Command]:
    """The data and learning stages' commands, up to the 5x5 evaluation."""
    return [
        Command("validate-config", "check a config file", cmd_validate_config, (CONFIG,)),
        Command("sequences", "list the dataset's sequence folders", cmd_sequences, (
            CONFIG, (("--unique",), {"action": "store_true",
                                     "help": "one detector copy per sequence"}))),
        Command("synth", "generate synthetic sequences", cmd_synth, (
            CONFIG, (("--root",), {"type": Path, "default": Path("results/data/SYN17")}),
            (("--sequence",), {"action": "append", "help": "e.g. SYN-03 (repeatable)"}),
            (("--job",), {"help": "one planned sequence as JSON, as the workflow passes it"}),
            (("--seed",), {"type": int, "default": None, "help": "default: --config's"}),
            QUIET, THREADS)),
        Command("preview", "render frames with gt boxes to a JPEG sheet", cmd_preview, (
            _path("--sequence-dir"), _path("--out"), FRAMES, CONFIG, SETTINGS)),
        Command("crops", "cut 64x128 gt crops of one sequence to Parquet", cmd_crops, (
            _path("--sequence-dir"), _path("--out"), FRAME_RANGE, SETTINGS, CONFIG, QUIET,
            THREADS)),
        Command("split", "split identities into train / val / test", cmd_split, (
            _paths("--crops"), (("--folders",), {"nargs": "+", "required": True,
                                                 "help": "train/test folder of each file"}),
            _path("--out"), SETTINGS, CONFIG)),
        Command("train-embedding", "Siamese training of the VGG11 embedding",
                cmd_train_embedding, (
                    _paths("--crops"), _path("--split"), _path("--out-model"),
                    _path("--out-history"), SETTINGS, CONFIG, SEED, DEVICE, QUIET, THREADS)),
        Command("embed", "features of every crop of one sequence", cmd_embed, (
            _path("--model"), _path("--crops"), _path("--split"), _path("--out"), SETTINGS,
            CONFIG, DEVICE, QUIET, THREADS)),
        Command("tracklets", "one feature-tracklet set, e.g. TR4", cmd_tracklets, (
            (("--set",), {"required": True, "help": "TR1..TR5, VAL1..VAL5 or TS1..TS5"}),
            _paths("--crops"), _path("--split"), _path("--out"), SETTINGS, CONFIG, SEED,
            THREADS)),
        Command("tracklet-summary", "counts and histograms of tracklet sets",
                cmd_tracklet_summary, (_paths("--sets"), _path("--out"), SETTINGS, CONFIG)),
        Command("train-head", "train one MS-DoAS head on a TR set", cmd_train_head, (
            _path("--train"), _path("--val"), _paths("--features"), _path("--out-model"),
            _path("--out-history"), SETTINGS, CONFIG, HEAD_SEED, QUIET, THREADS)),
        Command("head-weights", "a head's weights as NumPy arrays, for the tracker",
                cmd_head_weights, (_path("--model"), _path("--out"))),
        Command("evaluate", "ROC tables of a head (or ssdoas) on test sets", cmd_evaluate, (
            (("--model",), {"required": True, "help": "a head .pt file, or 'ssdoas'"}),
            _paths("--tracklets", "test sets, each scored once"), _paths("--features"),
            _paths("--out", "one ROC file per --tracklets set, in the same order"), THREADS)),
        Command("tables", "max F1 / accuracy tables from ROC files", cmd_tables, (
            _paths("--rocs", "results/roc/<MODEL>_<TS>.csv files"), _path("--out-dir"))),
        Command("seed-spread", "mean and sd of max accuracy over head seeds",
                cmd_seed_spread, (_paths("--rocs", "<MODEL>-seed<S>_<TS>.csv files"),
                                  _path("--out-csv"), _path("--out-md"))),
        Command("roc-figures", "ROC figures per model and per test set", cmd_roc_figures, (
            _paths("--rocs"), _path("--out-dir"))),
    ]


def _tracking_commands() -> list[Command]:
    """The tracking stages' commands (detection features, tracker, metrics, exports)."""
    from msdoas.tracking.variants import VARIANTS, settings_swaps
    return [
        Command("embed-detections", "features of every detection of a sequence's detector "
                "copies", cmd_embed_detections, (
                    _path("--model"), _paths("--sequence-dirs", "copies sharing frames"),
                    _paths("--out", "one per folder"), SETTINGS, CONFIG, DEVICE, QUIET,
                    THREADS)),
        Command("track", "run the online tracker on one sequence", cmd_track, (
            _path("--sequence-dir"), _path("--out"), FRAME_RANGE,
            (("--variant",), {"choices": [*VARIANTS, *settings_swaps(VARIANTS)],
                              "default": VARIANTS[0]}),
            _path("--detections", "its detection features (embed-detections)", False),
            _path("--embedding", "or a model file, to embed the detections here", False),
            _path("--head", "an MS-DoAS head, e.g. results/heads/TR5.pt", False),
            _path("--tuned", "a tune table (results/tuning/<variant>.csv): its chosen "
                  "settings replace these keys' values", False),
            SETTINGS, CONFIG,
            (("--bf16",), {"default": "auto", "type": _auto_or_bool,
                           "help": "--embedding: embedding.bf16 (auto, true, false)"}),
            (("--compile",), {"default": "auto", "type": _auto_or_bool,
                              "help": "--embedding: embedding.compile (auto, true, false)"}),
            DEVICE, QUIET, (("--threads",), {"type": int, "default": 1}))),
        Command("tune", "choose one variant's tracker settings on validation sequences",
                cmd_tune, (
                    _paths("--sequence-dirs", "validation sequences (with gt)"),
                    (("--variant",), {"choices": VARIANTS, "default": VARIANTS[0]}),
                    (("--detections",), {"type": Path, "nargs": "+", "default": None,
                                         "help": "their detection features, one per folder"}),
                    _path("--head", "the msdoas variant's MS-DoAS head", False),
                    FRAME_RANGES, _path("--out"), SETTINGS, CONFIG, THREADS)),
        Command("transfer", "the same single-key setting changes scored on validation and "
                "on real sequences", cmd_transfer, (
                    _paths("--sequence-dirs", "validation sequences (with gt)"),
                    _paths("--real-dirs", "real sequences (with gt), tracked whole"),
                    (("--variant",), {"choices": VARIANTS, "default": VARIANTS[0]}),
                    (("--detections",), {"type": Path, "nargs": "+", "default": None,
                                         "help": "validation detection features"}),
                    (("--real-detections",), {"type": Path, "nargs": "+", "default": None,
                                              "help": "real detection features"}),
                    _path("--head", "the msdoas variant's MS-DoAS head", False),
                    FRAME_RANGES, _path("--out"), SETTINGS, CONFIG, THREADS)),
        Command("transfer-table", "the transfer changes of every variant, their Spearman "
                "correlation and a figure", cmd_transfer_table, (
                    _paths("--tables"), _path("--out-csv"), _path("--out-md"),
                    _path("--out-png"))),
        Command("tuning-table", "every variant's tuning trials in one table, the winners "
                "as a config snippet", cmd_tuning_table, (
                    _paths("--tables"), _path("--out-csv"), _path("--out-md"),
                    _path("--out-yaml"))),
        Command("mot-metrics", "MOTChallenge metrics of tracker results", cmd_mot_metrics, (
            _paths("--results"), _paths("--sequence-dirs"), FRAME_RANGES,
            (("--title",), {"default": "Tracking"}), _path("--out-csv"), _path("--out-md"),
            THREADS)),
        Command("trackeval-export", "gt and results in TrackEval's folder layout",
                cmd_trackeval_export, (
                    _paths("--results", "variant by variant, one file per sequence"),
                    (("--variants",), {"nargs": "+", "required": True}),
                    _paths("--sequence-dirs"), FRAME_RANGES,
                    (("--benchmark",), {"required": True}),
                    _path("--out"))),
        Command("interpolate", "fill a track file's short gaps (the offline variant)",
                cmd_interpolate, (_path("--results"), _path("--out"), SETTINGS, CONFIG)),
        Command("submission", "pack results files as a MOTChallenge submission zip",
                cmd_submission, (_paths("--results", "one file per sequence folder"),
                                  _path("--out"))),
        Command("mot-comparison", "one table of the variants' global metrics",
                cmd_mot_comparison, (_paths("--tables"), _path("--out-csv"),
                                     _path("--out-md"))),
        Command("overlay", "an MP4 of tracker results drawn on the frames", cmd_overlay, (
            _path("--sequence-dir"), _path("--results"), _path("--out"), FRAMES,
            (("--first-frame",), {"type": int, "default": 1,
                                  "help": "the first frame drawn (where tracking starts)"}),
            CONFIG, SETTINGS)),
        Command("benchmark-table", "gather Snakemake benchmark records", cmd_benchmark_table, (
            (("--dir",), {"type": Path, "default": Path("results/benchmarks")}),
            _path("--out-csv"), _path("--out-md"))),
    ]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m msdoas", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true")
    sub = parser.add_subparsers(dest="command", required=True)
    for command in _commands():
        p = sub.add_parser(command.name, help=command.help, description=command.help)
        for flags, options in command.options:
            p.add_argument(*flags, **options)
        p.set_defaults(func=command.run)
    return parser


#: glibc ``mallopt`` parameters of a job (M_MMAP_THRESHOLD, M_TRIM_THRESHOLD, M_TOP_PAD):
#: arrays up to 1 GiB come from the heap, and freed memory stays there for the next array.
MALLOC_PARAMETERS = {-3: 1 << 30, -1: (1 << 31) - 1, -2: 256 << 20}
#: set to ``default`` to leave the C allocator as it is (``bench/hugepages.py --setting malloc``)
MALLOC_VARIABLE = "MSDOAS_MALLOC"
_GLIBC_MALLOC_VARIABLES = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_")


def keep_freed_memory() -> bool:
    """Let glibc reuse freed memory instead of returning it to the system at once.

    By default glibc maps each large array afresh and unmaps it when freed, so a job that
    makes many batch-sized arrays faults in every page of each one again: on this project's
    machine an evaluate or embed job spent a third of its time in those faults
    (docs/performance.md). A job's memory then
    stays at its high-water mark until it exits. Not done where the user set glibc's own
    variables or ``MSDOAS_MALLOC=default``, or where the C library has no ``mallopt``."""
    if os.environ.get(MALLOC_VARIABLE) == "default" or any(
            variable in os.environ for variable in _GLIBC_MALLOC_VARIABLES):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    return all(mallopt(parameter, value) == 1 for parameter, value in MALLOC_PARAMETERS.items())


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    keep_freed_memory()
    if getattr(args, "threads", None):
        # Before torch or NumPy's BLAS start their pools: a job uses the threads its rule
        # was given, so parallel jobs do not oversubscribe the cores.
        for variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            os.environ[variable] = str(args.threads)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        args.func(args)
    except MsdoasError as exc:
        log.error("%s", exc)
        return 2
    return 0
