"""Shared data of the embedding tests: a tiny net's training settings, train/val crop sets of
the small synthetic dataset, and that net briefly trained (conftest's ``tiny_sets`` and
``tiny_model`` fixtures, so the net, training and inference tests train it once)."""

from __future__ import annotations

import numpy as np
import torch

from msdoas.crops import extract_crops
from msdoas.embedding.training import CropSet, TrainSettings, train_embedding
from msdoas.mot.sequences import load_sequence

TINY = TrainSettings(width=0.0625, fc=64, batch_norm=True, epochs=3, anchors_per_epoch=640,
                     batch_size=32, lr=0.003, val_pairs=400)


def tiny_crop_sets(small_synth) -> tuple[CropSet, CropSet]:
    """Train/val crop sets from the small synthetic train sequence, split by identity."""
    root, _, plans, _ = small_synth
    seq = load_sequence(root / "train" / f"{plans[0].name}-FRCNN")
    meta, pixels = extract_crops(seq, [1], 0.3, progress=False)
    ids = meta["id"].to_numpy()
    val_ids = np.unique(ids)[::4]
    is_val = np.isin(ids, val_ids)
    def make(rows: np.ndarray) -> CropSet:
        return CropSet(pixels[rows], ids[rows].astype(np.int64), meta["frame"].to_numpy()[rows])

    return make(~is_val), make(is_val)


def train_tiny(tiny_sets: tuple[CropSet, CropSet]):
    """The TINY net trained on ``tiny_sets`` with seed 0: (model, history)."""
    train, val = tiny_sets
    torch.set_num_threads(2)
    return train_embedding(train, val, TINY, seed=0, device=torch.device("cpu"),
                           progress=False)
