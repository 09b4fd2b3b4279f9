"""The closed loop on the virtual rig, one sample at a time (docs/control.md):

1. the truth steps one sample period (the scenario's 0.01 s steps) with the commanded supply
   and the fan's air speed;
2. the rig measures it: the divider's two channels with their noise, the laser (encoder);
3. the feedback: the laser's reading, an estimator's output on the divider channels alone
   (through :class:`~smasense.estimators.live.LiveSession`, as on a real rig), or none;
4. the controller sets the next sample's supply: a feedforward from the filter's model (the
   steady-state voltage that holds the reference, on the heating or the cooling branch)
   plus a PI on the feedback's error with anti-windup, within 0.5-20 V.

The estimator never sees the truth; the controller sees only the feedback.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from .. import __version__
from ..errors import InputError
from ..estimators import FilterModel, make_estimator
from ..estimators.live import LiveSession
from ..experiments import RunData, case_scenario
from ..experiments.scenario import FanEvent, Scenario
from ..experiments.simulate import build_actuator, fan_schedule, rig_metadata
from ..material import kernels as K
from ..sensors import measure_divider
from ..systems import coupled as W
from ..systems import system_spec
from .references import REST_S, STROKE, Reference

V_MIN, V_MAX = 0.5, 20.0  # the supply: above 0.5 V the resistance stays measurable (D20)
V_REST = 1.0  # the study's rest level
# PI gains on the error in units of the full stroke (8 mm, 24°), tuned once on the laser
# loop of the nominal wire (docs/control.md): V per stroke, V per stroke-second
KP, KI = 100.0, 50.0
LEAD_RISE_S, LEAD_FALL_S = 0.1, 0.2  # the PI's preview of a staircase's steps [s] (D33)
FEEDBACKS = ("laser", "pf-h", "ekf", "ekf-h", "pf-h-wire", "lstm", "open-loop")
CONTROLLERS = ("pi", "mpc")
GUSTS_S = (45.0, 85.0)  # two fan gusts of 3 s at medium, in the middle of two steps


def check_choices(feedback: str, controller: str) -> None:
    """One error naming an unknown feedback or controller, with the valid ones."""
    if feedback not in FEEDBACKS:
        raise InputError("--feedback", feedback, f"unknown feedback; valid: "
                         f"{', '.join(FEEDBACKS)}")
    if controller not in CONTROLLERS:
        raise InputError("--controller", controller, f"unknown controller; valid: "
                         f"{', '.join(CONTROLLERS)}")


def control_scenario(spec: str | None, system: str = "v-wire", wire: str | None = None
                     ) -> Scenario:
    """The loop's rig: a case or scenario file (its preset, rig, fan events, truth), or by
    default the system's natural case with two 3 s medium gusts; ``wire``: a population
    wire (``W07``) as the truth."""
    from ..cli import _scenario_from_arg

    if spec is None:
        tag = system_spec(system).case_tag
        name = f"PH-{tag}-natural" if wire is None else f"{wire}/PH-{tag}-natural"
        base = case_scenario(name)
        fans = tuple(FanEvent(t, 3.0, "medium") for t in GUSTS_S)
        return replace(base, name=f"control {name}", fan=fans)
    if wire is not None:
        raise InputError("--wire", wire, "give either a scenario or --wire (the default "
                         "scenario's truth)")
    return _scenario_from_arg(spec)


class Feedforward:
    """The supply that holds a coordinate at steady state, on the heating and on the
    cooling branch of the model's major loop (quasi-static: each level held until settled)."""

    def __init__(self, model: FilterModel, levels: np.ndarray | None = None,
                 hold_s: float = 6.0):
        levels = np.arange(V_REST, V_MAX + 1e-9, 0.25) if levels is None else levels
        act = model.actuator
        dt = model.dt
        steps = int(round(hold_s / dt))
        x0 = float(act.initial_state[W.W_X])
        up = np.repeat(levels, steps)
        states = act.simulate(np.concatenate([up, up[::-1]]), dt, mode=W.INPUT_TOTAL)
        ends = np.arange(1, 2 * levels.size + 1) * steps
        x = states[ends, W.W_X] - x0
        self.levels = levels
        self.heating = np.maximum.accumulate(x[: levels.size])
        self.cooling = np.maximum.accumulate(x[levels.size:][::-1])  # low V -> high V

    def __call__(self, target: float, rising: bool) -> float:
        branch = self.heating if rising else self.cooling
        if target <= branch[0]:
            return float(self.levels[0])
        return float(np.interp(target, branch, self.levels))


class Setpoint:
    """What the PI tracks: the reference with its steps previewed (a fall ``lead_fall``
    seconds early, a rise ``lead_rise`` early: a wire cools slower than it heats), and the
    feedforward's branch -- of a staircase, the direction of its last step, held until the
    next one (after a fall the level is held on the cooling branch); of a continuous
    reference, whether it rises over the next second."""

    def __init__(self, ref: Reference, lead_rise: float = 0.0, lead_fall: float = 0.0):
        self.ref, self.lead_rise, self.lead_fall = ref, lead_rise, lead_fall
        self.held, self.rising = float(ref(0.0)), True

    def __call__(self, t: float) -> tuple[float, bool]:
        ref = self.ref
        now = float(ref(t))
        if ref.kind != "steps":  # a continuous reference is not previewed (D33)
            return now, float(ref(t + 1.0)) >= now
        fall, rise = float(ref(t + self.lead_fall)), float(ref(t + self.lead_rise))
        target = fall if fall < now else (rise if rise > now else now)
        if target != self.held:
            self.rising, self.held = target > self.held, target
        return target, self.rising


def cooling_ratio(h_estimate: float, h_model: float) -> float:
    """How much more heat the wire loses than the feedforward's model assumes (D34): the
    estimator's h over the model's natural convection at the estimated temperature, within
    [0.5, 4] (the fan's range, so that one wild estimate cannot saturate the supply)."""
    return min(max(h_estimate / h_model, 0.5), 4.0)


@dataclass
class PI:
    """PI on the error in strokes with conditional integration (no wind-up in saturation)."""

    stroke: float
    feedforward: Feedforward | None
    dt: float
    kp: float = KP
    ki: float = KI
    integral: float = 0.0

    def update(self, ref: float, y: float | None, rising: bool,
               cooling: float = 1.0) -> float:
        """``cooling``: the heat loss over the feedforward model's (D34). At a steady
        state the Joule heat V²/R balances h A (T - T_a), and the state that holds a
        coordinate does not depend on h: the supply that holds it scales as sqrt(h)."""
        ff = self.feedforward(ref, rising) if self.feedforward is not None else V_REST
        ff *= math.sqrt(cooling)
        if y is None:  # open loop, or no estimate yet
            return min(max(ff, V_MIN), V_MAX)
        e = (ref - y) / self.stroke
        u = ff + self.kp * e + self.ki * (self.integral + e * self.dt)
        if V_MIN < u < V_MAX or (u >= V_MAX and e < 0) or (u <= V_MIN and e > 0):
            self.integral += e * self.dt
        return min(max(ff + self.kp * e + self.ki * self.integral, V_MIN), V_MAX)


class MPC:
    """A short-horizon model predictive controller on the filter's model.

    Each sample it picks the supply, held over the horizon, that minimises the squared
    predicted error to the coming reference (previewed) plus a move penalty, searched on a
    1 V grid, then 0.2 V and 0.05 V around the best (the cost is not convex in u:
    hysteresis). The prediction starts from the estimator's posterior where there is one
    (``Estimator.beliefs``: a few particles of PF-h by systematic positions, each with its
    own h scale and model form; the EKF's mean), so it is corrected by the measurements
    each sample (D33). Without one (the laser, open loop) it starts from a shadow of the
    actuator driven by the applied supply, its output corrected by a filtered output
    disturbance d (the feedback minus the shadow's output)."""

    def __init__(self, model: FilterModel, ref: Reference, stroke: float,
                 horizon_s: float = 1.5, move_weight: float = 0.05, gain: float = 0.3,
                 estimator=None, members: int = 4):
        self.act = model.actuator
        self.dt = model.dt
        self.ref = ref
        self.stroke = stroke
        self.horizon = max(1, int(round(horizon_s / self.dt)))
        self.move_weight = move_weight
        self.gain = gain
        self.estimator = estimator
        self.members = int(members)
        self.state = np.array(self.act.initial_state)
        self.x0 = float(self.state[W.W_X])
        self.d = 0.0
        self.level = self.x0
        self.u_prev = V_REST
        self._air = np.zeros(self.horizon)
        self._mode = np.int64(W.INPUT_TOTAL)

    def advance(self, u: float) -> None:
        """The shadow through the sample just applied."""
        if self.estimator is None:
            self.state = self.act.simulate(np.array([u]), self.dt, initial_state=self.state,
                                           mode=W.INPUT_TOTAL)[-1]

    def _predict(self, u: float, members) -> np.ndarray | None:
        """The predicted outputs over the horizon at supply u, one row per member."""
        volts = np.full(self.horizon, u)
        # the estimator's model is calibrated on the run's rest (its resistance), the shadow's not
        q = self.estimator.model.q if self.estimator is not None else self.act.q
        rows = []
        for p_i, s, c in members:
            states, status, _ = W.simulate_system(p_i, q, s, volts, self._air,
                                                  np.full(self.horizon, c), self.dt,
                                                  self._mode)
            if status < 0:
                return None
            rows.append(states[1:, W.W_X] - s[W.W_X])
        # each member's predicted motion from the posterior mean's output: the members'
        # own offsets from the mean are sampling noise of a few particles (D33)
        return np.array(rows) + self.level - self.x0 + self.d

    def _cost(self, u: float, target: np.ndarray, members) -> float:
        pred = self._predict(u, members)
        if pred is None:
            return math.inf
        e = (pred - target) / self.stroke
        return float(np.mean(e * e)) + self.move_weight * ((u - self.u_prev) / V_MAX) ** 2

    def update(self, t: float, y: float | None) -> float:
        members = (self.estimator.beliefs(self.members) if self.estimator is not None
                   else None)
        if members is None:
            if y is not None:
                self.d += self.gain * (y - (self.state[W.W_X] - self.x0) - self.d)
            members = [(self.act.p, self.state, math.nan)]
            self.level = float(self.state[W.W_X])
        else:
            self.level = (self.x0 if y is None else y + self.x0)
        target = self.ref(t + self.dt * np.arange(1, self.horizon + 1))
        coarse = np.arange(1.0, V_MAX + 1e-9, 1.0)
        costs = [self._cost(u, target, members) for u in coarse]
        best = float(coarse[int(np.argmin(costs))])
        for step in (0.2, 0.05):  # then 0.2 V and 0.05 V around the best
            fine = np.clip(best + step * np.arange(-4, 5), V_MIN, V_MAX)
            costs = [self._cost(u, target, members) for u in fine]
            best = float(fine[int(np.argmin(costs))])
        self.u_prev = best
        return best


@dataclass
class ControlResult:
    run: RunData
    metrics: dict
    steps: list = field(default_factory=list)


def _sensor_sd(system: str, rig) -> float:
    if system == "v-wire":
        return rig.laser_noise_V * rig.laser_gain_mm_per_V * 1e-3
    return math.radians(rig.encoder_noise_V * rig.encoder_gain_deg_per_V)


def run_control(scenario: Scenario, ref: Reference, feedback: str = "pf-h",
                controller: str = "pi", particles: int = 1000, seed: int = 1,
                preset=None, model_file=None, threads: int | None = 1,
                command: str = "", gains: tuple[float, float] | None = None,
                preview: tuple[float, float] | None = None,
                estimator_options: dict | None = None,
                cooling_feedforward: bool = True,
                learn_model_noise: bool = True) -> ControlResult:
    """Close the loop over the reference; ``preset``: the filter's and the feedforward's
    model (default: the scenario's nominal preset, never the truth's);
    ``estimator_options``: the feedback estimator's own parameters (``cooling_prior`` ...);
    ``cooling_feedforward``: scale the feedforward by the estimate of h where the feedback
    estimator has one (D34); ``learn_model_noise``: the particle filters' particles learn the
    size of the model error from the residuals (D35)."""
    check_choices(feedback, controller)
    spec = system_spec(scenario.system)
    rig_meta = rig_metadata(scenario)
    model = FilterModel.from_rig(rig_meta, "control rig", preset=preset)
    truth = build_actuator(scenario, truth=True)
    dt, m = 1.0 / scenario.sample_rate_Hz, scenario.steps_per_sample
    n = int(round(ref.duration_s / dt)) + 1
    fine = np.arange((n - 1) * m + 1) * scenario.time_step_s
    air, level = fan_schedule(scenario, fine)
    session = None
    learn_model_noise = learn_model_noise and feedback in ("pf-h", "pf-h-wire")
    if feedback not in ("laser", "open-loop"):
        options = dict(estimator_options or {})
        if learn_model_noise:
            from ..estimators.particle import MODEL_NOISE_LEARNING

            options = {**MODEL_NOISE_LEARNING, **options}
        est = make_estimator(feedback, model, particles=particles, seed=seed,
                             model_file=model_file, threads=threads, **options)
        session = LiveSession(est)
    ff = Feedforward(model)
    stroke = STROKE[spec.name]
    kp, ki = gains or (KP, KI)
    pi = PI(stroke, ff, dt, kp, ki)
    mpc = None
    if controller == "mpc":
        has_state = session is not None and session.estimator.beliefs(1) is not None
        mpc = MPC(model, ref, stroke, estimator=session.estimator if has_state else None)
    rng = np.random.default_rng(scenario.seed)
    sensor_sd = _sensor_sd(spec.name, scenario.rig)
    state = np.array(truth.initial_state)
    x0 = float(state[W.W_X])
    cols = {c: np.empty(n) for c in ("time_s", "v_total_V", "v_r0_V", "v_sma_V", "r_sma_ohm",
                                     "measured", "ref", "feedback", "command_V", "true_x",
                                     "true_T", "true_sigma", "true_xi", "true_h", "true_r",
                                     "power", "air", "fan", "compute_s", "cooling")}
    u = V_REST
    lead = preview or (LEAD_RISE_S, LEAD_FALL_S)
    setpoint = Setpoint(ref, *lead)
    last = None
    cooling = 1.0
    filled = 0
    cols["feedback"][:] = math.nan
    for k in range(n):
        t = k * dt
        if k > 0:  # the truth through one sample period at the held command
            seg = slice((k - 1) * m + 1, k * m + 1)
            states = truth.simulate(np.full(m, u), scenario.time_step_s, air_speed=air[seg],
                                    initial_state=state)
            state = states[-1]
        ch = measure_divider(scenario.rig, rng, np.array([u]), np.array([state[W.W_R]]))
        v_t, v_r = float(ch["v_total_V"][0]), float(ch["v_r0_V"][0])
        measured = state[W.W_X] - x0 + sensor_sd * float(rng.standard_normal())
        t0 = time.perf_counter()
        if feedback == "laser":
            last = measured
            cols["feedback"][k] = measured
        elif session is not None:
            # each sample's estimate in the file (the held rest ones when they come); the
            # controller has the latest
            for e in session.push(t, v_t, v_r):
                last = e.output - x0
                if cooling_feedforward and math.isfinite(e.h_W_m2K):
                    cooling = cooling_ratio(e.h_W_m2K, model.h_natural(e.temperature_K))
                cols["feedback"][filled] = last
                filled += 1
        r_next, rising = setpoint(t + dt)
        y = None if feedback == "open-loop" else last
        if mpc is not None and k > 0:
            mpc.advance(u)
        if t + dt < REST_S:
            u_next = V_REST
        elif mpc is not None:
            u_next = mpc.update(t, y)
        else:
            u_next = pi.update(r_next, y, rising, cooling)
        compute = time.perf_counter() - t0
        for c, v in (("time_s", t), ("v_total_V", v_t), ("v_r0_V", v_r),
                     ("v_sma_V", float(ch["v_sma_V"][0])), ("r_sma_ohm",
                                                            float(ch["r_sma_ohm"][0])),
                     ("measured", measured), ("ref", float(ref(t))), ("command_V", u),
                     ("true_x", state[W.W_X]), ("true_T", state[K.S_T]),
                     ("true_sigma", state[K.S_SIG]), ("true_xi", state[K.S_XI]),
                     ("true_h", state[W.W_H]), ("true_r", state[W.W_R]),
                     ("power", state[W.W_POWER]), ("air", air[k * m]),
                     ("fan", level[k * m]), ("compute_s", compute), ("cooling", cooling)):
            cols[c][k] = v
        u = u_next
    return _result(scenario, ref, feedback, controller, model, rig_meta, cols, x0, dt,
                   command, particles, (kp, ki), lead, cooling_feedforward, learn_model_noise)


def step_metrics(ref: Reference, t: np.ndarray, x: np.ndarray) -> list[dict]:
    """Per step of a staircase: overshoot (% of the step) and settling time (within 5 % of
    the step or 0.1 mm / 0.3°, whichever is larger, to the end of the step)."""
    out = []
    steps = ref.step_times()
    if not steps:
        return out
    ends = [s[0] for s in steps[1:]] + [ref.duration_s]
    for (t_s, a, b), t_e in zip(steps, ends, strict=True):
        sel = (t >= t_s) & (t < t_e)
        size = b - a
        band = max(0.05 * abs(size), 1e-4 if abs(size) < 0.05 else math.radians(0.3))
        over = float(np.max((x[sel] - b) * np.sign(size))) / abs(size) * 100
        outside = np.flatnonzero(np.abs(x[sel] - b) > band)
        settle = (float(t[sel][outside[-1]] - t_s + (t[1] - t[0])) if outside.size
                  else 0.0)
        if outside.size and outside[-1] == sel.sum() - 1:
            settle = math.nan  # never settled within the step
        out.append({"time_s": t_s, "from": a, "to": b, "overshoot_pct": max(over, 0.0),
                    "settling_s": settle})
    return out


def _result(scenario, ref, feedback, controller, model, rig_meta, cols, x0, dt, command,
            particles, gains, lead, cooling_feedforward, learn_model_noise) -> ControlResult:
    kp, ki = gains
    spec = system_spec(scenario.system)
    coord = spec.coordinate
    name = coord.symbol
    t = cols["time_s"]
    x_rel = cols["true_x"] - x0
    active = t >= REST_S
    e = x_rel[active] - cols["ref"][active]
    r_total = cols["true_r"] + scenario.rig.series_resistor_ohm
    energy = float(np.sum(cols["command_V"] ** 2 / r_total) * dt)
    steps = step_metrics(ref, t, x_rel)
    compute = cols["compute_s"]
    scale = coord.display_scale
    metrics = {
        "feedback": feedback, "controller": controller, "reference": ref.name,
        f"rms_{coord.display_unit}": float(np.sqrt(np.mean(e ** 2))) * scale,
        f"max_{coord.display_unit}": float(np.max(np.abs(e))) * scale,
        "energy_J": energy,
        "overshoot_pct_max": max((s["overshoot_pct"] for s in steps), default=None),
        "settling_s_max": max((s["settling_s"] for s in steps), default=None),
        "compute_us_per_sample_mean": float(np.mean(compute)) * 1e6,
        "compute_us_per_sample_max": float(np.max(compute)) * 1e6,
        "real_time_factor": float(dt / max(np.mean(compute), 1e-12)),
        "particles": particles if feedback.startswith("pf") else None,
    }
    frame = pd.DataFrame({
        "time_s": t, "v_total_V": cols["v_total_V"], "v_r0_V": cols["v_r0_V"],
        "v_sma_V": cols["v_sma_V"], "r_sma_ohm": cols["r_sma_ohm"],
        coord.sensor_column: cols["measured"] + (0.0 if name == "delta" else x0),
        f"{name}_ref_{coord.unit}": cols["ref"] + (0.0 if name == "delta" else x0),
        "command_V": cols["command_V"], "cooling_ratio": cols["cooling"],
        coord.truth_column: cols["true_x"],
        "true_temperature_K": cols["true_T"], "true_stress_Pa": cols["true_sigma"],
        "true_xi": cols["true_xi"], "true_h_W_m2K": cols["true_h"],
        "true_r_sma_ohm": cols["true_r"], "true_power_W": cols["power"],
        "true_air_speed_m_per_s": cols["air"], "fan_level": cols["fan"].astype(int),
    })
    if feedback != "open-loop":
        frame.insert(7, f"feedback_{coord.column}",
                     cols["feedback"] + (0.0 if name == "delta" else x0))
    meta = {"format": "smasense-run/1", "rig": rig_meta,
            "truth": {"scenario": scenario.to_dict(), "seed": scenario.seed,
                      "truth_overrides": dict(scenario.truth_overrides),
                      "wire": scenario.wire},
            "control": {**metrics, "steps": steps, "kp": kp, "ki": ki,
                        "lead_rise_s": lead[0], "lead_fall_s": lead[1],
                        "cooling_feedforward": cooling_feedforward,
                        "learn_model_noise": learn_model_noise,
                        "v_range": [V_MIN, V_MAX], "model_preset": model.preset_name},
            "provenance": {"smasense": __version__, "command": command}}
    return ControlResult(RunData(frame, meta), metrics, steps)
