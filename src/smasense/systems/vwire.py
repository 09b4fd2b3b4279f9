"""The spring-biased V-shaped SMA wire actuator of Chs 3-4 (Figs 3.2, 3.3, 4.1).

Geometry (Fig. 3.3): the wire runs from the support Y1 to the spring's end X and back to
Y2; each half has the current length L_c = sqrt((D1 - δ)² + D2²) = L0 (1 + ε) (3.32), where
δ is the spring's compression, D1 the distance from X to the supports' line along the spring
axis and D2 = sqrt(L_i² - D1²) half the supports' spacing; L_i is the installed half length.

Force equilibrium at X (3.28): 2 σ A cos θ_c = F0 + K_s δ, cos θ_c = (D1 - δ)/L_c, with the
spring's preload F0 = 2 σ_i A cos θ_i balancing the initial stress. (The study writes
2(σ - σ_i) A cos θ_c = K_s δ, which treats the preload as turning with the wire; the two
differ by σ_i (cos θ_i / cos θ_c - 1), below 2 MPa over the actuator's stroke.)

Heat balance (3.9) per wire, backward Euler in time:

    v_m [C_v(ξ_n) (T - T_n) - λρ (ξ - ξ_n)] = Δt [P - h(T) A_s (T - T_a)],

with the Joule power P = V²/R of the voltage across the wire, or P = V² R/(R0 + R)² of the
voltage across wire and series resistor R0 (the rig's supply, Fig. 3.12); λ per unit mass
times the density (NOTES 4); v_m and A_s of the installed wire (the study neglects their
change with strain). Resistance (4.8): R = ρ(ξ, T) · 2 L_c / A.

Each time step solves temperature, spring compression, stress, strain and ξ together: a
Newton iteration on the two residuals (heat balance, equilibrium σ_material(ε(δ), T) = σ_eq(δ))
in the unknowns (T, δ); every iterate calls the material update from the converged state of
the previous step, and the Jacobian uses its consistent tangents (dσ/dε, dσ/dT, dξ/dε,
dξ/dT), so the iteration converges quadratically away from the elastic/transforming switch;
a backtracking line search on the scaled residual handles the switch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .. import thermal
from ..errors import ParameterError, ReturnMappingError
from ..material import Material
from ..material import kernels as K
from ..parameters import Preset, load_preset

# -- layout of the packed system constants q --------------------------------------------
Q_L0 = 0  # unstretched half length [m]
Q_D1 = 1  # [m]
Q_D2 = 2  # [m]
Q_AREA = 3  # cross-section [m^2]
Q_DIAM = 4  # diameter [m]
Q_ASURF = 5  # convective surface of the whole wire [m^2]
Q_VOL = 6  # volume of the whole wire [m^3]
Q_KS = 7  # spring stiffness [N/m]
Q_F0 = 8  # spring preload [N]
Q_H0 = 9
Q_H1 = 10
Q_HOFF = 11  # 273.15 when h0 + h1 T² reads T in °C, else 0
Q_CVA = 12
Q_CVM = 13
Q_LATENT = 14  # λ ρ [J/m^3]
Q_TA = 15  # ambient temperature [K]
Q_RA0 = 16
Q_RA1 = 17
Q_RM0 = 18
Q_RM1 = 19
Q_AF = 20  # A_f, reference of ρ_A (4.10) [K]
Q_R0 = 21  # series resistor of the divider [ohm]
Q_TOL_T = 22  # tolerance of the heat balance [K]
Q_TOL_SIG = 23  # tolerance of the equilibrium [Pa]
Q_TOL_D = 24  # a Newton correction of δ below this ends the iteration [m]
NQ = 25

# -- layout of the system state: the material state, then the actuator's own variables ---
W_DELTA = K.NS  # spring compression δ [m]
W_R = K.NS + 1  # wire resistance at the end of the step [ohm]
W_H = K.NS + 2  # heat-transfer coefficient used in the step [W/m^2 K]
W_POWER = K.NS + 3  # Joule power in the wire [W]
NW = K.NS + 4

INPUT_TOTAL = 0  # voltage across wire + R0 (the supply)
INPUT_WIRE = 1  # voltage across the wire alone (what an estimator is given)

OK = 0
ERR_SYSTEM_NO_CONVERGENCE = -3


@njit(cache=True, inline="always")
def _kinematics(q, delta):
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
    return eps, deps, sig_eq, dsig_eq, lc


@njit(cache=True, inline="always")
def _power(v, r, r0, mode):
    """Joule power in the wire and dP/dR."""
    if mode == INPUT_TOTAL:
        tot = r0 + r
        return v * v * r / (tot * tot), v * v * (r0 - r) / (tot * tot * tot)
    return v * v / r, -v * v / (r * r)


@njit(cache=True)
def resistance(q, xi, temp, eps):
    """R = ρ(ξ, T) 2 L0 (1 + ε) / A (4.8) and its partial derivatives (ξ, T, ε)."""
    rho, drho_dxi, drho_dt = thermal.resistivity(
        xi, temp, q[Q_RA0], q[Q_RA1], q[Q_RM0], q[Q_RM1], q[Q_AF], q[Q_TA])
    geo = 2.0 * q[Q_L0] / q[Q_AREA]
    length = 1.0 + eps
    return rho * geo * length, drho_dxi * geo * length, drho_dt * geo * length, rho * geo


@njit(cache=True)
def _solve_coupled(p, q, s, v, mode, h_forced, h_scale, dt, allowed, temp, delta, out, mat,
                   tan):
    """Newton on (T, δ) with the material update restricted to ``allowed``."""
    t_n = s[K.S_T]
    xi_n = s[K.S_XI]
    cv = q[Q_CVA] + xi_n * (q[Q_CVM] - q[Q_CVA])
    vol = q[Q_VOL]
    a_s = q[Q_ASURF]
    t_a = q[Q_TA]
    lat = q[Q_LATENT]
    scaled = math.isfinite(h_scale)
    t_scale = vol * cv  # J/K: F1 / t_scale is in kelvin
    s_scale = 1e7  # Pa: 10 MPa of equilibrium residual weigh like 1 K
    merit_old = math.inf
    best = math.inf
    last_dt = 0.0
    last_dd = 0.0
    for _ in range(80):
        eps, deps, sig_eq, dsig_eq, _lc = _kinematics(q, delta)
        st = K.material_update(p, s, eps, temp, mat, tan, True, allowed)
        if st < 0:
            return st
        sig = mat[K.S_SIG]
        xi = mat[K.S_XI]
        r, r_xi, r_t, r_eps = resistance(q, xi, temp, eps)
        power, dp_dr = _power(v, r, q[Q_R0], mode)
        hn, dhn = thermal.h_natural(q[Q_H0], q[Q_H1], temp, q[Q_HOFF])
        if scaled:
            h, dh = h_scale * hn, h_scale * dhn
        else:
            h, dh = thermal.h_mixed(hn, dhn, h_forced)
        f1 = vol * (cv * (temp - t_n) - lat * (xi - xi_n)) - dt * (power - h * a_s * (temp - t_a))
        f2 = sig - sig_eq
        merit = (f1 / t_scale) ** 2 + (f2 / s_scale) ** 2
        if merit < best:
            best = merit
            for i in range(K.NS):
                out[i] = mat[i]
            out[W_DELTA] = delta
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


@njit(cache=True)
def _solve_monolithic(p, q, s, v, mode, h_forced, h_scale, dt, forward, temp, delta, out):
    """A transforming step as one Newton iteration in (T, δ, ξ).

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
    s_a, ds = p[K.P_S_A], p[K.P_DS]
    a_a, da = p[K.P_ALPHA_A], p[K.P_DALPHA]
    eps0 = _kinematics(q, delta)[0]
    sig_tr = (eps0 - (a_a + xi_n * da) * (temp - t0) - et_n) / (s_a + xi_n * ds)
    lam = K._lambda(p, forward, sig_tr, xi_n, et_n)
    xi_r, amp = K._branch_history(p, forward, s)
    lo, hi = (xi_n, 1.0) if forward else (0.0, xi_n)
    cv = q[Q_CVA] + xi_n * (q[Q_CVM] - q[Q_CVA])
    vol, a_s, t_a, lat = q[Q_VOL], q[Q_ASURF], q[Q_TA], q[Q_LATENT]
    scaled = math.isfinite(h_scale)
    t_scale = vol * cv
    phi_tol = p[K.P_TOL] * p[K.P_PHI_SCALE]
    xi = xi_n
    for _ in range(25):
        eps, deps, sig_eq, dsig_eq, _lc = _kinematics(q, delta)
        s_x = s_a + xi * ds
        dtt = temp - t0
        sig = (eps - (a_a + xi * da) * dtt - et_n - lam * (xi - xi_n)) / s_x
        f3, fs, ft, fx, dth = K._phi(p, forward, sig, temp, xi, lam, xi_r, amp)
        r, r_xi, r_t, r_eps = resistance(q, xi, temp, eps)
        power, dp_dr = _power(v, r, q[Q_R0], mode)
        hn, dhn = thermal.h_natural(q[Q_H0], q[Q_H1], temp, q[Q_HOFF])
        if scaled:
            h, dh = h_scale * hn, h_scale * dhn
        else:
            h, dh = thermal.h_mixed(hn, dhn, h_forced)
        f1 = vol * (cv * (temp - t_n) - lat * (xi - xi_n)) - dt * (power - h * a_s * (temp - t_a))
        f2 = sig - sig_eq
        if abs(f1 / t_scale) < q[Q_TOL_T] and abs(f2) < q[Q_TOL_SIG] and abs(f3) <= phi_tol:
            if xi == xi_n:
                return 1  # no transformation after all: let the general scheme decide
            K.finish_transformation(p, s, out, forward, xi, sig, eps, temp, lam, amp)
            out[W_DELTA] = delta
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


@njit(cache=True)
def wire_step(p, q, s, v, mode, air_speed, h_scale, dt, out, mat, tan):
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
    st = _solve_coupled(p, q, s, v, mode, h_forced, h_scale, dt, K.ELASTIC_ONLY, s[K.S_T],
                        s[W_DELTA], out, mat, tan)
    if st < 0:
        return st
    eps_e = _kinematics(q, out[W_DELTA])[0]
    branch = K.trial_branch(p, s, eps_e, out[K.S_T], True)
    if branch == K.ELASTIC:
        return OK
    t_e, d_e = out[K.S_T], out[W_DELTA]
    if _solve_monolithic(p, q, s, v, mode, h_forced, h_scale, dt, branch == K.FORWARD, t_e,
                         d_e, out) == OK:
        return OK
    return _solve_coupled(p, q, s, v, mode, h_forced, h_scale, dt, branch, t_e, d_e, out, mat,
                          tan)


@njit(cache=True)
def simulate_wire(p, q, s0, volts, air_speed, h_scale, dt, mode):
    """Run ``wire_step`` over input arrays; returns (states[n+1, NW], status, failed step)."""
    n = volts.shape[0]
    states = np.zeros((n + 1, NW))
    states[0, :] = s0
    mat = np.empty(K.NS)
    tan = np.empty(K.NT)
    for k in range(n):
        st = wire_step(p, q, states[k], volts[k], mode, air_speed[k], h_scale[k], dt,
                       states[k + 1], mat, tan)
        if st < 0:
            return states, st, k
    return states, 0, n


@dataclass(frozen=True)
class VWireActuator:
    """The V-wire actuator built from a preset: material, geometry, heat and resistance."""

    material: Material
    preset: Preset
    q: np.ndarray
    initial_state: np.ndarray

    REQUIRED = ("wire_diameter_m", "wire_length_m", "spring_stiffness_N_per_m",
                "initial_stress_Pa", "initial_temperature_K", "D1_m", "h0_W_per_m2K",
                "h1_W_per_m2K3", "cv_A_J_per_m3K", "cv_M_J_per_m3K", "rho_A0_ohm_m",
                "rho_M0_ohm_m", "density_kg_per_m3")

    @classmethod
    def from_preset(
        cls,
        preset: str | Preset = "wire-table4.3",
        ambient_temperature: float | None = None,
        series_resistor: float = 5.0,
        model: str = "modified",
        hardening: str | None = None,
        yield_function: str | None = None,
        overrides: dict | None = None,
        tolerances: tuple[float, float, float, float] = (1e-8, 1e-9, 1.0, 1e-13),
    ) -> VWireActuator:
        """``tolerances``: return mapping (MPa of driving stress), heat balance (K),
        equilibrium (Pa) and the δ correction that ends the iteration (m); the defaults are
        those of the simulated truth."""
        pre = load_preset(preset, overrides)
        pre.require(cls.REQUIRED, "the V-wire actuator")
        mat = Material.from_preset(pre, model, hardening, yield_function,
                                   tolerance=tolerances[0])
        c = mat.constants
        d = pre["wire_diameter_m"]
        area = math.pi * d * d / 4.0
        length = pre["wire_length_m"]
        l_i = 0.5 * length
        d1 = pre["D1_m"]
        d2 = math.sqrt(l_i * l_i - d1 * d1)
        t_i = pre["initial_temperature_K"]
        sigma_i = pre["initial_stress_Pa"]
        t_a = t_i if ambient_temperature is None else float(ambient_temperature)
        if not t_a > 0:
            raise ParameterError("ambient_temperature_K", None, f"must be > 0 K, got {t_a:g}")
        # fully detwinned martensite under the initial stress fixes the initial strain and
        # hence the unstretched half length L0 = L_i / (1 + ε_i)
        s_mat = mat.initial_state(t_i, xi=1.0, stress=sigma_i)
        l0 = l_i / (1.0 + s_mat[K.S_EPS])
        scale = pre.get("h_temperature_scale", "celsius")
        q = np.zeros(NQ)
        q[Q_L0], q[Q_D1], q[Q_D2] = l0, d1, d2
        q[Q_AREA], q[Q_DIAM] = area, d
        q[Q_ASURF] = math.pi * d * length
        q[Q_VOL] = area * length
        q[Q_KS] = pre["spring_stiffness_N_per_m"]
        q[Q_F0] = 2.0 * sigma_i * area * d1 / l_i
        q[Q_H0], q[Q_H1] = pre["h0_W_per_m2K"], pre["h1_W_per_m2K3"]
        q[Q_HOFF] = thermal.CELSIUS_OFFSET if scale == "celsius" else 0.0
        q[Q_CVA], q[Q_CVM] = pre["cv_A_J_per_m3K"], pre["cv_M_J_per_m3K"]
        q[Q_LATENT] = pre.get("latent_heat_J_per_kg", 0.0) * pre["density_kg_per_m3"]
        q[Q_TA] = t_a
        q[Q_RA0], q[Q_RA1] = pre["rho_A0_ohm_m"], pre.get("rho_A1_ohm_m_per_K", 0.0)
        q[Q_RM0], q[Q_RM1] = pre["rho_M0_ohm_m"], pre.get("rho_M1_ohm_m_per_K", 0.0)
        q[Q_AF] = c.A_f
        q[Q_R0] = series_resistor
        q[Q_TOL_T] = tolerances[1]
        q[Q_TOL_SIG] = tolerances[2]
        q[Q_TOL_D] = tolerances[3]
        q.setflags(write=False)
        s0 = np.zeros(NW)
        s0[: K.NS] = s_mat
        s0[W_DELTA] = 0.0
        r0, *_ = resistance(q, 1.0, t_i, s_mat[K.S_EPS])
        s0[W_R] = r0
        s0[W_H] = thermal.h_natural(q[Q_H0], q[Q_H1], t_i, q[Q_HOFF])[0]
        s0.setflags(write=False)
        return cls(mat, pre, q, s0)

    @property
    def p(self) -> np.ndarray:
        return self.material.p

    @property
    def ambient_temperature(self) -> float:
        return float(self.q[Q_TA])

    def delta_from_stress(self, sigma: float) -> float:
        """Invert the equilibrium (3.28) for δ (what an estimator derives from its σ)."""
        return float(delta_from_stress(self.q, sigma))

    def simulate(self, volts: np.ndarray, dt: float, air_speed: np.ndarray | None = None,
                 h_scale: np.ndarray | None = None, mode: int = INPUT_TOTAL,
                 initial_state: np.ndarray | None = None) -> np.ndarray:
        """States after each step for the given per-step inputs (row 0: the initial state)."""
        volts = np.ascontiguousarray(volts, dtype=float)
        n = volts.size
        air = np.zeros(n) if air_speed is None else np.ascontiguousarray(air_speed, dtype=float)
        hg = np.full(n, np.nan) if h_scale is None else np.ascontiguousarray(h_scale, dtype=float)
        s0 = self.initial_state if initial_state is None else initial_state
        states, status, k = simulate_wire(self.p, self.q, np.array(s0, dtype=float), volts, air,
                                          hg, float(dt), mode)
        if status < 0:
            raise ReturnMappingError(
                f"V-wire step {k} (t = {k * dt:.4g} s, V = {volts[k]:.4g} V) did not converge "
                f"(code {status}) from T = {states[k, K.S_T]:.6g} K, "
                f"sigma = {states[k, K.S_SIG]:.6g} Pa, xi = {states[k, K.S_XI]:.6g}, "
                f"delta = {states[k, W_DELTA]:.6g} m")
        return states


@njit(cache=True)
def delta_from_stress(q, sigma, guess=0.0):
    """δ with σ_eq(δ) = σ (monotone in δ; Newton from ``guess``)."""
    delta = guess
    for _ in range(50):
        _, _, sig_eq, dsig_eq, _ = _kinematics(q, delta)
        step = (sig_eq - sigma) / dsig_eq
        delta -= step
        if abs(step) < 1e-14:
            break
    return delta
