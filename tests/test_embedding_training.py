"""Embedding training (msdoas.embedding.training): the N2M loss, pair sampling, a short
training run and its determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from embedding_data import TINY
from msdoas.embedding.net import VGG11Embedding
from msdoas.embedding.training import (CropSet, TrainSettings, batch_hard_n2m_loss,
                                       fixed_val_pairs, n2m_loss, pair_scores, sample_pairs,
                                       step_loss, train_embedding)
from msdoas.errors import MsdoasError
from msdoas.modelio import use_bf16
from msdoas.roc import max_accuracy

@pytest.mark.parametrize("b, positive, negative", [
    ((1.0, 0.0), math.tanh(0.5) - 0.3, 0.7 - math.tanh(0.5)),  # d = 1
    ((0.1, 0.0), 0.0, 0.7 - math.tanh(0.005)),  # close: positives pay nothing
    ((3.0, 0.0), math.tanh(4.5) - 0.3, 0.0),  # far: negatives pay nothing
    ((0.0, 0.0), 0.0, 0.7),  # identical
])
def test_n2m_loss_hand_computed(b, positive, negative):
    a = torch.zeros(1, 2)
    b = torch.tensor([b])
    assert float(n2m_loss(a, b, torch.tensor([1]))) == pytest.approx(positive, abs=1e-6)
    assert float(n2m_loss(a, b, torch.tensor([0]))) == pytest.approx(negative, abs=1e-6)
    both = n2m_loss(torch.cat([a, a]), torch.cat([b, b]), torch.tensor([1, 0]))
    assert float(both) == pytest.approx((positive + negative) / 2, abs=1e-6)


def _batch_hard_by_hand(features: np.ndarray, identity: np.ndarray, m_pos: float = 0.3,
                        m_neg: float = 0.7) -> float:
    """The batch-hard N2M loss written out pair by pair."""
    n = len(features)
    dn = [[math.tanh(float(((features[i] - features[j]) ** 2).sum()) / 2) for j in range(n)]
          for i in range(n)]
    positives = [max(0.0, dn[i][j] - m_pos) for i in range(n) for j in range(n)
                 if i != j and identity[i] == identity[j]]
    negatives = [max(0.0, m_neg - min(dn[i][j] for j in range(n) if identity[j] != identity[i]))
                 for i in range(n)]
    return 0.5 * (sum(positives) / len(positives) + sum(negatives) / len(negatives))


def test_batch_hard_loss_pays_each_crops_closest_other_identity():
    # Identity 0 at x = 0 and 0.9, identity 1 at 1.2 and 3, identity 2 far away: crop 1's
    # closest other identity is crop 2 (0.3 away), crop 0's too (1.2), crop 3's is crop 1.
    features = np.array([[0.0, 0], [0.9, 0], [1.2, 0], [3.0, 0], [9.0, 0]], np.float32)
    identity = np.array([0, 0, 1, 1, 2])
    loss = batch_hard_n2m_loss(torch.tensor(features), torch.tensor(identity))
    assert float(loss) == pytest.approx(_batch_hard_by_hand(features, identity), abs=1e-6)
    # Only the closest negative counts: moving one that is nobody's closest changes nothing.
    farther = features.copy()
    farther[4, 0] = 20.0  # crop 4 is nobody's closest negative, and already past the margin
    assert float(batch_hard_n2m_loss(torch.tensor(farther), torch.tensor(identity))) == (
        pytest.approx(float(loss), abs=1e-7))


def test_batch_hard_loss_without_positive_pairs_is_the_negative_half():
    features = torch.tensor([[0.0, 0.0], [0.5, 0.0]])
    loss = batch_hard_n2m_loss(features, torch.tensor([0, 1]))
    assert float(loss) == pytest.approx(0.5 * (0.7 - math.tanh(0.125)), abs=1e-6)


def test_sampled_negatives_score_the_anchors_own_pairs():
    generator = torch.Generator().manual_seed(0)
    features = torch.randn(12, 5, generator=generator)
    identity = np.array([0, 1, 2, 3, 0, 1, 2, 3, 1, 2, 3, 0])
    a, p, n = features.chunk(3)
    paired = n2m_loss(torch.cat([a, a]), torch.cat([p, n]), torch.tensor([1] * 4 + [0] * 4))
    assert float(step_loss(features, identity, "sampled", 0.3, 0.7)) == pytest.approx(
        float(paired), abs=1e-7)
    hard = step_loss(features, identity, "batch_hard", 0.3, 0.7)
    assert float(hard) == pytest.approx(_batch_hard_by_hand(features.numpy(), identity),
                                        abs=1e-6)
    with pytest.raises(MsdoasError, match="embedding.negatives: 'hardest'"):
        step_loss(features, identity, "hardest", 0.3, 0.7)


def test_batch_hard_training_beats_chance(tiny_sets):
    train, val = tiny_sets
    settings = TrainSettings(**{**TINY.__dict__, "negatives": "batch_hard"})
    model, history = train_embedding(train, val, settings, seed=0, device=torch.device("cpu"),
                                     progress=False)
    assert history["train_loss"].iloc[-1] < history["train_loss"].iloc[0]
    assert history["val_accuracy"].max() > 0.7


def test_sample_pairs_respect_identity_and_frame_gap():
    rng = np.random.default_rng(0)
    identity = np.repeat(np.arange(6), 40)
    frame = np.tile(np.arange(1, 81, 2), 6)  # every other frame
    crops = CropSet(pixels=np.zeros((len(identity), 1), np.uint8), identity=identity,
                    frame=frame)
    anchor, positive, negative = sample_pairs(crops, 5000, 16, rng)
    assert (identity[anchor] == identity[positive]).all()
    assert (anchor != positive).all()
    assert (np.abs(frame[anchor] - frame[positive]) <= 16).all()
    assert np.abs(frame[anchor] - frame[positive]).max() == 16
    assert (identity[anchor] != identity[negative]).all()
    again = sample_pairs(crops, 5000, 16, np.random.default_rng(0))
    assert all((x == y).all() for x, y in zip((anchor, positive, negative), again))
    with pytest.raises(ValueError, match="no positive pairs"):
        sample_pairs(CropSet(crops.pixels[:2], np.array([0, 1]), np.array([1, 1])), 4, 16, rng)


def test_short_training_lowers_the_loss_and_beats_chance(tiny_sets, tiny_model):
    train, val = tiny_sets
    model, history = tiny_model
    assert list(history.columns) == ["epoch", "train_loss", "val_loss", "val_accuracy",
                                     "val_threshold", "seconds"]
    assert history["train_loss"].iloc[-1] < history["train_loss"].iloc[0]
    first, second, same = fixed_val_pairs(val, 400, 16, seed=0)
    # Scored as the training's model selection scores them (bf16 where native).
    bf16 = use_bf16(TINY.bf16, torch.device("cpu"))
    trained = pair_scores(model, val, (first, second), torch.device("cpu"), bf16=bf16)
    untrained = pair_scores(VGG11Embedding(TINY.arch), val, (first, second),
                            torch.device("cpu"))
    trained_accuracy, _ = max_accuracy(trained, same)
    assert trained_accuracy > 0.7
    assert trained_accuracy > max_accuracy(untrained, same)[0]
    assert trained_accuracy == pytest.approx(history["val_accuracy"].max())


def test_training_is_deterministic_under_a_seed(tiny_sets, tiny_model):
    train, val = tiny_sets
    settings = TrainSettings(**{**TINY.__dict__, "epochs": 1, "anchors_per_epoch": 96})
    runs = [train_embedding(train, val, settings, seed=3, device=torch.device("cpu"),
                            progress=False) for _ in range(2)]
    a, b = (r[0].state_dict() for r in runs)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert runs[0][1]["train_loss"].equals(runs[1][1]["train_loss"])
