"""How the synthetic detectors fail next to real ones: detector-error statistics side by side.

    python bench/realism.py [--synthetic-root results/data/SYN17] [--splits train test val]
                            [--real DIR ...] [--config config.yaml] [--out results/bench]
                            [--model results/embedding/model.pt] [--no-appearance]

One column per synthetic detector copy (every sequence of ``--splits`` pooled) and one for the
real sequences pooled (default: every folder with gt and det under ``../shared/data/real``),
with the statistics of :mod:`msdoas.realism` at the tracker's high-score threshold of each
copy (``tracker.detector_scores``). ``FRCNN ok`` says whether the synthetic FRCNN copy meets
the calibration target: within 25% (relative) of the real value, or within 0.05 for a share.
Beside them, the appearance transfer: the synthetic-trained embedding's single-shot pair
accuracy on the real gt crops, next to its accuracy on the synthetic val pairs.

Writes ``<out>/realism.csv`` (rows: statistics; columns: DPM, FRCNN, SDP, real, FRCNN_ok),
``<out>/realism.md``, ``<out>/realism.png`` and, with a model, ``<out>/appearance.json``.
Not a test: it asserts nothing.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd

from msdoas.atomic import atomic_path, write_text_atomic
from msdoas.config import load_config
from msdoas.mot.sequences import discover_sequences
from msdoas.realism import (STATISTICS, appearance_transfer, group_row, high_threshold,
                            match_folder, within_target)

SHARED_REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


def real_folders(given: list[Path] | None) -> list[Path]:
    if given:
        return given
    return sorted(p for p in SHARED_REAL.glob("*")
                  if (p / "gt" / "gt.txt").is_file() and (p / "det" / "det.txt").is_file())


def realism_table(synthetic_root: Path, splits: list[str], real: list[Path],
                  detector_scores: dict) -> pd.DataFrame:
    columns: dict[str, dict[str, float]] = {}
    sequences = discover_sequences(synthetic_root, splits)
    for detector in sorted({s.detector for s in sequences if s.detector}):
        folders = [s.path for s in sequences if s.detector == detector]
        matched = [match_folder(f, high_threshold(f.name, detector_scores)) for f in folders]
        columns[detector] = group_row(detector, matched).stats
    matched = [match_folder(f, high_threshold(f.name, detector_scores)) for f in real]
    columns["real"] = group_row("real", matched).stats
    table = pd.DataFrame(columns).loc[list(STATISTICS)]
    if "FRCNN" in table:
        table["FRCNN_ok"] = [within_target(table.loc[s, "FRCNN"], table.loc[s, "real"], s)
                             for s in table.index]
    return table


def markdown(table: pd.DataFrame) -> str:
    columns = list(table.columns)
    lines = ["| statistic | " + " | ".join(c.replace("_", " ") for c in columns) + " |",
             "|---|" + "---|" * len(columns)]
    for statistic, row in table.iterrows():
        cells = [("yes" if row[c] else "**no**") if c == "FRCNN_ok" else f"{row[c]:.3f}"
                 for c in columns]
        lines.append(f"| {statistic} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def figure(table: pd.DataFrame, out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    groups = [c for c in table.columns if c != "FRCNN_ok"]
    fig, axes = plt.subplots(3, 3, figsize=(11, 8))
    for ax, statistic in zip(axes.flat, table.index):
        values = table.loc[statistic, groups].astype(float)
        colours = ["#4c72b0" if g != "real" else "#c44e52" for g in groups]
        ax.bar(groups, values, color=colours)
        real = values["real"]
        ax.axhspan(real * 0.75, real * 1.25, color="#c44e52", alpha=0.12)
        ax.set_title(statistic, fontsize=10)
    fig.suptitle("Detector errors: synthetic copies (blue) and real sequences (red, +-25%)")
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--synthetic-root", type=Path, default=Path("results/data/SYN17"))
    parser.add_argument("--splits", nargs="+", default=["train", "test", "val"])
    parser.add_argument("--real", nargs="*", type=Path)
    parser.add_argument("--config", type=Path, default=Path("config.yaml"))
    parser.add_argument("--out", type=Path, default=Path("results/bench"))
    parser.add_argument("--model", type=Path, default=Path("results/embedding/model.pt"))
    parser.add_argument("--no-appearance", action="store_true")
    args = parser.parse_args()
    config = load_config(args.config)
    real = real_folders(args.real)
    if not real:
        raise SystemExit(f"no real sequences with gt and det: pass --real (looked in "
                         f"{SHARED_REAL})")
    table = realism_table(args.synthetic_root, args.splits, real,
                          config["tracker"]["detector_scores"])
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out / "realism.csv") as tmp:
        table.to_csv(tmp, index_label="statistic", float_format="%.4f")
    write_text_atomic(args.out / "realism.md", markdown(table))
    figure(table, args.out / "realism.png")
    print(f"real: {', '.join(p.name for p in real)}")
    print(table.round(3).to_string())
    if not args.no_appearance and args.model.is_file():
        emb = config["embedding"]
        result = appearance_transfer(args.model, args.model.parent / "training.csv", real,
                                     emb["val_pairs"], emb["max_frame_gap"], config["seed"])
        write_text_atomic(args.out / "appearance.json", json.dumps(result, indent=1) + "\n")
        print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
