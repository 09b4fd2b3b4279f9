"""Reference trajectories of the coordinate, relative to its value at rest (δ = 0, θ = θ_0):
each starts after a rest of ``REST_S`` at the rest supply (the estimators calibrate their
resistance on it)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..schema import require_file

REST_S = 5.0
MAX_REFERENCE_S = 86400.0  # a day of closed loop (D22): the run is held in memory
# the full stroke the references span, per system (the V-wire's δ, the manipulator's θ)
STROKE = {"v-wire": 8e-3, "manipulator": math.radians(24.0)}
STAIR = (0.0, 0.25, 0.5, 0.75, 1.0, 0.5, 0.0)  # 0 -> 2 -> 4 -> 6 -> 8 -> 4 -> 0 mm
STAIR_S = 15.0
# how far a reference file may dip below rest, as a share of the stroke (D59)
BELOW_REST_SHARE = 0.02


@dataclass(frozen=True)
class Reference:
    name: str
    times: np.ndarray  # breakpoints [s] from the start of the run
    values: np.ndarray  # relative coordinate at the breakpoints (m or rad)
    kind: str = "linear"  # "linear" interpolation, or "steps" (held)

    @property
    def duration_s(self) -> float:
        return float(self.times[-1])

    def __call__(self, t: float | np.ndarray) -> np.ndarray:
        if self.kind == "steps":
            idx = np.searchsorted(self.times, t, side="right") - 1
            return self.values[np.clip(idx, 0, self.values.size - 1)]
        return np.interp(t, self.times, self.values)

    def step_times(self) -> list[tuple[float, float, float]]:
        """(time, from, to) of every step of a staircase."""
        if self.kind != "steps":
            return []
        return [(float(self.times[i]), float(self.values[i - 1]), float(self.values[i]))
                for i in range(1, self.values.size) if self.values[i] != self.values[i - 1]]


def _staircase(stroke: float) -> Reference:
    times = np.array([0.0, *(REST_S + STAIR_S * i for i in range(len(STAIR) + 1))])
    values = np.array([0.0, *(stroke * f for f in STAIR), stroke * STAIR[-1]])
    return Reference("staircase", times, values, "steps")


def _ramp(stroke: float) -> Reference:
    t = REST_S + np.array([0.0, 30.0, 45.0, 75.0, 90.0])
    return Reference("ramp", np.concatenate([[0.0], t]),
                     np.array([0.0, 0.0, stroke, stroke, 0.0, 0.0]))


def _sine(stroke: float) -> Reference:
    t = np.arange(0.0, 100.0 + 1e-9, 0.05)
    values = 0.5 * stroke * (1.0 - np.cos(2 * math.pi * 0.05 * t))
    return Reference("sine", np.concatenate([[0.0], REST_S + t]), np.concatenate([[0.0], values]))


REFERENCES = {"staircase": _staircase, "ramp": _ramp, "sine": _sine}


def reference(spec: str, system: str) -> Reference:
    """A named reference (``staircase``, ``ramp``, ``sine``) scaled to the system's stroke, or
    a CSV of (time_s, delta_ref_m | theta_ref_rad) relative to rest."""
    if spec in REFERENCES:
        return REFERENCES[spec](STROKE[system])
    path = Path(spec)
    if path.suffix.lower() != ".csv":
        raise InputError("--reference", spec, f"unknown reference; valid: "
                         f"{', '.join(REFERENCES)}, or a .csv of time_s and the coordinate")
    import pandas as pd

    require_file(path, spec)
    try:
        frame = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise InputError(spec, None, f"not a readable CSV ({str(exc).splitlines()[0]})"
                         ) from None
    col = "delta_ref_m" if system == "v-wire" else "theta_ref_rad"
    for name in ("time_s", col):
        if name not in frame:
            raise InputError(spec, name, "missing column")
        values = pd.to_numeric(frame[name], errors="coerce").to_numpy(float)
        if not np.all(np.isfinite(values)):
            raise InputError(spec, name, "NaN or non-numeric value")
    t = frame.time_s.to_numpy(float)
    if len(t) < 2 or np.any(np.diff(t) <= 0) or t[0] < 0:
        raise InputError(spec, "time_s", "must start at 0 or later and increase")
    if t[-1] > MAX_REFERENCE_S:
        raise InputError(spec, "time_s", f"ends at {t[-1]:g} s; a reference may last "
                         f"{MAX_REFERENCE_S:g} s (a day) at most")
    y = frame[col].to_numpy(float)
    if np.max(np.abs(y)) > 3 * STROKE[system]:
        raise InputError(spec, col, f"beyond the actuator's stroke (|x| <= "
                         f"{3 * STROKE[system]:g})")
    # a wire only contracts when heated: below rest is out of reach, most often a sign
    # convention the other way round; a recorded trajectory's noise about rest is not (D59)
    low = int(np.argmin(y))
    if y[low] < -BELOW_REST_SHARE * STROKE[system]:
        raise InputError(spec, col, f"{y[low]:g} at time_s = {t[low]:g} is below rest (0) by "
                         f"more than {BELOW_REST_SHARE:.0%} of the stroke: the wire contracts "
                         f"only when heated, so the coordinate is positive away from rest")
    return Reference(path.stem, np.concatenate([[0.0], REST_S + t]),
                     np.concatenate([[y[0]], y]))
