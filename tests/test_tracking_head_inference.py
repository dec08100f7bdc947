"""The MS-DoAS head at tracking time (msdoas.tracking.head_inference): split weights, NumPy
maths and one torch.lstm call give the head module's own values."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from msdoas.head.model import HeadArch, MSDoASHead
from msdoas.tracking.head_inference import HeadInference

D, T = 32, 6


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


def test_encode_pads_the_batch_and_returns_only_the_tracks_asked():
    torch.manual_seed(5)
    head = MSDoASHead(HeadArch(feature_dim=D, hidden=8)).eval()
    fast = HeadInference(head)
    histories = torch.randn(11, T, D)
    projected = fast.project(histories.numpy().reshape(-1, D)).reshape(11, T, -1)
    agents = fast.encode(fast.history_entries(projected))  # 11 tracks, padded to 16
    assert agents.shape == (11, 8) and agents.dtype == np.float32
    with torch.no_grad():
        want = head.encode_agents(histories).numpy()
    np.testing.assert_allclose(agents, want, rtol=1e-5, atol=1e-6)
    # A track's F(a) does not depend on the others in its batch (nor on the padding).
    np.testing.assert_allclose(fast.encode(projected[3:4]), agents[3:4], rtol=1e-5, atol=1e-6)
    assert fast.history_entries(projected) is projected  # fp32: stored as projected


def _perturb_evidence_branch(head: MSDoASHead) -> None:
    """The evidence head starts with a silent LSTM branch (zero last layer): give it
    weights, so a test sees both branches."""
    with torch.no_grad():
        torch.nn.init.normal_(head.fc[2].weight, std=0.5)
        torch.nn.init.normal_(head.fc[2].bias, std=0.5)


def test_the_evidence_contrast_equals_the_heads_forward_on_each_pair():
    """With the evidence contrast, HeadInference adds the evidence branch computed from
    squared distances (doas.evidence_from_squared, as the tracker has them) to the
    interaction branch, and gives the module's own MS-DoAS of each (detection, history)."""
    from msdoas.doas import evidence_from_squared
    torch.manual_seed(7)
    head = MSDoASHead(HeadArch(feature_dim=D, hidden=16, contrast="evidence", memory=T,
                               evidence_hidden=8)).eval()
    _perturb_evidence_branch(head)
    # Unit-length features, as the embedding's: distances in [0, 4], evidence not saturated.
    dets = torch.nn.functional.normalize(torch.randn(4, D), dim=1)
    histories = torch.nn.functional.normalize(torch.randn(3, T, D), dim=2)
    histories[1] = dets[2] + 0.05 * histories[1]  # a track that looks like detection 2
    fast = HeadInference(head)
    projected = fast.project(histories.numpy().reshape(-1, D)).reshape(3, T, -1)
    agents = fast.encode(fast.history_entries(projected))
    p = fast.project(dets.numpy())
    squared = np.square(histories.numpy()[:, None] - dets.numpy()[None, :, None]).sum(-1)
    found = evidence_from_squared(squared.reshape(12, T)).reshape(3, 4, -1)
    got = fast.doas_matrix(p, agents, found)
    with torch.no_grad():
        want = np.array([[float(head.doas(dets[n:n + 1], histories[a:a + 1])[0])
                          for n in range(4)] for a in range(3)])
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert got[1, 2] > np.delete(got[1], 2).max()  # the look-alike track is the best match
    with pytest.raises(ValueError, match="needs each pair's evidence"):
        fast.pair_doas(p[:1], agents[:1])


def test_the_coherence_contrast_equals_the_heads_forward_on_each_pair():
    """HeadInference adds the coherence branch, computed from squared distances as the
    tracker keeps them, and gives the module's own MS-DoAS of each (detection, history)."""
    from msdoas.doas import (coherence_from_squared, evidence_from_squared,
                             history_coherence_from_squared)
    torch.manual_seed(8)
    head = MSDoASHead(HeadArch(feature_dim=D, hidden=16, contrast="coherence", memory=T,
                               evidence_hidden=8, coherence_hidden=6)).eval()
    _perturb_evidence_branch(head)
    dets = torch.nn.functional.normalize(torch.randn(4, D), dim=1)
    histories = torch.nn.functional.normalize(torch.randn(3, T, D), dim=2)
    histories[1] = dets[2] + 0.05 * histories[1]
    fast = HeadInference(head)
    projected = fast.project(histories.numpy().reshape(-1, D)).reshape(3, T, -1)
    agents = fast.encode(fast.history_entries(projected))
    p = fast.project(dets.numpy())
    h = histories.numpy()
    squared = np.square(h[:, None] - dets.numpy()[None, :, None]).sum(-1)  # (3, 4, T)
    coherence = history_coherence_from_squared(np.square(h[:, :, None] - h[:, None]).sum(-1))
    found = evidence_from_squared(squared.reshape(12, T)).reshape(3, 4, -1)
    elements = coherence_from_squared(squared.reshape(12, T),
                                      np.repeat(coherence, 4, axis=0)).reshape(3, 4, T, 4)
    got = fast.doas_matrix(p, agents, found, elements)
    with torch.no_grad():
        want = np.array([[float(head.doas(dets[n:n + 1], histories[a:a + 1])[0])
                          for n in range(4)] for a in range(3)])
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="needs each pair's coherence elements"):
        fast.pair_doas(p[:1], agents[:1], found[0, :1])


def test_a_head_without_lstm_scores_its_distance_branches_alone():
    """The default ``distance_sets`` head keeps no projections and no F(a): its tracking
    DoAS is the module's own from the evidence and coherence elements alone."""
    from msdoas.doas import (coherence_from_squared, evidence_from_squared,
                             history_coherence_from_squared)
    torch.manual_seed(9)
    head = MSDoASHead(HeadArch(feature_dim=D, contrast="distance_sets", memory=T,
                               evidence_hidden=8, coherence_hidden=6)).eval()
    dets = torch.nn.functional.normalize(torch.randn(4, D), dim=1)
    histories = torch.nn.functional.normalize(torch.randn(3, T, D), dim=2)
    histories[1] = dets[2] + 0.05 * histories[1]
    fast = HeadInference(head, bf16=True)
    assert fast.project(dets.numpy()).shape == (4, 0)
    agents = fast.encode(np.zeros((3, T, 0), np.float32))
    assert agents.shape == (3, 0)
    h = histories.numpy()
    squared = np.square(h[:, None] - dets.numpy()[None, :, None]).sum(-1)
    coherence = history_coherence_from_squared(np.square(h[:, :, None] - h[:, None]).sum(-1))
    found = evidence_from_squared(squared.reshape(12, T)).reshape(3, 4, -1)
    elements = coherence_from_squared(squared.reshape(12, T),
                                      np.repeat(coherence, 4, axis=0)).reshape(3, 4, T, 4)
    got = fast.doas_matrix(fast.project(dets.numpy()), agents, found, elements)
    with torch.no_grad():
        want = np.array([[float(head.doas(dets[n:n + 1], histories[a:a + 1])[0])
                          for n in range(4)] for a in range(3)])
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("contrast", ["distance_sets", "interaction", "concat"])
def test_the_weights_file_gives_the_heads_doas(tmp_path, contrast):
    """``results/heads/<head>.npz`` (rule head_weights) holds what HeadInference reads: a
    tracker built from the file scores every pair as one built from the module."""
    from msdoas.tracking.head_inference import (head_weights, load_head_weights,
                                                save_head_weights)
    torch.manual_seed(11)
    head = MSDoASHead(HeadArch(feature_dim=D, hidden=8, contrast=contrast, memory=T,
                               evidence_hidden=8, coherence_hidden=6)).eval()
    save_head_weights(tmp_path / "h.npz", head_weights(head))
    loaded = load_head_weights(tmp_path / "h.npz")
    assert loaded.arch == head.arch
    from_file, from_module = HeadInference(loaded), HeadInference(head)
    rng = np.random.default_rng(2)
    dets = rng.normal(size=(4, D)).astype(np.float32) / 4
    histories = rng.normal(size=(3, T, D)).astype(np.float32) / 4
    got, want = ([fast.encode(fast.history_entries(
        fast.project(histories.reshape(-1, D)).reshape(3, T, -1))), fast.project(dets)]
        for fast in (from_file, from_module))
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)
    found = rng.random((3, 4, head.arch.evidence_width)).astype(np.float32)
    elements = rng.random((3, 4, T, 4)).astype(np.float32)
    extra = {"distance_sets": (found, elements), "interaction": (), "concat": ()}[contrast]
    np.testing.assert_array_equal(from_file.doas_matrix(got[1], got[0], *extra),
                                  from_module.doas_matrix(want[1], want[0], *extra))


def test_a_head_without_an_lstm_tracks_without_importing_torch(tmp_path):
    """The point of the weights file: the default head's track jobs skip torch's import
    (over a second per job)."""
    import subprocess
    import sys

    from msdoas.tracking.head_inference import head_weights, save_head_weights
    torch.manual_seed(12)
    head = MSDoASHead(HeadArch(feature_dim=D, contrast="distance_sets", memory=3,
                               evidence_hidden=4, coherence_hidden=4)).eval()
    save_head_weights(tmp_path / "h.npz", head_weights(head))
    script = f"""
import sys
import numpy as np
from pathlib import Path
from msdoas.tracking.run import load_tracking_head
from msdoas.tracking.settings import TrackerSettings
from msdoas.tracking.tracker import Tracker
tracker = Tracker(TrackerSettings(min_hits=1, memory=3), "msdoas",
                  load_tracking_head(Path({str(tmp_path / "h.npz")!r})))
rng = np.random.default_rng(0)
boxes = np.array([[10.0, 10, 20, 50], [100.0, 10, 20, 50]])
for frame in range(6):
    out = tracker.update(boxes + frame, np.full(2, 0.9), rng.normal(size=(2, {D})))
assert len(out) == 2, out
assert "torch" not in sys.modules, "torch was imported"
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_a_bad_weights_file_names_the_file_and_the_fix(tmp_path):
    from msdoas.errors import MsdoasError
    from msdoas.tracking.head_inference import (head_weights, load_head_weights,
                                                save_head_weights)
    head = MSDoASHead(HeadArch(feature_dim=D, contrast="distance_sets", memory=T)).eval()
    good = tmp_path / "TR5.npz"
    save_head_weights(good, head_weights(head))
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:200])
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, weights=np.zeros(3))
    for path, says in ((tmp_path / "missing.npz", "not found"),
                       (truncated, "unreadable"), (foreign, "unreadable")):
        with pytest.raises(MsdoasError, match="rebuild it: snakemake") as error:
            load_head_weights(path)
        assert str(path) in str(error.value) and says in str(error.value)
