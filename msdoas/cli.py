"""``python -m msdoas <stage> ...``: every pipeline stage by hand, as the rules run it."""

from __future__ import annotations

import argparse
import json
import logging
import os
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
    from msdoas.embedding import (TrainSettings, embed_with_settings, load_model,
                                  resolve_device, write_features)
    settings = TrainSettings.from_config(json.loads(args.settings))
    device = resolve_device(args.device)
    model = load_model(args.model, device, expected=settings.arch)
    meta = read_crop_meta(args.crops)
    split = pd.read_parquet(args.split)
    split_of = {(s, int(i)): sp for s, i, sp in zip(split["seq"], split["id"], split["split"])}
    labels = np.array([split_of.get((s, int(i)), "") for s, i in zip(meta["seq"], meta["id"])])
    if (labels == "").any():
        raise SystemExit(f"{args.crops}: identities missing from {args.split}; rebuild it")
    features, bf16, compiled = embed_with_settings(model, read_crop_pixels(args.crops), device,
                                                   settings, progress=not args.quiet)
    write_features(args.out, meta, labels, features)
    log.info("%d features written to %s (bf16 %s, compiled %s)", len(meta), args.out, bf16,
             compiled)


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


def _tracklet_sequences(paths: list[Path]) -> set[str]:
    import numpy as np
    import pyarrow.parquet as pq
    seqs: set[str] = set()
    for path in paths:
        column = pq.read_table(path, columns=["seq"]).column("seq").combine_chunks()
        seqs |= set(np.unique(column.flatten().to_numpy(zero_copy_only=False)))
    return seqs


def cmd_train_head(args: argparse.Namespace) -> None:
    from msdoas.atomic import atomic_path
    from msdoas.head import FeatureBank, HeadSettings, save_head, train_head
    from msdoas.tracklets import read_tracklets
    settings = HeadSettings.from_config(json.loads(args.settings))
    if args.contrast:
        settings = HeadSettings(**{**settings.__dict__, "contrast": args.contrast})
    bank = FeatureBank.from_files(args.features, _tracklet_sequences([args.train, args.val]))
    train = bank.resolve(read_tracklets(args.train))
    val = bank.resolve(read_tracklets(args.val))
    head, history = train_head(bank, train, val, settings, args.seed, progress=not args.quiet,
                               name=Path(args.out_model).stem)
    save_head(args.out_model, head)
    with atomic_path(args.out_history) as tmp:
        history.to_csv(tmp, index=False)
    best = history.loc[history["val_accuracy"].idxmax()]
    log.info("best epoch %d: val accuracy %.4f (th %.3f), %.1f s in all", best["epoch"],
             best["val_accuracy"], best["val_threshold"], history["seconds"].sum())


def cmd_evaluate(args: argparse.Namespace) -> None:
    import numpy as np

    from msdoas.atomic import atomic_path
    from msdoas.doas import single_shot_doas
    from msdoas.evaluation import best_of, roc_table
    from msdoas.head import FeatureBank, load_head, score
    from msdoas.tracklets import read_tracklets
    bank = FeatureBank.from_files(args.features, _tracklet_sequences([args.tracklets]))
    data = bank.resolve(read_tracklets(args.tracklets))
    if args.model == "ssdoas":  # single-shot baseline: x0 against the latest observation x1
        x = bank.matrix.numpy()
        scores = single_shot_doas(x[data.rows[:, 0]], x[data.rows[:, 1]])
    else:
        scores = score(load_head(args.model), bank, data)
    table = roc_table(np.asarray(scores), data.label)
    with atomic_path(args.out) as tmp:
        table.to_csv(tmp, index=False)
    f1, f1_th = best_of(table, "f1")
    accuracy, acc_th = best_of(table, "accuracy")
    log.info("%s on %s: AUC %.4f, max F1 %.4f (th %.3f), max accuracy %.4f (th %.3f)",
             args.model, args.tracklets, table["auc"].iloc[0], f1, f1_th, accuracy, acc_th)


def cmd_tables(args: argparse.Namespace) -> None:
    import pandas as pd

    from msdoas.atomic import atomic_path, write_text_atomic
    from msdoas.evaluation import matrix_markdown, matrix_table
    rocs = {}
    for path in args.rocs:
        model, test = Path(path).stem.rsplit("_", 1)
        rocs[(model, test)] = pd.read_csv(path)
    out = Path(args.out_dir)
    for metric, title in (("f1", "Maximum F1 score [%] and its threshold"),
                          ("accuracy", "Maximum accuracy [%] and its threshold")):
        table = matrix_table(rocs, metric)
        with atomic_path(out / f"{metric}.csv") as tmp:
            table.to_csv(tmp, index=False)
        write_text_atomic(out / f"{metric}.md", matrix_markdown(table, title))


def cmd_roc_figures(args: argparse.Namespace) -> None:
    import pandas as pd

    from msdoas.plots import roc_figure
    rocs = {tuple(Path(p).stem.rsplit("_", 1)): pd.read_csv(p) for p in args.rocs}
    models = list(dict.fromkeys(m for m, _ in rocs))
    tests = sorted(dict.fromkeys(t for _, t in rocs))
    out = Path(args.out_dir)
    for model in models:
        if model.startswith("TR"):
            roc_figure({t: rocs[(model, t)] for t in tests if (model, t) in rocs},
                       f"model {model} on the five test sets", out / f"roc_{model}.png")
    for test in tests:
        curves = {m: rocs[(m, test)] for m in models if (m, test) in rocs}
        curves = {("SS-DoAS" if m == "ssdoas" else m): c for m, c in curves.items()}
        roc_figure(curves, f"test set {test}", out / f"roc_{test}.png")


def cmd_embed_detections(args: argparse.Namespace) -> None:
    from msdoas import mot
    from msdoas.detections import crop_all_copies, write_detection_features
    from msdoas.embedding import TrainSettings, embed_with_settings, load_model, resolve_device
    if len(args.out) != len(args.sequence_dirs):
        raise SystemExit("give one --out file per --sequence-dirs folder")
    settings = TrainSettings.from_config(json.loads(args.settings))
    device = resolve_device(args.device)
    model = load_model(args.model, device, expected=settings.arch)
    copies = [mot.load_sequence(d) for d in args.sequence_dirs]
    dets, pixels = crop_all_copies(copies, progress=not args.quiet)
    features, bf16, compiled = embed_with_settings(model, pixels, device, settings,
                                                   progress=not args.quiet)
    start = 0
    for det, out in zip(dets, args.out):
        write_detection_features(out, det, features[start:start + len(det)])
        start += len(det)
    log.info("%s: %d detections of %d copies embedded (bf16 %s, compiled %s)", copies[0].base,
             len(pixels), len(copies), bf16, compiled)


def cmd_track(args: argparse.Namespace) -> None:
    import time

    from msdoas import mot
    from msdoas.tracker import Tracker, TrackerSettings, score_thresholds, track_sequence
    section = json.loads(args.settings)
    seq = mot.load_sequence(args.sequence_dir)
    det = seq.read_det()
    settings = TrackerSettings.from_config({**section, **score_thresholds(section,
                                                                          seq.detector)})
    keep = det["score"].to_numpy() >= settings.low_score
    started = time.perf_counter()
    features = None
    if args.variant != "motion":
        if args.detections is not None:  # what the rule passes: embedded once per sequence
            from msdoas.detections import read_detection_features
            features = read_detection_features(args.detections, det)[keep]
        elif args.embedding is not None:  # by hand: embed this sequence's detections here
            from msdoas.crops import crops_by_frame
            from msdoas.embedding import (embed, load_model, resolve_device, use_bf16,
                                          use_compile)
            device = resolve_device(args.device)
            kept = det[keep]  # only the detections the tracker will see, cut from det read once
            pixels = crops_by_frame(seq, kept["frame"].to_numpy(),
                                    kept[["x", "y", "w", "h"]].to_numpy(float),
                                    progress=not args.quiet, desc=f"det crops {seq.name}")
            model = load_model(args.embedding, device)
            features = embed(model, pixels, device, bf16=use_bf16(args.bf16, device),
                             compiled=use_compile(args.compile, device, len(pixels),
                                                  model.arch))
        else:
            raise SystemExit(f"the {args.variant} tracker needs --detections (features from "
                             "embed-detections) or --embedding (a model file)")
    det = det[keep].reset_index(drop=True)
    head = None
    if args.variant == "msdoas":
        import torch

        from msdoas.head import load_head
        torch.set_num_threads(max(1, args.threads))
        head = load_head(args.head)
    embedded = time.perf_counter()
    tracker = Tracker(settings, args.variant, head, memory=args.memory)
    results = track_sequence(tracker, det, features, seq.info.seq_length,
                             progress=not args.quiet, desc=f"{args.variant} {seq.name}")
    done = time.perf_counter()
    mot.write_results(args.out, results)
    frames = seq.info.seq_length
    log.info("%s %s: %d frames, %d detections, %d result boxes, %d tracks; association "
             "%.0f frames/s (%.1f s before it)", args.variant, seq.name, frames, len(det),
             len(results), results["id"].nunique(), frames / max(done - embedded, 1e-9),
             embedded - started)


def cmd_mot_metrics(args: argparse.Namespace) -> None:
    from msdoas import metrics, mot
    from msdoas.atomic import atomic_path, write_text_atomic
    if len(args.results) != len(args.sequence_dirs):
        raise SystemExit("give one --sequence-dirs entry per results file")
    pairs = {}
    for result, folder in zip(args.results, args.sequence_dirs):
        seq = mot.load_sequence(folder)
        if not seq.has_gt:
            log.info("%s: no gt, not scored", seq.name)
            continue
        pairs[seq.name] = (seq.read_gt(), mot.read_results(result, seq.info.seq_length))
    summary = metrics.evaluate(pairs)
    with atomic_path(args.out_csv) as tmp:
        summary.to_csv(tmp)
    write_text_atomic(args.out_md, metrics.to_markdown(summary, args.title))
    overall = summary.loc["OVERALL"]
    log.info("%s: MOTA %.3f IDF1 %.3f IDsw %d", args.title, overall["MOTA"], overall["IDF1"],
             overall["IDsw"])


def cmd_mot_comparison(args: argparse.Namespace) -> None:
    import pandas as pd

    from msdoas import metrics
    from msdoas.atomic import atomic_path, write_text_atomic
    rows = []
    for path in args.tables:
        table = pd.read_csv(path, index_col=0)
        row = table.loc["OVERALL"].copy()
        row.name = Path(path).stem.removeprefix("mot_")
        rows.append(row)
    comparison = pd.DataFrame(rows)
    comparison.index.name = "tracker"
    with atomic_path(args.out_csv) as tmp:
        comparison.to_csv(tmp)
    write_text_atomic(args.out_md, metrics.to_markdown(comparison, "Tracker variants, "
                                                       "all test sequences and detectors")
                      .replace("| sequence |", "| tracker |"))


def cmd_overlay(args: argparse.Namespace) -> None:
    from msdoas import mot
    from msdoas.plots import tracking_video
    results = mot.read_results(args.results)
    log.info("overlay written to %s", tracking_video(args.sequence_dir, results, args.out,
                                                      frames=args.frames))


def cmd_benchmark_table(args: argparse.Namespace) -> None:
    from msdoas.benchmarks import write_table
    table = write_table(args.dir, args.out_csv, args.out_md)
    log.info("%d rules, %d job records gathered into %s", len(table) - 1,
             int(table["jobs"].iloc[-1]) if len(table) else 0, args.out_csv)


def _auto_or_bool(value: str) -> str | bool:
    if value not in ("auto", "true", "false"):
        raise argparse.ArgumentTypeError(f"{value!r}: give auto, true or false")
    return value if value == "auto" else value == "true"


def _threads_option(parser: argparse.ArgumentParser, default: int | None = None) -> None:
    """``--threads``: the rule's threads; ``main`` sets the thread pools from it."""
    parser.add_argument("--threads", type=int, default=default,
                        help="CPU threads (the rule's threads); default: all")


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
    _threads_option(p)
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("crops", help="cut 64x128 gt crops of one sequence to Parquet")
    p.add_argument("--sequence-dir", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--classes", type=int, nargs="+", default=[1])
    p.add_argument("--min-visibility", type=float, default=0.0)
    p.add_argument("--quiet", action="store_true")
    _threads_option(p)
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
    _threads_option(p)
    p.set_defaults(func=cmd_train_embedding)

    p = sub.add_parser("embed", help="features of every crop of one sequence")
    p.add_argument("--model", type=Path, required=True)
    p.add_argument("--crops", type=Path, required=True)
    p.add_argument("--split", type=Path, required=True)
    p.add_argument("--settings", required=True, help="the embedding section as JSON")
    p.add_argument("--device", default="auto")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--quiet", action="store_true")
    _threads_option(p)
    p.set_defaults(func=cmd_embed)

    p = sub.add_parser("tracklets", help="one feature-tracklet set, e.g. TR4")
    p.add_argument("--set", required=True, help="TR1..TR5, VAL1..VAL5 or TS1..TS5")
    p.add_argument("--crops", type=Path, nargs="+", required=True)
    p.add_argument("--split", type=Path, required=True)
    p.add_argument("--settings", required=True, help="the tracklets section as JSON")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    _threads_option(p)
    p.set_defaults(func=cmd_tracklets)

    p = sub.add_parser("tracklet-summary", help="counts and histograms of tracklet sets")
    p.add_argument("--sets", type=Path, nargs="+", required=True)
    p.add_argument("--settings", required=True, help="the tracklets section as JSON")
    p.add_argument("--out", type=Path, required=True)
    p.set_defaults(func=cmd_tracklet_summary)

    p = sub.add_parser("train-head", help="train one MS-DoAS head on a TR set")
    p.add_argument("--train", type=Path, required=True)
    p.add_argument("--val", type=Path, required=True)
    p.add_argument("--features", type=Path, nargs="+", required=True)
    p.add_argument("--settings", required=True, help="the head section as JSON")
    p.add_argument("--contrast", choices=["interaction", "concat"], default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out-model", type=Path, required=True)
    p.add_argument("--out-history", type=Path, required=True)
    p.add_argument("--quiet", action="store_true")
    _threads_option(p)
    p.set_defaults(func=cmd_train_head)

    p = sub.add_parser("evaluate", help="ROC table of a head (or ssdoas) on a test set")
    p.add_argument("--model", required=True, help="a head .pt file, or 'ssdoas'")
    p.add_argument("--tracklets", type=Path, required=True)
    p.add_argument("--features", type=Path, nargs="+", required=True)
    p.add_argument("--out", type=Path, required=True)
    _threads_option(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("tables", help="max F1 / accuracy tables from ROC files")
    p.add_argument("--rocs", type=Path, nargs="+", required=True,
                   help="results/roc/<MODEL>_<TS>.csv files")
    p.add_argument("--out-dir", type=Path, required=True)
    p.set_defaults(func=cmd_tables)

    p = sub.add_parser("roc-figures", help="ROC figures per model and per test set")
    p.add_argument("--rocs", type=Path, nargs="+", required=True)
    p.add_argument("--out-dir", type=Path, required=True)
    p.set_defaults(func=cmd_roc_figures)

    p = sub.add_parser("embed-detections",
                       help="features of every detection of a sequence's detector copies")
    p.add_argument("--model", type=Path, required=True)
    p.add_argument("--sequence-dirs", type=Path, nargs="+", required=True,
                   help="detector copies of one sequence (they share their frames)")
    p.add_argument("--settings", required=True, help="embedding inference settings as JSON")
    p.add_argument("--device", default="auto")
    p.add_argument("--out", type=Path, nargs="+", required=True, help="one per folder")
    p.add_argument("--quiet", action="store_true")
    _threads_option(p)
    p.set_defaults(func=cmd_embed_detections)

    p = sub.add_parser("track", help="run the online tracker on one sequence")
    p.add_argument("--sequence-dir", type=Path, required=True)
    p.add_argument("--variant", choices=["msdoas", "ssdoas", "motion"], default="msdoas")
    p.add_argument("--detections", type=Path,
                   help="this sequence's detection features (embed-detections)")
    p.add_argument("--embedding", type=Path,
                   help="or a model file, to embed the detections here")
    p.add_argument("--head", type=Path, help="an MS-DoAS head, e.g. results/heads/TR5.pt")
    p.add_argument("--settings", required=True, help="the tracker section as JSON")
    p.add_argument("--memory", type=int, default=15, help="T: features kept per track")
    p.add_argument("--bf16", default="auto", type=_auto_or_bool,
                   help="--embedding: embedding.bf16 (auto, true, false)")
    p.add_argument("--compile", default="auto", type=_auto_or_bool,
                   help="--embedding: embedding.compile (auto, true, false)")
    p.add_argument("--device", default="auto")
    _threads_option(p, default=1)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_track)

    p = sub.add_parser("mot-metrics", help="MOTChallenge metrics of tracker results")
    p.add_argument("--results", type=Path, nargs="+", required=True)
    p.add_argument("--sequence-dirs", type=Path, nargs="+", required=True)
    p.add_argument("--title", default="Tracking")
    p.add_argument("--out-csv", type=Path, required=True)
    p.add_argument("--out-md", type=Path, required=True)
    _threads_option(p)
    p.set_defaults(func=cmd_mot_metrics)

    p = sub.add_parser("mot-comparison", help="one table of the variants' global metrics")
    p.add_argument("--tables", type=Path, nargs="+", required=True)
    p.add_argument("--out-csv", type=Path, required=True)
    p.add_argument("--out-md", type=Path, required=True)
    p.set_defaults(func=cmd_mot_comparison)

    p = sub.add_parser("overlay", help="an MP4 of tracker results drawn on the frames")
    p.add_argument("--sequence-dir", type=Path, required=True)
    p.add_argument("--results", type=Path, required=True)
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--out", type=Path, required=True)
    p.set_defaults(func=cmd_overlay)

    p = sub.add_parser("benchmark-table", help="gather Snakemake benchmark records")
    p.add_argument("--dir", type=Path, default=Path("results/benchmarks"))
    p.add_argument("--out-csv", type=Path, required=True)
    p.add_argument("--out-md", type=Path, required=True)
    p.set_defaults(func=cmd_benchmark_table)
    p = sub.add_parser("preview", help="render frames with gt boxes to a JPEG sheet")
    p.add_argument("--sequence-dir", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--frames", type=int, default=4)
    p.set_defaults(func=cmd_preview)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "threads", None):
        # Before torch or NumPy's BLAS start their pools: a job uses the threads its rule
        # was given, so parallel jobs do not oversubscribe the cores.
        for variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            os.environ[variable] = str(args.threads)
    _setup_logging(args.verbose)
    try:
        args.func(args)
    except MsdoasError as exc:
        log.error("%s", exc)
        return 2
    return 0
