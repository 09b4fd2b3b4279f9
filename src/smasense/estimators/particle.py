"""Bootstrap particle filter (Sec. 4.3, Algorithm 1) and PF-h (Sec. 4.9, Eq. 4.20).

- Each particle is a full actuator state (D16), propagated by the compiled process
  model; process noise on T and σ is added after the step and the particle's internal
  state rebuilt consistently.
- PF-h: each particle also carries the factor c of h = c (h0 + h1 T²) and performs a random
  walk in it before the step (Eqs 4.20, 4.21) -- a switching one (:class:`CoolingPrior`):
  with the fan off, c walks tightly around 1 (the nominal natural convection, a few percent
  off at most); now and then a particle switches the fan on, jumps to a c drawn between
  1.15 and 3.5 and walks there more freely, until it switches off again. A plain Gaussian walk
  either cannot follow the abrupt change a fan makes or, where the resistance says nothing
  about temperature (martensite at rest), drifts; the switching walk keeps the prior of an
  unobserved c at "no fan" and still offers the weights particles that try one.
- Weights are kept as logarithms; the log-likelihood increment of each sample is
  logsumexp(log w + log p(y | x_i)) - logsumexp(log w).
- Resampling when the effective sample size falls below ``ess_threshold`` × N, with any
  scheme of :mod:`smasense.estimators.resampling` (multinomial as in Sec. 4.3.2).
- If every particle fails (no finite log-weight), the filter keeps its particles with equal
  weights, flags the sample ``recovered`` and goes on; it never returns NaN.
- Defensive injection (PF-h): the resistance cannot tell hot austenite from cooler,
  partly transformed wire, and once the particles have all taken one reading (say, a fan
  that is still on) the bootstrap proposal cannot bring the other back. A plain EKF runs
  alongside under the no-fan hypothesis, and at every step a small share of the particles
  (``injection_rate``) is redrawn from its posterior, with the fan off and the mean
  weight; when the wire is back in natural convection these particles fit and take over,
  otherwise they die at the next weighting. ``injection_rate=0`` gives the bootstrap PF-h.

Randomness: one ``numpy.random.Generator`` per filter, seeded; same seed, same estimates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import config as numba_config
from numba import njit, prange, set_num_threads

from ..errors import InputError, SmasenseError
from ..material import kernels as K
from ..systems import coupled as W
from .base import Estimator, StepEstimate, widen_by_gap
from .gaussian import LOG_2PI
from .kalman import C_MAX, C_MIN, H_REVERSION_S, KA_BOUNDS, ekf_step
from .model import PURE_SNAP, FilterModel, measured_resistance, reconstruct, step_state
from .resampling import get_resampler

MAX_THREADS = 1024  # a propagation on more cores than any machine has is a typo (D22)

# layout of the packed cooling prior (CoolingPrior.packed), read by the compiled walk
CP_START = 0  # probability that a fan is proposed to start in a sample (the proposal's)
CP_STOP = 1  # probability that a running fan stops in a sample
CP_WALK_OFF = 2  # std of log c per sample, fan off
CP_WALK_ON = 3  # ... fan on
CP_OFF_LO = 4  # log bounds of c with the fan off
CP_OFF_HI = 5
CP_ON_LO = 6  # ... with a fan
CP_ON_HI = 7
CP_START_LO = 8  # log bounds of the c a starting fan draws (log-uniform)
CP_START_HI = 9
CP_REVERSION = 10  # per-sample factor of log c's return to 0 with the fan off
CP_LOG_W_START = 11  # log prior/proposal of a proposed start
CP_LOG_W_STAY = 12  # ... of staying off
NCP = 13


@dataclass(frozen=True)
class CoolingPrior:
    """The switching random walk of c in h = c (h0 + h1 T²) (PF-h)."""

    on_rate_per_s: float = 0.05  # how often a fan may start, per second
    off_rate_per_s: float = 0.2  # a fan runs 5 s on average
    off_walk: float = 0.005  # std of log c per sample with the fan off
    on_walk: float = 0.02  # ... and with the fan on
    off_bounds: tuple[float, float] = (0.8, 1.25)
    on_bounds: tuple[float, float] = (1.15, C_MAX)
    on_start: tuple[float, float] = (1.15, 3.5)  # c drawn log-uniformly when a fan starts
    reversion_s: float = H_REVERSION_S  # an unobserved c with the fan off returns to 1
    # Fan starts are proposed at this rate and weighted by prior/proposal, so that the
    # filter tries a fan far more often than one is expected without changing the prior
    # (a rare fan would otherwise be found by a handful of particles at best).
    proposal_on_rate_per_s: float = 1.0

    def packed(self, dt: float) -> np.ndarray:
        """The prior for a sample period ``dt`` in the layout ``CP_*``."""
        p_on = -math.expm1(-self.on_rate_per_s * dt)
        q_on = max(-math.expm1(-self.proposal_on_rate_per_s * dt), p_on)
        out = np.empty(NCP)
        out[CP_START] = q_on
        out[CP_STOP] = -math.expm1(-self.off_rate_per_s * dt)
        out[CP_WALK_OFF], out[CP_WALK_ON] = self.off_walk, self.on_walk
        out[CP_OFF_LO], out[CP_OFF_HI] = math.log(self.off_bounds[0]), math.log(self.off_bounds[1])
        out[CP_ON_LO], out[CP_ON_HI] = math.log(self.on_bounds[0]), math.log(self.on_bounds[1])
        out[CP_START_LO], out[CP_START_HI] = (math.log(self.on_start[0]),
                                              math.log(self.on_start[1]))
        out[CP_REVERSION] = math.exp(-dt / self.reversion_s) if self.reversion_s > 0 else 1.0
        out[CP_LOG_W_START] = math.log(p_on / q_on)
        out[CP_LOG_W_STAY] = math.log1p(-p_on) - math.log1p(-q_on)
        return out


@njit(cache=True, inline="always")  # on the particle loop: inlined (D36)
def _reflect(u, lo, hi):
    for _ in range(8):
        if u < lo:
            u = 2.0 * lo - u
        elif u > hi:
            u = 2.0 * hi - u
        else:
            return u
    return min(max(u, lo), hi)


@njit(cache=True)
def cooling_walk(c, regime, prior, z, u_switch, u_start):
    """One step of the switching walk: returns (c, regime, log prior/proposal)."""
    if regime == 0:
        if u_switch < prior[CP_START]:
            log_c = prior[CP_START_LO] + u_start * (prior[CP_START_HI] - prior[CP_START_LO])
            return math.exp(log_c), 1, prior[CP_LOG_W_START]
        u = _reflect(prior[CP_REVERSION] * math.log(c) + prior[CP_WALK_OFF] * z,
                     prior[CP_OFF_LO], prior[CP_OFF_HI])
        return math.exp(u), 0, prior[CP_LOG_W_STAY]
    if u_switch < prior[CP_STOP]:
        return math.exp(_reflect(prior[CP_WALK_OFF] * z, prior[CP_OFF_LO], prior[CP_OFF_HI])), \
            0, 0.0
    return math.exp(_reflect(math.log(c) + prior[CP_WALK_ON] * z, prior[CP_ON_LO],
                             prior[CP_ON_HI])), 1, 0.0


# PF-h on a wire it was not built from (``pf-h-wire``, D28): the wire-level unknowns as
# particle parameters with priors of the sizes of the ``tolerance`` population's bands --
# the austenite/martensite resistivity ratio (two ±5 % bands: std 4 %), the rig's still-air
# convection (±20 %: log-std 0.1) and the batch shift of the transformation temperatures
# (±5 K uniform: std 3 K); each walks slowly so that a drifting rig is followed.
WIRE_PRIOR = {"p0_ka": 0.04, "p0_natural": 0.1, "q_natural": 0.002, "p0_shift_K": 3.0,
              "q_shift_K": 0.01, "p_delta_cv": 0.5, "companion_gap_weight": 0.0}  # (D57)

# the model-error scale a particle learns from the residuals (D35): a log-normal prior of
# std 0.5 and a walk of 0.02 per sample in log m, within MN_BOUNDS of the floor
MODEL_NOISE_LEARNING = {"p0_model_noise": 0.5, "q_model_noise": 0.02}

# D57: PF-h's band adds this share of the squared gap to its fan-free companion EKF, the
# smallest that held the truth in >= 85 % of the samples on a population set not judged
COMPANION_GAP_WEIGHT = 1.5

LOGLIK_FLOOR = -1e6  # the log-likelihood increment recorded for a sample no particle explains
# layout of a particle's parameters (the columns of ``pars``): c of h = c (h0 + h1 T²), the
# cooling regime (0 no fan, 1 a fan), k_A of the austenite resistivity, and c_n, the
# rig's natural convection against the preset's (D28): h = c_n c (h0 + h1 T²)
PP_C = 0
PP_REGIME = 1
PP_KA = 2
PP_CN = 3
PP_TS = 4  # the wire's shift of the transformation temperatures against the preset's [K]
PP_DCV = 5  # the ΔC_v of Θ (3.23) the particle's model form keeps: 0 or cv_M - cv_A (D28)
PP_MN = 6  # the particle's scale of the model-error floor on R_sma (D35)
NPP = 7
MN_BOUNDS = (0.5, 4.0)  # the scale of the model-error floor a particle may take (D35)
CN_BOUNDS = (0.6, 1.6)  # the rig's still-air convection against the preset's (D28)
TS_BOUND_K = 15.0  # |shift| of the transformation temperatures a particle may take (D28)
# layout of one sample's scalars (``sample``)
SM_V_SMA = 0  # input: the wire's voltage [V]
SM_DT = 1  # the step [s]
SM_R = 2  # the measured R_sma [ohm]
SM_VAR_R = 3  # its variance [ohm^2]
SM_WALK_H = 4  # 1: c walks (PF-h), 0: c stays
SM_FLOOR2 = 5  # the model-error floor's variance in SM_VAR_R [ohm^2] (D35)
NSM = 6


def propagate_particles(p, q, states, pars, prior, sample, noise, uniforms, q_std, out_states,
                        out_pars, loglik, scratch=None):
    """Step every particle on one core: the compiled :func:`propagate_block` over all of
    them, called from Python. Not a compiled kernel of its own: that would be one more
    library linking the whole actuator model, compiled (about 5 s) for one call (D39).
    ``scratch``: :func:`block_scratch` of one block, kept by the filter (else made here)."""
    p_i, tmp, mat, tan, sub = block_scratch(p, 1) if scratch is None else scratch
    return propagate_block(p, q, states, pars, prior, sample, noise, uniforms, q_std,
                           out_states, out_pars, loglik, 0, states.shape[0], p_i[0], tmp[0],
                           mat[0], tan[0], sub[0])


def one_block(scratch):
    """The rows of a one-block :func:`block_scratch`, as :func:`propagate_block` takes them
    (kept by the filter: no view is made per sample)."""
    return tuple(a[0] for a in scratch)


def block_scratch(p, n_blocks):
    """Scratch of each block of particles: its parameter vector (a copy of ``p`` that takes
    a particle's shift), the stepped state, the material's state and tangent, the state of
    a retried step. The block kernel allocates nothing (D41)."""
    return (np.empty((n_blocks, p.size)), np.empty((n_blocks, W.NW)),
            np.empty((n_blocks, K.NS)), np.empty((n_blocks, K.NT)), np.empty((n_blocks, W.NW)))


BLOCK = 32  # particles per parallel task: enough work to hide the scheduling


@njit(cache=True, parallel=True)
def propagate_particles_parallel(p, q, states, pars, prior, sample, noise, uniforms, q_std,
                                 out_states, out_pars, loglik):
    """Step every particle on every core numba is allowed (``numba.set_num_threads``), in
    blocks of ``BLOCK``. Each particle reads only its own row of the draws, which the
    filter's generator made before the call: the result is the same, bit for bit, for any
    number of threads."""
    n = states.shape[0]
    n_blocks = (n + BLOCK - 1) // BLOCK
    failed = np.zeros(n_blocks, dtype=np.int64)
    p_i = np.empty((n_blocks, p.size))
    tmp = np.empty((n_blocks, W.NW))
    mat = np.empty((n_blocks, K.NS))
    tan = np.empty((n_blocks, K.NT))
    sub = np.empty((n_blocks, W.NW))
    for b in prange(n_blocks):
        failed[b] = propagate_block(p, q, states, pars, prior, sample, noise, uniforms, q_std,
                                    out_states, out_pars, loglik, b * BLOCK,
                                    min(n, (b + 1) * BLOCK), p_i[b], tmp[b], mat[b], tan[b],
                                    sub[b])
    return failed.sum()


# allocates nothing (its scratch is the caller's): no reference counting (D41)
@njit(cache=True, _nrt=False)
def propagate_block(p, q, states, pars, prior, sample, noise, uniforms, q_std, out_states,
                    out_pars, loglik, lo, hi, p_i, tmp, mat, tan, sub):
    """Step particles lo..hi-1, add process noise, rebuild their states and weigh them by R_sma.

    ``states`` (N, NW) and ``pars`` (N, NPP) in, ``out_states``/``out_pars`` out; ``noise``
    (N, 4, 6 or 7) standard normals (T, σ, c, k_A, c_n, shift, log of the model-error scale),
    ``uniforms`` (N, 2) (a fan switch, its c); ``q_std``: the process noise of T, σ, (unused),
    k_A, log c_n, the shift [K], the log of the model-error scale. A particle's model-error
    scale m replaces the floor f in the variance of R_sma by m f (D35).
    A particle's shift s of the transformation temperatures enters as ρΔu0 + ρΔs0 s on
    each branch (the transformation at T + s of the shifted wire is that at T of the
    preset's, D28). Returns the number of particles whose step failed (their
    log-likelihood is -inf). ``p_i``, ``tmp``, ``mat``, ``tan``, ``sub``: the block's scratch
    (:func:`block_scratch`)."""
    for j in range(p.size):
        p_i[j] = p[j]
    fwd_u0, rev_u0 = K.P_FWD + K.B_RDU0, K.P_REV + K.B_RDU0
    fwd_s0, rev_s0 = p[K.P_FWD + K.B_RDS0], p[K.P_REV + K.B_RDS0]
    v_sma, dt, r_meas, var_r = sample[SM_V_SMA], sample[SM_DT], sample[SM_R], sample[SM_VAR_R]
    walk_h = sample[SM_WALK_H] != 0.0
    log_var = math.log(var_r) + LOG_2PI
    floor2 = sample[SM_FLOOR2]
    failed = 0
    for i in range(lo, hi):
        c_h = math.nan
        correction = 0.0
        out_pars[i, PP_C] = pars[i, PP_C]
        out_pars[i, PP_REGIME] = pars[i, PP_REGIME]
        out_pars[i, PP_KA] = pars[i, PP_KA]
        c_n = pars[i, PP_CN]
        if q_std[4] > 0.0:  # (noise has columns 4 and 5 only when they walk)
            c_n = math.exp(_reflect(math.log(c_n) + q_std[4] * noise[i, 4],
                                    math.log(CN_BOUNDS[0]), math.log(CN_BOUNDS[1])))
        out_pars[i, PP_CN] = c_n
        shift = pars[i, PP_TS]
        if q_std[5] > 0.0:
            shift = _reflect(shift + q_std[5] * noise[i, 5], -TS_BOUND_K, TS_BOUND_K)
        out_pars[i, PP_TS] = shift
        p_i[fwd_u0] = p[fwd_u0] + fwd_s0 * shift
        p_i[rev_u0] = p[rev_u0] + rev_s0 * shift
        p_i[K.P_DCV] = pars[i, PP_DCV]
        out_pars[i, PP_DCV] = pars[i, PP_DCV]
        m_n = pars[i, PP_MN]
        if q_std[6] > 0.0:  # (column 6 only when it walks)
            m_n = math.exp(_reflect(math.log(m_n) + q_std[6] * noise[i, 6],
                                    math.log(MN_BOUNDS[0]), math.log(MN_BOUNDS[1])))
        out_pars[i, PP_MN] = m_n
        if walk_h:
            c_h, reg, correction = cooling_walk(pars[i, PP_C], int(pars[i, PP_REGIME]), prior,
                                                noise[i, 2], uniforms[i, 0], uniforms[i, 1])
            out_pars[i, PP_C] = c_h
            out_pars[i, PP_REGIME] = reg
            c_h *= c_n
        elif c_n != 1.0:
            c_h = c_n
        st = step_state(p_i, q, states[i], v_sma, c_h, dt, tmp, mat, tan, sub)
        if st < 0:
            for j in range(W.NW):
                out_states[i, j] = states[i, j]
            loglik[i] = -math.inf
            failed += 1
            continue
        t_new = tmp[K.S_T] + q_std[0] * noise[i, 0]
        # mid-transformation the model's kinetics are what a real wire gets wrong: there
        # σ (and with it ξ) walks by q_std[7] instead of q_std[1] (D45)
        # (mid-transformation by the material's own edge of a pure phase)
        q_sig = q_std[7] if K._XI_EDGE < tmp[K.S_XI] < 1.0 - K._XI_EDGE else q_std[1]
        s_new = tmp[K.S_SIG] + q_sig * noise[i, 1]
        reconstruct(p_i, q, tmp, t_new, s_new, out_states[i], PURE_SNAP)
        if q_std[3] > 0.0:
            out_pars[i, PP_KA] = _reflect(pars[i, PP_KA] + q_std[3] * noise[i, 3], KA_BOUNDS[0],
                                          KA_BOUNDS[1])
        r_i = measured_resistance(q, out_states[i], out_pars[i, PP_KA])
        resid = r_meas - r_i
        if m_n == 1.0:
            loglik[i] = correction - 0.5 * (log_var + resid * resid / var_r)
        else:
            var_i = var_r + floor2 * (m_n * m_n - 1.0)
            loglik[i] = correction - 0.5 * (math.log(var_i) + LOG_2PI + resid * resid / var_i)
    return failed


def choose_without_replacement(rng: np.random.Generator, n: int, k: int) -> np.ndarray:
    """``rng.choice(n, size=k, replace=False)``, the same indices and the same draws. For one
    index that is one bounded integer: numpy's Floyd's algorithm draws one in [0, n - 1] and
    its shuffle of a single element draws nothing. That case, the common one at small N,
    costs a third of ``choice`` (its argument handling is most of a sample's injection)."""
    if k == 1:
        return np.array([rng.integers(0, n - 1, endpoint=True)])
    return rng.choice(n, size=k, replace=False)


@njit(cache=True)
def inject_particles(p, q, s_ref, t_mean, s_mean, l11, l21, l22, z, idx, u, w, states, pars,
                     logw, lse):
    """Defensive injection: the particles ``idx`` are rebuilt at (T, σ) drawn from the
    companion's posterior -- the mean plus its Cholesky factor (l11, l21, l22) times the
    standard normals ``z`` -- on its history ``s_ref``, with the fan off (c = 1), the wire
    parameters (k_A, c_n, the shift, the ΔC_v form, the model-error scale) of donors drawn
    from the weights ``w`` by the uniforms ``u``, and the mean weight of the set before they
    replace anything: ``lse``, the log-sum-exp of ``logw`` when the caller knows it (the one
    :func:`weigh` returned, D66), else NaN."""
    n = w.size
    cdf = np.empty(n)
    total = 0.0
    for i in range(n):
        total += w[i]
        cdf[i] = total
    for i in range(n):
        cdf[i] /= total
    donors = np.searchsorted(cdf, u, side="right")
    if math.isnan(lse):
        lse = _logsumexp_compiled(logw)
    mean_logw = lse - math.log(logw.size)
    given = np.empty((idx.shape[0], NPP))  # the donors' values before any is replaced
    for j in range(idx.shape[0]):
        for col in range(NPP):
            given[j, col] = pars[donors[j], col]
    for j in range(idx.shape[0]):
        i = idx[j]
        for col in (PP_KA, PP_CN, PP_TS, PP_DCV, PP_MN):
            pars[i, col] = given[j, col]
        sigma = s_mean + (z[j, 0] * l21 + z[j, 1] * l22)
        reconstruct(p, q, s_ref, t_mean + z[j, 0] * l11, sigma, states[i], PURE_SNAP)
        pars[i, PP_C] = 1.0
        pars[i, PP_REGIME] = 0.0
    for j in range(idx.shape[0]):
        logw[idx[j]] = mean_logw


@njit(cache=True, _nrt=False)  # (allocates nothing: D40)
def _logsumexp_compiled(a):
    m = -math.inf
    for v in a:
        if v > m:
            m = v
    if not math.isfinite(m):
        return m
    total = 0.0
    for v in a:
        total += math.exp(v - m)
    return m + math.log(total)


@njit(cache=True, _nrt=False)  # (allocates nothing: D40)
def weigh(logw, loglik, w):
    """Bayes' rule on log-weights, in place: ``logw`` becomes the normalised posterior
    log-weights (max 0), ``w`` the normalised weights. Returns (the log-likelihood
    increment of the measurement, the effective sample size, recovered, the log-sum-exp of
    the new ``logw``): see :func:`reweight`. The last is what :func:`_logsumexp_compiled`
    of the new ``logw`` gives, bit for bit (their maximum is 0, the sum is the same sum in
    the same order), so the injection need not take N exponentials again (D66)."""
    n = logw.size
    lse_prior = _logsumexp_compiled(logw)
    top = -math.inf
    for i in range(n):
        v = logw[i] + loglik[i]
        if math.isnan(v):
            v = -math.inf
        w[i] = v  # the posterior log-weight, for now
        if v > top:
            top = v
    if not math.isfinite(top):
        for i in range(n):
            logw[i] = 0.0
            w[i] = 1.0 / n
        return -math.inf, float(n), True, 0.0 + math.log(float(n))
    total = 0.0
    for i in range(n):
        logw[i] = w[i] - top
        w[i] = math.exp(logw[i])
        total += w[i]
    inc = top + math.log(total) - lse_prior
    sq = 0.0
    for i in range(n):
        w[i] /= total
        sq += w[i] * w[i]
    return inc, 1.0 / sq, False, 0.0 + math.log(total)


def reweight(logw: np.ndarray, loglik: np.ndarray):
    """Bayes' rule on log-weights: returns (normalised log-weights (max 0), the
    log-likelihood increment of the measurement, the effective sample size, recovered).

    If no particle has a finite posterior weight (every one failed, or every likelihood
    underflowed to -inf), the weights are reset to equal, ``recovered`` is True and the
    increment is -inf; nothing becomes NaN.
    """
    post = np.array(logw, dtype=float)
    inc, ess, recovered, _ = weigh(post, np.asarray(loglik, dtype=float), np.empty(post.size))
    return post, inc, ess, recovered


@njit(cache=True, _nrt=False)  # (allocates nothing: D40)
def weighted_moments(w, states, cols, out):
    """The weighted mean and standard deviation of the state columns ``cols``: row j of
    ``out`` is (mean, std) of column cols[j]."""
    n = w.size
    for j in range(cols.size):
        c = cols[j]
        mu = 0.0
        for i in range(n):
            mu += w[i] * states[i, c]
        var = 0.0
        for i in range(n):
            d = states[i, c] - mu
            var += w[i] * d * d
        out[j, 0] = mu
        out[j, 1] = math.sqrt(max(var, 0.0))


# layout of the companion EKF's constants (``companion_constants``), read by filter_sample
CC_H_REVERSION = 0  # the per-sample return of its c to 1 (unused: the companion has no h)
CC_IC = 1  # its column of c, -1 for none
CC_IK = 2  # ... of k_A
CC_DT = 3  # its sample period [s]
NCC = 4


# allocates nothing (its scratch is the caller's): no reference counting (D40, D64)
@njit(cache=True, _nrt=False)
def filter_sample(p, q, states, pars, prior, sample, noise, uniforms, q_std, out_states,
                  out_pars, loglik, p_i, tmp, mat, tan, sub, logw, w, cols, moments, ess_min,
                  companion, c_p, c_q, c_x, c_P, c_s, c_fd, c_q_diag, c_const, c_work,
                  c_status_work, c_x_new, c_P_new, c_s_new):
    """One sample of the filter on one core in one compiled call (D64):

    - the companion EKF's step from (``c_x``, ``c_P``, ``c_s``) into (``c_x_new``,
      ``c_P_new``, ``c_s_new``) if ``companion``
      (:func:`~smasense.estimators.kalman.ekf_step`, its constants in the layout ``CC_*``,
      its scratch ``c_work`` and ``c_status_work``);
    - every particle's step and log-likelihood (:func:`propagate_block`, all as one block);
    - Bayes' rule (:func:`weigh`);
    - when the effective sample size asks for no resampling (>= ``ess_min``), the
      estimate's moments of the new particles into ``moments`` (:func:`weighted_moments`).

    The same arithmetic as the four called one by one. Returns (the failed particle steps,
    the companion's status (< 0: its model failed, its buffers are not written), the
    log-likelihood increment, the effective sample size, recovered, whether ``moments``
    holds the estimate, the log-sum-exp of the new ``logw``)."""
    c_status = 0
    if companion:
        c_status = ekf_step(c_p, c_q, c_s, c_x, c_P, c_fd, c_q_diag, c_const[CC_H_REVERSION],
                            int(c_const[CC_IC]), int(c_const[CC_IK]), sample[SM_V_SMA],
                            c_const[CC_DT], sample[SM_R], sample[SM_VAR_R], c_x_new, c_P_new,
                            c_s_new, c_work, c_status_work)[0]
    # (the first index a variable, as the parallel kernel's: one compiled block, D32)
    failed = propagate_block(p, q, states, pars, prior, sample, noise, uniforms, q_std,
                             out_states, out_pars, loglik, np.int64(0), states.shape[0], p_i,
                             tmp, mat, tan, sub)
    inc, ess, recovered, lse = weigh(logw, loglik, w)
    fresh = ess >= ess_min
    if fresh:
        weighted_moments(w, out_states, cols, moments)
    return failed, c_status, inc, ess, recovered, fresh, lse


@njit(cache=True)
def gather_particles(idx, states, pars, out_states, out_pars):
    """Rows ``idx`` of the particle set into the spare buffers (a resampling)."""
    for i in range(idx.size):
        k = idx[i]
        for j in range(states.shape[1]):
            out_states[i, j] = states[k, j]
        for j in range(pars.shape[1]):
            out_pars[i, j] = pars[k, j]


def normalised(logw: np.ndarray) -> np.ndarray:
    w = np.exp(logw - np.max(logw))
    return w / w.sum()


class BootstrapFilter:
    """A bootstrap particle filter for any model, as an iterator: one ``next()`` per
    measurement (like the ``particles`` library), weights kept as logarithms.

    ``initial(rng, n)`` -> particles (n, d); ``transition(x, t, rng)`` -> particles;
    ``loglik(x, y, t)`` -> (n,) log p(y | x). Each step yields a dict with the weighted
    mean and standard deviation, the log-likelihood increment and the effective sample
    size. Used to check the particle machinery against the Kalman filter and against the
    ``particles`` library (benchmarks/compare_libraries.py).
    """

    def __init__(self, initial, transition, loglik, ys, n_particles: int = 1000,
                 resampling: str = "systematic", ess_threshold: float = 0.5, seed: int = 0):
        self.rng = np.random.default_rng(seed)
        self.transition, self.loglik = transition, loglik
        self.ys = ys
        self.resample = get_resampler(resampling)
        self.ess_threshold = ess_threshold
        self.x = np.asarray(initial(self.rng, n_particles), float)
        self.logw = np.zeros(n_particles)
        self.t = 0
        self.total_loglik = 0.0

    def __iter__(self):
        return self

    def __next__(self) -> dict:
        if self.t >= len(self.ys):
            raise StopIteration
        if self.t > 0:
            self.x = self.transition(self.x, self.t, self.rng)
        self.logw, inc, ess, recovered = reweight(self.logw, self.loglik(self.x, self.ys[self.t],
                                                                         self.t))
        self.total_loglik += inc
        w = normalised(self.logw)
        mean = w @ self.x
        std = np.sqrt(np.maximum(w @ (self.x - mean) ** 2, 0.0))
        if ess < self.ess_threshold * w.size:
            idx = self.resample(w, self.rng)
            self.x = self.x[idx]
            self.logw = np.zeros(w.size)
        self.t += 1
        return {"mean": mean, "std": std, "loglik": inc, "ess": ess, "recovered": recovered}




class ParticleFilter(Estimator):
    """Bootstrap PF on [T, σ] (``estimate_h=False``) or PF-h on [T, σ, h]."""

    def __init__(self, model: FilterModel, n_particles: int = 1000, estimate_h: bool = False,
                 resampling: str = "systematic", ess_threshold: float = 0.5, seed: int = 0,
                 q_temperature: float | None = None, q_stress: float = 0.1e6, q_h: float = 0.05,
                 p0_h: float = 0.02, cooling_prior: CoolingPrior | None = None,
                 injection_rate: float | None = None, p0_ka: float = 0.005,
                 q_ka: float = 1e-4, estimate_austenite_scale: bool = True,
                 calibrate: bool = True, model_noise_ohm: float | None = 0.2,
                 p0_natural: float = 0.0, q_natural: float = 0.0,
                 p0_shift_K: float = 0.0, q_shift_K: float = 0.0, p_delta_cv: float = 0.0,
                 p0_model_noise: float = 0.0, q_model_noise: float = 0.0,
                 q_stress_transforming: float | None = None, threads: int | None = None,
                 move_steps: int = 0, move_correlation: float = 0.9,
                 companion_gap_weight: float | None = None):
        if n_particles < 2:
            raise InputError("particles", None, f"must be >= 2, got {n_particles}")
        cores = numba_config.NUMBA_NUM_THREADS
        if threads is not None and not 1 <= int(threads) <= MAX_THREADS:
            raise InputError("threads", None, f"must be 1 to {MAX_THREADS}, got {threads}")
        # the cores the propagation runs on (D30): the estimates are the same for any count
        self.threads = cores if threads is None else min(int(threads), cores)
        self.name = "pf-h" if estimate_h else "pf"
        self.estimates_h = estimate_h
        self.n_particles = int(n_particles)
        self.resampling = resampling
        self._resample = get_resampler(resampling)
        self.ess_threshold = float(ess_threshold)
        self.seed = int(seed)
        with_ka = bool(estimate_austenite_scale)
        self.estimates_ka = with_ka
        spec = model.spec
        if q_temperature is None:
            # per system: the manipulator's stroke needs more (its registry spec says why);
            # the plain PF, which has no h to follow a fan or a wire's own, its own (D45)
            q_temperature = spec.process_noise_temperature_K
            if not estimate_h and spec.plain_pf_temperature_noise_K is not None:
                q_temperature = spec.plain_pf_temperature_noise_K
        if q_stress_transforming is None:
            # D45: the plain PF's σ walks faster mid-transformation; PF-h keeps the study's
            q_stress_transforming = q_stress if estimate_h else \
                spec.transforming_stress_noise_Pa
        for key, value in (("q_temperature", q_temperature), ("q_stress", q_stress),
                           ("q_stress_transforming", q_stress_transforming)):
            if not (math.isfinite(value) and value >= 0.0):
                raise InputError(key, None, f"must be a process noise >= 0, got {value!r}")
        self.p0_ka = p0_ka if with_ka else 0.0
        # the rig's still-air convection c_n (D28): a log-normal prior of std p0_natural,
        # a slow walk of q_natural per sample; p0_natural = q_natural = 0: the preset's h
        self.p0_natural, self.q_natural = float(p0_natural), float(q_natural)
        # the wire's shift of its transformation temperatures (D28): normal prior of std
        # p0_shift_K, a slow walk of q_shift_K per sample; 0, 0: the preset's temperatures
        self.p0_shift, self.q_shift = float(p0_shift_K), float(q_shift_K)
        # the open model form (D28): a share p_delta_cv of the particles keeps the ΔC_v term
        # of Θ that the preset leaves out (or the reverse, for a preset that keeps it)
        if not 0.0 <= p_delta_cv <= 1.0:
            raise InputError("p_delta_cv", None, f"must lie in [0, 1], got {p_delta_cv}")
        self.p_delta_cv = float(p_delta_cv)
        # how wrong the model is, as the data say (D35): each particle scales the model-error
        # floor by m, log-normal prior of std p0_model_noise, a walk of q_model_noise per
        # sample in log m; 0, 0: the floor as given
        for key, value in (("p0_model_noise", p0_model_noise), ("q_model_noise", q_model_noise)):
            if not (math.isfinite(value) and 0.0 <= value <= 2.0):
                raise InputError(key, None, f"must lie in [0, 2] (a log-std), got {value}")
        self.p0_model_noise, self.q_model_noise = float(p0_model_noise), float(q_model_noise)
        self.q_std = np.array([q_temperature, q_stress, q_h, q_ka if with_ka else 0.0,
                               self.q_natural, self.q_shift, self.q_model_noise,
                               q_stress_transforming])
        self.p0_h = p0_h  # std of the initial factor c
        self.cooling_prior = cooling_prior or CoolingPrior()
        self._prior = self.cooling_prior.packed(model.dt)
        self.injection_rate = (0.02 if estimate_h else 0.0) if injection_rate is None else float(
            injection_rate)
        # the MCMC move after resampling (D48): move_steps Metropolis-Hastings steps per
        # resampling on the sample's process-noise draws, proposed by a pCN walk of
        # correlation move_correlation (it keeps their N(0, I) prior: the acceptance is the
        # likelihood ratio alone); 0 steps: the bootstrap filter of the study
        if not (float(move_steps) == int(move_steps) and 0 <= int(move_steps) <= 100):
            raise InputError("move_steps", None, f"must be a whole number in 0..100, got "
                             f"{move_steps}")
        if not 0.0 <= move_correlation < 1.0:
            raise InputError("move_correlation", None,
                             f"must lie in [0, 1), got {move_correlation}")
        self.move_steps, self.move_correlation = int(move_steps), float(move_correlation)
        # the band covers the companion EKF's hypothesis too (D57): the reported variance of
        # δ (θ), T and σ adds companion_gap_weight x (the gap between the two estimates)²
        if companion_gap_weight is None:
            companion_gap_weight = COMPANION_GAP_WEIGHT if estimate_h else 0.0
        if not (math.isfinite(companion_gap_weight) and 0.0 <= companion_gap_weight <= 100.0):
            raise InputError("companion_gap_weight", None,
                             f"must lie in [0, 100], got {companion_gap_weight}")
        self.companion_gap_weight = float(companion_gap_weight)
        super().__init__(model, calibrate, model_noise_ohm)

    def reset(self) -> None:
        m = self.model
        n = self.n_particles
        self._p, self._q = m.p, m.q  # the model's packed arrays, for the per-sample calls
        self.rng = np.random.default_rng(self.seed)
        s0 = np.array(m.initial_state)  # (writable, as every other state the kernels see)
        # Algorithm 1: X_i = X_0 + sqrt(Q) randn, Q = 1e-6 diag(T_i, σ_i) (4.15)
        sd = np.sqrt(1e-6 * np.array([s0[K.S_T], s0[K.S_SIG]]))
        z = self.rng.standard_normal((n, 2))
        self.states = np.empty((n, W.NW))
        for i in range(n):
            reconstruct(self._p, self._q, s0, s0[K.S_T] + sd[0] * z[i, 0],
                        s0[K.S_SIG] + sd[1] * z[i, 1], self.states[i], PURE_SNAP)
        self.pars = np.zeros((n, NPP))  # c, the regime (no fan), k_A of each particle
        self.pars[:, PP_C] = 1.0
        if self.estimates_h:
            self.pars[:, PP_C] = np.clip(1.0 + self.p0_h * self.rng.standard_normal(n), C_MIN,
                                         C_MAX)
        self.pars[:, PP_KA] = np.clip(1.0 + self.p0_ka * self.rng.standard_normal(n),
                                      *KA_BOUNDS)
        self.pars[:, PP_CN] = 1.0
        if self.p0_natural > 0:
            self.pars[:, PP_CN] = np.clip(np.exp(self.p0_natural * self.rng.standard_normal(n)),
                                          *CN_BOUNDS)
        own = m.p[K.P_DCV]  # the preset's choice; the other form is cv_M - cv_A or 0
        other = float(m.q[W.Q_CVM] - m.q[W.Q_CVA]) if own == 0.0 else 0.0
        self.pars[:, PP_DCV] = own
        if self.p_delta_cv > 0:
            self.pars[self.rng.random(n) < self.p_delta_cv, PP_DCV] = other
        self.pars[:, PP_TS] = 0.0
        if self.p0_shift > 0:
            self.pars[:, PP_TS] = np.clip(self.p0_shift * self.rng.standard_normal(n),
                                          -TS_BOUND_K, TS_BOUND_K)
        self.pars[:, PP_MN] = 1.0
        if self.p0_model_noise > 0:
            self.pars[:, PP_MN] = np.clip(
                np.exp(self.p0_model_noise * self.rng.standard_normal(n)), *MN_BOUNDS)
        self.logw = np.zeros(n)
        # the buffers every step reuses: the spare particle set, draws, the likelihoods
        self._out_states = np.empty_like(self.states)
        self._out_pars = np.empty_like(self.pars)
        # the wire-level unknowns' draws only where they are estimated: without them the
        # random stream (and every estimate) is that of the study's PF
        wire = self.q_natural > 0 or self.q_shift > 0
        self._noise = np.empty((n, 7 if self.q_model_noise > 0 else 6 if wire else 4))
        self._uniforms = np.empty((n, 2))
        self._scratch = one_block(block_scratch(self._p, 1))
        self._sample = np.zeros(NSM)
        self._sample[SM_DT] = m.dt
        self._sample[SM_WALK_H] = 1.0 if self.estimates_h else 0.0
        self._sample[SM_FLOOR2] = self.model_noise_ohm**2
        self._loglik = np.empty(n)
        self._w = np.empty(n)
        if self.move_steps > 0:  # the ancestors a move restarts from, and its proposals
            self._anc_states = np.empty_like(self.states)
            self._anc_pars = np.empty_like(self.pars)
            self._prop_states = np.empty_like(self.states)
            self._prop_pars = np.empty_like(self.pars)
            self._prop_loglik = np.empty(n)
        self.moves_proposed = 0
        self.moves_accepted = 0
        # the columns the estimate reports: δ (θ), T, σ and, for PF-h, h
        self._moment_cols = np.array([W.W_X, K.S_T, K.S_SIG] + ([W.W_H] if self.estimates_h
                                                               else []), dtype=np.int64)
        self._moments = np.empty((self._moment_cols.size, 2))
        self.recoveries = 0
        self.failed_particle_steps = 0  # particles whose model step failed (weight 0)
        self.resamplings = 0
        self.injections = 0
        self.companion_failures = 0
        self.companion_failure = ""
        self.time = 0.0
        self._companion = None
        if self.injection_rate > 0:
            from .kalman import EKF

            # (its band is never read: no open loop beside it, D61)
            self._companion = EKF(m, estimate_h=False, calibrate=False,
                                  open_loop_gap_weight=0.0)
            self._companion.current()  # (its state exists from the start: D57's band reads it)
        # the one-core sample in one compiled call (D64): the companion's constants and the
        # buffers its next state is written into (swapped with its state at each sample);
        # without a companion, stand-ins of the same types that are never read
        self._serial = not (self.threads > 1 and n >= 2 * BLOCK)
        ekf = self._companion
        if ekf is not None:
            self._companion_constants = (ekf._p, ekf._q, ekf.fd, ekf.q_diag, np.array(
                [ekf.h_reversion, ekf.ic, ekf.ik, ekf._dt], dtype=float), ekf._work,
                ekf._work_status)
            self._companion_spare = (np.empty(ekf.n), np.empty((ekf.n, ekf.n)),
                                     np.empty(W.NW))
        self._no_companion = (self._p, self._q, np.zeros(2), np.zeros((2, 2)), np.zeros(W.NW),
                              np.zeros(2), np.zeros(2), np.zeros(NCC), np.zeros(1),
                              np.zeros(1, dtype=np.int64), np.zeros(2), np.zeros((2, 2)),
                              np.zeros(W.NW))
        self._ess_min = self.ess_threshold * n

    @property
    def hs(self) -> np.ndarray:
        """The factors c of h = c (h0 + h1 T²) of the particles."""
        return self.pars[:, PP_C]

    @property
    def kas(self) -> np.ndarray:
        """The austenite-resistivity scales k_A of the particles."""
        return self.pars[:, PP_KA]

    def _weights(self) -> np.ndarray:
        return normalised(self.logw)

    def _estimate(self, loglik=0.0, ess=None, resampled=False, recovered=False,
                  w=None, moments_ready=False) -> StepEstimate:
        """The estimate of the current particles (``moments_ready``: their moments are
        already in ``self._moments``, D64)."""
        w = self._weights() if w is None else w
        mom = self._moments
        if not moments_ready:
            weighted_moments(w, self.states, self._moment_cols, mom)
        # (the moments as floats: a numpy scalar per field costs more than the statistics)
        x, x_sd, t, t_sd, sig, sig_sd, *h = mom.ravel().tolist()
        h, h_sd = h if self.estimates_h else (math.nan, math.nan)
        # (positional: the fields in StepEstimate's order, a third cheaper than keywords)
        est = StepEstimate(self.time, x, x_sd, t, t_sd, sig, sig_sd, h, h_sd, loglik,
                           float(1.0 / np.sum(w * w)) if ess is None else ess, resampled,
                           recovered)
        if self.companion_gap_weight > 0.0 and self._companion is not None:
            s = self._companion.s
            widen_by_gap(est, self.companion_gap_weight, s.item(W.W_X), s.item(K.S_T),
                         s.item(K.S_SIG))
        return est

    def _current(self) -> StepEstimate:
        return self._estimate()

    def beliefs(self, members: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """``members`` particles picked by systematic positions (i + 1/2)/members on the
        weights' CDF: no random draw, so the filter's stream is untouched; each with its
        own model form (ΔC_v of Θ, transformation-temperature shift) and h scale, as
        ``propagate_block`` steps it."""
        self._ensure_ready()
        cdf = np.cumsum(self._weights())
        picks = np.minimum(np.searchsorted(cdf, (np.arange(members) + 0.5) / members * cdf[-1]),
                           self.n_particles - 1)
        fwd_u0, rev_u0 = K.P_FWD + K.B_RDU0, K.P_REV + K.B_RDU0
        out = []
        for i in picks:
            par = self.pars[i]
            p_i = self._p.copy()
            p_i[fwd_u0] += self._p[K.P_FWD + K.B_RDS0] * par[PP_TS]
            p_i[rev_u0] += self._p[K.P_REV + K.B_RDS0] * par[PP_TS]
            p_i[K.P_DCV] = par[PP_DCV]
            c_n = float(par[PP_CN])
            c = float(par[PP_C]) * c_n if self.estimates_h else (c_n if c_n != 1.0
                                                                  else math.nan)
            out.append((p_i, np.array(self.states[i]), c))
        return out

    def _inject(self, w: np.ndarray, lse: float = math.nan) -> None:
        """Redraw a few particles from the companion EKF's posterior (fan off, c = 1);
        ``w``: the current normalised weights, ``lse``: the log-sum-exp of the log-weights
        if known (NaN: computed, D66)."""
        ekf = self._companion
        n = self.n_particles
        k = int(self.rng.binomial(n, self.injection_rate))
        if k == 0:
            return
        idx = choose_without_replacement(self.rng, n, k)
        # the Cholesky factor of the companion's (T, σ) covariance, as LAPACK's dpotrf
        P = ekf.P
        a, b, c = P.item(0, 0), P.item(0, 1), P.item(1, 1)
        if not a > 0.0:
            return
        l11 = math.sqrt(a)
        l21 = b / l11
        d = c - l21 * l21
        if not d > 0.0:
            return
        z = self.rng.standard_normal((k, 2))
        # the wire's parameters are shared by every hypothesis: donors drawn from the
        # posterior by inverse CDF (what Generator.choice(n, k, p=w) does with these draws)
        u = self.rng.random(k)
        x = ekf.x
        inject_particles(self._p, self._q, ekf.s, x.item(0), x.item(1), l11, l21, math.sqrt(d), z,
                         idx, u, w, self.states, self.pars, self.logw, lse)
        self.injections += k

    def _drop_companion(self, exc: SmasenseError) -> None:
        """The companion's model failed: the PF goes on without injections, and describe()
        says when and why."""
        self.companion_failures += 1
        self.companion_failure = f"t = {self.time:.4g} s: {exc}"
        self._companion = None

    def _companion_args(self) -> tuple:
        """The companion EKF's arrays as :func:`filter_sample` takes them: its model, its
        state, its constants and the buffers its next state goes into."""
        ekf = self._companion
        if ekf is None:
            return (False, *self._no_companion)
        c_p, c_q, c_fd, c_q_diag, c_const, c_work, c_status = self._companion_constants
        return (True, c_p, c_q, ekf.x, ekf.P, ekf.s, c_fd, c_q_diag, c_const, c_work, c_status,
                *self._companion_spare)

    def _sample_one_core(self):
        """:func:`filter_sample` on this sample's draws: returns (failed particle steps, the
        increment, the ESS, recovered, whether the moments are the estimate's, the
        log-sum-exp of the log-weights); the particle sets and the companion's state and
        buffers swapped."""
        p_i, tmp, mat, tan, sub = self._scratch
        c_args = self._companion_args()
        failed, c_status, inc, ess, recovered, fresh, lse = filter_sample(
            self._p, self._q, self.states, self.pars, self._prior, self._sample, self._noise,
            self._uniforms, self.q_std, self._out_states, self._out_pars, self._loglik, p_i,
            tmp, mat, tan, sub, self.logw, self._w, self._moment_cols, self._moments,
            self._ess_min, *c_args)
        ekf = self._companion
        if ekf is not None:
            ekf.time = self.time
            if c_status < 0:
                self._drop_companion(ekf.failure("in the time update"))
            else:
                self._companion_spare = (ekf.x, ekf.P, ekf.s)
                ekf.x, ekf.P, ekf.s = c_args[-3:]
        self.states, self._out_states = self._out_states, self.states
        self.pars, self._out_pars = self._out_pars, self.pars
        return failed, inc, ess, recovered, fresh, lse

    def _sample_all_cores(self, v_sma, r_sma, var_r):
        """The same as :meth:`_sample_one_core`, the propagation on the filter's cores."""
        if self._companion is not None:
            try:
                self._companion.time = self.time
                self._companion.advance(v_sma, r_sma, var_r)
            except SmasenseError as exc:
                self._drop_companion(exc)
        failed = self._propagate(self.states, self.pars, self._noise, self._uniforms,
                                 self._out_states, self._out_pars, self._loglik)
        self.states, self._out_states = self._out_states, self.states
        self.pars, self._out_pars = self._out_pars, self.pars
        inc, ess, recovered, lse = weigh(self.logw, self._loglik, self._w)
        return failed, inc, ess, recovered, False, lse

    def _step(self, v_sma, r_sma, var_r) -> StepEstimate:
        n = self.n_particles
        # (the draws before the companion's step: it draws nothing, the stream is the same)
        self.rng.standard_normal(out=self._noise)
        self.rng.random(out=self._uniforms)
        sample = self._sample
        sample[SM_V_SMA], sample[SM_R], sample[SM_VAR_R] = v_sma, r_sma, var_r
        if self._serial:
            failed, inc, ess, recovered, fresh, lse = self._sample_one_core()
        else:
            failed, inc, ess, recovered, fresh, lse = self._sample_all_cores(v_sma, r_sma,
                                                                             var_r)
        self.failed_particle_steps += failed
        if recovered:
            self.recoveries += 1
        w = self._w
        resampled = False
        if ess < self._ess_min:
            idx = self._resample(w, self.rng)
            if self.move_steps > 0:  # the resampled particles' ancestors, before they go
                gather_particles(idx, self._out_states, self._out_pars, self._anc_states,
                                 self._anc_pars)
            # gather into the spare buffers: no new (N, state) array per resampling
            gather_particles(idx, self.states, self.pars, self._out_states, self._out_pars)
            self.states, self._out_states = self._out_states, self.states
            self.pars, self._out_pars = self._out_pars, self.pars
            self.logw[:] = 0.0
            w[:] = 1.0 / n
            lse = math.nan  # (the injection's mean weight from the reset ones, D66)
            resampled = True
            self.resamplings += 1
            if self.move_steps > 0:
                self._move(idx)
        # a sample no particle can explain has probability 0 under the model: it is
        # recorded at a finite floor and flagged ``recovered`` (files hold no -inf, D20)
        est = self._estimate(inc if math.isfinite(inc) else LOGLIK_FLOOR, ess, resampled,
                             recovered, w, fresh)
        if self._companion is not None:
            self._inject(w, lse)
        return est

    def _propagate(self, states, pars, noise, uniforms, out_states, out_pars, loglik) -> int:
        """One model step of every particle on the filter's cores (the same result for any
        count); returns the number of failed particle steps. (Every set it steps has the
        filter's N particles: the move's ancestors too.)"""
        if not self._serial:
            set_num_threads(self.threads)
            return propagate_particles_parallel(self._p, self._q, states, pars, self._prior,
                                                self._sample, noise, uniforms, self.q_std,
                                                out_states, out_pars, loglik)
        p_i, tmp, mat, tan, sub = self._scratch
        return propagate_block(self._p, self._q, states, pars, self._prior, self._sample, noise,
                               uniforms, self.q_std, out_states, out_pars, loglik, 0,
                               states.shape[0], p_i, tmp, mat, tan, sub)

    def _move(self, idx: np.ndarray) -> None:
        """Resample-move (Gilks & Berzuini 2001; D48): after resampling, particle i is a
        copy of a_i = idx[i], stepped from its ancestor by the draws w of a_i. Its target
        given the ancestor is N(w; 0, I) p(y | step(ancestor, w)). Each MH step proposes
        w' = ρ w + sqrt(1 - ρ²) ε, which leaves N(0, I) invariant, and accepts with the
        likelihood ratio; the fan's switch and start draws stay (its prior/proposal weight
        then cancels). Copies of one particle move apart, each to a step the sample
        supports: the diversity resampling took is given back without a new weight."""
        rho = self.move_correlation
        kick = math.sqrt(1.0 - rho * rho)
        noise = self._noise[idx]
        uniforms = self._uniforms[idx]
        loglik = self._loglik[idx]
        n = idx.size
        for _ in range(self.move_steps):
            proposal = rho * noise + kick * self.rng.standard_normal(noise.shape)
            self._propagate(self._anc_states, self._anc_pars, proposal, uniforms,
                            self._prop_states, self._prop_pars, self._prop_loglik)
            log_u = np.log(self.rng.random(n))
            with np.errstate(invalid="ignore"):  # (-inf - -inf: both failed, stay)
                accept = log_u < self._prop_loglik - loglik
            accept &= np.isfinite(self._prop_loglik)
            self.states[accept] = self._prop_states[accept]
            self.pars[accept] = self._prop_pars[accept]
            noise[accept] = proposal[accept]
            loglik[accept] = self._prop_loglik[accept]
            self.moves_proposed += n
            self.moves_accepted += int(accept.sum())

    def describe(self) -> dict:
        self._ensure_ready()  # (the particles' statistics exist once they are drawn)
        out = super().describe()
        out.update(particles=self.n_particles, threads=self.threads,
                   resampling=self.resampling,
                   ess_threshold=self.ess_threshold, seed=self.seed,
                   recoveries=self.recoveries, resamplings=self.resamplings,
                   failed_particle_steps=self.failed_particle_steps,
                   injection_rate=self.injection_rate, injections=self.injections,
                   move_steps=self.move_steps, move_correlation=self.move_correlation,
                   companion_gap_weight=self.companion_gap_weight,
                   move_acceptance=(self.moves_accepted / self.moves_proposed
                                    if self.moves_proposed else math.nan),
                   companion_failures=self.companion_failures,
                   companion_failure=self.companion_failure,
                   process_noise_temperature_K=float(self.q_std[0]),
                   process_noise_stress_Pa=float(self.q_std[1]),
                   process_noise_stress_transforming_Pa=float(self.q_std[7]),
                   natural_convection_factor=float(self._weights() @ self.pars[:, PP_CN]),
                   transformation_shift_K=float(self._weights() @ self.pars[:, PP_TS]),
                   delta_cv_share=float(self._weights() @ (self.pars[:, PP_DCV] != 0.0)),
                   model_noise_scale=float(self._weights() @ self.pars[:, PP_MN]),
                   estimates_austenite_scale=self.estimates_ka)
        return out
