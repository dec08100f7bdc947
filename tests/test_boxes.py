"""Box geometry (msdoas.boxes): pairwise IoU of x, y, w, h boxes and the xywh <-> xyah forms
the Kalman filter tracks."""

from __future__ import annotations

import numpy as np
import pytest

from msdoas.boxes import iou, xyah_to_xywh, xywh_to_xyah


def _iou_by_hand(a, b) -> float:
    """IoU of two x, y, w, h boxes from their corner coordinates, one pair at a time."""
    ax0, ay0, ax1, ay1 = a[0], a[1], a[0] + a[2], a[1] + a[3]
    bx0, by0, bx1, by1 = b[0], b[1], b[0] + b[2], b[1] + b[3]
    inter = max(0.0, min(ax1, bx1) - max(ax0, bx0)) * max(0.0, min(ay1, by1) - max(ay0, by0))
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0


def _random_boxes(rng, n: int) -> np.ndarray:
    return np.c_[rng.uniform(-50, 200, (n, 2)), rng.uniform(1, 80, (n, 2))]


@pytest.mark.parametrize("a, b, want", [
    ((0, 0, 10, 10), (0, 0, 10, 10), 1.0),  # identical
    ((0, 0, 10, 10), (5, 0, 10, 10), 50 / 150),  # half shifted
    ((0, 0, 10, 10), (5, 5, 10, 10), 25 / 175),  # a quarter each way
    ((0, 0, 10, 10), (2, 2, 4, 4), 16 / 100),  # one inside the other
    ((0, 0, 10, 20), (0, 10, 10, 20), 100 / 300),  # vertical shift
    ((0, 0, 10, 10), (10, 0, 10, 10), 0.0),  # touching edges: no area in common
    ((0, 0, 10, 10), (30, 30, 5, 5), 0.0),  # apart
    ((-5, -5, 10, 10), (0, 0, 10, 10), 25 / 175),  # negative coordinates (past the image)
])
def test_iou_of_known_boxes(a, b, want):
    got = iou(np.array([a], float), np.array([b], float))
    assert got.shape == (1, 1)
    assert got[0, 0] == pytest.approx(want, abs=1e-12)
    assert iou(np.array([b], float), np.array([a], float))[0, 0] == pytest.approx(want,
                                                                                  abs=1e-12)


def test_iou_is_the_pairwise_matrix_symmetric_and_bounded():
    rng = np.random.default_rng(0)
    a, b = _random_boxes(rng, 7), _random_boxes(rng, 5)
    matrix = iou(a, b)
    assert matrix.shape == (7, 5) and matrix.dtype == np.float64
    for i in range(7):
        for j in range(5):
            assert matrix[i, j] == pytest.approx(_iou_by_hand(a[i], b[j]), abs=1e-12)
    np.testing.assert_allclose(iou(b, a), matrix.T, rtol=0, atol=1e-15)
    assert ((matrix >= 0) & (matrix <= 1)).all()
    assert (matrix > 0).any() and (matrix == 0).any()  # the draw has overlaps and misses
    np.testing.assert_allclose(np.diag(iou(a, a)), 1.0)


def test_iou_does_not_change_under_a_shift_or_a_common_scale():
    rng = np.random.default_rng(1)
    a, b = _random_boxes(rng, 6), _random_boxes(rng, 4)
    want = iou(a, b)
    shift = np.array([37.5, -12.25, 0, 0])
    np.testing.assert_allclose(iou(a + shift, b + shift), want, atol=1e-12)
    np.testing.assert_allclose(iou(a * 3.5, b * 3.5), want, atol=1e-12)


def test_iou_of_degenerate_boxes_is_zero_not_nan():
    point = np.array([[5.0, 5.0, 0.0, 0.0]])
    line = np.array([[0.0, 5.0, 10.0, 0.0]])  # zero height
    box = np.array([[0.0, 0.0, 10.0, 10.0]])
    with np.errstate(all="raise"):  # no 0/0 evaluated on the way
        for a, b in [(point, point), (line, line), (point, box), (line, box), (box, line)]:
            assert iou(a, b).tolist() == [[0.0]]


def test_iou_takes_single_boxes_lists_and_empty_sets():
    assert iou([0, 0, 10, 10], [[0, 0, 10, 10], [5, 0, 10, 10]]) == pytest.approx(
        np.array([[1.0, 1 / 3]]))
    integers = np.array([[0, 0, 3, 3]])  # integer boxes: no integer division
    assert iou(integers, np.array([[1, 1, 3, 3]]))[0, 0] == pytest.approx(4 / 14)
    assert iou(np.zeros((0, 4)), np.ones((3, 4))).shape == (0, 3)
    assert iou(np.ones((2, 4)), np.zeros((0, 4))).shape == (2, 0)


def test_xywh_to_xyah_gives_centre_aspect_and_height():
    boxes = np.array([[10.0, 20.0, 30.0, 60.0], [-4.0, 0.0, 8.0, 2.0]])
    np.testing.assert_allclose(xywh_to_xyah(boxes), [[25.0, 50.0, 0.5, 60.0],
                                                     [0.0, 1.0, 4.0, 2.0]])
    assert xywh_to_xyah([1, 2, 3, 4]).shape == (1, 4)  # one box, as a list
    assert xywh_to_xyah(np.zeros((0, 4))).shape == (0, 4)


def test_xyah_to_xywh_reads_the_first_four_state_entries_of_any_batch_shape():
    state = np.array([25.0, 50.0, 0.5, 60.0, 1.0, -2.0, 0.01, 3.0])  # + velocities
    np.testing.assert_allclose(xyah_to_xywh(state), [10.0, 20.0, 30.0, 60.0])
    batch = np.tile(state, (2, 3, 1))
    assert xyah_to_xywh(batch).shape == (2, 3, 4)
    np.testing.assert_allclose(xyah_to_xywh(batch)[1, 2], [10.0, 20.0, 30.0, 60.0])


def test_xywh_and_xyah_round_trip():
    rng = np.random.default_rng(2)
    boxes = _random_boxes(rng, 50)
    np.testing.assert_allclose(xyah_to_xywh(xywh_to_xyah(boxes)), boxes, rtol=1e-12,
                               atol=1e-12)
    states = np.c_[rng.uniform(-100, 900, (50, 2)), rng.uniform(0.2, 1.5, 50),
                   rng.uniform(10, 300, 50)]
    np.testing.assert_allclose(xywh_to_xyah(xyah_to_xywh(states)), states, rtol=1e-12,
                               atol=1e-12)
    # A zero-width box survives the trip too (aspect 0).
    thin = np.array([[3.0, 4.0, 0.0, 10.0]])
    np.testing.assert_allclose(xyah_to_xywh(xywh_to_xyah(thin)), thin)
