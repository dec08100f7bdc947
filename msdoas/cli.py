"""``python -m msdoas <stage> ...``: every pipeline stage by hand, as the rules run it."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from msdoas.errors import MsdoasError

log = logging.getLogger("msdoas")


def _setup_logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def _config(args: argparse.Namespace) -> dict:
    from msdoas.config import load_config
    return load_config(args.config)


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
    from msdoas.synth import SynthSettings, generate_sequence, job_from_json, plan_sequences
    if args.job is not None:  # what the Snakemake rule passes: one fully planned sequence
        plan, settings, seed = job_from_json(args.job)
        generate_sequence(plan, settings, seed, args.root, progress=not args.quiet)
        return
    config = _config(args)
    seed = config["seed"] if args.seed is None else args.seed
    settings = SynthSettings.from_config(config["synth"])
    plans = plan_sequences(settings, seed)
    wanted = set(args.sequence or [p.name for p in plans])
    unknown = wanted - {p.name for p in plans}
    if unknown:
        raise SystemExit(f"unknown sequence(s) {sorted(unknown)}; planned: "
                         f"{', '.join(p.name for p in plans)}")
    for plan in plans:
        if plan.name in wanted:
            generate_sequence(plan, settings, seed, args.root, progress=not args.quiet)


def cmd_preview(args: argparse.Namespace) -> None:
    from msdoas.plots import render_preview
    out = render_preview(args.sequence_dir, args.out, frames=args.frames)
    log.info("preview written to %s", out)


def cmd_crops(args: argparse.Namespace) -> None:
    from msdoas import mot
    from msdoas.crops import extract_crops, write_crops
    seq = mot.load_sequence(args.sequence_dir)
    meta, pixels = extract_crops(seq, args.classes, args.min_visibility,
                                 progress=not args.quiet)
    write_crops(args.out, meta, pixels)
    log.info("%s: %d crops of %d identities written to %s", seq.base, len(meta),
             meta["id"].nunique(), args.out)


def cmd_split(args: argparse.Namespace) -> None:
    import pandas as pd

    from msdoas.atomic import atomic_path
    from msdoas.crops import read_crop_meta
    from msdoas.splits import make_identity_split
    if len(args.crops) != len(args.folders):
        raise SystemExit("give one --folders entry per crops file")
    metas, folder_of = [], {}
    for path, folder in zip(args.crops, args.folders):
        meta = read_crop_meta(path)[["seq", "id"]]
        metas.append(meta)
        folder_of.update({seq: folder for seq in meta["seq"].unique()})
    table = make_identity_split(pd.concat(metas, ignore_index=True), folder_of,
                                args.val_fraction, args.test_fraction, args.seed)
    with atomic_path(args.out) as tmp:
        table.to_parquet(tmp, index=False)
    log.info("identity split: %s", table.groupby("split")["crops"].agg(["size", "sum"])
             .to_dict("index"))


def cmd_train_embedding(args: argparse.Namespace) -> None:
    import pandas as pd

    from msdoas.atomic import atomic_path
    from msdoas.embedding import (TrainSettings, load_split_crops, resolve_device,
                                  save_model, train_embedding)
    settings = TrainSettings.from_config(json.loads(args.settings))
    device = resolve_device(args.device)
    split = pd.read_parquet(args.split)
    sets = load_split_crops(args.crops, split, ("train", "val"))
    log.info("training on %d crops (%d identities), validating on %d crops, device %s",
             len(sets["train"].pixels), len(set(sets["train"].identity)),
             len(sets["val"].pixels), device)
    model, history = train_embedding(sets["train"], sets["val"], settings, args.seed, device,
                                     progress=not args.quiet)
    save_model(args.out_model, model)
    with atomic_path(args.out_history) as tmp:
        history.to_csv(tmp, index=False)
    best = history.loc[history["val_accuracy"].idxmax()]
    log.info("best epoch %d: val pair accuracy %.4f at threshold %.3f; %.1f s in all",
             best["epoch"], best["val_accuracy"], best["val_threshold"],
             history["seconds"].sum())


def cmd_embed(args: argparse.Namespace) -> None:
    import numpy as np
    import pandas as pd

    from msdoas.crops import read_crop_meta, read_crop_pixels
    from msdoas.embedding import (TrainSettings, embed, load_model, resolve_device, use_bf16,
                                  write_features)
    settings = TrainSettings.from_config(json.loads(args.settings))
    device = resolve_device(args.device)
    model = load_model(args.model, device, expected=settings.arch)
    meta = read_crop_meta(args.crops)
    split = pd.read_parquet(args.split)
    split_of = {(s, int(i)): sp for s, i, sp in zip(split["seq"], split["id"], split["split"])}
    labels = np.array([split_of.get((s, int(i)), "") for s, i in zip(meta["seq"], meta["id"])])
    if (labels == "").any():
        raise SystemExit(f"{args.crops}: identities missing from {args.split}; rebuild it")
    bf16 = use_bf16(settings.bf16, device)
    features = embed(model, read_crop_pixels(args.crops), device, settings.inference_batch,
                     bf16=bf16, progress=not args.quiet)
    write_features(args.out, meta, labels, features)
    log.info("%d features written to %s (bf16 %s)", len(meta), args.out, bf16)


def cmd_tracklets(args: argparse.Namespace) -> None:
    import time

    import pandas as pd

    from msdoas.tracklets import TrackletSettings, build_set, load_crop_table, write_tracklets
    settings = TrackletSettings.from_config(json.loads(args.settings))
    crops = load_crop_table(args.crops)
    split = pd.read_parquet(args.split)
    started = time.perf_counter()
    table = build_set(args.set, crops, split, settings, args.seed)
    elapsed = time.perf_counter() - started
    write_tracklets(args.out, table)
    log.info("%s: %d tracklets (%d positive) in %.2f s, %.0f tracklets/s", args.set,
             table.num_rows, int(pd.Series(table.column("label").to_numpy()).sum()), elapsed,
             table.num_rows / max(elapsed, 1e-9))


def cmd_tracklet_summary(args: argparse.Namespace) -> None:
    import pandas as pd

    from msdoas.atomic import atomic_path
    from msdoas.tracklets import TrackletSettings, read_tracklets, summarise
    settings = TrackletSettings.from_config(json.loads(args.settings))
    rows = [summarise(Path(p).stem, read_tracklets(p), settings) for p in args.sets]
    with atomic_path(args.out) as tmp:
        pd.DataFrame(rows).to_csv(tmp, index=False)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m msdoas", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true")
    sub = parser.add_subparsers(dest="command", required=True)

    def with_config(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
        p.add_argument("--config", type=Path, default=None,
                       help="config file (default: the project's config.yaml)")
        return p

    p = with_config(sub.add_parser("validate-config", help="check a config file"))
    p.set_defaults(func=cmd_validate_config)

    p = with_config(sub.add_parser("sequences", help="list the dataset's sequence folders"))
    p.add_argument("--unique", action="store_true", help="one detector copy per sequence")
    p.set_defaults(func=cmd_sequences)

    p = with_config(sub.add_parser("synth", help="generate synthetic sequences"))
    p.add_argument("--root", type=Path, default=Path("results/data/SYN17"))
    p.add_argument("--sequence", action="append", help="e.g. SYN-03 (repeatable; default all)")
    p.add_argument("--job", help="one planned sequence as JSON, as the workflow passes it")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("crops", help="cut 64x128 gt crops of one sequence to Parquet")
    p.add_argument("--sequence-dir", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--classes", type=int, nargs="+", default=[1])
    p.add_argument("--min-visibility", type=float, default=0.0)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_crops)

    p = sub.add_parser("split", help="split identities into train / val / test")
    p.add_argument("--crops", type=Path, nargs="+", required=True)
    p.add_argument("--folders", nargs="+", required=True,
                   help="the dataset folder (train/test) of each crops file")
    p.add_argument("--val-fraction", type=float, default=0.15)
    p.add_argument("--test-fraction", type=float, default=0.25)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    p.set_defaults(func=cmd_split)

    p = sub.add_parser("train-embedding", help="Siamese training of the VGG11 embedding")
    p.add_argument("--crops", type=Path, nargs="+", required=True)
    p.add_argument("--split", type=Path, required=True)
    p.add_argument("--settings", required=True, help="the embedding section as JSON")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="auto")
    p.add_argument("--out-model", type=Path, required=True)
    p.add_argument("--out-history", type=Path, required=True)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_train_embedding)

    p = sub.add_parser("embed", help="features of every crop of one sequence")
    p.add_argument("--model", type=Path, required=True)
    p.add_argument("--crops", type=Path, required=True)
    p.add_argument("--split", type=Path, required=True)
    p.add_argument("--settings", required=True, help="the embedding section as JSON")
    p.add_argument("--device", default="auto")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_embed)

    p = sub.add_parser("tracklets", help="one feature-tracklet set, e.g. TR4")
    p.add_argument("--set", required=True, help="TR1..TR5, VAL1..VAL5 or TS1..TS5")
    p.add_argument("--crops", type=Path, nargs="+", required=True)
    p.add_argument("--split", type=Path, required=True)
    p.add_argument("--settings", required=True, help="the tracklets section as JSON")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    p.set_defaults(func=cmd_tracklets)

    p = sub.add_parser("tracklet-summary", help="counts and histograms of tracklet sets")
    p.add_argument("--sets", type=Path, nargs="+", required=True)
    p.add_argument("--settings", required=True, help="the tracklets section as JSON")
    p.add_argument("--out", type=Path, required=True)
    p.set_defaults(func=cmd_tracklet_summary)

    p = sub.add_parser("preview", help="render frames with gt boxes to a JPEG sheet")
    p.add_argument("--sequence-dir", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--frames", type=int, default=4)
    p.set_defaults(func=cmd_preview)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _setup_logging(args.verbose)
    try:
        args.func(args)
    except MsdoasError as exc:
        log.error("%s", exc)
        return 2
    return 0
