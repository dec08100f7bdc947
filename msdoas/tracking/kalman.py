"""The constant-velocity Kalman filter of SORT and ByteTrack, batched over tracks.

State (cx, cy, a, h) and their velocities; noise scales with the box height. The gate is
the chi-square 95% quantile of the squared Mahalanobis distance (4 degrees of freedom).
"""

from __future__ import annotations

import numpy as np

CHI2_95_4DOF = 9.4877
#: standard deviation of a measured box's aspect ratio w / h (DeepSORT's)
STD_ASPECT_MEASUREMENT = 1e-1
DIAGONAL_8, DIAGONAL_4 = np.arange(8), np.arange(4)  # covariance diagonal indices


class KalmanFilter:
    """Constant-velocity filter on (cx, cy, a, h) and their velocities (as in SORT/ByteTrack).

    Noise scales with the box height, so small and large people are treated alike. Every
    step takes A tracks at once ((A, 8) means, (A, 8, 8) covariances), or one track.
    """

    std_position = 1.0 / 20
    std_velocity = 1.0 / 160

    def __init__(self) -> None:
        self.motion = np.eye(8)
        self.motion[:4, 4:] = np.eye(4)
        p, v = self.std_position, self.std_velocity
        # Noise standard deviations as scale * h + floor, per state (or box) entry: one
        # product and one sum for all tracks, the same values as entry by entry.
        # A new track's aspect is as uncertain as the one box it comes from, not 10x less
        # (DeepSORT's 1e-2): a track born on a merged or cut-off box then takes its
        # person's aspect from the next boxes instead of keeping the wrong one for tens of
        # frames, where its gate rejects the person's own detections (val/: fewer IDsw
        # for every variant; docs/experiments.md).
        a = STD_ASPECT_MEASUREMENT
        self.initial_noise = (np.array([2 * p, 2 * p, 0, 2 * p, 10 * v, 10 * v, 0, 10 * v]),
                              np.array([0, 0, a, 0, 0, 0, 1e-5, 0]))
        self.process_noise = (np.array([p, p, 0, p, v, v, 0, v]),
                              np.array([0, 0, 1e-2, 0, 0, 0, 1e-5, 0]))
        self.measurement_noise = (np.array([p, p, 0, p]), np.array([0, 0, a, 0]))

    @staticmethod
    def _variance(h: np.ndarray, noise: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """(A, k) variances of A tracks of heights ``h`` (A,) for a (scale, floor) noise."""
        scale, floor = noise
        return np.square(h[:, None] * scale + floor)

    def initiate(self, measurements: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """New tracks at (A, 4) (cx, cy, a, h) boxes (or one (4,) box), at rest."""
        if measurements.ndim == 1:
            mean, cov = self.initiate(measurements[None])
            return mean[0], cov[0]
        covs = np.zeros((len(measurements), 8, 8))
        covs[:, DIAGONAL_8, DIAGONAL_8] = self._variance(measurements[:, 3], self.initial_noise)
        return np.concatenate([measurements, np.zeros_like(measurements)], axis=1), covs

    def predict(self, means: np.ndarray, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predict (A, 8) means and (A, 8, 8) covariances of A tracks in one batched step
        (or one (8,) mean and (8, 8) covariance).

        With F = [[I, I], [0, I]], F P F^T is two block sums: the same single roundings as
        the matrix products (whose other terms are exact zeros), in 3 array operations.
        """
        if means.ndim == 1:
            mean, cov = self.predict(means[None], covs[None])
            return mean[0], cov[0]
        variance = self._variance(means[:, 3], self.process_noise)
        means = means @ self.motion.T
        covs = covs.copy()
        covs[:, :4] += covs[:, 4:]  # F P
        covs[:, :, :4] += covs[:, :, 4:]  # (F P) F^T
        covs[:, DIAGONAL_8, DIAGONAL_8] += variance
        return means, covs

    def project(self, mean: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One track's predicted measurement (cx, cy, a, h) and its covariance."""
        return mean[:4], self.projected_cov(mean[None], cov[None])[0]

    def projected_cov(self, means: np.ndarray, covs: np.ndarray) -> np.ndarray:
        """(A, 4, 4) covariances of A tracks' predicted measurements (with measurement noise)."""
        projected_cov = covs[:, :4, :4].copy()
        variance = self._variance(means[:, 3], self.measurement_noise)
        projected_cov[:, DIAGONAL_4, DIAGONAL_4] += variance
        return projected_cov

    def update(self, means: np.ndarray, covs: np.ndarray, measurements: np.ndarray,
               projected_cov: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Correct M tracks with their (M, 4) matched (cx, cy, a, h) boxes, batched.

        ``projected_cov``: their :meth:`projected_cov` if known (the tracker computes it once
        a frame, for the gate and this update).
        """
        if means.ndim == 1:
            mean, cov = self.update(means[None], covs[None], measurements[None])
            return mean[0], cov[0]
        if projected_cov is None:
            projected_cov = self.projected_cov(means, covs)
        cross = covs[:, :, :4]  # cov @ H.T with H = [I 0]
        gain = np.transpose(np.linalg.solve(projected_cov, np.transpose(cross, (0, 2, 1))),
                            (0, 2, 1))  # (M, 8, 4)
        innovation = measurements - means[:, :4]
        means = means + np.einsum("mij,mj->mi", gain, innovation)
        covs = covs - gain @ projected_cov @ np.transpose(gain, (0, 2, 1))
        return means, covs

    def gating_pairs(self, means: np.ndarray, projected_cov: np.ndarray,
                     measurements: np.ndarray, rows: np.ndarray, cols: np.ndarray
                     ) -> np.ndarray:
        """(P,) squared Mahalanobis distances of N (cx, cy, a, h) boxes to A tracks, for the
        pairs (track ``rows``, box ``cols``) only: the few that the IoU leaves, one small
        batched solve per pair instead of every track against every box.
        ``projected_cov``: the tracks' :meth:`projected_cov`."""
        d = measurements[cols] - means[rows, :4]  # (P, 4)
        solved = np.linalg.solve(projected_cov[rows], d[:, :, None])[:, :, 0]
        return np.einsum("pi,pi->p", d, solved)
