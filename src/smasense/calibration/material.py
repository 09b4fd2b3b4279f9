"""Calibrate the material alone from material tests: isobaric strain-temperature cycles or
isothermal stress-strain (pseudoelastic) loops (``smasense calibrate-material``,
docs/calibration.md). The same fit and identifiability report as the actuator's.

- isobaric: the model is driven at the test's stress (the median of its stress column) along
  its measured temperatures from full martensite; its strain and the measured one are both
  offset to a minimum of 0 (the data's strain origin is arbitrary); residual: strain.
- pseudoelastic: the model is driven along the measured strains at the test's temperature
  (the median of its column) from austenite at rest; residual: stress.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from .. import __version__
from ..errors import InputError, ReturnMappingError, SmasenseError, data_row
from ..material import Material
from ..material import kernels as K
from ..parameters import Preset
from ..schema import require_file
from .actuator import TEMPERATURES, _noise_sd, parameters_for
from .fit import (
    FAILED_RESIDUAL,
    SD_LIMIT,
    FitSummary,
    FreeParameter,
    analyse,
    local_fit,
    select_identifiable,
)

KINDS = ("isobaric", "pseudoelastic")
CELSIUS = 273.15
MIN_ROWS = 50
# a text file as the public SMA databases write it (Mecanon/morphing_wing sma_database):
# whitespace-separated temperature [°C], strain [-], stress [MPa]
TEXT_COLUMNS = ("temperature_degC", "strain", "stress_MPa")
COLUMNS = {"temperature": {"temperature_K": 1.0, "temperature_degC": None},
           "strain": {"strain": 1.0, "strain_pct": 0.01},
           "stress": {"stress_Pa": 1.0, "stress_MPa": 1e6}}
# the material tests' candidates: wider temperature bounds than a wire's (a datasheet
# preset may be 30 K off another alloy); the thermal expansion shared by both phases
MATERIAL_TEMPERATURE_K = 25.0
CANDIDATES = {
    "isobaric": ("C_M_Pa_per_K", "C_A_Pa_per_K", "H", "E_M_Pa", "alpha_A_per_K",
                 "n1", "n2", "n3", "n4"),
    "pseudoelastic": ("C_M_Pa_per_K", "C_A_Pa_per_K", "H", "E_A_Pa", "E_M_Pa", "n1", "n2",
                      "n3", "n4", "calibration_stress_Pa"),
}
SHIFT_GRID_K = tuple(np.arange(-20.0, 20.01, 5.0))


@dataclass
class MaterialTest:
    source: str
    kind: str
    temperature_K: np.ndarray
    strain: np.ndarray
    stress_Pa: np.ndarray
    noise: float = 0.0

    @property
    def level(self) -> float:
        """The test's held quantity: its stress (isobaric) or temperature (pseudoelastic)."""
        return float(np.median(self.stress_Pa if self.kind == "isobaric"
                               else self.temperature_K))

    @property
    def measured(self) -> np.ndarray:
        return self.strain - self.strain.min() if self.kind == "isobaric" else self.stress_Pa


# what a material test of NiTi wire can hold, in SI: above 0 K and below the melt, strains of
# a few percent, stresses below the ultimate (a value outside is a unit or a typo)
RANGES = {"temperature": (1.0, 2000.0, "K"), "strain": (-0.2, 0.2, ""),
          "stress": (-5e9, 5e9, "Pa")}


def _column(frame: pd.DataFrame, quantity: str, src: str) -> np.ndarray:
    for name, factor in COLUMNS[quantity].items():
        if name in frame:
            values = pd.to_numeric(frame[name], errors="coerce").to_numpy(float)
            if not np.all(np.isfinite(values)):
                row = int(np.argmax(~np.isfinite(values)))
                raise InputError(src, name, f"NaN or non-numeric value at {data_row(row)}")
            values = values + CELSIUS if factor is None else values * factor
            lo, hi, unit = RANGES[quantity]
            outside = (values < lo) | (values > hi)
            if outside.any():
                row = int(np.argmax(outside))
                raise InputError(src, name, f"{values[row]:g} {unit} at {data_row(row)} is outside "
                                 f"{lo:g} to {hi:g} {unit}".replace("  ", " "))
            return values
    raise InputError(src, quantity, f"missing column; valid names: "
                     f"{', '.join(COLUMNS[quantity])}")


def load_material_test(path: str | Path, kind: str) -> MaterialTest:
    """Read one test; one error naming the file, the column and what is wrong."""
    src = str(path)
    if kind not in KINDS:
        raise InputError("--kind", kind, f"unknown test kind; valid: {', '.join(KINDS)}")
    path = Path(path)
    require_file(path, src)
    suffix = path.suffix.lower()
    try:
        if suffix == ".txt":
            raw = np.loadtxt(path, dtype=float, ndmin=2)
            if raw.shape[1] != 3:
                raise InputError(src, None, f"a .txt test has 3 columns ({', '.join(TEXT_COLUMNS)})"
                                 f", got {raw.shape[1]}")
            frame = pd.DataFrame(raw, columns=list(TEXT_COLUMNS))
        elif suffix == ".csv":
            frame = pd.read_csv(path)
        elif suffix == ".parquet":
            frame = pd.read_parquet(path)
        else:
            raise InputError(src, None, "must end in .txt, .csv or .parquet")
    except InputError:
        raise
    except Exception as exc:  # a damaged file: one line, not a traceback
        raise InputError(src, None, f"cannot be read as a table: {exc}") from None
    temp = _column(frame, "temperature", src)
    strain = _column(frame, "strain", src)
    stress = _column(frame, "stress", src)
    if len(frame) < MIN_ROWS:
        raise InputError(src, None, f"too short: {len(frame)} rows (at least {MIN_ROWS})")
    if kind == "isobaric":
        if np.ptp(temp) < 20.0:
            raise InputError(src, "temperature", f"spans {np.ptp(temp):.3g} K: an isobaric "
                             "test must cycle through the transformation (20 K at least)")
        if not np.ptp(strain) > 1e-4:
            raise InputError(src, "strain", "no transformation in the data: the strain "
                             "does not change")
    else:
        if np.ptp(temp) > 5.0:
            raise InputError(src, "temperature", f"varies by {np.ptp(temp):.3g} K: a "
                             "pseudoelastic test is isothermal")
        if not np.ptp(strain) > 5e-3:
            raise InputError(src, "strain", "no transformation in the data: the strain "
                             "spans less than 0.5 %")
    test = MaterialTest(src, kind, temp, strain, stress)
    floor = 1e-6 if kind == "isobaric" else 1e5
    return replace(test, noise=_noise_sd(test.measured, floor))


def material_parameters(keys: Sequence[str], base: Preset, where: str) -> list[FreeParameter]:
    out = []
    for p in parameters_for(keys, "v-wire", base, where=where):
        if p.key in TEMPERATURES:
            p = FreeParameter(p.key, "offset", 1.0, -MATERIAL_TEMPERATURE_K,
                              MATERIAL_TEMPERATURE_K)
        if p.key == "alpha_A_per_K" and "alpha_M_per_K" not in keys:
            p = replace(p, tied=("alpha_M_per_K",))
        out.append(p)
    return out


class MaterialProblem:
    def __init__(self, tests: Sequence[MaterialTest], base: Preset,
                 params: Sequence[FreeParameter], model: str = "modified"):
        self.tests, self.base, self.params, self.model = list(tests), base, list(params), model
        self.evaluations = 0
        self.size = sum(t.strain.size for t in self.tests)

    @property
    def coords(self) -> list[FreeParameter]:
        return self.params

    def preset(self, u: np.ndarray, base: Preset | None = None) -> Preset:
        base = base or self.base
        changed = {}
        for p, x in zip(self.params, u, strict=True):
            value = p.value(base[p.key], float(x))
            changed[p.key] = value
            for key in p.tied:
                changed[key] = value
        return base.with_overrides(changed, where="calibration trial")

    def predict(self, preset: Preset, test: MaterialTest) -> np.ndarray:
        m = Material.from_preset(preset, self.model)
        n = test.strain.size
        if test.kind == "isobaric":
            sigma = test.level
            s0 = m.initial_state(test.temperature_K[0], xi=1.0, stress=sigma)
            drive, temps, strain_driven = np.full(n - 1, sigma), test.temperature_K[1:], False
        else:
            temp = test.level
            s0 = m.initial_state(temp, xi=0.0, strain=float(test.strain[0]))
            drive, temps, strain_driven = test.strain[1:].copy(), np.full(n - 1, temp), True
        states, _, _, done = K.run_path(m.p, s0, np.ascontiguousarray(drive),
                                        np.ascontiguousarray(temps), strain_driven)
        if done <= n - 1:
            raise ReturnMappingError(f"{test.source}: the model fails at {data_row(done)}")
        if test.kind == "isobaric":
            eps = states[:, K.S_EPS]
            return eps - eps.min()
        return states[:, K.S_SIG]

    def __call__(self, u: np.ndarray, base: Preset | None = None) -> np.ndarray:
        self.evaluations += 1
        try:
            pre = self.preset(u, base)
            r = np.concatenate([(self.predict(pre, t) - t.measured) / t.noise
                                for t in self.tests])
        except (ReturnMappingError, SmasenseError, FloatingPointError, ValueError):
            return np.full(self.size, FAILED_RESIDUAL)
        return r if np.all(np.isfinite(r)) else np.full(self.size, FAILED_RESIDUAL)


@dataclass
class MaterialCalibration:
    base: Preset
    preset: Preset
    summary: FitSummary
    tests: list[MaterialTest]
    problem: MaterialProblem
    metrics: dict = field(default_factory=dict)
    seconds: float = 0.0
    forms: list = field(default_factory=list)


def calibrate_material(tests: Sequence[MaterialTest], base: Preset,
                       free: Sequence[str] | None = None, among: Sequence[str] | None = None,
                       sd_limit: float = SD_LIMIT, model: str = "modified",
                       progress: Callable[[int, str], None] | None = None
                       ) -> MaterialCalibration:
    """Fit the material of ``base`` to the tests (all of one kind)."""
    t0 = time.perf_counter()
    kinds = {t.kind for t in tests}
    if len(kinds) != 1:
        raise InputError("calibrate-material", "tests", "give tests of one kind")
    kind = kinds.pop()
    keys = list(free) if free is not None else list(among) if among is not None else (
        [*TEMPERATURES, *CANDIDATES[kind]])
    keys = [k for k in keys if free is not None or among is not None or k in base]
    params = material_parameters(keys, base, "--free" if free is not None else "candidates")
    problem = MaterialProblem(tests, base, params, model)

    def tick(status):
        return lambda n: progress(problem.evaluations, status) if progress else None

    # global stage: a common shift of the transformation temperatures
    idx = [i for i, p in enumerate(params) if p.key in TEMPERATURES]
    best_u, best = np.zeros(len(params)), math.inf
    for shift in (SHIFT_GRID_K if idx else (0.0,)):
        u = np.zeros(len(params))
        u[idx] = shift
        r = problem(u)
        if 0.5 * float(r @ r) < best:
            best_u, best = u, 0.5 * float(r @ r)
    fit = local_fit(problem, params, best_u, callback=tick("fitting"))
    dropped: dict[str, float] = {}
    if free is None:
        kept, dropped = select_identifiable([p.key for p in params], fit.jacobian,
                                            fit.residuals, sd_limit)
        if dropped:
            sub = [p for p in params if p.key in kept]
            u_sub = np.array([fit.u[params.index(p)] for p in sub])
            problem.params = params = sub
            fit = local_fit(problem, sub, u_sub, callback=tick("refitting"))
    a = analyse([p.key for p in params], fit.jacobian, fit.residuals)
    preset = problem.preset(fit.u)
    values = {p.key: preset[p.key] for p in params}
    errors = {p.key: abs(p.slope(base[p.key], float(u))) * float(sd)
              for p, u, sd in zip(params, fit.u, a.sd_u, strict=True)}
    summary = FitSummary(values, errors, {k: base[k] for k in dropped}, dropped,
                         a.correlation, a.singular_values, a.reduced_chi2, fit.cost,
                         problem.evaluations,
                         extra={"sd_u": dict(zip(values, a.sd_u.tolist(), strict=True))})
    # a tied key takes its fitted key's value (and standard error)
    summary.extra["tied"] = {key: p.key for p in params for key in p.tied}
    result = MaterialCalibration(base, preset, summary, list(tests), problem)
    rows = []
    for t in tests:
        e = problem.predict(preset, t) - t.measured
        rows.append({"test": t.source, "level": t.level, "rows": int(t.strain.size),
                     "rms": float(np.sqrt(np.mean(e ** 2))), "max": float(np.max(np.abs(e))),
                     "noise": t.noise})
    result.seconds = time.perf_counter() - t0
    result.metrics = {"kind": kind, "tests": rows, "reduced_chi2": a.reduced_chi2,
                      "cost": fit.cost, "evaluations": problem.evaluations,
                      "sd_limit": sd_limit, "seconds": result.seconds, "smasense": __version__}
    return result

