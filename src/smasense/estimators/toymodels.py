"""Small models with known answers, for checking the filters (tests and benchmarks).

``LINEAR``: a 2-state linear-Gaussian model, where the Kalman filter is exact and every
other filter must agree with it (to rounding for the EKF and UKF, within Monte-Carlo error
for particle filters).
"""

from __future__ import annotations

import math

import numpy as np

A = np.array([[0.95, 0.1], [-0.05, 0.9]])
Q = np.diag([0.04, 0.02])
H = np.array([[1.0, 0.5]])
R = np.array([[0.3]])
M0 = np.array([1.0, -0.5])
P0 = np.diag([0.5, 0.5])


def simulate_linear(n: int = 120, seed: int = 3) -> np.ndarray:
    """Measurements y_1..y_n of x_k = A x_(k-1) + w, y_k = H x_k + v, x_0 ~ N(M0, P0)."""
    rng = np.random.default_rng(seed)
    x = M0 + rng.multivariate_normal(np.zeros(2), P0)
    ys = []
    for _ in range(n):
        x = A @ x + rng.multivariate_normal(np.zeros(2), Q)
        ys.append(H @ x + rng.normal(0.0, math.sqrt(R[0, 0]), 1))
    return np.array(ys)
