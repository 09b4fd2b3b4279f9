"""Audits against expectations the code does not supply itself.

Each test here would fail on a plausible bug that the rest of the suite let through
(docs/testing.md lists them): the constants come from the preset and from first
principles, not from the model's packed arrays; the linearisations are checked against
independent differences of the model they linearise; the actuator UKF against the generic
UKF; the PF-h proposal against the prior it must leave unchanged; memory with tracemalloc
over a long online run; Newmark-beta against the closed form of the average-acceleration
rule; online use the way a data-acquisition loop calls it; and the truth firewall for every
estimator, the LSTM and the sensor channels included.
"""

from __future__ import annotations

import math
import tracemalloc
from dataclasses import replace

import numpy as np
import pytest
from numba import njit

from smasense.estimators import FilterModel, estimator_names, estimator_spec, make_estimator
from smasense.estimators.gaussian import ukf_filter
from smasense.estimators.kalman import (
    IS,
    IT,
    ekf_workspace,
    point_scratch,
    propagate_points,
    resistance_points,
)
from smasense.estimators.particle import CoolingPrior, cooling_walk
from smasense.experiments import RunData, case_scenario, run_scenario
from smasense.experiments.runfile import REQUIRED
from smasense.material import kernels as K
from smasense.parameters import load_preset
from smasense.systems import VWireActuator
from smasense.systems import coupled as W
from smasense.systems.manipulator import Manipulator


@pytest.fixture(scope="module")
def heating_run():
    """80 s of the partial-heating protocol: a full reverse and forward transformation."""
    return run_scenario(replace(case_scenario("PH-L-natural"), duration_s=80.0))


# -- the heat balance ---------------------------------------------------------------------------
@pytest.mark.parametrize("system", ["wire-table4.3", "manipulator-table5.3"])
def test_latent_heat_of_the_reverse_transformation_from_first_principles(system):
    """Heating from rest: Joule heat in, minus convection out, minus the sensible heat
    of the wire, is what the reverse transformation absorbed -- λ ρ V per unit of ξ
    transformed (λ per mass times the density, D4). Every constant is the preset's
    and the wire's geometry, V = π d² L / 4 and A = π d L; only P, h, T and ξ are the
    model's. A latent heat left out, of the wrong sign or not times the density fails."""
    pre = load_preset(system)
    act = (VWireActuator if system.startswith("wire") else Manipulator).from_preset(pre)
    dt = 0.01
    t = np.arange(1, 4001) * dt
    s = act.simulate(np.interp(t, [0.0, 2.0, 17.0, 40.0], [1.0, 1.0, 20.0, 20.0]), dt)
    d = pre["wire_diameter_m"]
    if system.startswith("wire"):
        length = pre["wire_length_m"]
    else:  # installed length: the unstretched wire at its initial strain (Eq. 5.9)
        length = pre["unstretched_wire_length_m"] * (1.0 + s[0, K.S_EPS])
    volume, area = math.pi * d * d / 4.0 * length, math.pi * d * length
    cv_a, cv_m = pre["cv_A_J_per_m3K"], pre["cv_M_J_per_m3K"]
    temp, xi = s[:, K.S_T], s[:, K.S_XI]
    joule_minus_convection = dt * np.sum(
        s[1:, W.W_POWER] - s[1:, W.W_H] * area * (temp[1:] - pre["initial_temperature_K"]))
    sensible = np.sum(volume * (cv_a + xi[:-1] * (cv_m - cv_a)) * np.diff(temp))
    transformed = xi[0] - xi[-1]
    assert transformed > 0.5  # most of the wire transformed
    latent = pre["latent_heat_J_per_kg"] * pre["density_kg_per_m3"] * volume * transformed
    assert joule_minus_convection - sensible == pytest.approx(latent, rel=1e-4)


# -- Newmark-beta -------------------------------------------------------------------------------
def test_newmark_is_the_average_acceleration_rule():
    """On x'' + ω² x = 0 the average-acceleration rule (γ = 1/2, β = 1/4) keeps the energy
    exactly and advances the phase by 2 atan(ω Δt / 2) per step: x_n = cos(n θ). The
    linear-acceleration rule (β = 1/6), also second order, does neither."""
    omega, dt = 2.0 * math.pi, 0.05
    x, v, a = 1.0, 0.0, -omega**2
    theta = 2.0 * math.atan(omega * dt / 2.0)
    energy = []
    for n in range(1, 2001):
        _, acc0, _, dacc = W.newmark(0.0, x, v, a, dt)  # acc(x) = acc0 + dacc x
        x_new = -acc0 / (dacc + omega**2)
        v, a = W.newmark(x_new, x, v, a, dt)[:2]
        x = x_new
        assert x == pytest.approx(math.cos(n * theta), abs=1e-9)
        energy.append(0.5 * v * v + 0.5 * omega**2 * x * x)
    assert np.ptp(energy) < 1e-10 * energy[0]


# -- PF-h's proposal of fan starts -------------------------------------------------------------
@njit(cache=True)
def _walk_many(prior, regime, z, u_switch, u_start):
    n = z.size
    regimes = np.empty(n, np.int64)
    log_w = np.empty(n)
    for i in range(n):
        _, regimes[i], log_w[i] = cooling_walk(1.0, regime, prior, z[i], u_switch[i],
                                               u_start[i])
    return regimes, log_w


@pytest.mark.parametrize("proposal_rate", [1.0, 0.05])
def test_pf_h_proposal_leaves_the_prior_switching_rate_unchanged(proposal_rate):
    """PF-h proposes fan starts far more often than the prior expects them and corrects by
    prior/proposal: the weighted rate of starts must be the prior's, 1 - exp(-r Δt), and the
    weights must average 1 (E_q[p/q] = 1). Without the correction the rate is the
    proposal's, twenty times the prior's."""
    prior = CoolingPrior(proposal_on_rate_per_s=proposal_rate)
    dt = 0.05
    rng = np.random.default_rng(7)
    n = 2_000_000
    regimes, log_w = _walk_many(prior.packed(dt), 0, rng.standard_normal(n), rng.random(n),
                                rng.random(n))
    w = np.exp(log_w)
    on = (regimes == 1).astype(float)
    p_on = -math.expm1(-prior.on_rate_per_s * dt)
    rate = np.sum(w * on) / np.sum(w)
    standard_error = math.sqrt(np.sum((w * (on - rate)) ** 2)) / np.sum(w)
    assert abs(rate - p_on) < 5 * standard_error and standard_error < 0.05 * p_on
    assert abs(w.mean() - 1.0) <= 5 * w.std() / math.sqrt(n)
    # a fan that runs is switched off at its own rate, with no correction
    regimes, log_w = _walk_many(prior.packed(dt), 1, rng.standard_normal(n), rng.random(n),
                                rng.random(n))
    assert np.all(log_w == 0.0)
    assert np.mean(regimes == 0) == pytest.approx(-math.expm1(-prior.off_rate_per_s * dt),
                                                  rel=0.05)


# -- the Gaussian filters' linearisations ---------------------------------------------------------
def _model_functions(est, v_sma, s_prev, s_pred):
    """The process and measurement functions the filter linearises, built from the
    compiled model directly: x -> x' (one step from the state rebuilt on ``s_prev``) and
    x -> R (the state rebuilt on ``s_pred``)."""
    m = est.model

    def process(x):
        out = np.empty((1, W.NW))
        status = np.empty(1, np.int64)
        propagate_points(m.p, m.q, s_prev, x[None], v_sma, m.dt, est.ic, out, status,
                         *point_scratch())
        assert status[0] >= 0
        y = x.copy()
        if est.estimates_h:
            y[est.ic] = 1.0 + est.h_reversion * (x[est.ic] - 1.0)
        y[IT], y[IS] = out[0, K.S_T], out[0, K.S_SIG]
        return y

    def measurement(x):
        r = np.empty(1)
        resistance_points(m.p, m.q, s_pred, x[None], est.ik, r, np.empty((1, W.NW)))
        return r

    return process, measurement


@pytest.mark.parametrize("name", ["ekf", "ekf-h"])
def test_ekf_jacobians_against_central_differences_of_the_model(heating_run, name):
    """While the wire transforms (the model is smooth there), the EKF's forward-difference
    Jacobians (3.47), (3.49) agree with central differences of the compiled model at twice
    the step to within 2 %: a Jacobian entry scaled by mistake (∂R/∂σ halved) fails."""
    f = heating_run.frame
    est = make_estimator(name, FilterModel.from_rig(heating_run.rig))
    est.calibrate = False
    est.reset()
    steps = 2.0 * est.fd
    checked = 0
    for k in range(1, len(f)):
        v, r = float(f.v_sma_V.iloc[k]), float(f.r_sma_ohm.iloc[k])
        if 0.05 < est.s[K.S_XI] < 0.95 and k % 5 == 0:
            x_pred, jac, s_pred = est.linearise_process(v)
            _, hm = est.linearise_measurement(x_pred, s_pred)
            process, measurement = _model_functions(est, v, est.s, s_pred)
            for i in range(2):  # T and σ
                e = np.zeros(est.n)
                e[i] = steps[i]
                col = (process(est.x + e) - process(est.x - e)) / (2 * steps[i])
                assert jac[:2, i] == pytest.approx(col[:2], rel=0.02, abs=1e-12), (k, i)
                dr = (measurement(x_pred + e) - measurement(x_pred - e))[0] / (2 * steps[i])
                assert hm[0, i] == pytest.approx(dr, rel=0.02), (k, i)
            checked += 1
        est._step(v, r, 0.05**2)
    assert checked >= 10


@pytest.mark.parametrize("name", ["ekf", "ekf-h"])
def test_the_ekf_time_update_fails_if_any_of_its_points_fails(heating_run, name):
    """(3.47) steps the mean and one forward-difference point per process state; if the
    model fails at any of them (here a NaN step poisons one point) the time update reports
    it (the filter then falls back) instead of differencing a failed point."""
    from smasense.estimators.kalman import ekf_time_update

    est = make_estimator(name, FilterModel.from_rig(heating_run.rig))
    est.reset()
    m = est.model

    def update(fd):
        return ekf_time_update(m.p, m.q, est.s, est.x, fd, est.h_reversion, est.ic, 5.0,
                               m.dt, np.empty(est.n), np.empty((est.n, est.n)),
                               np.empty(W.NW), *ekf_workspace())

    assert update(est.fd) == 0
    for bad in range(2):  # T, σ (a NaN c is the model's "no factor": not a poison)
        fd = est.fd.copy()
        fd[bad] = math.nan
        assert update(fd) == -1, bad

@pytest.mark.parametrize("name", ["ekf", "ekf-h"])
def test_actuator_ekf_equals_the_generic_ekf(heating_run, name):
    """Every step of the actuator EKF equals the generic EKF (itself the Kalman filter on a
    linear model) on the same process and measurement functions with the same forward
    differences: the covariance and the log-likelihood of every step."""
    from smasense.estimators.gaussian import ekf_filter

    f = heating_run.frame
    ekf = make_estimator(name, FilterModel.from_rig(heating_run.rig))
    ekf.calibrate = False
    ekf.reset()
    var_r = 0.05**2
    for k in range(1, 700):
        v, r = float(f.v_sma_V.iloc[k]), float(f.r_sma_ohm.iloc[k])
        x0, p0, s0 = ekf.x.copy(), ekf.P.copy(), ekf.s.copy()
        x_pred, _, s_pred = ekf.linearise_process(v)
        process, measurement = _model_functions(ekf, v, s0, s_pred)
        steps = np.array(ekf.fd, float)
        if ekf.estimates_h:  # k_A does not enter the process: its column of F is exact
            steps[3] = 1.0
        means, covs, loglik = ekf_filter(lambda x, u, p=process: p(x), measurement,
                                         np.diag(ekf.q_diag), np.array([[var_r]]), x0, p0,
                                         np.array([[r]]), fd_steps=steps)
        est = ekf._step(v, r, var_r)
        scale = np.sqrt(np.outer(np.diag(ekf.P), np.diag(ekf.P)))
        assert np.max(np.abs(covs[0] - ekf.P) / scale) < 1e-6, k
        assert est.loglik == pytest.approx(loglik, abs=1e-6), k


def test_estimators_refuse_non_finite_inputs(heating_run):
    """A run handed to the library with a NaN channel (the CLI refuses it on reading) is
    refused before any step, whatever the estimator."""
    from smasense.errors import InputError

    for col in ("v_sma_V", "r_sma_ohm"):
        frame = heating_run.frame.iloc[:50].copy()
        frame.loc[10, col] = np.nan
        for name in ("ekf", "pf"):
            est = make_estimator(name, FilterModel.from_rig(heating_run.rig), particles=10)
            with pytest.raises(InputError, match="NaN"):
                est.run(RunData(frame, heating_run.meta))


def test_a_run_without_a_model_option_gets_the_modified_model(heating_run):
    """rig.model absent: the filters take the modified model, as the virtual rig does."""
    rig = {k: v for k, v in heating_run.rig.items() if k not in ("model", "hardening", "yield")}
    model = FilterModel.from_rig(rig)
    assert model.actuator.material.constants.model == "modified"
    assert model.actuator.material.constants.hardening == "smooth"  # the preset's


@pytest.mark.parametrize("name", ["ukf", "ukf-h"])
def test_actuator_ukf_equals_the_generic_ukf(heating_run, name):
    """Every step of the actuator UKF equals the generic UKF (smasense.estimators.gaussian,
    itself equal to the Kalman filter on a linear model) run on the same process and
    measurement functions: covariance, log-likelihood and, where the update needs no
    consistency correction, the mean."""
    f = heating_run.frame
    ukf = make_estimator(name, FilterModel.from_rig(heating_run.rig))
    ukf.calibrate = False
    ukf.reset()
    var_r = 0.05**2
    compared_means = 0
    for k in range(1, 900):
        v, r = float(f.v_sma_V.iloc[k]), float(f.r_sma_ohm.iloc[k])
        x0, p0, s0 = ukf.x.copy(), ukf.P.copy(), ukf.s.copy()
        central, _ = _model_functions(ukf, v, s0, s0)
        # the mean's history after the step: the propagated central point
        out = np.empty((1, W.NW))
        propagate_points(ukf.model.p, ukf.model.q, s0, x0[None], v, ukf.model.dt, ukf.ic, out,
                         np.empty(1, np.int64), *point_scratch())
        process, measurement = _model_functions(ukf, v, s0, out[0].copy())
        means, covs, loglik = ukf_filter(lambda x, u, p=process: p(x), measurement,
                                         np.diag(ukf.q_diag), np.array([[var_r]]), x0, p0,
                                         np.array([[r]]), alpha=ukf.alpha, beta=ukf.beta,
                                         kappa=ukf.kappa)
        est = ukf._step(v, r, var_r)
        scale = np.sqrt(np.outer(np.diag(ukf.P), np.diag(ukf.P)))
        assert np.max(np.abs(covs[0] - ukf.P) / scale) < 1e-9, k
        assert est.loglik == pytest.approx(loglik, abs=1e-9)
        if 0.0 < ukf.s[K.S_XI] < 1.0 and (not ukf.estimates_h or
                                           1.0 < means[0][ukf.ic] < 5.0):
            assert np.allclose(means[0][:2], ukf.x[:2], rtol=1e-12, atol=0.0), k
            compared_means += 1
    assert compared_means > 50


# -- memory ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["pf-h", "ekf-h", "ukf"])
def test_online_memory_stays_flat_over_a_long_run(heating_run, name):
    """tracemalloc over 2 x 1200 online steps: after the first pass the memory held grows
    by less than 4 bytes a step (a leak of one float per step would be 16 kB)."""
    f = heating_run.frame.iloc[:1201]
    est = make_estimator(name, FilterModel.from_rig(heating_run.rig), particles=100, seed=1)
    est.calibrate_resistance(f.r_sma_ohm.to_numpy()[:40])
    cols = [f[c].to_numpy(float) for c in ("v_sma_V", "r_sma_ohm", "v_total_V", "v_r0_V")]
    tracemalloc.start()
    try:
        held = []
        for _ in range(2):
            for k in range(1, len(f)):
                est.step(cols[0][k], cols[1][k], cols[2][k], cols[3][k])
            held.append(tracemalloc.get_traced_memory()[0])
    finally:
        tracemalloc.stop()
    assert held[1] - held[0] < 4 * len(f), held


# -- online as a DAQ loop calls it, and the truth firewall ------------------------------------
def test_a_daq_loop_gets_the_batch_estimates(heating_run):
    """Online use written as a data-acquisition loop would (calibrate on the samples at
    rest, then one ``step`` per sample with the divider channels), not through ``filter``:
    the same numbers as the batch ``run``."""
    from smasense.estimators.base import rest_samples

    f = heating_run.frame
    batch = make_estimator("pf-h", FilterModel.from_rig(heating_run.rig), particles=60,
                           seed=3).run(heating_run).frame
    est = make_estimator("pf-h", FilterModel.from_rig(heating_run.rig), particles=60, seed=3)
    n_rest = rest_samples(f.time_s.to_numpy(), f.v_total_V.to_numpy(), est.calibration_max_s)
    est.calibrate_resistance(f.r_sma_ohm.to_numpy()[:n_rest])
    online = [est.current().output]
    for k in range(1, len(f)):
        online.append(est.step(f.v_sma_V.iloc[k], f.r_sma_ohm.iloc[k], f.v_total_V.iloc[k],
                               f.v_r0_V.iloc[k]).output)
    assert np.array_equal(np.array(online), batch.delta_m.to_numpy())


def _estimators():
    """Every registered estimator; the LSTM is skipped, with the reason in the summary,
    where torch is not installed (CI installs it: nothing is skipped there)."""
    import importlib.util

    no_torch = importlib.util.find_spec("torch") is None
    return [pytest.param(n, marks=pytest.mark.skipif(no_torch and n == "lstm",
                                                     reason="the LSTM needs torch"))
            for n in estimator_names()]


@pytest.mark.parametrize("name", _estimators())
def test_no_estimator_sees_truth_or_sensors(heating_run, name):
    """With every column but the divider channels poisoned (NaN: laser, thermocouple,
    truth, fan) and the truth metadata replaced, and again with those columns removed,
    every estimator gives the same estimates as on the clean run."""
    run = RunData(heating_run.frame.iloc[:600].copy(), heating_run.meta)
    poisoned = run.frame.copy()
    for col in poisoned.columns:
        if col not in REQUIRED:
            poisoned[col] = np.nan
    meta = {**run.meta, "truth": {"scenario": "tampered", "seed": -1}}
    removed = run.frame[list(REQUIRED)].copy()

    def estimate(r):
        if name == "lstm":
            import torch

            from smasense.estimators.lstm import FEATURES, LSTMEstimator, LSTMModel, build_network

            torch.manual_seed(0)
            net = build_network(len(FEATURES), 4, 1)
            n = len(FEATURES)
            model = LSTMModel("v-wire", net, np.zeros(n), np.ones(n), 0.0, 1.0, 4, 1, 0.05, 5)
            return LSTMEstimator(model).run(r).frame
        trained = None
        if name == "poly-map":
            from smasense.estimators.polymap import PolyMap

            trained = PolyMap("v-wire", "hysteretic", 2, 0.1, 50.0, 2.5,
                              {"heating": np.array([1e-3, -4e-3, 1e-3]),
                               "cooling": np.array([2e-3, -3e-3, 5e-4])},
                              {"heating": 1e-4, "cooling": 2e-4}, switch_band_ohm=0.1)
        est = make_estimator(name, FilterModel.from_rig(run.rig), particles=40, seed=2,
                             trained=trained)
        return est.run(r).frame.drop(columns=[], errors="ignore")

    clean = estimate(run)
    for other in (RunData(poisoned, meta), RunData(removed, meta)):
        got = estimate(other)
        assert got.equals(clean)


@pytest.mark.parametrize("name", [n for n in estimator_names()
                                  if not estimator_spec(n).model_file])
def test_every_filter_starts_at_the_known_initial_state(heating_run, name):
    """The first row of every model-based estimator is the known initial state of the
    actuator (Algorithm 1: δ_0 = 0, T_i, σ_i), at the run's first time, within what its
    initial spread allows (particles: 1e-6 of T and σ); a wrong initial state (the Brinson
    EKF's δ set to 1 m, a mutant that survived) starts the run off by its whole stroke."""
    run = RunData(heating_run.frame.iloc[:40].copy(), heating_run.meta)
    model = FilterModel.from_rig(run.rig)
    first = make_estimator(name, model, particles=40, seed=2).run(run).frame.iloc[0]
    s0 = model.initial_state
    assert first.time_s == run.frame.time_s.iloc[0]
    assert abs(first.delta_m - s0[W.W_X]) < 1e-6, first.delta_m
    assert first.temperature_K == pytest.approx(s0[K.S_T], abs=0.1)
    assert first.stress_Pa == pytest.approx(s0[K.S_SIG], rel=1e-3)
    # online, from a reset: the first estimate is one sample period after the start
    est = make_estimator(name, model, particles=40, seed=2)
    est.reset()
    assert est.current().loglik == 0.0  # no measurement yet: log p = log 1
    f = run.frame
    e = est.update(float(f.v_sma_V.iloc[1]), float(f.r_sma_ohm.iloc[1]), 0.02**2)
    assert e.time_s == pytest.approx(model.dt, abs=1e-12)


def test_air_properties_against_tables():
    """Dry air at 1 atm (Incropera, Table A.4): μ 1.846e-5 Pa s and ν 15.89e-6 m²/s at
    300 K, μ 2.181e-5 and ν 23.75e-6 at 380 K; k 0.0263 and 0.0325 W/m K (the thermal model's
    forced convection rests on them, and its own Nusselt chain cannot see a wrong one)."""
    from smasense.thermal import air_properties

    for t, k_ref, nu_ref in ((300.0, 0.0263, 15.89e-6), (380.0, 0.0325, 23.75e-6)):
        k, nu = air_properties(t)
        assert k == pytest.approx(k_ref, rel=0.02)
        assert nu == pytest.approx(nu_ref, rel=0.02)


def test_forced_convection_is_the_churchill_bernstein_correlation():
    """Nu_D = 0.3 + 0.62 Re^1/2 Pr^1/3 / [1 + (0.4/Pr)^2/3]^1/4 [1 + (Re/282000)^5/8]^4/5
    (Churchill & Bernstein 1977; Incropera Eq. 7.54) with the air's properties at the film
    temperature and Pr = 0.71: h = Nu k / D for the rig's fans on the study's wires."""
    from smasense.thermal import air_properties, h_forced_cylinder

    pr = 0.71
    for speed, diameter, wire, ambient in ((0.8, 125e-6, 330.0, 297.0),
                                           (2.5, 150e-6, 360.0, 295.0),
                                           (6.0, 250e-6, 400.0, 300.0)):
        k, nu = air_properties(0.5 * (wire + ambient))
        re = speed * diameter / nu
        nusselt = 0.3 + 0.62 * re**0.5 * pr ** (1 / 3) / (1 + (0.4 / pr) ** (2 / 3)) ** 0.25 \
            * (1 + (re / 282000) ** (5 / 8)) ** (4 / 5)
        assert h_forced_cylinder(speed, diameter, wire, ambient) == pytest.approx(
            nusselt * k / diameter, rel=1e-12)


def test_mixed_convection_slope_against_finite_differences():
    """h = (h_nat³ + h_forced³)^1/3 (Nu³ = Nu_nat³ + Nu_forced³) and its dh/dT with h_forced
    held: central differences of h(T) through h_nat(T) = h0 + h1 (T - T_off)²; the heat
    balance's Newton iteration uses the slope."""
    from smasense.thermal import h_mixed, h_natural

    for temp, h_forced in ((300.0, 150.0), (340.0, 400.0), (380.0, 60.0)):
        h_nat, dh_nat = h_natural(160.0, 0.02, temp, 273.15)
        total, dh = h_mixed(h_nat, dh_nat, h_forced)
        assert total**3 == pytest.approx(h_nat**3 + h_forced**3, rel=1e-12)
        step = 1e-3

        def h_at(t, h_forced=h_forced):
            return h_mixed(*h_natural(160.0, 0.02, t, 273.15), h_forced)[0]

        assert dh == pytest.approx((h_at(temp + step) - h_at(temp - step)) / (2 * step),
                                   rel=1e-6)


def test_the_laser_reads_the_displacement_through_its_gain():
    """Eq. 3.50: δ = 25 mm/V (V_out - V_i): the laser voltage of a simulated run, converted
    back with the datasheet gain, is the true δ within the channel's noise and quantisation
    (a wrong scale in the rig's laser model would move it by its whole stroke)."""
    run = run_scenario(case_scenario("PH-L-natural"))
    f = run.frame
    volts = f.v_laser_V.to_numpy()
    delta = 25.0e-3 * (volts - volts[:20].mean())
    err = delta - f.true_delta_m.to_numpy()
    assert np.max(np.abs(err)) < 0.1e-3 and f.true_delta_m.max() > 9e-3
    assert np.allclose(f.measured_delta_m, delta, atol=0.05e-3)


def test_measurement_variance_is_the_divider_noise_plus_the_floor():
    """Var(R_sma) by first-order propagation through R = R0 (V_t - V_r) / V_r, checked
    against a Monte Carlo of the two channels, plus the estimator's model-error floor; without
    the channels, V_t and V_r follow from V_SMA and R (the current through R0)."""
    from smasense.estimators import FilterModel, make_estimator
    from smasense.experiments import case_scenario, run_scenario

    run = run_scenario(case_scenario("PH-L-natural"))
    model = FilterModel.from_rig(run.rig)
    est = make_estimator("ekf", model)
    r0, sd_t, sd_r = model.r0, model.v_total_noise, model.v_r0_noise
    v_t, r = 12.0, 44.0
    v_r = v_t * r0 / (r0 + r)
    rng = np.random.default_rng(0)
    a = v_t + sd_t * rng.standard_normal(400_000)
    b = v_r + sd_r * rng.standard_normal(400_000)
    mc = np.var(r0 * (a - b) / b)
    floor = est.model_noise_ohm ** 2
    got = est.measurement_variance(v_t - v_r, r, v_t, v_r)
    assert got - floor == pytest.approx(mc, rel=0.01)
    assert got - floor == pytest.approx((r0 / v_r * sd_t) ** 2
                                        + (r0 * v_t / v_r ** 2 * sd_r) ** 2, rel=1e-12)
    assert est.measurement_variance(v_t - v_r, r) == pytest.approx(got, rel=1e-12)


def test_unscented_update_equals_the_kalman_update_for_two_measurements():
    """On a linear measurement the unscented update is the Kalman update exactly, also for a
    measurement vector (the p > 1 branch the actuator's scalar R never takes)."""
    from smasense.estimators.gaussian import sigma_points, unscented_correct

    rng = np.random.default_rng(3)
    a = rng.standard_normal((3, 3))
    P = a @ a.T + 3 * np.eye(3)
    m = rng.standard_normal(3)
    H = rng.standard_normal((2, 3))
    R = np.diag([0.3, 0.7])
    y = rng.standard_normal(2)
    X, wm, wc = sigma_points(m, P)
    mean, cov, innov, S = unscented_correct(m, P, X, X @ H.T, wm, wc, R, y)
    S_kf = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S_kf)
    assert np.allclose(S, S_kf, rtol=1e-10, atol=1e-12)
    assert np.allclose(mean, m + K @ (y - H @ m), rtol=1e-10, atol=1e-12)
    assert np.allclose(cov, P - K @ S_kf @ K.T, rtol=1e-10, atol=1e-12)


def test_sigma_points_are_julier_s_with_kappa_3_minus_n():
    """The defaults (α = 1, β = 2, κ = 3 - n) in closed form for n = 2: λ = 1, the points
    m ± sqrt(3) L (L L' = P), mean weights 1/3 and 1/6, the centre's covariance weight
    1/3 + β. Any λ reproduces a linear model, so only the closed form pins κ: with it the
    transform matches the Gaussian's fourth moment, E[x⁴] = 3 σ⁴, along each axis."""
    from smasense.estimators.gaussian import sigma_points

    m = np.array([1.0, -2.0])
    P = np.array([[4.0, 1.0], [1.0, 2.0]])
    X, wm, wc = sigma_points(m, P)
    L = np.linalg.cholesky(P)
    expect = np.vstack([m, m + np.sqrt(3.0) * L.T, m - np.sqrt(3.0) * L.T])
    np.testing.assert_allclose(X, expect, rtol=1e-12)
    np.testing.assert_allclose(wm, [1 / 3, 1 / 6, 1 / 6, 1 / 6, 1 / 6], rtol=1e-12)
    np.testing.assert_allclose(wc, [1 / 3 + 2.0, 1 / 6, 1 / 6, 1 / 6, 1 / 6], rtol=1e-12)
    # the fourth moment of the first coordinate (σ² = 4): 3 σ⁴ = 48
    assert wm @ (X[:, 0] - m[0]) ** 4 == pytest.approx(48.0, rel=1e-12)


def test_scaled_sigma_points_have_van_der_merwes_weights():
    """α = 0.5, β = 2, κ = 0 for n = 2 (van der Merwe's scaled transform): λ = α² (n + κ) - n
    = -1.5, the points m ± sqrt(n + λ) L, the mean weights λ / (n + λ) = -3 and
    1 / (2 (n + λ)) = 1, the centre's covariance weight -3 + 1 - α² + β = -0.25. The points
    still carry the mean and the covariance."""
    from smasense.estimators.gaussian import sigma_points

    m = np.array([1.0, -2.0])
    P = np.array([[4.0, 1.0], [1.0, 2.0]])
    X, wm, wc = sigma_points(m, P, alpha=0.5, beta=2.0, kappa=0.0)
    L = np.linalg.cholesky(P)
    expect = np.vstack([m, m + math.sqrt(0.5) * L.T, m - math.sqrt(0.5) * L.T])
    np.testing.assert_allclose(X, expect, rtol=1e-12)
    np.testing.assert_allclose(wm, [-3.0, 1.0, 1.0, 1.0, 1.0], rtol=1e-12)
    np.testing.assert_allclose(wc, [-0.25, 1.0, 1.0, 1.0, 1.0], rtol=1e-12)
    np.testing.assert_allclose(wm @ X, m, rtol=1e-12)
    np.testing.assert_allclose(((X - m).T * wc) @ (X - m), P, rtol=1e-12)
