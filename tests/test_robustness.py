"""Estimators on wires they were not built from (D28): the wire-level unknowns of PF-h, the
stroke band, the coverage metric, and the robustness reproduction."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smasense.errors import InputError, SmasenseError
from smasense.estimators import EstimateResult, FilterModel, errors_against_truth, make_estimator
from smasense.estimators.base import STROKE_TOLERANCE, band_coverage
from smasense.estimators.model import PURE_SNAP, reconstruct, step_state
from smasense.estimators.particle import (
    NPP,
    NSM,
    PP_C,
    PP_CN,
    PP_KA,
    PP_MN,
    PP_TS,
    SM_DT,
    SM_R,
    SM_V_SMA,
    SM_VAR_R,
    CoolingPrior,
    propagate_particles,
)
from smasense.experiments import case_scenario, run_scenario
from smasense.material import Material
from smasense.material import kernels as K
from smasense.parameters import load_preset
from smasense.systems import VWireActuator
from smasense.systems import coupled as W

from .conftest import assert_band_adds_the_gap, assert_rms_within_bands

TEMPERATURES = ("M_f_K", "M_s_K", "A_s_K", "A_f_K")


@pytest.mark.parametrize("shift", [-6.0, 3.5])
def test_shift_of_a_particle_is_the_shifted_wire(shift):
    """A particle's shift s of the transformation temperatures (ρΔu0 + ρΔs0 s on each
    branch) steps exactly as the preset with M_f, M_s, A_s, A_f all moved by s (with the
    calibration stress and unequal C_A, C_M of the Table 4.3 wire)."""
    pre = load_preset("wire-table4.3")
    moved = pre.with_overrides({k: pre[k] + shift for k in TEMPERATURES})
    nominal, shifted = VWireActuator.from_preset(pre), VWireActuator.from_preset(moved)
    p_moved = Material.from_preset(moved).p
    assert np.allclose(np.delete(nominal.p, [K.P_FWD + K.B_RDU0, K.P_REV + K.B_RDU0]),
                       np.delete(p_moved, [K.P_FWD + K.B_RDU0, K.P_REV + K.B_RDU0]), rtol=0)
    # heat the wire through its reverse transformation and cool it back, step by step
    state = np.array(nominal.initial_state)
    ref = np.array(nominal.initial_state)
    tmp, mat, tan, sub = np.empty(W.NW), np.empty(K.NS), np.empty(K.NT), np.empty(W.NW)
    pars = np.zeros((1, NPP))
    pars[0, PP_C] = pars[0, PP_KA] = pars[0, PP_CN] = pars[0, PP_MN] = 1.0
    pars[0, PP_TS] = shift
    out_s, out_p, loglik = np.empty((1, W.NW)), np.empty((1, NPP)), np.empty(1)
    sample = np.zeros(NSM)
    sample[SM_DT], sample[SM_R], sample[SM_VAR_R] = 0.05, 45.0, 1.0
    prior = CoolingPrior().packed(0.05)
    q_std = np.zeros(8)
    xis = []
    for k in range(600):
        v = 18.0 if k < 300 else 0.5
        sample[SM_V_SMA] = v
        propagate_particles(nominal.p, nominal.q, state[None, :], pars, prior, sample,
                            np.zeros((1, 7)), np.zeros((1, 2)), q_std, out_s, out_p, loglik)
        state = out_s[0].copy()
        # the rig is the nominal one (q): the resistivity stays referred to the preset's A_f
        assert step_state(shifted.p, nominal.q, ref, v, math.nan, 0.05, tmp, mat, tan,
                          sub) >= 0
        reconstruct(shifted.p, nominal.q, tmp, tmp[K.S_T], tmp[K.S_SIG], ref, PURE_SNAP)
        assert state[K.S_T] == pytest.approx(ref[K.S_T], abs=1e-6)
        assert state[K.S_XI] == pytest.approx(ref[K.S_XI], abs=1e-7)
        assert state[W.W_X] == pytest.approx(ref[W.W_X], abs=1e-9)
        xis.append(state[K.S_XI])
    assert min(xis) < 0.1 and max(xis[-50:]) > 0.5  # it did transform both ways



def test_the_parameter_walks_step_as_documented():
    """One step of each particle's parameter walks, against the formulas of D28 and D35:
    k_A + q z and the shift + q z (reflected at their bounds), c_n and the model-error scale
    m as log-normal walks, exp(log c + q z) (reflected in log at theirs). Particle 0 stays
    inside every bound, particle 1 crosses each upper one."""
    from smasense.estimators.particle import CN_BOUNDS, KA_BOUNDS, MN_BOUNDS, TS_BOUND_K

    rig = VWireActuator.from_preset(load_preset("wire-table4.3"))
    states = np.array([rig.initial_state, rig.initial_state])
    pars = np.zeros((2, NPP))
    pars[:, PP_C] = 1.0
    pars[:, PP_KA] = [1.0, KA_BOUNDS[1] - 0.001]
    pars[:, PP_CN] = [1.1, CN_BOUNDS[1] * 0.99]
    pars[:, PP_TS] = [2.0, TS_BOUND_K - 0.5]
    pars[:, PP_MN] = [1.5, MN_BOUNDS[1] * 0.98]
    q_std = np.array([0.0, 0.0, 0.0, 1e-3, 0.05, 0.4, 0.03, 0.0])
    noise = np.zeros((2, 7))
    noise[:, 3:7] = [[0.7, -1.2, 0.9, 1.6], [3.0, 1.0, 2.5, 2.0]]
    sample = np.zeros(NSM)
    sample[SM_DT], sample[SM_R], sample[SM_VAR_R], sample[SM_V_SMA] = 0.05, 45.0, 1.0, 2.0
    out_s, out_p, loglik = np.empty((2, W.NW)), np.empty((2, NPP)), np.empty(2)
    propagate_particles(rig.p, rig.q, states, pars, CoolingPrior().packed(0.05), sample,
                        noise, np.zeros((2, 2)), q_std, out_s, out_p, loglik)

    def reflect(u, hi):  # each crossing here is of the upper bound, once
        return u if u <= hi else 2.0 * hi - u

    for i in range(2):
        z = noise[i]
        ka = reflect(pars[i, PP_KA] + 1e-3 * z[3], KA_BOUNDS[1])
        cn = math.exp(reflect(math.log(pars[i, PP_CN]) + 0.05 * z[4], math.log(CN_BOUNDS[1])))
        ts = reflect(pars[i, PP_TS] + 0.4 * z[5], TS_BOUND_K)
        mn = math.exp(reflect(math.log(pars[i, PP_MN]) + 0.03 * z[6], math.log(MN_BOUNDS[1])))
        got = out_p[i, [PP_KA, PP_CN, PP_TS, PP_MN]]
        np.testing.assert_allclose(got, [ka, cn, ts, mn], rtol=1e-12)
    assert out_p[1, PP_KA] < KA_BOUNDS[1] and out_p[1, PP_MN] < MN_BOUNDS[1]
    assert out_p[1, PP_TS] < TS_BOUND_K and out_p[1, PP_CN] < CN_BOUNDS[1]


def test_stress_walks_faster_only_where_a_step_ends_mid_transformation():
    """D45: σ's process noise is q_std[7] for a particle whose model step ends with
    0 < ξ < 1 and q_std[1] otherwise. At rest (pure martensite) a unit draw with q_std[1] = 0
    leaves the step's σ as it was, whatever q_std[7]; heated into the transformation, the
    same draw moves σ by q_std[7]."""
    rig = VWireActuator.from_preset(load_preset("wire-table4.3"))
    pars = np.zeros((1, NPP))
    pars[0, PP_C] = pars[0, PP_KA] = pars[0, PP_CN] = pars[0, PP_MN] = 1.0
    sample = np.zeros(NSM)
    sample[SM_DT], sample[SM_R], sample[SM_VAR_R] = 0.05, 45.0, 1.0
    prior = CoolingPrior().packed(0.05)
    out_s, out_p, loglik = np.empty((1, W.NW)), np.empty((1, NPP)), np.empty(1)

    def step(state, volts, q_transforming, z_sigma):
        sample[SM_V_SMA] = volts
        noise = np.zeros((1, 7))
        noise[0, 1] = z_sigma
        q_std = np.zeros(8)
        q_std[7] = q_transforming
        propagate_particles(rig.p, rig.q, state[None, :], pars, prior, sample, noise,
                            np.zeros((1, 2)), q_std, out_s, out_p, loglik)
        return out_s[0].copy()

    rest = np.array(rig.initial_state)
    assert step(rest, 0.9, 6e6, 1.0)[K.S_SIG] == step(rest, 0.9, 6e6, 0.0)[K.S_SIG]
    state = rest
    while not 0.3 < state[K.S_XI] < 0.9:  # heat until the wire is mid-transformation
        state = step(state, 16.0, 0.0, 0.0)
    moved = step(state, 16.0, 6e6, 1.0)[K.S_SIG] - step(state, 16.0, 6e6, 0.0)[K.S_SIG]
    assert moved == pytest.approx(6e6, rel=1e-9)


def test_the_plain_pf_follows_a_wire_whose_transformation_its_model_gets_wrong():
    """D45: on a population wire (W01 of tolerance, seed 123: not the judged seed 0) the plain
    PF with the study's noise (0.01 K, 0.1 MPa) follows its nominal model's transformation,
    not the wire's (26 % of δ_max at 300 particles); with σ walking 6 MPa per sample
    mid-transformation and T 0.05 K it follows R (3 %), and its band holds the truth more
    often."""
    run = run_scenario(case_scenario("W01/PH-L-natural", population_seed=123))
    model = FilterModel.from_rig(run.rig)
    new = make_estimator("pf", model, particles=300, seed=1)
    d = new.describe()
    assert d["process_noise_stress_transforming_Pa"] == 6e6
    assert d["process_noise_temperature_K"] == 0.05
    study = make_estimator("pf", model, particles=300, seed=1, q_temperature=0.01,
                           q_stress_transforming=0.1e6)
    e_new = errors_against_truth(new.run(run), run)
    e_study = errors_against_truth(study.run(run), run)
    assert e_new["rms_pct"] < 0.3 * e_study["rms_pct"]
    assert e_new["coverage_2sigma"] > e_study["coverage_2sigma"] + 0.2
    # PF-h keeps the study's: its h already follows what the model gets wrong
    assert make_estimator("pf-h", model, particles=20).describe()[
        "process_noise_stress_transforming_Pa"] == 0.1e6


def test_pf_hs_band_covers_its_companions_hypothesis():
    """D57: on a wire its model is not (W02 of tolerance, seed 123, a development set),
    PF-h's reported variance adds κ = 1.5 times the squared gap to its fan-free companion
    EKF, exactly, for δ, T and σ; the estimate itself is untouched, the gap is no rounding,
    and the band holds the truth more often."""
    run = run_scenario(case_scenario("W02/PC-L-natural", population_seed=123))
    model = FilterModel.from_rig(run.rig)
    plain = make_estimator("pf-h", model, particles=50, seed=2, companion_gap_weight=0.0)
    wide = make_estimator("pf-h", model, particles=50, seed=2)
    assert wide.describe()["companion_gap_weight"] == 1.5
    assert make_estimator("pf", model, particles=20).describe()["companion_gap_weight"] == 0.0
    for f in (plain, wide):
        f.stroke_tolerance = 0.0  # (D28's term alone, tested apart)
    gaps = []
    for a, b in zip(plain.filter(run), wide.filter(run), strict=True):
        gaps.append(assert_band_adds_the_gap(a, b, wide._companion.s, 1.5))
    assert max(gaps) > 0.1 * float(np.abs(run.frame.true_delta_m).max())
    cov = [errors_against_truth(f.run(run), run)["coverage_2sigma"] for f in (plain, wide)]
    assert cov[0] < 0.3 and cov[1] > 0.85, cov  # measured: 17 % and 92 %


@pytest.mark.parametrize("weight", [-1.0, math.nan, math.inf, 101.0])
def test_a_companion_gap_weight_outside_its_range_is_refused(natural_run, weight):
    with pytest.raises(InputError, match="companion_gap_weight"):
        make_estimator("pf-h", FilterModel.from_rig(natural_run.rig), particles=20,
                       companion_gap_weight=weight)


@pytest.mark.parametrize(("name", "kappa", "coverage"), [("ekf", 0.25, (0.3, 0.45)),
                                                       ("ukf", 0.5, (0.3, 0.55))])
def test_the_gaussian_filters_band_covers_their_open_loop(name, kappa, coverage):
    """D61: on a wire its model is not (W02 of tolerance, seed 123, a development set), the
    EKF's (UKF's) reported variance adds κ = 0.25 (0.5) times the squared gap to its open
    loop, exactly, for δ, T and σ; the open loop is the model on the voltage alone (the
    ``open-loop`` baseline's mean); the estimate itself is untouched, and the band holds
    the truth more often. EKF-h, UKF-h, the open-loop baseline and PF-h's companion carry
    none."""
    run = run_scenario(case_scenario("W02/PC-L-natural", population_seed=123))
    model = FilterModel.from_rig(run.rig)
    plain = make_estimator(name, model, open_loop_gap_weight=0.0)
    wide = make_estimator(name, model)
    assert wide.describe()["open_loop_gap_weight"] == kappa
    for other in ("ekf-h", "ukf-h", "open-loop"):
        assert make_estimator(other, model).describe()["open_loop_gap_weight"] == 0.0
    pfh = make_estimator("pf-h", model, particles=20)
    pfh.current()
    assert pfh._companion.open_loop_gap_weight == 0.0 and pfh._companion.open_loop is None
    for f in (plain, wide):
        f.stroke_tolerance = 0.0  # (D28's term alone, tested apart)
    gaps, loop = [], []
    for a, b in zip(plain.filter(run), wide.filter(run), strict=True):
        gaps.append(assert_band_adds_the_gap(a, b, wide.open_loop, kappa))
        loop.append(wide.open_loop[W.W_X])
    d_max = float(np.abs(run.frame.true_delta_m).max())
    assert max(gaps) > 0.1 * d_max
    baseline = make_estimator("open-loop", model).run(run).frame.delta_m.to_numpy()
    assert np.max(np.abs(np.array(loop) - baseline)) < 1e-6 * d_max  # measured: 8e-10
    cov = [errors_against_truth(f.run(run), run)["coverage_2sigma"] for f in (plain, wide)]
    # measured: EKF 19 % and 50 %, UKF 19 % and 63 %
    assert cov[0] < coverage[0] and cov[1] > coverage[1], cov


@pytest.mark.parametrize("weight", [-1.0, math.nan, math.inf, 101.0])
def test_an_open_loop_gap_weight_outside_its_range_is_refused(natural_run, weight):
    for name in ("ekf", "ukf"):
        with pytest.raises(InputError, match="open_loop_gap_weight"):
            make_estimator(name, FilterModel.from_rig(natural_run.rig),
                           open_loop_gap_weight=weight)


def test_a_process_noise_that_is_no_noise_is_refused():
    model = FilterModel.from_rig(run_scenario(case_scenario("PH-L-natural")).rig)
    for key in ("q_stress_transforming", "q_stress", "q_temperature"):
        for bad in (-1.0, math.nan, math.inf):
            with pytest.raises(InputError, match=key):
                make_estimator("pf", model, particles=20, **{key: bad})


def test_particles_snap_to_a_pure_phase_within_two_percent():
    """docs/estimators.md (D16): the particle filters snap a rebuilt ξ within 0.02 of a pure
    phase of the reference to it; the Gaussian filters (snap 0) do not. From the rig's
    martensitic rest state, the stresses whose equilibrium ξ is 0.985 and 0.975: the first
    snaps back to 1, the second stays."""
    rig = VWireActuator.from_preset(load_preset("wire-table4.3"))
    ref = np.array(rig.initial_state)
    assert ref[K.S_XI] == 1.0
    out = np.empty(W.NW)

    def xi_at(sigma, snap):
        reconstruct(rig.p, rig.q, ref, ref[K.S_T], sigma, out, snap)
        return out[K.S_XI]

    def sigma_for(target):  # ξ(σ) falls as σ moves away from the rest: bisect
        lo, hi = ref[K.S_SIG], ref[K.S_SIG]
        step = 1e6
        while xi_at(hi, 0.0) > target:
            hi += step
            step *= 2
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if xi_at(mid, 0.0) > target else (lo, mid)
        return 0.5 * (lo + hi)

    near, far = sigma_for(0.985), sigma_for(0.975)
    assert xi_at(near, 0.0) == pytest.approx(0.985, abs=1e-6)
    assert xi_at(far, 0.0) == pytest.approx(0.975, abs=1e-6)
    assert xi_at(near, PURE_SNAP) == 1.0
    assert xi_at(far, PURE_SNAP) == pytest.approx(0.975, abs=1e-6)

@pytest.fixture(scope="module")
def natural_run():
    return run_scenario(case_scenario("PH-L-natural"))


@pytest.fixture(scope="module")
def rebuild_references():
    """Filter states along each system's natural heating, stepped by the filters' own model
    on the run's voltage: pure martensite at rest, transforming, and (V-wire) austenite."""
    refs = []
    for case in ("PH-L-natural", "PH-NL-natural"):
        run = run_scenario(case_scenario(case))
        model = FilterModel.from_rig(run.rig)
        v = run.without_truth().frame.v_sma_V.to_numpy()
        s, out = np.array(model.initial_state), np.empty(W.NW)
        mat, tan, sub = np.empty(K.NS), np.empty(K.NT), np.empty(W.NW)
        for k in range(len(v)):
            assert step_state(model.p, model.q, s, v[k], math.nan, model.dt, out, mat, tan,
                              sub) >= 0
            s = out.copy()
            if k % 10 == 0:
                refs.append((model, s))
    return refs


@settings(max_examples=300, deadline=None)
@given(pick=st.floats(0.0, 1.0), d_temp=st.floats(-0.5, 0.5), d_sigma=st.floats(-20e6, 20e6),
       snap=st.sampled_from([0.0, PURE_SNAP]))
def test_a_rebuilt_state_is_consistent_to_rounding(rebuild_references, pick, d_temp, d_sigma,
                                                   snap):
    """D56: the rebuild from (T, σ) stops its Newton iterations at a step of 1e-9 and moves
    ε (and, on a pure phase, σ) along their slopes by the last step instead of evaluating
    again. The state must still be the exact equilibrium to rounding: ε that of its x, the
    mechanism's σ_eq(x) its σ, the material's ε = S(ξ) σ + α(ξ) ΔT + H ξ (a sign or a stale
    value in either update is off by 1e-11 in strain or by pascals)."""
    model, ref = rebuild_references[min(int(pick * len(rebuild_references)),
                                        len(rebuild_references) - 1)]
    p, q = model.p, model.q
    out = np.empty(W.NW)
    temp, sigma = ref[K.S_T] + d_temp, ref[K.S_SIG] + d_sigma
    reconstruct(p, q, ref, temp, sigma, out, snap)
    eps, _, sig_eq, dsig_eq = W.kinematics(q, out[W.W_X], ref[W.W_XP], ref[W.W_VP],
                                           ref[W.W_AP], ref[W.W_DT])
    assert out[K.S_T] == temp
    assert abs(out[K.S_EPS] - eps) < 1e-14
    assert abs(out[K.S_SIG] - sig_eq) < 1e-3 + 1e-15 * abs(dsig_eq)
    xi = out[K.S_XI]
    dt = temp - p[K.P_T0]
    material_eps = ((p[K.P_S_A] + xi * p[K.P_DS]) * out[K.S_SIG]
                    + (p[K.P_ALPHA_A] + xi * p[K.P_DALPHA]) * dt + p[K.P_H] * xi)
    assert abs(out[K.S_EPS] - material_eps) < 1e-14
    if 0.0 < xi < 1.0:  # not snapped nor clipped: the σ asked for
        assert out[K.S_SIG] == sigma



def test_a_particle_of_the_other_model_form_carries_the_presets_delta_cv(natural_run):
    """D28's open model form: a share p_delta_cv of the particles keeps the ΔC_v term of Θ
    that the preset leaves out, with the ΔC_v the material model packs for that form
    (cv_M - cv_A from the preset's heat capacities), the others the preset's 0."""
    from smasense.estimators.particle import PP_DCV, ParticleFilter

    pre = load_preset(natural_run.rig["preset"])
    assert Material.from_preset(pre).p[K.P_DCV] == 0.0
    other = Material.from_preset(pre.with_overrides({"delta_cv_in_theta": True})).p[K.P_DCV]
    assert other != 0.0
    pf = ParticleFilter(FilterModel.from_rig(natural_run.rig), 400, estimate_h=True,
                        p_delta_cv=0.5, seed=3)
    pf.reset()
    forms, counts = np.unique(pf.pars[:, PP_DCV], return_counts=True)
    np.testing.assert_allclose(forms, sorted([0.0, other]), rtol=1e-12)
    assert 150 < counts.min()  # about half each


def test_a_cooling_prior_without_reversion_keeps_c():
    """``reversion_s`` 0 means no return of c to 1 (docs/estimators.md): the per-sample
    factor is 1, not a division by zero."""
    from smasense.estimators.particle import CP_REVERSION

    assert CoolingPrior(reversion_s=0.0).packed(0.05)[CP_REVERSION] == 1.0
    assert CoolingPrior(reversion_s=10.0).packed(0.05)[CP_REVERSION] == pytest.approx(
        math.exp(-0.005), rel=1e-15)

def test_stroke_band_is_added_in_quadrature(natural_run):
    """D28: σ_reported² = σ_filter² + (stroke_tolerance · |x - x_0|)², exactly."""
    model = FilterModel.from_rig(natural_run.rig)
    a = make_estimator("ekf", model)
    b = make_estimator("ekf", model)
    b.stroke_tolerance = 0.0
    fa, fb = a.run(natural_run).frame, b.run(natural_run).frame
    assert np.array_equal(fa.delta_m, fb.delta_m)  # the estimate itself is untouched
    expect = np.hypot(fb.delta_m_std, STROKE_TOLERANCE * np.abs(fb.delta_m))
    assert np.allclose(fa.delta_m_std[1:], expect[1:], rtol=1e-12, atol=0)
    assert a.describe()["stroke_tolerance"] == STROKE_TOLERANCE


def test_band_coverage_known_answer():
    frame = pd.DataFrame({"delta_m": [0.0, 1.0, 2.0, 3.0], "delta_m_std": [1.0] * 4})
    truth = np.array([1.9, -1.5, 2.0, 5.5])  # inside, outside, inside, outside
    assert band_coverage(frame, "delta_m", truth) == 0.5
    assert band_coverage(frame.drop(columns="delta_m_std"), "delta_m", truth) is None
    frame.loc[1, "delta_m_std"] = np.nan
    assert band_coverage(frame, "delta_m", truth) is None


def test_errors_report_coverage(natural_run):
    from smasense.estimators import errors_against_truth

    res = make_estimator("ekf", FilterModel.from_rig(natural_run.rig)).run(natural_run)
    m = errors_against_truth(res, natural_run)
    assert 0.9 <= m["coverage_2sigma"] <= 1.0
    bad = EstimateResult(res.frame.assign(delta_m_std=1e-9), "ekf", 0.0)
    assert errors_against_truth(bad, natural_run)["coverage_2sigma"] < 0.05


def test_pf_h_without_the_wire_prior_is_the_studys(natural_run):
    """The wire-level unknowns cost nothing when off: pf-h is unchanged (the same draws)
    and pf-h-wire with a zero prior is pf-h."""
    model = FilterModel.from_rig(natural_run.rig)
    a = make_estimator("pf-h", model, particles=50, seed=3).run(natural_run).frame
    b = make_estimator("pf-h-wire", model, particles=50, seed=3, p0_ka=0.005, p0_natural=0.0,
                       q_natural=0.0, p0_shift_K=0.0, q_shift_K=0.0,
                       p_delta_cv=0.0).run(natural_run).frame
    assert np.array_equal(a.delta_m, b.delta_m)


def test_pf_h_wire_learns_a_wires_resistivity_ratio():
    """A wire whose austenite resistivity is 3 % above the preset's (beside the matrix's
    overrides): the wire prior's k_A finds its ratio to the martensite resistivity that the
    calibration at rest fixes."""
    sc = case_scenario("PH-L-natural")
    sc = replace(sc, truth_overrides=(("h0_W_per_m2K", 1.05), ("h1_W_per_m2K3", 0.94),
                                      ("rho_A0_ohm_m", 1.06), ("rho_M0_ohm_m", 1.025)))
    run = run_scenario(sc)
    model = FilterModel.from_rig(run.rig)
    wire = make_estimator("pf-h-wire", model, particles=300, seed=1)
    wire.run(run)
    ka = float(wire._weights() @ wire.kas)
    assert ka == pytest.approx(1.06 / 1.025, abs=0.012)  # the ratio to the calibrated M


def test_pf_h_wire_keeps_its_shift_prior_inside_its_bounds():
    """The particles' shift of the transformation temperatures starts from its prior (std
    p0_shift_K = 3 K) and walks, reflected at ±TS_BOUND_K (D28): on a wire whose own shift
    is 0, after a heating and cooling, the posterior sits within the prior's few kelvin of it,
    inside the bounds and still spread (a walk clamped to one bound puts every particle at
    +15 K)."""
    from smasense.estimators.particle import PP_TS, TS_BOUND_K

    run = run_scenario(replace(case_scenario("PH-L-natural"), duration_s=60.0))
    wire = make_estimator("pf-h-wire", FilterModel.from_rig(run.rig), particles=200, seed=1)
    wire.run(run)
    shift = wire.pars[:, PP_TS]
    assert TS_BOUND_K == 15.0  # the bound D28 documents (a mutation run's survivor: 22.5)
    assert np.all(np.abs(shift) <= 15.0)
    assert abs(float(wire._weights() @ shift)) < 5.0 and np.std(shift) > 0.01


def test_pf_h_learns_the_size_of_the_model_error_from_the_residuals(natural_run):
    """D35: each particle scales the model-error floor f on R_sma by its own m, and the
    weights choose m by the residuals. On the filter's own model the floor (0.2 ohm) is wider
    than the model's error, and the posterior m falls; with white noise of 0.4 ohm added to
    R_sma it rises to about sqrt(f² + 0.4²) / f = 2.2; without the prior m stays 1."""
    from smasense.experiments import RunData

    model = FilterModel.from_rig(natural_run.rig)
    f = natural_run.frame
    noise = 0.4 * np.random.default_rng(5).standard_normal(len(f))
    noisy = RunData(f.assign(r_sma_ohm=f.r_sma_ohm + noise), natural_run.meta)

    def scale(run, **options):
        pf = make_estimator("pf-h", model, particles=300, seed=1, **options)
        pf.run(run)
        return pf.describe()["model_noise_scale"]

    learn = {"p0_model_noise": 0.5, "q_model_noise": 0.02}
    for bad in (-0.1, math.nan, 3.0):
        with pytest.raises(InputError, match="p0_model_noise"):
            make_estimator("pf-h", model, p0_model_noise=bad)
    assert scale(natural_run) == pytest.approx(1.0, abs=1e-12)
    assert scale(natural_run, **learn) < 0.8
    assert 1.7 < scale(noisy, **learn) < 2.8


# `smasense reproduce robustness --quick --workers 1` (2 wires of `tolerance`, seed 0, 200
# particles): the RMS in % of δ_max of the estimators whose result is not a matter of which
# mode 200 particles fall into (pf and pf-h-wire need their 1000: docs/robustness.md)
ROBUSTNESS_QUICK_RMS_PCT = {
    # the open loop (D46): the nominal model on the voltage alone
    ("W01/PH-L-natural", "open-loop"): 27.99, ("W01/PC-L-II-high", "open-loop"): 15.86,
    ("W02/PH-L-natural", "open-loop"): 16.03, ("W02/PC-L-II-high", "open-loop"): 11.00,
    # the plain UKF (D62: it finishes these runs; before, W09-like states stopped it)
    ("W01/PH-L-natural", "ukf"): 7.656, ("W01/PC-L-II-high", "ukf"): 9.786,
    ("W02/PH-L-natural", "ukf"): 7.018, ("W02/PC-L-II-high", "ukf"): 8.632,
    ("W01/PH-L-natural", "ekf"): 7.501, ("W01/PH-L-natural", "ekf-h"): 16.162,
    ("W01/PH-L-natural", "pf-h"): 13.621, ("W01/PH-L-natural", "ukf-h"): 10.22,
    ("W01/PH-L-natural", "brinson-ekf"): 20.032, ("W01/PH-L-natural", "poly-map"): 15.216,
    ("W01/PC-L-II-high", "ekf"): 9.449, ("W01/PC-L-II-high", "ekf-h"): 9.333,
    ("W01/PC-L-II-high", "pf-h"): 11.872, ("W01/PC-L-II-high", "ukf-h"): 8.931,
    ("W01/PC-L-II-high", "brinson-ekf"): 14.233, ("W01/PC-L-II-high", "poly-map"): 10.261,
    ("W02/PH-L-natural", "ekf"): 7.021, ("W02/PH-L-natural", "ekf-h"): 2.239,
    ("W02/PH-L-natural", "pf-h"): 4.431, ("W02/PH-L-natural", "ukf-h"): 1.066,
    ("W02/PH-L-natural", "brinson-ekf"): 28.645, ("W02/PH-L-natural", "poly-map"): 8.731,
    ("W02/PC-L-II-high", "ekf"): 8.64, ("W02/PC-L-II-high", "ekf-h"): 5.97,
    ("W02/PC-L-II-high", "pf-h"): 8.395, ("W02/PC-L-II-high", "ukf-h"): 6.171,
    ("W02/PC-L-II-high", "brinson-ekf"): 32.32, ("W02/PC-L-II-high", "poly-map"): 9.325,
    # with each wire's own calibrated preset (smasense calibrate on its PH-L-natural run, the
    # base's model form in --quick)
    ("W01/PH-L-natural", "pf-h (calibrated)"): 0.24, ("W01/PH-L-natural", "ekf (calibrated)"):
        0.277, ("W01/PC-L-II-high", "pf-h (calibrated)"): 1.326,
    ("W01/PC-L-II-high", "ekf (calibrated)"): 2.516,
    ("W02/PH-L-natural", "pf-h (calibrated)"): 0.207, ("W02/PH-L-natural", "ekf (calibrated)"):
        0.148, ("W02/PC-L-II-high", "pf-h (calibrated)"): 0.837,
    ("W02/PC-L-II-high", "ekf (calibrated)"): 5.814,
    # ... and with the preset fitted on that run's resistance alone (--no-sensor, D37)
    ("W01/PH-L-natural", "pf-h (self-calibrated)"): 6.884,
    ("W01/PH-L-natural", "ekf (self-calibrated)"): 5.211,
    ("W01/PC-L-II-high", "pf-h (self-calibrated)"): 10.062,
    ("W01/PC-L-II-high", "ekf (self-calibrated)"): 10.053,
    ("W02/PH-L-natural", "pf-h (self-calibrated)"): 0.747,
    ("W02/PH-L-natural", "ekf (self-calibrated)"): 0.586,
    ("W02/PC-L-II-high", "pf-h (self-calibrated)"): 1.617,
    ("W02/PC-L-II-high", "ekf (self-calibrated)"): 6.151,
    # ... and on R with one (virtual) calliper reading of that run's full stroke (D38)
    ("W01/PH-L-natural", "pf-h (self-calibrated + stroke)"): 7.321,
    ("W01/PH-L-natural", "ekf (self-calibrated + stroke)"): 3.003,
    ("W01/PC-L-II-high", "pf-h (self-calibrated + stroke)"): 4.55,
    ("W01/PC-L-II-high", "ekf (self-calibrated + stroke)"): 2.922,
    ("W02/PH-L-natural", "pf-h (self-calibrated + stroke)"): 0.429,
    ("W02/PH-L-natural", "ekf (self-calibrated + stroke)"): 0.217,
    ("W02/PC-L-II-high", "pf-h (self-calibrated + stroke)"): 1.024,
    ("W02/PC-L-II-high", "ekf (self-calibrated + stroke)"): 5.647,
}


# ... and how often their ±2σ band held the truth (% of samples), the same command (PF-h's
# with its companion's hypothesis in the band, D57)
ROBUSTNESS_QUICK_COVERAGE_PCT = {
    ("W01/PH-L-natural", "ekf"): 96.9, ("W01/PC-L-II-high", "ekf"): 96.5,  # (D61)
    ("W02/PH-L-natural", "ekf"): 98.2, ("W02/PC-L-II-high", "ekf"): 97.3,
    ("W01/PH-L-natural", "pf-h"): 82.8, ("W01/PC-L-II-high", "pf-h"): 97.6,
    ("W02/PH-L-natural", "pf-h"): 94.8, ("W02/PC-L-II-high", "pf-h"): 98.1,
    ("W01/PH-L-natural", "ukf-h"): 75.6, ("W02/PC-L-II-high", "ukf-h"): 96.9,
    ("W01/PC-L-II-high", "poly-map"): 98.2, ("W02/PH-L-natural", "poly-map"): 89.6,
    ("W01/PC-L-II-high", "pf-h (calibrated)"): 99.2, ("W02/PC-L-II-high", "ekf (calibrated)"):
        96.6,
    ("W01/PH-L-natural", "pf-h (self-calibrated)"): 99.1,
    ("W01/PC-L-II-high", "ekf (self-calibrated)"): 97.4,
    ("W01/PH-L-natural", "pf-h (self-calibrated + stroke)"): 91.3,
    ("W01/PH-L-natural", "ekf (self-calibrated + stroke)"): 85.7,
    ("W01/PH-L-natural", "open-loop"): 64.8, ("W02/PC-L-II-high", "open-loop"): 75.9,
    ("W01/PH-L-natural", "ukf"): 97.4, ("W02/PC-L-II-high", "ukf"): 97.4,  # (D61)
}


def test_reproduce_robustness_quick(tmp_path):
    from smasense.reproduce.robustness import reproduce_robustness

    rep = reproduce_robustness(tmp_path, quick=True, workers=2)
    table = pd.read_csv(tmp_path / "table_all.csv")
    assert len(table) == 2 * 2 * (10 + 2 + 2 + 2) and not (tmp_path / "failed_tasks.csv").exists()
    steady = table[~table.estimator.isin(["pf", "pf-h-wire"])]
    # PF-h with W01's calibrated preset on its own calibration run follows the truth so
    # closely that round-off moves its error: the same commit gave 0.162 % on the machine of
    # 2026-12-20 and 0.249 % on that of 2026-12-21; seeds 1-8 there 0.19-0.29 % (D47). Its
    # band is that spread's, still failing a doubled error.
    loose = ("W01/PH-L-natural", "pf-h (calibrated)")
    is_loose = (steady.case == loose[0]) & (steady.estimator == loose[1])
    assert_rms_within_bands(steady[~is_loose],
                            {k: v for k, v in ROBUSTNESS_QUICK_RMS_PCT.items() if k != loose})
    assert_rms_within_bands(steady[is_loose], {loose: ROBUSTNESS_QUICK_RMS_PCT[loose]}, rel=0.3)
    coverage = pd.read_csv(tmp_path / "coverage_all.csv")
    assert set(coverage.estimator) == set(table.estimator)  # every one gives a band here
    assert coverage.coverage_pct.between(0.0, 100.0).all() and len(coverage) == len(table)
    got = {(r.case, r.estimator): r.coverage_pct for r in coverage.itertuples()}
    for key, value in ROBUSTNESS_QUICK_COVERAGE_PCT.items():  # a band halved or lost fails
        assert abs(got[key] - value) <= 3.0, f"{key}: coverage {got[key]:.1f} %, not {value}"
    groups = pd.read_csv(tmp_path / "table_robustness.csv")
    assert set(groups.estimator) == set(table.estimator) and (groups.runs == 4).all()
    assert (tmp_path / "worst_L.png").stat().st_size > 10_000
    assert (tmp_path / "maps" / "poly-map_L_W02.toml").is_file()  # each wire's own map
    assert (tmp_path / "presets" / "calibrated_L_W02.toml").is_file()  # and its own preset
    self_preset = load_preset(tmp_path / "presets" / "self-calibrated_L_W02.toml")
    assert "--no-sensor" in self_preset.calibration["command"]
    assert self_preset["stroke_tolerance"] == 0.06 and "H" not in self_preset.calibration[
        "std_error"]
    read = load_preset(tmp_path / "presets" / "stroke-calibrated_L_W01.toml")
    assert "--no-sensor --stroke " in read.calibration["command"]
    assert read["stroke_tolerance"] == 0.01  # the reading's, not the datasheet's
    # W01's H is 0.900 of the preset's: the reading sets it within its 1 % (D38)
    assert read["H"] / load_preset("wire-table4.3")["H"] == pytest.approx(0.900, abs=0.015)
    assert any("PF-h-wire" in line for line in rep.lines())


@pytest.mark.parametrize("wires", ["0", "21"])
def test_reproduce_robustness_refuses_wires_outside_the_judged_ones(tmp_path, capsys, wires):
    from smasense.cli import main

    out = tmp_path / "rob"
    code = main(["reproduce", "robustness", "--out", str(out), "--wires", wires])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "--wires" in err and "1 to 20" in err
    assert not out.exists()


@pytest.mark.parametrize("args", [["--systems", "rotary"], ["--quick", "--systems",
                                                            "manipulator"]])
def test_reproduce_robustness_refuses_a_system_outside_its_grid(tmp_path, capsys, args):
    from smasense.cli import main

    out = tmp_path / "rob"
    code = main(["reproduce", "robustness", "--out", str(out), *args])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "--systems" in err and "v-wire" in err
    assert not out.exists()


def test_the_robustness_grid_of_one_system_without_fits():
    """``--systems manipulator`` (D42's rerun): the manipulator's 20 wires x 4 NL cases for
    each estimator asked, and nothing of the V-wire's; without presets (``--no-fits``
    passes none) no job carries a wire's fitted preset."""
    from smasense.reproduce.robustness import jobs, plan

    assert list(plan(systems=("manipulator",))) == ["manipulator"]
    grid = jobs(only=("ekf", "pf-h"), systems=("manipulator",))
    assert len(grid) == 20 * 4 * 2
    assert all("-NL-" in j.case and not j.preset for j in grid)
    assert {j.case.split("/")[0] for j in grid} == {f"W{w:02d}" for w in range(1, 21)}


def test_reproduce_robustness_without_fits_runs_the_nominal_rows_alone(tmp_path):
    """``--no-fits``: no wire is calibrated and no row carries a fitted preset; the rows and
    the command in the table's note are the nominal preset's."""
    from smasense.cli import main

    code = main(["reproduce", "robustness", "--out", str(tmp_path), "--quick", "--no-fits",
                 "--estimators", "ekf", "--workers", "1"])
    assert code == 0
    table = pd.read_csv(tmp_path / "table_all.csv")
    assert set(table.estimator) == {"ekf"} and len(table) == 2 * 2
    assert not (tmp_path / "presets").exists()
    assert "--no-fits" in (tmp_path / "table_robustness.md").read_text()


def test_a_refused_fit_is_reported_and_the_other_fits_go_on(monkeypatch, tmp_path):
    """A wire's fit that `smasense calibrate` would refuse (the stroke reading of W15 of the
    manipulator needs H 0.47 times the base's, beyond D38's plausible range) is reported
    and its filters' runs left out; the grid goes on with every other preset."""
    from smasense.reproduce import robustness as R

    def fitted(out_dir, system, wire, quick=False, variant="calibrated"):
        if (wire, variant) == (2, "stroke-calibrated"):
            raise InputError("W02/PH-L-natural", "--stroke", "the reading needs H 0.47 times")
        return tmp_path / f"{variant}_{wire}.toml"

    monkeypatch.setattr(R, "wire_preset", fitted)
    presets, refused = R.all_presets(tmp_path, quick=True, workers=1)
    key = ("v-wire", 2, "stroke-calibrated")
    assert refused == {key: "W02/PH-L-natural: --stroke: the reading needs H 0.47 times"}
    assert key not in presets and len(presets) == 2 * len(R.VARIANTS) - 1
    assert not [j for j in R.jobs(True, presets=presets) if j.preset and
                Path(j.preset).name == "stroke-calibrated_2.toml"]


def _nominal_map_error_tool():
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "nominal_map_error", Path(__file__).parents[1] / "tools" / "nominal_map_error.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    return tool


@pytest.mark.parametrize(("name", "tolerance_pct"), [("PC-L-II-high", 1e-8),
                                                     ("PC-NL-V-high", 0.05)])
def test_the_nominal_reading_of_the_truths_state_is_the_nominal_wires_coordinate(
        name, tolerance_pct):
    """tools/nominal_map_error.py: on a wire that is the nominal preset, the nominal map of the
    truth's ξ and T gives the truth's coordinate (the manipulator within its Newmark
    history's round-off); a wire with H at +10 %, which the map does not carry, strokes
    further than the map of its own ξ and T says (docs/robustness.md)."""
    from smasense.systems import system_spec

    tool = _nominal_map_error_tool()
    run = run_scenario(case_scenario(name))
    model = FilterModel.from_rig(run.rig)
    coord = system_spec(run.system).coordinate
    f = run.frame
    ref = f[coord.truth_column].to_numpy(float)
    x = tool.nominal_coordinate(model, f["true_xi"].to_numpy(float),
                                f["true_temperature_K"].to_numpy(float))
    assert 100 * np.sqrt(np.mean((x - ref) ** 2)) / coord.span_of(ref) < tolerance_pct
    if run.system == "v-wire":
        hot = run_scenario(replace(case_scenario(name), truth_overrides=(("H", 1.1),)))
        g = hot.frame
        ref = g[coord.truth_column].to_numpy(float)
        x = tool.nominal_coordinate(model, g["true_xi"].to_numpy(float),
                                    g["true_temperature_K"].to_numpy(float))
        full = np.argmax(np.abs(ref - ref[0]))
        # the wire's stroke is 8.6 % longer than its model's, which has 10 % less
        # transformation strain (the spring takes the rest)
        assert 0.06 < (ref[full] - x[full]) / (ref[full] - ref[0]) < 0.11  # 0.086


def test_reading_xi_from_r_is_as_good_as_the_resistivity_ratio():
    """tools/nominal_map_error.py's reading of ξ from R at the truth's T, through the
    resistivities calibrated at rest: within 1 % of δ_max on a truth that is the model
    (0.84 %: the scale at rest is read from noisy R), and off by several percent once the
    austenite's resistivity alone is 1 % higher (8.7 %), which the scale at rest cannot see."""
    from smasense.estimators.base import Estimator, rest_samples

    tool = _nominal_map_error_tool()
    errors = []
    for overrides in ((), (("rho_A0_ohm_m", 1.01),)):
        run = run_scenario(replace(case_scenario("PC-L-II-high"), truth_overrides=overrides))
        f = run.frame
        n = rest_samples(f.time_s.to_numpy(float), f.v_total_V.to_numpy(float),
                         Estimator.calibration_max_s)
        model = FilterModel.from_rig(run.rig).calibrated(f.r_sma_ohm.to_numpy(float)[:n])
        ref = f["true_delta_m"].to_numpy(float)
        x = tool.nominal_coordinate(model, None, f["true_temperature_K"].to_numpy(float),
                                    f["true_r_sma_ohm"].to_numpy(float))
        errors.append(100 * np.sqrt(np.mean((x - ref) ** 2)) / np.max(np.abs(ref)))
    assert errors[0] < 1.2 and 6.0 < errors[1] < 12.0


def test_a_sigma_point_the_model_cannot_step_is_drawn_nearer_the_mean(monkeypatch):
    """D62: on W09 of tolerance (seed 0) the UKF's sigma point 0.5 MPa below a hot
    austenite mean (T 374 K, σ 261 MPa) stalls the model's Newton at the kink where the
    reverse transformation ends; the UKF redraws the set with half the spread and goes on,
    where it used to stop the run (30 of the grid's 120 V-wire runs)."""
    from smasense.estimators import kalman
    from smasense.experiments import RunData

    full = run_scenario(case_scenario("W09/PH-L-natural", population_seed=0))
    run = RunData(full.frame.iloc[:440].reset_index(drop=True), full.meta)  # 22 s
    model = FilterModel.from_rig(run.rig)
    result = make_estimator("ukf", model).run(run)
    assert result.meta["sigma_retries"] >= 1
    assert np.isfinite(result.frame.delta_m).all() and len(result.frame) == 440
    assert errors_against_truth(result, run)["rms_pct"] < 15.0
    monkeypatch.setattr(kalman, "SIGMA_RETRIES", 0)  # the filter as it was: it stops
    with pytest.raises(SmasenseError, match="sigma point"):
        make_estimator("ukf", model).run(run)
