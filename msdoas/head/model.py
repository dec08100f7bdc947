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
* ``distance_sets`` (the default): the evidence and coherence branches without the LSTM
  and the interaction layer. On these features the LSTM branch of ``coherence`` learnt
  nothing the distances did not give (its logits stayed constant; the ablation rows of the
  accuracy table), so the default leaves it out; ``coherence`` and ``interaction`` keep it.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import torch
from torch import nn

from msdoas.head.arch import CONTRASTS, LSTM_FREE, HeadArch  # noqa: F401 (re-exported)
from msdoas.head.inputs import COHERENCE_FEATURES, head_inputs
from msdoas.modelio import load_module, save_checkpoint

HEAD_FORMAT = "msdoas-head/1"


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
        if self.arch.contrast == "concat":
            return self.fc(torch.cat([p, agents], dim=-1))
        logits = 0
        if self.arch.uses_interaction:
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
            return self.contrast_projected(None, None, found, elements)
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


def save_head(path: str | Path, head: MSDoASHead) -> None:
    save_checkpoint(path, HEAD_FORMAT, asdict(head.arch), head)


def load_head(path: str | Path, expected: HeadArch | None = None) -> MSDoASHead:
    """Load with ``weights_only=True`` (a model file is data, never code)."""
    return load_module(path, HEAD_FORMAT, HeadArch, MSDoASHead, expected, f"snakemake {path}")
