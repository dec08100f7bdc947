"""Head training and scoring (msdoas.head.training): a small training beats chance where the
literal head cannot, and batched scoring equals the forward."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from msdoas.features import FeatureBank, TrackletFeatures
from msdoas.head.model import HeadArch, MSDoASHead
from msdoas.head.training import HeadSettings, score, train_head
from msdoas.roc import max_accuracy
from msdoas.tracklets import TrackletSettings, build_index, generate, to_table
from test_tracklets import make_world

D, T = 32, 6


def _synthetic_bank(seed: int = 0):
    """A crop world whose features are identity prototypes plus noise."""
    crops, identities = make_world(seed, sequences=6, people=20, min_len=30, max_len=60)
    rng = np.random.default_rng(seed)
    keys = crops["seq"] + ":" + crops["id"].astype(str)
    prototypes = {k: rng.normal(0, 1, D) for k in keys.unique()}
    feats = np.stack([prototypes[k] for k in keys]) + rng.normal(0, 0.6, (len(crops), D))
    feats /= np.linalg.norm(feats, axis=1, keepdims=True)  # unit length, as the embedding's
    per_seq = {seq: feats[(crops["seq"] == seq).to_numpy()].astype(np.float32)
               for seq in sorted(crops["seq"].unique())}
    return crops, identities, FeatureBank(per_seq)


def _set(crops, identities, split, formulation, size, seed):
    settings = TrackletSettings(T=T, F=4, S=2, N=2,
                                sizes=(("test", size), ("train", size), ("val", size)))
    index = build_index(crops, identities, split)
    arrays = generate(index, formulation, size, settings, np.random.default_rng(seed))
    return to_table(index, arrays).to_pandas()


def test_a_small_training_beats_chance_and_the_literal_head_does_not():
    crops, identities, bank = _synthetic_bank()
    train = bank.resolve(_set(crops, identities, "train", 4, 3000, 1))
    val = bank.resolve(_set(crops, identities, "val", 4, 600, 2))
    test = bank.resolve(_set(crops, identities, "test", 4, 1000, 3))
    settings = HeadSettings(hidden=16, contrast_hidden=16, epochs=5, batch_size=64, lr=0.005)
    assert settings.contrast == "distance_sets" and settings.optimizer == "adam"  # defaults
    paper = {"optimizer": "adagrad", "lr": 0.05, "weight_decay": 0.0005}  # Algorithm 1's
    for contrast, optimiser in (("distance_sets", {}), ("coherence", {}), ("evidence", {}),
                                ("coherence", paper),
                                ("interaction", paper)):
        trained = HeadSettings(**{**settings.__dict__, "contrast": contrast, **optimiser})
        head, history = train_head(bank, train, val, trained, seed=0, progress=False)
        assert history["train_loss"].iloc[-1] < history["train_loss"].iloc[0]
        accuracy, _ = max_accuracy(score(head, bank, test), test.label)
        assert accuracy > 0.8, (contrast, optimiser)
    literal_settings = HeadSettings(**{**settings.__dict__, "contrast": "concat"})
    literal, _ = train_head(bank, train, val, literal_settings, seed=0, progress=False)
    literal_accuracy, _ = max_accuracy(score(literal, bank, test), test.label)
    assert literal_accuracy < 0.6 < accuracy


BRANCHES = {"evidence": "evidence_fc", "coherence": "coherence_fc"}  # the default's


def test_every_branch_of_the_trained_default_head_moves_its_doas():
    """No dead parameters: zeroing the last layer of any one branch of a briefly trained
    default head moves the DoAS of intruder tracklets (formulation V), and the default has
    no other branch (no LSTM, no interaction layer)."""
    crops, identities, bank = _synthetic_bank(1)
    train = bank.resolve(_set(crops, identities, "train", 5, 2000, 1))
    val = bank.resolve(_set(crops, identities, "val", 5, 400, 2))
    test = bank.resolve(_set(crops, identities, "test", 5, 600, 3))
    head, _ = train_head(bank, train, val, HeadSettings(epochs=2, batch_size=64), seed=0,
                         progress=False)
    assert not hasattr(head, "lstm") and not hasattr(head, "fc")
    full = score(head, bank, test)
    for branch, layer in BRANCHES.items():
        silenced = copy.deepcopy(head)
        with torch.no_grad():
            last = getattr(silenced, layer)[-1]
            last.weight.zero_()
            last.bias.zero_()
        moved = np.abs(score(silenced, bank, test) - full).mean()
        assert moved > 0.02, f"the {branch} branch moves the DoAS by only {moved:.4f}"


@pytest.mark.parametrize("contrast",
                         ["distance_sets", "coherence", "evidence", "interaction", "concat",
                          "distances"])
def test_score_projects_each_feature_once_and_matches_the_forward(contrast):
    torch.manual_seed(4)
    head = MSDoASHead(HeadArch(feature_dim=D, hidden=8, contrast=contrast, memory=T)).eval()
    if contrast in ("evidence", "coherence"):
        with torch.no_grad():  # its LSTM branch starts silent: give it weights
            torch.nn.init.normal_(head.fc[2].weight)
    rng = np.random.default_rng(4)
    unit = lambda n: (lambda x: x / np.linalg.norm(x, axis=1, keepdims=True))(  # noqa: E731
        rng.normal(size=(n, D))).astype(np.float32)
    bank = FeatureBank({"A": unit(30), "B": unit(20)})
    rows = rng.integers(0, 50, size=(37, T + 1))  # repeats, as real tracklet sets have
    data = TrackletFeatures(rows=rows, label=rng.integers(0, 2, 37))
    got = score(head, bank, data, batch=8)  # several batches
    with torch.no_grad():
        detection, history = bank.gather(rows)
        want = head.doas(detection, history).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert score(head, bank, TrackletFeatures(rows=rows[:0], label=data.label[:0])).shape == (0,)
