"""The MS-DoAS head (paper Sec. 3.1, 4): an LSTM over the agent's features and a contrast
layer on (F(d), F(a)) giving two logits; NZ1 = softmax(Z)[1] is the MS-DoAS.

The LSTM reads x1..xT in the order given, most recent first as the paper says, and its last
hidden state is F(a). Two contrast layers:

* ``interaction`` (default): one linear projection W is shared by F(d) and the LSTM's
  inputs (the LSTM reads W x1..W xT), then [p, F(a), |p - F(a)|, p * F(a)] with p = W F(d)
  goes through a hidden ReLU layer to two logits, so the layer models how detection and
  agent relate.
* ``concat``: the paper's literal "concatenate, one FC, softmax". Its logit difference is
  g(F(d)) + h(F(a)), additively separable, so for one agent it ranks detections the same
  way whatever the agent is, and on a balanced set it can do little better than chance. Kept
  as an ablation.

Training follows Algorithm 1: cross-entropy, Adagrad, weight decay, mini-batches; the epoch
with the best accuracy on the VAL set of the same formulation is kept.
"""

from __future__ import annotations

import copy
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from torch import nn
from tqdm import tqdm

from msdoas.roc import max_accuracy
from msdoas.features import FeatureBank, TrackletFeatures, load_tracklet_features
from msdoas.modelio import fast_float_mode, load_module, save_checkpoint, use_bf16

from msdoas.config import StageSettings

log = logging.getLogger(__name__)

HEAD_FORMAT = "msdoas-head/1"
CONTRASTS = ("interaction", "concat")


@dataclass(frozen=True)
class HeadArch:
    feature_dim: int = 1000
    hidden: int = 128
    contrast: str = "interaction"
    contrast_hidden: int = 64


class MSDoASHead(nn.Module):
    def __init__(self, arch: HeadArch) -> None:
        super().__init__()
        if arch.contrast not in CONTRASTS:
            raise ValueError(f"contrast must be one of {CONTRASTS}, not {arch.contrast!r}")
        self.arch = arch
        if arch.contrast == "interaction":
            # One projection shared by the detection and the LSTM's inputs, so that F(d) and
            # F(a) are compared in one space.
            self.project = nn.Linear(arch.feature_dim, arch.hidden)
            self.lstm = nn.LSTM(arch.hidden, arch.hidden, batch_first=True)
            self.fc = nn.Sequential(nn.Linear(4 * arch.hidden, arch.contrast_hidden),
                                    nn.ReLU(), nn.Linear(arch.contrast_hidden, 2))
        else:
            self.project = nn.Identity()
            self.lstm = nn.LSTM(arch.feature_dim, arch.hidden, batch_first=True)
            self.fc = nn.Linear(arch.feature_dim + arch.hidden, 2)

    def encode_agents(self, history: torch.Tensor) -> torch.Tensor:
        """(A, T, D) features x1..xT, most recent first -> (A, H) agent features F(a)."""
        return self.encode_projected(self.project(history))

    def encode_projected(self, projected_history: torch.Tensor) -> torch.Tensor:
        """As :meth:`encode_agents` from already projected features (a tracker projects each
        detection once and keeps the projections, instead of T raw features per track)."""
        _, (hidden, _) = self.lstm(projected_history)
        return hidden[-1]

    def contrast(self, detections: torch.Tensor, agents: torch.Tensor) -> torch.Tensor:
        """Paired (N, D) F(d) and (N, H) F(a) -> (N, 2) logits (Z0 no match, Z1 match)."""
        return self._contrast_projected(self.project(detections), agents)

    def _contrast_projected(self, p: torch.Tensor, agents: torch.Tensor) -> torch.Tensor:
        if self.arch.contrast == "concat":
            return self.fc(torch.cat([p, agents], dim=-1))
        return self.fc(torch.cat([p, agents, (p - agents).abs(), p * agents], dim=-1))

    def forward(self, detection: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
        return self.contrast(detection, self.encode_agents(history))

    def doas(self, detection: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
        """MS-DoAS = NZ1 = softmax(Z)[:, 1] of each (detection, history) pair."""
        return self.doas_projected(self.project(detection), self.project(history))

    def doas_projected(self, p: torch.Tensor, projected_history: torch.Tensor) -> torch.Tensor:
        """:meth:`doas` from already projected detections and histories."""
        agents = self.encode_projected(projected_history)
        return torch.softmax(self._contrast_projected(p, agents), dim=1)[:, 1]

    def doas_matrix(self, detections: torch.Tensor, agents: torch.Tensor) -> torch.Tensor:
        """(A, N) MS-DoAS of every encoded agent against every detection (every pair through
        the contrast layer; :class:`HeadInference` is the tracker's faster path)."""
        a, n = agents.shape[0], detections.shape[0]
        pairs = self.contrast(detections.repeat(a, 1), agents.repeat_interleave(n, dim=0))
        return torch.softmax(pairs, dim=1)[:, 1].reshape(a, n)


@dataclass(frozen=True)
class HeadSettings(StageSettings):
    """The ``head`` section of config.yaml."""

    hidden: int = 128
    contrast: str = "interaction"
    contrast_hidden: int = 64
    epochs: int = 8
    batch_size: int = 128
    lr: float = 0.05
    weight_decay: float = 0.0005
    bf16: str | bool = "auto"


    def arch(self, feature_dim: int = 1000) -> HeadArch:
        return HeadArch(feature_dim=feature_dim, hidden=self.hidden, contrast=self.contrast,
                        contrast_hidden=self.contrast_hidden)


@torch.no_grad()
def score(head: MSDoASHead, bank: FeatureBank, data: TrackletFeatures,
          batch: int = 2048) -> np.ndarray:
    """MS-DoAS of every tracklet (x0 against x1..xT), in eval mode.

    Each feature the set uses is projected once (a test set of 10,000 tracklets names
    160,000 features but only ~27,000 distinct ones), and the batches gather the H-wide
    projections instead of the D-wide features.
    """
    fast_float_mode()
    head.eval()
    if not len(data.rows):
        return np.zeros(0, np.float32)
    used, inverse = np.unique(data.rows, return_inverse=True)
    rows = torch.from_numpy(inverse.reshape(data.rows.shape))
    projected = torch.cat([head.project(bank.matrix[torch.from_numpy(used[i:i + 8 * batch])])
                           for i in range(0, len(used), 8 * batch)])
    out = []
    for start in range(0, len(rows), batch):
        x = projected[rows[start:start + batch]]
        out.append(head.doas_projected(x[:, 0], x[:, 1:]).numpy())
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
    head = MSDoASHead(settings.arch(bank.matrix.shape[1]))
    optimiser = torch.optim.Adagrad(head.parameters(), lr=settings.lr,
                                    weight_decay=settings.weight_decay)
    loss_fn = nn.CrossEntropyLoss()
    history, best, best_accuracy = [], None, -1.0
    for epoch in range(1, settings.epochs + 1):
        started = time.perf_counter()
        head.train()
        order = rng.permutation(len(train.rows))
        losses = []
        batches = range(0, len(order), settings.batch_size)
        for start in tqdm(batches, desc=f"{name} epoch {epoch}/{settings.epochs}",
                          unit="batch", disable=not progress, mininterval=2.0):
            take = order[start:start + settings.batch_size]
            detection, hist = bank.gather(train.rows[take])
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                logits = head(detection, hist)
            loss = loss_fn(logits.float(), torch.from_numpy(train.label[take]))
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            losses.append(float(loss.detach()))
        val_scores = score(head, bank, val)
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


def save_head(path: str | Path, head: MSDoASHead) -> None:
    save_checkpoint(path, HEAD_FORMAT, asdict(head.arch), head)


def load_head(path: str | Path, expected: HeadArch | None = None) -> MSDoASHead:
    """Load with ``weights_only=True`` (a model file is data, never code)."""
    return load_module(path, HEAD_FORMAT, HeadArch, MSDoASHead, expected, f"snakemake {path}")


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
