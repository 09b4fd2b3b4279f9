"""Extending smasense through its public registries alone: a third system (a wire lifting a
dead weight) and a toy estimator, each one module's worth of code and a registration."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from smasense.estimators import (
    EstimatorSpec,
    FilterModel,
    errors_against_truth,
    make_estimator,
    register_estimator,
    unregister_estimator,
)
from smasense.experiments import run_scenario, scenario_from_dict
from smasense.material import kernels as K
from smasense.parameters import param, register_parameters, unregister_parameters
from smasense.sensors import measure_divider
from smasense.systems import (
    DISPLACEMENT,
    Actuator,
    SystemSpec,
    register_system,
    unregister_system,
)
from smasense.systems import coupled as C
from smasense.systems.actuator import initial_state_vector, pack_wire


# -- the system: one module's worth --------------------------------------------------------
@dataclass(frozen=True)
class DeadWeight(Actuator):
    """A vertical wire of length L0 holding a mass M on a soft return spring K: heating
    lifts the mass by δ, the wire strain falls as ε = ε0 - δ/L0, and the wire carries
    σ A = M (g + δ̈) + c δ̇ + K δ (the spring makes the state at rest a function of σ)."""

    LABEL = "dead weight"
    COORDINATE = ("delta", "m")

    DEFAULT_PRESET = "dead-weight"

    @classmethod
    def _pack(cls, pre, mat, ambient_temperature, series_resistor, tolerances):
        d = pre["wire_diameter_m"]
        mass, g = pre["hanging_mass_kg"], 9.81
        sigma_i = mass * g / (math.pi * d * d / 4.0)
        t_i = pre["initial_temperature_K"]
        s_mat = mat.initial_state(t_i, xi=1.0, stress=sigma_i)
        l0 = pre["hanging_wire_length_m"]
        q = np.zeros(C.NQ)
        q[C.Q_KIND] = C.KIND_DYNAMIC
        pack_wire(q, pre, mat, l0 * (1.0 + s_mat[K.S_EPS]), l0, ambient_temperature,
                  series_resistor, tolerances)
        q[C.Q_DYN_EPS0] = s_mat[K.S_EPS]
        q[C.Q_DYN_SLOPE] = -1.0 / l0
        q[C.Q_DYN_INERTIA] = mass
        q[C.Q_DYN_DAMPING] = pre["hanging_damping_N_s_per_m"]
        q[C.Q_DYN_STIFFNESS] = pre["hanging_spring_N_per_m"]
        q[C.Q_DYN_LOAD] = mass * g
        q[C.Q_DYN_ARM] = 1.0
        q.setflags(write=False)
        return cls(mat, pre, q, initial_state_vector(q, s_mat, 0.0, t_i))


def measure_dead_weight(rig, rng, truth):
    cols = measure_divider(rig, rng, truth["v_total"], truth["r"])
    cols["measured_delta_m"] = truth["x"] + rng.standard_normal(truth["x"].size) * 10e-6
    return cols


PRESET = """
[preset]
name = "dead-weight"
extends = "wire-table4.3"
[dead_weight]
wire_diameter_m = 125e-6
initial_temperature_K = 296.68
hanging_mass_kg = 0.15
hanging_wire_length_m = 0.10
hanging_damping_N_s_per_m = 0.5
hanging_spring_N_per_m = 100.0
"""


@pytest.fixture
def dead_weight(tmp_path):
    register_parameters("dead_weight", [
        param("hanging_mass_kg", "kg", "the mass the wire lifts", 0.0, 100.0, lo_open=True),
        param("hanging_wire_length_m", "m", "unstretched wire length", 1e-3, 10.0),
        param("hanging_damping_N_s_per_m", "N s/m", "viscous damping", 0.0, 1e4),
        param("hanging_spring_N_per_m", "N/m", "return spring", 0.0, 1e6, lo_open=True),
    ], shared=("wire_diameter_m", "initial_temperature_K"))
    spec = register_system(SystemSpec(
        name="dead-weight", aliases=("DW",), actuator=DeadWeight, default_preset="dead-weight",
        preset_group="dead_weight", coordinate=DISPLACEMENT, measure=measure_dead_weight,
        sensor_roles={"displacement": ("measured_delta_m", "length")},
        process_noise_temperature_K=0.05, sensor_name="laser"))
    preset = tmp_path / "dead-weight.toml"
    preset.write_text(PRESET)
    try:
        yield spec, preset
    finally:
        unregister_system("dead-weight")
        unregister_parameters("dead_weight")


def test_a_third_system_simulates_and_estimates(dead_weight, tmp_path):
    """Registered, the dead weight is a system like the others: a scenario names it, the
    virtual rig simulates it (150 g lifted by 3-4 mm at 20 V), a run file records it, and
    the registered estimators self-sense it from V_SMA and R_sma alone."""
    _, preset = dead_weight
    scenario = scenario_from_dict({
        "scenario": {"name": "lift", "system": "DW", "preset": str(preset), "duration_s": 40.0},
        "voltage": {"points": [[0.0, 1.0], [3.0, 1.0], [13.0, 20.0], [20.0, 20.0],
                               [30.0, 1.0], [40.0, 1.0]]},
    }, "lift.toml")
    assert scenario.system == "dead-weight"
    run = run_scenario(scenario)
    assert run.rig["system"] == "dead-weight" and "measured_delta_m" in run.frame
    lift = run.frame.true_delta_m.to_numpy()
    assert 2e-3 < lift.max() < 5e-3 and abs(lift[-1]) < 0.2e-3  # lifted, and back down
    # the wire carries the weight: at rest σ = M g / A
    assert run.frame.true_stress_Pa.iloc[0] == pytest.approx(
        0.15 * 9.81 / (math.pi * 125e-6**2 / 4), rel=1e-6)
    model = FilterModel.from_rig(run.rig)
    assert model.system == "dead-weight" and model.output_column == "delta_m"
    for name in ("ekf", "pf-h"):
        result = make_estimator(name, model, particles=200, seed=1).run(run)
        err = errors_against_truth(result, run)
        assert err["rms_pct"] < 5.0, (name, err)


def test_a_toy_estimator_registers_and_runs(tmp_path):
    """An estimator is one class and a registration: `make_estimator` (and so the CLI) finds
    it by name, with its options checked."""
    from smasense.estimators import Estimator, StepEstimate
    from smasense.experiments import case_scenario

    class RestHolder(Estimator):
        """Says the actuator never moves: the baseline any estimator must beat."""

        name = "rest"

        def reset(self):
            self.time = 0.0

        def _current(self):
            s = self.model.initial_state
            return StepEstimate(self.time, float(s[C.W_X]), 0.0, float(s[K.S_T]), 0.0,
                                float(s[K.S_SIG]), 0.0)

        def _step(self, v_sma, r_sma, var_r):
            return self._current()

    register_estimator(EstimatorSpec("rest", lambda model, **options: RestHolder(model),
                                     "the actuator at rest", label="rest"))
    try:
        run = run_scenario(case_scenario("PH-L-natural"))
        est = make_estimator("rest", FilterModel.from_rig(run.rig))
        err = errors_against_truth(est.run(run), run)
        assert err["rms_pct"] > 20.0  # it does not move
        ekf = make_estimator("ekf", FilterModel.from_rig(run.rig))
        assert errors_against_truth(ekf.run(run), run)["rms_pct"] < 0.1 * err["rms_pct"]
    finally:
        unregister_estimator("rest")


def test_set_up_does_not_depend_on_the_order_of_super_init():
    """An estimator that sets what ``reset`` reads after ``super().__init__`` works: nothing
    is reset before first use."""
    from smasense.estimators import Estimator, StepEstimate
    from smasense.experiments import case_scenario

    class Late(Estimator):
        name = "late"

        def __init__(self, model):
            super().__init__(model)
            self.gain = 0.5  # read by reset, set after the base class

        def reset(self):
            self.x = self.gain * 0.0

        def _current(self):
            return StepEstimate(self.time, self.x, 0.0, math.nan, math.nan, math.nan, math.nan)

        def _step(self, v_sma, r_sma, var_r):
            self.x += self.gain * 1e-6
            return self._current()

    run = run_scenario(case_scenario("PH-L-natural"))
    frame = Late(FilterModel.from_rig(run.rig)).run(run).frame
    assert frame.delta_m.iloc[-1] == pytest.approx(0.5e-6 * (len(frame) - 1))
