"""The rotary manipulator (Ch. 5): Newmark's order, static equilibrium, energy, the
non-proportional stress peak, the virtual rig's channels and the estimators on it."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from smasense.cli import main
from smasense.estimators import FilterModel, errors_against_truth, make_estimator
from smasense.experiments import case_scenario, protocols, read_run, run_scenario, simulate_truth
from smasense.experiments.cases import NP_CASE
from smasense.material import kernels as K
from smasense.parameters import load_preset
from smasense.systems import coupled as C
from smasense.systems.manipulator import Manipulator

from .conftest import assert_rms_within_bands


@pytest.fixture(scope="module")
def manipulator():
    return Manipulator.from_preset("manipulator-table5.3")


def _kicked(m: Manipulator, v0: float = 0.3) -> np.ndarray:
    """The rest state with an angular velocity v0 (and the acceleration the damping gives)."""
    s0 = np.array(m.initial_state)
    s0[C.W_VEL] = v0
    s0[C.W_ACC] = -m.q[C.Q_DYN_DAMPING] * v0 / m.q[C.Q_DYN_INERTIA]
    return s0


def _free_motion(m: Manipulator, dt: float, duration: float, v0: float = 0.3) -> np.ndarray:
    """No voltage: the wire stays at ambient temperature in elastic martensite, so the link
    oscillates on a smooth (cos θ, linear elastic) problem."""
    n = int(round(duration / dt))
    return m.simulate(np.zeros(n), dt, mode=C.INPUT_WIRE, initial_state=_kicked(m, v0))


def test_initial_state_holds_the_link(manipulator):
    """At rest the spring is neutral, so the wire alone carries the weight (Eq. 5.10)."""
    q = manipulator.q
    s = manipulator.initial_state
    sigma = q[C.Q_DYN_LOAD_COS] * math.cos(q[C.Q_DYN_X0]) / (q[C.Q_AREA] * q[C.Q_DYN_ARM])
    assert s[K.S_SIG] == pytest.approx(sigma, rel=1e-12)
    assert s[K.S_SIG] == pytest.approx(356.4e6, rel=1e-3)  # Table 5.3 at -37°
    assert s[K.S_XI] == 1.0 and s[C.W_THETA] == pytest.approx(math.radians(-37.0))
    # R = ρ_M L0 (1 + ε0) / A, Eq. (5.11)
    r = q[C.Q_RM0] * 0.728 * (1 + q[C.Q_DYN_EPS0]) / q[C.Q_AREA]  # L0 of Table 5.3
    assert s[C.W_R] == pytest.approx(r, rel=1e-12)


def test_kinematics_follow_eq_5_8(manipulator):
    """ε = ε0 - 2 R_p (θ - θ0) / L0: a rising link shortens the wire (the printed 5.9 has
    the sign reversed)."""
    q = manipulator.q
    th = q[C.Q_DYN_X0] + 0.2
    eps, deps, _, _ = C.kinematics(q, th, 0.0, 0.0, 0.0, 0.0)
    assert eps == pytest.approx(q[C.Q_DYN_EPS0] - 2 * 0.0125 * 0.2 / 0.728, rel=1e-12)
    assert deps < 0


def test_newmark_converges_at_second_order(manipulator):
    """Fit the slope of log(error) against log(dt) on the free oscillation: Newmark's
    average-acceleration rule is second order (the heat balance plays no part here)."""
    ref = _free_motion(manipulator, 2e-5, 0.5)[-1, C.W_THETA]
    dts = np.array([0.01, 0.005, 0.0025, 0.00125])
    errors = [abs(_free_motion(manipulator, dt, 0.5)[-1, C.W_THETA] - ref) for dt in dts]
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert 1.8 < slope < 2.3, slope


def test_static_equilibrium_at_rest(manipulator):
    """20 s at the 1 V rest voltage: the link settles where spring, weight and wire balance,
    a few hundredths of a degree from θ0 (the wire warms by well under 1 K)."""
    st = manipulator.simulate(np.full(2000, 1.0), 0.01)
    end = st[-1]
    assert abs(end[C.W_VEL]) < 1e-6
    assert end[K.S_SIG] == pytest.approx(manipulator.static_stress(end[C.W_THETA]), abs=5.0)
    assert abs(math.degrees(end[C.W_THETA] - manipulator.q[C.Q_DYN_X0])) < 0.1
    assert end[K.S_XI] == 1.0


def test_mechanical_energy_is_conserved_without_damping():
    """Damping off: kinetic + spring + gravity energy + the wire's elastic energy (the work
    of σ A e) stays constant up to Newmark's O(dt²) error on the nonlinear cos θ term."""
    m = Manipulator.from_preset("manipulator-table5.3",
                                overrides={"damping_N_m_s_per_rad": 0.0})
    q = m.q
    drifts = []
    for dt in (0.004, 0.002):
        st = _free_motion(m, dt, 2.0)
        th, w, sig = st[:, C.W_THETA], st[:, C.W_VEL], st[:, K.S_SIG]
        ae = q[C.Q_AREA] * q[C.Q_DYN_ARM]
        wire = -ae * np.concatenate([[0.0], np.cumsum(0.5 * (sig[1:] + sig[:-1]) * np.diff(th))])
        energy = (0.5 * q[C.Q_DYN_INERTIA] * w**2 + 0.5 * q[C.Q_DYN_STIFFNESS]
                  * (th - q[C.Q_DYN_X0]) ** 2 + q[C.Q_DYN_LOAD_COS] * np.sin(th) + wire)
        kinetic = 0.5 * q[C.Q_DYN_INERTIA] * w.max() ** 2
        drifts.append((energy.max() - energy.min()) / kinetic)
        assert math.degrees(th.max() - th.min()) > 1.0  # it does oscillate
    assert drifts[0] < 1e-5
    assert drifts[1] < 0.35 * drifts[0]  # second order: a quarter when dt halves


def test_non_proportional_stress_peak_at_the_predicted_angle():
    """The static wire stress [K (θ - θ0) + m g L cos θ] / (A e) is largest at
    θ* = asin(K / (m g L)) = 15.2° (Table 5.3). Along the NP trajectory the simulated
    stress satisfies the equation of motion at every step, and its peak lies past θ* by
    the damping torque c θ̇ / (A e) of the moving link: the slower the heating ramp, the
    closer the peak to θ*."""
    sc = case_scenario("NP-natural")
    act = Manipulator.from_preset(sc.preset)
    predicted = math.degrees(act.peak_stress_angle)
    assert predicted == pytest.approx(15.2, abs=0.05)
    q = act.q
    offsets = []
    for ramp in (40.0, 200.0):
        pts = tuple(protocols.non_proportional(ramp_s=ramp))
        s = simulate_truth(replace(sc, truth_overrides=(), voltage_points=pts,
                                   voltage_protocol=None), act).states
        th, vel, acc = s[1:, C.W_THETA], s[1:, C.W_VEL], s[1:, C.W_ACC]
        torque = (q[C.Q_DYN_INERTIA] * acc + q[C.Q_DYN_DAMPING] * vel
                  + q[C.Q_DYN_STIFFNESS] * (th - q[C.Q_DYN_X0]) + q[C.Q_DYN_LOAD_COS] * np.cos(th))
        residual = torque / (q[C.Q_AREA] * q[C.Q_DYN_ARM]) - s[1:, K.S_SIG]
        assert np.max(np.abs(residual)) < 2.0  # Pa: the equation of motion holds
        k = int(np.argmax(s[:, K.S_SIG]))
        assert s[:, C.W_THETA].max() > act.peak_stress_angle  # the link passes θ*
        offsets.append(math.degrees(s[k, C.W_THETA]) - predicted)
    assert 0.0 < offsets[1] < offsets[0]
    assert offsets[1] < 2.5


def test_natural_set_up_reaches_about_minus_seven_degrees():
    """Sec. 5.7.1: from θ0 = -37° the 20 V plateau of the partial-heating protocol takes
    the link to about -7°."""
    f = run_scenario(case_scenario("PH-NL-natural")).frame
    top = math.degrees(f.true_theta_rad.max())
    assert -10.0 < top < -4.0
    assert math.degrees(f.true_theta_rad.iloc[0]) == pytest.approx(-37.0)


def test_manipulator_run_file_channels(tmp_path):
    run = run_scenario(case_scenario("PH-NL-II-high"))
    f = run.frame
    for col in ("true_theta_rad", "true_force_N", "measured_theta_rad", "measured_force_N",
                "v_encoder_V", "r_sma_ohm"):
        assert col in f
    assert "true_delta_m" not in f
    err = np.degrees(f.measured_theta_rad - f.true_theta_rad)
    assert 0.02 < err.std() < 0.3  # the encoder's noise, about 0.08° rms
    assert f.measured_force_N.sub(f.true_force_N).std() == pytest.approx(0.02, rel=0.2)
    area = Manipulator.from_preset().q[C.Q_AREA]
    assert np.allclose(f.true_force_N, f.true_stress_Pa * area, rtol=1e-12)
    assert (f.fan_level > 0).any()
    assert run.rig["system"] == "manipulator"


def test_preset_extends_and_keeps_its_own_geometry():
    pre = load_preset("manipulator-np")
    assert pre["initial_angle_rad"] == pytest.approx(math.radians(-5.8))
    assert pre["E_A_Pa"] == load_preset("wire-table4.3")["E_A_Pa"]  # inherited wire
    assert "D1_m" not in pre  # not the V-wire's geometry


@pytest.fixture(scope="module")
def forced_run():
    return run_scenario(case_scenario("PC-NL-II-high"))


def test_pf_h_tracks_the_manipulator_under_forced_cooling(forced_run):
    """PF-h within the 5 % target on a high-level forced-cooling case; the plain PF, whose
    h follows the natural law, stays well behind (the study's Table 5.4 contrast; D45's
    noise mid-transformation narrowed it from four times PF-h's error to 1.7 times)."""
    model = FilterModel.from_rig(forced_run.rig)
    assert model.system == "manipulator" and model.output_column == "theta_rad"
    pf_h = errors_against_truth(make_estimator("pf-h", model, particles=1000, seed=1)
                                .run(forced_run), forced_run)
    pf = errors_against_truth(make_estimator("pf", model, particles=300, seed=1)
                              .run(forced_run), forced_run)
    assert pf_h["rms_pct"] < 5.0
    assert pf["rms_pct"] > 1.4 * pf_h["rms_pct"]


def test_estimate_cli_on_a_manipulator_run(tmp_path, forced_run, capsys):
    run = tmp_path / "run.parquet"
    from smasense.experiments import write_run

    write_run(forced_run, run)
    out = tmp_path / "est.csv"
    assert main(["estimate", str(run), "--estimator", "ukf", "--out", str(out), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert set(obj) == {"rms_pct", "max_pct", "rms_rad", "max_rad", "rms_deg", "max_deg",
                        "coverage_2sigma", "seconds"}
    est = read_run(run)  # the run is unchanged
    assert "true_theta_rad" in est.frame
    from smasense.experiments import read_table

    table = read_table(out, "estimate file").frame
    assert {"theta_rad", "theta_rad_std", "stress_Pa"} <= set(table.columns)
    assert "delta_m" not in table


def test_reproduce_ch5_quick(tmp_path):
    """The CI version of `reproduce ch5`: natural, one forced and the NP case, 200 particles;
    the targets of the full run (natural <= 3 %, PF-h <= 5 %, NP <= 5 % of theta_span)."""
    import pandas as pd

    from smasense.reproduce.ch5 import reproduce_ch5

    lines = reproduce_ch5(tmp_path, quick=True, workers=1, particles=200)
    table = pd.read_csv(tmp_path / "table_all.csv")
    assert not (tmp_path / "failed_tasks.csv").exists() and table.notna().all().all()
    # the documented figures of this command, % of θ_span (docs/testing.md)
    assert_rms_within_bands(table, {
        ("PH-NL-natural", "ekf"): 1.418, ("PH-NL-natural", "ukf"): 1.268,
        ("PH-NL-natural", "pf"): 0.798, ("PH-NL-natural", "pf-h"): 1.418,
        ("PC-NL-II-high", "pf"): 6.594, ("PC-NL-II-high", "pf-h"): 3.674,
        ("NP-natural", "pf"): 0.822, ("NP-natural", "pf-h"): 0.635})
    assert (table[table.case.str.contains("natural")].rms_pct < 3.0).all()
    pfh = table[table.estimator == "pf-h"]
    assert (pfh.rms_pct < 5.0).all()
    assert (tmp_path / "fig5_32.png").exists() and (tmp_path / "fig5_13.png").exists()
    assert any("non-proportional" in line for line in lines)


def test_the_gaussian_filters_learn_the_model_error_instead_of_cooling_the_wire():
    """D43: on a population wire that strokes further than the nominal model can (W01 of
    tolerance-manipulator, seed 123: not the judged seed 0), EKF-h without the window
    explains R's fall by cooling the wire, raising h to more than twice the truth's, and
    loses the link; with the preset's 3 s h stays near the truth, the error falls and the
    band holds the truth more often."""
    run = run_scenario(case_scenario("W01/PH-NL-natural", population_seed=123))
    model = FilterModel.from_rig(run.rig)
    assert model.innovation_window_s == 3.0
    h_true = float(run.frame.true_h_W_m2K.max())
    out = {}
    for window in (0.0, None):
        r = make_estimator("ekf-h", model, innovation_window_s=window).run(run)
        out[window] = (float(r.frame.h_W_m2K.max()) / h_true, errors_against_truth(r, run))
    (h_off, off), (h_on, on) = out[0.0], out[None]
    assert h_off > 2.0 and h_on < 1.3
    assert on["rms_pct"] < off["rms_pct"] - 5.0
    assert on["coverage_2sigma"] > off["coverage_2sigma"] + 0.2


def test_the_ekf_follows_non_proportional_loading_with_the_manipulators_window():
    """D43: on NP-natural the falling link completes the forward transformation at once;
    without the window the EKF stays on the austenite branch (about 29 % of θ_span), with
    the preset's 3 s it follows the drop."""
    run = run_scenario(case_scenario(NP_CASE))
    model = FilterModel.from_rig(run.rig)
    rms = {w: errors_against_truth(make_estimator("ekf", model, innovation_window_s=w)
                                   .run(run), run)["rms_pct"] for w in (0.0, None)}
    assert rms[0.0] > 20.0 and rms[None] < 5.0
