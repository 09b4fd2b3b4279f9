"""Compiled 1-D return mapping (Sec. 2.5.1) for the three model variants of Ch. 2.

Everything here is a numba ``njit`` function over two flat float64 arrays, so that the
actuator simulators and particle filters can call it from their own compiled loops:

- ``p``: the packed material constants (layout ``P_*`` below, built by
  :func:`smasense.material.constants.MaterialConstants.packed`);
- a state vector (layout ``S_*``): stress, martensite fraction xi, transformation strain,
  the reversal history (xi_r, last transformation direction, Y_f amplitude) and the strain
  and temperature of the step that produced it.

The material-update contract (as in NEML): state at step n and the inputs (strain and
temperature, or stress and temperature) of step n+1 in; state at n+1 and the consistent
tangent out. The return value is the branch the step took (0 elastic, 1 forward A->M,
2 reverse M->A) or a negative error code (:data:`ERR_NO_CONVERGENCE`, :data:`ERR_INPUT`).

Why a bracketed Newton instead of the plain cutting plane of Eq. (2.27): in 1-D the
cutting-plane increment with the exact dσ/dξ *is* Newton's step on φ(ξ) at fixed strain,
and φ(ξ) is monotone on each branch. The cosine hardening has an infinite slope at ξ = 0
and ξ = 1, where Eq. (2.27) stalls (Δξ → 0); keeping a bracket and bisecting when a Newton
step leaves it makes the update converge from every state.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# ---------------------------------------------------------------------------------------
# layout of the packed constants ``p``
P_S_A = 0  # compliance of austenite 1/E_A [1/Pa]
P_DS = 1  # ΔS = 1/E_M - 1/E_A [1/Pa]
P_ALPHA_A = 2  # thermal expansion of austenite [1/K]
P_DALPHA = 3  # Δα [1/K]
P_H = 4  # maximum transformation strain [-]
P_T0 = 5  # reference temperature [K]
P_DCV = 6  # ΔC_v (volumetric) in Θ, 0 when the term is left out [J/(m^3 K)]
P_GAMMA = 7  # exponent of the exponential Y_f (2.20) [-]
P_HARD = 8  # hardening kind (HARD_*)
P_YIELD = 9  # yield-threshold kind (YIELD_*)
P_TOL = 10  # tolerance on φ, in units of P_PHI_SCALE
P_MAXIT = 11  # iteration cap of the return mapping
P_PHI_SCALE = 12  # H * 1 MPa: φ/P_PHI_SCALE is a driving stress in MPa [J/m^3]
P_FWD = 13  # first index of the forward-branch block
P_REV = 20  # first index of the reverse-branch block
NP = 27

# layout of one branch block (forward or reverse); the study's constants are branch
# specific because ρΔs0 = -C H uses C_M forward and C_A reverse (D15)
B_RDS0 = 0  # ρΔs0 [J/(m^3 K)]
B_RDU0 = 1  # ρΔu0 [J/m^3]
B_A3 = 2  # a3 [J/m^3]
B_K = 3  # Y1 + a4: the only combination of Y1 and a4 that enters φ (D13) [J/m^3]
B_C = 4  # coefficient of the hardening shape g(ξ) [J/m^3]
B_NA = 5  # smooth exponent on ξ (n1 forward, n3 reverse)
B_NB = 6  # smooth exponent on 1-ξ (n2 forward, n4 reverse)

HARD_POLYNOMIAL = 0
HARD_COSINE = 1
HARD_SMOOTH = 2

YIELD_CONSTANT = 0  # original Boyd-Lagoudas: Y_f = Y
YIELD_LINEAR = 1  # Eq. (2.18)
YIELD_EXPONENTIAL = 2  # Eq. (2.20)
YIELD_BRANCO = 3  # reconstruction of Branco et al. (D11)

# layout of the state vector
S_SIG = 0  # stress [Pa]
S_XI = 1  # martensite volume fraction [-]
S_EPS_T = 2  # transformation strain [-]
S_XI_R = 3  # ξ at the start of the current (last) transformation branch [-]
S_DIR = 4  # last transformation direction: +1 forward, -1 reverse, 0 none yet
S_AMP = 5  # amplitude of the Y_f shift of the last branch (Y2 ξ_r L(ξ_r) etc.) [J/m^3]
S_EPS = 6  # total strain [-]
S_T = 7  # temperature [K]
S_AMP_OPP = 8  # Branco only: amplitude anchoring the opposite branch at the last state
S_LAM = 9  # Λ of the last transforming step (defines the surface that step converged on)
S_AMP_S = 10  # S_AMP over L(ξ_r) of Y_f, fixed along the branch: kept, not recomputed (D52)
NS = 11

# tangent layout for strain-driven updates
T_DSIG_DEPS = 0
T_DSIG_DT = 1
T_DXI_DEPS = 2
T_DXI_DT = 3
# ... and for stress-driven updates
T_DEPS_DSIG = 0
T_DEPS_DT = 1
T_DXI_DSIG = 2
NT = 4

ELASTIC = 0
FORWARD = 1
REVERSE = 2
ELASTIC_ONLY = 3  # value of ``allowed``: no transformation in this update (a predictor)
ANY = 0  # value of ``allowed``: either branch
TRIAL = 4  # value of ``allowed``: only the branch the trial would take, the state unchanged
ERR_NO_CONVERGENCE = -1
ERR_INPUT = -2

_XI_EDGE = 1e-14  # ξ closer than this to 0 or 1 counts as fully transformed


# ---------------------------------------------------------------------------------------
@njit(cache=True)  # a loop: not inlined by numba (D36)
def _pow(x, n):
    """x**n, by repeated multiplication when n is a small whole number (the smooth
    hardening's exponents usually are; a general pow costs several times more)."""
    k = int(n)
    if k == n and 0 <= k <= 16:
        r = 1.0
        b = x
        while k > 0:
            if k & 1:
                r *= b
            b *= b
            k >>= 1
        return r
    return x**n


@njit(cache=True, inline="always")
def _cosine_shape(xi):
    """π - acos(2ξ - 1), exact at the branch ends without a call of acos (D50)."""
    u = 2.0 * xi - 1.0
    if u <= -1.0:
        return 0.0
    if u >= 1.0:
        return math.pi
    return math.pi - math.acos(u)


# hardening shape g(ξ) = ∂h_f/∂ξ - (a3 ± a4), Eqs (2.17), (4.6) and D12
@njit(cache=True, inline="always")
def hardening_slope(kind, c, na, nb, xi):
    if kind == HARD_POLYNOMIAL:
        return c * xi
    if kind == HARD_COSINE:
        return c * _cosine_shape(xi)
    return c * (_pow(xi, na) - _pow(1.0 - xi, nb))


@njit(cache=True, inline="always")
def hardening_curvature(kind, c, na, nb, xi):
    """dg/dξ; for the cosine form it is infinite at ξ = 0 and 1 (capped, finite)."""
    if kind == HARD_POLYNOMIAL:
        return c
    if kind == HARD_COSINE:
        q = xi * (1.0 - xi)
        return c / math.sqrt(max(q, 1e-300))
    return c * (na * _pow(xi, na - 1.0) + nb * _pow(1.0 - xi, nb - 1.0))


@njit(cache=True, inline="always")
def _cosine_parts(kind, xi):
    """The cosine form's π - acos(2ξ - 1) and sqrt(ξ(1 - ξ)) at ξ, shared by both branches
    (their coefficients alone differ; D50); (0, 1) for the other forms."""
    if kind == HARD_COSINE:
        return _cosine_shape(xi), math.sqrt(max(xi * (1.0 - xi), 1e-300))
    return 0.0, 1.0


@njit(cache=True, inline="always")
def _hardening_given(p, base, kind, xi, shape, root):
    """(g, g') of one branch at ξ, the cosine form's from :func:`_cosine_parts`."""
    c = p[base + B_C]
    if kind == HARD_COSINE:
        return c * shape, c / root
    return (hardening_slope(kind, c, p[base + B_NA], p[base + B_NB], xi),
            hardening_curvature(kind, c, p[base + B_NA], p[base + B_NB], xi))


# ---------------------------------------------------------------------------------------
# the ξ-dependence of Y_f: R(ξ) = L(ξ) / L(ξ_r), 1 at ξ = ξ_r, 0 where the branch ends;
# 1/L(ξ_r) is fixed along a step, so the iterations carry amp/L(ξ_r) and evaluate L alone
# (D47)
@njit(cache=True, inline="always")
def _yield_shape(ykind, gamma, xi, forward):
    """(L(ξ), dL/dξ) of the branch: exponential (2.20) or linear (2.18)."""
    if forward:
        if ykind == YIELD_EXPONENTIAL:
            # exp = expm1 + 1 to full precision (exp >= 1): one transcendental, not two
            em = math.expm1(gamma * (1.0 - xi))
            return em, -gamma * (em + 1.0)
        return 1.0 - xi, -1.0
    if ykind == YIELD_EXPONENTIAL:
        em = math.expm1(gamma * xi)
        return em, gamma * (em + 1.0)
    return xi, 1.0


@njit(cache=True, inline="always")
def _yield_scale(ykind, gamma, xi_r, forward):
    """1/L(ξ_r); 0 on a branch that starts where it ends (nothing left to transform)."""
    if (1.0 - xi_r if forward else xi_r) <= _XI_EDGE:
        return 0.0
    return 1.0 / _yield_shape(ykind, gamma, xi_r, forward)[0]


@njit(cache=True, inline="always")
def _yield_ratio(ykind, gamma, xi, xi_r, forward):
    """(R(ξ), dR/dξ) (the tests check the forms of Y_f on it)."""
    scale = _yield_scale(ykind, gamma, xi_r, forward)
    lv, dl = _yield_shape(ykind, gamma, xi, forward)
    return lv * scale, dl * scale


@njit(cache=True, inline="always")
def _scaled_amp(p, forward, xi_r, amp):
    """The Y_f amplitude over L(ξ_r): what φ's Y_f term multiplies L(ξ) by."""
    return amp * _yield_scale(int(p[P_YIELD]), p[P_GAMMA], xi_r, forward)


@njit(cache=True, inline="always")
def theta(p, base, sig, temp, xi, lam):
    """Thermodynamic force Θ of Eq. (3.23) on one branch, without the a4 term.

    Returns (Θ, ∂Θ/∂σ, ∂Θ/∂T). ``base`` is P_FWD or P_REV, ``lam`` the 1-D transformation
    direction Λ (H sgn σ forward, ε^t/ξ reverse).
    """
    kind = int(p[P_HARD])
    g = hardening_slope(kind, p[base + B_C], p[base + B_NA], p[base + B_NB], xi)
    return _theta_g(p, base, sig, temp, lam, g)


@njit(cache=True, inline="always")
def _theta_g(p, base, sig, temp, lam, g):
    """Θ of :func:`theta` with the hardening slope g(ξ) given."""
    dt = temp - p[P_T0]
    ds = p[P_DS]
    da = p[P_DALPHA]
    dcv = p[P_DCV]
    th = (
        sig * lam
        + 0.5 * sig * sig * ds
        + sig * da * dt
        + p[base + B_RDS0] * temp
        - p[base + B_RDU0]
        - g
        - p[base + B_A3]
    )
    dth_dsig = lam + ds * sig + da * dt
    dth_dt = sig * da + p[base + B_RDS0]
    if dcv != 0.0:
        lnr = math.log(temp / p[P_T0])
        th -= dcv * (dt - temp * lnr)
        dth_dt += dcv * lnr
    return th, dth_dsig, dth_dt


@njit(cache=True, inline="always")
def _phi_scaled(p, forward, sig, temp, xi, lam, amp_s):
    """Transformation function φ (2.13) of one branch and its partial derivatives, with
    the branch's Y_f amplitude given over L(ξ_r) (:func:`_scaled_amp`).

    Returns (φ, ∂φ/∂σ, ∂φ/∂T, ∂φ/∂ξ, ∂Θ/∂σ).
    """
    base = P_FWD if forward else P_REV
    kind = int(p[P_HARD])
    g = hardening_slope(kind, p[base + B_C], p[base + B_NA], p[base + B_NB], xi)
    gp = hardening_curvature(kind, p[base + B_C], p[base + B_NA], p[base + B_NB], xi)
    lv, dl = _yield_shape(int(p[P_YIELD]), p[P_GAMMA], xi, forward)
    return _phi_given(p, forward, sig, temp, lam, amp_s, g, gp, lv, dl)


@njit(cache=True, inline="always")
def _phi_given(p, forward, sig, temp, lam, amp_s, g, gp, lv, dl):
    """φ of :func:`_phi_scaled` with the ξ-dependent parts given: the hardening slope g
    and curvature g', and L(ξ) and dL/dξ of Y_f (D50)."""
    base = P_FWD if forward else P_REV
    th, dth_dsig, dth_dt = _theta_g(p, base, sig, temp, lam, g)
    yf = p[base + B_K] + amp_s * lv
    if forward:
        return th - yf, dth_dsig, dth_dt, -gp - amp_s * dl, dth_dsig
    return -th - yf, -dth_dsig, -dth_dt, gp - amp_s * dl, dth_dsig


@njit(cache=True, inline="always")
def _phi(p, forward, sig, temp, xi, lam, xi_r, amp):
    """φ (2.13) of one branch with its history (ξ_r, Y_f amplitude): see :func:`_phi_scaled`."""
    return _phi_scaled(p, forward, sig, temp, xi, lam, _scaled_amp(p, forward, xi_r, amp))


@njit(cache=True, inline="always")
def _lambda(p, forward, sig, xi, eps_t):
    if forward:
        return p[P_H] if sig >= 0.0 else -p[P_H]
    if xi > 0.0:
        return eps_t / xi
    return p[P_H]


@njit(cache=True, inline="always")
def _new_branch_amp(p, forward, xi_start, s, g_start):
    """Y_f amplitude of a branch that starts at ξ = xi_start (recomputed at each reversal),
    given the branch's hardening slope there, g_start = g(ξ_start).

    Modified model: the amplitudes Y2 ξ_r L_f(ξ_r) and Y3 (1-ξ_r) L_r(ξ_r) of Eqs (2.19),
    (2.21), (4.7), written for any hardening as g_f(0) - g_f(ξ_r) and g_r(ξ_r) - g_r(1)
    (conditions 6 and 7 of Sec. 2.4). Branco reconstruction: the amplitude that puts the
    last transforming state on the new branch's surface (stored in S_AMP_OPP).
    """
    ykind = int(p[P_YIELD])
    if ykind == YIELD_CONSTANT:
        return 0.0
    if ykind == YIELD_BRANCO:
        if s[S_DIR] != 0.0 and xi_start > _XI_EDGE and xi_start < 1.0 - _XI_EDGE:
            return s[S_AMP_OPP]
        return 0.0
    kind = int(p[P_HARD])
    # g(0) - g(ξ_r) forward, g(ξ_r) - g(1) reverse: written once, not per branch (D39)
    b = P_FWD if forward else P_REV
    g_end = hardening_slope(kind, p[b + B_C], p[b + B_NA], p[b + B_NB],
                            0.0 if forward else 1.0)
    return g_end - g_start if forward else g_start - g_end


@njit(cache=True, inline="always")
def _branch_history(p, forward, s):
    """(ξ_r, amplitude) that a step on this branch would use, given the state s: see
    :func:`_branch_history_g`."""
    base = P_FWD if forward else P_REV
    g = hardening_slope(int(p[P_HARD]), p[base + B_C], p[base + B_NA], p[base + B_NB],
                        s[S_XI])
    return _branch_history_g(p, forward, s, g)


@njit(cache=True, inline="always")
def _branch_history_g(p, forward, s, g):
    """(ξ_r, amplitude) that a step on this branch would use, given the state s and the
    branch's hardening slope g at its ξ (the trial's, D50).

    A new branch of the modified model starts at a partial ξ_r with the phase-diagram
    amplitude, raised if needed so that the reversal state lies on or inside the new
    surface (φ(state) <= 0). Without this containment the new threshold could leave the
    state outside it where σ_As > σ_Ms (e.g. Table 4.3 above 350 K), both surfaces would be
    violated at once and the step's solution would not be unique; with it such a reversal
    transforms at once, the only reading consistent with a threshold (docs/material.md).
    """
    direction = 1.0 if forward else -1.0
    if s[S_DIR] == direction:
        return s[S_XI_R], s[S_AMP]
    xi = s[S_XI]
    amp = _new_branch_amp(p, forward, xi, s, g)
    ykind = int(p[P_YIELD])
    if (ykind == YIELD_LINEAR or ykind == YIELD_EXPONENTIAL) and _XI_EDGE < xi < 1.0 - _XI_EDGE:
        lam = _lambda(p, forward, s[S_SIG], xi, s[S_EPS_T])
        base = P_FWD if forward else P_REV
        th = _theta_g(p, base, s[S_SIG], s[S_T], lam, g)[0]  # one copy of Θ (D39)
        need = (th if forward else -th) - p[base + B_K]
        if need > amp:
            amp = need
    return xi, amp


@njit(cache=True, inline="always")
def _branch_residual(p, forward, strain_driven, x_in, temp, s, lam, amp_s, x):
    """φ at ξ = x along the step's constraint, with its total derivative dφ/dξ.

    Strain held: σ(ξ) = (ε - α(ξ)(T-T0) - ε^t_n - Λ(ξ-ξ_n)) / S(ξ), so dσ/dξ = -(∂Θ/∂σ)/S
    (the cutting-plane direction of Eq. 2.24). Stress held: dφ/dξ = ∂φ/∂ξ.
    Returns (φ, dφ/dξ, σ, ∂φ/∂σ, ∂φ/∂T, ∂φ/∂ξ, ∂Θ/∂σ).
    """
    s_x = p[P_S_A] + x * p[P_DS]
    if strain_driven:
        dt = temp - p[P_T0]
        thermal = (p[P_ALPHA_A] + x * p[P_DALPHA]) * dt
        sig = (x_in - thermal - s[S_EPS_T] - lam * (x - s[S_XI])) / s_x
    else:
        sig = x_in
    f, fs, ft, fx, dth = _phi_scaled(p, forward, sig, temp, x, lam, amp_s)
    dfdx = fs * (-dth / s_x) + fx if strain_driven else fx
    return f, dfdx, sig, fs, ft, fx, dth


# the functions on the update's path allocate nothing: compiled without numba's reference
# counting (``_nrt=False``), they skip an atomic increment and decrement of every array they
# are passed (D40)
@njit(cache=True, _nrt=False)
def _solve_branch(p, forward, strain_driven, x_in, temp, s, lam, amp_s, f0, dfdx0):
    """Find ξ on [ξ_n, 1] (forward) or [0, ξ_n] (reverse) where φ = 0.

    Newton's method in ξ inside a bracket that shrinks with every evaluation; a step that
    leaves the bracket or does not halve the previous one is replaced by bisection. φ(ξ) is
    monotone on each branch, so the bracket always holds the root. Returns
    (status, ξ, σ, φ, ∂φ/∂σ, ∂φ/∂T, ∂φ/∂ξ, ∂Θ/∂σ, saturated).
    """
    tol = p[P_TOL] * p[P_PHI_SCALE]
    maxit = int(p[P_MAXIT])
    x_end = 1.0 if forward else 0.0
    lo = s[S_XI]  # side where φ > 0
    hi = x_end  # side where φ < 0 once the end is known not to be saturated
    end_checked = False
    x = lo
    x_new = lo
    step_old = 1.0
    # one evaluation of φ per pass, at x or (``probing``) at the end of the branch: one
    # inlined copy of the residual, not two (D39)
    probing = False
    f_prev = math.inf
    it = 0
    while it < maxit:
        if it == 0 and not probing:
            # the trial already evaluated φ and its slope at ξ_n
            f, dfdx = f0, dfdx0
            sig = 0.0
            fs = ft = fx = dth = 0.0
        else:
            f, dfdx, sig, fs, ft, fx, dth = _branch_residual(
                p, forward, strain_driven, x_in, temp, s, lam, amp_s,
                x_end if probing else x)
        if probing:
            probing = False
            if f >= 0.0:
                return 0, x_end, sig, f, fs, ft, fx, dth, True
            end_checked = True
        else:
            if it > 0 and abs(f) <= tol:
                return 0, x, sig, f, fs, ft, fx, dth, False
            if f > 0.0:
                lo = x
            else:
                hi = x
                end_checked = True
            if it > 0 and abs(hi - lo) <= 4e-16 * max(1.0, abs(x)):
                return 0, x, sig, f, fs, ft, fx, dth, False
            x_new = x - f / dfdx if dfdx != 0.0 and math.isfinite(dfdx) else 0.5 * (lo + hi)
            # probed on slow progress only: Newton from one side never learns the end (D47)
            slow = it >= 2 and abs(f) > 0.25 * abs(f_prev)
            f_prev = f
            if not end_checked and ((x_new - x_end) * (x_end - s[S_XI]) >= 0.0 or slow):
                # the step reaches past the end of the branch (or progress is slow, as near
                # the cosine form's infinite slope): is the branch saturated?
                probing = True
                continue
        a = min(lo, hi)
        b = max(lo, hi)
        if not (a < x_new < b) or abs(x_new - x) > 0.5 * step_old:
            x_new = 0.5 * (lo + hi)
        step_old = abs(x_new - x)
        x = x_new
        it += 1
    return ERR_NO_CONVERGENCE, x, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False


@njit(cache=True, _nrt=False)
def _elastic_tangent(p, xi, out_tan, strain_driven):
    s_x = p[P_S_A] + xi * p[P_DS]
    alpha = p[P_ALPHA_A] + xi * p[P_DALPHA]
    if strain_driven:
        out_tan[T_DSIG_DEPS] = 1.0 / s_x
        out_tan[T_DSIG_DT] = -alpha / s_x
    else:
        out_tan[T_DEPS_DSIG] = s_x
        out_tan[T_DEPS_DT] = alpha
    out_tan[T_DXI_DEPS] = 0.0
    out_tan[T_DXI_DT] = 0.0


@njit(cache=True, _nrt=False)
def _loading_direction(p, s, f_fwd, f_rev, lam_f, lam_r, as_f, as_r, temp):
    """Both surfaces violated (possible where σ_As > σ_Ms, e.g. Table 2.1): take the branch
    whose φ the step increased most from the state n, i.e. the direction of loading."""
    t_n = s[S_T] if s[S_T] > 0.0 else temp
    xi = s[S_XI]
    fn_fwd = fn_rev = 0.0
    for k in range(2):  # one inlined copy of φ, not two (D39)
        fwd = k == 0
        fn = _phi_scaled(p, fwd, s[S_SIG], t_n, xi, lam_f if fwd else lam_r,
                         as_f if fwd else as_r)[0]
        if fwd:
            fn_fwd = fn
        else:
            fn_rev = fn
    return (f_fwd - fn_fwd) >= (f_rev - fn_rev)


@njit(cache=True, _nrt=False)
def finish_transformation(p, s, out, forward, xi_new, sig, eps, temp, lam, amp, amp_s):
    """Write a transforming step's end state into ``out`` (a copy of ``s``): the new ξ,
    ε^t, σ, ε, T, the Λ of the step, and the reversal history (ξ_r, direction and Y_f
    amplitude of a branch that starts here, and that amplitude over L(ξ_r), ``amp_s``;
    Branco: the anchor of the opposite branch)."""
    xi = s[S_XI]
    et_new = s[S_EPS_T] + lam * (xi_new - xi)
    out[S_SIG] = sig
    out[S_XI] = xi_new
    out[S_EPS_T] = et_new
    out[S_EPS] = eps
    out[S_T] = temp
    out[S_LAM] = lam
    direction = 1.0 if forward else -1.0
    if s[S_DIR] != direction:
        out[S_XI_R] = xi
        out[S_DIR] = direction
        out[S_AMP] = amp
        out[S_AMP_S] = amp_s
    if int(p[P_YIELD]) == YIELD_BRANCO:
        # anchor the opposite branch at this state: φ_opposite(this state) = 0
        opposite = not forward
        base = P_FWD if opposite else P_REV
        lam_o = _lambda(p, opposite, sig, xi_new, et_new)
        th = theta(p, base, sig, temp, xi_new, lam_o)[0]  # one copy of Θ (D39)
        out[S_AMP_OPP] = (th if opposite else -th) - p[base + B_K]


@njit(cache=True, _nrt=False)
def material_update(p, s, x_in, temp, out, out_tan, strain_driven, allowed):
    """The material update; ``allowed`` restricts it to one branch (FORWARD, REVERSE) or
    to no transformation (ELASTIC_ONLY), for system solvers that pick the branch first;
    ANY: either. TRIAL returns the branch a thermo-elastic trial at (x_in, temp) would
    take (ELASTIC, FORWARD or REVERSE: the predictor of the return mapping); ``out`` is
    then a copy of ``s`` with, for a transforming branch, the Λ, ξ_r and Y_f amplitude a
    step on it uses in S_LAM, S_XI_R, S_AMP and S_AMP_S (one function, not a second copy,
    D39).

    Callers in compiled code pass ``strain_driven`` and ``allowed`` as variables
    (``np.bool_(True)``, ``np.int64(ANY)``), never as literals: numba compiles one version
    per literal value, and this is the model's largest function (D32)."""
    for i in range(NS):
        out[i] = s[i]
    if not (math.isfinite(x_in) and math.isfinite(temp)) or temp <= 0.0:
        return ERR_INPUT
    xi = s[S_XI]
    et = s[S_EPS_T]
    s_x = p[P_S_A] + xi * p[P_DS]
    alpha = p[P_ALPHA_A] + xi * p[P_DALPHA]
    dt = temp - p[P_T0]
    if strain_driven:
        sig_tr = (x_in - alpha * dt - et) / s_x
    else:
        sig_tr = x_in
    if allowed == ELASTIC_ONLY:
        out[S_SIG] = sig_tr
        out[S_EPS] = sig_tr * s_x + alpha * dt + et if not strain_driven else x_in
        out[S_T] = temp
        _elastic_tangent(p, xi, out_tan, strain_driven)
        return ELASTIC
    tol = p[P_TOL] * p[P_PHI_SCALE]

    neg_inf = -math.inf
    f_fwd = neg_inf
    f_rev = neg_inf
    d_fwd = 0.0
    d_rev = 0.0
    lam_f = _lambda(p, True, sig_tr, xi, et)
    lam_r = _lambda(p, False, sig_tr, xi, et)
    xr_f = xr_r = amp_f = amp_r = as_f = as_r = 0.0
    both = allowed == ANY or allowed == TRIAL
    # the two branches written out: in a loop the branch is no constant inside φ (D39)
    # both branches at the one ξ of the state: their hardening, and each branch's L(ξ),
    # which is also L(ξ_r) of a branch that starts here, computed once (D50)
    kind = int(p[P_HARD])
    shape, root = _cosine_parts(kind, xi)
    ykind = int(p[P_YIELD])
    gamma = p[P_GAMMA]
    if xi < 1.0 - _XI_EDGE and (both or allowed == FORWARD):
        g_f, gp_f = _hardening_given(p, P_FWD, kind, xi, shape, root)
        xr_f, amp_f = _branch_history_g(p, True, s, g_f)
        lv, dl = _yield_shape(ykind, gamma, xi, True)
        if s[S_DIR] == 1.0:  # the branch goes on: its scaled amplitude is kept (D52)
            as_f = s[S_AMP_S]
        else:  # a branch that starts here: L(ξ_r) = L(ξ)
            as_f = amp_f * (0.0 if 1.0 - xi <= _XI_EDGE else 1.0 / lv)
        f_fwd, fs, ft, fx, dth = _phi_given(p, True, sig_tr, temp, lam_f, as_f, g_f, gp_f,
                                            lv, dl)
        d_fwd = fs * (-dth / s_x) + fx if strain_driven else fx
    if xi > _XI_EDGE and (both or allowed == REVERSE):
        g_r, gp_r = _hardening_given(p, P_REV, kind, xi, shape, root)
        xr_r, amp_r = _branch_history_g(p, False, s, g_r)
        lv, dl = _yield_shape(ykind, gamma, xi, False)
        if s[S_DIR] == -1.0:
            as_r = s[S_AMP_S]
        else:
            as_r = amp_r * (0.0 if xi <= _XI_EDGE else 1.0 / lv)
        f_rev, fs, ft, fx, dth = _phi_given(p, False, sig_tr, temp, lam_r, as_r, g_r, gp_r,
                                            lv, dl)
        d_rev = fs * (-dth / s_x) + fx if strain_driven else fx

    if f_fwd <= tol and f_rev <= tol:
        if allowed == TRIAL:
            return ELASTIC
        out[S_SIG] = sig_tr
        out[S_EPS] = sig_tr * s_x + alpha * dt + et if not strain_driven else x_in
        out[S_T] = temp
        _elastic_tangent(p, xi, out_tan, strain_driven)
        return ELASTIC

    forward = f_fwd > tol
    if f_fwd > tol and f_rev > tol:
        forward = _loading_direction(p, s, f_fwd, f_rev, lam_f, lam_r, as_f, as_r, temp)

    if forward:
        lam, xi_r, amp, amp_s, f0, dfdx0 = lam_f, xr_f, amp_f, as_f, f_fwd, d_fwd
    else:
        lam, xi_r, amp, amp_s, f0, dfdx0 = lam_r, xr_r, amp_r, as_r, f_rev, d_rev
    if allowed == TRIAL:
        # what a step on that branch uses: Λ and the branch's history (ξ_r, amplitude)
        out[S_LAM], out[S_XI_R], out[S_AMP], out[S_AMP_S] = lam, xi_r, amp, amp_s
        return FORWARD if forward else REVERSE
    status, xi_new, sig, f, fs, ft, fx, dth, saturated = _solve_branch(
        p, forward, strain_driven, x_in, temp, s, lam, amp_s, f0, dfdx0
    )
    if status < 0:
        return status

    et_new = et + lam * (xi_new - xi)
    s_new = p[P_S_A] + xi_new * p[P_DS]
    a_new = p[P_ALPHA_A] + xi_new * p[P_DALPHA]
    eps_new = x_in if strain_driven else sig * s_new + a_new * dt + et_new
    finish_transformation(p, s, out, forward, xi_new, sig, eps_new, temp, lam, amp, amp_s)

    if saturated or not math.isfinite(fx) or abs(fx) > 1e290:
        _elastic_tangent(p, xi_new, out_tan, strain_driven)
    elif strain_driven:
        # consistent tangent from dφ = 0 and S dσ = dε - α dT - ∂Θ/∂σ dξ
        d = s_new - dth * fs / fx
        dsig_de = 1.0 / d
        dsig_dt = -(a_new - dth * ft / fx) / d
        out_tan[T_DSIG_DEPS] = dsig_de
        out_tan[T_DSIG_DT] = dsig_dt
        out_tan[T_DXI_DEPS] = -fs * dsig_de / fx
        out_tan[T_DXI_DT] = -(fs * dsig_dt + ft) / fx
    else:
        dxi_ds = -fs / fx
        dxi_dt = -ft / fx
        out_tan[T_DEPS_DSIG] = s_new + dth * dxi_ds
        out_tan[T_DEPS_DT] = a_new + dth * dxi_dt
        out_tan[T_DXI_DSIG] = dxi_ds
        out_tan[T_DXI_DT] = dxi_dt
    return FORWARD if forward else REVERSE


@njit(cache=True)
def update_strain(p, s, eps, temp, out, out_tan):
    """Strain-driven material update: (state_n, ε_{n+1}, T_{n+1}) -> state_{n+1}, tangent.

    Tangent: [dσ/dε, dσ/dT, dξ/dε, dξ/dT], consistent with the discrete update.
    """
    return material_update(p, s, eps, temp, out, out_tan, np.bool_(True), np.int64(ANY))


@njit(cache=True)
def update_stress(p, s, sig, temp, out, out_tan):
    """Stress-driven material update: (state_n, σ_{n+1}, T_{n+1}) -> state_{n+1}, tangent.

    Tangent: [dε/dσ, dε/dT, dξ/dσ, dξ/dT].
    """
    return material_update(p, s, sig, temp, out, out_tan, np.bool_(False), np.int64(ANY))


@njit(cache=True)
def phi_of_state(p, s, forward):
    """φ of one branch at a state, with the history that branch would use (for tests)."""
    lam = _lambda(p, forward, s[S_SIG], s[S_XI], s[S_EPS_T])
    xi_r, amp = _branch_history(p, forward, s)
    return _phi(p, forward, s[S_SIG], s[S_T], s[S_XI], lam, xi_r, amp)[0]


@njit(cache=True)
def phi_of_trial(p, s, sig, temp, forward):
    """φ of one branch at a thermo-elastic trial (σ, T) from the state s, through the
    plain functions the update's trial shares its parts between (for tests, D50)."""
    xi = s[S_XI]
    lam = _lambda(p, forward, sig, xi, s[S_EPS_T])
    xi_r, amp = _branch_history(p, forward, s)
    return _phi(p, forward, sig, temp, xi, lam, xi_r, amp)[0]


@njit(cache=True)
def active_phi(p, s):
    """φ of the branch the state last transformed on, with that branch's own history and Λ."""
    if s[S_DIR] == 0.0:
        return -math.inf
    forward = s[S_DIR] > 0.0
    return _phi(p, forward, s[S_SIG], s[S_T], s[S_XI], s[S_LAM], s[S_XI_R], s[S_AMP])[0]


@njit(cache=True)
def run_path(p, s0, drive, temps, strain_driven):
    """Drive one material point along a path; returns (states[n+1, NS], branch[n+1], tangents).

    Row 0 is the initial state. Stops at the first failing step and reports its index
    through a negative branch code at that row (later rows stay zero).
    """
    n = drive.shape[0]
    states = np.zeros((n + 1, NS))
    tangents = np.zeros((n + 1, NT))
    branch = np.zeros(n + 1, dtype=np.int64)
    for i in range(NS):  # a loop, not a slice: no shape check to compile (D39)
        states[0, i] = s0[i]
    for k in range(n):
        st = material_update(
            p, states[k], drive[k], temps[k], states[k + 1], tangents[k + 1], strain_driven,
            np.int64(ANY))
        branch[k + 1] = st
        if st < 0:
            return states, branch, tangents, k + 1
    return states, branch, tangents, n + 1


@njit(cache=True)
def update_strain_many(p, states, eps, temps, out, out_tan, status):
    """Vectorised strain-driven update of many independent material points (particles)."""
    for i in range(states.shape[0]):
        status[i] = material_update(p, states[i], eps[i], temps[i], out[i], out_tan[i],
                                    np.bool_(True), np.int64(ANY))


@njit(cache=True)
def count_cycle_updates(p, s0, drive, temps, strain_driven):
    """Run a long path without storing it (the speed benchmark); returns final ξ and #errors."""
    s = s0.copy()
    out = np.empty(NS)
    tan = np.empty(NT)
    errors = 0
    for k in range(drive.shape[0]):
        st = material_update(p, s, drive[k], temps[k], out, tan, strain_driven, np.int64(ANY))
        if st < 0:
            errors += 1
        else:
            for i in range(NS):
                s[i] = out[i]
    return s[S_XI], errors
