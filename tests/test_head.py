"""The MS-DoAS head (msdoas.head): shapes, input order, separability, training, files and
batched scoring."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from msdoas.roc import max_accuracy
from msdoas.features import FeatureBank, TrackletFeatures
from msdoas.head import (HeadArch, HeadSettings, MSDoASHead, load_head, save_head, score,
                         train_head)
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


# ------------------------------------------------------------------ training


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
    assert settings.contrast == "coherence" and settings.optimizer == "adam"  # the defaults
    paper = {"optimizer": "adagrad", "lr": 0.05, "weight_decay": 0.0005}  # Algorithm 1's
    for contrast, optimiser in (("coherence", {}), ("evidence", {}), ("coherence", paper),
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


@pytest.mark.parametrize("contrast",
                         ["coherence", "evidence", "interaction", "concat", "distances"])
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


def test_evidence_is_the_sorted_single_shot_distances_then_the_latest_three():
    from msdoas.doas import evidence_from_squared, single_shot_doas
    from msdoas.head import evidence
    rng = np.random.default_rng(9)
    x0 = rng.normal(size=(2, D)).astype(np.float32) / 4
    history = rng.normal(size=(2, T, D)).astype(np.float32) / 4
    got = evidence(torch.from_numpy(x0), torch.from_numpy(history)).numpy()
    distance = 1 - single_shot_doas(x0[:, None], history)  # (2, T): tanh(||x0 - xi||^2 / 2)
    assert got.shape == (2, T + 3)
    np.testing.assert_allclose(got[:, :T], np.sort(distance, axis=1), rtol=1e-5)
    np.testing.assert_allclose(got[:, T:], distance[:, :3], rtol=1e-5)
    squared = np.square(history - x0[:, None]).sum(-1)
    np.testing.assert_allclose(evidence_from_squared(squared), got, rtol=1e-5, atol=1e-6)


def test_coherence_elements_are_each_distance_to_x0_and_to_the_rest_of_the_history():
    """Per element x_i: tanh(||x0 - xi||^2 / 2), the mean and the least tanh(||xi - xj||^2
    / 2) over j != i, and i / T; the tracker's NumPy path (from squared distances) agrees."""
    from msdoas.doas import coherence_from_squared, history_coherence_from_squared
    from msdoas.head import coherence_elements
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=(2, D)).astype(np.float32) / 4
    history = rng.normal(size=(2, T, D)).astype(np.float32) / 4
    history[1, 2] = history[1, 5]  # two identical elements: each one's least distance is 0
    got = coherence_elements(torch.from_numpy(x0), torch.from_numpy(history)).numpy()
    assert got.shape == (2, T, 4)
    for b in range(2):
        for i in range(T):
            to_others = [np.tanh(np.square(history[b, i] - history[b, j]).sum() / 2)
                         for j in range(T) if j != i]
            want = [np.tanh(np.square(x0[b] - history[b, i]).sum() / 2), np.mean(to_others),
                    np.min(to_others), i / T]
            np.testing.assert_allclose(got[b, i], want, rtol=1e-4, atol=1e-5)
    assert got[1, 2, 2] < 1e-5 and got[1, 5, 2] < 1e-5
    within = np.square(history[:, :, None] - history[:, None]).sum(-1)
    squared = np.square(history - x0[:, None]).sum(-1)
    mirrored = coherence_from_squared(squared, history_coherence_from_squared(within))
    np.testing.assert_allclose(mirrored, got, rtol=1e-4, atol=1e-5)


def test_the_coherence_branch_tells_the_agent_from_its_intruders():
    """Two histories whose sorted distances to x0 are the same: x0 matches 4 of 15
    elements. In the first those 4 are the agent (they agree with each other and with the
    rest); in the second they are intruders that agree with nothing else. Only the
    coherence elements differ, so only a coherence head can tell the two apart."""
    from msdoas.head import coherence_elements, evidence
    rng = np.random.default_rng(5)
    agent, other = rng.normal(size=(2, D)).astype(np.float32)
    x0 = agent + 0.05 * rng.normal(size=D).astype(np.float32)
    strangers = rng.normal(size=(11, D)).astype(np.float32)
    near = agent + 0.05 * rng.normal(size=(4, D)).astype(np.float32)
    # History A: the 4 near x0 plus 11 strangers who each differ. History B: the same
    # 4 near x0 as intruders and 11 crops of one other person (the mode, the agent).
    a = np.concatenate([near, strangers])
    b = np.concatenate([near, other + 0.05 * rng.normal(size=(11, D)).astype(np.float32)])
    a, b = (torch.from_numpy(np.roll(h, 3, axis=0))[None] for h in (a, b))
    x = torch.from_numpy(x0)[None]
    torch.testing.assert_close(evidence(x, a), evidence(x, b))
    ea, eb = coherence_elements(x, a), coherence_elements(x, b)
    # The 11 of B agree with each other; A's strangers do not.
    assert eb[0, :, 1].median() < ea[0, :, 1].median()


def test_the_distance_baseline_has_no_lstm_and_reads_only_the_evidence():
    from msdoas.head import evidence
    torch.manual_seed(1)
    head = MSDoASHead(HeadArch(feature_dim=D, hidden=8, contrast="distances", memory=T,
                               evidence_hidden=5)).eval()
    assert not hasattr(head, "lstm") and not hasattr(head, "project")
    x0, history = torch.randn(3, D), torch.randn(3, T, D)
    with torch.no_grad():
        want = torch.softmax(head.evidence_fc(evidence(x0, history)), dim=1)[:, 1]
        np.testing.assert_allclose(head.doas(x0, history).numpy(), want.numpy(), rtol=1e-6)
        # Permuting x4..xT changes nothing (sorted), permuting x1..x3 does (in order).
        later = torch.cat([history[:, :3], history[:, 3:].flip(1)], dim=1)
        np.testing.assert_allclose(head.doas(x0, later).numpy(), want.numpy(), rtol=1e-6)
    with pytest.raises(ValueError, match="needs the evidence"):
        head.contrast_projected(None, None, None)
