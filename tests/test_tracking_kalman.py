"""The constant-velocity Kalman filter and its gate (msdoas.tracking.kalman): motion
followed, aspects learnt, the textbook gating distance, batched steps."""

from __future__ import annotations

import numpy as np
import pytest

from msdoas.tracking.kalman import CHI2_95_4DOF, KalmanFilter


def test_kalman_follows_constant_velocity():
    kf = KalmanFilter()
    box = np.array([100.0, 200.0, 0.4, 80.0])
    mean, cov = kf.initiate(box)
    for step in range(1, 15):
        mean, cov = kf.predict(mean, cov)
        mean, cov = kf.update(mean, cov, box + np.array([3.0 * step, -1.0 * step, 0, 0]))
    predicted, _ = kf.predict(mean, cov)
    np.testing.assert_allclose(predicted[:2], box[:2] + [3.0 * 15, -15.0], atol=0.5)
    np.testing.assert_allclose(predicted[4:6], [3.0, -1.0], atol=0.1)


def test_a_track_born_on_a_wrong_aspect_takes_its_persons_aspect_and_keeps_it_in_the_gate():
    """A track born on a merged box (aspect 0.65) whose person measures 0.32 from then on:
    its aspect moves more than halfway to the person's within three boxes (the first box
    weighs as one measurement), and every box stays inside the gate."""
    kf = KalmanFilter()
    person = np.array([300.0, 200.0, 0.32, 270.0])
    mean, cov = kf.initiate(np.array([300.0, 200.0, 0.65, 270.0]))
    for step in range(6):
        mean, cov = kf.predict(mean, cov)
        projected = kf.projected_cov(mean[None], cov[None])
        distance = kf.gating_pairs(mean[None], projected, person[None], np.array([0]),
                                   np.array([0]))[0]
        assert distance <= CHI2_95_4DOF, (step, distance)
        mean, cov = kf.update(mean, cov, person)
        if step >= 2:
            assert mean[2] < (0.65 + 0.32) / 2, (step, mean[2])


def test_gating_distances_match_the_textbook_mahalanobis_distance():
    kf = KalmanFilter()
    rng = np.random.default_rng(0)
    means, covs = zip(*[kf.predict(*kf.initiate(np.array([x, 50.0, 0.5, h])))
                        for x, h in [(10, 40), (80, 90), (200, 60)]])
    means, covs = np.stack(means), np.stack(covs)
    boxes = np.c_[rng.uniform(0, 220, 5), rng.uniform(30, 70, 5), np.full(5, 0.5),
                  rng.uniform(40, 90, 5)]
    rows, cols = np.divmod(np.arange(15), 5)
    pairs = kf.gating_pairs(means, kf.projected_cov(means, covs), boxes, rows, cols)
    matrix = pairs.reshape(3, 5)
    for a in range(3):
        projected, s = kf.project(means[a], covs[a])
        for n in range(5):
            d = boxes[n] - projected
            assert matrix[a, n] == pytest.approx(d @ np.linalg.inv(s) @ d, rel=1e-6)


def test_batched_kalman_steps_equal_one_track_at_a_time():
    kf = KalmanFilter()
    rng = np.random.default_rng(3)
    states = [kf.initiate(np.array([rng.uniform(0, 500), rng.uniform(0, 300), 0.4,
                                    rng.uniform(50, 200)])) for _ in range(4)]
    means, covs = (np.stack(x) for x in zip(*states))
    measurements = means[:, :4] + rng.normal(0, 2, (4, 4)) * [1, 1, 0.01, 1]
    batch_pred = kf.predict(means, covs)
    batch_upd = kf.update(*batch_pred, measurements)
    for k, (mean, cov) in enumerate(states):
        pred = kf.predict(mean, cov)
        upd = kf.update(*pred, measurements[k])
        np.testing.assert_allclose(batch_pred[0][k], pred[0])
        np.testing.assert_allclose(batch_upd[0][k], upd[0], rtol=1e-10)
        np.testing.assert_allclose(batch_upd[1][k], upd[1], rtol=1e-10, atol=1e-12)
        # The textbook gain P H^T S^-1, written out.
        projected, s = kf.project(*pred)
        gain = pred[1][:, :4] @ np.linalg.inv(s)
        np.testing.assert_allclose(upd[0], pred[0] + gain @ (measurements[k] - projected),
                                   rtol=1e-8)
