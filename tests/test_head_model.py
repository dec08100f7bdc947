"""The MS-DoAS head (msdoas.head.model): shapes, input order, separability, the distance
baseline, files."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from msdoas.head.model import HeadArch, MSDoASHead, load_head, save_head
from msdoas.modelio import ModelFileError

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


def test_head_files_round_trip_and_refuse_a_mismatch(tmp_path):
    head = MSDoASHead(HeadArch(feature_dim=D, hidden=8)).eval()
    save_head(tmp_path / "h.pt", head)
    loaded = load_head(tmp_path / "h.pt", expected=head.arch)
    x, h = torch.randn(3, D), torch.randn(3, T, D)
    torch.testing.assert_close(head(x, h), loaded(x, h))
    with pytest.raises(ModelFileError, match="config asks for"):
        load_head(tmp_path / "h.pt", expected=HeadArch(feature_dim=D, hidden=9))
    with pytest.raises(ModelFileError, match="not an msdoas-head/1 model file"):
        from msdoas.embedding.net import EmbeddingArch, VGG11Embedding, save_model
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


def test_the_distance_baseline_has_no_lstm_and_reads_only_the_evidence():
    from msdoas.head.inputs import evidence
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
