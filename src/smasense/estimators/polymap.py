"""The empirical resistance-to-position map: the baseline the study argues against
(Sec. 3.1, "empirical methodologies ... requiring experimentally derived polynomial
relations") and what SMA actuator firmware still does (D26).

A map is fitted once on a run with a laser (``smasense calibrate-map``) and then gives the
coordinate (δ, or θ) from the resistance alone:

- **smoothing** as firmware does: a first-order low-pass of R_sma (and of the power) with
  time constant ``smoothing_s`` (an exponential moving average, causal, one multiply-add per
  sample);
- **static**: δ = p(r), a polynomial of degree ``degree`` in the normalised smoothed
  resistance r = (R_s - R_c) / R_w;
- **power**: δ = p(r, u), a polynomial of total degree ``degree`` in r and the normalised
  smoothed wire power u = (P_s - P_c) / P_w, P = V_SMA² / R_sma (which carries the
  temperature the resistance alone cannot separate from the phase);
- **hysteretic**: two polynomials in r, one for heating (R falling: austenite forming) and
  one for cooling (R rising); the branch switches once the smoothed R has moved
  ``switch_band_ohm`` back from its last extreme, and holds otherwise.

A map file (TOML) holds these settings, the normalisation and the coefficients per branch;
three keys are optional: ``switch_band_ohm`` (absent: no band, the branch switches at the
first sample back from an extreme), ``p_center_W`` and ``p_scale_W`` (absent: 0 W and 1 W,
u = P itself).

The uncertainty reported is the fit's residual RMS on the branch in use: what the map knows
about its own error on the calibration run, nothing more (the baseline's honesty is judged
like any estimator's, by how often ±2σ holds the truth).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .. import schema as S
from ..errors import InputError, data_row
from ..experiments.runfile import RunData
from ..systems import check_system, system_spec
from .base import EstimateResult, SignalEstimator, StepEstimate
from .model import FilterModel, check_inputs

MAP_FORMAT = "smasense-poly-map/1"
VARIANTS = ("static", "power", "hysteretic")
BRANCHES = {"static": ("all",), "power": ("all",), "hysteretic": ("heating", "cooling")}
HEATING, COOLING = 0, 1
DEFAULT_DEGREE = 3
DEFAULT_SMOOTHING_S = 0.1  # two samples at the study's 20 Hz: the noise halves, little lag
# the branch switches once R has come back 2 % of the calibration run's span from its extreme
DEFAULT_SWITCH_FRACTION = 0.02
NOISE_BANDS = 6.0  # ... and at least six times the smoothed R's noise (no chatter at rest)
MIN_SAMPLES_PER_TERM = 5


def noise_of(x: np.ndarray) -> float:
    """The sample-to-sample noise of a signal: the MAD of its first differences (robust to
    the signal's own slope) over √2."""
    d = np.diff(np.asarray(x, float))
    if d.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2))


def exponents(variant: str, degree: int) -> list[tuple[int, int]]:
    """The monomials r^i u^j of a variant: (i, j) pairs, constant first."""
    if variant == "power":
        return [(i, d - i) for d in range(degree + 1) for i in range(d, -1, -1)]
    return [(i, 0) for i in range(degree + 1)]


def design(r: np.ndarray, u: np.ndarray | None, terms: list[tuple[int, int]]) -> np.ndarray:
    u = np.zeros_like(r) if u is None else u
    return np.column_stack([r**i * u**j for i, j in terms])


def smooth(x: np.ndarray, dt: float, tau: float) -> np.ndarray:
    """The causal first-order low-pass a firmware runs (starts at the first sample)."""
    x = np.asarray(x, float)
    if tau <= 0.0 or x.size == 0:
        return x.copy()
    a = dt / (tau + dt)
    out = np.empty_like(x)
    acc = x[0]
    for k, v in enumerate(x):
        acc += a * (v - acc)
        out[k] = acc
    return out


def wire_power(v_sma: np.ndarray, r_sma: np.ndarray) -> np.ndarray:
    return np.asarray(v_sma, float) ** 2 / np.asarray(r_sma, float)


class BranchTracker:
    """Heating or cooling from the smoothed resistance, as a Schmitt trigger on its
    excursion: heating (R falling) follows the running minimum and turns to cooling once R
    has risen ``band_ohm`` above it; cooling follows the running maximum and turns to
    heating once R has fallen ``band_ohm`` below it. A rate threshold would chatter on the
    noise of a sample-to-sample difference."""

    def __init__(self, band_ohm: float, branch: int = COOLING):
        self.band = band_ohm
        self.branch = branch
        self._extreme: float | None = None

    def __call__(self, r_smooth: float) -> int:
        if self._extreme is None:
            self._extreme = r_smooth
        elif self.branch == HEATING:
            if r_smooth > self._extreme + self.band:
                self.branch, self._extreme = COOLING, r_smooth
            else:
                self._extreme = min(self._extreme, r_smooth)
        else:
            if r_smooth < self._extreme - self.band:
                self.branch, self._extreme = HEATING, r_smooth
            else:
                self._extreme = max(self._extreme, r_smooth)
        return self.branch


def branches_of(r_smooth: np.ndarray, band_ohm: float) -> np.ndarray:
    tracker = BranchTracker(band_ohm)
    return np.array([tracker(float(r)) for r in r_smooth], dtype=np.int8)


def _branch_check(v):
    return None if isinstance(v, dict) else "must be a table"


MAP_SPEC = S.Table({
    "format": S.string((MAP_FORMAT,), required=True),
    "system": S.Field("string", required=True, check=check_system),
    "variant": S.string(VARIANTS, required=True),
    "degree": S.integer(1, 9, required=True),
    "smoothing_s": S.number(0.0, 3600.0, required=True),
    "switch_band_ohm": S.number(0.0, 1e6, default=0.0),
    "r_center_ohm": S.number(0.0, 1e6, lo_open=True, required=True),
    "r_scale_ohm": S.number(0.0, 1e6, lo_open=True, required=True),
    "p_center_W": S.number(0.0, 1e6, default=0.0),
    "p_scale_W": S.number(0.0, 1e6, lo_open=True, default=1.0),
    "coefficients": S.Field("any", required=True, check=_branch_check),
    "residual_rms": S.Field("any", required=True, check=_branch_check),
    "fit": S.Field("any", check=_branch_check, default={}),
})


@dataclass(frozen=True)
class PolyMap:
    """A fitted map: its variant, normalisation and one coefficient vector per branch."""

    system: str
    variant: str
    degree: int
    smoothing_s: float
    r_center_ohm: float
    r_scale_ohm: float
    coefficients: dict[str, np.ndarray]
    residual_rms: dict[str, float]  # in the coordinate's unit, per branch
    p_center_W: float = 0.0
    p_scale_W: float = 1.0
    switch_band_ohm: float = 0.0
    fit: dict = field(default_factory=dict)

    @property
    def terms(self) -> list[tuple[int, int]]:
        return exponents(self.variant, self.degree)

    @property
    def output_column(self) -> str:
        return system_spec(self.system).coordinate.column

    def features(self, r_smooth, p_smooth=None):
        r = (np.asarray(r_smooth, float) - self.r_center_ohm) / self.r_scale_ohm
        if self.variant != "power":
            return r, None
        return r, (np.asarray(p_smooth, float) - self.p_center_W) / self.p_scale_W

    def evaluate(self, r_smooth, p_smooth=None, branch=None) -> np.ndarray:
        """The coordinate at smoothed R (and P); ``branch`` per sample for the hysteretic
        variant (0 heating, 1 cooling)."""
        r, u = self.features(r_smooth, p_smooth)
        x = design(np.atleast_1d(r), None if u is None else np.atleast_1d(u), self.terms)
        if self.variant != "hysteretic":
            return x @ self.coefficients["all"]
        b = np.broadcast_to(np.asarray(branch, int), (x.shape[0],))
        return np.where(b == HEATING, x @ self.coefficients["heating"],
                        x @ self.coefficients["cooling"])

    def residual_of(self, branch: int) -> float:
        if self.variant != "hysteretic":
            return self.residual_rms["all"]
        return self.residual_rms["heating" if branch == HEATING else "cooling"]

    # -- file -----------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"format": MAP_FORMAT, "system": self.system, "variant": self.variant,
                "degree": self.degree, "smoothing_s": self.smoothing_s,
                "switch_band_ohm": self.switch_band_ohm,
                "r_center_ohm": self.r_center_ohm, "r_scale_ohm": self.r_scale_ohm,
                "p_center_W": self.p_center_W, "p_scale_W": self.p_scale_W,
                "coefficients": {k: [float(c) for c in v] for k, v in self.coefficients.items()},
                "residual_rms": {k: float(v) for k, v in self.residual_rms.items()},
                "fit": self.fit}

    def save(self, path: str | Path) -> Path:
        import tomli_w

        from ..fileio import finite_or_none, write_text_atomic

        write_text_atomic(path, tomli_w.dumps(finite_or_none(self.to_dict())))
        return Path(path)

    @classmethod
    def load(cls, path: str | Path, system: str | None = None) -> PolyMap:
        """Read and check a map file (every key, the coefficients' count per branch)."""
        src = str(path)
        head = MAP_SPEC.read(S.read_toml(path, "map file"), src)
        head["system"] = system_spec(head["system"]).name
        if system is not None and head["system"] != system_spec(system).name:
            raise InputError(src, "system", f"the map was fitted on a {head['system']} run, "
                             f"the run is a {system} run")
        n_terms = len(exponents(head["variant"], head["degree"]))
        coefficients, residuals = {}, {}
        for name in BRANCHES[head["variant"]]:
            values = head["coefficients"].get(name)
            if (not isinstance(values, list) or len(values) != n_terms or not all(
                    isinstance(c, int | float) and not isinstance(c, bool) and math.isfinite(c)
                    for c in values)):
                raise InputError(src, f"coefficients.{name}", f"must be {n_terms} finite "
                                 f"numbers for a degree-{head['degree']} {head['variant']} map")
            coefficients[name] = np.array(values, float)
            res = head["residual_rms"].get(name)
            if (not isinstance(res, int | float) or isinstance(res, bool)
                    or not math.isfinite(res) or res < 0):
                raise InputError(src, f"residual_rms.{name}", "must be a number >= 0")
            residuals[name] = float(res)
        extra = set(head["coefficients"]) - set(BRANCHES[head["variant"]])
        if extra:
            raise InputError(src, f"coefficients.{sorted(extra)[0]}",
                             f"not a branch of a {head['variant']} map; valid: "
                             f"{', '.join(BRANCHES[head['variant']])}")
        return cls(head["system"], head["variant"], head["degree"], head["smoothing_s"],
                   head["r_center_ohm"], head["r_scale_ohm"], coefficients, residuals,
                   head["p_center_W"], head["p_scale_W"], head["switch_band_ohm"],
                   dict(head["fit"]))


def fit_map(run: RunData, degree: int = DEFAULT_DEGREE, variant: str = "static",
            smoothing_s: float = DEFAULT_SMOOTHING_S,
            switch_band_ohm: float | None = None, source: str = "run"):
    """Fit a map on a run with the coordinate's sensor (the laser: ``measured_delta_m``;
    the encoder: ``measured_theta_rad``) by linear least squares. Returns the map and the
    per-sample fit table (smoothed R, the sensor, the fitted value, the residual, the
    branch)."""
    if variant not in VARIANTS:
        raise InputError("variant", variant, f"unknown map variant; valid: {', '.join(VARIANTS)}")
    if not 1 <= int(degree) <= 9:
        raise InputError("degree", str(degree), "must be 1 to 9")
    if not (math.isfinite(smoothing_s) and smoothing_s >= 0):
        raise InputError("smoothing_s", str(smoothing_s), "must be >= 0")
    coord = system_spec(run.system).coordinate
    f = run.frame
    if coord.sensor_column not in f:
        raise InputError(source, coord.sensor_column, f"the run has no {coord.sensor_column} "
                         "column: a map is fitted on a run with the displacement sensor")
    y = pd.to_numeric(f[coord.sensor_column], errors="coerce").to_numpy(float)
    if not np.all(np.isfinite(y)):
        row = int(np.argmax(~np.isfinite(y)))
        raise InputError(source, coord.sensor_column,
                         f"NaN or non-numeric value at {data_row(row)}")
    t = f.time_s.to_numpy(float)
    v, r = f.v_sma_V.to_numpy(float), f.r_sma_ohm.to_numpy(float)
    check_inputs(v, r)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.05
    r_s = smooth(r, dt, smoothing_s)
    p_s = smooth(wire_power(v, r), dt, smoothing_s)
    r_c, r_w = float(np.mean(r_s)), float(np.ptp(r_s)) / 2
    if not r_w > 0:
        raise InputError(source, "r_sma_ohm", "the resistance does not change: no map can "
                         "be fitted")
    p_c, p_w = float(np.mean(p_s)), max(float(np.ptp(p_s)) / 2, 1e-12)
    if switch_band_ohm is None:
        switch_band_ohm = max(DEFAULT_SWITCH_FRACTION * 2 * r_w,
                              NOISE_BANDS * noise_of(r_s))
    terms = exponents(variant, degree)
    x = design((r_s - r_c) / r_w, (p_s - p_c) / p_w if variant == "power" else None, terms)
    branch = (branches_of(r_s, switch_band_ohm) if variant == "hysteretic"
              else np.zeros(len(t), np.int8))
    coefficients, residuals, fitted = {}, {}, np.empty_like(y)
    for name in BRANCHES[variant]:
        rows = (np.ones(len(t), bool) if name == "all"
                else branch == (HEATING if name == "heating" else COOLING))
        need = MIN_SAMPLES_PER_TERM * len(terms)
        if rows.sum() < need:
            raise InputError(source, coord.sensor_column,
                             f"{int(rows.sum())} samples on the {name} branch, a degree-"
                             f"{degree} {variant} map needs at least {need}")
        coef, *_ = np.linalg.lstsq(x[rows], y[rows], rcond=None)
        fitted[rows] = x[rows] @ coef
        coefficients[name] = coef
        residuals[name] = float(np.sqrt(np.mean((y[rows] - fitted[rows]) ** 2)))
    err = fitted - y
    span = coord.span_of(y)
    rms = float(np.sqrt(np.mean(err**2)))
    fit = {"run": source, "samples": len(t), "reference": coord.sensor_column,
           f"rms_{coord.unit}": rms, f"max_{coord.unit}": float(np.max(np.abs(err))),
           f"{coord.span_label}_{coord.unit}": span,
           "rms_pct": 100 * rms / span if span > coord.still_below else None}
    pmap = PolyMap(system_spec(run.system).name, variant, int(degree), float(smoothing_s),
                   r_c, r_w, coefficients, residuals, p_c, p_w, float(switch_band_ohm), fit)
    table = pd.DataFrame({"time_s": t, "r_sma_smoothed_ohm": r_s,
                          coord.sensor_column: y, f"fitted_{coord.column}": fitted,
                          f"residual_{coord.unit}": err})
    if variant == "power":
        table.insert(2, "power_smoothed_W", p_s)
    if variant == "hysteretic":
        table["branch"] = np.where(branch == HEATING, "heating", "cooling")
    return pmap, table


class PolyMapEstimator(SignalEstimator):
    """The map behind the estimators' interface (``step``, ``filter``, ``run``). It gives
    the coordinate and the map's residual as its standard deviation; no temperature or
    stress (NaN in ``step``, absent from the estimate table)."""

    name = "poly-map"

    def __init__(self, pmap: PolyMap, model: FilterModel | None = None):
        if model is not None and model.system != pmap.system:
            raise InputError("model", None, f"the map was fitted on a {pmap.system} run, the "
                             f"run is a {model.system} run")
        self.map = pmap
        super().__init__(model)

    def reset(self) -> None:
        self._r = self._p = None
        self._tracker = BranchTracker(self.map.switch_band_ohm)
        self._last = (math.nan, math.nan)
        self.time = 0.0

    def _current(self) -> StepEstimate:
        y, sd = self._last
        nan = math.nan
        return StepEstimate(self.time, y, sd, nan, nan, nan, nan)

    def feed(self, v_sma: float, r_sma: float, time_s: float | None = None) -> StepEstimate:
        """Smooth, track the branch, evaluate (a few flops)."""
        m = self.map
        dt = self.model.dt if self.model is not None else 0.05
        t = self.time + dt if time_s is None else float(time_s)
        step_dt = t - self.time if self._r is not None else 0.0
        p = v_sma * v_sma / r_sma
        if self._r is None:
            self._r, self._p = float(r_sma), float(p)
        elif m.smoothing_s > 0:
            a = step_dt / (m.smoothing_s + step_dt) if step_dt > 0 else 0.0
            self._r += a * (r_sma - self._r)
            self._p += a * (p - self._p)
        else:
            self._r, self._p = float(r_sma), float(p)
        branch = self._tracker(self._r)
        y = float(m.evaluate(self._r, self._p, branch)[0])
        self.time = t
        self._last = (y, m.residual_of(branch))
        return self._current()

    def filter(self, run: RunData) -> Iterator[StepEstimate]:
        f = run.without_truth().frame
        check_inputs(f.v_sma_V.to_numpy(float), f.r_sma_ohm.to_numpy(float))
        self.reset()
        self._ready = True
        for t, v, r in zip(f.time_s.to_numpy(float), f.v_sma_V.to_numpy(float),
                           f.r_sma_ohm.to_numpy(float), strict=True):
            if self._r is None:
                self.time = float(t)
            yield self.feed(v, r, t)

    def run(self, run: RunData) -> EstimateResult:
        t0 = time.perf_counter()
        rows = [(e.time_s, e.output, e.output_std) for e in self.filter(run)]
        seconds = time.perf_counter() - t0
        col = self.map.output_column
        t, y, sd = (np.array(c, float) for c in zip(*rows, strict=True))
        frame = pd.DataFrame({"time_s": t, col: y, f"{col}_std": sd})
        return EstimateResult(frame, self.name, seconds, self.describe())

    def describe(self) -> dict:
        m = self.map
        return {"estimator": self.name, "system": m.system, "variant": m.variant,
                "degree": m.degree, "smoothing_s": m.smoothing_s,
                "fitted_on": m.fit.get("run")}
