"""Calibrate a whole self-sensing actuator to the user's own wire: from runs with the
coordinate's sensor (the laser's ``measured_delta_m``, the encoder's ``measured_theta_rad``)
and optionally a thermocouple, fit the preset by bounded least squares (docs/calibration.md,
docs/decisions.md D29).

The model: the compiled simulator of the run's system, driven by the run's measured supply
voltage V_t (the divider's first channel, with the run's R0 and ambient), from the preset's
initial state, in still air, stepped at ``step_s`` (the truth's 0.01 s; the supply is
interpolated linearly between samples). Compared with the data: the coordinate zeroed over
the first 0.5 s as the rig zeroes its sensor (3.50), the resistance R_sma, the thermocouple
(the simulated T through the sensor's first-order lag). Each residual is scaled by its
channel's noise: R's from the divider's channel noise at that sample (the rig metadata),
the sensor's and the thermocouple's from the data (second differences).

Multimodality (the transformation temperatures): a global stage evaluates a grid of one
common shift of the four temperatures and starts the local fit from the best; the model
form ``delta_cv_in_theta`` is chosen by fitting both and keeping the lower cost.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import lfilter

from .. import __version__
from ..errors import InputError, ReturnMappingError, SmasenseError, data_row
from ..estimators.base import STROKE_TOLERANCE
from ..estimators.model import PRECISE_TOLERANCES
from ..experiments.runfile import RunData, check_rig_meta, read_run
from ..material import kernels as K
from ..parameters import SCHEMA, Preset
from ..sensors import resistance_variance
from ..systems import coupled as W
from ..systems import system_spec
from .fit import SD_LIMIT, FitSummary, FreeParameter, analyse, local_fit, select_identifiable

MIN_DURATION_S = 20.0
MIN_SAMPLES = 200
ZERO_WINDOW_S = 0.5  # the rig zeroes its sensor on the first 0.5 s at rest (sensors.zeroed)
STROKE_NOISE_RATIO = 25.0  # a run whose sensor moves less than this times its noise: no stroke
DEFAULT_STEP_S = 0.01  # the simulated truth's step
THERMOCOUPLE_TAU_S = 0.1  # the rig's thermocouple lag (experiments.scenario.Rig)
TEMPERATURES = ("M_f_K", "M_s_K", "A_s_K", "A_f_K")
SHIFT_GRID_K = tuple(np.arange(-10.0, 10.01, 2.5))  # the global stage's common shifts
SWITCHES = ("delta_cv_in_theta",)  # model forms chosen by fitting each


def _factor(key, scale, lo=-3.0, hi=3.0):
    return FreeParameter(key, "factor", scale, lo, hi)


def _log(key, scale, lo=-3.0, hi=3.0):
    return FreeParameter(key, "log", scale, lo, hi)


# What a user's wire and rig may differ in from the datasheet (the robustness issue's
# tolerance bands, docs/populations.md), as fit coordinates: u = 1 is one tolerance.
MATERIAL_CANDIDATES = (
    _factor("C_A_Pa_per_K", 0.1), _factor("C_M_Pa_per_K", 0.1), _factor("H", 0.1),
    _factor("E_A_Pa", 0.1), _factor("E_M_Pa", 0.1), _log("gamma", 0.5),
    _log("n1", 0.1), _log("n2", 0.1), _log("n3", 0.1), _log("n4", 0.1),
    _factor("calibration_stress_Pa", 0.2, -2.5, 2.5),
    _factor("h0_W_per_m2K", 0.1, -4.0, 4.0), _factor("h1_W_per_m2K3", 0.1, -4.0, 4.0),
    _factor("rho_A0_ohm_m", 0.05), _factor("rho_M0_ohm_m", 0.05),
    _factor("rho_A1_ohm_m_per_K", 0.1), _factor("rho_M1_ohm_m_per_K", 0.1),
    _factor("wire_diameter_m", 0.025),
)
GEOMETRY_CANDIDATES = {
    "v-wire": (_factor("spring_stiffness_N_per_m", 0.05),
               FreeParameter("D1_m", "offset", 1e-3, -3.0, 3.0, unit="m")),
    "manipulator": (_factor("torsional_stiffness_N_m_per_rad", 0.05),
                    _factor("payload_mass_kg", 0.02), _factor("damping_N_m_s_per_rad", 0.2),
                    FreeParameter("unstretched_wire_length_m", "offset", 1e-3, -3.0, 3.0,
                                  unit="m")),
}
# a key the user may free that is not a default candidate: its fit coordinate
EXTRA = {
    "latent_heat_J_per_kg": _factor("latent_heat_J_per_kg", 0.2),
    "density_kg_per_m3": _factor("density_kg_per_m3", 0.05),
    "alpha_A_per_K": _factor("alpha_A_per_K", 0.2), "alpha_M_per_K": _factor("alpha_M_per_K", 0.2),
    "initial_stress_Pa": _factor("initial_stress_Pa", 0.05),
    "cv_A_J_per_m3K": _factor("cv_A_J_per_m3K", 0.1),
    "cv_M_J_per_m3K": _factor("cv_M_J_per_m3K", 0.1),
}


def temperature_parameters(base: Preset) -> tuple[FreeParameter, ...]:
    """The four transformation temperatures as 1 K offsets, bounded so that no trial can
    break their order (M_f < M_s < A_f, A_s < A_f): each moves at most half the gap to its
    neighbours, and at most 12 K."""
    t = {k: base[k] for k in TEMPERATURES}
    pairs = (("M_f_K", "M_s_K"), ("A_s_K", "A_f_K"), ("M_s_K", "A_f_K"))
    room = dict.fromkeys(TEMPERATURES, 12.0)
    for a, b in pairs:
        half = max((t[b] - t[a] - 0.2) / 2.0, 0.05)
        room[a], room[b] = min(room[a], half), min(room[b], half)
    return tuple(FreeParameter(k, "offset", 1.0, -room[k], room[k]) for k in TEMPERATURES)


# Keys that scale the stroke and R hardly shows: without the sensor they are not
# candidates (D37). Fitted on R alone, E_A's and the calibration stress's standard errors
# were 85-4600 tolerances; H's looked confident, but on the four wires of ten where it was
# kept it moved away from the truth (8-14 % off, the base 1-7 %).
STROKE_ONLY = ("H", "E_A_Pa", "calibration_stress_Pa")
# One reading of the full stroke (D38) tells one scale, the transformation strain's; it is
# set from the reading after the fit to R, which would otherwise pull it to R's model error.
STROKE_SCALE = "H"


def candidates(system: str, base: Preset, sensor: bool = True) -> list[FreeParameter]:
    """The default candidates of a system, those the base preset has a value for;
    ``sensor=False``: those the resistance can tell (no geometry, no STROKE_ONLY)."""
    spec = system_spec(system)
    out = list(temperature_parameters(base)) + list(MATERIAL_CANDIDATES)
    if sensor:
        out += list(GEOMETRY_CANDIDATES.get(spec.name, ()))
    else:
        out = [p for p in out if p.key not in STROKE_ONLY]
    return [p for p in out if p.key in base and base[p.key] != 0.0]


def parameters_for(keys: Sequence[str], system: str, base: Preset,
                   where: str = "--free") -> list[FreeParameter]:
    """The fit coordinates of the keys the user frees, with one error naming a key that is
    unknown, not numeric or without a base value."""
    known = {p.key: p for p in (*temperature_parameters(base), *MATERIAL_CANDIDATES,
                                *GEOMETRY_CANDIDATES.get(system_spec(system).name, ()))}
    known.update({k: v for k, v in EXTRA.items() if k not in known})
    out = []
    for key in keys:
        if key not in SCHEMA:
            from ..schema import close_match

            raise InputError(where, key, f"unknown preset key{close_match(key, SCHEMA)}")
        if key not in known:
            raise InputError(where, key, "cannot be fitted (valid: " + ", ".join(known) + ")")
        if key not in base or base[key] == 0.0:
            raise InputError(where, key, f"the base preset {base.name} has no non-zero value "
                             "to fit from")
        out.append(known[key])
    return out


def _noise_sd(y: np.ndarray, floor: float) -> float:
    """White-noise standard deviation from second differences (robust: median absolute
    deviation), so that the smooth signal does not count as noise."""
    d2 = y[2:] - 2.0 * y[1:-1] + y[:-2]
    mad = float(np.median(np.abs(d2 - np.median(d2))))
    return max(1.4826 * mad / math.sqrt(6.0), floor)


@dataclass
class CalibrationRun:
    """One run as the fit sees it (never its truth columns)."""

    source: str
    system: str
    rig: dict
    time_s: np.ndarray
    v_total: np.ndarray
    r: np.ndarray
    r_sd: np.ndarray
    y: np.ndarray | None  # the coordinate's sensor, zeroed on the first 0.5 s (None: R alone)
    y_sd: float
    temperature: np.ndarray | None
    temperature_sd: float
    zero: np.ndarray  # the samples of the zeroing window
    # without the sensor: one reading of the run's full stroke (its span: δ_max, θ_span)
    # and that reading's standard deviation (D38); None: not read
    stroke: float | None = None
    stroke_sd: float = math.nan

    @property
    def dt(self) -> float:
        return float(self.time_s[1] - self.time_s[0])

    @property
    def span(self) -> float:
        """The reference's span the errors are normalised by (δ_max, θ_span)."""
        if self.y is None:
            return math.nan if self.stroke is None else self.stroke
        return predicted_stroke(self.system, self.y)


def load_run(path_or_run, use_temperature: bool = True, source: str | None = None,
             use_sensor: bool = True, stroke: float | None = None,
             stroke_sd: float | None = None) -> CalibrationRun:
    """Read and check a calibration run; one error naming the run and what is wrong.
    ``use_sensor=False``: the coordinate's sensor is ignored (or absent) and the fit sees the
    resistance alone, with the thermocouple if the run has one (D37); ``stroke``: and one
    reading of the run's full stroke (the coordinate's SI unit: the largest displacement
    from rest, the range of the angle) with its standard deviation ``stroke_sd`` (default
    STROKE_READING_SD of the value, D38)."""
    run: RunData = path_or_run if isinstance(path_or_run, RunData) else read_run(path_or_run)
    src = source or str(path_or_run if not isinstance(path_or_run, RunData) else "run")
    if stroke is not None:
        stroke, stroke_sd = check_stroke_reading(stroke, stroke_sd, use_sensor)
    rig = check_rig_meta(run.rig, src)
    system = system_spec(rig["system"]).name
    coord = system_spec(system).coordinate
    f = run.frame
    if use_sensor and coord.sensor_column not in f:
        raise InputError(src, coord.sensor_column, f"the run has no {coord.sensor_column} "
                         f"column: calibration needs one run with the {coord.description} "
                         "measured, or --no-sensor to fit the resistance alone")
    if "sample_rate_Hz" not in rig:
        raise InputError(src, "rig.sample_rate_Hz", "missing value")
    t = f.time_s.to_numpy(float)
    if len(t) < MIN_SAMPLES or t[-1] - t[0] < MIN_DURATION_S:
        raise InputError(src, "time_s", f"too short to calibrate on: {len(t)} samples over "
                         f"{t[-1] - t[0]:.3g} s (at least {MIN_SAMPLES} samples over "
                         f"{MIN_DURATION_S:g} s, with a full heating and cooling)")
    dt = np.diff(t)
    period = 1.0 / float(rig["sample_rate_Hz"])
    if np.max(np.abs(dt - period)) > 0.01 * period:
        k = int(np.argmax(np.abs(dt - period)))
        raise InputError(src, "time_s", f"not sampled evenly at {rig['sample_rate_Hz']:g} Hz "
                         f"(step {dt[k]:.4g} s at {data_row(k + 1)}); resample the run first")
    zero = zero_window(t)
    y, y_sd = None, math.nan
    if use_sensor:
        y_raw = f[coord.sensor_column].to_numpy(float)
        if not np.all(np.isfinite(y_raw)):
            raise InputError(src, coord.sensor_column, "NaN in the sensor channel")
        y = y_raw - y_raw[zero].mean()
        span_ref = max(float(np.ptp(y)), 1e-12)
        y_sd = _noise_sd(y, 1e-6 * span_ref)
        if np.ptp(y) < STROKE_NOISE_RATIO * y_sd or np.ptp(y) < 1e-9:
            raise InputError(src, coord.sensor_column, f"no transformation in the data: the "
                             f"sensor moves {coord.shown(float(np.ptp(y)))}, within "
                             f"{STROKE_NOISE_RATIO:g} times its noise; heat the wire through "
                             "its transformation in the calibration run")
    v_t, v_r = f.v_total_V.to_numpy(float), f.v_r0_V.to_numpy(float)
    r = f.r_sma_ohm.to_numpy(float)
    r0 = float(rig.get("series_resistor_ohm", 5.0))
    r_sd = np.sqrt(resistance_variance(r0, v_t, v_r, float(rig.get("v_total_noise_V", 2e-3)),
                                       float(rig.get("v_r0_noise_V", 5e-4))))
    r_sd = np.maximum(r_sd, 1e-6 * float(np.median(r)))
    if not use_sensor:
        # R alone must show the transformation: its change well above its noise (D37)
        moved = float(np.ptp(lfilter(np.ones(9) / 9.0, [1.0], r)[8:]))
        if moved < STROKE_NOISE_RATIO * float(np.median(r_sd)):
            raise InputError(src, "r_sma_ohm", f"no transformation in the data: R moves "
                             f"{moved:.3g} Ω, within {STROKE_NOISE_RATIO:g} times its noise "
                             f"({float(np.median(r_sd)):.2g} Ω); heat the wire through its "
                             "transformation in the calibration run")
    temp, temp_sd = None, 1.0
    if use_temperature and "measured_temperature_K" in f:
        temp = f.measured_temperature_K.to_numpy(float)
        if not np.all(np.isfinite(temp)):
            raise InputError(src, "measured_temperature_K", "NaN in the thermocouple channel")
        temp_sd = _noise_sd(temp, 0.01)
    return CalibrationRun(src, system, rig, t, v_t, r, r_sd, y, y_sd, temp, temp_sd, zero,
                          stroke, math.nan if stroke is None else stroke_sd)


def zero_window(t: np.ndarray) -> np.ndarray:
    """The samples the rig zeroes its sensor on: the first ZERO_WINDOW_S of the run."""
    return t - t[0] < ZERO_WINDOW_S - 1e-9


# a calliper's or a protractor's reading of the full stroke: 1 % of it (D38)
STROKE_READING_SD = 0.01


def check_stroke_reading(stroke, stroke_sd, use_sensor: bool) -> tuple[float, float]:
    """The stroke reading and its standard deviation, checked (one error naming the
    flag)."""
    if use_sensor:
        raise InputError("--stroke", None, "only without the sensor (--no-sensor): the "
                         "sensor's channel already gives the stroke")
    stroke = float(stroke)
    if not (math.isfinite(stroke) and stroke > 0.0):
        raise InputError("--stroke", None, f"must be a positive number in the coordinate's "
                         f"SI unit (m, rad), got {stroke:g}")
    sd = STROKE_READING_SD * stroke if stroke_sd is None else float(stroke_sd)
    if not (math.isfinite(sd) and 0.0 < sd <= 0.5 * stroke):
        raise InputError("--stroke-sd", None, f"must be above 0 and at most half the stroke "
                         f"({0.5 * stroke:g}), got {sd:g}")
    return stroke, sd


def predicted_stroke(system: str, y: np.ndarray) -> float:
    """The full stroke of a zeroed coordinate as the reading and the errors' normalisation
    take it: the largest |x| (δ_max) or the range (θ_span)."""
    coord = system_spec(system).coordinate
    return float(np.ptp(y)) if coord.span == "range" else float(np.max(np.abs(y)))


@dataclass
class Prediction:
    y: np.ndarray
    r: np.ndarray
    temperature: np.ndarray
    states: np.ndarray


class ActuatorProblem:
    """The scaled residuals of a preset on the runs."""

    def __init__(self, runs: Sequence[CalibrationRun], base: Preset,
                 params: Sequence[FreeParameter], step_s: float = DEFAULT_STEP_S,
                 thermocouple_tau_s: float = THERMOCOUPLE_TAU_S):
        self.runs = list(runs)
        self.base = base
        self.params = list(params)
        self.step_s = float(step_s)
        self.tau = float(thermocouple_tau_s)
        self.spec = system_spec(self.runs[0].system)
        self.evaluations = 0
        self._inputs = [self._substep_inputs(r) for r in self.runs]
        self.size = sum((0 if r.y is None else r.y.size) + r.r.size
                        + (0 if r.temperature is None else r.r.size) for r in self.runs)

    def _substep_inputs(self, run: CalibrationRun):
        m = max(1, int(math.ceil(run.dt / self.step_s - 1e-9)))
        frac = np.arange(1, m + 1) / m
        v = run.v_total
        # step k -> k+1 of the truth uses the supply at t_{k+1} (backward Euler)
        sub = (v[:-1, None] + (v[1:] - v[:-1])[:, None] * frac[None, :]).ravel()
        return m, np.ascontiguousarray(sub)

    @property
    def offsets(self) -> list[FreeParameter]:
        """One nuisance coordinate per run with its sensor: the sensor's zero. The rig
        zeroes it on the mean of a few samples at rest, so every sample of the run shares
        that mean's noise (a common offset that would otherwise bias the stroke, H, by
        several standard errors); u = 1 is the sensor's noise."""
        return [FreeParameter(f"zero offset of run {k + 1}", "offset", run.y_sd, -50.0, 50.0,
                              unit="sensor")
                for k, run in enumerate(self.runs) if run.y is not None]

    def run_zeros(self, zeros) -> list[float]:
        """Each run's sensor zero (its unit) from the offsets' coordinates (0 without a
        sensor)."""
        values, it = [], iter([] if zeros is None else zeros)
        for run in self.runs:
            values.append(0.0 if run.y is None else float(next(it, 0.0)) * run.y_sd)
        return values

    @property
    def coords(self) -> list[FreeParameter]:
        """The fit's coordinates: the preset's free keys, then the runs' sensor zeros."""
        return self.params + self.offsets

    def preset(self, u: np.ndarray, base: Preset | None = None) -> Preset:
        base = base or self.base
        changed = {p.key: p.value(base[p.key], float(x)) for p, x in
                   zip(self.params, u[: len(self.params)], strict=True)}
        return base.with_overrides(changed, where="calibration trial")

    def predict(self, preset: Preset, k: int) -> Prediction:
        run = self.runs[k]
        m, volts = self._inputs[k]
        rig = run.rig
        act = self.spec.actuator.from_preset(
            preset, ambient_temperature=rig.get("ambient_temperature_K"),
            series_resistor=float(rig.get("series_resistor_ohm", 5.0)),
            model=rig.get("model") or "modified", hardening=rig.get("hardening"),
            yield_function=rig.get("yield"), tolerances=PRECISE_TOLERANCES)
        states = act.simulate(volts, run.dt / m, mode=W.INPUT_TOTAL)
        s = states[::m]
        x = s[:, W.W_X]
        temp = s[:, K.S_T]
        if self.tau > 0:
            a = math.exp(-run.dt / m / self.tau)
            full = states[:, K.S_T]
            lagged = lfilter([1.0 - a], [1.0, -a], full, zi=[a * full[0]])[0]
            temp = lagged[::m]
        return Prediction(x - x[run.zero].mean(), s[:, W.W_R], temp, s)

    def residuals_of(self, preset: Preset, zeros: np.ndarray | None = None) -> np.ndarray:
        out = []
        for k, (run, zero) in enumerate(zip(self.runs, self.run_zeros(zeros), strict=True)):
            p = self.predict(preset, k)
            if run.y is not None:
                out.append((p.y + zero - run.y) / run.y_sd)
            out.append((p.r - run.r) / run.r_sd)
            if run.temperature is not None:
                out.append((p.temperature - run.temperature) / run.temperature_sd)
        return np.concatenate(out)

    def __call__(self, u: np.ndarray, base: Preset | None = None) -> np.ndarray:
        self.evaluations += 1
        try:
            n = len(self.params)
            r = self.residuals_of(self.preset(u[:n], base), u[n:])
        except (ReturnMappingError, SmasenseError, FloatingPointError):
            return np.full(self.size, 1e3)  # a trial the model cannot run: rejected
        if not np.all(np.isfinite(r)):
            return np.full(self.size, 1e3)
        return r


@dataclass
class CalibrationResult:
    base: Preset
    preset: Preset  # the fitted preset (base with the fitted values and the chosen form)
    summary: FitSummary
    runs: list[CalibrationRun]
    problem: ActuatorProblem
    forms: list[dict] = field(default_factory=list)  # each model form tried, with its cost
    metrics: dict = field(default_factory=dict)
    seconds: float = 0.0

    def predictions(self) -> list[Prediction]:
        """The fitted model on each run, its sensor's zero included."""
        zeros = self.summary.extra.get("sensor_zero", [0.0] * len(self.runs))
        out = []
        for k, run in enumerate(self.runs):
            p = self.problem.predict(self.preset, k)
            out.append(p if run.y is None else dataclasses.replace(p, y=p.y + zeros[k]))
        return out


def _forms(base: Preset, switches: Sequence[str]) -> list[dict]:
    forms = [{}]
    for key in switches:
        own = bool(base.get(key, False))
        forms = [{**f, key: v} for f in forms for v in (own, not own)]
    return forms


def _global_start(problem: ActuatorProblem, base: Preset) -> tuple[np.ndarray, float]:
    """The best common shift of the transformation temperatures on a grid (the cost is
    multimodal in them: a wrong start locks onto the wrong part of a loop)."""
    n = len(problem.coords)
    best_u, best = np.zeros(n), math.inf
    idx = [i for i, p in enumerate(problem.params) if p.key in TEMPERATURES]
    shifts = SHIFT_GRID_K if idx else (0.0,)
    for shift in shifts:
        u = np.zeros(n)
        for i in idx:
            p = problem.params[i]
            u[i] = min(max(shift / p.scale, p.lo), p.hi)
        r = problem(u, base)
        cost = 0.5 * float(r @ r)
        if cost < best:
            best_u, best = u, cost
    return best_u, best


def calibrate_actuator(runs: Sequence[CalibrationRun], base: Preset,
                       free: Sequence[str] | None = None, switches: Sequence[str] = SWITCHES,
                       among: Sequence[str] | None = None,
                       sd_limit: float = SD_LIMIT, step_s: float = DEFAULT_STEP_S,
                       thermocouple_tau_s: float = THERMOCOUPLE_TAU_S,
                       progress: Callable[[int, str], None] | None = None
                       ) -> CalibrationResult:
    """Fit ``base`` to the runs. ``free``: the keys to fit (None: the candidates the data
    identify, of ``among`` or by default every candidate of the system); ``switches``:
    model forms to choose between by their cost."""
    t0 = time.perf_counter()
    systems = {r.system for r in runs}
    if len(systems) != 1:
        raise InputError("calibrate", "runs", f"runs of different systems: {sorted(systems)}")
    system = systems.pop()
    if len({r.y is None for r in runs}) != 1:
        raise InputError("calibrate", "runs", "runs with and without their sensor: fit them "
                         "all with it, or all on R alone")
    base.require(system_spec(system).actuator.REQUIRED, f"the {system}")
    if free is not None:
        params = parameters_for(free, system, base)
    elif among is not None:
        params = parameters_for(among, system, base, where="candidates")
    else:
        params = candidates(system, base, sensor=runs[0].y is not None)
    read = [k for k, r in enumerate(runs) if r.stroke is not None]
    if read and (read != [0] or STROKE_SCALE in [p.key for p in params]):
        raise InputError("--stroke", None, f"sets {STROKE_SCALE} from a reading on the first "
                         f"run alone: leave {STROKE_SCALE} out of --free")
    # the search (global stage, model forms, identifiability) at the sample period, five
    # times cheaper; then the chosen form refined at ``step_s`` from there
    coarse_step = max(step_s, max(r.dt for r in runs))
    problem = ActuatorProblem(runs, base, params, coarse_step, thermocouple_tau_s)
    fine = (problem if coarse_step <= step_s else
            ActuatorProblem(runs, base, params, step_s, thermocouple_tau_s))

    def tick(status):
        def call(n):
            if progress is not None:
                progress(problem.evaluations + (fine.evaluations if fine is not problem
                                                else 0), status)
        return call

    forms = []
    best = None
    for form in _forms(base, [s for s in switches if s in SCHEMA]):
        fbase = base.with_overrides(form, where="model form") if form else base
        u0, _ = _global_start(problem, fbase)
        problem.base = fbase
        fit = local_fit(problem, problem.coords, u0, callback=tick("searching"))
        forms.append({**form, "cost": fit.cost})
        if best is None or fit.cost < best[1].cost:
            best = (fbase, fit)
    fbase, fit = best
    keys = [p.key for p in problem.coords]
    zeros = [p.key for p in problem.offsets]
    kept, dropped = keys, {}
    if free is None:
        kept, dropped = select_identifiable(keys, fit.jacobian, fit.residuals, sd_limit,
                                            keep=zeros)
    # the unidentifiable fixed at their base values, the rest fitted again
    sub = [p for p in params if p.key in kept]
    fine.base, fine.params = fbase, sub
    u_sub = np.array([fit.u[keys.index(p.key)] for p in fine.coords])
    if dropped or fine is not problem:
        fit = local_fit(fine, fine.coords, u_sub, callback=tick("refining"))
    searched = problem.evaluations if fine is not problem else 0
    params, problem = sub, fine
    a = analyse([p.key for p in problem.coords], fit.jacobian, fit.residuals)
    n = len(params)
    preset = problem.preset(fit.u[:n], fbase)
    values, errors = {}, {}
    for p, u, sd in zip(params, fit.u[:n], a.sd_u[:n], strict=True):
        values[p.key] = preset[p.key]
        errors[p.key] = abs(p.slope(fbase[p.key], float(u))) * float(sd)
    evaluations = problem.evaluations + searched
    summary = FitSummary(values, errors, {k: fbase[k] for k in dropped}, dropped,
                         a.correlation[:n, :n], a.singular_values, a.reduced_chi2,
                         fit.cost, evaluations,
                         extra={"sd_u": dict(zip(values, a.sd_u[:n].tolist(), strict=True)),
                                "sensor_zero": problem.run_zeros(fit.u[n:]),
                                             "tolerance": {p.key: p.tolerance
                                                           for p in params}})
    result = CalibrationResult(base, preset, summary, list(runs), problem, forms)
    if read:
        _scale_to_the_stroke(result)
    result.metrics = fit_metrics(result, a)
    result.metrics["sd_limit"] = sd_limit
    stroke = result.metrics["stroke_tolerance"]
    result.preset = result.preset.with_overrides({"stroke_tolerance": stroke},
                                                 where="calibration")
    result.seconds = time.perf_counter() - t0
    result.metrics["seconds"] = result.seconds
    return result


def sensorless_stroke_tolerance(base) -> float:
    """The band's stroke term after a fit on R alone (D37, D42): R cannot tell the stroke's
    scale, so the datasheet's spread (STROKE_TOLERANCE) stays; a base's wider tolerance (the
    manipulator's 1.0) stood for the keys R does tell, which the fit has just fitted; a
    narrower one (a base calibrated with its sensor) is kept."""
    return min(float(base.get("stroke_tolerance", STROKE_TOLERANCE)), STROKE_TOLERANCE)


def _scale_to_the_stroke(result: CalibrationResult, iterations: int = 8) -> None:
    """STROKE_SCALE set so that the fitted model's stroke on the first run is the reading
    (D38): a secant in H, the rest as fitted to R; its standard error is the reading's
    through the stroke's slope in H. The correlations get H's row, zero: H is set given
    the others."""
    problem, run, key = result.problem, result.runs[0], STROKE_SCALE
    base_h = float(result.preset[key])

    def stroke_at(h: float) -> float:
        problem.evaluations += 1
        preset = result.preset.with_overrides({key: h}, where="stroke reading")
        return predicted_stroke(run.system, problem.predict(preset, 0).y)

    shown = system_spec(run.system).coordinate.shown
    h0, s0 = base_h, stroke_at(base_h)
    h1 = base_h * run.stroke / max(s0, 1e-12)  # the stroke is about proportional to H
    for _ in range(iterations):
        if not (0.5 * base_h <= h1 <= 1.5 * base_h):
            raise InputError(run.source, "--stroke", f"the reading {shown(run.stroke, 3)} "
                             f"needs {key} {h1 / base_h:.2f} times the base's (fitted stroke "
                             f"{shown(s0, 3)}): check the reading and its unit (SI: m, rad)")
        s1 = stroke_at(h1)
        slope = (s1 - s0) / (h1 - h0) if h1 != h0 else s1 / h1
        if abs(s1 - run.stroke) <= 1e-5 * run.stroke:
            break
        h0, s0, h1 = h1, s1, h1 + (run.stroke - s1) / slope
    else:
        raise InputError(run.source, "--stroke", f"no {key} gives the reading "
                         f"{shown(run.stroke, 3)} within 1e-5 in {iterations} steps (last "
                         f"{shown(s1, 3)})")
    result.preset = result.preset.with_overrides({key: h1}, where="stroke reading")
    s = result.summary
    s.values[key] = h1
    s.std_errors[key] = run.stroke_sd / abs(slope)
    n = s.correlation.shape[0]
    corr = np.eye(n + 1)
    corr[:n, :n] = s.correlation
    s.correlation = corr
    coord = next(c for c in MATERIAL_CANDIDATES if c.key == key)
    s.extra.setdefault("sd_u", {})[key] = s.std_errors[key] / abs(coord.slope(base_h, 0.0))
    s.extra.setdefault("tolerance", {})[key] = coord.tolerance


def fit_metrics(result: CalibrationResult, a) -> dict:
    """Per run and channel: RMS and largest misfit; the stroke's relative uncertainty the
    estimators add to their band (D29): the fit's own misfit of the coordinate and the
    parameters' uncertainty propagated to it, relative to the span."""
    runs, preds = result.runs, result.predictions()
    per_run, rel_misfit = [], []
    for run, p in zip(runs, preds, strict=True):
        row = {"run": run.source, "samples": int(run.r.size)}
        if run.y is not None:
            e_y = p.y - run.y
            row.update({"rms_output": float(np.sqrt(np.mean(e_y ** 2))),
                        "max_output": float(np.max(np.abs(e_y))),
                        "rms_pct": 100 * float(np.sqrt(np.mean(e_y ** 2))) / run.span,
                        "output_noise": run.y_sd})
            rel_misfit.append(max(row["rms_output"] ** 2 - run.y_sd ** 2, 0.0)
                              / run.span ** 2)
        row.update({"rms_r_ohm": float(np.sqrt(np.mean((p.r - run.r) ** 2))),
                    "max_r_ohm": float(np.max(np.abs(p.r - run.r)))})
        if run.temperature is not None:
            e_t = p.temperature - run.temperature
            row["rms_temperature_K"] = float(np.sqrt(np.mean(e_t ** 2)))
            row["max_temperature_K"] = float(np.max(np.abs(e_t)))
        per_run.append(row)
    run0 = runs[0]
    if run0.y is not None:
        # the parameters' uncertainty propagated to the first run's coordinate (its rows of
        # J are the first y.size rows, scaled by the sensor's noise)
        jy = a.jacobian[: run0.y.size] * run0.y_sd
        cov = np.where(np.isfinite(a.covariance_u), a.covariance_u, 0.0)
        var = np.einsum("ij,jk,ik->i", jy, cov, jy) if jy.size else np.zeros(1)
        rel_param = float(np.mean(var)) / run0.span ** 2
        stroke = math.sqrt(float(np.mean(rel_misfit)) + rel_param)
    elif run0.stroke is not None:
        # the stroke is the reading's (D38): its relative uncertainty goes in the band
        per_run[0].update({"stroke_read": run0.stroke, "stroke_sd": run0.stroke_sd,
                           "stroke_fitted": predicted_stroke(run0.system, preds[0].y)})
        stroke = run0.stroke_sd / run0.stroke
    else:
        stroke = sensorless_stroke_tolerance(result.base)
    return {"runs": per_run, "reduced_chi2": a.reduced_chi2, "dof": a.dof,
            "cost": result.summary.cost, "evaluations": result.summary.evaluations,
            "stroke_tolerance": float(f"{min(max(stroke, 1e-4), 1.0):.4g}"),
            "sd_limit": result.metrics.get("sd_limit", SD_LIMIT),
            "smasense": __version__}
