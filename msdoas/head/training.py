"""The MS-DoAS head's training and scoring.

Training follows Algorithm 1: cross-entropy, weight decay, mini-batches, with Adagrad as the
paper or Adam (``head.optimizer``: in the 12 epochs a head can afford here, Adagrad's
shrinking steps leave the coherence branch short of where Adam takes it); the epoch with
the best accuracy on the VAL set of the same formulation is kept.
"""

from __future__ import annotations

import copy
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from torch import nn
from tqdm import tqdm

from msdoas.config import StageSettings
from msdoas.features import FeatureBank, TrackletFeatures, load_tracklet_features
from msdoas.head.inputs import all_head_inputs, head_inputs
from msdoas.head.model import HeadArch, MSDoASHead, save_head
from msdoas.modelio import fast_float_mode, use_bf16
from msdoas.roc import max_accuracy

log = logging.getLogger(__name__)

OPTIMISERS = ("adagrad", "adam")


@dataclass(frozen=True)
class HeadSettings(StageSettings):
    """The ``head`` section of config.yaml."""

    hidden: int = 128
    contrast: str = "distance_sets"
    contrast_hidden: int = 64
    evidence_hidden: int = 32
    coherence_hidden: int = 32
    optimizer: str = "adam"
    epochs: int = 12
    batch_size: int = 128
    lr: float = 0.005
    weight_decay: float = 0.0
    bf16: str | bool = "auto"

    def arch(self, feature_dim: int = 1000, memory: int = 15) -> HeadArch:
        return HeadArch(feature_dim=feature_dim, hidden=self.hidden, contrast=self.contrast,
                        contrast_hidden=self.contrast_hidden, memory=memory,
                        evidence_hidden=self.evidence_hidden,
                        coherence_hidden=self.coherence_hidden)


@torch.no_grad()
def score(head: MSDoASHead, bank: FeatureBank, data: TrackletFeatures,
          batch: int = 2048,
          inputs: tuple[torch.Tensor | None, torch.Tensor | None] | None = None
          ) -> np.ndarray:
    """MS-DoAS of every tracklet (x0 against x1..xT), in eval mode.

    Each feature the set uses is projected once (a test set of 10,000 tracklets names
    160,000 features but only ~27,000 distinct ones), and the batches gather the H-wide
    projections instead of the D-wide features; the evidence contrasts also gather the raw
    features of each batch for its distances, unless ``inputs`` gives every tracklet's
    :func:`all_head_inputs`.
    """
    fast_float_mode()
    head.eval()
    if not len(data.rows):
        return np.zeros(0, np.float32)
    arch = head.arch
    projected = rows = None
    if arch.uses_lstm:
        used, inverse = np.unique(data.rows, return_inverse=True)
        rows = torch.from_numpy(inverse.reshape(data.rows.shape))
        chunks = (torch.from_numpy(used[i:i + 8 * batch]) for i in range(0, len(used), 8 * batch))
        projected = torch.cat([head.project(bank.matrix[chunk]) for chunk in chunks])
    out = []
    for start in range(0, len(data.rows), batch):
        p = agents = None
        if inputs is not None:
            found, elements = (None if x is None else x[start:start + batch] for x in inputs)
        else:
            found, elements = head_inputs(arch, *bank.gather(data.rows[start:start + batch]))
        if arch.uses_lstm:
            x = projected[rows[start:start + batch]]
            p, agents = x[:, 0], head.encode_projected(x[:, 1:])
        logits = head.contrast_projected(p, agents, found, elements)
        out.append(torch.softmax(logits, dim=1)[:, 1].numpy())
    return np.concatenate(out)


def train_head(bank: FeatureBank, train: TrackletFeatures, val: TrackletFeatures,
               settings: HeadSettings, seed: int, progress: bool = True, name: str = "head",
               bf16: bool = False) -> tuple[MSDoASHead, pd.DataFrame]:
    """Algorithm 1 with model selection on the VAL set: returns the best head and its curve.

    ``bf16``: the forward pass under bf16 autocast (weights, optimiser and loss stay fp32).
    """
    fast_float_mode()
    torch.manual_seed(seed)
    bf16 = bf16 or use_bf16(settings.bf16, torch.device("cpu"))
    log.info("%s: training with bf16 autocast: %s", name, bf16)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x4EAD]))
    head = MSDoASHead(settings.arch(bank.matrix.shape[1], memory=train.rows.shape[1] - 1))
    optimiser = make_optimiser(head, settings)
    train_inputs = all_head_inputs(head.arch, bank, train.rows)
    val_inputs = all_head_inputs(head.arch, bank, val.rows)
    history, best, best_accuracy = [], None, -1.0
    for epoch in range(1, settings.epochs + 1):
        started = time.perf_counter()
        desc = f"{name} epoch {epoch}/{settings.epochs}"
        losses = _train_epoch(head, optimiser, bank, train, train_inputs,
                              rng.permutation(len(train.rows)), settings.batch_size, bf16,
                              None if not progress else desc)
        val_scores = score(head, bank, val, inputs=val_inputs)
        accuracy, threshold = max_accuracy(val_scores, val.label)
        val_loss = float(-np.mean(np.log(np.clip(np.where(val.label == 1, val_scores,
                                                          1 - val_scores), 1e-7, 1))))
        history.append({"epoch": epoch, "train_loss": float(np.mean(losses)),
                        "val_loss": val_loss, "val_accuracy": accuracy,
                        "val_threshold": threshold, "seconds": time.perf_counter() - started})
        log.info("%s epoch %d: train loss %.4f, val loss %.4f, val accuracy %.4f (th %.3f)",
                 name, epoch, history[-1]["train_loss"], val_loss, accuracy, threshold)
        if accuracy > best_accuracy:
            best_accuracy, best = accuracy, copy.deepcopy(head.state_dict())
    head.load_state_dict(best)
    return head.eval(), pd.DataFrame(history)


def _train_epoch(head: MSDoASHead, optimiser: torch.optim.Optimizer, bank: FeatureBank,
                 train: TrackletFeatures, inputs, order: np.ndarray, batch_size: int,
                 bf16: bool, progress: str | None) -> list[float]:
    """One pass over ``train`` in mini-batches of ``order``; the batches' losses."""
    head.train()
    loss_fn = nn.CrossEntropyLoss()
    losses = []
    for start in tqdm(range(0, len(order), batch_size), desc=progress, unit="batch",
                      disable=progress is None, mininterval=2.0):
        take = order[start:start + batch_size]
        detection, hist = bank.gather(train.rows[take])
        batch_inputs = tuple(None if x is None else x[torch.from_numpy(take)] for x in inputs)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            logits = head(detection, hist, batch_inputs)
        loss = loss_fn(logits.float(), torch.from_numpy(train.label[take]))
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        losses.append(float(loss.detach()))
    return losses


def make_optimiser(head: nn.Module, settings: HeadSettings) -> torch.optim.Optimizer:
    """Algorithm 1's optimiser: Adagrad (the paper's) or Adam, with weight decay."""
    if settings.optimizer not in OPTIMISERS:
        raise ValueError(f"head.optimizer must be one of {OPTIMISERS}, "
                         f"not {settings.optimizer!r}")
    kind = torch.optim.Adagrad if settings.optimizer == "adagrad" else torch.optim.Adam
    return kind(head.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)


def fit_head(train_path: Path, val_path: Path, feature_paths: list[Path], out_model: Path,
             out_history: Path, settings: HeadSettings, seed: int,
             progress: bool = True) -> pd.DataFrame:
    """Stage train-head: one head on a TR set, selected on its VAL set; writes the head and
    its per-epoch curve (train_loss, val_loss, val_accuracy, val_threshold, seconds)."""
    from msdoas.atomic import atomic_path
    bank, (train, val) = load_tracklet_features([train_path, val_path], feature_paths)
    head, history = train_head(bank, train, val, settings, seed, progress=progress,
                               name=Path(out_model).stem)
    save_head(out_model, head)
    with atomic_path(out_history) as tmp:
        history.to_csv(tmp, index=False)
    best = history.loc[history["val_accuracy"].idxmax()]
    log.info("best epoch %d: val accuracy %.4f (th %.3f), %.1f s in all", best["epoch"],
             best["val_accuracy"], best["val_threshold"], history["seconds"].sum())
    return history
