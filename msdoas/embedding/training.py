"""Siamese training of the embedding with the normalised double-margin contrastive (N2M)
loss: pair sampling, augmentation, model selection on fixed val pairs, and the stage entry
:func:`train_model`."""

from __future__ import annotations

import copy
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from msdoas.atomic import atomic_path
from msdoas.doas import single_shot_doas
from msdoas.embedding.inference import embed, resolve_device
from msdoas.embedding.net import VGG11Embedding, _NetSettings, _to_tensor, save_model
from msdoas.errors import MsdoasError
from msdoas.modelio import use_bf16
from msdoas.roc import max_accuracy

log = logging.getLogger(__name__)

VAL_BATCH = 256  # crops per forward when scoring the val pairs (a speed knob, not a setting)


def n2m_loss(a: torch.Tensor, b: torch.Tensor, same: torch.Tensor, margin_pos: float = 0.3,
             margin_neg: float = 0.7) -> torch.Tensor:
    """Normalised double-margin contrastive loss (Gómez-Silva et al. 2017).

    d = squared Euclidean distance, d^ = tanh(d / 2); positives pay max(0, d^ - m+),
    negatives max(0, m- - d^); mean over the batch.
    """
    d = (a - b).pow(2).sum(dim=1)
    dn = torch.tanh(d / 2)
    same = same.to(dn.dtype)
    return (same * torch.relu(dn - margin_pos) + (1 - same) * torch.relu(margin_neg - dn)).mean()


def batch_hard_n2m_loss(features: torch.Tensor, identity: torch.Tensor,
                        margin_pos: float = 0.3, margin_neg: float = 0.7) -> torch.Tensor:
    """The N2M loss over a whole step's crops, each against its hardest negative.

    Every same-identity pair of the step pays max(0, d^ - m+); every crop pays
    max(0, m- - d^) to the closest crop of another identity in the step. Half each, as
    in :func:`n2m_loss` on balanced pairs. A random negative is mostly far already; the
    hardest of the step's other crops is the look-alike the tracker confuses.
    """
    squared = (features * features).sum(dim=1)
    distance = (squared[:, None] + squared[None, :] - 2 * features @ features.T).clamp_min(0)
    dn = torch.tanh(distance / 2)
    same = identity[:, None] == identity[None, :]
    positive = same & ~torch.eye(len(features), dtype=torch.bool, device=features.device)
    # a crop's own identity is masked above any tanh distance (<= 1)
    hardest = torch.where(same, torch.full_like(dn, 2.0), dn).min(dim=1).values
    positive_loss = (torch.relu(dn - margin_pos)[positive].mean() if positive.any()
                     else features.new_zeros(()))
    return 0.5 * (positive_loss + torch.relu(margin_neg - hardest).mean())


#: how each step's negatives are chosen (``embedding.negatives``): the paper's, or the hardest
NEGATIVES = ("sampled", "batch_hard")


@dataclass(frozen=True)
class CropSet:
    """Crops of one split: pixels (n, 128, 64, 3) uint8, identity codes and frames."""

    pixels: np.ndarray
    identity: np.ndarray  # int64 code of (seq, id)
    frame: np.ndarray


def sample_pairs(crops: CropSet, anchors: int, max_gap: int, rng: np.random.Generator
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(anchor, positive, negative) crop indices, one positive and one negative per anchor.

    A positive is another crop of the anchor's identity at most ``max_gap`` frames away;
    a negative is a crop of any other identity (any sequence). Anchors without a partner
    within the gap are never drawn.
    """
    key = crops.identity.astype(np.int64) * 10_000_000 + crops.frame.astype(np.int64)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    lo = np.searchsorted(sorted_key, sorted_key - max_gap, side="left")
    hi = np.searchsorted(sorted_key, sorted_key + max_gap, side="right")
    usable = np.flatnonzero(hi - lo >= 2)
    if len(usable) == 0 or len(np.unique(crops.identity)) < 2:
        raise ValueError("no positive pairs: every identity needs two crops within the frame "
                         "gap, and there must be two identities")
    pick = usable[rng.integers(len(usable), size=anchors)]
    span = hi[pick] - lo[pick] - 1
    partner = lo[pick] + np.floor(rng.random(anchors) * span).astype(np.int64)
    partner += partner >= pick  # skip the anchor itself
    anchor_idx, positive_idx = order[pick], order[partner]
    negative_idx = rng.integers(len(key), size=anchors)
    clash = crops.identity[negative_idx] == crops.identity[anchor_idx]
    while clash.any():
        negative_idx[clash] = rng.integers(len(key), size=int(clash.sum()))
        clash = crops.identity[negative_idx] == crops.identity[anchor_idx]
    return anchor_idx, positive_idx, negative_idx


@dataclass(frozen=True)
class TrainSettings(_NetSettings):
    """The ``embedding`` section without its inference keys (stage ``train-embedding``)."""

    epochs: int = 4
    anchors_per_epoch: int = 4000
    batch_size: int = 64
    lr: float = 0.001
    weight_decay: float = 0.0005
    max_frame_gap: int = 16
    margins: tuple[float, float] = (0.3, 0.7)
    augment: bool = True
    val_pairs: int = 2000
    negatives: str = "sampled"
    bf16: str | bool = "auto"


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)


def _augment(batch: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Random horizontal flips and brightness/contrast jitter, per image."""
    x = batch.float() * (1.0 / 255.0)
    n = x.shape[0]
    flip = torch.rand(n, generator=generator) < 0.5
    x = torch.where(flip.view(n, 1, 1, 1).to(x.device), x.flip(3), x)
    gain = 0.8 + 0.4 * torch.rand(n, 1, 1, 1, generator=generator)
    offset = 0.1 * (torch.rand(n, 1, 1, 1, generator=generator) - 0.5)
    return (x * gain.to(x.device) + offset.to(x.device)).clamp(0, 1)


def step_loss(features: torch.Tensor, identity: np.ndarray, negatives: str, margin_pos: float,
              margin_neg: float) -> torch.Tensor:
    """The loss of one step's (anchors, positives, negatives) features, stacked in thirds."""
    if negatives == "batch_hard":
        return batch_hard_n2m_loss(features, torch.as_tensor(identity, device=features.device),
                                   margin_pos, margin_neg)
    if negatives == "sampled":
        a, p, n = features.chunk(3)
        same = torch.cat([torch.ones(len(a)), torch.zeros(len(a))]).to(features.device)
        return n2m_loss(torch.cat([a, a]), torch.cat([p, n]), same, margin_pos, margin_neg)
    raise MsdoasError(f"embedding.negatives: {negatives!r} is not one of {NEGATIVES}")


def pair_scores(model: VGG11Embedding, crops: CropSet, pairs: tuple[np.ndarray, np.ndarray],
                device: torch.device, batch: int = 256, bf16: bool = False) -> np.ndarray:
    """Single-shot DoAS of each (i, j) pair of crops."""
    first = embed(model, crops.pixels[pairs[0]], device, batch=batch, bf16=bf16)
    second = embed(model, crops.pixels[pairs[1]], device, batch=batch, bf16=bf16)
    return single_shot_doas(first, second)


def fixed_val_pairs(crops: CropSet, n_pairs: int, max_gap: int, seed: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Balanced val pairs (first, second, same), the same for every epoch."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x7A1]))
    half = max(1, n_pairs // 2)
    anchor, positive, negative = sample_pairs(crops, half, max_gap, rng)
    first = np.r_[anchor, anchor]
    second = np.r_[positive, negative]
    same = np.r_[np.ones(half, bool), np.zeros(half, bool)]
    return first, second, same


def train_embedding(train: CropSet, val: CropSet, settings: TrainSettings, seed: int,
                    device: torch.device, progress: bool = True
                    ) -> tuple[VGG11Embedding, pd.DataFrame]:
    """Siamese training; keeps the epoch with the best val pair accuracy.

    Each step takes ``batch_size`` anchors with one positive and one random negative each;
    the three images go through the shared network together. ``negatives: sampled`` scores
    those pairs (balanced 1:1, the paper's); ``batch_hard`` (:func:`batch_hard_n2m_loss`)
    the step's same-identity pairs, and each crop against its closest other identity.
    """
    seed_everything(seed)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xE3B]))
    generator = torch.Generator().manual_seed(seed)
    model = VGG11Embedding(settings.arch).to(device).to(memory_format=torch.channels_last)
    optimiser = torch.optim.Adam(model.parameters(), lr=settings.lr,
                                 weight_decay=settings.weight_decay)
    steps = max(1, settings.anchors_per_epoch // settings.batch_size)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, settings.epochs * steps)
    val_first, val_second, val_same = fixed_val_pairs(val, settings.val_pairs,
                                                      settings.max_frame_gap, seed)
    history, best_state, best_accuracy = [], None, -1.0
    m_pos, m_neg = settings.margins
    bf16 = use_bf16(settings.bf16, device)
    log.info("training with bf16 autocast: %s", bf16)
    for epoch in range(1, settings.epochs + 1):
        started = time.perf_counter()
        model.train()
        anchor, positive, negative = sample_pairs(train, steps * settings.batch_size,
                                                  settings.max_frame_gap, rng)
        losses = []
        bar = tqdm(range(steps), desc=f"embedding epoch {epoch}/{settings.epochs}",
                   unit="batch", disable=not progress, mininterval=2.0)
        for step in bar:
            part = slice(step * settings.batch_size, (step + 1) * settings.batch_size)
            index = np.concatenate([anchor[part], positive[part], negative[part]])
            images = _to_tensor(train.pixels[index], device)
            images = _augment(images, generator) if settings.augment else images
            images = images.contiguous(memory_format=torch.channels_last)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                feats = model(images)  # bf16 convolutions, fp32 weights, FC head and loss
            loss = step_loss(feats.float(), train.identity[index], settings.negatives,
                             m_pos, m_neg)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            scheduler.step()
            losses.append(float(loss.detach()))
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.4f}")
        model.eval()
        scores = pair_scores(model, val, (val_first, val_second), device, VAL_BATCH,
                             bf16=bf16)
        accuracy, threshold = max_accuracy(scores, val_same)
        val_loss = float(np.mean(np.where(val_same, np.maximum(0, (1 - scores) - m_pos),
                                          np.maximum(0, m_neg - (1 - scores)))))
        history.append({"epoch": epoch, "train_loss": float(np.mean(losses)),
                        "val_loss": val_loss, "val_accuracy": accuracy,
                        "val_threshold": threshold, "seconds": time.perf_counter() - started})
        log.info("epoch %d: train loss %.4f, val loss %.4f, val pair accuracy %.4f "
                 "(threshold %.3f), %.1f s", epoch, history[-1]["train_loss"], val_loss,
                 accuracy, threshold, history[-1]["seconds"])
        if accuracy > best_accuracy:
            best_accuracy, best_state = accuracy, copy.deepcopy(model.state_dict())
    model.load_state_dict(best_state)
    model.eval()
    return model, pd.DataFrame(history)


def load_split_crops(crop_paths: list[str | Path], split_table: pd.DataFrame,
                     splits: tuple[str, ...]) -> dict[str, CropSet]:
    """Crops of the wanted splits, from every sequence's crops file."""
    from msdoas.crops import read_crop_meta, read_crop_pixels
    keys = pd.MultiIndex.from_arrays([split_table["seq"].astype(str),
                                      split_table["id"].astype(np.int64)])
    split_labels = split_table["split"].to_numpy().astype(str)
    parts: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {s: [] for s in splits}
    for path in crop_paths:
        meta = read_crop_meta(path)
        if meta.empty:
            continue
        identity = keys.get_indexer(pd.MultiIndex.from_arrays(
            [meta["seq"].astype(str), meta["id"].astype(np.int64)])).astype(np.int64)
        if (identity < 0).any():
            raise MsdoasError(f"{path}: identities missing from the split table; rebuild "
                              "results/splits/identities.parquet")
        labels = split_labels[identity]
        wanted = np.isin(labels, splits)
        if not wanted.any():
            continue
        pixels = read_crop_pixels(path, np.flatnonzero(wanted))
        for split in splits:
            rows = labels[wanted] == split
            parts[split].append((pixels[rows], identity[wanted][rows],
                                 meta["frame"].to_numpy()[wanted][rows]))
    sets = {}
    for split, chunks in parts.items():
        if not chunks:
            raise MsdoasError(f"no crops of split {split!r}: check the identity split")
        sets[split] = CropSet(pixels=np.concatenate([c[0] for c in chunks]),
                              identity=np.concatenate([c[1] for c in chunks]),
                              frame=np.concatenate([c[2] for c in chunks]))
    return sets


def train_model(crop_paths: list[Path], split_path: Path, out_model: Path, out_history: Path,
                settings: TrainSettings, seed: int, device_name: str = "auto",
                progress: bool = True) -> pd.DataFrame:
    """Stage train-embedding: train on the train identities' crops, select on val pairs,
    write the model and its per-epoch curve (train_loss, val_loss, val_accuracy,
    val_threshold, seconds)."""
    device = resolve_device(device_name)
    sets = load_split_crops(crop_paths, pd.read_parquet(split_path), ("train", "val"))
    log.info("training on %d crops (%d identities), validating on %d crops, device %s",
             len(sets["train"].pixels), len(set(sets["train"].identity)),
             len(sets["val"].pixels), device)
    model, history = train_embedding(sets["train"], sets["val"], settings, seed, device,
                                     progress=progress)
    save_model(out_model, model)
    with atomic_path(out_history) as tmp:
        history.to_csv(tmp, index=False)
    best = history.loc[history["val_accuracy"].idxmax()]
    log.info("best epoch %d: val pair accuracy %.4f at threshold %.3f; %.1f s in all",
             best["epoch"], best["val_accuracy"], best["val_threshold"],
             history["seconds"].sum())
    return history
