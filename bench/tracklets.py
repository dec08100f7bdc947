"""Tracklet generation speed: index work only (no feature gathering), measured in one run.

    python bench/tracklets.py [--identities 300] [--size 200000] [--out FILE.json]

A crop table like the default's train split (``--identities`` people, each visible in runs
of 20-200 frames with short gaps, over 7 sequences of 250 frames) and the default tracklet
settings; tracklets/s of :func:`msdoas.tracklets.generate` for each formulation I-V, and
of building the index. Not a test: it asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from msdoas.config import load_config
from msdoas.tracklets import TrackletSettings, build_index, generate


def crop_table(identities: int, seed: int = 0) -> tuple[pd.DataFrame, pd.DataFrame]:
    rng = np.random.default_rng(seed)
    rows = []
    for person in range(identities):
        seq = f"SYN-{person % 7 + 1:02d}"
        frame = int(rng.integers(1, 60))
        while frame < 250:
            run = int(rng.integers(20, 200))
            frames = np.arange(frame, min(frame + run, 251))
            rows.append(pd.DataFrame({"seq": seq, "frame": frames, "id": person + 1}))
            frame += run + int(rng.integers(1, 12))
    crops = pd.concat(rows, ignore_index=True)
    crops["crop_index"] = crops.groupby("seq").cumcount()
    split = crops[["seq", "id"]].drop_duplicates().assign(split="train")
    return crops, split


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--identities", type=int, default=300)
    parser.add_argument("--size", type=int, default=200_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", help="also write the figures as JSON here")
    args = parser.parse_args()
    settings = TrackletSettings.from_config(load_config()["tracklets"])
    crops, split = crop_table(args.identities)
    start = time.perf_counter()
    index = build_index(crops, split, "train")
    report = {"crops": len(index), "identities": args.identities, "size": args.size,
              "build_index_s": time.perf_counter() - start, "tracklets_per_s": {}}
    for formulation in range(1, 6):
        best = float("inf")
        for repeat in range(args.repeats):
            rng = np.random.default_rng(repeat)
            start = time.perf_counter()
            generate(index, formulation, args.size, settings, rng)
            best = min(best, time.perf_counter() - start)
        report["tracklets_per_s"][f"TR{formulation}"] = args.size / best
    print(json.dumps(report, indent=2))
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
