"""Live self-sensing beside a data acquisition loop: feed the divider's two channels sample by
sample, get the estimate of each as soon as it exists (``smasense estimate - --follow``,
docs/estimators.md).

The estimates are those of the batch ``Estimator.run`` on the same samples, bit for bit. The
one thing a stream cannot know in advance is how long the rest at the start lasts, and the
model's resistance is calibrated on it (``Estimator.calibrate_resistance``): the samples are
held while the supply stays at its first level (at most ``calibration_max_s``), then the
model is calibrated and the held samples are estimated at once; from then on every sample
is estimated on arrival.

>>> from smasense.estimators.live import LiveSession
>>> session = LiveSession(estimator)               # doctest: +SKIP
>>> def on_sample(t, v_total, v_r0):                # the DAQ's callback
...     for est in session.push(t, v_total, v_r0):
...         controller.update(est.output)          # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..sensors import resistance_from_channels
from .base import Estimator, SignalEstimator, StepEstimate, rest_samples


@dataclass
class _Held:
    time_s: float
    v_t: float
    v_r: float
    v_sma: float
    r_sma: float


class LiveSession:
    """One estimator over a stream of samples (time [s], V_t [V], V_r [V])."""

    def __init__(self, estimator: Estimator):
        self.estimator = estimator
        self.r0 = float(estimator.model.r0)
        self._held: list[_Held] = []
        self._live = False
        self.samples = 0

    def _derive(self, time_s: float, v_t: float, v_r: float) -> _Held:
        if not (np.isfinite(time_s) and np.isfinite(v_t) and np.isfinite(v_r)):
            raise InputError("sample", None, "NaN or infinite value")
        if v_r <= 0:
            raise InputError("sample", "v_r0_V", f"divider voltage <= 0 ({v_r:g} V)")
        if self._held and time_s <= self._held[-1].time_s or (
                self._live and time_s <= self._last_time):
            raise InputError("sample", "time_s", "time does not increase")
        # as the run files derive them (experiments.runfile, sensors)
        r_sma = float(resistance_from_channels(np.float64(v_t), np.float64(v_r), self.r0))
        return _Held(time_s, v_t, v_r, v_t - v_r, r_sma)

    def push(self, time_s: float, v_total: float, v_r0: float) -> list[StepEstimate]:
        """Add one sample; the estimates that are now known (none while the rest is held,
        all the held ones when it ends, else this sample's)."""
        s = self._derive(float(time_s), float(v_total), float(v_r0))
        self.samples += 1
        est = self.estimator
        if self._live:
            self._last_time = s.time_s
            return [self._step(s)]
        self._held.append(s)
        if isinstance(est, SignalEstimator) or not est.calibrate:
            return self._start(len(self._held))
        first = self._held[0]
        moved = (abs(s.v_t - first.v_t) > 0.02 * abs(first.v_t) + 0.02
                 or s.time_s > first.time_s + est.calibration_max_s)
        return self._start(len(self._held)) if moved else []

    def close(self) -> list[StepEstimate]:
        """The end of the stream: the held samples, if it ended during the rest."""
        if self._live or not self._held:
            return []
        return self._start(len(self._held))

    def _step(self, s: _Held) -> StepEstimate:
        est = self.estimator
        if isinstance(est, SignalEstimator):
            return est.step(s.v_sma, s.r_sma, time_s=s.time_s)
        return est.step(s.v_sma, s.r_sma, s.v_t, s.v_r)

    def _start(self, upto: int) -> list[StepEstimate]:
        """Calibrate on the rest the batch would find in these samples, then estimate them."""
        est = self.estimator
        held = self._held
        self._held = []
        self._live = True
        self._last_time = held[-1].time_s
        if isinstance(est, SignalEstimator):
            est.reset()
            est._ready = True
            return [self._step(s) for s in held]
        if est.calibrate:
            times = np.array([s.time_s for s in held])
            v_t = np.array([s.v_t for s in held])
            n = rest_samples(times, v_t, est.calibration_max_s)
            est.calibrate_resistance(np.array([s.r_sma for s in held[:n]]))
        est.reset()
        est._ready = True
        est.time = held[0].time_s
        first = est.current()
        first.time_s = held[0].time_s
        if est.reports_prior:
            first.output_prior = first.output
        return [first] + [self._step(s) for s in held[1:upto]]


DEFAULT_COLUMNS = ("time_s", "v_total_V", "v_r0_V")


def _fields(est: StepEstimate, column: str, with_h: bool) -> list[float]:
    out = [est.time_s, est.output, est.output_std, est.temperature_K, est.stress_Pa]
    if with_h:
        out.append(est.h_W_m2K)
    return out


def stream(lines, session: LiveSession, write, warn) -> int:
    """Read CSV lines (an optional header naming ``time_s``, ``v_total_V``, ``v_r0_V``, else
    those three in that order), write one estimate line per sample with its latency, flushed
    by ``write``; a malformed line goes to ``warn`` and is skipped. Returns the samples read."""
    import math
    import time

    est = session.estimator
    column = est.model.output_column
    with_h = bool(est.estimates_h)
    header = ["time_s", column, f"{column}_std", "temperature_K", "stress_Pa"]
    write(",".join(header + (["h_W_m2K"] if with_h else []) + ["latency_s"]) + "\n")
    index = None
    arrived: list[float] = []  # the arrival time of each sample not yet estimated

    def emit(found: list[StepEstimate]) -> None:
        for e in found:
            latency = time.perf_counter() - arrived.pop(0)
            write(",".join(repr(float(x)) if math.isfinite(x) else "nan"
                           for x in _fields(e, column, with_h)) + f",{latency:.6f}\n")

    for number, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        t_in = time.perf_counter()
        parts = [p.strip() for p in text.split(",")]
        if index is None:
            try:
                [float(p) for p in parts]
                index = [0, 1, 2]
            except ValueError:
                missing = [c for c in DEFAULT_COLUMNS if c not in parts]
                if missing:
                    warn(f"line {number}: header without {', '.join(missing)}; give a header "
                         f"naming {', '.join(DEFAULT_COLUMNS)} or those three columns")
                    return 0
                index = [parts.index(c) for c in DEFAULT_COLUMNS]
                continue
        try:
            if len(parts) <= max(index):
                raise ValueError(f"{len(parts)} fields, expected {max(index) + 1}")
            values = [float(parts[i]) for i in index]
            arrived.append(t_in)
            try:
                found = session.push(*values)
            except InputError:
                arrived.pop()  # the sample was refused: nothing of it will be estimated
                raise
        except (ValueError, InputError) as exc:
            warn(f"line {number}: {exc}; skipped")
            continue
        emit(found)
    emit(session.close())
    return session.samples
