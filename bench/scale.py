"""How the data-dependent stages' cost grows with the data, measured in one run.

    python bench/scale.py [--frames 300] [--people 12] [--cores 2] [--out results/bench/scale]

Runs the pipeline's data-dependent stages (synthesis, crops, features, detection features,
tracklets, tracking, metrics) on a small synthetic world at 1x, 2x and 4x the frames per
sequence and at 1x, 2x and 4x the people per frame, each in a fresh work folder with the
workflow's own rules (``snakemake --directory``), and reads each job's Snakemake benchmark
(seconds, peak resident memory). The learning stages run at a fixed, minimal size (one
embedding epoch, one head epoch, fixed tracklet-set sizes): they do not grow with the
footage. Prints, per stage, the seconds and peak memory of every size and the exponents of
its growth: with t = c + b n^e (c: what a job costs whatever its data, e.g. starting
Python and loading a model), e = log2((t(4n) - t(2n)) / (t(2n) - t(n))), for the frames and
for the people; and a projection for a MOT17 train split
(5,316 frames, 7 sequences x 3 detectors, up to 50 people a frame) on 2 cores and on a
16-core Slurm node. Writes ``<out>/scale.csv`` and ``<out>/scale.md``.

Not a test: it asserts nothing. Run it on a quiet machine (about 10 minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import csv
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
#: the data-dependent rules, as the benchmark folders name them, and their stage
STAGES = {"synth_sequence": "synthesis", "crops": "crops", "embed_features": "features",
          "embed_detections": "detection features", "tracklets": "tracklets",
          "track": "tracking", "mot_metrics": "metrics"}
SIZES = ((1, 1), (2, 1), (4, 1), (1, 2), (1, 4))  # (frames factor, people factor)
MOT17_TRAIN = {"frames": 5316, "sequences": 7, "detectors": 3, "people": 50}


def world_config(frames: int, people: int, seed: int) -> dict:
    """A small synthetic world: 2 train and 2 test sequences of ``frames`` frames with
    ``people`` pedestrians, one detector, the learning stages at a fixed minimal size."""
    return {
        "seed": seed,
        "synth": {"train_sequences": 2, "test_sequences": 2, "val_sequences": 0,
                  "frames": [frames, frames], "people": [people, people],
                  "detectors": ["FRCNN"]},
        "preview": {"sequences": 0},
        "embedding": {"epochs": 1, "anchors_per_epoch": 256, "val_pairs": 200},
        "tracklets": {"sizes": {"train": 2000, "val": 400, "test": 1000}},
        "head": {"epochs": 1},
        "interpolation": {"variants": []},
    }


TARGETS = ["results/tables/mot_comparison.csv", "results/tracklets/summary.csv"]


def run_size(work: Path, config: dict, cores: int) -> tuple[float, dict[str, tuple[float, float]]]:
    """Run the targets in ``work``; (wall seconds, per stage: (job seconds summed, peak MB))."""
    work.mkdir(parents=True)
    config_file = work / "scale.yaml"
    config_file.write_text(yaml.safe_dump(config))
    started = time.perf_counter()
    with (work / "snakemake.log").open("w") as log:
        subprocess.run([sys.executable, "-m", "snakemake", "--snakefile",
                        str(REPO / "Snakefile"), "--directory", str(work), "--configfile",
                        str(config_file), "--cores", str(cores), *TARGETS],
                       check=True, stdout=log, stderr=subprocess.STDOUT)
    wall = time.perf_counter() - started
    stages = {}
    for rule in STAGES:
        seconds, peak = 0.0, 0.0
        for tsv in (work / "results" / "benchmarks" / rule).rglob("*.tsv"):
            with tsv.open() as handle:
                row = next(csv.DictReader(handle, delimiter="\t"))
            seconds += float(row["s"])
            peak = max(peak, _number(row.get("max_rss")))
        stages[rule] = (seconds, peak)
    return wall, stages


def _number(text: str | None) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):  # "NA" where the job was too short to sample
        return 0.0


def exponent(times: list[float]) -> float:
    """e of t = c + b n^e from the times at n, 2n and 4n: the fixed cost c cancels in the
    ratio of the increments (nan where the data adds no measurable time)."""
    first, second = times[1] - times[0], times[2] - times[1]
    if first <= 0 or second <= 0:
        return float("nan")
    return math.log2(second / first)


def projection_minutes(results: dict, frames_exp: dict[str, float],
                       people_exp: dict[str, float], frames: int, people: int,
                       cores: int) -> float:
    """Minutes of the data-dependent stages on a MOT17 train split: per stage, its fixed
    cost c plus its data cost, from the 1x and 2x-frames runs (4 sequences, 1 detector),
    scaled to the split's frames per sequence and people by the exponents, times its
    sequences and detector copies, spread over ``cores`` (single-threaded, independent
    jobs, as Snakemake schedules them)."""
    total = 0.0
    for rule in STAGES:
        t1, t2 = results[(1, 1)][rule][0] / 4, results[(2, 1)][rule][0] / 4  # per sequence
        e_f = frames_exp[rule] if math.isfinite(frames_exp[rule]) else 1.0
        e_p = people_exp[rule] if math.isfinite(people_exp[rule]) else 1.0
        variable = max(t2 - t1, 0.0) / (2 ** e_f - 1) if e_f > 0 else 0.0
        fixed = t1 - variable
        growth = ((MOT17_TRAIN["frames"] / MOT17_TRAIN["sequences"] / frames) ** e_f
                  * (MOT17_TRAIN["people"] / people) ** e_p)
        copies = MOT17_TRAIN["detectors"] if rule in ("track", "mot_metrics") else 1
        total += (fixed + variable * growth) * MOT17_TRAIN["sequences"] * copies
    return total / cores / 60


def crop_rows(work: Path) -> int:
    """The gt boxes cut (crop rows) of a run: the data size the people factor sets."""
    import pyarrow.parquet as pq
    return sum(pq.ParquetFile(p).metadata.num_rows
               for p in (work / "results" / "crops").glob("*.parquet"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=300, help="frames per sequence at 1x")
    parser.add_argument("--people", type=int, default=12, help="people per frame at 1x")
    parser.add_argument("--cores", type=int, default=2)
    parser.add_argument("--seed", type=int, default=17)
    parser.add_argument("--out", type=Path, default=REPO / "results" / "bench" / "scale")
    args = parser.parse_args(argv)
    results = {}
    with tempfile.TemporaryDirectory(prefix="msdoas-scale-") as tmp:
        for fx, px in SIZES:
            config = world_config(args.frames * fx, args.people * px, args.seed)
            work = Path(tmp) / f"f{fx}-p{px}"
            wall, stages = run_size(work, config, args.cores)
            results[(fx, px)] = stages
            print(f"{fx}x frames, {px}x people: {wall:.0f} s wall, {crop_rows(work):,} gt "
                  "boxes cut", flush=True)
    write_report(results, args)
    return 0


def write_report(results: dict, args: argparse.Namespace) -> None:
    frames_exp = {r: exponent([results[(f, 1)][r][0] for f in (1, 2, 4)]) for r in STAGES}
    people_exp = {r: exponent([results[(1, p)][r][0] for p in (1, 2, 4)]) for r in STAGES}
    header = (["stage"] + [f"{f}x{p} s" for f, p in SIZES] + [f"{f}x{p} MB" for f, p in SIZES]
              + ["frames exp", "people exp"])
    rows = [[STAGES[r]] + [f"{results[s][r][0]:.1f}" for s in SIZES]
            + [f"{results[s][r][1]:.0f}" for s in SIZES]
            + [f"{frames_exp[r]:.2f}", f"{people_exp[r]:.2f}"] for r in STAGES]
    minutes = {cores: projection_minutes(results, frames_exp, people_exp, args.frames,
                                         args.people, cores) for cores in (2, 16)}
    args.out.mkdir(parents=True, exist_ok=True)
    with (args.out / "scale.csv").open("w", newline="") as handle:
        csv.writer(handle).writerows([header, *rows])
    lines = [f"# Cost by data size (1x: 4 sequences of {args.frames} frames, "
             f"{args.people} people, one detector; job seconds summed, peak RSS)", "",
             "| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    lines += ["", "Exponents: e of t = c + b n^e from the increments (the fixed cost c of a job "
              "cancels); nan where the data adds no measurable time.", "",
              "Projected data-dependent stages on a MOT17 train split (5,316 frames, "
              f"7 sequences x 3 detectors, 50 people): {minutes[2]:.1f} min on 2 cores, "
              f"{minutes[16]:.1f} min on a 16-core node (the learning stages apart: they "
              "do not grow with the footage)"]
    (args.out / "scale.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
