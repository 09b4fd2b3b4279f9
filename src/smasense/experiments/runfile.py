"""Run files: the one format for simulated runs and for users' own rig data.

A run file is a table, one row per sample, in CSV or Parquet:

| column | unit | meaning |
| --- | --- | --- |
| `time_s` | s | sample time, strictly increasing |
| `v_total_V` | V | measured voltage across wire + R0 (V_t) |
| `v_r0_V` | V | measured voltage across R0 (V_r), > 0 |
| `v_sma_V` | V | V_t - V_r, the estimators' input |
| `r_sma_ohm` | ohm | R0 (V_t - V_r)/V_r (3.51), the estimators' measurement |
| `measured_delta_m` | m | laser displacement, if measured (V-wire) |
| `measured_theta_rad` | rad | link angle from the encoder, if measured (manipulator) |
| `measured_force_N` | N | force along the wire, if measured (manipulator) |
| `measured_temperature_K` | K | thermocouple, if measured |
| `true_*`, `fan_level` | | simulated runs only: the truth, never shown to an estimator |

Metadata (a first line ``# smasense-run: {json}`` in CSV, the ``smasense`` key of the
Parquet schema) has three parts: ``rig`` (what an estimator may use: system, preset and its
values, R0, ambient temperature, sample rate, the channels' noise), ``truth`` (the scenario,
its truth overrides and fan events, the seed: for reproducing a run, not for estimating it)
and ``provenance`` (package version, command).
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import __version__
from ..errors import InputError
from ..fileio import atomic_path

FORMAT = "smasense-run/1"
CSV_PREFIX = "# smasense-run: "
REQUIRED = ("time_s", "v_total_V", "v_r0_V", "v_sma_V", "r_sma_ohm")
SUFFIXES = (".csv", ".parquet")


@dataclass
class RunData:
    frame: pd.DataFrame
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def rig(self) -> dict[str, Any]:
        return self.meta.get("rig", {})

    @property
    def system(self) -> str:
        return self.rig.get("system", "v-wire")

    @property
    def has_truth(self) -> bool:
        return any(c.startswith("true_") for c in self.frame.columns)

    def without_truth(self) -> RunData:
        """The run as an estimator may see it: no truth columns, no truth metadata."""
        keep = [c for c in self.frame.columns if not c.startswith("true_") and c != "fan_level"]
        meta = {k: v for k, v in self.meta.items() if k != "truth"}
        return RunData(self.frame[keep].copy(), meta)


def _check_suffix(path: Path, option: str = "--out") -> str:
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise InputError(option, str(path), "must end in .csv or .parquet")
    return suffix


def write_run(run: RunData, path: str | Path) -> Path:
    """Write atomically (no partial file on failure)."""
    path = Path(path)
    suffix = _check_suffix(path)
    meta = dict(run.meta)
    meta.setdefault("format", FORMAT)
    text = json.dumps(meta, separators=(",", ":"), default=_json_default)
    with atomic_path(path) as tmp:
        if suffix == ".csv":
            with tmp.open("w", encoding="utf-8", newline="") as fh:
                fh.write(CSV_PREFIX + text + "\n")
                run.frame.to_csv(fh, index=False, float_format="%.10g")
        else:
            import pyarrow as pa
            import pyarrow.parquet as pq

            table = pa.Table.from_pandas(run.frame, preserve_index=False)
            table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                                   b"smasense": text.encode()})
            pq.write_table(table, tmp)
    return path


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def read_table(path: str | Path, what: str = "run file") -> RunData:
    """Any smasense table (run or estimate file) with its metadata, unvalidated."""
    path = Path(path)
    if not path.is_file():
        raise InputError(str(path), None, f"no such {what}")
    suffix = _check_suffix(path, "RUN")
    meta: dict[str, Any] = {}
    try:
        if suffix == ".csv":
            with path.open("r", encoding="utf-8") as fh:
                first = fh.readline()
            skip = 0
            if first.startswith(CSV_PREFIX):
                meta = json.loads(first[len(CSV_PREFIX):])
                skip = 1
            frame = pd.read_csv(path, skiprows=skip)
        else:
            import pyarrow.parquet as pq

            table = pq.read_table(path)
            raw = (table.schema.metadata or {}).get(b"smasense")
            if raw:
                meta = json.loads(raw.decode())
            frame = table.to_pandas()
    except (ValueError, OSError, json.JSONDecodeError) as exc:
        raise InputError(str(path), None, f"cannot read {what}: {exc}") from None
    return RunData(frame, meta)


def read_run(path: str | Path) -> RunData:
    """Read a run file written by smasense (or any file with the run columns)."""
    run = read_table(path)
    validate_run_frame(run.frame, str(path))
    return run


def validate_run_frame(frame: pd.DataFrame, source: str) -> None:
    """Missing columns, NaN, time going backwards, V_r <= 0: one error naming the field."""
    for col in REQUIRED:
        if col not in frame.columns:
            raise InputError(source, col, "missing column")
    if len(frame) < 2:
        raise InputError(source, None, f"needs at least 2 samples, got {len(frame)}")

    def finite(col):
        values = pd.to_numeric(frame[col], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(values)
        if bad.any():
            raise InputError(source, col, f"NaN or non-numeric value at row {int(np.argmax(bad))}")
        return values

    # the measured channels first, then what is derived from them
    t = finite("time_s")
    finite("v_total_V")
    v_r = finite("v_r0_V")
    dt = np.diff(t)
    if (dt <= 0).any():
        row = int(np.argmax(dt <= 0)) + 1
        raise InputError(source, "time_s", f"time does not increase at row {row} "
                         f"({t[row]:g} s after {t[row - 1]:g} s)")
    if (v_r <= 0).any():
        row = int(np.argmax(v_r <= 0))
        raise InputError(source, "v_r0_V", f"divider voltage <= 0 at row {row} "
                         f"({v_r[row]:g} V): R_sma = R0 (V_t - V_r)/V_r is undefined")
    finite("v_sma_V")
    finite("r_sma_ohm")


# -- users' own data ------------------------------------------------------------------------
UNITS = {
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "min": 60.0},
    "voltage": {"V": 1.0, "mV": 1e-3},
    "length": {"m": 1.0, "mm": 1e-3, "um": 1e-6},
    "temperature": {"K": None, "degC": None, "degF": None},
    "angle": {"rad": 1.0, "deg": math.pi / 180.0},
    "force": {"N": 1.0, "mN": 1e-3},
}
MAPPED = {
    # run column: (mapping key, quantity, required)
    "time_s": ("time", "time", True),
    "v_total_V": ("v_total", "voltage", True),
    "v_r0_V": ("v_r0", "voltage", True),
    "measured_delta_m": ("displacement", "length", False),
    "measured_temperature_K": ("temperature", "temperature", False),
    "measured_theta_rad": ("angle", "angle", False),  # the manipulator's encoder, absolute
    "measured_force_N": ("force", "force", False),
}
MAPPING_TABLES = ("source", "columns", "rig")
SOURCE_KEYS = ("format", "group")
RIG_KEYS = ("system", "preset", "series_resistor_ohm", "ambient_temperature_K",
            "v_total_noise_V", "v_r0_noise_V")


def _to_si(values: np.ndarray, quantity: str, unit: str, where: str) -> np.ndarray:
    table = UNITS[quantity]
    if unit not in table:
        raise InputError(where, "unit", f"unknown {quantity} unit {unit!r}; valid: "
                         f"{', '.join(table)}")
    if quantity == "temperature":
        if unit == "K":
            return values
        if unit == "degC":
            return values + 273.15
        return (values - 32.0) * 5.0 / 9.0 + 273.15
    return values * table[unit]


def load_mapping(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise InputError(str(path), None, "no such mapping file")
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(str(path), None, f"malformed TOML: {exc}") from None
    src = str(path)
    for name in data:
        if name not in MAPPING_TABLES:
            raise InputError(src, f"[{name}]", f"unknown table; valid: {', '.join(MAPPING_TABLES)}")
    for key in data.get("source", {}):
        if key not in SOURCE_KEYS:
            raise InputError(src, f"source.{key}", f"unknown key; valid: {', '.join(SOURCE_KEYS)}")
    for key in data.get("rig", {}):
        if key not in RIG_KEYS:
            raise InputError(src, f"rig.{key}", f"unknown key; valid: {', '.join(RIG_KEYS)}")
    cols = data.get("columns")
    if not isinstance(cols, dict):
        raise InputError(src, "[columns]", "missing table")
    known = {m[0] for m in MAPPED.values()}
    for key, spec in cols.items():
        if key not in known:
            raise InputError(src, f"columns.{key}", f"unknown column role; valid: "
                             f"{', '.join(sorted(known))}")
        if not isinstance(spec, dict) or "name" not in spec:
            raise InputError(src, f"columns.{key}", "must be {{ name = \"...\", unit = \"...\" }}")
        extra = set(spec) - {"name", "unit"}
        if extra:
            raise InputError(src, f"columns.{key}.{sorted(extra)[0]}",
                             "unknown key; valid: name, unit")
    data["_source"] = src
    return data


def _read_table(path: Path, fmt: str, group: str | None) -> dict[str, np.ndarray]:
    src = str(path)
    try:
        if fmt == "csv":
            frame = pd.read_csv(path, comment="#")
            return {c: frame[c].to_numpy() for c in frame.columns}
        if fmt == "parquet":
            frame = pd.read_parquet(path)
            return {c: frame[c].to_numpy() for c in frame.columns}
        if fmt == "tdms":
            from nptdms import TdmsFile

            tdms = TdmsFile.read(path)
            groups = tdms.groups()
            if not groups:
                raise InputError(src, None, "TDMS file has no groups")
            if group is None:
                chosen = groups[0]
            else:
                names = [g.name for g in groups]
                if group not in names:
                    raise InputError(src, "source.group", f"no group {group!r}; the file has "
                                     f"{', '.join(names)}")
                chosen = tdms[group]
            return {ch.name: ch[:] for ch in chosen.channels()}
    except InputError:
        raise
    except Exception as exc:  # a malformed file from another tool: say so in one line
        raise InputError(src, None, f"cannot read as {fmt}: {exc}") from None
    raise InputError(src, "source.format", f"unknown format {fmt!r}; valid: csv, parquet, tdms")


def import_measurements(path: str | Path, mapping: dict[str, Any]) -> RunData:
    """Read a user's CSV, Parquet or TDMS file into the run format via a column mapping.

    R_sma and V_SMA are computed from V_t and V_r as the rig does (3.51).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(str(path), None, "no such data file")
    msrc = mapping.get("_source", "mapping")
    fmt = mapping.get("source", {}).get("format") or path.suffix.lower().lstrip(".")
    columns = _read_table(path, fmt, mapping.get("source", {}).get("group"))
    out: dict[str, np.ndarray] = {}
    spec = mapping["columns"]
    for run_col, (role, quantity, required) in MAPPED.items():
        if role not in spec:
            if required:
                raise InputError(msrc, f"columns.{role}", "missing (required) column mapping")
            continue
        name = spec[role]["name"]
        unit = spec[role].get("unit", {"time": "s", "voltage": "V", "length": "m",
                                       "temperature": "K"}[quantity])
        if name not in columns:
            raise InputError(str(path), name, f"missing column (mapped as {role}); the file has "
                             f"{', '.join(map(str, list(columns)[:12]))}")
        raw = pd.to_numeric(pd.Series(columns[name]), errors="coerce").to_numpy(dtype=float)
        out[run_col] = _to_si(raw, quantity, unit, f"{msrc}: columns.{role}")
    lengths = {len(v) for v in out.values()}
    if len(lengths) != 1:
        raise InputError(str(path), None, "mapped columns differ in length")
    rig = dict(mapping.get("rig", {}))
    r0 = float(rig.get("series_resistor_ohm", 5.0))
    if not r0 > 0:
        raise InputError(msrc, "rig.series_resistor_ohm", f"must be > 0, got {r0:g}")
    frame = pd.DataFrame(out)
    for col in ("time_s", "v_total_V", "v_r0_V"):
        bad = ~np.isfinite(frame[col].to_numpy())
        if bad.any():
            raise InputError(str(path), spec[MAPPED[col][0]]["name"],
                             f"NaN or non-numeric value at row {int(np.argmax(bad))}")
    frame["v_sma_V"] = frame["v_total_V"] - frame["v_r0_V"]
    with np.errstate(divide="ignore", invalid="ignore"):
        frame["r_sma_ohm"] = r0 * frame["v_sma_V"] / frame["v_r0_V"]
    order = [c for c in ("time_s", "v_total_V", "v_r0_V", "v_sma_V", "r_sma_ohm",
                         "measured_delta_m", "measured_theta_rad", "measured_force_N",
                         "measured_temperature_K") if c in frame]
    frame = frame[order]
    try:
        validate_run_frame(frame, str(path))
    except InputError as exc:
        if exc.field in ("v_r0_V", "time_s"):
            role = MAPPED[exc.field][0]
            field = f"{spec[role]['name']} ({exc.field})"
            raise InputError(str(path), field, exc.problem) from None
        raise
    dt = np.diff(frame["time_s"].to_numpy())
    rate = 1.0 / float(np.median(dt))
    system = rig.get("system", "v-wire")
    if system not in ("v-wire", "manipulator"):
        raise InputError(msrc, "rig.system", f"unknown system {system!r}; valid: v-wire, "
                         "manipulator")
    rig_meta = {
        "system": system,
        "preset": rig.get("preset", "manipulator-table5.3" if system == "manipulator"
                          else "wire-table4.3"),
        "series_resistor_ohm": r0,
        "sample_rate_Hz": rate,
        "source_file": str(path),
    }
    if "ambient_temperature_K" in rig:
        rig_meta["ambient_temperature_K"] = float(rig["ambient_temperature_K"])
    for key in ("v_total_noise_V", "v_r0_noise_V"):
        if key in rig:
            rig_meta[key] = float(rig[key])
    if not math.isfinite(rate):
        raise InputError(str(path), "time_s", "cannot infer a sample rate")
    meta = {"format": FORMAT, "rig": rig_meta,
            "provenance": {"smasense": __version__, "imported_from": str(path),
                           "mapping": msrc}}
    return RunData(frame, meta)
