"""The data-driven estimator of Ch. 6: an LSTM network from the electrical signals to δ or θ.

Inputs (Sec. 6.6): V_SMA, dV_SMA/dt, R_sma, dR_sma/dt and the Joule power P = V_SMA²/R_sma,
and (D44; ``TrainingConfig.features = "study"`` leaves it out) R_sma over the run's first
sample, the wire at rest in its known initial state: what the filters' calibration at rest
tells them, without which a network trained on many wires cannot tell a wire's own
resistivity from its state. All are
computed by :func:`lstm_features` from the run file in training and in inference alike. The
rates are backward differences over one sample period, so that the online estimator (one
``step`` per sample) computes exactly what the batch one does. Three LSTM layers of 30 units
(configurable) and a linear read-out give the output normalised by the training data's mean
and standard deviation, which the saved model carries.

PyTorch is an optional extra (``pip install 'smasense[learn]'``); nothing here imports it
until a network is built, trained or loaded.

Training (Table 6.5): the forced-cooling cases I, III, IV, VI (fan 1 s and 5 s) of PH and PC
at the three levels, 24 runs per system; cases II and V (3 s) are the 12 test runs. The
labels are the rig's own displacement or angle sensor (laser, encoder), as on a real rig;
test errors are against the simulated truth. A few of the training runs are held out for
early stopping (``validation_runs``). Every run, in training and in inference, is preceded
by ``settle`` copies of its first sample, so that the network's state settles on the
actuator at rest; training windows of ``window`` scored samples carry ``settle`` samples of
unscored context (the real history, or that padding at the start of a run). A network of
many wires (``POPULATION_TRAINING``, D53) trains on whole runs instead, ``window`` samples at
a time with its state carried over, so that it learns to tell the wire from its run's
history as it must in use.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from .. import __version__
from .. import schema as S
from ..errors import InputError, data_row
from ..experiments.runfile import RunData
from ..systems import check_system, system_spec
from .base import EstimateResult, SignalEstimator, StepEstimate
from .model import FilterModel

STUDY_FEATURES = ("v_sma_V", "dv_sma_dt_V_per_s", "r_sma_ohm", "dr_sma_dt_ohm_per_s",
                  "power_W")
# D44: and R relative to the run's first sample (the wire at rest in its known initial
# state), the calibration at rest the filters make; the study's five stay available
FEATURES = STUDY_FEATURES + ("r_over_first",)
FEATURE_SETS = {"relative": FEATURES, "study": STUDY_FEATURES}
# How training windows see a run's history (D53): "windows" of ``window`` scored samples
# behind ``settle`` samples of context (Ch. 6); "runs": every run from its start, in segments
# of ``window`` samples with the state carried over (truncated back-propagation), as the
# network runs in inference
CONTEXTS = ("windows", "runs")
MODEL_FORMAT = "smasense-lstm/1"
TRAIN_ROMANS = ("I", "III", "IV", "VI")   # fan 1 s and 5 s (Table 6.5)
TEST_ROMANS = ("II", "V")                 # fan 3 s
LEVELS = ("low", "medium", "high")
# how far one stroke reading may scale a network's output (D54): the range D38 lets a
# reading move H in
STROKE_SCALE_RANGE = (0.5, 1.5)


def require_torch():
    """Import torch, or a one-line error that says how to install it."""
    try:
        import torch
    except ImportError as exc:
        raise InputError("estimator", "lstm",
                         "needs PyTorch: pip install 'smasense[learn]' (torch==2.13.0, CPU)"
                         ) from exc
    return torch


def table_cases(system: str, romans: Sequence[str]) -> list[str]:
    """Case names of Table 6.5 for a system with a case matrix ('v-wire', 'manipulator')."""
    tag = system_spec(system).case_tag
    return [f"{proto}-{tag}-{r}-{level}" for proto in ("PH", "PC") for r in romans
            for level in LEVELS]


def training_cases(system: str) -> list[str]:
    return table_cases(system, TRAIN_ROMANS)


def testing_cases(system: str) -> list[str]:
    return table_cases(system, TEST_ROMANS)


# Domain randomisation (issue 13): wires of the system's population join the training runs.
# The robustness table judges on wires W01-W20; training wires start at W21, so a network
# is always judged on wires it never saw.
FIRST_TRAINING_WIRE = 21


def population_training_cases(system: str, wires: int) -> list[str]:
    """``wires`` population wires from W21, each on one of the Table 6.5 training cases in
    turn (both protocols, every level and fan time)."""
    cases = training_cases(system)
    return [f"W{FIRST_TRAINING_WIRE + k:02d}/{cases[k % len(cases)]}" for k in range(wires)]


# -- features -----------------------------------------------------------------------------
def lstm_features(time_s: np.ndarray, v_sma: np.ndarray, r_sma: np.ndarray,
                  r_first: float | None = None) -> np.ndarray:
    """Every input of :data:`FEATURES` per sample, shape (n, 6); rates are causal backward
    differences; ``r_first``: the run's first R_sma (default: that of these samples). A
    network of the study's five (:data:`STUDY_FEATURES`) takes the first five columns."""
    t = np.asarray(time_s, float)
    v = np.asarray(v_sma, float)
    r = np.asarray(r_sma, float)
    dt = np.diff(t)
    dv = np.concatenate([[0.0], np.diff(v) / dt])
    dr = np.concatenate([[0.0], np.diff(r) / dt])
    r0 = r[0] if r_first is None else r_first
    return np.column_stack([v, dv, r, dr, v * v / r, r / r0])


def run_features(run: RunData, source: str = "run") -> np.ndarray:
    f = run.frame
    for col in ("time_s", "v_sma_V", "r_sma_ohm"):
        if col not in f:
            raise InputError(source, col, "missing column")
    x = lstm_features(f.time_s.to_numpy(float), f.v_sma_V.to_numpy(float),
                      f.r_sma_ohm.to_numpy(float))
    if not np.all(np.isfinite(x)):
        row = int(np.argmax(~np.all(np.isfinite(x), axis=1)))
        raise InputError(source, "v_sma_V/r_sma_ohm", f"non-finite input at {data_row(row)}")
    return x


def run_target(run: RunData, system: str, source: str = "run") -> np.ndarray:
    """The training label: the rig's sensor (laser or encoder), else the truth."""
    coord = system_spec(system).coordinate
    measured = coord.sensor_column
    for col in (measured, coord.truth_column):
        if col in run.frame:
            return run.frame[col].to_numpy(float)
    raise InputError(source, measured, "missing column (the label the network learns)")


# -- the model file's schema (docs/decisions.md, D19) ----------------------------------------
def _features_check(value) -> str | None:
    known = [list(f) for f in FEATURE_SETS.values()]
    if not isinstance(value, list | tuple) or list(value) not in known:
        return f"model uses {S.shown(value, 80)}, this version one of {known}"
    return None


MODEL_SPEC = S.Table({
    "format": S.string((MODEL_FORMAT,), required=True),
    "system": S.Field("string", required=True, check=check_system),
    "features": S.Field("any", required=True, check=_features_check),
    "output": S.string(),
    "hidden": S.integer(1, 100_000, required=True),
    "layers": S.integer(1, 1000, required=True),
    "feature_mean": S.number_list(min_items=len(STUDY_FEATURES), max_items=len(FEATURES),
                                  required=True),
    # a zero spread would divide the inputs by zero
    "feature_std": S.number_list(0.0, lo_open=True, min_items=len(STUDY_FEATURES),
                                 max_items=len(FEATURES), required=True),
    "target_mean": S.number(required=True),
    "target_std": S.number(0.0, lo_open=True, required=True),
    "sample_period_s": S.number(0.0, 3600.0, lo_open=True, required=True),
    "settle": S.integer(0, 1_000_000, required=True),
    "package_version": S.string(nullable=True),
    "torch_version": S.string(nullable=True),
    "info": S.Field("any", nullable=True, check=lambda v: None if isinstance(v, dict)
                    else "must be a table"),
    # D54: a wire's stroke reading scales the output about the run's first sample; files
    # written before it have none (1)
    "stroke_scale": S.number(STROKE_SCALE_RANGE[0], STROKE_SCALE_RANGE[1], default=1.0),
    # D55: the band, σ² = floor² + (relative · excursion)², fitted on held-out runs; files
    # written before it have none
    "band_floor": S.number(0.0, nullable=True, default=None),
    "band_relative": S.number(0.0, nullable=True, default=None),
    "state_dict": S.Field("any", required=True),
})


def _checked_state(state, hidden: int, layers: int, source: str,
                   n_inputs: int = len(FEATURES)) -> dict:
    """The weights, with the shapes of ``layers`` LSTM layers of ``hidden`` units and the
    read-out, every value finite."""
    torch = require_torch()
    if not isinstance(state, dict):
        raise InputError(source, "state_dict", "must be a table of weights")
    four = 4 * hidden
    expected = {"head.weight": (1, hidden), "head.bias": (1,)}
    for k in range(layers):
        expected[f"lstm.weight_ih_l{k}"] = (four, n_inputs if k == 0 else hidden)
        expected[f"lstm.weight_hh_l{k}"] = (four, hidden)
        expected[f"lstm.bias_ih_l{k}"] = (four,)
        expected[f"lstm.bias_hh_l{k}"] = (four,)
    for key in state:
        if key not in expected:
            raise InputError(source, f"state_dict.{key}",
                             f"not a weight of {layers} layers of {hidden} units")
    for key, shape in expected.items():
        value = state.get(key)
        if not isinstance(value, torch.Tensor):
            raise InputError(source, f"state_dict.{key}", "missing weight")
        if tuple(value.shape) != shape:
            raise InputError(source, f"state_dict.{key}", f"shape {tuple(value.shape)}, "
                             f"expected {shape} for {layers} layers of {hidden} units")
        if not bool(torch.isfinite(value).all()):
            raise InputError(source, f"state_dict.{key}", "NaN or infinite weight")
    return state


# -- network ------------------------------------------------------------------------------
def build_network(n_inputs: int, hidden: int, layers: int):
    torch = require_torch()
    nn = torch.nn

    class LSTMRegressor(nn.Module):
        """``layers`` stacked LSTM layers of ``hidden`` units and a linear read-out."""

        def __init__(self):
            super().__init__()
            self.lstm = nn.LSTM(n_inputs, hidden, layers, batch_first=True)
            self.head = nn.Linear(hidden, 1)

        def forward(self, x, state=None):
            y, state = self.lstm(x, state)
            return self.head(y).squeeze(-1), state

    return LSTMRegressor()


@dataclass
class LSTMModel:
    """A trained network with everything needed to use it on another run."""

    system: str
    network: object
    feature_mean: np.ndarray
    feature_std: np.ndarray
    target_mean: float
    target_std: float
    hidden: int
    layers: int
    sample_period_s: float
    settle: int = 40
    info: dict = field(default_factory=dict)
    features: tuple[str, ...] = FEATURES  # its inputs: a prefix of FEATURES (D44)
    # D54: the output's excursion from the run's first sample times this (one wire's
    # stroke reading, :func:`with_stroke_reading`)
    stroke_scale: float = 1.0
    # D55: the ±σ band of the output, σ² = band_floor² + (band_relative · |y − y_first|)²
    # (NaN: none, a file of before)
    band_floor: float = math.nan
    band_relative: float = math.nan

    @property
    def has_band(self) -> bool:
        return math.isfinite(self.band_floor) and math.isfinite(self.band_relative)

    def band(self, y, first: float):
        """The output's standard deviation (D55) at the (scaled) output ``y``; NaN without
        a band."""
        excursion = np.abs(np.asarray(y, float) - first)
        return np.sqrt(self.band_floor ** 2 + (self.band_relative * excursion) ** 2)

    @property
    def output_column(self) -> str:
        return system_spec(self.system).coordinate.column

    def normalise(self, x: np.ndarray) -> np.ndarray:
        """:func:`lstm_features`' columns, those this network takes, normalised."""
        return (x[..., :len(self.features)] - self.feature_mean) / self.feature_std

    def padded(self, features: np.ndarray) -> np.ndarray:
        """Normalised features behind ``settle`` copies of the first sample: the network's
        state settles on the actuator at rest before the run starts."""
        x = self.normalise(features)
        return np.concatenate([np.repeat(x[:1], self.settle, axis=0), x])

    def predict(self, features: np.ndarray) -> np.ndarray:
        """The output over one whole sequence from rest (batch)."""
        torch = require_torch()
        self.network.eval()
        with torch.no_grad():
            x = torch.as_tensor(self.padded(features)[None], dtype=torch.float32)
            y, _ = self.network(x)
        y = y[0, self.settle:].numpy().astype(float)
        y = y * self.target_std + self.target_mean
        return self.scaled(y, y[0]) if len(y) else y

    def scaled(self, y, first: float):
        """The output ``y`` with its excursion from the run's first sample ``first`` (the
        actuator at rest) scaled by ``stroke_scale`` (D54)."""
        return y if self.stroke_scale == 1.0 else first + self.stroke_scale * (y - first)

    def to_bytes(self) -> bytes:
        """The model file's content (what ``save`` writes)."""
        import io

        torch = require_torch()
        blob = {
            "format": MODEL_FORMAT, "system": self.system, "features": list(self.features),
            "output": self.output_column, "hidden": self.hidden, "layers": self.layers,
            "feature_mean": [float(v) for v in self.feature_mean],
            "feature_std": [float(v) for v in self.feature_std],
            "target_mean": float(self.target_mean), "target_std": float(self.target_std),
            "sample_period_s": float(self.sample_period_s), "settle": int(self.settle),
            "package_version": __version__, "torch_version": str(torch.__version__),
            "info": self.info, "stroke_scale": float(self.stroke_scale),
            "band_floor": float(self.band_floor) if self.has_band else None,
            "band_relative": float(self.band_relative) if self.has_band else None,
            "state_dict": self.network.state_dict(),
        }
        buf = io.BytesIO()
        torch.save(blob, buf)
        return buf.getvalue()

    def save(self, path: str | Path) -> Path:
        """Write the model file atomically (no half-written file if this fails)."""
        from ..fileio import atomic_path

        path = Path(path)
        content = self.to_bytes()
        with atomic_path(path) as tmp:
            tmp.write_bytes(content)
        return path

    @classmethod
    def load(cls, path: str | Path, system: str | None = None) -> LSTMModel:
        """Load a saved model; ``system`` (if given) must be the one it was trained for.

        Every key of the file is checked against :data:`MODEL_SPEC`, and the weights'
        shapes against the hidden units and layers it declares, before a network is built.
        """
        from ..limits import lstm_bytes, require_memory

        torch = require_torch()
        path = Path(path)
        src = str(path)
        if not path.is_file():
            raise InputError(src, None, "no such model file")
        try:
            blob = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # a corrupt or foreign file: one line, no traceback
            text = " ".join(str(exc).split())[:160]
            raise InputError(src, None, f"not a smasense LSTM model ({text})") from None
        if not isinstance(blob, dict) or blob.get("format") != MODEL_FORMAT:
            raise InputError(src, "format", f"not a {MODEL_FORMAT} model file")
        head = MODEL_SPEC.read(blob, src)
        head["system"] = system_spec(head["system"]).name
        if system is not None and head["system"] != system_spec(system).name:
            raise InputError(src, "system",
                             f"model was trained for the {head['system']}, the run is a "
                             f"{system} run")
        hidden, layers = head["hidden"], head["layers"]
        features = tuple(head["features"])
        for key in ("feature_mean", "feature_std"):
            if len(head[key]) != len(features):
                raise InputError(src, key, f"{len(head[key])} values for the "
                                 f"{len(features)} features the model uses")
        require_memory(lstm_bytes(hidden, layers, len(features)), src, "hidden/layers",
                       f"{layers} layers of {hidden} units")
        state = _checked_state(blob.get("state_dict"), hidden, layers, src, len(features))
        net = build_network(len(features), hidden, layers)
        net.load_state_dict(state)
        return cls(head["system"], net, np.asarray(head["feature_mean"], float),
                   np.asarray(head["feature_std"], float), head["target_mean"],
                   head["target_std"], hidden, layers, head["sample_period_s"], head["settle"],
                   dict(head.get("info") or {}, package_version=head.get("package_version"),
                        torch_version=head.get("torch_version")), features,
                   head["stroke_scale"], *(math.nan if head.get(key) is None else head[key]
                                           for key in ("band_floor", "band_relative")))


def fit_band(outputs: Sequence[np.ndarray], labels: Sequence[np.ndarray]) -> tuple[float,
                                                                                   float]:
    """The band of D55 by maximum likelihood on held-out runs: (floor, relative) of
    σ² = floor² + (relative · |y − y_first|)², the residuals y − label taken as Gaussian
    with that variance. ``outputs``: the network's output over each run; ``labels``: what
    it should have given (the runs' sensor)."""
    from scipy.optimize import minimize

    y = [np.asarray(o, float) for o in outputs]
    res = np.concatenate([o - np.asarray(lab, float) for o, lab in zip(y, labels,
                                                                       strict=True)])
    exc = np.concatenate([np.abs(o - o[0]) for o in y])
    if not (res.size and np.all(np.isfinite(res)) and np.all(np.isfinite(exc))):
        raise InputError("band", None, "no finite residuals to fit the band on")
    scale = float(np.sqrt(np.mean(res ** 2))) or 1e-12
    big = float(np.max(exc)) or 1.0

    def nll(p):  # in units of the residuals' RMS, the parameters as logs (both positive)
        var = np.exp(2 * p[0]) + (np.exp(p[1]) * exc / scale) ** 2
        return float(np.sum(np.log(var) + (res / scale) ** 2 / var))

    start = [np.log(0.5), np.log(0.5 * scale / big)]
    best = minimize(nll, start, method="Nelder-Mead",
                    options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 4000})
    return float(np.exp(best.x[0]) * scale), float(np.exp(best.x[1]))


def with_band(network: LSTMModel, runs: Sequence[RunData]) -> LSTMModel:
    """The network with the band of D55 fitted on ``runs`` (held out of its training),
    against each run's sensor; its stroke scale is left out of the fit."""
    bare = replace(network, stroke_scale=1.0)
    outputs = [bare.predict(run_features(run)) for run in runs]
    floor, relative = fit_band(outputs, [run_target(run, network.system) for run in runs])
    return replace(network, band_floor=floor, band_relative=relative)


def with_stroke_reading(network: LSTMModel, run: RunData, stroke: float,
                        source: str = "run") -> LSTMModel:
    """The network for one wire (D54): its output's excursion from rest scaled so that its
    full stroke on ``run`` (the wire's, from rest) is ``stroke``, a calliper's (protractor's)
    reading of that run, in the coordinate's SI unit. The scale replaces any the network
    had: it is the reading over the unscaled network's stroke."""
    from ..calibration.actuator import check_stroke_reading, predicted_stroke

    stroke, _ = check_stroke_reading(stroke, None, use_sensor=False)
    bare = replace(network, stroke_scale=1.0)
    y = LSTMEstimator(bare).run(run, source).frame[bare.output_column].to_numpy(float)
    coord = system_spec(network.system).coordinate
    own = predicted_stroke(network.system, y - y[0])
    scale = stroke / own if own > 0 else math.inf
    lo, hi = STROKE_SCALE_RANGE
    if not lo <= scale <= hi:
        raise InputError(source, "--stroke", f"the reading {stroke:.4g} {coord.unit} is "
                         f"{scale:.3g} times the network's stroke on the run "
                         f"({own:.4g} {coord.unit}), outside {lo:g}-{hi:g}: check the "
                         "reading and its unit (SI: m, rad), and that the run heats the "
                         "wire from rest")
    info = dict(network.info, stroke_reading=float(stroke), stroke_run=str(source),
                stroke_of_network=float(own))
    return replace(network, stroke_scale=float(scale), info=info)


# -- the estimator ----------------------------------------------------------------------------
class LSTMEstimator(SignalEstimator):
    """The network behind the estimators' interface: ``step`` per sample, ``filter``, ``run``.

    It estimates the output (δ or θ) and its band (D55), no temperature or stress. The
    filter model (optional) is the run's: its system and sample period must be the
    network's.
    """

    name = "lstm"
    estimates_h = False

    def __init__(self, network: LSTMModel, model: FilterModel | None = None):
        if model is not None:
            if model.system != network.system:
                raise InputError("model", None, f"the network was trained for the "
                                 f"{network.system}, the run is a {model.system} run")
            if abs(model.dt - network.sample_period_s) > 0.01 * network.sample_period_s:
                raise InputError("model", None, f"sample period {model.dt:g} s, the network "
                                 f"was trained at {network.sample_period_s:g} s")
        self.network = network
        super().__init__(model)

    def reset(self) -> None:
        self._state = None
        self._prev = None  # (t, v, r) of the previous sample
        self._r_first = None  # R_sma of the run's first sample (D44)
        self._y_first = math.nan  # the output at the run's first sample (D54's pivot)
        self._last = math.nan
        self.time = 0.0

    def _estimate(self, t: float, y: float) -> StepEstimate:
        nan = float("nan")
        sd = float(self.network.band(y, self._y_first)) if self.network.has_band else nan
        return StepEstimate(t, y, sd, nan, nan, nan, nan)

    def _current(self) -> StepEstimate:
        return self._estimate(self.time, self._last)

    def feed(self, v_sma: float, r_sma: float, time_s: float | None = None) -> StepEstimate:
        torch = require_torch()
        net = self.network
        t = self.time + net.sample_period_s if time_s is None else float(time_s)
        # the batch features of this sample after the previous one: one definition of inputs
        past = [] if self._prev is None else [self._prev]
        t_, v_, r_ = (np.array(col, float) for col in zip(*past, (t, v_sma, r_sma),
                                                              strict=True))
        if self._prev is None:
            self._r_first = float(r_sma)
        x = net.normalise(lstm_features(t_, v_, r_, self._r_first)[-1])
        # the first sample is fed settle + 1 times, as the batch estimator pads the run
        x = np.repeat(x[None], 1 + (net.settle if self._prev is None else 0), axis=0)
        net.network.eval()
        with torch.no_grad():
            y, self._state = net.network(torch.as_tensor(x[None], dtype=torch.float32),
                                         self._state)
        self._prev = (t, float(v_sma), float(r_sma))
        self.time = t
        out = float(y[0, -1]) * net.target_std + net.target_mean
        if math.isnan(self._y_first):
            self._y_first = out
        self._last = net.scaled(out, self._y_first)
        return self._estimate(t, self._last)

    def _check_run(self, run: RunData, source: str) -> None:
        net = self.network
        if run.system != net.system:
            raise InputError(source, "rig.system",
                             f"the model was trained for the {net.system}, the run is "
                             f"a {run.system} run")
        t = run.frame.time_s.to_numpy(float)
        if len(t) > 1:
            dt = float(np.median(np.diff(t)))
            if abs(dt - net.sample_period_s) > 0.01 * net.sample_period_s:
                raise InputError(source, "time_s",
                                 f"sample period {dt:g} s, the model was trained at "
                                 f"{net.sample_period_s:g} s")

    def filter(self, run: RunData, source: str = "run") -> Iterator[StepEstimate]:
        run = run.without_truth()  # the network sees what the filters see
        self._check_run(run, source)
        run_features(run, source)  # validates the inputs
        f = run.frame
        self.reset()
        self._ready = True
        for t, v, r in zip(f.time_s.to_numpy(float), f.v_sma_V.to_numpy(float),
                           f.r_sma_ohm.to_numpy(float), strict=True):
            yield self.feed(v, r, t)

    def run(self, run: RunData, source: str = "run") -> EstimateResult:
        """Batch: one pass of the network over the whole run (what ``filter`` gives too)."""
        run = run.without_truth()
        self._check_run(run, source)
        x = run_features(run, source)
        t0 = time.perf_counter()
        y = self.network.predict(x)
        seconds = time.perf_counter() - t0
        col = self.network.output_column
        frame = pd.DataFrame({"time_s": run.frame.time_s.to_numpy(float), col: y})
        if self.network.has_band and len(y):
            frame[f"{col}_std"] = self.network.band(y, y[0])
        return EstimateResult(frame, self.name, seconds, self.describe())

    def describe(self) -> dict:
        net = self.network
        return {"estimator": self.name, "system": net.system, "hidden": net.hidden,
                "layers": net.layers, "training_cases": net.info.get("training_cases"),
                "package_version_trained": net.info.get("package_version"),
                "stroke_scale": net.stroke_scale,  # D54
                "band_floor": net.band_floor if net.has_band else None,  # D55
                "band_relative": net.band_relative if net.has_band else None}


# -- training -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainingConfig:
    hidden: int = 30
    layers: int = 3
    epochs: int = 300
    window: int = 400          # scored samples per training window (20 s at 20 Hz)
    settle: int = 40           # unscored samples of context before each window (see module)
    batch_size: int = 32
    learning_rate: float = 3e-3
    patience: int = 25         # epochs without a better validation RMS before stopping
    validation_runs: int = 4   # training runs held out for early stopping
    seed: int = 0
    features: str = "relative"  # FEATURE_SETS: "study" is Sec. 6.6's five inputs (D44)
    # CONTEXTS (D53): "windows", each with ``settle`` samples of context; "runs", whole runs
    # in ``window``-sample segments with the network's state carried from one to the next
    context: str = "windows"


# D53: a network trained on many wires (``smasense train-lstm --population-wires N``) learns
# each wire from its whole run, needs more units to hold what it learns, and a validation
# set that samples the population
POPULATION_TRAINING = TrainingConfig(hidden=64, context="runs", batch_size=16, validation_runs=12,
                                     patience=30)


@dataclass
class TrainingData:
    names: list[str]
    features: list[np.ndarray]
    targets: list[np.ndarray]
    runs: list[RunData]


def simulate_cases(names: Sequence[str], progress: bool = True) -> TrainingData:
    """Simulate named cases into features and labels."""
    from ..experiments import case_scenario, run_scenario
    from ..progress import track

    feats, targs, runs = [], [], []
    items = track(names, "simulating runs") if progress else names
    for name in items:
        run = run_scenario(case_scenario(name))
        feats.append(run_features(run, name))
        targs.append(run_target(run, run.system, name))
        runs.append(run)
    return TrainingData(list(names), feats, targs, runs)


def _split(names: Sequence[str], n_val: int, rng: np.random.Generator) -> tuple[list, list]:
    """Hold out ``n_val`` runs, alternating protocols (PH, PC) so that both are validated."""
    if n_val <= 0:
        return list(range(len(names))), []
    groups = {}
    for i, n in enumerate(names):  # by protocol, for a population wire's case too
        groups.setdefault(n.split("/")[-1].split("-")[0], []).append(i)
    pools = [list(rng.permutation(g)) for g in groups.values()]
    val = []
    while len(val) < n_val and any(pools):
        for p in pools:
            if p and len(val) < n_val:
                val.append(int(p.pop()))
    train = [i for i in range(len(names)) if i not in val]
    if not train:
        raise InputError("train-lstm", "validation_runs",
                         f"{n_val} validation runs leave none of the {len(names)} to train on")
    return train, sorted(val)


def _run_batch(xs: list, ys: list, settle: int):
    """Whole runs side by side, each behind its ``settle`` padding: runs shorter than the
    longest are held at their last sample, unscored; the padding is unscored too."""
    torch = require_torch()
    n = max(len(x) for x in xs)
    xb = torch.stack([torch.cat([x, x[-1:].expand(n - len(x), -1)]) for x in xs])
    yb = torch.stack([torch.cat([y, y[-1:].expand(n - len(y))]) for y in ys])
    mask = torch.zeros_like(yb)
    for k, x in enumerate(xs):
        mask[k, settle:len(x)] = 1.0
    return xb, yb, mask


def train_lstm(data: TrainingData, system: str, config: TrainingConfig = TrainingConfig(),
               progress: bool = True) -> tuple[LSTMModel, dict]:
    """Train one network; returns the best model (by validation RMS) and its history.

    Deterministic on the CPU for a given ``config.seed``: torch's generator is seeded, the
    windows are drawn by a seeded ``numpy.random.Generator`` and deterministic algorithms
    are enforced.
    """
    torch = require_torch()
    if config.epochs < 1:
        raise InputError("epochs", None, f"must be >= 1, got {config.epochs}")
    if config.features not in FEATURE_SETS:
        raise InputError("features", None, f"unknown feature set {config.features!r}; valid: "
                         f"{', '.join(FEATURE_SETS)}")
    if config.context not in CONTEXTS:
        raise InputError("context", None, f"unknown context {config.context!r}; valid: "
                         f"{', '.join(CONTEXTS)}")
    names = FEATURE_SETS[config.features]
    torch.manual_seed(config.seed)
    torch.use_deterministic_algorithms(True)
    rng = np.random.default_rng(config.seed)
    train_idx, val_idx = _split(data.names, config.validation_runs, rng)

    x_all = np.concatenate([data.features[i][:, :len(names)] for i in train_idx])
    y_all = np.concatenate([data.targets[i] for i in train_idx])
    f_mean, f_std = x_all.mean(axis=0), x_all.std(axis=0)
    f_std[f_std == 0] = 1.0
    t_mean, t_std = float(y_all.mean()), float(y_all.std() or 1.0)
    dt = float(np.median(np.diff(data.runs[0].frame.time_s.to_numpy(float))))

    net = build_network(len(names), config.hidden, config.layers)
    model = LSTMModel(system, net, f_mean, f_std, t_mean, t_std, config.hidden,
                      config.layers, dt, config.settle, features=names)
    c = config.settle
    # every run behind c copies of its first sample, as in inference (LSTMModel.padded)
    xs = [torch.as_tensor(model.padded(data.features[i]), dtype=torch.float32)
          for i in range(len(data.names))]
    ys = [torch.as_tensor(np.concatenate([np.repeat(data.targets[i][:1], c),
                                          data.targets[i]]) - t_mean, dtype=torch.float32)
          / t_std for i in range(len(data.names))]

    w = config.window
    opt = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=8)
    if config.context == "windows":
        # windows of c context + w scored samples, cut with a stride of half a window; the
        # first window of a run has the rest padding as its context
        starts = []
        for i in train_idx:
            last = max(len(xs[i]) - (c + w), 0)
            starts += [(i, s) for s in range(0, last + 1, max(w // 2, 1))]

        def batches():
            order = rng.permutation(len(starts))
            for b in range(0, len(order), config.batch_size):
                chunk = [starts[k] for k in order[b:b + config.batch_size]]
                xb = torch.stack([xs[i][s:s + c + w] for i, s in chunk])
                yb = torch.stack([ys[i][s:s + c + w] for i, s in chunk])
                mask = torch.ones_like(yb)
                mask[:, :c] = 0.0
                yield [(xb, yb, mask)]
    else:
        def batches():
            order = rng.permutation(train_idx)
            for b in range(0, len(order), config.batch_size):
                xb, yb, mask = _run_batch([xs[i] for i in order[b:b + config.batch_size]],
                                          [ys[i] for i in order[b:b + config.batch_size]], c)
                yield [(xb[:, k:k + w], yb[:, k:k + w], mask[:, k:k + w])
                       for k in range(0, xb.shape[1], w)]

    def rms_on(idx):
        net.eval()
        with torch.no_grad():
            sq = [float(torch.mean((net(xs[i][None])[0][0, c:] - ys[i][c:]) ** 2))
                  for i in idx]
        return math.sqrt(float(np.mean(sq))) * t_std

    history = {"epoch": [], "train_loss": [], "validation_rms": [], "seconds": []}
    best, best_rms, best_epoch, stale = None, math.inf, 0, 0
    t_start = time.perf_counter()
    from ..progress import epoch_bar

    with epoch_bar(config.epochs, "training LSTM", enabled=progress) as bar:
        for epoch in range(1, config.epochs + 1):
            net.train()
            total, count = 0.0, 0.0
            for segments in batches():
                state = None  # each batch starts from rest; a run's segments carry it on
                for xb, yb, mask in segments:
                    pred, state = net(xb, state)
                    state = tuple(h.detach() for h in state)
                    n_scored = float(torch.sum(mask))
                    if n_scored == 0.0:  # (a short run's end padding)
                        continue
                    loss = torch.sum(mask * (pred - yb) ** 2) / n_scored
                    opt.zero_grad()
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
                    opt.step()
                    total += loss.item() * n_scored
                    count += n_scored
            train_loss = total / count
            val_rms = rms_on(val_idx) if val_idx else math.sqrt(train_loss) * t_std
            sched.step(val_rms)
            history["epoch"].append(epoch)
            history["train_loss"].append(train_loss)
            history["validation_rms"].append(val_rms)
            history["seconds"].append(time.perf_counter() - t_start)
            if val_rms < best_rms:
                best, best_rms, best_epoch, stale = copy.deepcopy(net.state_dict()), val_rms, \
                    epoch, 0
            else:
                stale += 1
            bar.update(epoch, f"loss {train_loss:.4f}, validation RMS {val_rms:.3g}")
            if stale >= config.patience:
                break
    net.load_state_dict(best)
    # D55: the band, fitted on the runs early stopping held out (else the training runs)
    band_idx = val_idx or train_idx
    model.band_floor, model.band_relative = fit_band(
        [model.predict(data.features[i]) for i in band_idx],
        [data.targets[i] for i in band_idx])
    model.info = {
        "training_cases": [data.names[i] for i in train_idx],
        "validation_cases": [data.names[i] for i in val_idx],
        "config": config.__dict__, "best_epoch": best_epoch,
        "epochs_run": history["epoch"][-1], "best_validation_rms": best_rms,
        "training_seconds": history["seconds"][-1],
        "label": "sensor channel (laser or encoder)",
        "band_cases": [data.names[i] for i in band_idx],
        "history": history,
    }
    return model, history
