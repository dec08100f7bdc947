"""The head's parameter-free inputs: the evidence (single-shot distances of x0 to its
history) and the coherence elements (how each history element agrees with x0 and the rest).

They depend on no weight, so training computes them once (:func:`all_head_inputs`); the
tracker's NumPy mirror is in :mod:`msdoas.doas`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from msdoas.doas import ORDERED_EVIDENCE
from msdoas.features import FeatureBank

if TYPE_CHECKING:  # annotations only: model.py imports this module
    from msdoas.head.model import HeadArch

COHERENCE_FEATURES = 4  # per element: d(x0, xi), mean and least d(xi, xj) (j != i), recency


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
