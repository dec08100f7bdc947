"""The MS-DoAS head at tracking time: its weights split and laid out once, each frame's
maths on NumPy arrays in a handful of calls (the training module is
:mod:`msdoas.head.training`). A head without an LSTM needs no torch here: its weights
file (``results/heads/<head>.npz``, :func:`save_head_weights`) is NumPy arrays, so a track
job does not pay torch's import."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from scipy.special import expit

from msdoas.atomic import atomic_path
from msdoas.errors import MsdoasError
from msdoas.head.arch import HeadArch
from msdoas.tracking import kernels

if TYPE_CHECKING:
    import torch

    from msdoas.head.model import MSDoASHead

WEIGHTS_FORMAT = "msdoas-head-weights/1"


class CoherenceInputs(NamedTuple):
    """The coherence branch's input for P pairs, split as the tracker keeps it: each pair's
    (P, T) tanh distances to its track's history, and the (A, T, C) terms of the element
    layer that depend on the track alone (:meth:`HeadInference.ring_track_terms`), of
    which pair k reads row ``rows[k]``."""

    distance: np.ndarray
    terms: np.ndarray
    rows: np.ndarray


@dataclass(frozen=True)
class HeadWeights:
    """A head's architecture and its weights split for :class:`HeadInference` (NumPy)."""

    arch: HeadArch
    arrays: dict[str, np.ndarray]

    def layers(self, name: str) -> list[tuple[np.ndarray, np.ndarray]]:
        """The (weight^T, bias) of the ReLU MLP ``name`` (evidence, coherence)."""
        count = sum(key.startswith(f"{name}.") for key in self.arrays) // 2
        return [(self.arrays[f"{name}.{k}.weight"], self.arrays[f"{name}.{k}.bias"])
                for k in range(count)]


class HeadInference:
    """The head at tracking time, its weights split and laid out once.

    Per frame a tracker asks for a projection of ~25 detections, one LSTM pass over ~25
    histories and the DoAS of ~30 pairs; through ``nn.Module`` calls that is mostly
    dispatch. Here the contrast's first FC is split by input blocks (p and F(a) once per
    detection and agent, only the pair terms per pair), the LSTM is one ``torch.lstm`` call
    on a batch padded to a multiple of 8 (oneDNN builds a kernel per shape), the softmax is
    the logistic of the logit difference. With ``bf16`` the LSTM runs in bfloat16 (AMX)
    from inputs rounded once (:meth:`history_entries`, bf16 bits as int16); the rest is
    fp32. A head without an LSTM keeps no projections: its DoAS is its distance branches'.
    """

    def __init__(self, head: "MSDoASHead | HeadWeights", bf16: bool = False) -> None:
        weights = head if isinstance(head, HeadWeights) else head_weights(head)
        self.arch, self.bf16 = weights.arch, bf16
        self.interaction = self.arch.uses_interaction
        self.blocks = weights.arrays  # the contrast layer's blocks (_split_interaction, ...)
        self.lstm_weights, self.hidden_size = None, 0
        if self.arch.uses_lstm:
            self._lstm(weights.arrays)
        self.distances = DistanceBranches(weights)
        self.coherence_width = self.distances.coherence_width
        self._zero_state: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}

    def _lstm(self, arrays: dict[str, np.ndarray]) -> None:
        """The LSTM's weights and the shared projection as torch tensors (``torch.lstm``)."""
        import torch
        lstm_dtype = torch.bfloat16 if self.bf16 else torch.float32
        count = sum(key.startswith("lstm.") for key in arrays)
        self.lstm_weights = [torch.from_numpy(arrays[f"lstm.{k}"]).to(lstm_dtype).contiguous()
                             for k in range(count)]
        self.hidden_size = self.arch.hidden
        if self.interaction:
            self.project_weight = torch.from_numpy(arrays["project_weight"])
            self.project_bias = torch.from_numpy(arrays["project_bias"])

    def project(self, features: np.ndarray) -> np.ndarray:
        """(N, D) detection features -> (N, H) projections p = W F(d), fp32 (concat: F(d);
        a head without an LSTM: (N, 0), it keeps no projections)."""
        if not self.arch.uses_lstm:
            return np.zeros((len(features), 0), np.float32)
        if not self.interaction:
            return features
        import torch
        with torch.inference_mode():
            return torch.addmm(self.project_bias, torch.from_numpy(features),
                               self.project_weight).numpy()

    def history_entries(self, projected: np.ndarray) -> np.ndarray:
        """What a track history stores for each projection: the LSTM's input, rounded once
        (bf16 bit patterns as int16, or fp32)."""
        if not self.bf16 or self.lstm_weights is None:
            return projected
        import torch
        with torch.inference_mode():
            return torch.from_numpy(projected).to(torch.bfloat16).view(torch.int16).numpy()

    def encode(self, histories: np.ndarray) -> np.ndarray:
        """(A, T, H) history entries, most recent first -> (A, hidden) fp32 agents F(a)
        (a head without an LSTM: (A, 0))."""
        count = len(histories)
        if self.lstm_weights is None:
            return np.zeros((count, 0), np.float32)
        import torch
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

    def ring_track_terms(self, within: np.ndarray, newest: np.ndarray, rows: np.ndarray,
                         terms: np.ndarray) -> None:
        """``terms[rows]`` (in place, (A, T, C)): the coherence branch's track terms
        (:meth:`CoherenceBranch.track_part`) of the rings of ``rows``, from their (A, T, T)
        tanh distances ``within`` and newest slots: one compiled loop,
        :func:`msdoas.tracking.kernels.ring_track_terms`."""
        self.distances.coherence.ring_terms(within, newest, rows, terms)

    def pair_doas(self, p: np.ndarray, agents: np.ndarray,
                  evidence: np.ndarray | None = None,
                  elements: "np.ndarray | CoherenceInputs | None" = None) -> np.ndarray:
        """MS-DoAS of paired (P, H) projections, (P, hidden) agents and, for the evidence
        contrasts, their (P, T + 3) evidence (:func:`evidence_from_distances`) and, for the
        coherence one, their (P, T, 4) elements (:func:`coherence_from_squared`) or the
        same as :class:`CoherenceInputs`."""
        blocks = self.blocks
        if self.arch.contrast == "concat":
            return _logistic(p @ blocks["wp"] + agents @ blocks["wa"] + float(blocks["b_out"]))
        logit = _interaction_logit(blocks, p, agents) if self.interaction else np.zeros(len(p))
        if self.arch.uses_evidence or self.arch.uses_coherence:
            logit += self.distances.logit(evidence, elements)
        return _logistic(logit)

    def doas_matrix(self, p: np.ndarray, agents: np.ndarray,
                    evidence: np.ndarray | None = None,
                    elements: np.ndarray | None = None) -> np.ndarray:
        """(A, N) MS-DoAS of every agent against every projected detection (``evidence``:
        (A, N, T + 3), for the evidence contrasts; ``elements``: (A, N, T, 4), coherence)."""
        rows, cols = np.divmod(np.arange(len(agents) * len(p)), len(p))
        flat = (None if x is None else x.reshape(len(rows), *x.shape[2:])
                for x in (evidence, elements))
        return self.pair_doas(p[cols], agents[rows], *flat).reshape(len(agents), len(p))


def _interaction_logit(blocks: dict[str, np.ndarray], p: np.ndarray, agents: np.ndarray
                       ) -> np.ndarray:
    """Z1 - Z0 of the interaction layer, its first FC split by input blocks."""
    pair = np.concatenate([np.abs(p - agents), p * agents], axis=1)
    hidden = pair @ blocks["w_pair"]
    hidden += p @ blocks["wp"]
    hidden += agents @ blocks["wa"]
    hidden += blocks["first_bias"]
    np.maximum(hidden, 0.0, out=hidden)
    return hidden @ blocks["w_out"] + float(blocks["b_out"])


def head_weights(head: "MSDoASHead") -> HeadWeights:
    """A trained head's weights as :class:`HeadInference` reads them, NumPy only."""
    arrays: dict[str, np.ndarray] = {}
    if head.arch.uses_lstm:
        arrays.update({f"lstm.{k}": _array(w) for k, w in enumerate(head.lstm._flat_weights)})
        arrays.update(_split_interaction(head) if head.arch.uses_interaction
                      else _split_concat(head))
    if head.arch.uses_evidence:
        arrays.update(_relu_layers("evidence", head.evidence_fc))
    if head.arch.uses_coherence:
        arrays.update(_relu_layers("coherence", head.coherence_element, head.coherence_fc))
    return HeadWeights(head.arch, arrays)


def export_head_weights(model: Path, out: Path) -> None:
    """Stage entry: a head model file (.pt) -> its weights file (.npz) for the tracker."""
    from msdoas.head.model import load_head
    save_head_weights(out, head_weights(load_head(model)))


def save_head_weights(path: str | Path, weights: HeadWeights) -> None:
    """``weights`` as one .npz (written atomically), its architecture as JSON inside."""
    meta = json.dumps({"format": WEIGHTS_FORMAT, "arch": asdict(weights.arch)})
    with atomic_path(path) as tmp, open(tmp, "wb") as out:
        np.savez(out, __meta__=np.array(meta), **weights.arrays)


def load_head_weights(path: str | Path) -> HeadWeights:
    """A weights file of :func:`save_head_weights`; an error naming the file and the fix
    for anything else."""
    fix = f"rebuild it: snakemake --cores 1 --forcerun {path}"
    try:
        with np.load(path, allow_pickle=False) as data:
            meta: dict[str, Any] = json.loads(str(data["__meta__"]))
            if meta.get("format") != WEIGHTS_FORMAT:
                raise MsdoasError(f"{path}: not an MS-DoAS head weights file "
                                  f"({meta.get('format')!r}); {fix}")
            arrays = {key: data[key] for key in data.files if key != "__meta__"}
            return HeadWeights(HeadArch(**meta["arch"]), arrays)
    except MsdoasError:
        raise
    except FileNotFoundError:
        raise MsdoasError(f"{path}: head weights file not found; {fix}") from None
    except Exception as error:  # a truncated or foreign file: zip, JSON or key errors
        raise MsdoasError(f"{path}: unreadable head weights file ({error}); {fix}") from None


def _array(tensor: "torch.Tensor") -> np.ndarray:
    return tensor.detach().float().contiguous().numpy().copy()


def _split_interaction(head: "MSDoASHead") -> dict[str, np.ndarray]:
    """The interaction layer's weights by input block: the projection W (transposed) and
    its bias, the first FC's blocks for p and F(a), its bias, its pair blocks [|p - a|,
    p * a] stacked (2H, C), and the logit difference's weights and bias."""
    first, last = head.fc[0], head.fc[2]
    wp, wa, wd, wm = (_array(w.T) for w in first.weight.split(head.arch.hidden, dim=1))
    return {"project_weight": _array(head.project.weight.T),
            "project_bias": _array(head.project.bias), "wp": wp, "wa": wa,
            "first_bias": _array(first.bias), "w_pair": np.concatenate([wd, wm]),
            "w_out": _array(last.weight[1] - last.weight[0]),
            "b_out": _array(last.bias[1] - last.bias[0])}


def _split_concat(head: "MSDoASHead") -> dict[str, np.ndarray]:
    """The literal layer's Z1 - Z0 = w_p . F(d) + w_a . F(a) + b (additively separable)."""
    w = _array(head.fc.weight[1] - head.fc.weight[0])
    d = head.arch.feature_dim
    return {"wp": w[:d].copy(), "wa": w[d:].copy(),
            "b_out": _array(head.fc.bias[1] - head.fc.bias[0])}


def _relu_layers(name: str, *stacks) -> dict[str, np.ndarray]:
    """The (weight^T, bias) of every Linear in these Sequentials, as ``name.k.*`` arrays."""
    linear = [layer for stack in stacks for layer in stack if hasattr(layer, "weight")]
    return {f"{name}.{k}.{part}": _array(layer.weight.T if part == "weight" else layer.bias)
            for k, layer in enumerate(linear) for part in ("weight", "bias")}


class ZeroBuffer:
    """Zeros to take ReLUs against, grown as needed: NumPy's maximum of two arrays is
    several times faster than its maximum with a scalar."""

    def __init__(self) -> None:
        self.zeros = np.zeros(0, np.float32)

    def relu(self, x: np.ndarray) -> np.ndarray:
        """``x`` (C-contiguous float32) clipped at zero, in place."""
        if self.zeros.size < x.size:
            self.zeros = np.zeros(max(x.size, 2 * self.zeros.size), np.float32)
        return np.maximum(x, self.zeros[:x.size].reshape(x.shape), out=x)


class LogitMLP:
    """Z1 - Z0 of a ReLU MLP whose last layer gives the two logits, that layer's two
    columns differenced once."""

    def __init__(self, hidden: list[tuple[np.ndarray, np.ndarray]], weight: np.ndarray,
                 bias: float, zeros: ZeroBuffer | None = None) -> None:
        self.hidden, self.weight, self.bias = hidden, weight, bias
        self.zeros = zeros or ZeroBuffer()

    @classmethod
    def from_layers(cls, layers: list[tuple[np.ndarray, np.ndarray]],
                    zeros: ZeroBuffer | None = None) -> "LogitMLP":
        weight, bias = layers[-1]
        return cls(layers[:-1], (weight[:, 1] - weight[:, 0]).copy(),
                   float(bias[1] - bias[0]), zeros)

    @classmethod
    def side_by_side(cls, first: "LogitMLP", second: "LogitMLP") -> "LogitMLP":
        """One MLP whose logit of [a, b] is ``first``'s of a plus ``second``'s of b (its
        layers block-diagonal): one pass over the pairs instead of two."""
        hidden = []
        for (w1, b1), (w2, b2) in zip(first.hidden, second.hidden, strict=True):
            weight = np.zeros((w1.shape[0] + w2.shape[0], w1.shape[1] + w2.shape[1]),
                              np.float32)
            weight[:w1.shape[0], :w1.shape[1]] = w1
            weight[w1.shape[0]:, w1.shape[1]:] = w2
            hidden.append((weight, np.concatenate([b1, b2])))
        return cls(hidden, np.concatenate([first.weight, second.weight]),
                   first.bias + second.bias, second.zeros)

    def logit(self, x: np.ndarray) -> np.ndarray:
        for weight, bias in self.hidden:
            x = x @ weight
            x += bias
            self.zeros.relu(x)
        return x @ self.weight + self.bias


class CoherenceBranch:
    """The coherence branch's Z1 - Z0 (``MSDoASHead.coherence_logits``): two layers on
    every (pair, element), mean and max over the T elements, then a :class:`LogitMLP`.
    The first layer is each element's distance times its weights plus its track's terms
    (:meth:`track_part`); the two layers and the pooling run as one compiled loop, which
    keeps no (P, T, C) intermediate."""

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]]) -> None:
        self.element, self.second = layers[0], layers[1]
        self.width = self.element[1].shape[0]
        weight = self.element[0]
        self.element_weight = np.ascontiguousarray(weight[0])  # the distance's row
        self.track_weight = np.ascontiguousarray(weight[1:])  # the track terms' rows
        self.second_width = self.second[1].shape[0]
        self.pooled_mlp = LogitMLP.from_layers(layers[2:])

    def pooled(self, inputs: CoherenceInputs) -> np.ndarray:
        """(P, 2 W) mean and max over the elements of the second layer's outputs (one
        compiled loop, :func:`msdoas.tracking.kernels.coherence_pooled`)."""
        distance = np.ascontiguousarray(inputs.distance, np.float32)
        return kernels.coherence_pooled(
            distance, np.ascontiguousarray(inputs.terms, np.float32), inputs.rows,
            self.element_weight, self.second[0], self.second[1],
            np.empty((len(distance), 2 * self.second_width), np.float32))

    def logit(self, inputs: CoherenceInputs) -> np.ndarray:
        return self.pooled_mlp.logit(self.pooled(inputs))

    def track_part(self, coherence: np.ndarray) -> np.ndarray:
        """(M, T, 3) history coherence (:func:`msdoas.doas.history_coherence_from_squared`)
        -> the (M, T, C) terms of the element layer that depend on the track alone, its
        bias included: computed once per history, not once per pair."""
        part = coherence.reshape(-1, coherence.shape[-1]) @ self.track_weight
        part += self.element[1]
        return part.reshape(*coherence.shape[:-1], -1)

    def ring_terms(self, within: np.ndarray, newest: np.ndarray, rows: np.ndarray,
                   terms: np.ndarray) -> None:
        """:meth:`track_part` of the rings of ``rows``, into ``terms[rows]`` in place, from
        their (A, T, T) tanh distances ``within`` and newest slots (one compiled loop,
        :func:`msdoas.tracking.kernels.ring_track_terms`)."""
        kernels.ring_track_terms(within, newest, rows, self.track_weight, self.element[1],
                                 terms)


class DistanceBranches:
    """The head's distance branches at tracking time, their logits summed: the evidence MLP
    and the coherence set branch, either absent where the contrast has none. With both,
    their layers after the pooling run as one block-diagonal pass."""

    def __init__(self, weights: HeadWeights) -> None:
        arch = weights.arch
        self.evidence = (LogitMLP.from_layers(weights.layers("evidence"))
                         if arch.uses_evidence else None)
        self.coherence = (CoherenceBranch(weights.layers("coherence"))
                          if arch.uses_coherence else None)
        self.coherence_width = self.coherence.width if self.coherence else 0
        self.joint = (LogitMLP.side_by_side(self.evidence, self.coherence.pooled_mlp)
                      if self.evidence and self.coherence else None)

    def logit(self, evidence: np.ndarray | None,
              elements: "np.ndarray | CoherenceInputs | None") -> np.ndarray:
        """Z1 - Z0 of the pairs' (P, T + 3) ``evidence`` and coherence ``elements``, (P, T, 4)
        or as :class:`CoherenceInputs` (each None where its branch is absent)."""
        if self.evidence and evidence is None:
            raise ValueError("the evidence contrast needs each pair's evidence")
        if self.coherence:
            if elements is None:
                raise ValueError("the coherence contrast needs each pair's coherence elements")
            if not isinstance(elements, CoherenceInputs):
                elements = CoherenceInputs(elements[..., 0],
                                           self.coherence.track_part(elements[..., 1:]),
                                           np.arange(len(elements)))
        if self.joint:
            return self.joint.logit(np.concatenate(
                [evidence, self.coherence.pooled(elements)], axis=1))
        return (self.evidence.logit(evidence) if self.evidence
                else self.coherence.logit(elements))


def _logistic(z: np.ndarray) -> np.ndarray:
    """The two-way softmax's match probability from its logit difference, in fp64 (no
    overflow for any fp32 logit)."""
    return expit(np.asarray(z, np.float64))
