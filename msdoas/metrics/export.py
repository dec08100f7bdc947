"""How the metrics are written out: markdown tables, the variants' comparison, and the
TrackEval layout that TrackEval's own scripts score."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import pandas as pd

from msdoas.atomic import atomic_dir, atomic_path, write_text_atomic

#: columns shown as percentages (the rest: counts, and MOTP to 3 decimals)
PERCENT = {"MOTA", "IDF1", "IDP", "IDR", "DetPr", "DetRe", "MT", "ML", "HOTA", "DetA", "AssA"}


def to_markdown(summary: pd.DataFrame, title: str, row_label: str = "sequence") -> str:
    """A table as the paper prints it: shares as percentages, MOTP to 3 decimals, counts
    with thousands separators, the OVERALL row in bold."""
    columns = list(summary.columns)
    lines = [f"# {title}", "", f"| {row_label} | " + " | ".join(columns) + " |",
             "|---|" + "---|" * len(columns)]
    for name, row in summary.iterrows():
        cells = []
        for c in columns:
            value = row[c]
            if c in PERCENT:
                cells.append(f"{100 * value:.1f}%")
            elif c == "MOTP":
                cells.append(f"{value:.3f}")
            else:
                cells.append(f"{int(value):,}")
        label = f"**{name}**" if name == "OVERALL" else str(name)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def compare_variants(table_paths: list[Path], out_csv: Path, out_md: Path) -> pd.DataFrame:
    """Stage mot-comparison: the OVERALL rows of the variants' tables side by side."""
    rows = []
    for path in table_paths:
        table = pd.read_csv(path, index_col=0)
        if "OVERALL" not in table.index:  # no tracked sequence with gt
            continue
        row = table.loc["OVERALL"].copy()
        row.name = Path(path).stem.removeprefix("mot_")
        rows.append(row)
    comparison = pd.DataFrame(rows)
    comparison.index.name = "tracker"
    with atomic_path(out_csv) as tmp:
        comparison.to_csv(tmp)
    write_text_atomic(out_md, to_markdown(comparison, "Tracker variants, all test sequences "
                                          "and detectors", row_label="tracker"))
    return comparison


def export_trackeval(tracker_results: Mapping[str, list[Path]], sequence_dirs: list[Path],
                     out_dir: Path, benchmark: str, split: str = "tracked",
                     frame_ranges: list | None = None) -> Path:
    """Stage trackeval-export: the tracked sequences' gt and every variant's results in
    TrackEval's layout, so TrackEval's own ``run_mot_challenge.py`` (or its ``Evaluator``)
    scores the same results and gives the same HOTA:

    ``<out>/gt/mot_challenge/<BENCH>-<split>/<SEQ>/{gt/gt.txt, seqinfo.ini}``,
    ``<out>/gt/mot_challenge/seqmaps/<BENCH>-<split>.txt`` and
    ``<out>/trackers/mot_challenge/<BENCH>-<split>/<variant>/data/<SEQ>.txt``.
    ``tracker_results``: variant -> one results file per sequence folder (in their order);
    sequences without gt are left out, as the tables leave them out. ``frame_ranges``: the
    frames scored of each sequence (the gt is cut to them, frame numbers and seqLength
    kept: TrackEval's empty timesteps count for nothing), None for all."""
    import shutil

    from msdoas.mot.formats import write_gt
    from msdoas.mot.sequences import cut_frames, load_sequence
    name = f"{benchmark}-{split}"
    frame_ranges = frame_ranges or [None] * len(sequence_dirs)
    with atomic_dir(out_dir) as staging:
        gt_root, scored = staging / "gt" / "mot_challenge" / name, []
        for folder, frames in zip(sequence_dirs, frame_ranges):
            seq = load_sequence(folder)
            if not seq.has_gt:
                continue
            (gt_root / seq.name / "gt").mkdir(parents=True)
            # As read (a MOT15 gt in MOT17's 9 columns, class 1, as the tables score it, so
            # that TrackEval's MOT17 preprocessing accepts it), cut to the scored frames.
            write_gt(gt_root / seq.name / "gt" / "gt.txt", cut_frames(seq.read_gt(), frames))
            shutil.copyfile(seq.path / "seqinfo.ini", gt_root / seq.name / "seqinfo.ini")
            scored.append(seq.name)
        staging_seqmaps = staging / "gt" / "mot_challenge" / "seqmaps"
        staging_seqmaps.mkdir(parents=True)
        (staging_seqmaps / f"{name}.txt").write_text(
            "name\n" + "".join(f"{s}\n" for s in scored))
        for variant, paths in tracker_results.items():
            data = staging / "trackers" / "mot_challenge" / name / variant / "data"
            data.mkdir(parents=True)
            for path, folder in zip(paths, sequence_dirs):
                if Path(folder).name in scored:
                    shutil.copyfile(path, data / f"{Path(folder).name}.txt")
    return Path(out_dir)
