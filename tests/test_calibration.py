"""Known answers of the calibration: the σ-T phase diagram of Sec. 2.4 and the constants of
Eqs (2.19), (2.21), (4.7) and Appendices A-C.

Tolerance derivation (used by every phase-diagram test below)
--------------------------------------------------------------
On a major-loop branch the hardening shape and the constants K = Y1 + a4, a3 cancel
exactly by construction (conditions 1-4 of Sec. 2.4), leaving for each of the four points
X ∈ {M_s, M_f, A_s, A_f} (Δα = 0, the ΔC_v term off):

    H σ + ½ ΔS σ² - a3_ΔS = H σ_X,        σ_X = C (T - X),   a3_ΔS = ½ ΔS σ_c²,

where σ_c is the calibration stress. The study's closed forms neglect ½ ΔS σ² - a3_ΔS, so
the model's transformation stress σ* differs from the phase-diagram value σ_X by

    σ* - σ_X = ½ ΔS (σ_c² - σ*²) / H  ≈  ½ ΔS (σ_c² - σ_X²) / (H + ΔS σ_X)  =: δ_X .

Each test asserts (i) that σ* is the exact root of the quadratic above to 1e-9 relative
(the return mapping converges to 1e-8 MPa of driving stress) and (ii) that
|σ* - σ_X| <= 1.1 |δ_X| + 1 kPa, the bound from the neglected terms alone. Under constant
stress the same equation read for T gives the shifted transformation temperatures
T_X(σ) = X + σ/C + ½ ΔS (σ² - σ_c²) / (C H).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from smasense.material import Material, run_strain_path
from smasense.material.constants import derive_constants
from smasense.parameters import load_preset

from .conftest import HARDENING_CASES, bisect_stress, xi_after_stress


def exact_root(c, sigma_x):
    """Positive root of H σ + ½ΔS σ² = H σ_X + ½ΔS σ_c² (see the module docstring)."""
    a3 = 0.5 * c.delta_S * c.calibration_stress**2
    rhs = c.H * sigma_x + a3
    if abs(c.delta_S) < 1e-30:
        return rhs / c.H
    return (-c.H + math.sqrt(c.H**2 + 2 * c.delta_S * rhs)) / c.delta_S


def neglected(c, sigma_x):
    """δ_X: the phase-diagram error the neglected ΔS terms allow."""
    return 0.5 * c.delta_S * (c.calibration_stress**2 - sigma_x**2) / (c.H + c.delta_S * sigma_x)


def pseudoelastic_temperatures(m):
    c = m.constants
    return [c.A_f + 10.0, c.A_f + 35.0, c.A_f + 60.0]


MODELS = [("modified", None), ("boyd-lagoudas", None), ("branco", None)]


@pytest.mark.parametrize("preset,hardening", HARDENING_CASES)
@pytest.mark.parametrize("model,yield_function", MODELS)
def test_major_loop_meets_phase_diagram(preset, hardening, model, yield_function):
    m = Material.from_preset(preset, model, hardening, yield_function)
    c = m.constants
    for temp in pseudoelastic_temperatures(m):
        pd = c.phase_diagram(temp)
        top = 1.3 * pd["sigma_Mf"]
        austenite = m.initial_state(temp, xi=0.0, stress=0.0)
        martensite = m.initial_state(temp, xi=1.0, stress=top)
        found = {
            "sigma_Ms": bisect_stress(m, austenite, temp, 0.0, top, lambda x: x > 0.0),
            "sigma_Mf": bisect_stress(m, austenite, temp, 0.0, top, lambda x: x >= 1.0),
            "sigma_As": bisect_stress(m, martensite, temp, top, 0.0, lambda x: x < 1.0),
            "sigma_Af": bisect_stress(m, martensite, temp, top, 0.0, lambda x: x <= 0.0),
        }
        for key, sigma in found.items():
            target = pd[key]
            assert sigma == pytest.approx(exact_root(c, target), rel=1e-9), (key, temp)
            assert abs(sigma - target) <= 1.1 * abs(neglected(c, target)) + 1e3, (key, temp)


def test_strain_driven_major_loop_starts_agree_with_exact_roots(table21_cosine):
    m = table21_cosine
    c = m.constants
    path = run_strain_path(m, [0.0, 0.09, 0.0], 295.0, steps_per_segment=300)
    starts = path.transformation_starts()
    pd = c.phase_diagram(295.0)
    fwd, rev = starts.iloc[0], starts.iloc[1]
    assert fwd.branch == "forward" and rev.branch == "reverse"
    assert fwd.stress_Pa == pytest.approx(exact_root(c, pd["sigma_Ms"]), rel=1e-8)
    assert rev.stress_Pa == pytest.approx(exact_root(c, pd["sigma_As"]), rel=1e-8)


@pytest.mark.parametrize("preset,hardening", HARDENING_CASES)
@pytest.mark.parametrize("stress_MPa", [50.0, 150.0, 250.0])
def test_constant_stress_shifts_transformation_temperatures(preset, hardening, stress_MPa):
    """Under constant stress the transformation temperatures shift by σ/C (Clausius-
    Clapeyron), up to the neglected ΔS term derived in the module docstring."""
    m = Material.from_preset(preset, "modified", hardening)
    c = m.constants
    sigma = stress_MPa * 1e6
    shifted = c.transformation_temperatures(sigma)
    lo_t, hi_t = c.M_f - 60.0 + sigma / c.C_M, c.A_f + 60.0 + sigma / c.C_A
    austenite = m.initial_state(hi_t, xi=0.0, stress=sigma)
    martensite = m.initial_state(lo_t, xi=1.0, stress=sigma)

    def xi_at(state, temp):
        return xi_after_stress(m, state, sigma, temp)

    def bisect_t(state, a, b, pred):
        for _ in range(80):
            mid = 0.5 * (a + b)
            if pred(xi_at(state, mid)):
                b = mid
            else:
                a = mid
        return 0.5 * (a + b)

    found = {
        "M_s": bisect_t(austenite, hi_t, lo_t, lambda x: x > 0.0),
        "M_f": bisect_t(austenite, hi_t, lo_t, lambda x: x >= 1.0),
        "A_s": bisect_t(martensite, lo_t, hi_t, lambda x: x < 1.0),
        "A_f": bisect_t(martensite, lo_t, hi_t, lambda x: x <= 0.0),
    }
    for key, temp in found.items():
        slope = c.C_M if key.startswith("M") else c.C_A
        correction = 0.5 * c.delta_S * (sigma**2 - c.calibration_stress**2) / (slope * c.H)
        assert temp == pytest.approx(shifted[key] + correction, abs=1e-6), key
        assert abs(temp - shifted[key]) <= 1.1 * abs(correction) + 1e-3, key
    if abs(sigma - c.calibration_stress) < 1e3:  # at σ_c the shift is σ/C exactly
        assert found["A_s"] - c.A_s == pytest.approx(sigma / c.C_A, abs=1e-6)


def test_delta_cv_term_decision():
    """Why Θ leaves out ΔC_v by default (docs/material.md): with the tabulated volumetric
    heat capacities (ΔC_v = -1.414e6 J/m^3K) the term -ΔC_v[(T-T0) - T ln(T/T0)] ≈
    ΔC_v (T-T0)²/(2 T0) moves the zero-stress A_f of Table 4.3 to the root of
    T - A_f = ΔC_v f(T)/ρΔs0, about 11 K lower, which the calibration (done at T = T0, where
    the term vanishes) cannot absorb; the shipped phase diagram would be off by that much."""
    base = load_preset("wire-table4.3")
    with_cv = base.with_overrides({"delta_cv_in_theta": True})
    c_off = derive_constants(base, "modified", "smooth")
    c_on = derive_constants(with_cv, "modified", "smooth")
    assert c_off.delta_cv == 0.0
    assert c_on.delta_cv == pytest.approx(4.506e6 - 5.92e6)

    def a_f_at_low_stress(c):
        m = Material(base, c)
        sigma = 20e6
        st = m.initial_state(300.0, xi=1.0, stress=sigma)
        lo, hi = 300.0, 450.0
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if xi_after_stress(m, st, sigma, mid) <= 0.0:
                hi = mid
            else:
                lo = mid
        return hi - sigma / c.C_A

    # the reverse finish at (almost) zero stress solves T - A_f = ΔC_v f(T) / ρΔs0,
    # f(T) = (T - T0) - T ln(T/T0); iterate to the fixed point
    # (the stress adds its σ/C shift and the ΔS term ds_term below)
    ds_term = 0.5 * c_off.delta_S * (20e6**2 - c_off.calibration_stress**2) / (
        c_off.C_A * c_off.H)  # the ΔS term of the module docstring, -0.61 K here
    t = c_on.A_f
    for _ in range(50):
        f = (t - c_on.T0) - t * math.log(t / c_on.T0)
        t = c_on.A_f + 20e6 / c_on.C_A + ds_term + c_on.delta_cv * f / c_on.reverse.rho_ds0
    predicted = t - c_on.A_f - 20e6 / c_on.C_A - ds_term
    shift_on = a_f_at_low_stress(c_on) - c_on.A_f - ds_term
    shift_off = a_f_at_low_stress(c_off) - c_off.A_f - ds_term
    assert abs(shift_off) < 1e-6
    assert abs(shift_on) > 10.0
    assert shift_on == pytest.approx(predicted, abs=1e-6)


# -- the constants of Eqs (2.19), (2.21), (4.7) against their printed closed forms ----------
@pytest.mark.parametrize("xi_r", [0.1, 0.35, 0.5, 0.8, 0.95])
def test_linear_cosine_yield_parameters_match_appendix_a(xi_r):
    c = derive_constants(load_preset("branco-table2.1"), "modified", "cosine", "linear")
    rds0 = -c.C_M * c.H
    a1 = math.pi / (c.M_s - c.M_f)
    a2 = math.pi / (c.A_f - c.A_s)
    acos = math.acos(2 * xi_r - 1)
    y = c.yield_parameters(xi_r)
    assert y["Y2"] == pytest.approx(rds0 * (math.pi - acos) / (a1 * xi_r * (1 - xi_r)))  # A.17
    assert y["Y3"] == pytest.approx(rds0 * acos / (a2 * xi_r * (1 - xi_r)))  # A.16
    assert y["Y1_forward"] + y["a4"] == pytest.approx(0.5 * rds0 * (c.M_s - c.A_f))  # A.13


@pytest.mark.parametrize("xi_r", [0.1, 0.5, 0.9])
def test_exponential_cosine_yield_parameters_match_appendix_b(xi_r):
    c = derive_constants(load_preset("branco-table2.1"), "modified", "cosine", "exponential")
    g = c.gamma
    rds0 = -c.C_M * c.H
    a1 = math.pi / (c.M_s - c.M_f)
    a2 = math.pi / (c.A_f - c.A_s)
    acos = math.acos(2 * xi_r - 1)
    y = c.yield_parameters(xi_r)
    y2 = rds0 * (math.pi - acos) / (a1 * xi_r * math.expm1(g * (1 - xi_r)))  # B.17
    assert y["Y2"] == pytest.approx(y2)
    assert y["Y3"] == pytest.approx(rds0 * acos / (a2 * (1 - xi_r) * math.expm1(g * xi_r)))


@pytest.mark.parametrize("xi_r", [0.1, 0.5, 0.9])
def test_smooth_constants_match_eq_4_7(xi_r):
    c = derive_constants(load_preset("wire-table4.3"), "modified", "smooth", "exponential")
    n1, n2, n3, n4 = c.forward.n_a, c.forward.n_b, c.reverse.n_a, c.reverse.n_b
    g = c.gamma
    rds0_f, rds0_r = -c.C_M * c.H, -c.C_A * c.H
    a1 = rds0_f * (c.M_f - c.M_s)
    a2 = rds0_r * (c.A_s - c.A_f)
    y = c.yield_parameters(xi_r)
    y2 = -a1 * (1 + xi_r**n1 - (1 - xi_r) ** n2) / (2 * xi_r * math.expm1(g * (1 - xi_r)))
    y3 = -a2 * (1 - xi_r**n3 + (1 - xi_r) ** n4) / (2 * (1 - xi_r) * math.expm1(g * xi_r))
    assert y["Y2"] == pytest.approx(y2)  # C.21
    assert y["Y3"] == pytest.approx(y3)  # C.20
    assert c.forward.k == pytest.approx(rds0_f * (c.M_s + c.M_f - c.A_s - c.A_f) / 4)  # C.16
    # C.17, for equal branch constants (C_A = C_M); a4 only keeps G continuous
    same = derive_constants(
        load_preset("wire-table4.3", {"C_A_Pa_per_K": 10e6}), "modified", "smooth")
    a1s, a2s = -10e6 * c.H * (c.M_f - c.M_s), -10e6 * c.H * (c.A_s - c.A_f)
    a4 = (a2s / 4) * (xi_r**n3 / (n3 + 1) + (1 - xi_r) ** (n4 + 1) / (xi_r * (n4 + 1))) - (
        a1s / 4) * (xi_r**n1 / (n1 + 1) + (1 - xi_r) ** (n2 + 1) / (xi_r * (n2 + 1)))
    assert same.a4(xi_r) == pytest.approx(a4)


@pytest.mark.parametrize("xi_r", [0.05, 0.3, 0.6, 0.99])
def test_a4_keeps_gibbs_energy_continuous_and_corrects_printed_sign(xi_r):
    """Condition 5: h_f^fwd(ξ_r) = h_f^rev(ξ_r). Eq. (A.14) as printed subtracts the
    square-root term; integrating (A.1) gives +sqrt(1-(2ξ_r-1)²)/(4ξ_r)."""
    c = derive_constants(load_preset("branco-table2.1"), "modified", "cosine", "linear")
    a4 = c.a4(xi_r)
    h_fwd = c.hardening_energy("forward", xi_r) + (c.forward.a3 + a4) * xi_r
    h_rev = c.hardening_energy("reverse", xi_r) + (c.reverse.a3 - a4) * xi_r
    assert h_fwd == pytest.approx(h_rev, rel=1e-12, abs=1e-6)
    u = 2 * xi_r - 1
    rds0 = -c.C_M * c.H
    scale = rds0 * ((c.M_s - c.M_f) - (c.A_f - c.A_s)) / math.pi  # ρΔs0 (1/a1 - 1/a2)
    bracket = math.pi / 2 - u * math.acos(u) / (4 * xi_r) - math.pi / (4 * xi_r)
    root = math.sqrt(1 - u * u) / (4 * xi_r)
    assert a4 == pytest.approx((bracket + root) * scale)
    if root * abs(scale) > 1.0:
        assert a4 != pytest.approx((bracket - root) * scale)


def test_major_loop_amplitudes_vanish_at_the_ends():
    """D13: the products Y2 ξ_r and Y3 (1 - ξ_r) stay finite; on the major loop
    (ξ_r = 0 forward, ξ_r = 1 reverse) they are exactly zero."""
    for preset, hardening in HARDENING_CASES:
        c = derive_constants(load_preset(preset), "modified", hardening)
        assert c.yield_parameters(0.0)["Y2_xi_r_L"] == 0.0
        assert c.yield_parameters(1.0)["Y3_1mxi_r_L"] == pytest.approx(0.0, abs=1e-9)
        assert np.isfinite(c.yield_parameters(1e-9)["Y2_xi_r_L"])


@pytest.mark.parametrize("hardening", ["polynomial", "smooth"])
@pytest.mark.parametrize("xi_r", [0.05, 0.5, 0.95])
def test_a4_keeps_gibbs_energy_continuous_for_every_hardening(hardening, xi_r):
    """Condition 5 for the polynomial (D12) and smooth forms: h_f^fwd(ξ_r) = h_f^rev(ξ_r),
    with the energies written as in Eqs (4.6) and D12 (½ b ξ² for the polynomial)."""
    preset = "branco-table2.1" if hardening == "polynomial" else "wire-table4.3"
    c = derive_constants(load_preset(preset), "modified", hardening, "linear")
    a4 = c.a4(xi_r)
    if hardening == "polynomial":
        e_f, e_r = 0.5 * c.forward.c * xi_r**2, 0.5 * c.reverse.c * xi_r**2
    else:
        def energy(b):
            return b.c * (xi_r ** (b.n_a + 1) / (b.n_a + 1)
                          + (1 - xi_r) ** (b.n_b + 1) / (b.n_b + 1))
        e_f, e_r = energy(c.forward), energy(c.reverse)
    h_fwd = e_f + (c.forward.a3 + a4) * xi_r
    h_rev = e_r + (c.reverse.a3 - a4) * xi_r
    assert h_fwd == pytest.approx(h_rev, rel=1e-12, abs=1e-6)
    assert a4 == pytest.approx((e_r - e_f + (c.reverse.a3 - c.forward.a3) * xi_r) / (2 * xi_r))
