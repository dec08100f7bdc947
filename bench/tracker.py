"""Tracker association speed, and end to end with detection embedding, measured in one run.

    python bench/tracker.py [--people 25 105] [--frames 400] [--threads 2] [--out FILE.json]
                            [--peers-venv DIR]

Association: a synthetic scene of ``--people`` walkers (each a detection per frame, with
jitter and a few misses: 25 people give about 24 detections a frame, as the synthetic
default; 105 about 100, as dense as MOT20) and random unit 1000-d features drawn per
identity; the default-size MS-DoAS head (random weights: speed does not depend on them).
Frames/s of ``Tracker.update`` (everything but embedding) for each variant, with each
variant's track-job settings (``tracker.variant_settings`` included). In the same run, on the
same detections, roboflow ByteTrack's ``update`` (motion only) where the peers' venv exists
(``--peers-venv``, made by ``bench/peers.py``): its frames/s and each variant's ratio to it.

End to end: the detections of the first ``--frames`` frames of a 640x480 synthetic sequence
rendered here, cut from the decoded frames, embedded with the default-size net, then tracked.
Everything runs with the allocator settings every job applies (``msdoas.cli.keep_freed_memory``).
Not a test: it asserts nothing.
"""

from __future__ import annotations

import os
import sys

# The association runs with one thread per job, as the track rule does: Snakemake sets the
# BLAS thread variables to a rule's threads. Without this, NumPy's BLAS would spread a
# frame's small matrix products over both cores and wait for the busier one.
_THREADS = next((sys.argv[k + 1] for k, arg in enumerate(sys.argv[:-1]) if arg == "--threads"),
                "1")
for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, _THREADS)

import argparse  # after the thread variables (pyproject.toml: per-file-ignores)
import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from msdoas.cli import keep_freed_memory
from msdoas.config import load_config
from msdoas.crops import crops_by_frame
from msdoas.embedding.inference import InferenceSettings, embed
from msdoas.embedding.net import VGG11Embedding
from msdoas.head.model import MSDoASHead
from msdoas.head.training import HeadSettings
from msdoas.modelio import use_bf16
from msdoas.settings import stage_settings
from msdoas.tracking.settings import TrackerSettings
from msdoas.tracking.tracker import Tracker
from msdoas.tracking.run import track_detections
from msdoas.tracking.variants import MULTI_SHOT, VARIANTS

REPO = Path(__file__).resolve().parents[1]
PEER = "bytetrack"  # roboflow ByteTrack (bench/peers.py's name)


def synthetic_detections(people: int, frames: int, seed: int = 0
                         ) -> tuple[pd.DataFrame, np.ndarray]:
    rng = np.random.default_rng(seed)
    start = rng.uniform([0, 100], [1800, 700], size=(people, 2))
    velocity = rng.normal(0, 2.0, size=(people, 2))
    height = rng.uniform(80, 250, size=people)
    identity_features = rng.normal(size=(people, 1000)).astype(np.float32)
    identity_features /= np.linalg.norm(identity_features, axis=1, keepdims=True)
    rows, features = [], []
    for frame in range(1, frames + 1):
        for person in range(people):
            if rng.random() < 0.05:
                continue  # a miss
            cx, cy = start[person] + velocity[person] * frame + rng.normal(0, 1.5, 2)
            h = height[person] * (1 + rng.normal(0, 0.02))
            rows.append((frame, cx - 0.2 * h, cy - h / 2, 0.4 * h, h, rng.uniform(0.5, 1.0)))
            noisy = identity_features[person] + rng.normal(0, 0.3 / 32, 1000)
            features.append(noisy / np.linalg.norm(noisy))
    det = pd.DataFrame(rows, columns=["frame", "x", "y", "w", "h", "score"])
    return det, np.asarray(features, np.float32)


def association_fps(variant: str, det: pd.DataFrame, features: np.ndarray, frames: int,
                    head: MSDoASHead, settings: TrackerSettings,
                    repeats: int = 3) -> float:
    """Frames/s of the tracker alone, the best of ``repeats`` runs after a warm-up."""
    warm = det[det["frame"] <= 60]  # one-time costs (oneDNN kernels per shape) first
    track_detections(Tracker(settings, variant, head if variant == "msdoas" else None), warm,
                     None if variant == "motion" else features[:len(warm)], 60)
    best = float("inf")
    for _ in range(repeats):  # the best of a few: this machine is shared and noisy
        tracker = Tracker(settings, variant, head if variant == "msdoas" else None)
        start = time.perf_counter()
        track_detections(tracker, det, None if variant == "motion" else features, frames)
        best = min(best, time.perf_counter() - start)
    return frames / best


def peer_fps(venv: Path, det: pd.DataFrame, threads: int) -> dict[str, float]:
    """roboflow ByteTrack's frames/s on ``det``, timed in the peers' venv (bench/peers.py's
    ``update_speed``); {} without that venv."""
    from peers import venv_python  # bench/ is this script's first import path
    python = venv_python(venv)
    if not python.exists():
        print(f"no peers venv at {venv} (python bench/peers.py makes it): ByteTrack not timed",
              file=sys.stderr)
        return {}
    with tempfile.TemporaryDirectory() as folder:
        rows = Path(folder) / "det.npy"
        np.save(rows, det[["frame", "x", "y", "w", "h", "score"]].to_numpy(np.float64))
        done = subprocess.run([str(python), str(Path(__file__).with_name("peers.py")),
                               "--update-speed", str(rows), "--peers", PEER,
                               "--threads", str(threads)],
                              capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def end_to_end_fps(frames: int, seed: int, settings: TrackerSettings, head: MSDoASHead,
                   embedding: InferenceSettings) -> dict[str, float]:
    from msdoas.mot.sequences import load_sequence
    from msdoas.synth import SynthSettings, generate_sequence, plan_sequences
    config = load_config()
    synth = SynthSettings.from_config({**config["synth"], "frames": [frames, frames],
                                       "train_sequences": 3, "test_sequences": 0})
    plan = plan_sequences(synth, seed)[2]  # the third of a split is the small 640x480 one
    with tempfile.TemporaryDirectory() as root:
        generate_sequence(plan, synth, seed, root)
        path = next(Path(root).rglob("*-FRCNN"))
        seq = load_sequence(path)
        det = seq.read_det()
        det = det[det["score"] >= settings.low_score].reset_index(drop=True)
        model = VGG11Embedding(embedding.arch).eval()
        device = torch.device("cpu")
        start = time.perf_counter()
        pixels = crops_by_frame(seq, det["frame"].to_numpy(),
                                det[["x", "y", "w", "h"]].to_numpy(np.float64))
        cut = time.perf_counter()
        features = embed(model, pixels, device, bf16=use_bf16("auto", device))
        embedded = time.perf_counter()
        tracker = Tracker(settings, "msdoas", head)
        track_detections(tracker, det, features, seq.info.seq_length)
        done = time.perf_counter()
    n = seq.info.seq_length
    return {"image_size": [plan.width, plan.height], "frames": n,
            "detections_per_frame": len(det) / n, "decode_and_cut_fps": n / (cut - start),
            "embed_fps": n / (embedded - cut), "association_fps": n / (done - embedded),
            "end_to_end_fps": n / (done - start)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--people", type=int, nargs="+", default=[25, 105],
                        help="walkers per scene, one association measurement each")
    parser.add_argument("--frames", type=int, default=400)
    parser.add_argument("--e2e-frames", type=int, default=150)
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (the tracking rule runs with 1)")
    parser.add_argument("--out", help="also write the figures as JSON here")
    parser.add_argument("--peers-venv", type=Path, default=REPO / ".venv-peers",
                        help="the venv of bench/peers.py, for roboflow ByteTrack's update")
    args = parser.parse_args()
    keep_freed_memory()  # as every job does: without it each batch's arrays fault in afresh
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    config = load_config()
    # the settings of a FRCNN track job and of the tracker's head, as the pipeline has them
    settings = {variant: TrackerSettings.from_config(stage_settings(
        config, "track", sequence="SYN-08-FRCNN", variant=variant)) for variant in VARIANTS}
    head_settings = stage_settings(config, "train-head", train_set=config["tracker"]["head"])
    head = MSDoASHead(HeadSettings.from_config(head_settings).arch()).eval()
    report = {"threads": args.threads, "association": []}
    for people in args.people:
        det, features = synthetic_detections(people, args.frames)
        fps = {variant: association_fps(variant, det, features, args.frames, head,
                                        settings[variant]) for variant in VARIANTS}
        peer = peer_fps(args.peers_venv, det, args.threads)
        fps.update({f"roboflow-{name}": value for name, value in peer.items()})
        ratios = {f"{variant}/{key}": fps[variant] / fps[key]
                  for key in [*(f"roboflow-{name}" for name in peer), "ssdoas"]
                  for variant in VARIANTS if variant != key.removeprefix("roboflow-")}
        report["association"].append({"people": people,
                                      "detections_per_frame": len(det) / args.frames,
                                      "fps": fps, "ratios": ratios})
    report["end_to_end"] = end_to_end_fps(args.e2e_frames, 5, settings[MULTI_SHOT], head,
                                          InferenceSettings.from_config(
                                              stage_settings(config, "embed")))
    print(json.dumps(report, indent=2))
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
