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
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import nn
from tqdm import tqdm

from msdoas.evaluation import max_accuracy
from msdoas.modelio import fast_float_mode, load_module, save_checkpoint, use_bf16

from msdoas.config import settings_from_section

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


class HeadInference:
    """The head at tracking time: its weights split and laid out once, each frame's maths on
    NumPy arrays in a handful of calls.

    A tracker asks the head, per frame, for a projection of ~25 detections, one LSTM pass
    over ~25 track histories and the DoAS of ~30 (track, detection) pairs; through the
    ``nn.Module`` calls that is mostly dispatch. Here the first FC layer of the contrast is
    split by its input blocks (p and F(a) once per detection and per agent, only the pair
    terms per pair), the LSTM is one ``torch.lstm`` call on a batch padded to a multiple of
    8 (oneDNN builds a kernel per shape) and the two-way softmax is the logistic of the
    logit difference. With ``bf16`` the LSTM runs in bfloat16 (AMX; 2.5x faster) and
    :meth:`history_entries` rounds its inputs once, to bf16 bit patterns kept as int16
    (NumPy has no bfloat16); everything else stays fp32.
    """

    def __init__(self, head: MSDoASHead, bf16: bool = False) -> None:
        self.arch = head.arch
        self.bf16 = bf16
        lstm_dtype = torch.bfloat16 if bf16 else torch.float32
        with torch.no_grad():
            self.lstm_weights = [w.detach().to(lstm_dtype).contiguous()
                                 for w in head.lstm._flat_weights]
            self.hidden_size = head.lstm.hidden_size
            if self.arch.contrast == "interaction":
                self.project_weight = head.project.weight.detach().T.contiguous()
                self.project_bias = head.project.bias.detach().clone()
                first, last = head.fc[0], head.fc[2]
                h = self.arch.hidden
                wp, wa, wd, wm = (w.T.contiguous().numpy()
                                  for w in first.weight.detach().split(h, dim=1))
                self.wp, self.wa, self.first_bias = wp, wa, first.bias.detach().numpy().copy()
                self.w_pair = np.concatenate([wd, wm])  # (2H, C): [|p - a|, p * a] -> hidden
                self.w_out = (last.weight[1] - last.weight[0]).detach().numpy().copy()
                self.b_out = float(last.bias[1] - last.bias[0])
            else:  # concat: Z1 - Z0 = w_p . F(d) + w_a . F(a) + b, additively separable
                w = (head.fc.weight[1] - head.fc.weight[0]).detach().numpy()
                d = self.arch.feature_dim
                self.wp, self.wa = w[:d].copy(), w[d:].copy()
                self.b_out = float(head.fc.bias[1] - head.fc.bias[0])
        self._zero_state: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}

    def project(self, features: np.ndarray) -> np.ndarray:
        """(N, D) detection features -> (N, H) projections p = W F(d), fp32 (concat: F(d))."""
        if self.arch.contrast != "interaction":
            return features
        with torch.inference_mode():
            return torch.addmm(self.project_bias, torch.from_numpy(features),
                               self.project_weight).numpy()

    def history_entries(self, projected: np.ndarray) -> np.ndarray:
        """What a track history stores for each projection: the LSTM's input, rounded once
        (bf16 bit patterns as int16, or fp32)."""
        if not self.bf16:
            return projected
        with torch.inference_mode():
            return torch.from_numpy(projected).to(torch.bfloat16).view(torch.int16).numpy()

    def encode(self, histories: np.ndarray) -> np.ndarray:
        """(A, T, H) history entries, most recent first -> (A, hidden) fp32 agents F(a)."""
        count = len(histories)
        padded = -(-count // 8) * 8
        if padded != count:
            histories = np.concatenate(
                [histories, np.zeros((padded - count, *histories.shape[1:]), histories.dtype)])
        with torch.inference_mode():
            batch = torch.from_numpy(histories)
            if batch.dtype == torch.int16:  # bf16 bit patterns (history_entries)
                batch = batch.view(torch.bfloat16)
            batch = batch.to(self.lstm_weights[0].dtype)
            state = self._zero_state.get(padded)
            if state is None:
                zeros = torch.zeros(1, padded, self.hidden_size, dtype=batch.dtype)
                state = self._zero_state[padded] = (zeros, zeros)
            _, hidden, _ = torch.lstm(batch, state, self.lstm_weights, True, 1, 0.0, False,
                                      False, True)
            return hidden[0, :count].float().numpy()

    def pair_doas(self, p: np.ndarray, agents: np.ndarray) -> np.ndarray:
        """MS-DoAS of paired (P, H) projections and (P, hidden) agents."""
        if self.arch.contrast != "interaction":
            return _logistic(p @ self.wp + agents @ self.wa + self.b_out)
        pair = np.concatenate([np.abs(p - agents), p * agents], axis=1)
        hidden = pair @ self.w_pair
        hidden += p @ self.wp
        hidden += agents @ self.wa
        hidden += self.first_bias
        np.maximum(hidden, 0.0, out=hidden)
        return _logistic(hidden @ self.w_out + self.b_out)

    def doas_matrix(self, p: np.ndarray, agents: np.ndarray) -> np.ndarray:
        """(A, N) MS-DoAS of every agent against every projected detection."""
        rows, cols = np.divmod(np.arange(len(agents) * len(p)), len(p))
        return self.pair_doas(p[cols], agents[rows]).reshape(len(agents), len(p))


def _logistic(z: np.ndarray) -> np.ndarray:
    """The two-way softmax's match probability from its logit difference, in fp64 (no
    overflow for any fp32 logit)."""
    return 1.0 / (1.0 + np.exp(-np.asarray(z, np.float64)))


@dataclass(frozen=True)
class HeadSettings:
    """The ``head`` section of config.yaml."""

    hidden: int = 128
    contrast: str = "interaction"
    contrast_hidden: int = 64
    epochs: int = 8
    batch_size: int = 128
    lr: float = 0.05
    weight_decay: float = 0.0005
    bf16: str | bool = "auto"

    @classmethod
    def from_config(cls, section: dict[str, Any]) -> "HeadSettings":
        return settings_from_section(cls, section, strict=False)

    def arch(self, feature_dim: int = 1000) -> HeadArch:
        return HeadArch(feature_dim=feature_dim, hidden=self.hidden, contrast=self.contrast,
                        contrast_hidden=self.contrast_hidden)


@dataclass(frozen=True)
class TrackletFeatures:
    """A tracklet set resolved to rows of one feature matrix: (M, T+1) rows and labels."""

    rows: np.ndarray
    label: np.ndarray


class FeatureBank:
    """The features of many sequences in one matrix, addressed by (seq, crop_index)."""

    def __init__(self, features: dict[str, np.ndarray]) -> None:
        names = sorted(features)
        self.offset = dict(zip(names, np.cumsum([0] + [len(features[n]) for n in names[:-1]])))
        self.matrix = torch.from_numpy(np.concatenate([features[n] for n in names]))

    @classmethod
    def from_files(cls, paths: list[str | Path], only: set[str] | None = None) -> "FeatureBank":
        from msdoas.embedding import read_features
        features = {}
        for path in paths:
            seq = Path(path).stem
            if only is None or seq in only:
                features[seq] = read_features(path)[1]
        return cls(features)

    def resolve(self, tracklets: pd.DataFrame) -> TrackletFeatures:
        seq = np.stack(tracklets["seq"].to_numpy())
        crop = np.stack(tracklets["crop_index"].to_numpy())
        missing = set(np.unique(seq)) - set(self.offset)
        if missing:
            raise ValueError(f"features missing for sequences {sorted(missing)}")
        offsets = np.vectorize(self.offset.__getitem__, otypes=[np.int64])(seq)
        return TrackletFeatures(rows=offsets + crop,
                                label=tracklets["label"].to_numpy(np.int64))

    def gather(self, rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, T+1) rows -> x0 features (B, D) and history x1..xT (B, T, D)."""
        x = self.matrix[torch.from_numpy(rows)]
        return x[:, 0], x[:, 1:]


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
