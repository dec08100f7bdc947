"""The single-shot DoAS (msdoas.doas)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msdoas.doas import single_shot_doas, single_shot_doas_matrix

def test_single_shot_doas():
    a = np.zeros((3, 4), np.float32)
    b = np.array([[0, 0, 0, 0], [1, 0, 0, 0], [2, 0, 0, 0]], np.float32)
    s = single_shot_doas(a, b)
    assert s[0] == pytest.approx(1.0)
    assert s[1] == pytest.approx(1 - math.tanh(0.5))
    assert s[0] > s[1] > s[2] > 0
    # The all-pairs form by one matrix product agrees with the broadcast definition.
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(5, 16)) / 4, rng.normal(size=(7, 16)) / 4
    np.testing.assert_allclose(single_shot_doas_matrix(x, y),
                               single_shot_doas(x[:, None], y[None]), atol=1e-5)
