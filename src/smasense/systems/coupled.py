"""The coupled actuator step shared by every system (Chs 3-5).

One time step of an SMA wire actuator solves together: the heat balance (3.9), (5.5) per
wire, backward Euler in time,

    v_m [C_v(ξ_n) (T - T_n) - λρ (ξ - ξ_n)] = Δt [P - h(T) A_s (T - T_a)],

with the Joule power P = V²/R of the voltage across the wire, or P = V² R/(R0 + R)² of the
voltage across wire and series resistor R0 (the rig's supply, Fig. 3.12); λ per unit mass
times the density (D4); v_m and A_s of the installed wire (the study neglects their
change with strain). The system's mechanics enter through one generalised coordinate x
and its kinematics: the wire strain ε(x) and the stress σ_eq(x) that the mechanism's
equilibrium (or equation of motion) asks of the wire, with their derivatives:

- the spring-biased V-wire (Chs 3-4, :mod:`smasense.systems.vwire`): x = δ, the spring's
  compression; static equilibrium (3.28), kinematics (3.32)-(3.33);
- the rotary manipulator (Ch. 5, :mod:`smasense.systems.manipulator`): x = θ, the link
  angle; the equation of motion (5.10) discretised by Newmark-β (γ = 1/2, β = 1/4, Eqs
  5.13-5.23), so that σ_eq(θ_(n+1)) holds the inertia and damping of the step; kinematics
  (5.9) with the sign of (5.8) (the printed (5.9) has it reversed).

A Newton iteration on the two residuals (heat balance, σ_material(ε(x), T) = σ_eq(x)) in
(T, x), every iterate calling the material update from the converged state of the previous
step with its consistent tangents; for a transforming step first a 3×3 Newton in (T, x, ξ).
For the manipulator this is the study's Algorithm 2 (Newton on the Newmark residual) and its
Steps 1-6 (the coupled iteration) in one: the residual of the equation of motion is that of
the stress, solved to 1 Pa (the study's 1e-6 in MPa). Resistance (4.8), (5.11):
R = ρ(ξ, T) L_wire (1 + ε) / A.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import thermal
from ..material import kernels as K

# -- layout of the packed system constants q: shared part ------------------------------
Q_KIND = 0  # KIND_VWIRE or KIND_MANIPULATOR
Q_AREA = 1  # cross-section [m^2]
Q_DIAM = 2  # diameter [m]
Q_ASURF = 3  # convective surface of the whole wire [m^2]
Q_VOL = 4  # volume of the whole wire [m^3]
Q_LWIRE = 5  # unstretched length of the whole wire (resistance) [m]
Q_H0 = 6
Q_H1 = 7
Q_HOFF = 8  # 273.15 when h0 + h1 T² reads T in °C, else 0
Q_CVA = 9
Q_CVM = 10
Q_LATENT = 11  # λ ρ [J/m^3]
Q_TA = 12  # ambient temperature [K]
Q_RA0 = 13
Q_RA1 = 14
Q_RM0 = 15
Q_RM1 = 16
Q_AF = 17  # A_f, reference of ρ_A (4.10) [K]
Q_R0 = 18  # series resistor of the divider [ohm]
Q_TOL_T = 19  # tolerance of the heat balance [K]
Q_TOL_SIG = 20  # tolerance of the equilibrium [Pa]
Q_TOL_D = 21  # a Newton correction of x below this ends the iteration [m or rad]
Q_SYS = 22  # first of the mechanism's own constants
# the V geometry (x = δ): a wire in two halves pulling a spring's end across the line of its
# supports, static equilibrium (the spring-biased V-wire, Chs 3-4)
Q_L0 = Q_SYS  # unstretched half length [m]
Q_D1 = Q_SYS + 1  # [m]
Q_D2 = Q_SYS + 2  # [m]
Q_KS = Q_SYS + 3  # spring stiffness [N/m]
Q_F0 = Q_SYS + 4  # spring preload [N]
# a one-degree-of-freedom dynamic mechanism with a strain affine in x (a link over a pulley,
# Ch. 5; a wire lifting a mass): ε = ε0 + k (x - x0) and the load held by the wire, through
# its moment arm, I ẍ + c ẋ + K (x - x0) + F0 + F1 cos x = σ A e
Q_DYN_EPS0 = Q_SYS  # wire strain at x0
Q_DYN_SLOPE = Q_SYS + 1  # dε/dx, k [1/m or 1/rad]
Q_DYN_X0 = Q_SYS + 2  # x0, where the bias spring is neutral [m or rad]
Q_DYN_INERTIA = Q_SYS + 3  # I: mass or moment of inertia [kg or kg m^2]
Q_DYN_STIFFNESS = Q_SYS + 4  # K [N/m or N m/rad]
Q_DYN_DAMPING = Q_SYS + 5  # c [N s/m or N m s/rad]
Q_DYN_LOAD = Q_SYS + 6  # F0, a constant load [N or N m]
Q_DYN_LOAD_COS = Q_SYS + 7  # F1, a load varying as cos x (a link's weight) [N m]
Q_DYN_ARM = Q_SYS + 8  # e, the wire's moment arm (1 for a straight pull) [m or -]
NQ = Q_SYS + 9

# the compiled mechanism kinds (q[Q_KIND]); a system packs its geometry into one of them
KIND_V_GEOMETRY = 0.0
KIND_DYNAMIC = 1.0

# -- layout of the system state: the material state, then the system's own variables ----
W_X = K.NS  # generalised coordinate: δ [m] or θ [rad]
W_DELTA = W_X  # the V-wire's name for it
W_THETA = W_X  # the manipulator's
W_R = K.NS + 1  # wire resistance at the end of the step [ohm]
W_H = K.NS + 2  # heat-transfer coefficient used in the step [W/m^2 K]
W_POWER = K.NS + 3  # Joule power in the wire [W]
W_VEL = K.NS + 4  # dx/dt (manipulator; 0 for the V-wire)
W_ACC = K.NS + 5  # d²x/dt²
W_XP = K.NS + 6  # x, dx/dt, d²x/dt² at the previous step, and its time step: what the
W_VP = K.NS + 7  # Newmark equilibrium of this step depends on (a state rebuilt from
W_AP = K.NS + 8  # (T, σ) solves that equilibrium again, D16)
W_DT = K.NS + 9  # 0 at rest: the equilibrium is then static
W_NEWTON = K.NS + 10  # Newton iterations the step took (predictor and corrector together)
W_SOLVER = K.NS + 11  # how the step was solved: SOLVED_ELASTIC, _MONOLITHIC or _NESTED
NW = K.NS + 12

SOLVED_ELASTIC = 0.0  # the thermo-elastic predictor was the solution
SOLVED_MONOLITHIC = 1.0  # a transforming step, by the Newton iteration in (T, x, ξ)
SOLVED_NESTED = 2.0  # ... by the nested scheme (the fast path could not decide)

INPUT_TOTAL = 0  # voltage across wire + R0 (the supply)
INPUT_WIRE = 1  # voltage across the wire alone (what an estimator is given)

OK = 0
ERR_SYSTEM_NO_CONVERGENCE = -3

NEWMARK_GAMMA = 0.5
NEWMARK_BETA = 0.25


@njit(cache=True, inline="always")
def _vwire_kinematics(q, delta):
    """ε(δ) (3.33), dε/dδ, σ_eq(δ) from (3.28) and dσ_eq/dδ."""
    a = q[Q_D1] - delta
    d2 = q[Q_D2]
    lc = math.sqrt(a * a + d2 * d2)
    eps = lc / q[Q_L0] - 1.0
    deps = -a / (lc * q[Q_L0])
    force = q[Q_F0] + q[Q_KS] * delta
    ratio = lc / a  # 1 / cos θ_c
    sig_eq = force * ratio / (2.0 * q[Q_AREA])
    dratio = d2 * d2 / (lc * a * a)
    dsig_eq = (q[Q_KS] * ratio + force * dratio) / (2.0 * q[Q_AREA])
    return eps, deps, sig_eq, dsig_eq


@njit(cache=True, inline="always")
def newmark(x, xp, vp, ap, dt):
    """Velocity and acceleration at x from the previous step (5.22), (5.23), and
    d(acc)/dx, d(vel)/dx."""
    b, g = NEWMARK_BETA, NEWMARK_GAMMA
    acc = (x - xp) / (b * dt * dt) - vp / (b * dt) - (0.5 / b - 1.0) * ap
    vel = vp + dt * ((1.0 - g) * ap + g * acc)
    return vel, acc, g / (b * dt), 1.0 / (b * dt * dt)


@njit(cache=True, inline="always")
def _dynamic_kinematics(q, x, xp, vp, ap, dt):
    """ε(x) = ε0 + k (x - x0), and σ_eq(x) = [I ẍ + c ẋ + K (x - x0) + F0 + F1 cos x] / (A e)
    with ẋ, ẍ of Newmark's rule (the manipulator's Eq. 5.10 with its kinematics 5.8); static
    when dt = 0 (a state at rest)."""
    slope = q[Q_DYN_SLOPE]
    eps = q[Q_DYN_EPS0] + slope * (x - q[Q_DYN_X0])
    load = q[Q_DYN_STIFFNESS] * (x - q[Q_DYN_X0]) + q[Q_DYN_LOAD] + q[Q_DYN_LOAD_COS] * math.cos(x)
    dload = q[Q_DYN_STIFFNESS] - q[Q_DYN_LOAD_COS] * math.sin(x)
    if dt > 0.0:
        vel, acc, dvel, dacc = newmark(x, xp, vp, ap, dt)
        load += q[Q_DYN_INERTIA] * acc + q[Q_DYN_DAMPING] * vel
        dload += q[Q_DYN_INERTIA] * dacc + q[Q_DYN_DAMPING] * dvel
    ae = q[Q_AREA] * q[Q_DYN_ARM]
    return eps, slope, load / ae, dload / ae


# the step's functions allocate nothing: no reference counting (``_nrt=False``, D40)
@njit(cache=True, _nrt=False)
def kinematics(q, x, xp, vp, ap, dt):
    """(ε, dε/dx, σ_eq, dσ_eq/dx) of the system at coordinate x; (xp, vp, ap) are x and its
    rates at the previous step of length dt (used by the manipulator's dynamics)."""
    if q[Q_KIND] == KIND_DYNAMIC:
        return _dynamic_kinematics(q, x, xp, vp, ap, dt)
    return _vwire_kinematics(q, x)


@njit(cache=True, _nrt=False)
def coordinate_from_stress(q, sigma, guess, xp, vp, ap, dt):
    """x with σ_eq(x) = σ (Newton from ``guess``): what an estimator derives from its σ."""
    return coordinate_and_strain(q, sigma, guess, xp, vp, ap, dt, 1e-14)[0]


@njit(cache=True, _nrt=False)
def coordinate_and_strain(q, sigma, guess, xp, vp, ap, dt, tol):
    """(x, ε(x)) with σ_eq(x) = σ, Newton from ``guess`` until a step is below ``tol``
    (m or rad). ε is that of the last iterate moved along its slope by the last step: once
    Newton converges quadratically, the error of both is below rounding, and no further
    evaluation is needed (D56)."""
    x = guess
    eps = 0.0
    for _ in range(50):
        eps, deps, sig_eq, dsig_eq = kinematics(q, x, xp, vp, ap, dt)
        step = (sig_eq - sigma) / dsig_eq
        x -= step
        eps -= deps * step
        if abs(step) < tol:
            break
    return x, eps


@njit(cache=True, inline="always")
def _finish_dynamics(q, s, out, dt):
    """Record the rates of x and the previous step (the history of the Newmark rule)."""
    out[W_XP], out[W_VP], out[W_AP], out[W_DT] = s[W_X], s[W_VEL], s[W_ACC], dt
    if q[Q_KIND] == KIND_DYNAMIC:
        vel, acc, _, _ = newmark(out[W_X], s[W_X], s[W_VEL], s[W_ACC], dt)
        out[W_VEL], out[W_ACC] = vel, acc
    else:
        out[W_VEL], out[W_ACC] = 0.0, 0.0


@njit(cache=True, inline="always")
def _power(v, r, r0, mode):
    """Joule power in the wire and dP/dR."""
    if mode == INPUT_TOTAL:
        tot = r0 + r
        return v * v * r / (tot * tot), v * v * (r0 - r) / (tot * tot * tot)
    return v * v / r, -v * v / (r * r)


@njit(cache=True, _nrt=False)
def resistance(q, xi, temp, eps):
    """R = ρ(ξ, T) L_wire (1 + ε) / A, Eqs (4.8) and (5.11), and its partial derivatives
    (ξ, T, ε); L_wire is the unstretched length of the whole wire."""
    rho, drho_dxi, drho_dt = thermal.resistivity(
        xi, temp, q[Q_RA0], q[Q_RA1], q[Q_RM0], q[Q_RM1], q[Q_AF], q[Q_TA])
    geo = q[Q_LWIRE] / q[Q_AREA]
    length = 1.0 + eps
    return rho * geo * length, drho_dxi * geo * length, drho_dt * geo * length, rho * geo


@njit(cache=True, inline="always")
def _heat_balance(q, v, mode, h_forced, h_scale, temp, xi, eps, t_n, xi_n, cv, dt):
    """The heat balance's residual (3.9) at an iterate, in joules, and what its Jacobian
    needs: (f1, R, ∂R/∂ξ, ∂R/∂T, ∂R/∂ε, P, dP/dR, h, dh/dT). h is c (h0 + h1 T²) for a
    finite ``h_scale`` c, else natural convection mixed with the fan's ``h_forced``."""
    r, r_xi, r_t, r_eps = resistance(q, xi, temp, eps)
    power, dp_dr = _power(v, r, q[Q_R0], mode)
    hn, dhn = thermal.h_natural(q[Q_H0], q[Q_H1], temp, q[Q_HOFF])
    if math.isfinite(h_scale):
        h, dh = h_scale * hn, h_scale * dhn
    else:
        h, dh = thermal.h_mixed(hn, dhn, h_forced)
    f1 = q[Q_VOL] * (cv * (temp - t_n) - q[Q_LATENT] * (xi - xi_n)) - dt * (
        power - h * q[Q_ASURF] * (temp - q[Q_TA]))
    return f1, r, r_xi, r_t, r_eps, power, dp_dr, h, dh


@njit(cache=True, _nrt=False)
def _solve_coupled(p, q, s, v, mode, h_forced, h_scale, dt, allowed, temp, delta, out, mat,
                   tan):
    """Newton on (T, x) with the material update restricted to ``allowed``."""
    xp, vp, ap = s[W_X], s[W_VEL], s[W_ACC]
    t_n = s[K.S_T]
    xi_n = s[K.S_XI]
    cv = q[Q_CVA] + xi_n * (q[Q_CVM] - q[Q_CVA])
    vol = q[Q_VOL]
    a_s = q[Q_ASURF]
    t_a = q[Q_TA]
    lat = q[Q_LATENT]
    t_scale = vol * cv  # J/K: F1 / t_scale is in kelvin
    s_scale = 1e7  # Pa: 10 MPa of equilibrium residual weigh like 1 K
    merit_old = math.inf
    best = math.inf
    last_dt = 0.0
    last_dd = 0.0
    for _ in range(80):
        out[W_NEWTON] += 1.0
        eps, deps, sig_eq, dsig_eq = kinematics(q, delta, xp, vp, ap, dt)
        st = K.material_update(p, s, eps, temp, mat, tan, np.bool_(True), allowed)
        if st < 0:
            return st
        sig = mat[K.S_SIG]
        xi = mat[K.S_XI]
        f1, r, r_xi, r_t, r_eps, power, dp_dr, h, dh = _heat_balance(
            q, v, mode, h_forced, h_scale, temp, xi, eps, t_n, xi_n, cv, dt)
        f2 = sig - sig_eq
        merit = (f1 / t_scale) ** 2 + (f2 / s_scale) ** 2
        if merit < best:
            best = merit
            for i in range(K.NS):
                out[i] = mat[i]
            out[W_X] = delta
            out[W_R] = r
            out[W_H] = h
            out[W_POWER] = power
        # converged: heat balance and equilibrium within the tolerances (1e-9 K and 1 Pa for
        # the simulated truth)
        if abs(f1 / t_scale) < q[Q_TOL_T] and abs(f2) < q[Q_TOL_SIG]:
            return OK
        if merit > merit_old:
            # the last Newton step made things worse (a switch between elastic and
            # transforming response inside it): go back half-way and look again
            last_dt *= 0.5
            last_dd *= 0.5
            temp -= last_dt
            delta -= last_dd
            continue
        dsig_de, dsig_dt = tan[K.T_DSIG_DEPS], tan[K.T_DSIG_DT]
        dxi_de, dxi_dt = tan[K.T_DXI_DEPS], tan[K.T_DXI_DT]
        dr_dt = r_t + r_xi * dxi_dt
        dr_dd = (r_eps + r_xi * dxi_de) * deps
        j11 = vol * (cv - lat * dxi_dt) - dt * (dp_dr * dr_dt - (h + dh * (temp - t_a)) * a_s)
        j12 = -vol * lat * dxi_de * deps - dt * dp_dr * dr_dd
        j21 = dsig_dt
        j22 = dsig_de * deps - dsig_eq
        det = j11 * j22 - j12 * j21
        if det == 0.0 or not math.isfinite(det):
            break
        d_t = -(f1 * j22 - j12 * f2) / det
        d_d = -(j11 * f2 - j21 * f1) / det
        if abs(d_t) < q[Q_TOL_T] and abs(d_d) < q[Q_TOL_D]:
            # the Newton correction is below the tolerances, so (quadratic convergence)
            # is this iterate's error: it is the solution, no need to evaluate again
            return OK
        merit_old = merit
        temp += d_t
        delta += d_d
        last_dt = d_t
        last_dd = d_d
    # a kink between elastic and transforming response can stall Newton within rounding of
    # the solution: accept the best iterate if it is within 1e-5 K and 100 Pa
    if best < 1e-10:
        return OK
    return ERR_SYSTEM_NO_CONVERGENCE


@njit(cache=True, _nrt=False)
def _solve_monolithic(p, q, s, v, mode, h_forced, h_scale, dt, forward, lam, amp, amp_s, temp,
                      delta, out):
    """A transforming step as one Newton iteration in (T, x, ξ), on the branch the trial
    chose with its Λ and Y_f amplitude, and that amplitude over L(ξ_r) (``material_update``
    with TRIAL, D39, D52).

    Residuals: the heat balance, the equilibrium σ_material(ε(δ), T, ξ) = σ_eq(δ) and the
    transformation function φ(σ, T, ξ) = 0 of the branch, all with analytic derivatives:
    the nested scheme (a Newton on ξ inside every (T, δ) iterate) evaluates φ about three
    times as often. Returns OK, or 1 when this fast path cannot decide (ξ reaching the end
    of its branch, no convergence): the caller then uses the nested scheme.
    """
    xi_n = s[K.S_XI]
    et_n = s[K.S_EPS_T]
    t_n = s[K.S_T]
    t0 = p[K.P_T0]
    xp, vp, ap = s[W_X], s[W_VEL], s[W_ACC]
    s_a, ds = p[K.P_S_A], p[K.P_DS]
    a_a, da = p[K.P_ALPHA_A], p[K.P_DALPHA]
    lo, hi = (xi_n, 1.0) if forward else (0.0, xi_n)
    cv = q[Q_CVA] + xi_n * (q[Q_CVM] - q[Q_CVA])
    vol, a_s, t_a, lat = q[Q_VOL], q[Q_ASURF], q[Q_TA], q[Q_LATENT]
    t_scale = vol * cv
    phi_tol = p[K.P_TOL] * p[K.P_PHI_SCALE]
    xi = xi_n
    for _ in range(25):
        out[W_NEWTON] += 1.0
        eps, deps, sig_eq, dsig_eq = kinematics(q, delta, xp, vp, ap, dt)
        s_x = s_a + xi * ds
        dtt = temp - t0
        sig = (eps - (a_a + xi * da) * dtt - et_n - lam * (xi - xi_n)) / s_x
        f3, fs, ft, fx, dth = K._phi_scaled(p, forward, sig, temp, xi, lam, amp_s)
        f1, r, r_xi, r_t, r_eps, power, dp_dr, h, dh = _heat_balance(
            q, v, mode, h_forced, h_scale, temp, xi, eps, t_n, xi_n, cv, dt)
        f2 = sig - sig_eq
        if abs(f1 / t_scale) < q[Q_TOL_T] and abs(f2) < q[Q_TOL_SIG] and abs(f3) <= phi_tol:
            if xi == xi_n:
                return 1  # no transformation after all: let the general scheme decide
            K.finish_transformation(p, s, out, forward, xi, sig, eps, temp, lam, amp, amp_s)
            out[W_X] = delta
            out[W_R] = r
            out[W_H] = h
            out[W_POWER] = power
            return OK
        # derivatives of σ_material
        sg_d = deps / s_x
        sg_t = -(a_a + xi * da) / s_x
        sg_x = -dth / s_x
        j11 = vol * cv - dt * (dp_dr * r_t - (h + dh * (temp - t_a)) * a_s)
        j12 = -dt * dp_dr * r_eps * deps
        j13 = -vol * lat - dt * dp_dr * r_xi
        j21, j22, j23 = sg_t, sg_d - dsig_eq, sg_x
        j31, j32, j33 = fs * sg_t + ft, fs * sg_d, fs * sg_x + fx
        det = (j11 * (j22 * j33 - j23 * j32) - j12 * (j21 * j33 - j23 * j31)
               + j13 * (j21 * j32 - j22 * j31))
        if det == 0.0 or not math.isfinite(det):
            return 1
        # Cramer's rule for J d = -f
        b1, b2, b3 = -f1, -f2, -f3
        d_t = (b1 * (j22 * j33 - j23 * j32) - j12 * (b2 * j33 - j23 * b3)
               + j13 * (b2 * j32 - j22 * b3)) / det
        d_d = (j11 * (b2 * j33 - j23 * b3) - b1 * (j21 * j33 - j23 * j31)
               + j13 * (j21 * b3 - b2 * j31)) / det
        d_x = (j11 * (j22 * b3 - b2 * j32) - j12 * (j21 * b3 - b2 * j31)
               + b1 * (j21 * j32 - j22 * j31)) / det
        xi_new = xi + d_x
        if xi_new <= lo or xi_new >= hi:
            if (forward and xi_new >= hi) or (not forward and xi_new <= lo):
                return 1  # the branch saturates in this step: the nested scheme handles it
            xi_new = 0.5 * (xi + (lo if forward else hi))  # stay on the branch's side
        temp += d_t
        delta += d_d
        xi = xi_new
    return 1


@njit(cache=True, _nrt=False)
def system_step(p, q, s, v, mode, air_speed, h_scale, dt, out, mat, tan):
    """Advance the actuator by one time step (see the module docstring).

    ``s``/``out``: system states (layout W_*), ``v``: the voltage of ``mode``,
    ``air_speed``: the fan's air speed at the wire (0: still air), ``h_scale``: a factor
    c giving h = c (h0 + h1 T²) instead of the convection model with the fan (NaN: the
    model; the ``-h`` estimators estimate c).
    ``mat`` (NS) and ``tan`` (NT) are scratch arrays. Returns 0 or a negative error code.

    Predictor-corrector at the system level, like the return mapping itself: first the
    step is solved with ξ frozen (thermo-elastic predictor of the whole actuator); the
    material's trial at that state decides the branch (elastic, forward or reverse); then
    the step is solved again with the material restricted to that branch. Letting each
    Newton iterate choose its own branch instead admits two solutions where the elastic
    domain is thin (near the crossing of the σ_Ms and σ_As lines), and the run would then
    chatter between them.
    """
    h_forced = 0.0
    if not math.isfinite(h_scale) and air_speed > 0.0:
        # air properties at the film temperature of the previous step (lagged by one step)
        h_forced = thermal.h_forced_cylinder(air_speed, q[Q_DIAM], s[K.S_T], q[Q_TA])
    out[W_NEWTON] = 0.0
    out[W_SOLVER] = SOLVED_ELASTIC
    st = _solve_coupled(p, q, s, v, mode, h_forced, h_scale, dt, K.ELASTIC_ONLY, s[K.S_T],
                        s[W_X], out, mat, tan)
    if st < 0:
        return st
    # the predictor's iterate keeps its own ε(x) with its x (the material state of the same
    # evaluation): the kinematics again would give it bit for bit
    eps_e = out[K.S_EPS]
    branch = K.material_update(p, s, eps_e, out[K.S_T], mat, tan, np.bool_(True),
                               np.int64(K.TRIAL))
    if branch < 0:
        return branch
    if branch != K.ELASTIC:
        t_e, d_e = out[K.S_T], out[W_X]
        out[W_SOLVER] = SOLVED_MONOLITHIC
        if _solve_monolithic(p, q, s, v, mode, h_forced, h_scale, dt, branch == K.FORWARD,
                             mat[K.S_LAM], mat[K.S_AMP], mat[K.S_AMP_S], t_e, d_e, out) != OK:
            out[W_SOLVER] = SOLVED_NESTED
            st = _solve_coupled(p, q, s, v, mode, h_forced, h_scale, dt, branch, t_e, d_e,
                                out, mat, tan)
            if st < 0:
                return st
    _finish_dynamics(q, s, out, dt)
    return OK


@njit(cache=True)
def simulate_system(p, q, s0, volts, air_speed, h_scale, dt, mode):
    """Run ``system_step`` over input arrays; returns (states[n+1, NW], status, failed step)."""
    n = volts.shape[0]
    states = np.zeros((n + 1, NW))
    for i in range(NW):  # a loop, not a slice: no shape check to compile (D39)
        states[0, i] = s0[i]
    mat = np.empty(K.NS)
    tan = np.empty(K.NT)
    for k in range(n):
        st = system_step(p, q, states[k], volts[k], mode, air_speed[k], h_scale[k], dt,
                         states[k + 1], mat, tan)
        if st < 0:
            return states, st, k
    return states, 0, n
