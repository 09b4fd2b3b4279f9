"""The baselines (docs/baselines.md): the Brinson-type model and its EKF (D25), and the
empirical resistance-to-position map (D26).

The Brinson kinetics are checked against the closed forms of the published cosine laws
(Brinson 1993; Bekker and Brinson 1997), not against this module's own constants: the
transformation lines of the phase diagram, the cosine law at mid-zone, the temperature-
induced martensite of a zero-stress cool-down, the dead zones, continuity where a
transformation starts inside its zone, ξ_S + ξ_T in [0, 1] on random paths. The map must
recover a known polynomial exactly and track the branch of a hysteretic one.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smasense.errors import InputError
from smasense.estimators import FilterModel, errors_against_truth, make_estimator
from smasense.estimators import brinson as B
from smasense.estimators.polymap import (
    COOLING,
    HEATING,
    BranchTracker,
    PolyMap,
    fit_map,
    noise_of,
    smooth,
)
from smasense.experiments import RunData, case_scenario, run_scenario
from smasense.material import kernels as K
from smasense.parameters import load_preset
from smasense.systems import coupled as C

from .conftest import assert_band_adds_the_gap

# Table 3.2 (the study's [84] wire): M_f 293, M_s 300, A_s 312, A_f 319 K, C_M 10, C_A 12 MPa/K
PRESET = load_preset("wire-table3.2")
M_F, M_S, A_S, A_F = 293.0, 300.0, 312.0, 319.0
C_M, C_A = 10e6, 12e6
SIG_S, SIG_F = 100e6, 170e6  # Brinson (1993), NiTi
BC = B.brinson_constants(PRESET)


def state(temp, sigma, xs, xt):
    s = np.zeros(B.NBS)
    s[B.BS_T], s[B.BS_SIG], s[B.BS_XS], s[B.BS_XT] = temp, sigma, xs, xt
    return s


def walk(points, s, steps=400):
    """Drive the kinetics along straight segments of (T, σ) in small steps."""
    out = np.empty(B.NBS)
    for temp, sigma in points:
        t0, s0 = s[B.BS_T], s[B.BS_SIG]
        for a in np.linspace(0, 1, steps + 1)[1:]:
            B.kinetics(BC, s, s0 + a * (sigma - s0), t0 + a * (temp - t0), out)
            s = out.copy()
    return s


def test_table_3_2_is_the_preset_under_test():
    assert (PRESET["M_f_K"], PRESET["M_s_K"], PRESET["A_s_K"], PRESET["A_f_K"]) == (
        M_F, M_S, A_S, A_F)
    assert (PRESET["C_M_Pa_per_K"], PRESET["C_A_Pa_per_K"]) == (C_M, C_A)


# -- the phase diagram ----------------------------------------------------------------------
@pytest.mark.parametrize("sigma", [0.0, 60e6, 150e6])
def test_reverse_transformation_between_the_shifted_austenite_lines(sigma):
    """Heating martensite at constant σ: ξ starts to fall at A_s + σ/C_A, is half-way at
    the zone's middle and zero at A_f + σ/C_A (Brinson's ξ0/2 (cos(a_A (T - A_s -
    σ/C_A)) + 1))."""
    start, finish = A_S + sigma / C_A, A_F + sigma / C_A
    s = state(280.0, sigma, 0.6, 0.4)
    below = walk([(start - 0.01, sigma)], s)
    assert below[B.BS_XS] + below[B.BS_XT] == pytest.approx(1.0)
    for frac in (0.25, 0.5, 0.8):
        temp = start + frac * (finish - start)
        got = walk([(temp, sigma)], s)
        expected = 0.5 * (math.cos(math.pi * frac) + 1.0)
        assert got[B.BS_XS] + got[B.BS_XT] == pytest.approx(expected, abs=1e-9)
        assert got[B.BS_XS] / got[B.BS_XT] == pytest.approx(0.6 / 0.4)  # in proportion
    done = walk([(finish + 0.01, sigma)], s)
    assert done[B.BS_XS] + done[B.BS_XT] == 0.0


@pytest.mark.parametrize("temp", [285.0, 310.0, 330.0])
def test_detwinning_and_stress_induced_martensite_lines(temp):
    """Loading at constant T: ξ_S starts at σ_s^cr + C_M⟨T - M_s⟩ and reaches 1 at
    σ_f^cr + C_M⟨T - M_s⟩, with (1 - cos)/2 between (Brinson's cosine law from ξ_S0 = 0,
    from austenite above M_s and from twinned martensite below)."""
    shift = C_M * max(temp - M_S, 0.0)
    xt0 = 1.0 if temp < M_S else 0.0
    s = state(temp, 0.0, 0.0, xt0)
    assert walk([(temp, SIG_S + shift - 1e3)], s)[B.BS_XS] == 0.0
    for frac in (0.3, 0.5):
        got = walk([(temp, SIG_S + shift + frac * (SIG_F - SIG_S))], s)
        expected = 0.5 * (1.0 - math.cos(math.pi * frac))
        assert got[B.BS_XS] == pytest.approx(expected, abs=1e-9)
        # Brinson: ξ_T = ξ_T0 - ξ_T0 (ξ_S - ξ_S0) / (1 - ξ_S0)
        assert got[B.BS_XT] == pytest.approx(xt0 * (1.0 - expected), abs=1e-9)
    assert walk([(temp, SIG_F + shift + 1e3)], s)[B.BS_XS] == 1.0


def test_cooling_at_zero_stress_gives_twinned_martensite():
    """Austenite cooled at σ = 0: ξ_T from 0 at M_s to 1 at M_f by (1 - cos)/2, no
    detwinned martensite, and no strain from the transformation."""
    s = state(330.0, 0.0, 0.0, 0.0)
    for temp, expected in ((M_S + 0.01, 0.0), (0.5 * (M_S + M_F), 0.5),
                           (M_S - 0.25 * (M_S - M_F), 0.5 * (1 - math.cos(math.pi / 4))),
                           (M_F - 1.0, 1.0)):
        got = walk([(temp, 0.0)], s)
        assert got[B.BS_XT] == pytest.approx(expected, abs=1e-9)
        assert got[B.BS_XS] == 0.0
        assert B.strain_of(BC, got) == pytest.approx(PRESET["alpha_A_per_K"]
                                                     * (temp - PRESET["T0_K"]))


def test_dead_zones_leave_xi():
    """Unloading inside the detwinning zone, heating below A_s and cooling above M_s
    change nothing."""
    s = walk([(285.0, 0.5 * (SIG_S + SIG_F))], state(285.0, 0.0, 0.0, 1.0))
    for path in ([(285.0, 20e6)], [(A_S - 1.0, 20e6)], [(M_S + 5.0, 20e6)]):
        got = walk(path, s.copy())
        assert (got[B.BS_XS], got[B.BS_XT]) == (s[B.BS_XS], s[B.BS_XT])


def test_one_step_or_many_along_a_monotone_path():
    """The incremental law telescopes: one step across a zone equals many small ones."""
    s = state(330.0, 50e6, 0.7, 0.2)
    one = np.empty(B.NBS)
    B.kinetics(BC, s, 80e6, 335.0, one)
    many = walk([(335.0, 80e6)], s, steps=1000)
    assert one[B.BS_XS] + one[B.BS_XT] == pytest.approx(many[B.BS_XS] + many[B.BS_XT],
                                                         abs=1e-12)


def test_a_transformation_resumed_inside_its_zone_is_continuous():
    """Heat half-way through the reverse zone, cool a little (dead zone), heat again:
    ξ does not jump where the transformation starts again."""
    s = walk([(A_S + 0.5 * (A_F - A_S), 0.0), (A_S + 0.3 * (A_F - A_S), 0.0)],
             state(280.0, 0.0, 1.0, 0.0))
    xi_before = s[B.BS_XS] + s[B.BS_XT]
    out = np.empty(B.NBS)
    B.kinetics(BC, s, 0.0, s[B.BS_T] + 1e-6, out)
    assert abs(out[B.BS_XS] + out[B.BS_XT] - xi_before) < 1e-5


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(270.0, 360.0), st.floats(0.0, 400e6)), min_size=1,
                max_size=12),
       st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_volume_fractions_stay_in_the_unit_interval(path, xs, xt):
    s = state(300.0, 100e6, xs * 0.999, (1.0 - xs) * xt)
    out = np.empty(B.NBS)
    for temp, sigma in path:
        B.kinetics(BC, s, sigma, temp, out)
        assert 0.0 <= out[B.BS_XS] <= 1.0
        assert 0.0 <= out[B.BS_XT]
        assert out[B.BS_XS] + out[B.BS_XT] <= 1.0 + 1e-12
        s = out.copy()


def test_critical_stresses_are_ordered():
    with pytest.raises(Exception, match="sigma_cr_start_Pa < sigma_cr_finish_Pa"):
        B.brinson_constants(PRESET, 200e6, 100e6)


# -- the actuator and its EKF --------------------------------------------------------------------
@pytest.fixture(scope="module")
def heating_run():
    return run_scenario(replace(case_scenario("PH-L-natural"), duration_s=80.0))


A_F_43 = 351.0  # A_f of Table 4.3, the preset of the case runs


def test_brinson_actuator_reaches_the_steady_heat_balance(heating_run):
    """At a constant voltage the wire settles where Joule heat equals convection:
    V²/R = h(T) A (T - T_a), the same balance as every system (a known answer)."""
    model = FilterModel.from_rig(heating_run.rig)
    q = model.q
    b = B.brinson_constants(model.actuator.preset)
    s0 = B.initial_brinson_state(b, q, float(model.initial_state[K.S_T]),
                                 float(model.initial_state[K.S_SIG]))
    states = B.simulate_brinson(b, q, s0, np.full(1200, 18.0), 0.05, C.INPUT_WIRE)
    end = states[-1]
    temp = end[B.BS_T]
    h = q[C.Q_H0] + q[C.Q_H1] * (temp - q[C.Q_HOFF]) ** 2
    joule = 18.0**2 / end[B.BS_R]
    assert joule == pytest.approx(h * q[C.Q_ASURF] * (temp - q[C.Q_TA]), rel=1e-4)
    assert temp - end[B.BS_SIG] / C_A > A_F_43  # 18 V across the wire: past A_f ...
    assert end[B.BS_XS] + end[B.BS_XT] == 0.0  # ... and fully austenite
    # the spring's equilibrium holds: its stress is the wire's
    assert C.kinematics(q, end[B.BS_X], 0.0, 0.0, 0.0, 0.0)[2] == pytest.approx(
        end[B.BS_SIG], rel=1e-6)


def test_brinson_ekf_tracks_its_own_model(heating_run):
    """The filter on a truth of its own model (the Brinson actuator, noisy R): the
    displacement within 1 % of its stroke -- the EKF works; what it loses on smasense's
    truth is the model's form."""
    model = FilterModel.from_rig(heating_run.rig)
    b = B.brinson_constants(model.actuator.preset)
    q = model.q
    s0 = B.initial_brinson_state(b, q, float(model.initial_state[K.S_T]),
                                 float(model.initial_state[K.S_SIG]))
    f = heating_run.frame
    volts = f.v_sma_V.to_numpy()[1:]
    truth = B.simulate_brinson(b, q, s0, volts, model.dt, C.INPUT_WIRE)
    rng = np.random.default_rng(5)
    r_meas = truth[1:, B.BS_R] + rng.normal(0.0, 0.02, len(volts))
    est = make_estimator("brinson-ekf", model)
    got = [est.update(v, r, 0.02**2 + est.model_noise_ohm**2).output
           for v, r in zip(volts, r_meas, strict=True)]
    err = np.array(got) - truth[1:, B.BS_X]
    span = np.max(np.abs(truth[:, B.BS_X]))
    assert span > 5e-3
    assert np.sqrt(np.mean(err**2)) / span < 0.01  # 0.13 % at this seed


def test_the_brinson_ekfs_band_covers_its_open_loop(heating_run):
    """D61: the Brinson-type EKF's open loop is its actuator on the voltage alone (the
    simulator's states, bit for bit), and its reported variance of δ, T and σ adds κ times
    the squared gap to it, exactly; the estimate itself is untouched."""
    model = FilterModel.from_rig(heating_run.rig)
    b = B.brinson_constants(model.actuator.preset)
    s0 = B.initial_brinson_state(b, model.q, float(model.initial_state[K.S_T]),
                                 float(model.initial_state[K.S_SIG]))
    f = heating_run.frame
    volts, r_meas = f.v_sma_V.to_numpy()[1:600], f.r_sma_ohm.to_numpy()[1:600]
    alone = B.simulate_brinson(b, model.q, s0, volts, model.dt, C.INPUT_WIRE)
    plain = make_estimator("brinson-ekf", model, open_loop_gap_weight=0.0)
    wide = make_estimator("brinson-ekf", model)
    kappa = wide.describe()["open_loop_gap_weight"]
    assert kappa == B.BRINSON_OPEN_LOOP_GAP_WEIGHT > 0.0
    var = 0.02**2 + plain.model_noise_ohm**2
    gaps = []
    for k, (v, r) in enumerate(zip(volts, r_meas, strict=True)):
        a, e = plain.update(v, r, var), wide.update(v, r, var)
        assert np.array_equal(wide.open_loop, alone[k + 1])
        ref = np.zeros(max(C.W_X, K.S_T, K.S_SIG) + 1)
        ref[C.W_X], ref[K.S_T], ref[K.S_SIG] = (wide.open_loop[B.BS_X], wide.open_loop[B.BS_T],
                                                 wide.open_loop[B.BS_SIG])
        gaps.append(assert_band_adds_the_gap(a, e, ref, kappa))
    # R pulls the filter millimetres from its own model on smasense's truth (4.9 mm measured)
    assert max(gaps) > 1e-3 and plain.open_loop is None
    with pytest.raises(InputError, match="open_loop_gap_weight"):
        make_estimator("brinson-ekf", model, open_loop_gap_weight=-1.0)


def test_a_jacobian_point_the_brinson_model_cannot_step_is_taken_from_the_other_side():
    """D63: on W02/PC-L-VIII-low of tolerance (seed 123) the point 1 mK above the mean at
    t = 53.7 s is one the Brinson actuator cannot step (the run used to stop there); the
    filter takes that column of its Jacobian as a backward difference and goes on."""
    full = run_scenario(case_scenario("W02/PC-L-VIII-low", population_seed=123))
    run = RunData(full.frame.iloc[:1120].reset_index(drop=True), full.meta)  # 56 s
    result = make_estimator("brinson-ekf", FilterModel.from_rig(run.rig)).run(run)
    assert result.meta["backward_differences"] >= 1
    assert len(result.frame) == 1120 and np.isfinite(result.frame.delta_m).all()


def test_brinson_ekf_refuses_the_manipulator():
    run = run_scenario(replace(case_scenario("PH-NL-natural"), duration_s=2.0))
    with pytest.raises(Exception, match="V-wire"):
        make_estimator("brinson-ekf", FilterModel.from_rig(run.rig))


# -- the empirical map ----------------------------------------------------------------------------
def synthetic_run(delta, r, v=None, dt=0.05):
    n = len(r)
    v = np.full(n, 2.0) if v is None else v
    frame = pd.DataFrame({"time_s": np.arange(n) * dt, "v_sma_V": v, "r_sma_ohm": r,
                          "measured_delta_m": delta})
    return RunData(frame, {"rig": {"system": "v-wire"}})


def test_map_recovers_a_known_cubic():
    rng = np.random.default_rng(0)
    r = rng.uniform(46.0, 51.0, 800)
    x = (r - 48.5) / 2.5
    delta = 4e-3 - 3e-3 * x + 0.5e-3 * x**2 + 0.2e-3 * x**3
    pmap, table = fit_map(synthetic_run(delta, r), degree=3, smoothing_s=0.0)
    np.testing.assert_allclose(pmap.evaluate(r), delta, atol=1e-12)
    assert pmap.residual_rms["all"] < 1e-12
    assert np.abs(table.residual_m).max() < 1e-12


def test_power_map_recovers_a_known_bivariate_polynomial():
    rng = np.random.default_rng(1)
    r = rng.uniform(46.0, 51.0, 900)
    v = rng.uniform(0.5, 8.0, 900)
    p = v**2 / r
    delta = 2e-3 + 1e-4 * (r - 48.0) * p - 3e-5 * p**2
    pmap, _ = fit_map(synthetic_run(delta, r, v), degree=2, variant="power", smoothing_s=0.0)
    np.testing.assert_allclose(pmap.evaluate(r, p), delta, atol=1e-11)


def test_hysteretic_branches_follow_the_direction_of_r():
    """Triangles of R with noise: heating (R falling) and cooling (R rising) are told
    apart once R comes back by the band, and the noise at rest does not chatter."""
    tracker = BranchTracker(band_ohm=0.1)
    assert tracker(50.0) == COOLING
    got = [tracker(r) for r in np.linspace(50.0, 47.0, 50)]
    assert got[-1] == HEATING and got.count(COOLING) <= 2
    assert tracker(47.05) == HEATING  # inside the band
    assert tracker(47.2) == COOLING
    rng = np.random.default_rng(2)
    rest = [tracker(47.2 + e) for e in rng.normal(0.0, 0.01, 200)]
    assert set(rest) == {COOLING}


def test_hysteretic_map_recovers_two_branches():
    r = np.concatenate([np.linspace(51.0, 46.0, 300), np.linspace(46.0, 51.0, 300)] * 2)
    heating = np.r_[np.ones(300), np.zeros(300)] > 0
    heating = np.r_[heating, heating]
    x = (r - 48.5) / 2.5
    # a loop that closes at both ends, as a hysteresis loop does
    delta = 5e-3 - 4e-3 * x + np.where(heating, 0.0, -1.5e-3 * (1 - x**2))
    pmap, table = fit_map(synthetic_run(delta, r), degree=2, variant="hysteretic",
                          smoothing_s=0.0, switch_band_ohm=0.05)
    wrong = (table.branch == "heating").to_numpy() != heating
    # only the samples inside the band after each of the 4 turns (0.05 Ω at 0.0167 Ω per
    # sample: 3 each) are on the other branch
    assert wrong.sum() <= 4 * 3
    ok = ~wrong
    np.testing.assert_allclose(table["fitted_delta_m"].to_numpy()[ok], delta[ok],
                               atol=1e-4)


def test_hysteretic_map_normalises_by_the_half_range_and_switches_at_two_percent_of_it():
    """D26: r is normalised by the calibration run's mean and half-range, and the branch's
    default band is 2 % of the run's R span (R without noise, in steps of 1.7 mohm: six times
    its sample-to-sample noise is below that)."""
    r = np.concatenate([np.linspace(51.0, 46.0, 3000), np.linspace(46.0, 51.0, 3000)] * 2)
    delta = 5e-3 - 1e-3 * (r - 48.5)
    pmap, _ = fit_map(synthetic_run(delta, r), degree=2, variant="hysteretic",
                      smoothing_s=0.0)
    assert pmap.r_scale_ohm == pytest.approx(2.5, rel=1e-12)
    assert pmap.r_center_ohm == pytest.approx(48.5, rel=1e-12)
    assert pmap.switch_band_ohm == pytest.approx(0.02 * 5.0, rel=1e-9)


def test_smoothing_is_the_first_order_low_pass():
    x = np.r_[np.zeros(5), np.ones(200)]
    y = smooth(x, 0.05, 0.5)
    a = 0.05 / 0.55
    assert y[5] == pytest.approx(a)
    assert y[5 + 11] == pytest.approx(1 - (1 - a) ** 12)


def test_power_map_online_is_the_map_of_the_low_passed_resistance_and_power():
    """The power variant online: the map at R and P = V²/R, each through the first-order
    low-pass (its closed form: the test above), not at the raw samples."""
    rng = np.random.default_rng(4)
    n = 600
    r = 48.0 + 2.0 * np.sin(np.arange(n) / 40.0) + rng.normal(0.0, 0.05, n)
    v = 4.0 + 3.0 * np.cos(np.arange(n) / 25.0)
    p = v**2 / r
    delta = 2e-3 + 1e-4 * (r - 48.0) * p - 3e-5 * p**2
    pmap, _ = fit_map(synthetic_run(delta, r, v), degree=2, variant="power", smoothing_s=0.5)
    est = make_estimator("poly-map", None, trained=pmap)
    online = [est.step(vi, ri, time_s=0.05 * k).output
              for k, (vi, ri) in enumerate(zip(v, r, strict=True))]
    expect = pmap.evaluate(smooth(r, 0.05, 0.5), smooth(p, 0.05, 0.5))
    np.testing.assert_allclose(online, expect, rtol=1e-12, atol=1e-15)
    # without time stamps the samples are 0.05 s apart (the model's period; no model: 20 Hz)
    untimed = make_estimator("poly-map", None, trained=pmap)
    np.testing.assert_allclose([untimed.step(vi, ri).output for vi, ri in zip(v, r, strict=True)],
                               expect, rtol=1e-12, atol=1e-15)


def test_map_file_round_trip_and_online_equals_batch(tmp_path, heating_run):
    pmap, _ = fit_map(heating_run, variant="hysteretic")
    path = pmap.save(tmp_path / "map.toml")
    loaded = PolyMap.load(path, system="L")
    assert loaded.coefficients.keys() == pmap.coefficients.keys()
    for k in pmap.coefficients:
        np.testing.assert_array_equal(loaded.coefficients[k], pmap.coefficients[k])
    model = FilterModel.from_rig(heating_run.rig)
    batch = make_estimator("poly-map", model, model_file=path).run(heating_run).frame
    est = make_estimator("poly-map", model, trained=loaded)
    f = heating_run.frame
    online = [est.step(v, r, time_s=t).output for t, v, r in
              zip(f.time_s, f.v_sma_V, f.r_sma_ohm, strict=True)]
    np.testing.assert_array_equal(online, batch.delta_m.to_numpy())
    m = errors_against_truth(make_estimator("poly-map", model, trained=loaded)
                             .run(heating_run), heating_run)
    assert m["rms_pct"] < 20.0  # fitted on this run: the map's own residual, a few %


def test_map_file_is_checked(tmp_path, heating_run):
    pmap, _ = fit_map(heating_run, degree=2)
    text = pmap.save(tmp_path / "ok.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("degree = 2", "degree = 3"))
    with pytest.raises(InputError, match="coefficients.all: must be 4 finite numbers"):
        PolyMap.load(bad)
    with pytest.raises(InputError, match="fitted on a v-wire run"):
        PolyMap.load(tmp_path / "ok.toml", system="manipulator")
    head, rest = text.split("[residual_rms]\n")
    for line in ("all = -1e-6", "all = true", "all = nan"):
        bad.write_text(head + "[residual_rms]\n" + line + "\n" + rest.split("\n", 1)[1])
        with pytest.raises(InputError, match=r"bad\.toml: residual_rms\.all: must be a "
                                             r"number >= 0$"):
            PolyMap.load(bad)
    bad.write_text(head + "[residual_rms]\nall = 0\n" + rest.split("\n", 1)[1])
    assert PolyMap.load(bad).residual_rms["all"] == 0.0  # an exact fit
    bad.write_text(text.replace("[coefficients]\n", "[coefficients]\nheating = [1.0, 2.0, 3.0]\n"))
    with pytest.raises(InputError, match=r"bad\.toml: coefficients\.heating: not a branch of a "
                                         r"static map; valid: all$"):
        PolyMap.load(bad)


def test_map_files_of_every_degree_round_trip(tmp_path):
    """A map of degree 1 (a line, what a datasheet gives) to 9 saves and loads; 0 and 10
    are refused by the fit."""
    r = np.linspace(46.0, 51.0, 400)
    delta = 4e-3 - 1e-3 * (r - 48.5)
    for degree in (1, 9):
        pmap, _ = fit_map(synthetic_run(delta, r), degree=degree, smoothing_s=0.0)
        loaded = PolyMap.load(pmap.save(tmp_path / f"d{degree}.toml"))
        assert loaded.degree == degree
        np.testing.assert_allclose(loaded.evaluate(r), delta, atol=1e-9)
    for degree in (0, 10):
        with pytest.raises(InputError, match="degree"):
            fit_map(synthetic_run(delta, r), degree=degree, smoothing_s=0.0)



def test_a_map_file_without_its_optional_keys_means_what_the_format_says(tmp_path):
    """The optional keys of a map file (module docstring): no ``switch_band_ohm`` is no band
    (the branch switches at the first sample back from an extreme), no ``p_center_W`` /
    ``p_scale_W`` is P itself (centre 0 W, scale 1 W)."""
    r = np.linspace(46.0, 51.0, 400)
    pmap, _ = fit_map(synthetic_run(4e-3 - 1e-3 * (r - 48.5), r), degree=2, smoothing_s=0.0)
    text = pmap.save(tmp_path / "full.toml").read_text()
    kept = [line for line in text.splitlines()
            if not line.startswith(("switch_band_ohm", "p_center_W", "p_scale_W"))]
    assert len(kept) == len(text.splitlines()) - 3
    bare = tmp_path / "bare.toml"
    bare.write_text("\n".join(kept) + "\n")
    loaded = PolyMap.load(bare)
    assert (loaded.switch_band_ohm, loaded.p_center_W, loaded.p_scale_W) == (0.0, 0.0, 1.0)


def test_a_map_fits_a_small_stroke_and_refuses_a_flat_resistance():
    """A thin wire's resistance may move by well under an ohm over its stroke: the map
    fits it (normalised by its own half-range); a resistance that does not move at all is
    refused with the field named."""
    r = np.linspace(48.0, 48.6, 400)  # half-range 0.3 ohm
    delta = 1e-3 - 2e-3 * (r - 48.3)
    pmap, _ = fit_map(synthetic_run(delta, r), degree=2, smoothing_s=0.0)
    assert pmap.r_scale_ohm == pytest.approx(0.3, rel=1e-9)
    np.testing.assert_allclose(pmap.evaluate(r), delta, atol=1e-9)
    with pytest.raises(InputError, match="r_sma_ohm: the resistance does not change"):
        fit_map(synthetic_run(delta, np.full(400, 48.0)), degree=2, smoothing_s=0.0)

def test_map_refuses_bad_options_and_a_sensor_with_a_hole():
    r = np.linspace(46.0, 51.0, 400)
    run = synthetic_run(4e-3 - 1e-3 * (r - 48.5), r)
    with pytest.raises(InputError, match=r"^variant: wavy: unknown map variant; valid: "
                                         r"static, power, hysteretic$"):
        fit_map(run, variant="wavy")
    for bad in (-0.1, math.nan):
        with pytest.raises(InputError, match=r"^smoothing_s: .*: must be >= 0$"):
            fit_map(run, smoothing_s=bad)
    holed = run.frame.copy()
    holed.loc[7, "measured_delta_m"] = np.nan
    with pytest.raises(InputError, match=r"^run: measured_delta_m: NaN or non-numeric value "
                                         r"at data row 8$"):  # (D60: counted from 1)
        fit_map(RunData(holed, run.meta))


def test_a_map_needs_five_samples_a_term_on_each_branch():
    """Degree 9: ten terms, fifty samples; 49 are refused with the count, 50 fit."""
    for n, ok in ((49, False), (50, True)):
        r = np.linspace(46.0, 51.0, n)
        run = synthetic_run(4e-3 - 1e-3 * (r - 48.5), r)
        if ok:
            fit_map(run, degree=9, smoothing_s=0.0)
        else:
            with pytest.raises(InputError, match=r"^run: measured_delta_m: 49 samples on the "
                                                 r"all branch, a degree-9 static map needs "
                                                 r"at least 50$"):
                fit_map(run, degree=9, smoothing_s=0.0)


def test_noise_of_a_signal_is_its_white_noise_not_its_slope():
    """White noise of std 0.01 on a steep ramp: the MAD of the differences over √2 gives
    0.01 (the ramp's constant step drops out); one sample has no noise to measure."""
    rng = np.random.default_rng(5)
    x = np.linspace(0.0, 50.0, 20000) + rng.normal(0.0, 0.01, 20000)
    assert noise_of(x) == pytest.approx(0.01, rel=0.03)
    assert noise_of(np.linspace(0.0, 50.0, 100)) == pytest.approx(0.0, abs=1e-12)
    assert noise_of(np.array([3.0])) == 0.0


def test_an_unsmoothed_map_online_is_the_map_of_each_raw_sample():
    rng = np.random.default_rng(6)
    r = 48.5 + 2.5 * np.sin(np.arange(300) / 20.0) + rng.normal(0.0, 0.05, 300)
    pmap, _ = fit_map(synthetic_run(4e-3 - 1e-3 * (r - 48.5), r), degree=2, smoothing_s=0.0)
    est = make_estimator("poly-map", None, trained=pmap)
    online = [est.step(2.0, ri).output for ri in r]
    np.testing.assert_allclose(online, pmap.evaluate(r), rtol=1e-12, atol=1e-15)


def test_a_map_is_refused_on_a_run_of_another_system():
    r = np.linspace(46.0, 51.0, 400)
    pmap, _ = fit_map(synthetic_run(4e-3 - 1e-3 * (r - 48.5), r), degree=2)
    arm = run_scenario(replace(case_scenario("PH-NL-natural"), duration_s=1.0))
    with pytest.raises(InputError, match=r"^model: the map was fitted on a v-wire run, the "
                                         r"run is a manipulator run$"):
        make_estimator("poly-map", FilterModel.from_rig(arm.rig), trained=pmap)


def test_map_needs_the_sensor():
    run = synthetic_run(np.zeros(100), np.linspace(46, 51, 100))
    run = RunData(run.frame.drop(columns=["measured_delta_m"]), run.meta)
    with pytest.raises(InputError, match="measured_delta_m"):
        fit_map(run)


@pytest.mark.parametrize("temp, sigma, xt", [(290.0, 800e6, 0.0), (320.0, 1e6, 0.3),
                                             (350.0, 400e6, 0.3)])
def test_brinson_rebuild_out_of_the_materials_reach_balances_wire_and_spring(
        heating_run, temp, sigma, xt):
    """A (T, σ) whose strain the material cannot reach (ξ_S clipped at 0 or 1 - ξ_T): the
    rebuilt state is where the clipped wire and the spring agree -- the material's stress
    at the rebuilt strain equals the spring's at the rebuilt δ, and both differ from the σ
    asked for (D16, D25)."""
    model = FilterModel.from_rig(heating_run.rig)
    q, b = model.q, B.brinson_constants(model.actuator.preset)
    s_ref = B.initial_brinson_state(b, q, float(model.initial_state[K.S_T]),
                                    float(model.initial_state[K.S_SIG]))
    s_ref[B.BS_XT], s_ref[B.BS_XS] = xt, 1.0 - xt
    out = B.rebuild(b, q, s_ref, temp, sigma, np.zeros(B.NBS))
    xs = out[B.BS_XS]
    assert xs in (0.0, 1.0 - xt)  # clipped
    modulus = b[B.B_EA] + (xs + xt) * (b[B.B_EM] - b[B.B_EA])
    material = modulus * (out[B.BS_EPS] - b[B.B_ALPHA] * (temp - b[B.B_T0])
                          - b[B.B_EL] * xs)
    eps, _, spring, _ = C.kinematics(q, out[B.BS_X], 0.0, 0.0, 0.0, 0.0)
    assert out[B.BS_EPS] == pytest.approx(eps, rel=1e-12)
    assert material == pytest.approx(spring, rel=1e-9)
    assert out[B.BS_SIG] == pytest.approx(spring, rel=1e-9)
    assert abs(out[B.BS_SIG] - sigma) > 10e6


@pytest.mark.parametrize("name", ["ekf", "ekf-h", "ukf", "ukf-h", "brinson-ekf"])
def test_gaussian_log_likelihood_is_the_normal_density_of_the_innovation(heating_run, name):
    """With a measurement variance of 1e8 Ω² the innovation's variance is that (the
    state's share is below 1e-3 Ω²) and an innovation of an ohm or two is nothing beside
    it: each Gaussian filter's log-likelihood of the sample is then log N(0; 0, 1e8) =
    -(log 1e8 + log 2π) / 2, to 1e-6."""
    model = FilterModel.from_rig(heating_run.rig)
    est = make_estimator(name, model)
    f = heating_run.frame
    e = est.update(float(f.v_sma_V[1]), float(f.r_sma_ohm[1]), 1e8)
    assert e.loglik == pytest.approx(-0.5 * (math.log(1e8) + math.log(2 * math.pi)), abs=1e-6)


def test_the_open_loop_never_reads_the_resistance(heating_run):
    """D46: the open loop is the filters' model driven by V_SMA, R read only at rest to
    calibrate the resistivity, as every filter does. The same run with R 10 % higher and
    noisy after the rest (the first ``calibration_max_s``) gives the same estimate to 1e-9
    of δ_max, where the EKF, which reads R, moves by far more; the open loop's band is the
    model's propagated spread, so it widens as the run goes on."""
    run = RunData(heating_run.frame.iloc[:1200].copy(), heating_run.meta)
    other = run.frame.copy()
    rng = np.random.default_rng(4)
    late = other.time_s > make_estimator("ekf", FilterModel.from_rig(run.rig)).calibration_max_s
    other.loc[late, "r_sma_ohm"] = (1.1 * other.r_sma_ohm[late]
                                    + 0.3 * rng.standard_normal(int(late.sum())))
    model = FilterModel.from_rig(run.rig)
    scale = np.abs(run.frame.true_delta_m).max()
    moved = {}
    for name in ("open-loop", "ekf"):
        a = make_estimator(name, model).run(run).frame
        b = make_estimator(name, model).run(RunData(other, run.meta)).frame
        moved[name] = float(np.abs(a.delta_m - b.delta_m).max() / scale)
        if name == "open-loop":
            assert a.delta_m_std.iloc[-1] > a.delta_m_std.iloc[len(a) // 4]
    assert moved["open-loop"] < 1e-9
    assert moved["ekf"] > 1e-7
