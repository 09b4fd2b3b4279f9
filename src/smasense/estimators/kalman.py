"""EKF (Sec. 3.6) and UKF for the V-wire actuator.

State: [T, σ] for ``ekf`` and ``ukf``; the ``-h`` variants (Sec. 4.9.1) append the factor
c of h = c (h0 + h1 T²), a random walk (Eq. 4.20) that slowly returns to 1, and the scale
k_A of the austenite resistivity (see :func:`~smasense.estimators.model.measured_resistance`).

The EKF's Jacobians are the forward differences of Eqs (3.47) and (3.49); the UKF
propagates 2n + 1 sigma points through the same process model. Every point is a full
actuator state rebuilt from its (T, σ) with the history of the mean (D16), and after
each measurement update the mean's internal state is rebuilt from the updated (T, σ).

With ``innovation_window_s`` > 0 (the manipulator's preset: 3 s) the filters learn from
their own innovations how much measurement variance their model leaves unexplained, and
add it to R (D43): a model far from the wire then trusts R less instead of chasing it.

The EKF's and the UKF's reported band also spans their open loop (D61): the model driven by
the voltage alone runs beside the filter, and the variance of δ (θ), T and σ adds
κ (filter - open loop)². Where R has pulled the filter far from what its model predicts, the
model is not the wire, and the filter's own covariance cannot say how far off it is. The
mean is never changed. A UKF sigma point the model cannot step is drawn again nearer the
mean (D62).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..errors import InputError, SmasenseError
from ..material import kernels as K
from ..systems import coupled as W
from .base import Estimator, StepEstimate, widen_by_gap
from .gaussian import LOG_2PI, sigma_points, unscented_correct, unscented_predict
from .model import PRECISE_TOLERANCES, FilterModel, measured_resistance, reconstruct, step_state

# The factor c of h = c (h0 + h1 T²) stays in [C_MIN, C_MAX]: a draught or a fan only adds
# cooling to still air (C_MIN allows 30 % less than the nominal natural convection), and no
# fan raises h of a thin wire more than fivefold (the rig's fan at 12 V: about 2.5 times).
C_MIN = 0.7
C_MAX = 5.0
H_REVERSION_S = 10.0  # time constant of c's return to 1 (a fan is a passing event)
KA_BOUNDS = (0.95, 1.05)  # the austenite resistivity is known to a few percent
IT, IS = 0, 1  # indices of T and σ in every state vector
SIGMA_RETRIES = 4  # D62: a failed sigma point set is redrawn with half the spread, at most
# D61: the EKF's band adds this share of the squared gap to its open loop, the smallest that
# held the truth in >= 85 % of the samples on a population set not judged (seed 123)
OPEN_LOOP_GAP_WEIGHT = 0.25
UKF_OPEN_LOOP_GAP_WEIGHT = 0.5  # (D61: the UKF's, by the same rule)


# the per-point functions and the EKF step allocate nothing (their scratch is the caller's):
# compiled without numba's reference counting (D40, D41), so that PF-h's one-core sample,
# which calls the EKF step, is too (D64)
@njit(cache=True, _nrt=False)
def propagate_points(p, q, s_ref, points, v_sma, dt, ic, out_states, status, tmp, mat, tan,
                     sub):
    """Rebuild each point (T, σ, ...) on the reference history and step it once; column
    ``ic`` (if >= 0) holds the factor c of h. ``tmp``, ``mat``, ``tan``, ``sub``: scratch
    (:func:`point_scratch`)."""
    for j in range(points.shape[0]):
        reconstruct(p, q, s_ref, points[j, IT], points[j, IS], tmp, 0.0)
        c_h = points[j, ic] if ic >= 0 else math.nan
        status[j] = step_state(p, q, tmp, v_sma, c_h, dt, out_states[j], mat, tan, sub)


def point_scratch() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The scratch :func:`propagate_points` steps each point in."""
    return np.empty(W.NW), np.empty(K.NS), np.empty(K.NT), np.empty(W.NW)


@njit(cache=True, _nrt=False)
def resistance_points(p, q, s_ref, points, ik, out_r, out_states):
    """The measured resistance of each point (T, σ, ...) rebuilt on the reference history;
    column ``ik`` (if >= 0) holds k_A."""
    for j in range(points.shape[0]):
        reconstruct(p, q, s_ref, points[j, IT], points[j, IS], out_states[j], 0.0)
        k_a = points[j, ik] if ik >= 0 else 1.0
        out_r[j] = measured_resistance(q, out_states[j], k_a)


# the EKF step's scratch (D64), for up to 4 states (the -h filters): the step's own arrays,
# then a region the time update and the measurement use in turn
_N_MAX = 4
_EKF_OWN = 4 * _N_MAX + 5 * _N_MAX * _N_MAX + W.NW  # x_pred, jac, s_pred, P_pred, ..., ab
_EKF_TIME = 2 * _N_MAX * _N_MAX + _N_MAX * W.NW + 2 * W.NW + K.NS + K.NT
_EKF_MEASUREMENT = _N_MAX * _N_MAX + _N_MAX + _N_MAX * W.NW
EKF_WORK_SIZE = _EKF_OWN + max(_EKF_TIME, _EKF_MEASUREMENT)


def ekf_workspace() -> tuple[np.ndarray, np.ndarray]:
    """The scratch of :func:`ekf_step`: floats, and the status of its time update's points."""
    return np.empty(EKF_WORK_SIZE), np.empty(_N_MAX, dtype=np.int64)


class _GaussianEstimator(Estimator):
    """Shared state handling of the EKF and UKF."""

    reports_prior = True
    open_loop_gap_default = 0.0  # the share of D61's gap in the band (each filter's own)

    def __init__(self, model: FilterModel, estimate_h: bool = False,
                 q_temperature: float = 0.05, q_stress: float = 0.3e6, q_h: float = 0.003,
                 q_ka: float = 2e-4, p0_h: float = 0.02, p0_ka: float = 0.005,
                 h_reversion_s: float = H_REVERSION_S, calibrate: bool = True,
                 model_noise_ohm: float | None = None,
                 innovation_window_s: float | None = None,
                 open_loop_gap_weight: float | None = None):
        self.estimates_h = estimate_h
        # D61: the band spans the open loop too (None: the filter's own weight, 0 for the
        # -h variants, whose h already moves where the model and R disagree)
        if open_loop_gap_weight is None:
            open_loop_gap_weight = 0.0 if estimate_h else self.open_loop_gap_default
        if not (math.isfinite(open_loop_gap_weight) and 0.0 <= open_loop_gap_weight <= 100.0):
            raise InputError("open_loop_gap_weight", None,
                             f"must lie in [0, 100], got {open_loop_gap_weight}")
        self.open_loop_gap_weight = float(open_loop_gap_weight)
        # D43: the memory over which the model error the innovations reveal is learnt
        # (None: the preset's, 0 for the V-wire, 3 s for the manipulator; 0 is off)
        window = model.innovation_window_s if innovation_window_s is None \
            else float(innovation_window_s)
        if not (math.isfinite(window) and window >= 0.0):
            raise InputError("innovation_window_s", None,
                             f"must be a time >= 0 s (0: off), got {window!r}")
        self.innovation_window_s = window
        self.h_reversion = math.exp(-model.dt / h_reversion_s) if h_reversion_s > 0 else 1.0
        self.ic = 2 if estimate_h else -1
        self.ik = 3 if estimate_h else -1
        self.n = 4 if estimate_h else 2
        s0 = model.initial_state
        q = [q_temperature, q_stress] + ([q_h, q_ka] if estimate_h else [])
        self.q_diag = np.array(q) ** 2
        p0 = list(1e-6 * np.array([s0[K.S_T], s0[K.S_SIG]]))  # Algorithm 1, Eq. (4.15)
        self.p0_diag = np.array(p0 + ([p0_h**2, p0_ka**2] if estimate_h else []))
        super().__init__(model.with_tolerances(PRECISE_TOLERANCES), calibrate, model_noise_ohm)

    def reset(self) -> None:
        m = self.model
        self._p, self._q, self._dt = m.p, m.q, m.dt  # for the per-sample calls
        s0 = m.initial_state
        self.s = np.array(s0, dtype=float)
        x = [s0[K.S_T], s0[K.S_SIG]] + ([1.0, 1.0] if self.estimates_h else [])
        self.x = np.array(x)
        self.P = np.diag(self.p0_diag)
        self.time = 0.0
        self.excess_variance = 0.0
        w = self.innovation_window_s
        self._excess_rate = -math.expm1(-m.dt / w) if w > 0 else 0.0
        # the open loop's state (D61), and the buffers its step reuses
        self.open_loop = np.array(self.s) if self.open_loop_gap_weight > 0.0 else None
        self.open_loop_restarts = 0
        self._ol_point = np.empty((1, 2))
        self._ol_out = np.empty((1, W.NW))
        self._ol_status = np.empty(1, dtype=np.int64)
        self._point_scratch = point_scratch()  # (the open loop's and the UKF's points)
        self._work, self._work_status = ekf_workspace()  # (the EKF step's, D64)

    def _advance_open_loop(self, v_sma: float) -> None:
        """One step of the model on the voltage alone, from its own state. If the model
        fails there, the open loop restarts from the filter's mean (counted)."""
        ol, pt = self.open_loop, self._ol_point
        pt[0, IT], pt[0, IS] = ol[K.S_T], ol[K.S_SIG]
        propagate_points(self._p, self._q, ol, pt, v_sma, self._dt, -1, self._ol_out,
                         self._ol_status, *self._point_scratch)
        if self._ol_status[0] < 0:
            ol[:] = self.s
            self.open_loop_restarts += 1
        else:
            ol[:] = self._ol_out[0]

    def _widen_by_open_loop(self, est: StepEstimate, v_sma: float) -> StepEstimate:
        """D61: step the open loop, and widen the band by the gap to it."""
        if self.open_loop is not None:
            self._advance_open_loop(v_sma)
            ol = self.open_loop
            widen_by_gap(est, self.open_loop_gap_weight, ol[W.W_X], ol[K.S_T], ol[K.S_SIG])
        return est

    def _learn_excess(self, innov: float, hph: float, var_r: float) -> None:
        """D43: innovation-based adaptive estimation of the measurement noise (Mehra 1970;
        Mohamed & Schwarz 1999): E[ν²] = H P⁻ H' + R, so the share of the squared
        innovation that neither the prior spread ``hph`` nor the measurement's own variance
        ``var_r`` explains is the model error's; its mean over the window joins R."""
        if self._excess_rate > 0.0:
            excess = innov * innov - hph - var_r
            e = self.excess_variance + self._excess_rate * (excess - self.excess_variance)
            self.excess_variance = max(e, 0.0)

    def failure(self, what: str) -> SmasenseError:
        """The error of a process model that failed ``what`` at the current mean."""
        return SmasenseError(f"{self.name}: the process model failed {what} at t = "
                             f"{self.time:.4g} s (T = {self.x[IT]:.6g} K, "
                             f"sigma = {self.x[IS]:.6g} Pa)")

    def _fail(self, what):
        raise self.failure(what)

    def _propagate_parameters(self, pts: np.ndarray) -> np.ndarray:
        """The time update of the parameters: c returns slowly to 1, k_A stays."""
        out = pts.copy()
        if self.estimates_h:
            out[:, self.ic] = 1.0 + self.h_reversion * (pts[:, self.ic] - 1.0)
        return out

    def _finish(self, x, P, s_ref, loglik) -> StepEstimate:
        if self.estimates_h:
            x[self.ic] = min(max(x[self.ic], C_MIN), C_MAX)
            x[self.ik] = min(max(x[self.ik], KA_BOUNDS[0]), KA_BOUNDS[1])
        s = np.empty(W.NW)
        reconstruct(self.model.p, self.model.q, s_ref, x[IT], x[IS], s, 0.0)
        # the reconstruction may clip ξ and move σ: keep the mean consistent with it
        x[IT], x[IS] = s[K.S_T], s[K.S_SIG]
        self.x, self.P, self.s = x, P, s
        return self._estimate(loglik)

    def _estimate(self, loglik=0.0) -> StepEstimate:
        s, P = self.s, self.P
        q = self.model.q
        # δ(σ): first-order uncertainty through the equilibrium's slope
        d_sig = W.kinematics(q, s[W.W_X], s[W.W_XP], s[W.W_VP], s[W.W_AP], s[W.W_DT])[3]
        sd_sig = math.sqrt(max(P[IS, IS], 0.0))
        est = StepEstimate(
            time_s=self.time, output=s[W.W_X], output_std=sd_sig / d_sig,
            temperature_K=s[K.S_T], temperature_std=math.sqrt(max(P[IT, IT], 0.0)),
            stress_Pa=s[K.S_SIG], stress_std=sd_sig, loglik=loglik)
        if self.estimates_h:
            h_nat = self.model.h_natural(s[K.S_T])
            est.h_W_m2K = self.x[self.ic] * h_nat
            est.h_std = math.sqrt(max(P[self.ic, self.ic], 0.0)) * h_nat
        return est

    def _current(self) -> StepEstimate:
        return self._estimate()

    def describe(self) -> dict:
        return {**super().describe(), "innovation_window_s": self.innovation_window_s,
                "open_loop_gap_weight": self.open_loop_gap_weight,
                "open_loop_restarts": self.open_loop_restarts if self._ready else 0}

    def beliefs(self, members: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """The mean's full state (one member: a Gaussian filter's mean is its estimate)."""
        self._ensure_ready()
        c = float(self.x[self.ic]) if self.ic >= 0 else math.nan
        return [(np.array(self.model.p), np.array(self.s), c)]


class EKF(_GaussianEstimator):
    """Extended Kalman filter with forward-difference Jacobians (3.47), (3.49)."""

    open_loop_gap_default = OPEN_LOOP_GAP_WEIGHT  # D61

    def __init__(self, model: FilterModel, estimate_h: bool = False, fd_temperature=1e-3,
                 fd_stress=1e3, fd_h=1e-3, fd_ka=1e-4, **kw):
        self.name = "ekf-h" if estimate_h else "ekf"
        self.fd = np.array([fd_temperature, fd_stress] + ([fd_h, fd_ka] if estimate_h else []))
        super().__init__(model, estimate_h, **kw)

    def linearise_process(self, v_sma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The time update from the current mean: (x_pred, F, s_pred), F the forward
        differences (3.47) in T, σ and c (k_A does not enter the process), s_pred the
        propagated full state of the mean."""
        m = self.model
        x_pred, jac, s_pred = np.empty(self.n), np.empty((self.n, self.n)), np.empty(W.NW)
        if ekf_time_update(m.p, m.q, self.s, self.x, self.fd, self.h_reversion, self.ic, v_sma,
                           m.dt, x_pred, jac, s_pred, *ekf_workspace()) < 0:
            self._fail("in the time update")
        return x_pred, jac, s_pred

    def linearise_measurement(self, x_pred: np.ndarray, s_pred: np.ndarray
                              ) -> tuple[float, np.ndarray]:
        """The predicted resistance at ``x_pred`` (its internal state rebuilt on the
        history ``s_pred``) and its forward differences (3.49) in T, σ and k_A."""
        m = self.model
        hm = np.empty(self.n)
        r = ekf_measurement(m.p, m.q, s_pred, x_pred, self.fd, self.ik, hm, ekf_workspace()[0])
        return r, hm[None, :]

    def advance(self, v_sma: float, r_sma: float, var_r: float) -> tuple[float, float]:
        """One step of the state and covariance only (the companion of PF-h needs no
        estimate); returns (the log-likelihood of the measurement, the a-priori output).

        The whole step runs in compiled code (issue 15), with the arithmetic of the
        linearisations above and of ``joseph_update``."""
        return self._advance(v_sma, r_sma, var_r)[:2]

    def _advance(self, v_sma: float, r_sma: float, var_r: float
                 ) -> tuple[float, float, float, float]:
        """:meth:`advance`, with the innovation and its variance."""
        self._ensure_ready()
        x, P, s = np.empty(self.n), np.empty((self.n, self.n)), np.empty(W.NW)
        status, loglik, prior, innov, s_var = ekf_step(
            self._p, self._q, self.s, self.x, self.P, self.fd, self.q_diag, self.h_reversion,
            self.ic, self.ik, v_sma, self._dt, r_sma, var_r, x, P, s, self._work,
            self._work_status)
        if status < 0:
            self._fail("in the time update")
        self.x, self.P, self.s = x, P, s
        return loglik, prior, innov, s_var

    def _step(self, v_sma, r_sma, var_r) -> StepEstimate:
        var_eff = var_r + self.excess_variance  # D43
        loglik, prior, innov, s_var = self._advance(v_sma, r_sma, var_eff)
        self._learn_excess(innov, s_var - var_eff, var_r)
        est = self._estimate(loglik)
        est.output_prior = prior
        return self._widen_by_open_loop(est, v_sma)


@njit(cache=True, inline="always")  # one call site, ekf_step: no library of its own (D39)
def ekf_time_update(p, q, s, x, fd, h_reversion, ic, v_sma, dt, x_pred, jac, s_pred, work,
                    status):
    """(3.47) from the mean ``x`` on its history ``s``: fills ``x_pred``, the forward
    differences ``jac`` in T, σ and c (column ``ic``, if >= 0: it returns to 1 at the rate
    ``h_reversion``; k_A does not enter the process), and the propagated mean state
    ``s_pred``. Returns -1 if the model failed for a point, else 0. ``work``, ``status``:
    scratch of at least ``_EKF_TIME`` floats and 4 integers."""
    n = x.size
    n_proc = 3 if ic >= 0 else 2
    m = n_proc + 1
    pts = work[:m * n].reshape((m, n))
    fx = work[m * n:2 * m * n].reshape((m, n))
    o = 2 * m * n
    out = work[o:o + m * W.NW].reshape((m, W.NW))
    o += m * W.NW
    tmp, sub = work[o:o + W.NW], work[o + W.NW:o + 2 * W.NW]
    o += 2 * W.NW
    mat, tan = work[o:o + K.NS], work[o + K.NS:o + K.NS + K.NT]
    for j in range(m):
        for i in range(n):
            pts[j, i] = x[i]
    for i in range(n_proc):
        pts[i + 1, i] += fd[i]
    propagate_points(p, q, s, pts, v_sma, dt, ic, out, status, tmp, mat, tan, sub)
    for j in range(m):
        if status[j] < 0:
            return -1
    for j in range(m):
        for i in range(n):
            fx[j, i] = pts[j, i]
        if ic >= 0:
            fx[j, ic] = 1.0 + h_reversion * (pts[j, ic] - 1.0)
        fx[j, IT] = out[j, K.S_T]
        fx[j, IS] = out[j, K.S_SIG]
    for i in range(n):
        for c in range(n):
            jac[i, c] = 1.0 if i == c else 0.0
        for c in range(n_proc):
            jac[i, c] = (fx[c + 1, i] - fx[0, i]) / fd[c]
        x_pred[i] = fx[0, i]
    for i in range(W.NW):
        s_pred[i] = out[0, i]
    return 0


@njit(cache=True, inline="always")  # one call site, ekf_step: no library of its own (D39)
def ekf_measurement(p, q, s_pred, x_pred, fd, ik, hm, work):
    """(3.49): the predicted resistance at ``x_pred`` rebuilt on ``s_pred``; fills ``hm``
    with its forward differences in T, σ and k_A (column ``ik``, if >= 0). ``work``:
    scratch of at least ``_EKF_MEASUREMENT`` floats."""
    n = x_pred.size
    rows = 4 if ik >= 0 else 3
    mpts = work[:rows * n].reshape((rows, n))
    r = work[rows * n:rows * n + rows]
    o = rows * n + rows
    tmp = work[o:o + rows * W.NW].reshape((rows, W.NW))
    for j in range(rows):
        for i in range(n):
            mpts[j, i] = x_pred[i]
    mpts[1, IT] += fd[0]
    mpts[2, IS] += fd[1]
    if ik >= 0:
        mpts[3, ik] += fd[3]
    resistance_points(p, q, s_pred, mpts, ik, r, tmp)
    for i in range(n):
        hm[i] = 0.0
    hm[IT] = (r[1] - r[0]) / fd[0]
    hm[IS] = (r[2] - r[0]) / fd[1]
    if ik >= 0:
        hm[ik] = (r[3] - r[0]) / fd[3]
    return r[0]


@njit(cache=True, _nrt=False)
def _sandwich(a, b, ab, out):
    """``out`` = a b a' of small square matrices (loops: no BLAS call for a 4 x 4); ``ab``:
    scratch of their size."""
    n = a.shape[0]
    for i in range(n):
        for j in range(n):
            ab[i, j] = 0.0
            out[i, j] = 0.0
    for i in range(n):
        for k in range(n):
            for j in range(n):
                ab[i, j] += a[i, k] * b[k, j]
    for i in range(n):
        for j in range(n):
            for k in range(n):
                out[i, j] += ab[i, k] * a[j, k]


@njit(cache=True, _nrt=False)
def ekf_step(p, q, s, x, P, fd, q_diag, h_reversion, ic, ik, v_sma, dt, r_meas, var_r,
             x_new, P_new, s_new, work, status):
    """One EKF step (Sec. 3.6) of the actuator: the time update (3.47), the measurement
    (3.49) and the Joseph-form update of :func:`~smasense.estimators.gaussian.joseph_update`
    with a scalar R_sma; c and k_A are clipped to their bounds and the mean state rebuilt
    from the updated (T, σ) on the predicted history into ``s_new``. Returns (status, the
    log-likelihood of the measurement, the a-priori output, the innovation, its variance
    H P⁻ H' + var_r). ``work``, ``status``: :func:`ekf_workspace` (nothing is allocated)."""
    n = x.size
    nn = n * n
    x_pred, jac = work[:n], work[n:n + nn].reshape((n, n))
    o = n + nn
    s_pred = work[o:o + W.NW]
    o += W.NW
    P_pred, ikh = work[o:o + nn].reshape((n, n)), work[o + nn:o + 2 * nn].reshape((n, n))
    joseph, ab = (work[o + 2 * nn:o + 3 * nn].reshape((n, n)),
                  work[o + 3 * nn:o + 4 * nn].reshape((n, n)))
    o += 4 * nn
    hm, ph, gain = work[o:o + n], work[o + n:o + 2 * n], work[o + 2 * n:o + 3 * n]
    rest = work[_EKF_OWN:]
    if ekf_time_update(p, q, s, x, fd, h_reversion, ic, v_sma, dt, x_pred, jac, s_pred, rest,
                       status) < 0:
        return -1, 0.0, 0.0, 0.0, 0.0
    _sandwich(jac, P, ab, P_pred)  # F P F' + Q
    for i in range(n):
        P_pred[i, i] += q_diag[i]
    r_pred = ekf_measurement(p, q, s_pred, x_pred, fd, ik, hm, rest)
    innov = r_meas - r_pred
    for i in range(n):  # P H'
        ph[i] = 0.0
        for j in range(n):
            ph[i] += P_pred[i, j] * hm[j]
    s_var = var_r
    for i in range(n):
        s_var += hm[i] * ph[i]
    for i in range(n):
        gain[i] = ph[i] / s_var
    for i in range(n):  # I - K H
        x_new[i] = x_pred[i] + gain[i] * innov
        for j in range(n):
            ikh[i, j] = (1.0 if i == j else 0.0) - gain[i] * hm[j]
    _sandwich(ikh, P_pred, ab, joseph)
    for i in range(n):
        for j in range(n):
            joseph[i, j] += var_r * gain[i] * gain[j]
    for i in range(n):
        for j in range(n):
            P_new[i, j] = 0.5 * (joseph[i, j] + joseph[j, i])
    if ic >= 0:
        x_new[ic] = min(max(x_new[ic], C_MIN), C_MAX)
    if ik >= 0:
        x_new[ik] = min(max(x_new[ik], KA_BOUNDS[0]), KA_BOUNDS[1])
    reconstruct(p, q, s_pred, x_new[IT], x_new[IS], s_new, 0.0)
    # the reconstruction may clip ξ and move σ: keep the mean consistent with it
    x_new[IT], x_new[IS] = s_new[K.S_T], s_new[K.S_SIG]
    loglik = -0.5 * (innov * innov / s_var + math.log(s_var) + LOG_2PI)
    return 0, loglik, s_pred[W.W_X], innov, s_var


class UKF(_GaussianEstimator):
    """Unscented Kalman filter (not in the study): 2n + 1 sigma points per step."""

    open_loop_gap_default = UKF_OPEN_LOOP_GAP_WEIGHT  # D61

    def __init__(self, model: FilterModel, estimate_h: bool = False, alpha=1.0, beta=2.0,
                 kappa=None, **kw):
        self.name = "ukf-h" if estimate_h else "ukf"
        self.alpha, self.beta, self.kappa = alpha, beta, kappa
        super().__init__(model, estimate_h, **kw)

    def reset(self) -> None:
        super().reset()
        self.sigma_retries = 0  # time updates redrawn nearer the mean (D62)

    def describe(self) -> dict:
        return {**super().describe(), "sigma_retries": self.sigma_retries if self._ready else 0}

    def _sigma(self, x, P, alpha=None):
        alpha = self.alpha if alpha is None else alpha
        try:
            X, wm, wc = sigma_points(x, P, alpha, self.beta, self.kappa)
        except np.linalg.LinAlgError:
            jitter = np.diag(np.maximum(np.diag(P), 1e-12)) * 1e-9
            X, wm, wc = sigma_points(x, P + jitter, alpha, self.beta, self.kappa)
        # C order, as every other point set the kernels see: one compiled version (D32)
        return np.ascontiguousarray(X), wm, wc

    def _step(self, v_sma, r_sma, var_r) -> StepEstimate:
        m = self.model
        out = status = None
        # D62: a sigma point the model cannot step (Newton stalled on the kink where a
        # transformation ends, at the Gaussian filters' tight tolerances) is drawn again
        # nearer the mean, the spread halved up to SIGMA_RETRIES times
        alpha = self.alpha
        for _ in range(SIGMA_RETRIES + 1):
            X, wm, wc = self._sigma(self.x, self.P, alpha)
            out = np.empty((X.shape[0], W.NW))
            status = np.empty(X.shape[0], dtype=np.int64)
            propagate_points(m.p, m.q, self.s, X, v_sma, m.dt, self.ic, out, status,
                             *self._point_scratch)
            if status.min() >= 0:
                break
            alpha *= 0.5
            self.sigma_retries += 1
        else:
            self._fail("for a sigma point")
        Y = self._propagate_parameters(X)
        Y[:, IT] = out[:, K.S_T]
        Y[:, IS] = out[:, K.S_SIG]
        x_pred, P_pred = unscented_predict(Y, wm, wc, np.diag(self.q_diag))
        # the mean's history: the propagated central point
        s_ref = out[0]
        X2, wm, wc = self._sigma(x_pred, P_pred)
        r = np.empty(X2.shape[0])
        tmp = np.empty((X2.shape[0], W.NW))
        resistance_points(m.p, m.q, s_ref, X2, self.ik, r, tmp)
        var_eff = var_r + self.excess_variance  # D43
        x_new, P_new, innov, S = unscented_correct(x_pred, P_pred, X2, r, wm, wc, var_eff, r_sma)
        innov, S = float(innov[0]), float(S[0, 0])
        self._learn_excess(innov, S - var_eff, var_r)
        loglik = -0.5 * (innov**2 / S + math.log(S) + LOG_2PI)
        est = self._finish(x_new, P_new, s_ref, loglik)
        tmp_s = np.empty(W.NW)
        reconstruct(m.p, m.q, s_ref, x_pred[IT], x_pred[IS], tmp_s, 0.0)
        est.output_prior = float(tmp_s[W.W_X])
        return self._widen_by_open_loop(est, v_sma)
