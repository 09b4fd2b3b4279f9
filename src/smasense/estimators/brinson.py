"""A Brinson-type EKF, the baseline of the study's Sec. 3.9 (Figs 3.16-3.17): a
reconstruction (docs/decisions.md D25).

The study compares its EKF with the one of Gurung and Banerjee [84], built on a
phenomenological model: Brinson's 1-D model [43] with the phase-diagram kinetics of Bekker
and Brinson [44] and the loading direction taken from the rates of σ and T (Banerjee's
algorithm [51]). [84] is not in the study's text; this module follows the published models
it names:

- **Constitutive** (Brinson 1993, in the form [47] uses): ε = σ / E(ξ) + α (T - T0) +
  ε_L ξ_S, E(ξ) = E_A + ξ (E_M - E_A), ξ = ξ_S + ξ_T (stress-induced, detwinned, and
  temperature-induced, twinned martensite), ε_L the maximum recoverable strain (the
  preset's H), α the thermal expansion of Table 3.2 (D25 on the sign of Brinson's Θ).
- **Kinetics on the σ-T diagram** (Brinson's cosine laws, the zones of Bekker-Brinson):
  detwinning, or stress-induced martensite above M_s, while σ rises through
  σ_s^cr + C_M ⟨T - M_s⟩ ... σ_f^cr + C_M ⟨T - M_s⟩; austenite while T - σ/C_A rises
  through A_s ... A_f; twinned martensite while T falls through M_s ... M_f. A
  transformation moves only while (σ, T) moves forward through its zone (the direction
  from the rates, as in Banerjee's algorithm [51]); elsewhere ξ stays (the dead zones).
  What is left to transform shrinks as the zone's cosine progress does, which from a
  zone's start line is Brinson's law and keeps ξ continuous where a transformation
  starts inside its zone (D25).
- **The actuator**: the V-wire's heat balance (3.9) with the latent heat, its kinematics and
  equilibrium (3.28), (3.32) and resistance (4.8)-(4.10), from the same compiled functions
  as every system; each step solves temperature and spring compression by Newton.
- **The filter**: the EKF of Sec. 3.6 on [T, σ] with forward-difference Jacobians; the
  mean carries the history (ξ_S, ξ_T), as the actuator EKF does (D16). Its band spans its
  open loop, the Brinson actuator on the voltage alone, as the EKF's does (D61).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..errors import InputError, SmasenseError
from ..material import kernels as K
from ..systems import coupled as C
from .base import Estimator, StepEstimate, widen_by_gap
from .gaussian import LOG_2PI, joseph_update
from .model import FilterModel

# layout of the Brinson constants ``b``
B_EA, B_EM, B_ALPHA, B_EL, B_T0 = 0, 1, 2, 3, 4
B_CM, B_CA, B_MS, B_MF, B_AS, B_AF = 5, 6, 7, 8, 9, 10
B_SCR_S, B_SCR_F = 11, 12  # critical stresses of detwinning, start and finish [Pa]
NB = 13
# the critical stresses Brinson (1993) gives for NiTi; the study's tables have none (D25)
SIGMA_CR_START_PA = 100e6
SIGMA_CR_FINISH_PA = 170e6
# D61: its band's share of the squared gap to its open loop, chosen as the EKF's was (the
# smallest >= 85 % coverage on the development set, seed 123)
BRINSON_OPEN_LOOP_GAP_WEIGHT = 2.0

# layout of a Brinson actuator state
BS_T, BS_SIG, BS_XS, BS_XT = 0, 1, 2, 3  # temperature, stress, ξ_S, ξ_T
BS_X = 4  # spring compression δ
BS_EPS = 5  # wire strain
BS_R = 6  # resistance [ohm]
NBS = 7


def brinson_constants(preset, sigma_cr_start_Pa: float = SIGMA_CR_START_PA,
                      sigma_cr_finish_Pa: float = SIGMA_CR_FINISH_PA) -> np.ndarray:
    """The packed constants from a preset (D25: the thermal strain α_A (T - T0) of the
    preset, ε_L = H, the critical stresses of Brinson)."""
    b = np.zeros(NB)
    b[B_EA], b[B_EM] = preset["E_A_Pa"], preset["E_M_Pa"]
    b[B_ALPHA] = preset["alpha_A_per_K"]
    b[B_EL], b[B_T0] = preset["H"], preset["T0_K"]
    b[B_CM], b[B_CA] = preset["C_M_Pa_per_K"], preset["C_A_Pa_per_K"]
    b[B_MS], b[B_MF] = preset["M_s_K"], preset["M_f_K"]
    b[B_AS], b[B_AF] = preset["A_s_K"], preset["A_f_K"]
    if not 0.0 <= sigma_cr_start_Pa < sigma_cr_finish_Pa:
        raise SmasenseError("the critical stresses of detwinning must satisfy 0 <= "
                            "sigma_cr_start_Pa < sigma_cr_finish_Pa")
    b[B_SCR_S], b[B_SCR_F] = sigma_cr_start_Pa, sigma_cr_finish_Pa
    b.setflags(write=False)
    return b


@njit(cache=True, inline="always")
def _cosine_progress(u):
    """Brinson's cosine law as progress through a zone: 0 at its start line (u = 0), 1 at
    its finish line (u = 1), flat outside."""
    u = min(max(u, 0.0), 1.0)
    return 0.5 * (1.0 - math.cos(math.pi * u))


@njit(cache=True, inline="always")
def detwin_progress(b, sigma, temp):
    """Detwinning (and stress-induced martensite above M_s): σ from σ_s^cr to σ_f^cr,
    the lines shifted by C_M (T - M_s) above M_s."""
    shift = b[B_CM] * max(temp - b[B_MS], 0.0)
    return _cosine_progress((sigma - shift - b[B_SCR_S]) / (b[B_SCR_F] - b[B_SCR_S]))


@njit(cache=True, inline="always")
def reverse_progress(b, sigma, temp):
    """Martensite to austenite: T - σ/C_A from A_s to A_f."""
    return _cosine_progress((temp - sigma / b[B_CA] - b[B_AS]) / (b[B_AF] - b[B_AS]))


@njit(cache=True, inline="always")
def twin_progress(b, temp):
    """Austenite to twinned martensite on cooling: T from M_s to M_f."""
    return _cosine_progress((b[B_MS] - temp) / (b[B_MS] - b[B_MF]))


@njit(cache=True, inline="always")
def _remaining(g_prev, g):
    """The factor by which what is left to transform shrinks as a zone's progress moves
    from ``g_prev`` to ``g`` (1 unless it moves forward)."""
    if g <= g_prev:
        return 1.0
    if g_prev >= 1.0 or g >= 1.0:
        return 0.0
    return (1.0 - g) / (1.0 - g_prev)


@njit(cache=True)
def kinetics(b, s_prev, sigma, temp, out):
    """ξ_S, ξ_T at (σ, T) reached from the state ``s_prev`` (a copy of it otherwise).

    A transformation moves only while (σ, T) moves forward through its zone -- the loading
    direction from the rates of σ and T, as in Banerjee's algorithm [51] -- and then the
    fraction left to transform shrinks as the zone's cosine progress does (D25): from the
    start of a zone to its finish this is Brinson's cosine law, and where a transformation
    starts inside its zone (after a reversal or a dead zone) ξ is continuous, which the
    cosine laws written with start values are not. Reverse: both martensites in
    proportion; detwinning: austenite and twinned martensite in proportion (ξ_T falls as
    Brinson's ξ_T0 - ξ_T0 (ξ_S - ξ_S0)/(1 - ξ_S0)); cooling below M_s: austenite to
    twinned martensite, at any stress (Brinson's Δ_T ξ)."""
    for i in range(NBS):
        out[i] = s_prev[i]
    out[BS_SIG], out[BS_T] = sigma, temp
    sig0, t0 = s_prev[BS_SIG], s_prev[BS_T]
    xs, xt = s_prev[BS_XS], s_prev[BS_XT]
    keep = _remaining(reverse_progress(b, sig0, t0), reverse_progress(b, sigma, temp))
    xs, xt = xs * keep, xt * keep
    left = _remaining(detwin_progress(b, sig0, t0), detwin_progress(b, sigma, temp))
    if left < 1.0:
        xt = xt * left
        xs = 1.0 - (1.0 - xs) * left
    austenite = max(1.0 - xs - xt, 0.0)
    xt += austenite * (1.0 - _remaining(twin_progress(b, t0), twin_progress(b, temp)))
    out[BS_XS] = min(max(xs, 0.0), 1.0)
    out[BS_XT] = min(max(xt, 0.0), 1.0 - out[BS_XS])
    return out


@njit(cache=True, inline="always")
def strain_of(b, s):
    """ε from σ, T and ξ: the constitutive law solved for the strain."""
    xi = s[BS_XS] + s[BS_XT]
    modulus = b[B_EA] + xi * (b[B_EM] - b[B_EA])
    return s[BS_SIG] / modulus + b[B_ALPHA] * (s[BS_T] - b[B_T0]) + b[B_EL] * s[BS_XS]


@njit(cache=True)
def _at_rest(q, delta):
    """(ε, dε/dδ, σ_eq, dσ_eq/dδ) of the V-wire at δ, (3.28), (3.32): its kinematics has no
    rates (the Brinson-type EKF is built on the V-wire only)."""
    return C.kinematics(q, delta, 0.0, 0.0, 0.0, 0.0)


@njit(cache=True)
def _residuals(b, q, s, v, mode, dt, temp, delta, out):
    """(heat balance in K, strain mismatch) of a step from ``s`` ending at (T, δ)."""
    eps_k, _, sig_eq, _ = _at_rest(q, delta)
    kinetics(b, s, sig_eq, temp, out)
    xi_n, xi = s[BS_XS] + s[BS_XT], out[BS_XS] + out[BS_XT]
    r = C.resistance(q, xi, temp, eps_k)[0]
    power = C._power(v, r, q[C.Q_R0], mode)[0]
    hn = q[C.Q_H0] + q[C.Q_H1] * (temp - q[C.Q_HOFF]) ** 2
    cv = q[C.Q_CVA] + xi_n * (q[C.Q_CVM] - q[C.Q_CVA])
    f1 = q[C.Q_VOL] * (cv * (temp - s[BS_T]) - q[C.Q_LATENT] * (xi - xi_n)) - dt * (
        power - hn * q[C.Q_ASURF] * (temp - q[C.Q_TA]))
    out[BS_X], out[BS_EPS], out[BS_R] = delta, eps_k, r
    return f1 / (q[C.Q_VOL] * cv), (eps_k - strain_of(b, out)) * 1e3


@njit(cache=True)
def brinson_step(b, q, s, v, mode, dt, out):
    """One step of the Brinson actuator: Newton on (T, δ) with finite-difference
    Jacobians and halving on the scaled residual. Returns 0, or -1 without convergence."""
    temp, delta = s[BS_T], s[BS_X]
    tmp = np.empty(NBS)
    r1, r2 = _residuals(b, q, s, v, mode, dt, temp, delta, out)
    merit = r1 * r1 + r2 * r2
    for _ in range(60):
        if abs(r1) < 1e-9 and abs(r2) < 1e-12:
            return 0
        ht, hd = 1e-6, 1e-9
        a1, a2 = _residuals(b, q, s, v, mode, dt, temp + ht, delta, tmp)
        c1, c2 = _residuals(b, q, s, v, mode, dt, temp, delta + hd, tmp)
        j11, j21 = (a1 - r1) / ht, (a2 - r2) / ht
        j12, j22 = (c1 - r1) / hd, (c2 - r2) / hd
        det = j11 * j22 - j12 * j21
        if det == 0.0 or not math.isfinite(det):
            return -1
        d_t = -(r1 * j22 - j12 * r2) / det
        d_d = -(j11 * r2 - j21 * r1) / det
        lam = 1.0
        for _ in range(30):
            n1, n2 = _residuals(b, q, s, v, mode, dt, temp + lam * d_t,
                                delta + lam * d_d, tmp)
            if n1 * n1 + n2 * n2 < merit or lam < 1e-6:
                break
            lam *= 0.5
        temp += lam * d_t
        delta += lam * d_d
        r1, r2 = _residuals(b, q, s, v, mode, dt, temp, delta, out)
        merit = r1 * r1 + r2 * r2
        if lam * abs(d_t) < 1e-10 and lam * abs(d_d) < 1e-13:
            return 0 if merit < 1e-12 else -1
    return -1


@njit(cache=True)
def _strain_mismatch(b, q, s, v, mode, dt, temp, delta, tmp):
    return _residuals(b, q, s, v, mode, dt, temp, delta, tmp)[1]


@njit(cache=True)
def _delta_at(b, q, s, v, mode, dt, temp, tmp):
    """δ of the strain balance at T by bisection (the mismatch falls as δ grows); the
    bracket grows from the step's start. Returns (δ, ok)."""
    x0, width = s[BS_X], 1e-4
    lo, hi = x0 - width, x0 + width
    f_lo = _strain_mismatch(b, q, s, v, mode, dt, temp, lo, tmp)
    f_hi = _strain_mismatch(b, q, s, v, mode, dt, temp, hi, tmp)
    n = 0
    while not (f_lo >= 0.0 >= f_hi):
        n += 1
        if n > 40:
            return x0, False
        width *= 2.0
        if f_lo < 0.0:
            lo = x0 - width
            f_lo = _strain_mismatch(b, q, s, v, mode, dt, temp, lo, tmp)
        else:
            hi = x0 + width
            f_hi = _strain_mismatch(b, q, s, v, mode, dt, temp, hi, tmp)
    for _ in range(90):
        mid = 0.5 * (lo + hi)
        if _strain_mismatch(b, q, s, v, mode, dt, temp, mid, tmp) > 0.0:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-15:
            break
    return 0.5 * (lo + hi), True


@njit(cache=True)
def _heat_imbalance(b, q, s, v, mode, dt, temp, tmp):
    delta, ok = _delta_at(b, q, s, v, mode, dt, temp, tmp)
    if not ok:
        return math.nan
    return _residuals(b, q, s, v, mode, dt, temp, delta, tmp)[0]


@njit(cache=True)
def brinson_solve_nested(b, q, s, v, mode, dt, out):
    """The step's fallback where Newton stalls on a zone's kink: bisection on T of the heat
    balance (it rises with T), with δ from the strain balance by bisection at each T.
    Returns 0, or -1."""
    tmp = np.empty(NBS)
    x0, width = s[BS_T], 0.5
    lo, hi = x0 - width, x0 + width
    f_lo = _heat_imbalance(b, q, s, v, mode, dt, lo, tmp)
    f_hi = _heat_imbalance(b, q, s, v, mode, dt, hi, tmp)
    n = 0
    while not (f_lo <= 0.0 <= f_hi):
        n += 1
        if n > 12 or not (math.isfinite(f_lo) and math.isfinite(f_hi)):
            return -1
        width *= 2.0
        if f_lo > 0.0:
            lo = x0 - width
            f_lo = _heat_imbalance(b, q, s, v, mode, dt, lo, tmp)
        else:
            hi = x0 + width
            f_hi = _heat_imbalance(b, q, s, v, mode, dt, hi, tmp)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        f_mid = _heat_imbalance(b, q, s, v, mode, dt, mid, tmp)
        if not math.isfinite(f_mid):
            return -1
        if f_mid > 0.0:
            hi = mid
        else:
            lo = mid
        if hi - lo < 1e-11:
            break
    temp = 0.5 * (lo + hi)
    delta, ok = _delta_at(b, q, s, v, mode, dt, temp, tmp)
    if not ok:
        return -1
    r1, r2 = _residuals(b, q, s, v, mode, dt, temp, delta, out)
    return 0 if abs(r1) < 1e-6 and abs(r2) < 1e-6 else -1


@njit(cache=True)
def brinson_advance(b, q, s, v, mode, dt, out):
    """A step of ``dt``: Newton, else the nested bisections. Returns 0, or -1."""
    if brinson_step(b, q, s, v, mode, dt, out) == 0:
        return 0
    return brinson_solve_nested(b, q, s, v, mode, dt, out)


@njit(cache=True)
def _detwinned_from_strain(b, sigma, temp, eps, xt):
    """ξ_S that makes the constitutive strain ``eps`` at (σ, T) with ξ_T given, by
    bisection (the strain rises with ξ_S); clipped to [0, 1 - ξ_T]. Returns (ξ_S, clipped)."""
    lo, hi = 0.0, max(1.0 - xt, 0.0)
    thermal = b[B_ALPHA] * (temp - b[B_T0])

    def excess(xs):
        modulus = b[B_EA] + (xs + xt) * (b[B_EM] - b[B_EA])
        return sigma / modulus + thermal + b[B_EL] * xs - eps

    if excess(lo) >= 0.0:
        return lo, excess(lo) > 0.0
    if excess(hi) <= 0.0:
        return hi, excess(hi) < 0.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if excess(mid) > 0.0:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi), False


@njit(cache=True)
def rebuild(b, q, s_ref, temp, sigma, out):
    """The state at (T, σ) on the history of ``s_ref`` (D16, D25): δ from the equilibrium
    at σ, ε from the kinematics, ξ_S from the constitutive law at that strain (ξ_T kept);
    a ξ_S outside [0, 1 - ξ_T] is clipped and σ re-solved from the strain balance."""
    for i in range(NBS):
        out[i] = s_ref[i]
    xt = s_ref[BS_XT]
    delta = C.coordinate_from_stress(q, sigma, s_ref[BS_X], 0.0, 0.0, 0.0, 0.0)
    eps = _at_rest(q, delta)[0]
    xs, clipped = _detwinned_from_strain(b, sigma, temp, eps, xt)
    if clipped:  # the strain the equilibrium asks for is out of the material's reach
        modulus = b[B_EA] + (xs + xt) * (b[B_EM] - b[B_EA])
        fixed = b[B_ALPHA] * (temp - b[B_T0]) + b[B_EL] * xs
        for _ in range(50):
            eps, d_eps, sig_eq, d_sig = _at_rest(q, delta)
            g = eps - sig_eq / modulus - fixed
            step = g / (d_eps - d_sig / modulus)
            delta -= step
            if abs(step) < 1e-14:
                break
        eps, _, sigma, _ = _at_rest(q, delta)
    out[BS_T], out[BS_SIG], out[BS_XS], out[BS_XT] = temp, sigma, xs, xt
    out[BS_X], out[BS_EPS] = delta, eps
    out[BS_R] = C.resistance(q, xs + xt, temp, eps)[0]
    return out


def initial_brinson_state(b, q, t_i: float, sigma_i: float) -> np.ndarray:
    """At rest: detwinned martensite (ξ_S = 1) under the initial stress, δ = 0."""
    s = np.zeros(NBS)
    s[BS_T], s[BS_SIG], s[BS_XS] = t_i, sigma_i, 1.0
    s[BS_X] = 0.0
    s[BS_EPS] = _at_rest(q, 0.0)[0]
    s[BS_R] = C.resistance(q, 1.0, t_i, s[BS_EPS])[0]
    return s


def simulate_brinson(b, q, s0, volts: np.ndarray, dt: float, mode: int = C.INPUT_TOTAL):
    """Run the Brinson actuator over per-step voltages (rows: the states after each step)."""
    states = np.empty((volts.size + 1, NBS))
    states[0] = s0
    for k, v in enumerate(volts):
        if brinson_advance(b, q, states[k], float(v), mode, dt, states[k + 1]) < 0:
            raise SmasenseError(f"Brinson actuator step {k} did not converge")
    return states


class BrinsonEKF(Estimator):
    """The EKF of Sec. 3.6 on [T, σ] over the Brinson-type actuator (a reconstruction of
    the filter of Gurung and Banerjee [84], D25). V-wire runs only."""

    name = "brinson-ekf"
    reports_prior = True

    def __init__(self, model: FilterModel, q_temperature: float = 0.05,
                 q_stress: float = 0.3e6, fd_temperature: float = 1e-3,
                 fd_stress: float = 1e3, calibrate: bool = True,
                 model_noise_ohm: float | None = None,
                 sigma_cr_start_Pa: float = SIGMA_CR_START_PA,
                 sigma_cr_finish_Pa: float = SIGMA_CR_FINISH_PA,
                 open_loop_gap_weight: float = BRINSON_OPEN_LOOP_GAP_WEIGHT):
        if not (math.isfinite(open_loop_gap_weight) and 0.0 <= open_loop_gap_weight <= 100.0):
            raise InputError("open_loop_gap_weight", None,
                             f"must lie in [0, 100], got {open_loop_gap_weight}")
        self.open_loop_gap_weight = float(open_loop_gap_weight)
        if model.system != "v-wire":
            raise SmasenseError(f"the Brinson-type EKF is built on the V-wire (the study's "
                                f"Sec. 3.9), not the {model.system}")
        self.b = brinson_constants(model.actuator.preset, sigma_cr_start_Pa,
                                   sigma_cr_finish_Pa)
        self.q_diag = np.array([q_temperature, q_stress]) ** 2
        self.fd = np.array([fd_temperature, fd_stress])
        super().__init__(model, calibrate, model_noise_ohm)

    def reset(self) -> None:
        m = self.model
        s0 = m.initial_state
        self.s = initial_brinson_state(self.b, m.q, float(s0[K.S_T]), float(s0[K.S_SIG]))
        self.x = np.array([self.s[BS_T], self.s[BS_SIG]])
        self.P = np.diag(1e-6 * self.x)  # Algorithm 1, Eq. (4.15)
        self.time = 0.0
        # the Brinson actuator on the voltage alone, beside the filter (D61)
        self.open_loop = np.array(self.s) if self.open_loop_gap_weight > 0.0 else None
        self.open_loop_restarts = 0
        self.backward_differences = 0  # Jacobian columns taken from the other side (D63)

    def _estimate(self, loglik: float = 0.0) -> StepEstimate:
        q = self.model.q
        d_sig = _at_rest(q, self.s[BS_X])[3]
        sd_sig = math.sqrt(max(self.P[1, 1], 0.0))
        return StepEstimate(self.time, float(self.s[BS_X]), sd_sig / d_sig,
                            float(self.s[BS_T]), math.sqrt(max(self.P[0, 0], 0.0)),
                            float(self.s[BS_SIG]), sd_sig, loglik=loglik)

    def _current(self) -> StepEstimate:
        return self._estimate()

    def _propagate(self, x, v_sma):
        m = self.model
        start = rebuild(self.b, m.q, self.s, x[0], x[1], np.empty(NBS))
        out = np.empty(NBS)
        if brinson_advance(self.b, m.q, start, v_sma, C.INPUT_WIRE, m.dt, out) < 0:
            raise SmasenseError(f"{self.name}: the Brinson actuator failed at t = "
                                f"{self.time:.4g} s")
        return out

    def _step(self, v_sma, r_sma, var_r) -> StepEstimate:
        m = self.model
        s_pred = self._propagate(self.x, v_sma)
        x_pred = np.array([s_pred[BS_T], s_pred[BS_SIG]])
        jac = np.empty((2, 2))
        for i in range(2):
            xp = self.x.copy()
            xp[i] += self.fd[i]
            try:
                s_i = self._propagate(xp, v_sma)
                step = self.fd[i]
            except SmasenseError:
                # D63: the model cannot step the point just past the mean (an edge of a
                # transformation zone): the backward difference, from the other side
                xp[i] -= 2.0 * self.fd[i]
                s_i = self._propagate(xp, v_sma)
                step = -self.fd[i]
                self.backward_differences += 1
            jac[:, i] = (np.array([s_i[BS_T], s_i[BS_SIG]]) - x_pred) / step
        p_pred = jac @ self.P @ jac.T + np.diag(self.q_diag)
        r0 = s_pred[BS_R]
        hm = np.zeros((1, 2))
        tmp = np.empty(NBS)
        for i in range(2):
            xp = x_pred.copy()
            xp[i] += self.fd[i]
            hm[0, i] = (rebuild(self.b, m.q, s_pred, xp[0], xp[1], tmp)[BS_R] - r0) / self.fd[i]
        innov = np.array([r_sma - r0])
        x_new, p_new, _, s_mat = joseph_update(x_pred, p_pred, innov, hm, np.array([[var_r]]))
        s_var = float(s_mat[0, 0])
        loglik = -0.5 * (innov[0] ** 2 / s_var + math.log(s_var) + LOG_2PI)
        self.s = rebuild(self.b, m.q, s_pred, x_new[0], x_new[1], np.empty(NBS))
        self.x, self.P = np.array([self.s[BS_T], self.s[BS_SIG]]), p_new
        est = self._estimate(loglik)
        est.output_prior = float(s_pred[BS_X])
        if self.open_loop is not None:
            ol = np.empty(NBS)
            if brinson_advance(self.b, m.q, self.open_loop, v_sma, C.INPUT_WIRE, m.dt, ol) < 0:
                ol = np.array(self.s)  # (the model failed there: restart from the mean)
                self.open_loop_restarts += 1
            self.open_loop = ol
            widen_by_gap(est, self.open_loop_gap_weight, ol[BS_X], ol[BS_T], ol[BS_SIG])
        return est

    def describe(self) -> dict:
        return {**super().describe(), "open_loop_gap_weight": self.open_loop_gap_weight,
                "open_loop_restarts": self.open_loop_restarts if self._ready else 0,
                "backward_differences": self.backward_differences if self._ready else 0}
