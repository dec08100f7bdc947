"""The MS-DoAS head and the evaluation: shapes, input order, separability, metrics, training."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from msdoas.evaluation import best_of, counts_at, max_accuracy, roc_table, sweep
from msdoas.head import (FeatureBank, HeadArch, HeadInference, HeadSettings, MSDoASHead,
                         TrackletFeatures, load_head, save_head, score, train_head)
from msdoas.modelio import ModelFileError
from msdoas.tracklets import TrackletSettings, build_index, generate, to_table
from test_tracklets import make_world

D, T = 32, 6


@pytest.mark.parametrize("contrast", ["interaction", "concat"])
def test_shapes_and_pairwise_matrix(contrast):
    torch.manual_seed(0)
    head = MSDoASHead(HeadArch(feature_dim=D, hidden=16, contrast=contrast)).eval()
    detection, history = torch.randn(5, D), torch.randn(5, T, D)
    assert head(detection, history).shape == (5, 2)
    doas = head.doas(detection, history)
    assert doas.shape == (5,) and ((doas > 0) & (doas < 1)).all()
    agents = head.encode_agents(torch.randn(3, T, D))
    assert agents.shape == (3, 16)
    matrix = head.doas_matrix(torch.randn(4, D), agents)
    assert matrix.shape == (3, 4)
    dets = torch.randn(4, D)
    matrix = head.doas_matrix(dets, agents)
    for a in range(3):
        one = torch.softmax(head.contrast(dets, agents[a].expand(4, -1)), dim=1)[:, 1]
        torch.testing.assert_close(matrix[a], one)


@pytest.mark.parametrize("contrast", ["interaction", "concat"])
def test_inference_path_equals_the_heads_forward(contrast):
    """The tracker's HeadInference (split weights, NumPy, one torch.lstm call, padded
    batch) gives the module's own values; its bf16 LSTM stays within bf16 rounding."""
    torch.manual_seed(3)
    head = MSDoASHead(HeadArch(feature_dim=D, hidden=16, contrast=contrast)).eval()
    dets, histories = torch.randn(4, D), torch.randn(3, T, D)
    fast = HeadInference(head)
    projected = fast.project(histories.numpy().reshape(-1, D)).reshape(3, T, -1)
    agents = fast.encode(fast.history_entries(projected))  # 3 tracks, padded to 8
    with torch.no_grad():
        want_agents = head.encode_agents(histories).numpy()
        want = head.doas_matrix(dets, head.encode_agents(histories)).numpy()
    np.testing.assert_allclose(agents, want_agents, rtol=1e-5, atol=1e-6)
    p = fast.project(dets.numpy())
    np.testing.assert_allclose(fast.doas_matrix(p, agents), want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(fast.pair_doas(p[[2, 0]], agents[[1, 2]]),
                               want[[1, 2], [2, 0]], rtol=1e-5, atol=1e-6)
    rounded = HeadInference(head, bf16=True)
    entries = rounded.history_entries(projected)
    assert entries.dtype == np.int16  # bf16 bit patterns
    np.testing.assert_allclose(rounded.encode(entries), want_agents, atol=0.03)


def test_lstm_reads_x1_first():
    torch.manual_seed(1)
    head = MSDoASHead(HeadArch(feature_dim=D, hidden=8)).eval()
    history = torch.randn(2, T, D)
    encoded = head.encode_agents(history)
    cell = torch.nn.LSTMCell(8, 8)
    cell.weight_ih.data, cell.weight_hh.data = head.lstm.weight_ih_l0.data, head.lstm.weight_hh_l0.data
    cell.bias_ih.data, cell.bias_hh.data = head.lstm.bias_ih_l0.data, head.lstm.bias_hh_l0.data
    h = c = torch.zeros(2, 8)
    with torch.no_grad():
        for step in range(T):  # x1 (the most recent) is read first, xT last
            h, c = cell(head.project(history[:, step]), (h, c))
    torch.testing.assert_close(encoded, h)
    assert not torch.allclose(encoded, head.encode_agents(history.flip(1)))


def test_literal_concat_head_is_separable_and_the_default_is_not():
    torch.manual_seed(2)
    dets = torch.randn(12, D)
    histories = torch.randn(6, T, D)
    literal = MSDoASHead(HeadArch(feature_dim=D, hidden=16, contrast="concat")).eval()
    with torch.no_grad():
        matrix = literal.doas_matrix(dets, literal.encode_agents(histories)).numpy()
    # The literal head ranks the detections the same way for every agent...
    rankings = {tuple(np.argsort(row)) for row in matrix}
    assert len(rankings) == 1
    # ...because its logit is g(F(d)) + h(F(a)): differences between detections do not
    # depend on the agent.
    logit = np.log(matrix) - np.log1p(-matrix)
    np.testing.assert_allclose(logit[0] - logit[0, 0], logit[3] - logit[3, 0], atol=1e-4)
    default = MSDoASHead(HeadArch(feature_dim=D, hidden=16)).eval()
    with torch.no_grad():
        matrix = default.doas_matrix(dets, default.encode_agents(histories)).numpy()
    assert len({tuple(np.argsort(row)) for row in matrix}) > 1


# ------------------------------------------------------------------ metrics


def test_confusion_counts_hand_computed():
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.6, 0.3])
    labels = np.array([1, 0, 1, 1, 0, 0])
    tp, fp, tn, fn = counts_at(scores, labels, np.array([0.95, 0.75, 0.6, 0.0]))
    assert tp.tolist() == [0, 1, 3, 3] and fp.tolist() == [0, 1, 2, 3]
    assert tn.tolist() == [3, 2, 1, 0] and fn.tolist() == [3, 2, 0, 0]
    table = roc_table(scores, labels)
    at = table[table["grid"] & np.isclose(table["threshold"], 0.6)].iloc[0]
    assert (at["tp"], at["fp"], at["tn"], at["fn"]) == (3, 2, 1, 0)
    assert at["tpr"] == 1.0 and at["fpr"] == pytest.approx(2 / 3)
    assert at["ppv"] == pytest.approx(3 / 5) and at["f1"] == pytest.approx(2 * 3 / (6 + 2))
    assert at["accuracy"] == pytest.approx(4 / 6)
    # Every ROC point appears: one per distinct score, plus +inf.
    assert sorted(table.loc[~table["grid"], "threshold"].tolist())[:-1] == [0.3, 0.6, 0.7,
                                                                           0.8, 0.9]
    assert set(np.round(table.loc[table["grid"], "threshold"], 2)) == set(
        np.round(np.arange(0, 1.0001, 0.05), 2))


def test_metrics_match_reference_formulas_on_random_scores():
    rng = np.random.default_rng(0)
    labels = rng.random(400) < 0.5
    scores = np.round(np.clip(labels * 0.3 + rng.normal(0.4, 0.2, 400), 0, 1), 2)  # ties
    table = roc_table(scores, labels)
    for _, row in table[np.isfinite(table["threshold"])].iterrows():
        predicted = scores >= row["threshold"]
        tp = int((predicted & labels).sum())
        fp = int((predicted & ~labels).sum())
        assert (row["tp"], row["fp"]) == (tp, fp)
        assert row["accuracy"] == pytest.approx((tp + (~predicted & ~labels).sum()) / 400)
    # AUC is the Mann-Whitney statistic (ties count one half).
    pos, neg = scores[labels], scores[~labels]
    greater = (pos[:, None] > neg[None, :]).mean() + 0.5 * (pos[:, None] == neg[None, :]).mean()
    assert table["auc"].iloc[0] == pytest.approx(greater)
    accuracy, threshold = best_of(table, "accuracy")
    assert accuracy == pytest.approx(max_accuracy(scores, labels)[0])
    assert accuracy == pytest.approx(((scores >= threshold) == labels).mean())
    best = max(((scores >= t) == labels).mean() for t in np.unique(scores))
    assert accuracy == pytest.approx(best)
    s = sweep(scores, labels)
    assert s.tp[-1] == labels.sum() and s.fp[-1] == (~labels).sum()


# ------------------------------------------------------------------ training


def _synthetic_bank(seed: int = 0):
    """A crop world whose features are identity prototypes plus noise."""
    crops, identities = make_world(seed, sequences=6, people=20, min_len=30, max_len=60)
    rng = np.random.default_rng(seed)
    keys = crops["seq"] + ":" + crops["id"].astype(str)
    prototypes = {k: rng.normal(0, 1, D) for k in keys.unique()}
    feats = np.stack([prototypes[k] for k in keys]) + rng.normal(0, 0.6, (len(crops), D))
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
    settings = HeadSettings(hidden=16, contrast_hidden=16, epochs=5, batch_size=64, lr=0.05)
    head, history = train_head(bank, train, val, settings, seed=0, progress=False)
    assert history["train_loss"].iloc[-1] < history["train_loss"].iloc[0]
    accuracy, _ = max_accuracy(score(head, bank, test), test.label)
    assert accuracy > 0.8
    literal_settings = HeadSettings(**{**settings.__dict__, "contrast": "concat"})
    literal, _ = train_head(bank, train, val, literal_settings, seed=0, progress=False)
    literal_accuracy, _ = max_accuracy(score(literal, bank, test), test.label)
    assert literal_accuracy < 0.6 < accuracy


def test_head_files_round_trip_and_refuse_a_mismatch(tmp_path):
    head = MSDoASHead(HeadArch(feature_dim=D, hidden=8)).eval()
    save_head(tmp_path / "h.pt", head)
    loaded = load_head(tmp_path / "h.pt", expected=head.arch)
    x, h = torch.randn(3, D), torch.randn(3, T, D)
    torch.testing.assert_close(head(x, h), loaded(x, h))
    with pytest.raises(ModelFileError, match="config asks for"):
        load_head(tmp_path / "h.pt", expected=HeadArch(feature_dim=D, hidden=9))
    with pytest.raises(ModelFileError, match="not an msdoas-head/1 model file"):
        from msdoas.embedding import EmbeddingArch, VGG11Embedding, save_model
        save_model(tmp_path / "e.pt", VGG11Embedding(EmbeddingArch(0.0625, 16, True)))
        load_head(tmp_path / "e.pt")
    # A file whose weights do not fit the architecture it declares (a wrong width).
    payload = torch.load(tmp_path / "h.pt", weights_only=True)
    payload["arch"]["hidden"] = 16
    torch.save(payload, tmp_path / "tampered.pt")
    with pytest.raises(ModelFileError, match=r"(?s)tampered.pt: weights do not fit .*hidden=16"
                                             r".*size mismatch for project.weight"):
        load_head(tmp_path / "tampered.pt")
    (tmp_path / "truncated.pt").write_bytes((tmp_path / "h.pt").read_bytes()[:200])
    with pytest.raises(ModelFileError, match="truncated.pt"):
        load_head(tmp_path / "truncated.pt")


def test_feature_bank_resolves_rows_per_sequence():
    bank = FeatureBank({"B": np.ones((2, 3), np.float32), "A": np.zeros((4, 3), np.float32)})
    table = pd.DataFrame({"label": [1], "seq": [np.array(["B", "A"])],
                          "crop_index": [np.array([1, 3])]})
    data = bank.resolve(table)
    assert data.rows.tolist() == [[5, 3]]
    x0, history = bank.gather(data.rows)
    assert x0.tolist() == [[1, 1, 1]] and history.tolist() == [[[0, 0, 0]]]


@pytest.mark.parametrize("contrast", ["interaction", "concat"])
def test_score_projects_each_feature_once_and_matches_the_forward(contrast):
    torch.manual_seed(4)
    head = MSDoASHead(HeadArch(feature_dim=D, hidden=8, contrast=contrast)).eval()
    rng = np.random.default_rng(4)
    bank = FeatureBank({"A": rng.normal(size=(30, D)).astype(np.float32),
                        "B": rng.normal(size=(20, D)).astype(np.float32)})
    rows = rng.integers(0, 50, size=(37, T + 1))  # repeats, as real tracklet sets have
    data = TrackletFeatures(rows=rows, label=rng.integers(0, 2, 37))
    got = score(head, bank, data, batch=8)  # several batches
    with torch.no_grad():
        detection, history = bank.gather(rows)
        want = head.doas(detection, history).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert score(head, bank, TrackletFeatures(rows=rows[:0], label=data.label[:0])).shape == (0,)
