"""The V-wire actuator (Chs 3-4): energy balance, transformation thresholds, stroke,
resistance, the fan, and the time integrator's convergence."""

from __future__ import annotations

import numpy as np
import pytest

from smasense.experiments import case_scenario, simulate_truth
from smasense.material import kernels as K
from smasense.systems import INPUT_WIRE, VWireActuator
from smasense.systems import coupled as W
from smasense.thermal import h_forced_cylinder, h_natural


@pytest.fixture(scope="module")
def actuator():
    return VWireActuator.from_preset("wire-table4.3")


def test_initial_state_is_in_equilibrium(actuator):
    s = actuator.initial_state
    eps, _, sig_eq, _ = W.kinematics(actuator.q, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert s[K.S_SIG] == pytest.approx(109.05e6)
    assert sig_eq == pytest.approx(s[K.S_SIG], rel=1e-12)
    assert eps == pytest.approx(s[K.S_EPS], rel=1e-12)
    assert s[K.S_XI] == 1.0
    # Table 3.1 geometry: two halves of 270 mm, d = 125 µm
    assert 2 * np.hypot(actuator.q[W.Q_D1], actuator.q[W.Q_D2]) == pytest.approx(0.540)
    assert 45.0 < s[W.W_R] < 55.0


def test_steady_state_energy_balance(actuator):
    """At constant voltage the wire settles where Joule heating equals convection."""
    dt = 0.01
    volts = np.full(6000, 12.0)
    states = actuator.simulate(volts, dt)
    end = states[-1]
    q = actuator.q
    loss = end[W.W_H] * q[W.Q_ASURF] * (end[K.S_T] - q[W.Q_TA])
    assert abs(states[-1, K.S_T] - states[-2, K.S_T]) < 1e-9
    # what is left is the last step's heat storage and the solver's tolerance: an iterate is
    # accepted once its residual, or its Newton correction, is below 1e-9 K (the residual
    # is then at most about twice that)
    heat_capacity = q[W.Q_VOL] * q[W.Q_CVM]
    tol = heat_capacity * (abs(states[-1, K.S_T] - states[-2, K.S_T]) + 3e-9) / dt
    assert abs(end[W.W_POWER] - loss) <= tol
    assert tol < 1e-6 * end[W.W_POWER]
    # and the Joule power is the divider's: V² R / (R0 + R)²
    r = end[W.W_R]
    assert end[W.W_POWER] == pytest.approx(12.0**2 * r / (5.0 + r) ** 2, rel=1e-12)


def test_discrete_energy_balance_through_transformation(actuator):
    """Backward Euler conserves energy step by step: stored heat plus latent heat equals
    Joule heating minus convection, summed over a full cycle with both transformations."""
    dt = 0.01
    t = np.arange(1, 9001) * dt
    volts = np.interp(t, [0, 5, 25, 35, 50, 90], [1, 1, 20, 20, 1, 1])
    s = actuator.simulate(volts, dt)
    q = actuator.q
    cv = q[W.Q_CVA] + s[:-1, K.S_XI] * (q[W.Q_CVM] - q[W.Q_CVA])
    stored = q[W.Q_VOL] * (cv * np.diff(s[:, K.S_T]) - q[W.Q_LATENT] * np.diff(s[:, K.S_XI]))
    exchanged = dt * (s[1:, W.W_POWER] - s[1:, W.W_H] * q[W.Q_ASURF] * (s[1:, K.S_T] - q[W.Q_TA]))
    assert s[:, K.S_XI].min() == 0.0 and s[-1, K.S_XI] == 1.0
    joule = dt * s[1:, W.W_POWER].sum()
    assert np.max(np.abs(stored - exchanged)) < 1e-5 * q[W.Q_VOL] * q[W.Q_CVA]  # 1e-5 K
    assert abs(stored.sum() - exchanged.sum()) < 1e-6 * joule


def test_no_transformation_below_A_s(actuator):
    dt = 0.01
    states = actuator.simulate(np.full(8000, 9.0), dt)
    c = actuator.material.constants
    a_s = c.transformation_temperatures(states[:, K.S_SIG].max())["A_s"]
    assert states[:, K.S_T].max() < a_s
    assert np.all(states[:, K.S_XI] == 1.0)
    assert np.all(np.abs(states[:, W.W_DELTA]) < 0.5e-3)  # thermal expansion only


def test_full_natural_cycle_reaches_delta_max():
    """D7: δ_max ≈ 9.8 mm (Table 4.4: 0.3596 mm is 3.67 % of δ_max)."""
    for overrides in (True, False):
        sc = case_scenario("PH-L-natural")
        if not overrides:
            from dataclasses import replace

            sc = replace(sc, truth_overrides=())
        truth = simulate_truth(sc)
        assert truth.output.max() == pytest.approx(9.8e-3, abs=0.1e-3)
        assert truth.states[:, K.S_XI].min() == 0.0


def test_resistance_falls_during_heating_reverse_transformation(actuator):
    dt = 0.01
    t = np.arange(1, 3001) * dt
    volts = np.interp(t, [0, 30], [1, 20])
    s = actuator.simulate(volts, dt)
    xi = s[:, K.S_XI]
    dxi = np.diff(xi)
    # while ξ falls at more than a tenth of its fastest rate, R falls: resistivity (ρ_M > ρ_A)
    # and length both drop. In the slow tail at ξ -> 0 the positive temperature coefficient
    # of austenite (ρ_A1 > 0) takes over and R turns up again, as in Fig. 3.1b.
    transforming = dxi < 0.1 * dxi.min()
    assert transforming.sum() > 100
    dr = np.diff(s[:, W.W_R])
    assert np.all(dr[transforming] < 0)
    assert s[-1, W.W_R] < s[0, W.W_R] - 2.0  # several ohms over the transformation


@pytest.mark.parametrize("case", ["PH-L-III-high", "PC-L-III-medium", "PH-L-VI-low"])
def test_fan_lowers_delta_while_it_runs(case):
    fan_sc = case_scenario(case)
    nat_sc = case_scenario(case.rsplit("-", 2)[0] + "-natural")
    fan, nat = simulate_truth(fan_sc), simulate_truth(nat_sc)
    ev = fan_sc.fan[0]
    during = (fan.time_s > ev.start_s + 0.5) & (fan.time_s < ev.end_s)
    assert np.all(fan.output[during] <= nat.output[during] + 1e-9)
    assert (nat.output[during] - fan.output[during]).max() > 1e-3
    before = fan.time_s < ev.start_s
    assert np.array_equal(fan.output[before], nat.output[before])
    h_fan = fan.states[during, W.W_H]
    h_nat = nat.states[during, W.W_H]
    assert np.all(h_fan > 1.1 * h_nat)


def test_forced_convection_truth():
    """Churchill-Bernstein for a 125 µm wire: h grows with air speed, exceeds natural h."""
    speeds = [0.8, 1.7, 2.5]
    hs = [h_forced_cylinder(u, 125e-6, 330.0, 297.0) for u in speeds]
    assert hs[0] < hs[1] < hs[2]
    assert 250 < hs[0] < 500 and 450 < hs[2] < 800
    assert h_forced_cylinder(0.0, 125e-6, 330.0, 297.0) == 0.0
    # D17: with T in °C, Table 4.3 gives ≈172 W/m²K at 25 °C and ≈360 at 100 °C
    assert h_natural(160.0, 0.02, 298.15, 273.15)[0] == pytest.approx(172.5)
    assert h_natural(160.0, 0.02, 373.15, 273.15)[0] == pytest.approx(360.0)


def test_time_step_convergence(actuator):
    """Backward Euler is first order: halving the step halves the error. Fit the observed
    order on a smooth stretch (heating through the reverse transformation) and check that
    halving 10 ms changes δ by less than 1 % of δ_max."""
    t_end = 30.0

    def run(dt):
        t = np.arange(1, int(round(t_end / dt)) + 1) * dt
        volts = np.interp(t, [0.0, t_end], [1.0, 17.0])
        s = actuator.simulate(volts, dt)
        return s[-1, W.W_DELTA], s[:, W.W_DELTA][:: int(round(0.1 / dt))]

    steps = [0.04, 0.02, 0.01, 0.005]
    finals = [run(dt)[0] for dt in steps]
    ref = run(0.00125)[0]
    errors = np.abs(np.array(finals) - ref)
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert 0.8 < slope < 1.3, slope
    coarse, fine = run(0.01)[1], run(0.005)[1]
    assert np.max(np.abs(coarse - fine)) < 0.01 * 9.8e-3


def test_wire_voltage_input_matches_total_voltage_input(actuator):
    """Driving by the voltage across the wire (what estimators are given) reproduces the
    run driven by the supply voltage, through the divider."""
    dt = 0.01
    t = np.arange(1, 4001) * dt
    v_total = np.interp(t, [0, 20, 30, 40], [1, 19, 19, 1])
    s = actuator.simulate(v_total, dt)
    r = s[1:, W.W_R]
    v_wire = v_total * r / (5.0 + r)
    s2 = actuator.simulate(v_wire, dt, mode=INPUT_WIRE)
    assert np.max(np.abs(s2[:, W.W_DELTA] - s[:, W.W_DELTA])) < 1e-9
    assert np.max(np.abs(s2[:, K.S_T] - s[:, K.S_T])) < 1e-6


def test_h_scale_replaces_convection_model(actuator):
    """h = c (h0 + h1 T²): c = 1 is the natural model, c > 1 cools more (what -h filters
    estimate), and it overrides the fan."""
    dt = 0.01
    volts = np.full(2000, 10.0)
    model = actuator.simulate(volts, dt)
    unit = actuator.simulate(volts, dt, h_scale=np.ones(2000))
    assert np.max(np.abs(unit[:, K.S_T] - model[:, K.S_T])) < 1e-9
    cooler = actuator.simulate(volts, dt, h_scale=np.full(2000, 1.5),
                               air_speed=np.full(2000, 2.5))
    assert cooler[-1, K.S_T] < model[-1, K.S_T]
    h_nat = h_natural(actuator.q[W.Q_H0], actuator.q[W.Q_H1], cooler[-1, K.S_T],
                      actuator.q[W.Q_HOFF])[0]
    assert cooler[-1, W.W_H] == pytest.approx(1.5 * h_nat, rel=1e-12)


def test_delta_from_stress_inverts_equilibrium(actuator):
    for sigma in (109.05e6, 150e6, 250e6):
        d = actuator.delta_from_stress(sigma)
        assert W.kinematics(actuator.q, d, 0.0, 0.0, 0.0, 0.0)[2] == pytest.approx(sigma, rel=1e-12)


def test_the_coupled_newton_converges_fast_and_takes_the_fast_path(actuator):
    """The step's own effort (W_NEWTON iterations, W_SOLVER): over a full heating and
    cooling cycle the thermo-elastic predictor takes about 2 iterations a step and a
    transforming step about 6, and the monolithic Newton in (T, δ, ξ) solves nearly every
    transforming step. A wrong entry in either Jacobian still converges -- the line search
    and the nested fallback see to that -- but slowly or by the other path, and fails here."""
    dt = 0.01
    t = np.arange(1, 9001) * dt
    s = actuator.simulate(np.interp(t, [0, 5, 25, 35, 50, 90], [1, 1, 20, 20, 1, 1]), dt)[1:]
    transforming = s[:, W.W_SOLVER] != W.SOLVED_ELASTIC
    assert transforming.sum() > 1000
    assert np.mean(s[transforming, W.W_SOLVER] == W.SOLVED_MONOLITHIC) > 0.95
    assert s[~transforming, W.W_NEWTON].mean() < 2.5
    assert s[transforming, W.W_NEWTON].mean() < 7.0
    assert s[:, W.W_NEWTON].max() <= 20
    assert np.all(s[:, W.W_VEL] == 0.0) and np.all(s[:, W.W_ACC] == 0.0)  # static mechanism


@pytest.mark.parametrize("scale", ["celsius", "kelvin"])
def test_natural_convection_reads_the_presets_temperature_scale(scale):
    """h = h0 + h1 T² with T in °C (D17) or in K, at the initial state and at 350 K."""
    act = VWireActuator.from_preset("wire-table4.3", overrides={"h_temperature_scale": scale})
    t_i = 296.68
    offset = 273.15 if scale == "celsius" else 0.0
    assert act.initial_state[W.W_H] == pytest.approx(160.0 + 0.02 * (t_i - offset) ** 2)
    states = act.simulate(np.full(2000, 12.0), 0.01)
    end = states[-1]
    assert end[W.W_H] == pytest.approx(160.0 + 0.02 * (end[K.S_T] - offset) ** 2, rel=1e-12)
