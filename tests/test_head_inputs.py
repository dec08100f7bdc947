"""The head's parameter-free inputs (msdoas.head.inputs): the evidence and the coherence
elements, against their definitions and the tracker's NumPy mirror."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from msdoas.features import FeatureBank
from msdoas.head.inputs import (COHERENCE_FEATURES, all_head_inputs, coherence_elements,
                                evidence, head_inputs)
from msdoas.head.model import HeadArch

D, T = 32, 6


def test_evidence_is_the_sorted_single_shot_distances_then_the_latest_three():
    from msdoas.doas import evidence_from_squared, single_shot_doas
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


@pytest.mark.parametrize("contrast", ["coherence", "evidence", "interaction", "distances"])
def test_head_inputs_are_what_the_contrast_reads_and_batches_change_nothing(contrast):
    """The evidence for the evidence contrasts, the coherence elements for the coherence one
    (its Gram-matrix distances equal the direct ones), None where the contrast reads none;
    all_head_inputs in batches gives what one call gives, and its empty case has the shapes."""
    rng = np.random.default_rng(7)
    feats = rng.normal(size=(40, D))
    bank = FeatureBank({"A": (feats / np.linalg.norm(feats, axis=1, keepdims=True)
                              ).astype(np.float32)})
    rows = rng.integers(0, 40, size=(23, T + 1))
    arch = HeadArch(feature_dim=D, contrast=contrast, memory=T)
    detection, history = bank.gather(rows)
    found, elements = head_inputs(arch, detection, history)
    if arch.uses_evidence:
        torch.testing.assert_close(found, evidence(detection, history), rtol=1e-4, atol=1e-5)
    else:
        assert found is None
    if arch.uses_coherence:
        torch.testing.assert_close(elements, coherence_elements(detection, history))
    else:
        assert elements is None
    batched = all_head_inputs(arch, bank, rows, batch=5)
    for got, want in zip(batched, (found, elements)):
        assert (got is None) == (want is None)
        if want is not None:
            torch.testing.assert_close(got, want)
    empty = all_head_inputs(arch, bank, rows[:0])
    assert [None if x is None else tuple(x.shape) for x in empty] == [
        (0, arch.evidence_width) if arch.uses_evidence else None,
        (0, T, COHERENCE_FEATURES) if arch.uses_coherence else None]
