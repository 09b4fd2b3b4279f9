"""Estimators: the Gaussian filters against the exact Kalman filter, the particle machinery
against the Kalman likelihood, the resampling schemes, and the actuator estimators' contract
(online = batch, determinism, no NaN, recovery, no truth)."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smasense.cli import main
from smasense.errors import InputError
from smasense.estimators import ESTIMATORS, FilterModel, errors_against_truth, make_estimator
from smasense.estimators.base import rest_samples
from smasense.estimators.gaussian import ekf_filter, kalman_filter, ukf_filter
from smasense.estimators.particle import BootstrapFilter, reweight
from smasense.estimators.resampling import RESAMPLERS
from smasense.estimators.toymodels import M0, P0, A, H, Q, R, simulate_linear
from smasense.experiments import case_scenario, read_run, read_table, run_scenario, write_run
from smasense.reproduce.ch3 import reproduce_ch3
from smasense.reproduce.ch4 import reproduce_ch4

from .conftest import assert_rms_within_bands


def test_ekf_and_ukf_equal_kalman_on_a_linear_model():
    ys = simulate_linear()
    km, kp, kll = kalman_filter(A, Q, H, R, M0, P0, ys)
    em, ep, ell = ekf_filter(lambda x, u: A @ x, lambda x: H @ x, Q, R, M0, P0, ys,
                             fd_steps=[1e-3, 1e-3])
    um, up, ull = ukf_filter(lambda x, u: A @ x, lambda x: H @ x, Q, R, M0, P0, ys)
    for m, p, ll in ((em, ep, ell), (um, up, ull)):
        assert np.max(np.abs(m - km)) < 1e-9
        assert np.max(np.abs(p - kp)) < 1e-9
        assert abs(ll - kll) < 1e-9



def test_ekf_equals_kalman_on_an_affine_model():
    """x' = A x + b, y = H x + c: the offsets enter the KF as b and c and the EKF through
    its functions; the two must agree (a sign slip on either offset moves every mean)."""
    ys = simulate_linear() + 0.7
    b, c = np.array([0.3, -0.2]), np.array([0.7])
    km, kp, kll = kalman_filter(A, Q, H, R, M0, P0, ys, b=b, c=c)
    em, ep, ell = ekf_filter(lambda x, u: A @ x + b, lambda x: H @ x + c, Q, R, M0, P0, ys,
                             fd_steps=[1e-3, 1e-3])
    assert np.max(np.abs(em - km)) < 1e-9
    assert np.max(np.abs(ep - kp)) < 1e-9
    assert abs(ell - kll) < 1e-9
    # the offsets matter: without them the filter is elsewhere
    assert np.max(np.abs(kalman_filter(A, Q, H, R, M0, P0, ys)[0] - km)) > 0.1

def test_kalman_likelihood_against_direct_gaussian():
    """The filter's log-likelihood is that of the joint Gaussian of all measurements."""
    ys = simulate_linear(n=8)
    _, _, kll = kalman_filter(A, Q, H, R, M0, P0, ys)
    # joint Gaussian of y_1..y_n: x_k = A^k x_0 + noise, Cov(x_i, x_j) = A^(j-i) Cov(x_i)
    n = len(ys)
    means, covs = [], [P0]
    mx = M0.copy()
    for _ in range(n):
        mx = A @ mx
        means.append(H @ mx)
        covs.append(A @ covs[-1] @ A.T + Q)
    big = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            k, l_ = min(i, j), max(i, j)
            c = np.linalg.matrix_power(A, l_ - k) @ covs[k + 1]
            big[i, j] = (H @ c @ H.T)[0, 0] + (R[0, 0] if i == j else 0.0)
    from scipy.stats import multivariate_normal

    direct = multivariate_normal(np.array(means).ravel(), big).logpdf(ys.ravel())
    assert kll == pytest.approx(direct, abs=1e-9)


def test_particle_filter_likelihood_agrees_with_kalman():
    ys = simulate_linear(n=60)
    _, _, kll = kalman_filter(A, Q, H, R, M0, P0, ys)
    chol_q = np.linalg.cholesky(Q)

    def transition(x, t, rng):
        return x @ A.T + rng.standard_normal(x.shape) @ chol_q.T

    def loglik(x, y, t):
        r = y[0] - x @ H[0]
        return -0.5 * (r * r / R[0, 0] + math.log(2 * math.pi * R[0, 0]))

    def initial_first(rng, n):  # x_1 = A x_0 + w
        return transition((M0 + rng.standard_normal((n, 2)) @ np.linalg.cholesky(P0).T), 0,
                          rng)

    lls = []
    for seed in range(8):
        pf = BootstrapFilter(initial_first, transition, loglik, ys, n_particles=2000, seed=seed)
        for _ in pf:
            pass
        lls.append(pf.total_loglik)
    lls = np.array(lls)
    # Monte-Carlo error: the spread over seeds; the bias of log-likelihood estimates is
    # about -var/2, small here
    assert abs(lls.mean() - kll) < 4 * lls.std(ddof=1) / math.sqrt(len(lls)) + 0.1
    assert lls.std() < 0.5


@pytest.mark.parametrize("scheme", sorted(RESAMPLERS))
def test_resampling_schemes_are_unbiased(scheme):
    rng = np.random.default_rng(11)
    w = rng.random(20)
    w /= w.sum()
    counts = np.zeros(20)
    for _ in range(4000):
        counts += np.bincount(RESAMPLERS[scheme](w, rng), minlength=20)
    expected = 4000 * 20 * w
    assert np.all(np.abs(counts - expected) < 5 * np.sqrt(expected) + 5)
    idx = RESAMPLERS[scheme](w, rng)
    assert idx.size == 20 and idx.min() >= 0 and idx.max() < 20


def test_reweight_survives_total_underflow():
    """Likelihoods that all overflow to -inf (in linear weights: all zero) do not crash or
    produce NaN: equal weights, flagged."""
    logw = np.log(np.full(5, 0.2))
    post, inc, ess, recovered = reweight(logw, np.full(5, -np.inf))
    assert recovered and np.all(post == 0.0) and ess == 5.0 and inc == -np.inf
    # very unlikely but finite measurements: log space keeps them apart
    post, inc, ess, recovered = reweight(logw, np.array([-1e6, -1e6 - 1, -2e6, -3e6, -1e6]))
    assert not recovered and np.isfinite(inc) and 1.0 <= ess <= 3.0


@pytest.mark.parametrize("offset", [0.0, -800.0, 750.0])
def test_the_compiled_logsumexp_is_scipys_at_any_offset(offset):
    """The compiled log-sum-exp the weighting and the injection use, and the normalised
    weights: scipy's, including log-weights far from 0 (no overflow or underflow), -inf
    entries, and all -inf."""
    from scipy.special import logsumexp

    from smasense.estimators.particle import _logsumexp_compiled

    a = offset + np.array([0.0, -1.0, -3.5, -np.inf, -40.0])
    assert _logsumexp_compiled(a) == pytest.approx(logsumexp(a), rel=1e-13, abs=1e-13)
    assert _logsumexp_compiled(np.full(3, -np.inf)) == -np.inf
    # ... and the weights of log-weights: scipy's softmax
    from scipy.special import softmax

    from smasense.estimators.particle import normalised

    np.testing.assert_allclose(normalised(a), softmax(a), rtol=1e-13, atol=1e-300)


@given(prior=st.lists(st.one_of(st.floats(-800.0, 0.0), st.just(-math.inf)), min_size=1,
                      max_size=40),
       loglik=st.lists(st.one_of(st.floats(-2e3, 50.0), st.just(-math.inf),
                                 st.just(math.nan)), min_size=40, max_size=40))
@settings(max_examples=300, deadline=None)
def test_weighing_returns_the_log_sum_exp_of_its_new_log_weights(prior, loglik):
    """The log-sum-exp ``weigh`` returns is what the compiled log-sum-exp of the new
    log-weights gives, bit for bit, on finite, -inf and NaN likelihoods and when every
    particle fails (recovered): the injection takes it instead of N exponentials (D66)."""
    from smasense.estimators.particle import _logsumexp_compiled, weigh

    logw = np.array(prior)
    w = np.empty(logw.size)
    _, _, recovered, lse = weigh(logw, np.array(loglik[:logw.size]), w)
    assert lse == _logsumexp_compiled(logw)
    if recovered:
        assert lse == math.log(logw.size)


# -- the actuator estimators --------------------------------------------------------------
def test_the_particles_start_with_the_spread_of_algorithm_1():
    """Algorithm 1, (4.15): X_i = X_0 + sqrt(Q) randn with Q = 1e-6 diag(T_i, σ_i): the
    particles' temperatures start with std sqrt(1e-6 T_i), 17 mK at 297 K (4000 particles:
    within 5 %), around T_i."""
    from smasense.material import kernels as K

    run = run_scenario(replace(case_scenario("PH-L-natural"), duration_s=2.0))
    model = FilterModel.from_rig(run.rig)
    pf = make_estimator("pf", model, particles=4000, seed=2)
    pf.reset()
    t0 = model.initial_state[K.S_T]
    temps = pf.states[:, K.S_T]
    assert np.std(temps) == pytest.approx(math.sqrt(1e-6 * t0), rel=0.05)
    assert abs(np.mean(temps) - t0) < 3 * math.sqrt(1e-6 * t0 / 4000)


def test_a_particle_filter_describes_its_own_settings():
    """describe() reports the settings the filter was given, not neighbouring ones."""
    run = run_scenario(replace(case_scenario("PH-L-natural"), duration_s=1.0))
    model = FilterModel.from_rig(run.rig)
    d = make_estimator("pf-h", model, particles=30, seed=4, q_temperature=0.123,
                       q_stress=0.2e6).describe()
    assert d["process_noise_temperature_K"] == 0.123
    assert (d["particles"], d["seed"]) == (30, 4)
    # before any sample nothing has happened yet: every event counter is 0
    counters = ("recoveries", "resamplings", "failed_particle_steps", "injections",
                "companion_failures")
    assert [d[k] for k in counters] == [0] * len(counters) and d["companion_failure"] == ""


def test_a_run_without_its_series_resistor_is_read_with_the_studys_5_ohm():
    """The divider's R0 = 5 ohm of the study's rig (docs/experiments.md) when a run's
    metadata does not give it, as a rig mapping's default; given, it is the run's."""
    run = run_scenario(replace(case_scenario("PH-L-natural"), duration_s=1.0))
    rig = {k: v for k, v in run.rig.items() if k != "series_resistor_ohm"}
    assert FilterModel.from_rig(rig).r0 == 5.0
    assert FilterModel.from_rig({**rig, "series_resistor_ohm": 7.5}).r0 == 7.5


def test_a_particle_filter_beliefs_are_its_weighted_particles_and_leave_its_stream():
    """The MPC's members (docs/control.md, D33): particles by systematic positions on the
    weights, without a random draw -- the filter's estimates are those of a filter never
    asked -- each with its own h scale."""
    from smasense.control import control_scenario

    run = run_scenario(control_scenario(None))
    model = FilterModel.from_rig(run.rig)
    f = run.frame.iloc[:1000]
    plain = make_estimator("pf-h", model, particles=100, seed=3)
    asked = make_estimator("pf-h", model, particles=100, seed=3)
    for v, r in zip(f.v_sma_V, f.r_sma_ohm, strict=True):
        a = plain.step(v, r)
        members = asked.beliefs(5)
        b = asked.step(v, r)
        assert (a.output, a.output_std) == (b.output, b.output_std)
    assert len(members) == 5
    asked.logw[:] = -np.inf
    asked.logw[17] = 0.0  # one particle holds all the weight: every member is it
    for p_i, state, c in asked.beliefs(3):
        np.testing.assert_array_equal(state, asked.states[17])
        assert c == asked.pars[17, 0] * asked.pars[17, 3]
        assert p_i.flags.writeable and p_i.shape == model.p.shape
    # a member's shift s of the transformation temperatures (pf-h-wire, D28) is the model of
    # the preset with all four moved by s
    from smasense.estimators.particle import PP_TS
    from smasense.experiments.runfile import check_preset_values

    asked.pars[17, PP_TS] = 4.0
    pre = check_preset_values(run.rig, "run")
    moved = pre.with_overrides({k: pre[k] + 4.0 for k in ("M_f_K", "M_s_K", "A_s_K", "A_f_K")})
    np.testing.assert_allclose(asked.beliefs(1)[0][0], FilterModel.from_rig(run.rig,
                               preset=moved).p, rtol=1e-12, atol=1e-9)
    # equal weights on four particles, two members: the midpoints of the two strata, 1/4
    # and 3/4 of the CDF, pick the first and the third
    asked.logw[:] = -np.inf
    asked.logw[[10, 20, 30, 40]] = 0.0
    picked = [state for _, state, _ in asked.beliefs(2)]
    np.testing.assert_array_equal(picked[0], asked.states[10])
    np.testing.assert_array_equal(picked[1], asked.states[30])


@pytest.fixture(scope="module")
def natural_run():
    sc = case_scenario("PH-L-natural")
    from dataclasses import replace

    return run_scenario(replace(sc, duration_s=60.0))


@pytest.mark.parametrize("name", ESTIMATORS)
def test_estimators_track_a_natural_cycle(natural_run, name):
    model = FilterModel.from_rig(natural_run.rig)
    est = make_estimator(name, model, particles=200, seed=2)
    res = est.run(natural_run)
    f = res.frame
    assert len(f) == len(natural_run.frame)
    cols = ["time_s", "delta_m", "delta_m_std", "temperature_K", "temperature_K_std",
            "stress_Pa", "stress_Pa_std"]
    if name.endswith("-h"):
        cols += ["h_W_m2K", "h_W_m2K_std"]
    for col in cols:
        assert col in f and np.all(np.isfinite(f[col])), col
    if name.startswith("pf"):
        assert "ess" in f and (f.ess >= 1).all() and (f.ess <= 200).all()
    err = errors_against_truth(res, natural_run)
    assert err["rms_pct"] < 3.0, err  # the bound for natural cooling
    assert np.isfinite(f.loglik).all()


def test_online_equals_batch_and_seed_determinism(natural_run):
    model = FilterModel.from_rig(natural_run.rig)
    a = make_estimator("pf-h", model, particles=50, seed=4).run(natural_run).frame
    b = make_estimator("pf-h", model, particles=50, seed=4).run(natural_run).frame
    assert a.equals(b)
    c = make_estimator("pf-h", model, particles=50, seed=5).run(natural_run).frame
    assert not np.array_equal(a.delta_m, c.delta_m)
    online = list(make_estimator("pf-h", model, particles=50, seed=4).filter(natural_run))
    assert np.allclose([e.output for e in online], a.delta_m, rtol=0, atol=0)



def test_the_default_seed_is_the_same_everywhere(natural_run):
    """The CLI's ``--seed`` default, ``make_estimator``'s and the filter class's are one
    seed (0): a user who builds ``ParticleFilter`` directly gets the CLI's numbers."""
    from smasense.estimators.particle import ParticleFilter

    model = FilterModel.from_rig(natural_run.rig)
    direct = ParticleFilter(model, 50, estimate_h=True).run(natural_run).frame
    registry = make_estimator("pf-h", model, particles=50).run(natural_run).frame
    seed0 = make_estimator("pf-h", model, particles=50, seed=0).run(natural_run).frame
    assert direct.equals(registry) and registry.equals(seed0)
    from smasense.cli import cli

    cli_default = [p.default for p in cli.commands["estimate"].params if p.name == "seed"]
    assert cli_default == [0]
    # the generic bootstrap filter too: its default is seed 0, not a fresh stream
    ys = simulate_linear(n=20)

    def pf(**kw):
        f = BootstrapFilter(lambda rng, n: rng.standard_normal((n, 2)),
                            lambda x, t, rng: x @ A.T + 0.1 * rng.standard_normal(x.shape),
                            lambda x, y, t: -0.5 * (y[0] - x @ H[0]) ** 2, ys, n_particles=50,
                            **kw)
        return [step["mean"].tolist() for step in f]

    assert pf() == pf(seed=0) and pf() != pf(seed=1)


@pytest.mark.parametrize("name", ["ekf-h", "ukf-h"])
def test_gaussian_h_filters_start_with_the_documented_spread_of_h(natural_run, name):
    """docs/estimators.md: EKF-h (and UKF-h) start c, the factor of h, at 1 with a std of
    2 %: the first sample (the rest, before any update moves c) reports h +- 2 %."""
    f = make_estimator(name, FilterModel.from_rig(natural_run.rig)).run(natural_run).frame
    assert f.h_W_m2K_std.iloc[0] / f.h_W_m2K.iloc[0] == pytest.approx(0.02, rel=1e-6)


@pytest.mark.parametrize("name", ["ekf", "ukf-h"])
def test_the_innovation_window_learns_the_variance_the_model_leaves_unexplained(natural_run,
                                                                                 name):
    """D43: fed innovations whose variance exceeds H P H' + R by X, a filter with a window
    settles on X; by nothing, it stays near 0 (floored there, so a little above); with
    the window off (the V-wire's preset) it learns nothing."""
    model = FilterModel.from_rig(natural_run.rig)
    assert model.innovation_window_s == 0.0
    hph, var_r = 1e-3, 4e-3
    for window, extra in ((2.0, 0.02), (2.0, 0.0), (0.0, 0.02)):
        est = make_estimator(name, model, innovation_window_s=window)
        est.current()
        rng = np.random.default_rng(7)
        seen = []
        for nu in rng.normal(0.0, math.sqrt(hph + var_r + extra), 4000):
            est._learn_excess(float(nu), hph, var_r)
            seen.append(est.excess_variance)
        learnt = float(np.mean(seen[1000:]))
        if window == 0.0:
            assert learnt == 0.0
        elif extra > 0.0:
            assert learnt == pytest.approx(extra, rel=0.15)
        else:
            assert 0.0 < learnt < 0.2 * (hph + var_r)
    assert est.describe()["innovation_window_s"] == 0.0


@pytest.mark.parametrize("bad", [-1.0, math.nan, math.inf])
def test_an_innovation_window_that_is_no_time_is_refused(natural_run, bad):
    with pytest.raises(InputError, match="innovation_window_s"):
        make_estimator("ekf", FilterModel.from_rig(natural_run.rig), innovation_window_s=bad)


def _documented_defaults():
    """The option tables of docs/estimators.md's "Options and their defaults", in order,
    each as {option: default}, and the `key` `value` pairs of its pf-h-wire paragraph."""
    import ast
    import re
    from pathlib import Path

    text = (Path(__file__).parents[1] / "docs" / "estimators.md").read_text()
    section = text.split("## Options and their defaults")[1].split("\n## ")[0]
    tables, current = [], None
    for line in section.splitlines():
        row = re.match(r"\| `(\w+)` \| `([^`]*)` \|", line)
        if row:
            current = {} if current is None else current
            current[row[1]] = ast.literal_eval(row[2])
        elif current is not None:
            tables.append(current)
            current = None
    if current is not None:
        tables.append(current)
    wire = section.split("`pf-h-wire` is PF-h with")[1].split("\n\n")[0]
    pairs = {k: ast.literal_eval(v) for k, v in re.findall(r"`(\w+)` `([^`]+)`", wire)}
    return tables, pairs


def test_the_documented_defaults_are_the_codes():
    """Every option's default in docs/estimators.md is the one the code uses (a default
    that changes silently changes every user's results), and every option is documented."""
    import dataclasses
    import inspect

    from smasense.estimators.brinson import BrinsonEKF
    from smasense.estimators.kalman import EKF, UKF, _GaussianEstimator
    from smasense.estimators.particle import (
        MODEL_NOISE_LEARNING,
        WIRE_PRIOR,
        CoolingPrior,
        ParticleFilter,
    )
    from smasense.estimators.registry import make_estimator as registry_make

    def defaults(fn):
        return {k: p.default for k, p in inspect.signature(fn).parameters.items()
                if p.default is not inspect.Parameter.empty}

    tables, wire = _documented_defaults()
    assert len(tables) == 5
    gaussian, only, particle, prior, brinson = tables
    assert brinson == defaults(BrinsonEKF.__init__)
    assert gaussian == defaults(_GaussianEstimator.__init__)
    assert only == {**{k: v for k, v in defaults(EKF.__init__).items() if k != "estimate_h"},
                    **{k: v for k, v in defaults(UKF.__init__).items() if k != "estimate_h"}}
    assert particle == defaults(ParticleFilter.__init__)
    assert prior == {f.name: f.default for f in dataclasses.fields(CoolingPrior)}
    from smasense.estimators import estimator_spec

    assert wire.pop("particles") == estimator_spec("pf-h-wire").particles  # (D49)
    assert wire == {**WIRE_PRIOR, **MODEL_NOISE_LEARNING}
    assert defaults(registry_make) == {"particles": None,  # the estimator's own
                                       "resampling": particle["resampling"],
                                       "seed": particle["seed"]}
    assert estimator_spec("pf").particles == estimator_spec("pf-h").particles == \
        particle["n_particles"]


def test_the_filters_natural_convection_is_eq_3_11(natural_run):
    """h = h0 + h1 T² with T in °C (Eq. 3.11; the preset's h_temperature_scale, D17): the
    model's h_natural against the formula on the preset's own numbers, and EKF-h's h at
    the first sample (c = 1) is that of the estimated temperature."""
    from smasense.parameters import load_preset

    pre = load_preset(natural_run.rig["preset"])
    assert pre["h_temperature_scale"] == "celsius"
    model = FilterModel.from_rig(natural_run.rig)
    for temp in (296.0, 340.0, 372.5):
        expect = pre["h0_W_per_m2K"] + pre["h1_W_per_m2K3"] * (temp - 273.15) ** 2
        assert model.h_natural(temp) == pytest.approx(expect, rel=1e-12)
    f = make_estimator("ekf-h", model).run(natural_run).frame
    assert f.h_W_m2K.iloc[0] == pytest.approx(model.h_natural(f.temperature_K.iloc[0]),
                                              rel=1e-9)

def test_an_estimate_reports_the_seconds_it_took(natural_run):
    """``EstimateResult.seconds`` (the tables' compute time and real-time factor) is the
    time the run took: positive and within the caller's own clock around it."""
    import time

    est = make_estimator("ekf", FilterModel.from_rig(natural_run.rig))
    t0 = time.perf_counter()
    result = est.run(natural_run)
    assert 0.0 < result.seconds <= time.perf_counter() - t0


def test_online_memory_does_not_grow(natural_run):
    model = FilterModel.from_rig(natural_run.rig)
    pf = make_estimator("pf-h", model, particles=100, seed=1)
    sizes = []
    for k, _ in enumerate(pf.filter(natural_run)):
        if k in (10, 1000):
            sizes.append((pf.states.nbytes, pf.hs.nbytes, pf.logw.nbytes))
    assert sizes[0] == sizes[1]


def test_particle_filter_recovers_from_an_impossible_measurement(natural_run):
    model = FilterModel.from_rig(natural_run.rig)
    pf = make_estimator("pf", model, particles=50, seed=1)
    # a resistance no particle can produce, with sane divider channels: every weight is 0
    est = pf.step(0.9, 1e170, v_t=1.0, v_r=0.1)
    assert est.recovered and np.isfinite(est.output) and np.isfinite(est.temperature_K)
    # recorded at a finite floor far below any real sample's log-likelihood (D20), so that
    # a run's total still says the model could not explain it
    assert est.loglik <= -1e5
    est = pf.step(0.9, float(natural_run.frame.r_sma_ohm[2]))
    assert not est.recovered and np.isfinite(est.loglik)
    assert pf.recoveries == 1


def test_estimators_never_see_truth(natural_run):
    """Truth columns and truth metadata are stripped before estimation: estimating the run
    with its truth scrambled gives the same estimates."""
    model = FilterModel.from_rig(natural_run.rig)
    scrambled = read_run(write_run(natural_run, "/tmp/smasense_truth_test.parquet"))
    for col in scrambled.frame.columns:
        if col.startswith("true_"):
            scrambled.frame[col] = 0.0
    scrambled.meta["truth"] = {"scenario": "tampered"}
    a = make_estimator("ekf-h", model).run(natural_run).frame
    b = make_estimator("ekf-h", model).run(scrambled).frame
    assert a.equals(b)


def test_estimate_cli_json(tmp_path, natural_run, capsys):
    run = write_run(natural_run, tmp_path / "run.parquet")
    out = tmp_path / "est.csv"
    code = main(["estimate", str(run), "--estimator", "ekf", "--out", str(out), "--json"])
    assert code == 0
    obj = json.loads(capsys.readouterr().out)
    assert set(obj) == {"rms_pct", "max_pct", "rms_m", "max_m", "rms_mm", "max_mm",
                        "coverage_2sigma", "seconds"}
    assert obj["rms_pct"] < 3.0 and obj["rms_m"] < 0.3e-3
    assert 0.85 <= obj["coverage_2sigma"] <= 1.0  # the band holds the truth on the nominal
    est = read_table(out, "estimate file")
    assert est.meta["format"] == "smasense-estimate/1"
    assert list(est.frame.columns[:3]) == ["time_s", "delta_m", "delta_m_std"]
    code = main(["estimate", str(run), "--estimator", "kalman", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "unknown estimator" in err
    code = main(["estimate", str(run), "--estimator", "pf", "--resampling", "best",
                 "--out", str(tmp_path / "x.csv")])
    assert code == 2 and "unknown scheme" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()


@pytest.mark.parametrize(("name", "given", "expected"), [("pf-h-wire", None, 4000),
                                                        ("pf-h", None, 1000),
                                                        ("pf-h-wire", "30", 30)])
def test_estimate_without_particles_takes_the_estimators_own_count(tmp_path, natural_run,
                                                                 capsys, name, given, expected):
    """D49: `estimate` without --particles gives each particle filter its own count (the
    registry's), recorded in the estimate file; --particles still overrides it."""
    from smasense.experiments import RunData

    short = RunData(natural_run.frame.iloc[:30].reset_index(drop=True), natural_run.meta)
    run = write_run(short, tmp_path / "run.parquet")
    out = tmp_path / "est.parquet"
    args = ["estimate", str(run), "--estimator", name, "--out", str(out)]
    assert main(args + (["--particles", given] if given else [])) == 0, capsys.readouterr().err
    assert read_table(out, "estimate file").meta["estimator"]["particles"] == expected


def test_rest_samples_stop_before_the_supply_moves():
    t = np.arange(0.0, 20.0, 0.05)
    v = np.where(t < 5.0, 1.0, 1.0 + (t - 5.0))  # a ramp from 5 s
    v = v + np.random.default_rng(0).normal(0.0, 0.002, t.size)
    n = rest_samples(t, v, 10.0)
    assert 90 <= n <= 101 and t[n - 1] < 5.0
    assert rest_samples(t, np.ones_like(t), 3.0) == int(round(3.0 / 0.05))
    assert rest_samples(t, np.r_[1.0, np.full(t.size - 1, 5.0)], 10.0) == 1


def test_pf_h_beats_the_ekf_on_a_forced_case():
    """One case of the forced-cooling matrix at the reproduction's particle count (the
    full matrix is `smasense reproduce ch4`): PF-h within the 4 % target and below the EKF."""
    run = run_scenario(case_scenario("PC-L-V-high"))
    model = FilterModel.from_rig(run.rig)
    pf = errors_against_truth(make_estimator("pf-h", model, particles=1000, seed=1).run(run), run)
    ekf = errors_against_truth(make_estimator("ekf", model).run(run), run)
    assert pf["rms_pct"] < 4.0
    assert pf["rms_pct"] < ekf["rms_pct"]


def test_plot_overlays_estimate_files(tmp_path, natural_run):
    run = write_run(natural_run, tmp_path / "run.parquet")
    est = tmp_path / "est.parquet"
    assert main(["estimate", str(run), "--estimator", "ekf", "--out", str(est)]) == 0
    png = tmp_path / "fig.png"
    assert main(["plot", str(run), "--estimate", str(est), "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000
    assert main(["plot", str(run), "--estimate", str(run), "--out", str(png)]) == 2


def test_reproduce_ch3_posterior_corrects_the_prior(tmp_path):
    """Fig. 3.6: with a 0.5 s time update the a-priori δ lags the fine-step truth; the
    resistance measurement must pull the posterior closer."""
    lines = reproduce_ch3(tmp_path)
    table = pd.read_csv(tmp_path / "table3_validation.csv")
    ekf = table[table.estimator == "ekf"].set_index("estimate").rms_pct
    assert ekf["posterior"] < 0.95 * ekf["a-priori"]
    assert (tmp_path / "fig3_6.png").exists() and (tmp_path / "fig3_5.png").exists()
    assert any("posterior" in line for line in lines)


# `reproduce_ch4(DIR, quick=True, particles=200)`: true RMS in % of δ_max (docs/testing.md)
CH4_QUICK_RMS_PCT = {
    ("PH-L-natural", "ekf"): 0.744, ("PH-L-natural", "pf"): 1.465,
    ("PH-L-natural", "ekf-h"): 0.311, ("PH-L-natural", "pf-h"): 0.267,
    ("PH-L-natural", "ukf-h"): 0.411, ("PH-L-natural", "ukf"): 1.065,
    ("PC-L-natural", "ekf"): 1.148, ("PC-L-natural", "pf"): 1.008,
    ("PC-L-natural", "ekf-h"): 0.319, ("PC-L-natural", "pf-h"): 0.411,
    ("PC-L-natural", "ukf-h"): 0.718, ("PC-L-natural", "ukf"): 2.501,
    ("PH-L-II-medium", "ekf"): 1.547, ("PH-L-II-medium", "pf"): 1.670,
    ("PH-L-II-medium", "ekf-h"): 3.449, ("PH-L-II-medium", "pf-h"): 0.621,
    ("PH-L-II-medium", "ukf-h"): 8.74,
    ("PC-L-V-high", "ekf"): 3.373, ("PC-L-V-high", "pf"): 1.519,
    ("PC-L-V-high", "ekf-h"): 4.872, ("PC-L-V-high", "pf-h"): 0.701,
    ("PC-L-V-high", "ukf-h"): 4.992,
    # the baselines (issue 17): the Brinson-type EKF and the cubic map fitted on CAL-L
    ("PH-L-natural", "brinson-ekf"): 5.546, ("PC-L-natural", "brinson-ekf"): 5.061,
    ("PH-L-II-medium", "brinson-ekf"): 5.066, ("PC-L-V-high", "brinson-ekf"): 5.395,
    ("PH-L-natural", "poly-map"): 10.25, ("PC-L-natural", "poly-map"): 12.75,
    ("PH-L-II-medium", "poly-map"): 8.768, ("PC-L-V-high", "poly-map"): 13.09,
}


def test_reproduce_ch4_quick(tmp_path):
    """The CI version of Tables 4.4-4.7: four cases, every estimator, fewer particles;
    each error within its band around the documented figure."""
    lines = reproduce_ch4(tmp_path, quick=True, workers=1, particles=200)
    table = pd.read_csv(tmp_path / "table_all.csv")
    assert_rms_within_bands(table, CH4_QUICK_RMS_PCT)
    assert set(table.estimator) == {"ekf", "pf", "ekf-h", "pf-h", "ukf-h", "ukf",
                                    "brinson-ekf", "poly-map"}
    assert len(table) == 4 * 7 + 2 and not (tmp_path / "failed_tasks.csv").exists()
    assert table.notna().all().all()  # every value present
    natural = table[table.case.str.contains("natural")
                    & ~table.estimator.isin(["brinson-ekf", "poly-map"])]
    assert (natural.rms_pct < 3.0).all()
    study = pd.read_csv(tmp_path / "study_values.csv")  # Table 4.4 beside ours
    assert len(study[(study.quantity == "rms_pct") & study.case.str.contains("natural")]) == 4
    assert "–" in (tmp_path / "table_all.md").read_text()  # where the study gives no value
    for name in ("table4_4.md", "table_groups.md", "fig4_7.png"):
        assert (tmp_path / name).exists()
    assert any("PF-h" in line for line in lines)


def test_errors_are_true_root_mean_square(natural_run):
    """D1: the reported RMS is √(mean(err²)), not the study's mean square: an estimate off
    by 0.3 mm on every other sample and 0.4 mm on the rest has an RMS of
    √((0.09 + 0.16)/2) = 0.3536 mm, in % of δ_max = the truth's largest |δ|."""
    from smasense.estimators import EstimateResult
    from smasense.experiments import RunData

    n = len(natural_run.frame) // 2 * 2
    run = RunData(natural_run.frame.iloc[:n].copy(), natural_run.meta)
    truth = run.frame.true_delta_m.to_numpy()
    offset = np.where(np.arange(n) % 2 == 0, 0.3e-3, 0.4e-3)
    frame = pd.DataFrame({"time_s": run.frame.time_s, "delta_m": truth + offset})
    m = errors_against_truth(EstimateResult(frame, "offset", 0.0), run)
    assert m["rms_m"] == pytest.approx(math.sqrt(0.125e-6), rel=1e-9)
    assert m["max_m"] == pytest.approx(0.4e-3, rel=1e-9)
    assert m["rms_pct"] == pytest.approx(100 * math.sqrt(0.125e-6) / np.abs(truth).max())
    assert m["max_pct"] == pytest.approx(100 * 0.4e-3 / np.abs(truth).max())
    assert m["rms_mm"] == pytest.approx(1e3 * math.sqrt(0.125e-6), rel=1e-9)  # the display
    assert m["max_mm"] == pytest.approx(0.4, rel=1e-9)


def test_rest_samples_are_not_ended_by_the_channels_noise():
    """The rest ends where the supply moves by 2 % + 20 mV: 8 mV of noise on a 1 V rest
    (five standard deviations inside that) never ends it; without the 20 mV (a mutation
    run's survivor) it would end within the first seconds."""
    t = np.arange(0.0, 20.0, 0.05)
    v = np.where(t < 8.0, 1.0, 6.0) + np.random.default_rng(5).normal(0.0, 0.008, t.size)
    assert rest_samples(t, v, 10.0) == int(round(8.0 / 0.05)) - 1


def test_the_brinson_actuator_steps_by_newton_on_an_ordinary_run():
    """The Brinson actuator's Newton step converges on a heating and cooling at the study's
    supply levels, so the nested bisections stay a fallback (a Newton broken by a wrong
    update would still give the bisections' states: the result alone cannot tell)."""
    from smasense.estimators.brinson import (
        BS_T,
        BS_X,
        NBS,
        BrinsonEKF,
        brinson_solve_nested,
        brinson_step,
        simulate_brinson,
    )
    from smasense.systems import coupled as C

    model = FilterModel.from_rig(run_scenario(case_scenario("PH-L-natural")).rig)
    est = BrinsonEKF(model)
    est.reset()
    volts = np.r_[np.full(100, 1.0), np.full(200, 6.0), np.full(200, 1.0)]
    states = simulate_brinson(est.b, model.q, est.s, volts, model.dt, C.INPUT_TOTAL)
    out = np.empty(NBS)
    newton = [brinson_step(est.b, model.q, states[k], float(v), C.INPUT_TOTAL,
                           model.dt, out) == 0 for k, v in enumerate(volts)]
    assert np.mean(newton) > 0.95
    # the fallback, on the same steps, lands where Newton does (it is not only a way out)
    nested = np.empty(NBS)
    for k in range(0, len(volts), 25):
        ok = brinson_step(est.b, model.q, states[k], float(volts[k]), C.INPUT_TOTAL,
                          model.dt, out) == 0
        assert brinson_solve_nested(est.b, model.q, states[k], float(volts[k]),
                                    C.INPUT_TOTAL, model.dt, nested) == 0
        if ok:
            assert nested[BS_T] == pytest.approx(out[BS_T], abs=1e-6)
            assert nested[BS_X] == pytest.approx(out[BS_X], abs=1e-9)


def test_a_particle_whose_step_fails_is_counted_and_dropped():
    """Three particles put at an impossible temperature (NaN, below 0 K) cannot be stepped:
    the filter counts exactly three failed steps in its description, weighs them out and
    goes on with finite estimates (a failure count that nothing read was a mutation run's
    survivor)."""
    from dataclasses import replace

    from smasense.material import kernels as K

    run = run_scenario(replace(case_scenario("PH-L-natural"), duration_s=12.0))
    v, r = run.frame.v_sma_V.to_numpy(), run.frame.r_sma_ohm.to_numpy()
    for bad in (np.nan, -10.0):
        est = make_estimator("pf-h", FilterModel.from_rig(run.rig), particles=50, seed=1,
                             threads=1)
        est.reset()
        for k in range(len(v)):
            if k == 150:
                est.states[:3, K.S_T] = bad
            e = est.update(float(v[k]), float(r[k]), 0.02**2)
            assert math.isfinite(e.output)
        assert est.failed_particle_steps == 3
        assert est.describe()["failed_particle_steps"] == 3


def test_a_model_file_for_an_estimator_that_takes_none_is_refused():
    """``model_file`` (or a trained network) given to a filter: one error naming the
    estimators that do take one, whichever of the two is given."""
    from smasense.errors import InputError

    model = FilterModel.from_rig(run_scenario(case_scenario("PH-L-natural")).rig)
    for kw in ({"model_file": "net.pt"}, {"trained": object()}):
        with pytest.raises(InputError, match="takes no model file.*lstm"):
            make_estimator("ekf", model, **kw)
