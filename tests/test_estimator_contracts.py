"""The estimators' less-travelled paths, each against an independent answer: the generic
filters' options (analytic Jacobians, the UKF without the redraw), what a filter says when
its model fails, the options the particle filter refuses, the filter model's and the error
metric's refusals, and the registry's contract. Found by line coverage of the mutation
group's tests (docs/testing.md): every line here was reached by no test before."""

from __future__ import annotations

import math
from dataclasses import replace

import numba
import numpy as np
import pytest

from smasense.errors import InputError, SmasenseError
from smasense.estimators import FilterModel, errors_against_truth, make_estimator
from smasense.estimators.gaussian import ekf_filter, kalman_filter, ukf_filter
from smasense.estimators.kalman import IS, IT
from smasense.estimators.model import check_inputs
from smasense.estimators.registry import (
    EstimatorSpec,
    estimator_spec,
    register_estimator,
    unregister_estimator,
)
from smasense.estimators.toymodels import M0, P0, A, H, Q, R, simulate_linear
from smasense.experiments import RunData, case_scenario, run_scenario
from smasense.material import kernels as K


@pytest.fixture(scope="module")
def short_run():
    return run_scenario(replace(case_scenario("PH-L-natural"), duration_s=12.0))


# -- the generic filters' options -------------------------------------------------------------
def _nonlinear_process(x, u):
    return np.array([x[0] + 0.1 * math.sin(x[1]), 0.9 * x[1] + 0.05 * x[0] ** 2])


def _nonlinear_measurement(x):
    return np.array([x[0] ** 2 + x[1]])


def test_ekf_with_analytic_jacobians_is_its_forward_difference_self():
    """Given ``jac_f`` and ``jac_h``, the EKF uses them, at every step, and agrees with its
    forward differences to their truncation error; a wrong Jacobian changes the answer."""
    calls = {"f": 0, "h": 0}

    def jac_f(x, u):
        calls["f"] += 1
        return np.array([[1.0, 0.1 * math.cos(x[1])], [0.1 * x[0], 0.9]])

    def jac_h(x):
        calls["h"] += 1
        return np.array([[2.0 * x[0], 1.0]])

    ys = simulate_linear(60)
    args = (_nonlinear_process, _nonlinear_measurement, Q, R, M0, P0, ys)
    am, ap, all_ = ekf_filter(*args, jac_f=jac_f, jac_h=jac_h)
    assert calls == {"f": len(ys), "h": len(ys)}
    fm, fp, fll = ekf_filter(*args, fd_steps=[1e-7, 1e-7])
    np.testing.assert_allclose(am, fm, rtol=0, atol=1e-5)
    np.testing.assert_allclose(ap, fp, rtol=0, atol=1e-5)
    assert all_ == pytest.approx(fll, abs=1e-4)
    wm, _, _ = ekf_filter(*args, jac_f=lambda x, u: jac_f(x, u).T, jac_h=jac_h)
    assert np.max(np.abs(wm - am)) > 1e-3


def test_ukf_without_the_redraw_is_the_kalman_filter_that_misses_q_in_the_measurement():
    """``redraw=False`` (filterpy's form) on a linear model, in closed form: the prediction
    A m, A P Aᵀ + Q, but the measurement's covariance H A P Aᵀ Hᵀ + R and cross-covariance
    A P Aᵀ Hᵀ without Q (the propagated points do not carry it). With Q = 0 it is the KF."""
    ys = simulate_linear(80)
    um, up, ull = ukf_filter(lambda x, u: A @ x, lambda x: H @ x, Q, R, M0, P0, ys,
                             redraw=False)
    m, P, ll = M0.copy(), P0.copy(), 0.0
    for k, y in enumerate(ys):
        m_pred, apa = A @ m, A @ P @ A.T
        P_pred = apa + Q
        S = H @ apa @ H.T + R
        K = apa @ H.T @ np.linalg.inv(S)
        innov = y - H @ m_pred
        ll += -0.5 * (math.log(2 * math.pi * S[0, 0]) + innov[0] ** 2 / S[0, 0])
        m, P = m_pred + K @ innov, P_pred - K @ S @ K.T
        np.testing.assert_allclose(um[k], m, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(up[k], P, rtol=1e-10, atol=1e-12)
    assert ull == pytest.approx(ll, rel=1e-10)
    zero = np.zeros_like(Q)
    km, kp, kll = kalman_filter(A, zero, H, R, M0, P0, ys)
    zm, zp, zll = ukf_filter(lambda x, u: A @ x, lambda x: H @ x, zero, R, M0, P0, ys,
                             redraw=False)
    np.testing.assert_allclose(zm, km, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(zp, kp, rtol=1e-9, atol=1e-12)
    assert zll == pytest.approx(kll, rel=1e-10)


# -- a failing model --------------------------------------------------------------------------
@pytest.mark.parametrize("name, what", [("ekf", "in the time update"),
                                        ("ekf-h", "in the time update"),
                                        ("ukf", "for a sigma point"),
                                        ("ukf-h", "for a sigma point")])
def test_a_failing_process_model_names_the_filter_the_time_and_the_state(short_run, name,
                                                                          what):
    """A mean below 0 K (a corrupted state) cannot be stepped: the filter raises, naming
    itself, the step's time and the (T, σ) it was stepped from."""
    est = make_estimator(name, FilterModel.from_rig(short_run.rig))
    f = short_run.frame
    for k in range(4):
        est.step(float(f.v_sma_V[k]), float(f.r_sma_ohm[k]))
    est.x[IT] = -10.0
    t = est.time + est.model.dt
    sigma = est.x[IS]
    with pytest.raises(SmasenseError) as info:
        est.step(float(f.v_sma_V[4]), float(f.r_sma_ohm[4]))
    assert str(info.value) == (f"{name}: the process model failed {what} at t = {t:.4g} s "
                               f"(T = -10 K, sigma = {sigma:.6g} Pa)")


def test_a_failing_brinson_actuator_names_the_filter_and_the_time(short_run):
    from smasense.estimators import brinson as B

    est = make_estimator("brinson-ekf", FilterModel.from_rig(short_run.rig))
    f = short_run.frame
    for k in range(4):
        est.step(float(f.v_sma_V[k]), float(f.r_sma_ohm[k]))
    t = est.time + est.model.dt
    est.x[0] = np.nan  # no temperature brackets the heat balance
    with pytest.raises(SmasenseError, match=rf"^brinson-ekf: the Brinson actuator failed at "
                                            rf"t = {t:.4g} s$"):
        est.step(float(f.v_sma_V[4]), float(f.r_sma_ohm[4]))
    s0 = est.s.copy()
    s0[B.BS_T] = np.nan
    with pytest.raises(SmasenseError, match="^Brinson actuator step 0 did not converge$"):
        B.simulate_brinson(est.b, est.model.q, s0, np.full(3, 2.0), est.model.dt)


def test_the_ukf_jitters_a_covariance_that_cholesky_refuses(short_run):
    """A singular covariance (rank 1): the sigma points are drawn from it plus 1e-9 of its
    diagonal, so they still carry its mean and, to 1e-9, its covariance (the factor of a
    nearly singular matrix is exact only to about that)."""
    ukf = make_estimator("ukf", FilterModel.from_rig(short_run.rig))
    x = np.array([300.0, 1.0e8])
    P = np.array([[1.0, 1.0], [1.0, 1.0]])
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(3.0 * P)  # what sigma_points factors for n = 2
    X, wm, wc = ukf._sigma(x, P)
    assert X.flags.c_contiguous and np.all(np.isfinite(X))
    np.testing.assert_allclose(wm @ X, x, rtol=1e-15)
    d = X - x
    cov = (wc[:, None] * d).T @ d
    np.testing.assert_allclose(cov, P, rtol=0, atol=2e-9)


# -- the particle filter's options ------------------------------------------------------------
@pytest.mark.parametrize("option, good, bad", [("particles", (2,), (1, 0)),
                                               ("threads", (1, 1024), (0, 1025)),
                                               ("p_delta_cv", (0.0, 1.0), (-0.01, 1.01))])
def test_the_particle_filter_refuses_an_option_out_of_its_range(short_run, option, good,
                                                                bad):
    model = FilterModel.from_rig(short_run.rig)
    for value in good:
        make_estimator("pf-h", model, **{option: value})
    for value in bad:
        with pytest.raises(InputError, match=rf"^{option}: must "):
            make_estimator("pf-h", model, **{option: value})


def test_no_particle_is_injected_from_a_companion_covariance_that_is_not_positive(short_run):
    """The injection draws from the Cholesky factor of the companion's (T, σ) covariance:
    with a non-positive variance or a non-positive-definite matrix nothing is injected and
    the particles are untouched; with a positive-definite one (the control), all are."""
    est = make_estimator("pf-h", FilterModel.from_rig(short_run.rig), particles=40, seed=2)
    f = short_run.frame
    for k in range(5):
        est.step(float(f.v_sma_V[k]), float(f.r_sma_ohm[k]))
    est.injection_rate = 1.0
    w = np.full(40, 1.0 / 40)
    good = est._companion.P.copy()
    for bad in ([[-1.0, 0.0], [0.0, 1e10]], [[1.0, 2e5], [2e5, 1e10]]):
        est._companion.P[:2, :2] = bad
        before, n = est.states.copy(), est.injections
        est._inject(w)
        assert est.injections == n
        np.testing.assert_array_equal(est.states, before)
    est._companion.P = good
    est._inject(w)
    assert est.injections == n + 40


# -- the filter model and the metrics ---------------------------------------------------------
def test_a_rig_without_its_preset_or_its_rate_is_refused(short_run):
    rig = dict(short_run.rig)
    with pytest.raises(InputError, match=r"^run metadata: rig\.sample_rate_Hz: missing value$"):
        FilterModel.from_rig({k: v for k, v in rig.items() if k != "sample_rate_Hz"})
    with pytest.raises(InputError, match=r"^run metadata: rig\.preset_values: missing: a run "
                                         r"file carries its preset's values"):
        FilterModel.from_rig({k: v for k, v in rig.items() if k != "preset_values"})
    with pytest.raises(InputError, match=r"^run metadata: rig\.preset_values: missing: the "
                                         r"model needs the preset's values$"):
        FilterModel.from_rig({k: v for k, v in rig.items()
                              if k not in ("preset_values", "preset")})


def test_a_resistance_at_or_below_zero_is_refused():
    check_inputs(np.array([1.0, 2.0]), np.array([48.0, 1e-9]))
    for r in (0.0, -3.0):
        with pytest.raises(InputError, match=r"^run: r_sma_ohm: resistance must be > 0$"):
            check_inputs(np.array([1.0, 2.0]), np.array([48.0, r]))


def test_a_runs_log_likelihood_is_the_sum_of_its_steps(short_run):
    model = FilterModel.from_rig(short_run.rig)
    result = make_estimator("ekf", model).run(short_run)
    steps = [e.loglik for e in make_estimator("ekf", model).filter(short_run)]
    assert result.loglik == pytest.approx(math.fsum(steps), rel=1e-12)
    assert result.loglik == pytest.approx(result.frame["loglik"].sum(), rel=1e-12)
    assert result.loglik != 0.0


def test_the_errors_need_a_finite_reference_and_say_when_it_does_not_move(short_run):
    """No truth and no laser: no errors (None); a NaN in the reference: refused, naming the
    column and the row; a reference that does not move: absolute errors, no % figure."""
    result = make_estimator("ekf", FilterModel.from_rig(short_run.rig)).run(short_run)
    f = short_run.frame
    bare = RunData(f.drop(columns=["true_delta_m", "measured_delta_m"]), short_run.meta)
    assert errors_against_truth(result, bare) is None
    holed = f.copy()
    holed.loc[7, "true_delta_m"] = np.nan
    with pytest.raises(InputError,
                       match=r"^run: true_delta_m: NaN or non-numeric value at data row 8"):
        errors_against_truth(result, RunData(holed, short_run.meta))
    still = f.copy()
    still["true_delta_m"] = 0.0  # δ_max = 0: a wire that never moved
    m = errors_against_truth(result, RunData(still, short_run.meta))
    err = result.frame.delta_m.to_numpy()
    assert m["rms_m"] == pytest.approx(math.sqrt(np.mean(err**2)), rel=1e-12)
    assert m["rms_pct"] is None and m["max_pct"] is None
    assert m["pct_note"] == "true_delta_m does not move: no % figure"
    assert "pct_note" not in errors_against_truth(result, short_run)


# -- the registry ---------------------------------------------------------------------------
def test_the_registry_keeps_its_entries_and_labels_them_by_name():
    spec = EstimatorSpec("test-null", lambda model, **kw: None, "nothing")
    assert spec.label == "test-null"
    assert EstimatorSpec("test-null", spec.build, "nothing", label="Null").label == "Null"
    register_estimator(spec)
    try:
        other = EstimatorSpec("test-null", spec.build, "another")
        with pytest.raises(ValueError, match="'test-null' is registered"):
            register_estimator(other)
        assert estimator_spec("test-null") is spec
        register_estimator(other, replace=True)
        assert estimator_spec("test-null") is other
    finally:
        unregister_estimator("test-null")
    with pytest.raises(InputError, match="unknown estimator"):
        estimator_spec("test-null")


@pytest.mark.parametrize("name, hint", [("lstm", "smasense train-lstm"),
                                        ("poly-map", "smasense calibrate-map")])
def test_an_estimator_that_needs_a_trained_model_says_which_command_makes_one(name, hint):
    with pytest.raises(InputError, match=rf"^model_file: estimator {name} needs a trained "
                                         rf"model \({hint}\)$"):
        make_estimator(name, None)


def test_a_signal_estimators_update_is_its_step(short_run):
    """A map's ``update`` (the companion's interface) gives what ``step`` gives: the
    measurement variance it is handed is not used."""
    from smasense.estimators.polymap import fit_map

    pmap, _ = fit_map(short_run, degree=2)
    f = short_run.frame
    a = make_estimator("poly-map", None, trained=pmap)
    b = make_estimator("poly-map", None, trained=pmap)
    for v, r in zip(f.v_sma_V[:50], f.r_sma_ohm[:50], strict=True):
        assert a.update(v, r, 123.0).output == b.step(v, r).output
    assert a.beliefs(3) is None


@pytest.mark.parametrize("particles, threads", [(30, 1), (80, 2)])
def test_a_failing_companion_is_counted_and_reported(short_run, particles, threads):
    """A failure of PF-h's companion EKF -- its model cannot step the state it is given, here
    a temperature made NaN after the 40th sample -- stops the injections, is counted, and
    ``describe()`` says when and why (issue 12): on one core, where the companion steps in
    the sample's compiled call (D64), and on two, where it steps on its own."""
    pf = make_estimator("pf-h", FilterModel.from_rig(short_run.rig), particles=particles,
                        seed=2, threads=threads)
    outputs = []
    for k, est in enumerate(pf.filter(short_run)):
        outputs.append(est.output)
        if k == 40:  # (0.05 s apart)
            pf._companion.s[K.S_T] = np.nan
            pf._companion.x[0] = np.nan
            injected = pf.injections
    if numba.config.NUMBA_NUM_THREADS >= 2:
        assert pf._serial == (threads == 1)
    info = pf.describe()
    assert info["companion_failures"] == 1
    assert info["companion_failure"] == (
        "t = 2.05 s: ekf: the process model failed in the time update at t = 2.05 s "
        "(T = nan K, sigma = 1.09014e+08 Pa)")
    assert pf._companion is None and pf.injections == injected  # none after the failure
    assert np.all(np.isfinite(outputs)) and len(outputs) == len(short_run.frame)


@pytest.mark.parametrize("name", ["ekf", "ekf-h"])
def test_a_gaussian_filters_one_member_is_its_mean(short_run, name):
    """The MPC's members of a Gaussian filter (D33): one, its mean -- its model's packed
    parameters (the run's model at the filter's tighter tolerances), the mean's full state,
    and its h scale c (NaN without one)."""
    model = FilterModel.from_rig(short_run.rig)
    est = make_estimator(name, model)
    f = short_run.frame
    for k in range(30):
        est.step(float(f.v_sma_V[k]), float(f.r_sma_ohm[k]))
    est.x[est.ic] = 1.25 if name == "ekf-h" else est.x[est.ic]
    members = est.beliefs(4)
    assert len(members) == 1
    p, state, c = members[0]
    np.testing.assert_array_equal(p, est.model.p)
    np.testing.assert_array_equal(state, est.s)
    assert state is not est.s and p is not est.model.p
    assert c == 1.25 if name == "ekf-h" else math.isnan(c)


def test_the_ekfs_linearisation_fails_loudly_too(short_run):
    est = make_estimator("ekf", FilterModel.from_rig(short_run.rig))
    est.step(float(short_run.frame.v_sma_V[0]), float(short_run.frame.r_sma_ohm[0]))
    est.x[IT] = -10.0
    with pytest.raises(SmasenseError, match=r"^ekf: the process model failed in the time "
                                            r"update at t = "):
        est.linearise_process(2.0)


def test_a_presets_stroke_tolerance_widens_the_band_by_the_stroke_moved(short_run):
    """D29: ``stroke_tolerance`` k adds k |δ - δ_0| in quadrature to δ's standard deviation;
    the estimates themselves do not change."""
    model = FilterModel.from_rig(short_run.rig)
    plain = make_estimator("ekf", replace(model, stroke_tolerance=0.0))
    wide = make_estimator("ekf", replace(model, stroke_tolerance=0.1))
    assert (plain.stroke_tolerance, wide.stroke_tolerance) == (0.0, 0.1)
    x0 = plain.current().output
    f = short_run.frame
    moved = 0.0
    for v, r in zip(f.v_sma_V, f.r_sma_ohm, strict=True):
        a, b = plain.step(float(v), float(r)), wide.step(float(v), float(r))
        assert a.output == b.output
        assert b.output_std == pytest.approx(math.hypot(a.output_std,
                                                        0.1 * abs(a.output - x0)), rel=1e-12)
        moved = max(moved, abs(a.output - x0))
    assert moved > 1e-4  # the run moves the wire: the band did widen


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_the_gaussian_log_likelihood_is_scipys_multivariate_normal(dim):
    """log N(ν; 0, S) in any dimension (the actuator filters use p = 1; the generic ones
    take any): against scipy's density, which shares none of its code."""
    from scipy.stats import multivariate_normal

    from smasense.estimators.gaussian import gaussian_loglik

    rng = np.random.default_rng(dim)
    a = rng.normal(size=(dim, dim))
    s = a @ a.T + 0.5 * np.eye(dim)
    nu = rng.normal(size=dim)
    want = multivariate_normal(np.zeros(dim), s).logpdf(nu)
    assert gaussian_loglik(nu, s) == pytest.approx(want, rel=1e-12)


def test_the_wire_priors_of_the_particles_have_their_documented_spreads(short_run):
    """pf-h-wire's priors (D28, D35; docs/estimators.md): c ~ 1 + p0_h z, k_A ~ 1 + p0_ka z,
    log c_n ~ p0_natural z, the temperature shift ~ p0_shift_K z, the model-error scale
    log m ~ p0_model_noise z, and a share p_delta_cv of the particles with the other ΔC_v
    form. 20 000 particles: each std within 3 %, each mean within 3 standard errors, the
    share within 1.5 points."""
    from smasense.estimators.particle import PP_C, PP_CN, PP_DCV, PP_KA, PP_MN, PP_TS

    n = 20000
    est = make_estimator("pf-h", FilterModel.from_rig(short_run.rig), particles=n, seed=9,
                         p0_h=0.05, p0_ka=0.004, p0_natural=0.1, p0_shift_K=3.0,
                         p0_model_noise=0.1, p_delta_cv=0.3)
    est.reset()
    par = est.pars
    assert np.std(par[:, PP_C]) == pytest.approx(0.05, rel=0.03)
    assert np.mean(par[:, PP_C]) == pytest.approx(1.0, abs=3 * 0.05 / math.sqrt(n))
    assert np.std(par[:, PP_KA]) == pytest.approx(0.004, rel=0.03)
    for col in (PP_CN, PP_MN):  # spreads well inside their bounds: nothing clipped
        assert np.std(np.log(par[:, col])) == pytest.approx(0.1, rel=0.03)
        assert np.mean(np.log(par[:, col])) == pytest.approx(0.0, abs=3 * 0.1 / math.sqrt(n))
    assert np.std(par[:, PP_TS]) == pytest.approx(3.0, rel=0.03)
    assert np.mean(par[:, PP_TS]) == pytest.approx(0.0, abs=3 * 3.0 / math.sqrt(n))
    own = est.model.p[K.P_DCV]
    assert np.mean(par[:, PP_DCV] != own) == pytest.approx(0.3, abs=0.015)


def test_the_particle_parameters_bounds_are_the_documented_ones():
    """docs/estimators.md gives each particle parameter's bounds; the code's are those (a
    bound that drifts changes which wires the filter can follow)."""
    import re
    from pathlib import Path

    from smasense.estimators.kalman import C_MAX, C_MIN, KA_BOUNDS
    from smasense.estimators.particle import CN_BOUNDS, MN_BOUNDS, TS_BOUND_K

    text = (Path(__file__).resolve().parents[1] / "docs" / "estimators.md").read_text()
    para = text[text.index("Every particle parameter's walk is reflected"):]
    para = para[:para.index("\n\n")]
    found = {name: (float(lo), float(hi)) for name, lo, hi in
             re.findall(r"`(\w+)` in \[(-?[\d.]+), (-?[\d.]+)\]", para)}
    assert found == {"c": (C_MIN, C_MAX), "k_A": tuple(KA_BOUNDS), "c_n": tuple(CN_BOUNDS),
                     "s": (-TS_BOUND_K, TS_BOUND_K), "m": tuple(MN_BOUNDS)}
