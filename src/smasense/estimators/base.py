"""One interface for every estimator: online (one ``step`` per sample, or the ``filter``
iterator) and batch over a run file.

Per sample an estimator gives the mean of its state (temperature, stress, and h where it
is estimated), the system's output -- the V-wire's displacement δ (from σ through the
equilibrium 3.28) or the manipulator's link angle θ (through the equation of motion) --, their
standard deviations, the log-likelihood increment of the measurement and, for particle
filters, the effective sample size. The model comes from the run's rig metadata
(:class:`~smasense.estimators.model.FilterModel`); truth columns are dropped before an
estimator sees the run.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..experiments.runfile import RunData
from ..sensors import sample_resistance_variance
from ..systems.coupled import W_X
from .model import FilterModel, check_inputs

# The spread of a real wire's full stroke against its preset's (relative std, D28): 0.061
# over 60 wires of the ``tolerance`` population drawn with seed 123 (never the seed the
# robustness table is judged on), from H, the moduli, C_A/C_M, the spring and D1 -- what
# the resistance cannot tell.
STROKE_TOLERANCE = 0.06


@dataclass
class StepEstimate:
    """One sample's estimate. ``output`` is the system's coordinate (its registry spec says
    which: δ in metres for the V-wire, θ in radians for the manipulator); the estimate
    tables name it by the coordinate (``delta_m``, ``theta_rad``)."""

    time_s: float
    output: float
    output_std: float
    temperature_K: float
    temperature_std: float
    stress_Pa: float
    stress_std: float
    h_W_m2K: float = float("nan")
    h_std: float = float("nan")
    loglik: float = 0.0
    ess: float = float("nan")
    resampled: bool = False
    recovered: bool = False
    output_prior: float = float("nan")  # the a-priori output of the time update (Gaussian)


@dataclass
class EstimateResult:
    """A whole run's estimates, one row per sample, with what produced them."""

    frame: pd.DataFrame
    estimator: str
    seconds: float
    meta: dict = field(default_factory=dict)

    @property
    def loglik(self) -> float:
        return float(self.frame["loglik"].sum())


def rest_samples(time_s: np.ndarray, v_total: np.ndarray, max_s: float) -> int:
    """How many leading samples the actuator is at rest in its initial state: the supply
    still at its first level (within 2 % + 20 mV, well inside the noise of the channel and
    well below any heating step), for at most ``max_s``; at least one sample."""
    moved = np.abs(v_total - v_total[0]) > 0.02 * abs(v_total[0]) + 0.02
    moved |= time_s > time_s[0] + max_s
    first = int(np.argmax(moved)) if moved.any() else len(v_total)
    # the last samples before the supply moves can already see the edge: leave them out
    return max(1, first - 1)


def widen_by_gap(est: StepEstimate, weight: float, output: float, temperature_K: float,
                 stress_Pa: float) -> StepEstimate:
    """The reported variance of δ (θ), T and σ plus ``weight`` × the squared gap to a second
    hypothesis of them (an open loop, D61): the band spans where R has pulled the filter
    away from it. The mean is not changed."""
    k = math.sqrt(weight)
    est.output_std = math.hypot(est.output_std, k * (est.output - output))
    est.temperature_std = math.hypot(est.temperature_std, k * (est.temperature_K - temperature_K))
    est.stress_std = math.hypot(est.stress_std, k * (est.stress_Pa - stress_Pa))
    return est


class Estimator(ABC):
    """Base class: subclasses implement ``reset``, ``_current`` and ``_step``.

    A subclass sets its own attributes in its ``__init__`` before or after calling this
    one, as it likes: nothing is reset until the estimator is first used (``current``,
    ``step``, ``update``, ``filter``, ``run``), so the set-up never depends on that order.
    """

    name = "estimator"
    estimates_h = False
    reports_prior = False  # the Gaussian filters report the a-priori output of each step

    calibration_max_s = 10.0  # the longest leading rest period used to scale R (see model)
    default_model_noise_ohm = 0.05
    # What R cannot tell (D28): the stroke of a real wire against its preset's, relative
    # std. It widens the reported band of the output by stroke_tolerance x |x - x_0|; 0 for
    # a wire whose preset is known to be right (its own calibrated preset).
    stroke_tolerance = STROKE_TOLERANCE

    def __init__(self, model: FilterModel, calibrate: bool = True,
                 model_noise_ohm: float | None = None):
        self.model_noise_ohm = (self.default_model_noise_ohm if model_noise_ohm is None
                                else float(model_noise_ohm))
        self.model = model
        self.nominal_model = model
        self.calibrate = calibrate
        self.time = 0.0
        self._ready = False
        if model.stroke_tolerance is not None:  # the preset's, a calibrated one's (D29)
            self.stroke_tolerance = model.stroke_tolerance

    def _ensure_ready(self) -> None:
        if not self._ready:
            self.reset()
            self._ready = True

    @property
    def _x0(self) -> float:
        """The output at the known initial state (δ_0 = 0, θ_0)."""
        return self.model.initial_state.item(W_X)  # (a float: no numpy scalar per sample)

    def calibrate_resistance(self, r_rest: np.ndarray) -> None:
        """Scale the model's resistance to the run's measured R at rest (the known initial
        state); then back to that initial state."""
        self.model = self.nominal_model.calibrated(np.asarray(r_rest, float))
        self.reset()
        self._ready = True

    @abstractmethod
    def reset(self) -> None:
        """Back to the known initial state (T_i, σ_i) of the actuator."""

    @abstractmethod
    def _step(self, v_sma: float, r_sma: float, var_r: float) -> StepEstimate:
        """Advance one sample period with input V_SMA and measurement R_sma."""

    @abstractmethod
    def _current(self) -> StepEstimate:
        """The estimate at the current time."""

    def beliefs(self, members: int) -> list[tuple[np.ndarray, np.ndarray, float]] | None:
        """Representative states of the current posterior, for a controller that predicts
        with the model (``control.MPC``): ``members`` tuples of (the packed material
        parameters of that member's model, its full system state, its h scale c or NaN).
        None where the estimator holds no model state (a signal model, the LSTM)."""
        return None

    def current(self) -> StepEstimate:
        """The estimate at the current time (before any step: the initial state)."""
        self._ensure_ready()
        return self._current()

    def measurement_variance(self, v_sma: float, r_sma: float, v_t: float | None = None,
                             v_r: float | None = None) -> float:
        """Var(R_sma) of a sample: the divider channels' noise at V_t and V_r (without them,
        at V_t = V_SMA (1 + R0/R)) plus this estimator's model-error floor."""
        if v_t is None or v_r is None:
            i = v_sma / r_sma
            v_r = i * self.model.r0
            v_t = v_sma + v_r
        m = self.model
        return sample_resistance_variance(m.r0, float(v_t), float(v_r), m.v_total_noise,
                                          m.v_r0_noise) + self.model_noise_ohm**2

    def update(self, v_sma: float, r_sma: float, var_r: float) -> StepEstimate:
        """Advance one sample period with a measurement of known variance (what ``step``
        does after :meth:`measurement_variance`; a companion filter is driven by it)."""
        self._ensure_ready()
        self.time += self.model.dt
        est = self._step(float(v_sma), float(r_sma), float(var_r))
        est.time_s = self.time
        if self.stroke_tolerance > 0.0:
            moved = self.stroke_tolerance * abs(est.output - self._x0)
            est.output_std = math.hypot(est.output_std, moved)
        return est

    def step(self, v_sma: float, r_sma: float, v_t: float | None = None,
             v_r: float | None = None) -> StepEstimate:
        """One online step. With the divider channels V_t and V_r the measurement noise is
        that of the rig at this sample; without them, that of V_t = V_SMA (1 + R0/R)."""
        return self.update(v_sma, r_sma, self.measurement_variance(v_sma, r_sma, v_t, v_r))

    def filter(self, run: RunData) -> Iterator[StepEstimate]:
        """Online over a run: yields the estimate at every sample (memory does not grow)."""
        f = run.without_truth().frame
        v_sma = f.v_sma_V.to_numpy(float)
        r_sma = f.r_sma_ohm.to_numpy(float)
        check_inputs(v_sma, r_sma)
        v_t = f.v_total_V.to_numpy(float)
        v_r = f.v_r0_V.to_numpy(float)
        if self.calibrate:
            n = rest_samples(f.time_s.to_numpy(float), v_t, self.calibration_max_s)
            self.calibrate_resistance(r_sma[:n])
        # the samples as Python floats: the per-sample path does scalar arithmetic, where a
        # numpy scalar costs several times a float (issue 15; the same values)
        v_sma, r_sma, v_t, v_r = v_sma.tolist(), r_sma.tolist(), v_t.tolist(), v_r.tolist()
        self.reset()
        self._ready = True
        t0 = float(f.time_s.iloc[0])
        self.time = t0
        first = self.current()
        first.time_s = t0
        if self.reports_prior:  # at the start the prior is the known initial state
            first.output_prior = first.output
        yield first
        for k in range(1, len(f)):
            yield self.step(v_sma[k], r_sma[k], v_t[k], v_r[k])

    def run(self, run: RunData) -> EstimateResult:
        """Batch over a run file; the estimate table has one row per sample."""
        t0 = time.perf_counter()
        rows = [e.__dict__.copy() for e in self.filter(run)]
        seconds = time.perf_counter() - t0
        frame = pd.DataFrame(rows)
        name, prior = self.model.output_column, self.model.prior_column
        out = pd.DataFrame({
            "time_s": frame.time_s,
            name: frame.output, f"{name}_std": frame.output_std,
            "temperature_K": frame.temperature_K, "temperature_K_std": frame.temperature_std,
            "stress_Pa": frame.stress_Pa, "stress_Pa_std": frame.stress_std,
        })
        if self.estimates_h:
            out["h_W_m2K"] = frame.h_W_m2K
            out["h_W_m2K_std"] = frame.h_std
        if self.reports_prior:
            out[prior] = frame.output_prior
        out["loglik"] = frame.loglik
        if not frame.ess.isna().all():
            out["ess"] = frame.ess
            out["resampled"] = frame.resampled
            out["recovered"] = frame.recovered
        return EstimateResult(out, self.name, seconds, self.describe())

    def describe(self) -> dict:
        return {"estimator": self.name, "preset": self.model.preset_name,
                **({"preset_file": self.model.preset_origin} if self.model.preset_origin
                   else {}),
                "sample_period_s": self.model.dt,
                "resistance_scale": self.model.resistance_scale,
                "model_noise_ohm": self.model_noise_ohm,
                "stroke_tolerance": self.stroke_tolerance}


class SignalEstimator(Estimator):
    """An estimator that maps the signals (V_SMA, R_sma) to the output with no measurement
    model -- a trained network, a fitted map: ``feed(v_sma, r_sma, time_s)`` is its step;
    the measurement variance and the divider channels are not used, nothing is calibrated.
    The filter model, where given, is the run's (its system, its sample period)."""

    def __init__(self, model: FilterModel | None = None):
        self.model = model
        self.time = 0.0
        self._ready = False

    @abstractmethod
    def feed(self, v_sma: float, r_sma: float, time_s: float | None = None) -> StepEstimate:
        """One sample (at ``time_s``, else one sample period after the last)."""

    def _step(self, v_sma: float, r_sma: float, var_r: float) -> StepEstimate:
        return self.feed(v_sma, r_sma)

    def update(self, v_sma: float, r_sma: float, var_r: float = 0.0) -> StepEstimate:
        """One sample period on; the variance is not used."""
        self._ensure_ready()
        return self._step(v_sma, r_sma, var_r)

    def step(self, v_sma: float, r_sma: float, v_t: float | None = None,
             v_r: float | None = None, time_s: float | None = None) -> StepEstimate:
        """One online step; the divider channels are not needed."""
        self._ensure_ready()
        return self.feed(v_sma, r_sma, time_s)


def errors_against_truth(result: EstimateResult, run: RunData) -> dict | None:
    """RMS and maximum error of the output (true root mean square, D1) against the run's
    reference (truth, else the rig's sensor of the coordinate: laser, encoder).

    In the coordinate's unit (``rms_m``, ``rms_rad``), its display unit (``rms_mm``,
    ``rms_deg``) and in % of its span (``rms_pct``): δ_max, the largest displacement of the
    reference, for the V-wire; θ_span, its range of angles, for the manipulator
    (the system's :class:`~smasense.systems.registry.Coordinate` says which).
    """
    from ..systems import system_spec

    coord = system_spec(run.system).coordinate
    f = run.frame
    for ref_col in (coord.truth_column, coord.sensor_column):
        if ref_col in f:
            break
    else:
        return None
    ref = pd.to_numeric(f[ref_col], errors="coerce").to_numpy(float)
    if not np.all(np.isfinite(ref)):  # no metric is better than "RMS nan" (D20)
        from ..errors import InputError, data_row

        row = int(np.argmax(~np.isfinite(ref)))
        raise InputError("run", ref_col, f"NaN or non-numeric value at {data_row(row)}: the errors "
                         "against it cannot be computed")
    err = result.frame[coord.column].to_numpy(float) - ref
    rms = float(np.sqrt(np.mean(err**2)))
    mx = float(np.max(np.abs(err)))
    span = coord.span_of(ref)
    still = span < coord.still_below
    out = {f"rms_{coord.unit}": rms, f"max_{coord.unit}": mx,
           f"rms_{coord.display_unit}": rms * coord.display_scale,
           f"max_{coord.display_unit}": mx * coord.display_scale,
           f"{coord.span_label}_{coord.unit}": span,
           # an actuator that never moves has no stroke to relate the error to: no % figure
           "rms_pct": None if still else 100 * rms / span,
           "max_pct": None if still else 100 * mx / span}
    if still:
        out["pct_note"] = f"{ref_col} does not move: no % figure"
    out["coverage_2sigma"] = band_coverage(result.frame, coord.column, ref)
    out.update(seconds=result.seconds, reference=ref_col)
    return out


def band_coverage(frame: pd.DataFrame, column: str, reference: np.ndarray) -> float | None:
    """How often the estimate's ±2σ band holds the reference (share of samples); None for
    an estimator that gives no σ. A band that means what it says holds it about 95 % of
    the time."""
    std = f"{column}_std"
    if std not in frame:
        return None
    sd = frame[std].to_numpy(float)
    if not np.all(np.isfinite(sd)):
        return None
    err = frame[column].to_numpy(float) - reference
    return float(np.mean(np.abs(err) <= 2.0 * sd))
