"""The material model's contract where mutation testing found the suite silent
(docs/testing.md): each expectation is computed here from the preset's values or a closed
form, not from the model's derived constants."""

from __future__ import annotations

import math

import numpy as np
import pytest

from smasense.material import Material, piecewise_path, run_strain_path, run_stress_path
from smasense.material import kernels as K
from smasense.material.constants import derive_constants
from smasense.parameters import load_preset


def _decomposition_error(m: Material, state: np.ndarray) -> float:
    """|ε - S(ξ) σ - α(ξ)(T - T0) - ε^t| with S, α from the preset's moduli and expansion."""
    pre = m.preset
    xi = state[K.S_XI]
    compliance = 1.0 / pre["E_A_Pa"] + xi * (1.0 / pre["E_M_Pa"] - 1.0 / pre["E_A_Pa"])
    alpha = pre["alpha_A_per_K"] + xi * (pre["alpha_M_per_K"] - pre["alpha_A_per_K"])
    return abs(state[K.S_EPS] - compliance * state[K.S_SIG]
               - alpha * (state[K.S_T] - pre["T0_K"]) - state[K.S_EPS_T])


def test_initial_states_obey_the_strain_decomposition():
    """Given a stress or a strain, at any ξ: ε = S(ξ) σ + α(ξ)(T - T0) + ε^t, ε^t = H ξ."""
    m = Material.from_preset("wire-table4.3", overrides={"alpha_M_per_K": 11e-6})
    for xi in (0.0, 0.4, 1.0):
        for s in (m.initial_state(340.0, xi=xi, stress=120e6),
                  m.initial_state(340.0, xi=xi, strain=0.02)):
            assert s[K.S_EPS_T] == pytest.approx(0.034 * xi)
            assert _decomposition_error(m, s) < 1e-15


@pytest.mark.parametrize("hardening", ["smooth", "cosine", "polynomial"])
def test_transforming_states_obey_the_decomposition_with_unequal_expansion(hardening):
    """With α_M ≠ α_A (the shipped presets have them equal, so a sign error in the Δα
    terms cannot show there), every state of a thermal cycle at constant stress and of a
    strain cycle satisfies the strain decomposition."""
    m = Material.from_preset("wire-table4.3", hardening=hardening,
                             overrides={"alpha_M_per_K": 6e-6})
    thermal = run_stress_path(m, [150e6], [300.0, 400.0, 300.0], steps_per_segment=400)
    strain = run_strain_path(m, [0.0, 0.05, 0.0], 385.0, steps_per_segment=400)
    for path in (thermal, strain):
        assert path.xi.max() > 0.5
        worst = max(_decomposition_error(m, s) for s in path.states)
        assert worst < 1e-13


def test_the_elastic_trial_of_a_stress_driven_update():
    """``allowed=ELASTIC_ONLY`` is the thermo-elastic trial: σ held, ξ frozen, ε from the
    decomposition, the elastic tangent dε/dσ = S(ξ), dε/dT = α(ξ)."""
    m = Material.from_preset("wire-table4.3", overrides={"alpha_M_per_K": 6e-6})
    s = m.initial_state(330.0, xi=0.6, stress=100e6)
    out, tan = np.empty(K.NS), np.empty(K.NT)
    assert K.material_update(m.p, s, 250e6, 360.0, out, tan, False, K.ELASTIC_ONLY) == K.ELASTIC
    assert out[K.S_XI] == 0.6 and out[K.S_SIG] == 250e6 and out[K.S_T] == 360.0
    assert _decomposition_error(m, out) < 1e-15
    pre = m.preset
    assert tan[K.T_DEPS_DSIG] == pytest.approx(1 / pre["E_A_Pa"] + 0.6 * (
        1 / pre["E_M_Pa"] - 1 / pre["E_A_Pa"]), rel=1e-12)
    assert tan[K.T_DEPS_DT] == pytest.approx(22e-6 + 0.6 * (6e-6 - 22e-6), rel=1e-12)


def test_a_restricted_update_takes_only_its_branch():
    """``allowed`` restricts the update: a state that would transform in reverse does so
    with REVERSE or ANY, stays elastic with FORWARD."""
    m = Material.from_preset("wire-table4.3")
    s = m.initial_state(360.0, xi=1.0, stress=150e6)  # martensite above A_s(150 MPa)
    out, tan = np.empty(K.NS), np.empty(K.NT)
    assert K.material_update(m.p, s, 150e6, 375.0, out, tan, False, K.ANY) == K.REVERSE
    assert K.material_update(m.p, s, 150e6, 375.0, out, tan, False, K.REVERSE) == K.REVERSE
    assert out[K.S_XI] < 1.0
    assert K.material_update(m.p, s, 150e6, 375.0, out, tan, False, K.FORWARD) == K.ELASTIC
    assert out[K.S_XI] == 1.0


def test_the_calibration_stress_is_the_studys_mean_square():
    """D13/A.15, C.19: without ``calibration_stress_Pa`` the ΔS terms are met at the root
    mean square of the phase-diagram stresses at T0 -- of σ_Ms and σ_Af for the cosine and
    polynomial forms, of all four for the smooth one -- computed here from the preset."""
    pre = load_preset("branco-table2.1")
    t0, c_m, c_a = pre["T0_K"], pre["C_M_Pa_per_K"], pre["C_A_Pa_per_K"]
    s_ms, s_mf = c_m * (t0 - pre["M_s_K"]), c_m * (t0 - pre["M_f_K"])
    s_as, s_af = c_a * (t0 - pre["A_s_K"]), c_a * (t0 - pre["A_f_K"])
    for hardening in ("cosine", "polynomial"):
        c = derive_constants(pre, "modified", hardening, "exponential")
        assert c.calibration_stress == pytest.approx(math.sqrt((s_ms**2 + s_af**2) / 2))
    smooth = pre.with_overrides({"n1": 2.0, "n2": 2.0, "n3": 2.0, "n4": 2.0})
    c = derive_constants(smooth, "modified", "smooth", "exponential")
    assert c.calibration_stress == pytest.approx(
        math.sqrt((s_ms**2 + s_mf**2 + s_as**2 + s_af**2) / 4))
    assert derive_constants(load_preset("wire-table4.3")).calibration_stress == 150e6


def _yield(c, branch: str, xi: float, xi_r: float) -> float:
    """Y_f(ξ) = K + A L(ξ)/L(ξ_r) in closed form (Eqs 2.18, 2.20, conditions 6, 7 of
    Sec. 2.4): A = g(0) - g(ξ_r) forward, g(ξ_r) - g(1) reverse; L(ξ) = 1 - ξ (linear) or
    e^(γ(1-ξ)) - 1 (exponential) forward, ξ or e^(γξ) - 1 reverse."""
    g = c.hardening_slope
    if branch == "forward":
        amp = g("forward", 0.0) - g("forward", xi_r)
        ell = ((lambda x: math.expm1(c.gamma * (1 - x))) if c.yield_function == "exponential"
               else (lambda x: 1 - x))
        return c.forward.k + amp * ell(xi) / ell(xi_r)
    amp = g("reverse", xi_r) - g("reverse", 1.0)
    ell = ((lambda x: math.expm1(c.gamma * x)) if c.yield_function == "exponential"
           else (lambda x: x))
    return c.reverse.k + amp * ell(xi) / ell(xi_r)


def _theta(c, branch: str, sig: float, temp: float, xi: float) -> float:
    """Θ of Eq. (3.23) without ΔC_v, written out (Λ = H forward, ε^t/ξ = H reverse here)."""
    b = c.forward if branch == "forward" else c.reverse
    dt = temp - c.T0
    return (sig * c.H + 0.5 * sig * sig * c.delta_S + sig * (c.alpha_M - c.alpha_A) * dt
            + b.rho_ds0 * temp - b.rho_du0 - c.hardening_slope(branch, xi) - b.a3)


@pytest.mark.parametrize("yield_function", ["linear", "exponential"])
@pytest.mark.parametrize("hardening,overrides", [
    ("cosine", {}), ("smooth", {"n1": 3.0, "n2": 5.0, "n3": 4.0, "n4": 3.0}),
    ("polynomial", {})])
def test_minor_branches_follow_the_closed_form_threshold(yield_function, hardening, overrides):
    """On a forward minor branch after a reversal at ξ_r (and a reverse one after ξ_r),
    every transforming state has Θ = Y_f(ξ) (forward) or -Θ = Y_r(ξ) (reverse) with the
    thresholds of the closed forms; the smooth exponents are not the shipped ones, so
    that an exponent read from a wrong slot shows."""
    m = Material.from_preset("wire-table4.3", "modified", hardening, yield_function,
                             overrides)
    c = m.constants
    sigma, temps = 150e6, [400.0, 300.0, 352.0, 300.0, 400.0]
    path = run_stress_path(m, [sigma], temps, steps_per_segment=500)
    scale = c.H * 1e6  # φ in MPa of driving stress
    checked = 0
    for k in range(1, len(path.states)):
        s, branch = path.states[k], int(path.branch[k])
        if branch not in (K.FORWARD, K.REVERSE) or not 1e-3 < s[K.S_XI] < 1 - 1e-3:
            continue
        xi_r = s[K.S_XI_R]
        if not 1e-3 < xi_r < 1 - 1e-3:
            continue  # the major loop: its thresholds are tested in test_calibration
        name = "forward" if branch == K.FORWARD else "reverse"
        th = _theta(c, name, s[K.S_SIG], s[K.S_T], s[K.S_XI])
        phi = (th if name == "forward" else -th) - _yield(c, name, s[K.S_XI], xi_r)
        assert abs(phi) / scale < 1e-6, (k, name, xi_r, phi / scale)
        checked += 1
    assert checked > 50


def test_paths_have_the_steps_they_say():
    """A path of n segments of s steps has n s + 1 rows (states, branches and tangents); a
    value held while the other path moves is held at every step."""
    assert np.allclose(piecewise_path([0.0, 1.0, 0.0], 4),
                       [0.25, 0.5, 0.75, 1.0, 0.75, 0.5, 0.25, 0.0])
    m = Material.from_preset("wire-table4.3")
    path = run_stress_path(m, [150e6], [300.0, 400.0, 300.0], steps_per_segment=50)
    assert path.states.shape == (101, K.NS) and path.tangents.shape == (101, K.NT)
    assert path.branch.shape == (101,) and np.all(path.stress == 150e6)
    assert np.allclose(path.temperature[[0, 50, 100]], [300.0, 400.0, 300.0])


def test_refined_starts_of_a_thermal_cycle_sit_on_the_phase_diagram():
    """``transformation_starts`` refines inside the step along both drives: on a thermal
    cycle at 150 MPa (the calibration stress of Table 4.3, where the phase diagram is met
    exactly) the reverse start is A_s + σ/C_A and the forward start M_s + σ/C_M, from the
    preset, at a coarse 1 K step."""
    pre = load_preset("wire-table4.3")
    m = Material.from_preset(pre)
    sigma = 150e6
    path = run_stress_path(m, [sigma], [300.0, 400.0, 300.0], steps_per_segment=100)
    starts = path.transformation_starts().set_index("branch")
    assert starts.loc["reverse", "temperature_K"] == pytest.approx(
        pre["A_s_K"] + sigma / pre["C_A_Pa_per_K"], abs=1e-6)
    assert starts.loc["forward", "temperature_K"] == pytest.approx(
        pre["M_s_K"] + sigma / pre["C_M_Pa_per_K"], abs=1e-6)


def test_tangent_with_the_delta_cv_term_against_finite_differences():
    """The consistent tangent with ΔC_v kept in Θ (``delta_cv_in_theta``) against finite
    differences: its ∂Θ/∂T carries the ΔC_v ln(T/T0) term."""
    m = Material.from_preset("wire-table4.3", overrides={"delta_cv_in_theta": True})
    path = run_stress_path(m, [150e6], [300.0, 400.0], steps_per_segment=400)
    out, tan = np.empty(K.NS), np.empty(K.NT)
    checked = 0
    for k in range(1, len(path.states), 7):
        s = path.states[k - 1]
        if path.branch[k] != K.REVERSE or not 0.05 < path.xi[k] < 0.95:
            continue
        temp = path.temperature[k]
        assert K.update_stress(m.p, s, 150e6, temp, out, tan) == K.REVERSE
        dxi_dt = tan[K.T_DXI_DT]
        h = 1e-4
        up, dn = np.empty(K.NS), np.empty(K.NT)
        K.update_stress(m.p, s, 150e6, temp + h, up, dn)
        lo = np.empty(K.NS)
        K.update_stress(m.p, s, 150e6, temp - h, lo, dn)
        assert dxi_dt == pytest.approx((up[K.S_XI] - lo[K.S_XI]) / (2 * h), rel=1e-4)
        checked += 1
    assert checked >= 3


def test_yield_ratio_in_closed_form_for_each_kind():
    """R(ξ) = L(ξ)/L(ξ_r) of Eqs (2.18), (2.20) on both branches, each kind against its own
    closed form (linear: (1-ξ)/(1-ξ_r) forward, ξ/ξ_r reverse; exponential with γ:
    expm1(γ(1-ξ))/expm1(γ(1-ξ_r)), expm1(γξ)/expm1(γξ_r)) and its slope."""
    import math

    from smasense.material import kernels as K

    gamma, xi_r = 7.0, 0.6
    for xi in (0.1, 0.45, 0.59):  # reverse: from ξ_r = 0.6 down
        lin, dlin = K._yield_ratio(K.YIELD_LINEAR, gamma, xi, xi_r, False)
        ex, dex = K._yield_ratio(K.YIELD_EXPONENTIAL, gamma, xi, xi_r, False)
        assert lin == pytest.approx(xi / xi_r, rel=1e-14) and dlin == pytest.approx(1 / xi_r)
        assert ex == pytest.approx(math.expm1(gamma * xi) / math.expm1(gamma * xi_r), rel=1e-14)
        assert dex == pytest.approx(gamma * math.exp(gamma * xi) / math.expm1(gamma * xi_r))
    for xi in (0.65, 0.8, 0.99):  # forward: from ξ_r = 0.6 up
        lin, _ = K._yield_ratio(K.YIELD_LINEAR, gamma, xi, xi_r, True)
        ex, _ = K._yield_ratio(K.YIELD_EXPONENTIAL, gamma, xi, xi_r, True)
        assert lin == pytest.approx((1 - xi) / (1 - xi_r), rel=1e-14)
        assert ex == pytest.approx(math.expm1(gamma * (1 - xi)) / math.expm1(gamma * (1 - xi_r)),
                                   rel=1e-14)


def test_the_original_model_defaults_to_polynomial_hardening():
    """Boyd-Lagoudas as published (Ch. 2): polynomial hardening and a constant threshold
    when no hardening is asked for, whatever form the preset's own model uses."""
    from smasense.material import Material

    c = Material.from_preset("wire-table4.3", model="boyd-lagoudas").constants
    assert (c.hardening, c.yield_function) == ("polynomial", "constant")


def test_a_path_of_one_step_per_segment():
    """steps_per_segment = 1 is a valid path: one update per turning point."""
    from smasense.material import Material, run_strain_path

    path = run_strain_path(Material.from_preset("wire-table4.3"), [0.0, 0.01, 0.0], 300.0,
                           steps_per_segment=1)
    assert len(path.states) == 3
