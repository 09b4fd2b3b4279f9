"""Gaussian filters as plain functions: the exact Kalman filter, the EKF and the UKF.

These work on any small model given as functions ``f(x, u) -> x'`` and ``h(x) -> y``; the
actuator estimators in :mod:`smasense.estimators.kalman` use the same building blocks
(``fd_jacobian``, ``joseph_update``, ``sigma_points``) with a model that carries the
actuator's internal state. The test suite checks that on a linear-Gaussian model the EKF
and the UKF reproduce the exact Kalman filter (means, covariances and log-likelihood).

Conventions: state mean ``m`` (n,), covariance ``P`` (n, n); measurements ``y`` (p,) with
noise covariance ``R`` (p, p); process noise ``Q`` (n, n). Each step is predict then update.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

LOG_2PI = math.log(2.0 * math.pi)  # one definition for every estimator


def gaussian_loglik(innovation: np.ndarray, s: np.ndarray) -> float:
    """log N(innovation; 0, S)."""
    innovation = np.atleast_1d(innovation)
    s = np.atleast_2d(s)
    chol = np.linalg.cholesky(s)
    z = np.linalg.solve(chol, innovation)
    return float(-0.5 * (z @ z) - np.log(np.diag(chol)).sum() - 0.5 * innovation.size * LOG_2PI)


def joseph_update(m, P, innovation, H, R):
    """Kalman update in Joseph form (stays symmetric positive definite); returns
    (mean, covariance, gain, innovation covariance)."""
    S = H @ P @ H.T + R
    K = np.linalg.solve(S.T, (P @ H.T).T).T
    m_new = m + K @ innovation
    ikh = np.eye(P.shape[0]) - K @ H
    P_new = ikh @ P @ ikh.T + K @ R @ K.T
    return m_new, 0.5 * (P_new + P_new.T), K, S


def fd_jacobian(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, f0: np.ndarray,
                steps: np.ndarray) -> np.ndarray:
    """Forward differences (f(x + Δ_i e_i) - f(x)) / Δ_i, as in Eqs (3.47) and (3.49)."""
    cols = []
    for i, d in enumerate(steps):
        xi = x.copy()
        xi[i] += d
        cols.append((np.atleast_1d(fun(xi)) - f0) / d)
    return np.column_stack(cols)


def kalman_filter(A, Q, H, R, m0, P0, ys, b=None, c=None):
    """The exact Kalman filter of x' = A x + b + w, y = H x + c + v.

    Returns (filtered means (T, n), covariances (T, n, n), total log-likelihood).
    """
    m, P = np.asarray(m0, float), np.asarray(P0, float)
    n = m.size
    b = np.zeros(n) if b is None else np.asarray(b, float)
    ys = np.atleast_2d(np.asarray(ys, float).T).T
    c = np.zeros(ys.shape[1]) if c is None else np.asarray(c, float)
    means, covs, ll = [], [], 0.0
    for y in ys:
        m = A @ m + b
        P = A @ P @ A.T + Q
        innov = y - (H @ m + c)
        ll += gaussian_loglik(innov, H @ P @ H.T + R)
        m, P, _, _ = joseph_update(m, P, innov, H, R)
        means.append(m)
        covs.append(P)
    return np.array(means), np.array(covs), ll


def ekf_filter(f, h, Q, R, m0, P0, ys, us=None, jac_f=None, jac_h=None, fd_steps=None):
    """Extended Kalman filter; Jacobians analytic if given, else forward differences."""
    m, P = np.asarray(m0, float), np.asarray(P0, float)
    ys = np.atleast_2d(np.asarray(ys, float).T).T
    steps = np.full(m.size, 1e-6) if fd_steps is None else np.asarray(fd_steps, float)
    means, covs, ll = [], [], 0.0
    for k, y in enumerate(ys):
        u = None if us is None else us[k]
        m_pred = np.atleast_1d(f(m, u))
        if jac_f is not None:
            F = jac_f(m, u)
        else:
            F = fd_jacobian(lambda x, u=u: f(x, u), m, m_pred, steps)
        P = F @ P @ F.T + Q
        y_pred = np.atleast_1d(h(m_pred))
        Hm = jac_h(m_pred) if jac_h is not None else fd_jacobian(h, m_pred, y_pred, steps)
        innov = y - y_pred
        ll += gaussian_loglik(innov, Hm @ P @ Hm.T + R)
        m, P, _, _ = joseph_update(m_pred, P, innov, Hm, R)
        means.append(m)
        covs.append(P)
    return np.array(means), np.array(covs), ll


def sigma_points(m: np.ndarray, P: np.ndarray, alpha: float = 1.0, beta: float = 2.0,
                 kappa: float | None = None):
    """Scaled sigma points (van der Merwe) and their mean and covariance weights."""
    n = m.size
    kappa = 3.0 - n if kappa is None else kappa
    lam = alpha**2 * (n + kappa) - n
    root = np.linalg.cholesky((n + lam) * P)
    X = np.vstack([m, m + root.T, m - root.T])
    wm = np.full(2 * n + 1, 0.5 / (n + lam))
    wc = wm.copy()
    wm[0] = lam / (n + lam)
    wc[0] = wm[0] + (1.0 - alpha**2 + beta)
    return X, wm, wc


def unscented_correct(m_pred, P_pred, X, Z, wm, wc, R, y):
    """The unscented measurement update: sigma points X (2n+1, n) of the prediction
    (m_pred, P_pred), their measurements Z (2n+1, p), noise R (p, p), the measurement y.

    Returns (mean, covariance, innovation, innovation covariance). One measurement (p = 1)
    is done in scalars, without a linear solve; the actuator UKF uses this function too.
    """
    Z = np.asarray(Z, float).reshape(len(X), -1)
    dX = X - m_pred
    if Z.shape[1] == 1:
        z0 = wm @ Z[:, 0]
        dz = Z[:, 0] - z0
        s = float(wc @ (dz * dz)) + float(np.asarray(R).ravel()[0])
        gain = (wc[:, None] * dX).T @ dz / s
        innov = float(np.asarray(y).ravel()[0]) - z0
        m = m_pred + gain * innov
        P = P_pred - np.outer(gain, gain) * s
        return m, 0.5 * (P + P.T), np.array([innov]), np.array([[s]])
    z = wm @ Z
    dZ = Z - z
    S = (wc[:, None] * dZ).T @ dZ + R
    C = (wc[:, None] * dX).T @ dZ
    K = np.linalg.solve(S.T, C.T).T
    innov = y - z
    m = m_pred + K @ innov
    P = P_pred - K @ S @ K.T
    return m, 0.5 * (P + P.T), innov, S


def unscented_predict(Y, wm, wc, Q):
    """Propagated sigma points Y -> the predicted mean and covariance (additive noise Q)."""
    m_pred = wm @ Y
    dY = Y - m_pred
    return m_pred, (wc[:, None] * dY).T @ dY + Q


def unscented_update(Y, Z, wm, wc, Q, R, y):
    """Predicted sigma points Y (2n+1, n) and their measurements Z (2n+1, p) -> posterior.

    Returns (mean, covariance, innovation, innovation covariance).
    """
    m_pred, P_pred = unscented_predict(Y, wm, wc, Q)
    return unscented_correct(m_pred, P_pred, Y, Z, wm, wc, R, y)


def ukf_filter(f, h, Q, R, m0, P0, ys, us=None, alpha=1.0, beta=2.0, kappa=None,
               redraw=True):
    """Unscented Kalman filter (additive noise).

    ``redraw=True``: the measurement is predicted from sigma points redrawn around the
    predicted mean and covariance, so that the process noise enters it too (what the
    actuator UKF does); ``False``: from the propagated points themselves, as filterpy's
    ``UnscentedKalmanFilter`` does. Only the first is the Kalman filter on a linear model:
    the propagated points do not carry the process noise, so without the redraw the
    cross-covariance and the innovation covariance both miss Q.
    """
    m, P = np.asarray(m0, float), np.asarray(P0, float)
    ys = np.atleast_2d(np.asarray(ys, float).T).T
    means, covs, ll = [], [], 0.0
    for k, y in enumerate(ys):
        u = None if us is None else us[k]
        X, wm, wc = sigma_points(m, P, alpha, beta, kappa)
        Y = np.array([np.atleast_1d(f(x, u)) for x in X])
        if redraw:
            m_pred, P_pred = unscented_predict(Y, wm, wc, Q)
            X2, wm, wc = sigma_points(m_pred, P_pred, alpha, beta, kappa)
            Z = np.array([np.atleast_1d(h(x)) for x in X2])
            m, P, innov, S = unscented_correct(m_pred, P_pred, X2, Z, wm, wc, R, y)
        else:
            Z = np.array([np.atleast_1d(h(x)) for x in Y])
            m, P, innov, S = unscented_update(Y, Z, wm, wc, Q, R, y)
        ll += gaussian_loglik(innov, S)
        means.append(m)
        covs.append(P)
    return np.array(means), np.array(covs), ll
