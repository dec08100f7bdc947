"""The MS-DoAS head's architecture as data (no torch): what the model builds
(:mod:`msdoas.head.model`) and what the tracker's NumPy path reads
(:mod:`msdoas.tracking.head_inference`)."""

from __future__ import annotations

from dataclasses import dataclass

from msdoas.doas import ORDERED_EVIDENCE

CONTRASTS = ("distance_sets", "coherence", "evidence", "interaction", "concat", "distances")
#: the contrasts without an LSTM: their DoAS reads only distances of the history
LSTM_FREE = ("distances", "distance_sets")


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
        return self.contrast not in LSTM_FREE

    @property
    def uses_evidence(self) -> bool:
        return self.contrast in ("coherence", "evidence", "distances", "distance_sets")

    @property
    def uses_interaction(self) -> bool:
        """The interaction layer over (W F(d), F(a)): every LSTM head but the literal one."""
        return self.contrast in ("coherence", "evidence", "interaction")

    @property
    def uses_coherence(self) -> bool:
        return self.contrast in ("coherence", "distance_sets")

    @property
    def evidence_width(self) -> int:
        return self.memory + min(ORDERED_EVIDENCE, self.memory)
