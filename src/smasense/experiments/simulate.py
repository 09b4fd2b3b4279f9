"""Run a scenario on the virtual rig: the simulated truth and what the rig measures of it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .. import __version__
from ..errors import InputError
from ..material import kernels as K
from ..parameters import load_preset
from ..sensors import first_order_lag
from ..systems import Actuator, system_spec
from ..systems import coupled as W
from . import protocols
from .runfile import FORMAT, RunData
from .scenario import FAN_LEVEL_CODE, Scenario


@dataclass(frozen=True)
class Truth:
    """The simulated truth at every simulation step (row 0: the initial state)."""

    time_s: np.ndarray
    states: np.ndarray
    v_total: np.ndarray
    air_speed: np.ndarray
    fan_level: np.ndarray

    @property
    def output(self) -> np.ndarray:
        """The system's coordinate x: δ [m] (V-wire), θ [rad] (manipulator), ..."""
        return self.states[:, W.W_X]


def truth_preset(scenario: Scenario):
    """The preset with the scenario's truth-only overrides applied (D27): factors, offsets
    (``"+4"``), values (``"=100e6"``) and switches; the result is validated as a preset."""
    base = load_preset(scenario.preset)
    changed = {}
    for key, value in scenario.truth_overrides:
        where = f"truth_overrides.{key}"
        if isinstance(value, str) and value[:1] == "=":
            changed[key] = float(value[1:])
        elif isinstance(value, bool) or isinstance(value, str) and value[:1] not in "+-":
            changed[key] = value
        elif key not in base:
            raise InputError(scenario.name, where, f"preset {base.name} has no value to "
                             "scale or shift; give a value (\"=x\")")
        elif isinstance(value, str):
            changed[key] = base[key] + float(value)
        else:
            changed[key] = base[key] * value
    return base.with_overrides(changed, where=f"truth_overrides of {scenario.name}")


def _wire_values(scenario: Scenario, nominal) -> dict:
    """The truth's preset values that differ from the nominal preset's (the drawn wire)."""
    if not scenario.truth_overrides:
        return {}
    drawn = truth_preset(scenario)
    return {k: drawn[k] for k in drawn.values if nominal.get(k) != drawn[k]}


def build_actuator(scenario: Scenario, truth: bool) -> Actuator:
    preset = truth_preset(scenario) if truth else load_preset(scenario.preset)
    return system_spec(scenario.system).actuator.from_preset(
        preset, ambient_temperature=scenario.ambient_temperature_K,
        series_resistor=scenario.rig.series_resistor_ohm, model=scenario.model,
        hardening=scenario.hardening, yield_function=scenario.yield_function)


def fan_schedule(scenario: Scenario, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Air speed at the wire per step (first-order spin-up/down) and the level code."""
    target = np.zeros(times.size)
    level = np.zeros(times.size, dtype=np.int64)
    for ev in scenario.fan:
        on = (times >= ev.start_s - 1e-12) & (times < ev.end_s - 1e-12)
        target[on] = scenario.fan_model.air_speed(ev)
        level[on] = FAN_LEVEL_CODE[ev.level if ev.level else "custom"]
    tau = scenario.fan_model.time_constant_s
    if tau <= 0:
        return target, level
    a = np.exp(-scenario.time_step_s / tau)
    speed = np.empty_like(target)
    u = 0.0
    for i, goal in enumerate(target):
        u = goal + (u - goal) * a
        speed[i] = u
    return speed, level


def simulate_truth(scenario: Scenario, actuator: Actuator | None = None) -> Truth:
    actuator = actuator or build_actuator(scenario, truth=True)
    dt = scenario.time_step_s
    n = int(round(scenario.end_s / dt))
    times = np.arange(n + 1) * dt
    v_total = protocols.evaluate(scenario.voltage_points, times)
    air, level = fan_schedule(scenario, times)
    # backward Euler: step k -> k+1 uses the inputs at t_{k+1}
    states = actuator.simulate(v_total[1:], dt, air_speed=air[1:])
    return Truth(times, states, v_total, air, level)


def rig_metadata(scenario: Scenario, nominal=None, nominal_q=None) -> dict:
    """What a run of the scenario records of its rig: all an estimator may use."""
    nominal = nominal or load_preset(scenario.preset)
    if nominal_q is None:
        nominal_q = build_actuator(scenario, truth=False).q
    return {
        "system": scenario.system,
        "preset": nominal.name,
        "preset_values": dict(nominal.values),
        "model": scenario.model,
        "hardening": scenario.hardening,
        "yield": scenario.yield_function,
        "series_resistor_ohm": scenario.rig.series_resistor_ohm,
        "ambient_temperature_K": float(nominal_q[W.Q_TA]),
        "sample_rate_Hz": scenario.sample_rate_Hz,
        "v_total_noise_V": scenario.rig.v_total_noise_V,
        "v_r0_noise_V": scenario.rig.v_r0_noise_V,
        "adc_bits": scenario.rig.adc_bits,
        "v_total_range_V": scenario.rig.v_total_range_V,
        "v_r0_range_V": scenario.rig.v_r0_range_V,
    }


def run_scenario(scenario: Scenario, seed: int | None = None, command: str = "") -> RunData:
    """Simulate the truth and sample it through the measurement chain."""
    scenario = scenario.with_seed(seed)
    actuator = build_actuator(scenario, truth=True)
    truth = simulate_truth(scenario, actuator)
    nominal = load_preset(scenario.preset)
    m = scenario.steps_per_sample
    idx = np.arange(0, truth.time_s.size, m)
    s = truth.states
    temp_lagged = first_order_lag(s[:, K.S_T], scenario.time_step_s,
                                  scenario.rig.thermocouple_time_constant_s)
    rng = np.random.default_rng(scenario.seed)
    nominal_q = build_actuator(scenario, truth=False).q
    spec = system_spec(scenario.system)
    sampled = {"v_total": truth.v_total[idx], "r": s[idx, W.W_R], "x": s[idx, W.W_X],
               "x0": float(s[0, W.W_X]), "temperature_lagged": temp_lagged[idx],
               "stress": s[idx, K.S_SIG], "area": float(actuator.q[W.Q_AREA]),
               "sample_rate_Hz": scenario.sample_rate_Hz}
    frame = pd.DataFrame({"time_s": truth.time_s[idx],
                          **spec.measure(scenario.rig, rng, sampled)})
    frame[spec.coordinate.truth_column] = s[idx, W.W_X]
    if spec.extra_truth is not None:
        for col, values in spec.extra_truth(s[idx], actuator).items():
            frame[col] = values
    bad = ~np.isfinite(frame["r_sma_ohm"].to_numpy())
    if bad.any():
        # the supply is so low that V_r drowns in the channel's noise (D20)
        k = int(np.argmax(bad))
        raise InputError(scenario.name, "voltage",
                         f"at t = {frame.time_s.iloc[k]:g} s the supply gives "
                         f"{truth.v_total[idx][k]:.3g} V: the drop across R0 is within the "
                         "channel's noise and R_sma cannot be measured; keep the supply above "
                         "about 0.2 V (the study's protocols rest at 1 V)")
    frame["true_temperature_K"] = s[idx, K.S_T]
    frame["true_stress_Pa"] = s[idx, K.S_SIG]
    frame["true_xi"] = s[idx, K.S_XI]
    frame["true_h_W_m2K"] = s[idx, W.W_H]
    frame["true_r_sma_ohm"] = s[idx, W.W_R]
    frame["true_power_W"] = s[idx, W.W_POWER]
    frame["true_air_speed_m_per_s"] = truth.air_speed[idx]
    frame["fan_level"] = truth.fan_level[idx]
    rig = rig_metadata(scenario, nominal, nominal_q)
    meta = {
        "format": FORMAT,
        "rig": rig,
        "truth": {"scenario": scenario.to_dict(), "seed": scenario.seed,
                  "truth_overrides": dict(scenario.truth_overrides),
                  "wire": scenario.wire, "wire_values": _wire_values(scenario, nominal)},
        "provenance": {"smasense": __version__, "command": command},
    }
    return RunData(frame, meta)
