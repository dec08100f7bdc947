"""The MS-DoAS head (paper Sec. 3.1, 4): an LSTM over the agent's features and a contrast
layer on (F(d), F(a)) giving two logits; NZ1 = softmax(Z)[1] is the MS-DoAS.

The LSTM reads x1..xT in the order given, most recent first as the paper says, and its last
hidden state is F(a). The contrast layers:

* ``coherence`` (default): ``evidence`` plus a set branch over the history's elements. Each
  x_i brings its distance to x0 and how well it agrees with the rest of the history (mean
  and least distance to the other x_j) and its place in time; a shared ReLU layer, mean and
  max over the elements, and a ReLU layer give two more logits. Sorted distances say how
  many observations look like x0, not whether those are the agent or its intruders: a
  negative whose x0 is an intruder's identity matches a few elements that agree with
  nothing else in the history, an occluded positive matches weakly the elements that agree
  with each other (on VAL4 the errors fell from 1.9% to 0.9%).
* ``evidence``: the interaction layer below plus per-element evidence, the T single-shot
  distances of x0 to x1..xT (sorted, and x1..x3 in order) through a small ReLU layer; the
  two logit pairs add up. A single-shot distance is the strongest cue the embedding gives,
  and a contrast that sees only F(d) and F(a) never sees one (it lost to the single-shot
  DoAS of x0 against x1 on every set without intruders).
* ``interaction``: one linear projection W is shared by F(d) and the LSTM's
  inputs (the LSTM reads W x1..W xT), then [p, F(a), |p - F(a)|, p * F(a)] with p = W F(d)
  goes through a hidden ReLU layer to two logits, so the layer models how detection and
  agent relate.
* ``concat``: the paper's literal "concatenate, one FC, softmax". Its logit difference is
  g(F(d)) + h(F(a)), additively separable, so for one agent it ranks detections the same
  way whatever the agent is, and on a balanced set it can do little better than chance. Kept
  as an ablation.
* ``distances``: the evidence layer alone, no LSTM: the distance-set baseline of the
  tables, which a multi-shot head has to beat.

Training follows Algorithm 1: cross-entropy, weight decay, mini-batches, with Adagrad as the
paper or Adam (``head.optimizer``: in the 12 epochs a head can afford here, Adagrad's
shrinking steps leave the coherence branch short of where Adam takes it); the epoch with
the best accuracy on the VAL set of the same formulation is kept.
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

from msdoas.doas import ORDERED_EVIDENCE
from msdoas.roc import max_accuracy
from msdoas.features import FeatureBank, TrackletFeatures, load_tracklet_features
from msdoas.modelio import fast_float_mode, load_module, save_checkpoint, use_bf16

from msdoas.config import StageSettings

log = logging.getLogger(__name__)

HEAD_FORMAT = "msdoas-head/1"
CONTRASTS = ("coherence", "evidence", "interaction", "concat", "distances")
OPTIMISERS = ("adagrad", "adam")
COHERENCE_FEATURES = 4  # per element: d(x0, xi), mean and least d(xi, xj) (j != i), recency


@dataclass(frozen=True)
class HeadArch:
    feature_dim: int = 1000
    hidden: int = 128
    contrast: str = "interaction"
    contrast_hidden: int = 64
    memory: int = 15  # T, the history length (the evidence has T + 3 entries)
    evidence_hidden: int = 32
    coherence_hidden: int = 32

    @property
    def uses_lstm(self) -> bool:
        return self.contrast != "distances"

    @property
    def uses_evidence(self) -> bool:
        return self.contrast in ("coherence", "evidence", "distances")

    @property
    def uses_interaction(self) -> bool:
        """The interaction layer over (W F(d), F(a)): every LSTM head but the literal one."""
        return self.contrast in ("coherence", "evidence", "interaction")

    @property
    def uses_coherence(self) -> bool:
        return self.contrast == "coherence"

    @property
    def evidence_width(self) -> int:
        return self.memory + min(ORDERED_EVIDENCE, self.memory)


def evidence(detection: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
    """Per-element evidence of (B, D) x0 against its (B, T, D) history x1..xT: the T
    single-shot distances tanh(||x0 - xi||^2 / 2) (1 - single-shot DoAS), sorted (how many
    observations look like x0, whatever their order), then those of x1..x3 in order (the
    most recent ones, which a re-identification after a short gap leans on)."""
    distance = torch.tanh(torch.square(history - detection[:, None]).sum(-1) / 2)
    return evidence_from_distances(distance)


def evidence_from_distances(distance: torch.Tensor) -> torch.Tensor:
    """(B, T) distances, most recent first -> (B, T + 3) evidence (see :func:`evidence`)."""
    return torch.cat([torch.sort(distance, dim=1).values, distance[:, :ORDERED_EVIDENCE]], 1)


def coherence_elements(detection: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
    """(B, D) x0 and its (B, T, D) history, most recent first -> (B, T, 4) per-element
    features of the coherence branch: tanh(||x0 - xi||^2 / 2), then the mean and the least
    tanh(||xi - xj||^2 / 2) over the other elements j, then i / T (how recent)."""
    return elements_from_distances(tracklet_distances(detection, history))


def tracklet_distances(detection: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
    """(B, T + 1, T + 1) tanh(||xa - xb||^2 / 2) between all of x0, x1..xT, from one Gram
    matrix (||a||^2 + ||b||^2 - 2 a.b, as the tracker computes them)."""
    x = torch.cat([detection[:, None], history], 1)
    gram = x @ x.transpose(1, 2)
    norms = torch.diagonal(gram, dim1=1, dim2=2)
    return torch.tanh((norms[:, :, None] + norms[:, None, :] - 2 * gram).clamp_min(0) / 2)


def elements_from_distances(distances: torch.Tensor) -> torch.Tensor:
    """(B, T + 1, T + 1) :func:`tracklet_distances` -> (B, T, 4) coherence elements."""
    return torch.cat([distances[:, 0, 1:, None], history_coherence(distances[:, 1:, 1:])], -1)


def head_inputs(arch: HeadArch, detection: torch.Tensor, history: torch.Tensor
                ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """The parameter-free inputs of ``arch``'s contrast for (B, D) x0 and their (B, T, D)
    histories: the (B, T + 3) evidence and the (B, T, 4) coherence elements (None where the
    contrast reads none)."""
    if not arch.uses_evidence:
        return None, None
    if not arch.uses_coherence:
        return evidence(detection, history), None
    distances = tracklet_distances(detection, history)
    return evidence_from_distances(distances[:, 0, 1:]), elements_from_distances(distances)


@torch.no_grad()
def all_head_inputs(arch: HeadArch, bank: FeatureBank, rows: np.ndarray, batch: int = 2048
                    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """:func:`head_inputs` of every tracklet ``rows``, in batches: they depend on no weight,
    so training computes them once, not once an epoch."""
    if not arch.uses_evidence:
        return None, None
    parts = [head_inputs(arch, *bank.gather(rows[i:i + batch]))
             for i in range(0, len(rows), batch)]
    found = torch.cat([f for f, _ in parts]) if parts else torch.zeros(0, arch.evidence_width)
    if not arch.uses_coherence:
        return found, None
    elements = (torch.cat([e for _, e in parts]) if parts
                else torch.zeros(0, arch.memory, COHERENCE_FEATURES))
    return found, elements


def history_coherence(within: torch.Tensor) -> torch.Tensor:
    """(B, T, T) distances between a history's elements -> (B, T, 3): each element's mean
    and least distance to the others, and its recency i / T (the elements' order)."""
    T = within.shape[1]
    others = ~torch.eye(T, dtype=torch.bool, device=within.device)
    mean = (within * others).sum(-1) / (T - 1)
    least = within.masked_fill(~others, float("inf")).amin(-1)
    recency = (torch.arange(T, dtype=within.dtype, device=within.device) / T).expand_as(mean)
    return torch.stack([mean, least, recency], -1)


class MSDoASHead(nn.Module):
    """F(a) = LSTM(W x1, ..., W xT), p = W F(d), logits from the contrast layer."""

    def __init__(self, arch: HeadArch) -> None:
        super().__init__()
        if arch.contrast not in CONTRASTS:
            raise ValueError(f"contrast must be one of {CONTRASTS}, not {arch.contrast!r}")
        self.arch = arch
        if arch.uses_interaction:
            # One projection shared by the detection and the LSTM's inputs, so that F(d) and
            # F(a) are compared in one space.
            self.project = nn.Linear(arch.feature_dim, arch.hidden)
            self.lstm = nn.LSTM(arch.hidden, arch.hidden, batch_first=True)
            self.fc = nn.Sequential(nn.Linear(4 * arch.hidden, arch.contrast_hidden),
                                    nn.ReLU(), nn.Linear(arch.contrast_hidden, 2))
        elif arch.contrast == "concat":
            self.project = nn.Identity()
            self.lstm = nn.LSTM(arch.feature_dim, arch.hidden, batch_first=True)
            self.fc = nn.Linear(arch.feature_dim + arch.hidden, 2)
        if arch.uses_evidence:
            self.evidence_fc = nn.Sequential(
                nn.Linear(arch.evidence_width, arch.evidence_hidden), nn.ReLU(),
                nn.Linear(arch.evidence_hidden, 2))
        if arch.uses_coherence:
            width = arch.coherence_hidden
            self.coherence_element = nn.Sequential(
                nn.Linear(COHERENCE_FEATURES, width), nn.ReLU(), nn.Linear(width, width),
                nn.ReLU())
            self.coherence_fc = nn.Sequential(nn.Linear(2 * width, width), nn.ReLU(),
                                              nn.Linear(width, 2))
        if arch.contrast in ("evidence", "coherence"):
            # The LSTM branch starts silent: the head starts as the evidence model and
            # learns from F(d) and F(a) what the distances miss.
            nn.init.zeros_(self.fc[2].weight)
            nn.init.zeros_(self.fc[2].bias)

    def encode_agents(self, history: torch.Tensor) -> torch.Tensor:
        """(A, T, D) features x1..xT, most recent first -> (A, H) agent features F(a)."""
        return self.encode_projected(self.project(history))

    def encode_projected(self, projected_history: torch.Tensor) -> torch.Tensor:
        """As :meth:`encode_agents` from already projected features (a tracker projects each
        detection once and keeps the projections, instead of T raw features per track)."""
        _, (hidden, _) = self.lstm(projected_history)
        return hidden[-1]

    def contrast(self, detections: torch.Tensor, agents: torch.Tensor | None,
                 evidence: torch.Tensor | None = None,
                 elements: torch.Tensor | None = None) -> torch.Tensor:
        """Paired (N, D) F(d), (N, H) F(a), (N, T + 3) evidence and (N, T, 4) coherence
        elements -> (N, 2) logits (Z0 no match, Z1 match); ``evidence`` only for the
        evidence contrasts, ``elements`` for the coherence one."""
        project = self.project if self.arch.uses_lstm else None
        return self.contrast_projected(project(detections) if project else None, agents,
                                       evidence, elements)

    def contrast_projected(self, p: torch.Tensor | None, agents: torch.Tensor | None,
                           evidence: torch.Tensor | None,
                           elements: torch.Tensor | None = None) -> torch.Tensor:
        if self.arch.uses_evidence and evidence is None:
            raise ValueError(f"the {self.arch.contrast} contrast needs the evidence")
        if self.arch.uses_coherence and elements is None:
            raise ValueError("the coherence contrast needs the coherence elements")
        if self.arch.contrast == "distances":
            return self.evidence_fc(evidence)
        if self.arch.contrast == "concat":
            return self.fc(torch.cat([p, agents], dim=-1))
        logits = self.fc(torch.cat([p, agents, (p - agents).abs(), p * agents], dim=-1))
        if self.arch.uses_evidence:
            logits = logits + self.evidence_fc(evidence)
        if self.arch.uses_coherence:
            logits = logits + self.coherence_logits(elements)
        return logits

    def coherence_logits(self, elements: torch.Tensor) -> torch.Tensor:
        """(N, T, 4) coherence elements -> (N, 2) logits: one layer shared by the elements,
        their mean and max (an agent's history is a set), one more layer."""
        each = self.coherence_element(elements)
        return self.coherence_fc(torch.cat([each.mean(1), each.amax(1)], -1))

    def forward(self, detection: torch.Tensor, history: torch.Tensor,
                inputs: tuple[torch.Tensor | None, torch.Tensor | None] | None = None
                ) -> torch.Tensor:
        """Logits of (B, D) x0 against (B, T, D) histories; ``inputs``: their
        :func:`head_inputs`, where already computed."""
        found, elements = inputs if inputs is not None else head_inputs(self.arch, detection,
                                                                        history)
        if not self.arch.uses_lstm:
            return self.contrast_projected(None, None, found)
        return self.contrast(detection, self.encode_agents(history), found, elements)

    def doas(self, detection: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
        """MS-DoAS = NZ1 = softmax(Z)[:, 1] of each (detection, history) pair."""
        return torch.softmax(self(detection, history), dim=1)[:, 1]

    def doas_matrix(self, detections: torch.Tensor, agents: torch.Tensor,
                    evidence: torch.Tensor | None = None,
                    elements: torch.Tensor | None = None) -> torch.Tensor:
        """(A, N) MS-DoAS of every encoded agent against every detection (every pair through
        the contrast layer; ``evidence`` (A, N, T + 3) for the evidence contrasts,
        ``elements`` (A, N, T, 4) for the coherence one;
        :class:`~msdoas.tracking.head_inference.HeadInference` is the tracker's path)."""
        a, n = agents.shape[0], detections.shape[0]
        flat = None if evidence is None else evidence.reshape(a * n, -1)
        flat_elements = None if elements is None else elements.reshape(a * n, *elements.shape[2:])
        pairs = self.contrast(detections.repeat(a, 1), agents.repeat_interleave(n, dim=0),
                              flat, flat_elements)
        return torch.softmax(pairs, dim=1)[:, 1].reshape(a, n)


@dataclass(frozen=True)
class HeadSettings(StageSettings):
    """The ``head`` section of config.yaml."""

    hidden: int = 128
    contrast: str = "coherence"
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
