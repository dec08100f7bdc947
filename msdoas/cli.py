"""``python -m msdoas <stage> ...``: every pipeline stage by hand, as the rules run it."""

from __future__ import annotations

import argparse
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
