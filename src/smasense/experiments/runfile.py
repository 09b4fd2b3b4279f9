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

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import __version__
from .. import schema as S
from ..errors import InputError, data_row
from ..fileio import atomic_path, check_finite_frame, check_output, dumps_json
from ..material.constants import MODELS
from ..parameters import HARDENING_KINDS, YIELD_KINDS
from ..systems import all_systems, check_system, system_spec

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
        """The run as an estimator may see it: the divider channels and what is derived
        from them (``REQUIRED``), the rig metadata; no truth, and no sensor an estimator is
        meant to replace (laser, encoder, force sensor, thermocouple)."""
        keep = [c for c in REQUIRED if c in self.frame.columns]
        meta = {k: v for k, v in self.meta.items() if k != "truth"}
        return RunData(self.frame[keep].copy(), meta)


MIN_RATE_HZ, MAX_RATE_HZ = 1e-3, 1e6  # a DAQ's sample rate
# The metadata an estimator may use (docs/decisions.md, D21): validated before use; keys a
# later version adds are ignored.
RIG_META_SPEC = S.Table({
    "system": S.Field("string", default="v-wire", check=check_system),
    "preset": S.string(),
    "preset_values": S.Field("any", check=lambda v: None if isinstance(v, dict)
                             else "must be a table of preset key = value"),
    "preset_source": S.string(nullable=True),
    "model": S.string(MODELS, nullable=True),
    "hardening": S.string(HARDENING_KINDS, nullable=True),
    "yield": S.string(YIELD_KINDS, nullable=True),
    "series_resistor_ohm": S.number(1e-3, 1e6),
    "ambient_temperature_K": S.number(150.0, 500.0),
    "sample_rate_Hz": S.number(MIN_RATE_HZ, MAX_RATE_HZ),
    "v_total_noise_V": S.number(0.0, 10.0),
    "v_r0_noise_V": S.number(0.0, 10.0),
    "adc_bits": S.integer(8, 32),
    "v_total_range_V": S.number(0.1, 1e4),
    "v_r0_range_V": S.number(0.01, 1e4),
    "source_file": S.string(),
}, strict=False)
# the table formats smasense writes with the run columns' layout (major version 1); a file
# of another version is refused, not read as if it were this one
TABLE_FORMATS = ("smasense-run/1", "smasense-estimate/1", "smasense-map-fit/1")
META_SPEC = S.Table({
    "format": S.string(TABLE_FORMATS),
    "rig": S.table(RIG_META_SPEC),
    "truth": S.Field("any"),
    "provenance": S.Field("any"),
}, strict=False)
# what a DAQ on an SMA wire rig can read: far outside these a value is a unit mistake or
# a damaged file, and the estimators' arithmetic would overflow
MAX_ABS_VOLTAGE_V = 1e3
MIN_RESISTANCE_OHM, MAX_RESISTANCE_OHM = 1e-3, 1e6


def check_rig_meta(rig: Any, source: str) -> dict[str, Any]:
    """The validated ``rig`` metadata (types and ranges), or one error naming the key."""
    return RIG_META_SPEC.read(rig if rig is not None else {}, source, "rig")


def check_preset_values(rig: dict[str, Any], source: str):
    """The preset a run records, validated; a preset name without its values is refused:
    metadata never names a file to open (D21). None when the run records no preset."""
    values = rig.get("preset_values")
    if not values:
        if "preset" in rig:
            raise InputError(source, "rig.preset_values",
                             "missing: a run file carries its preset's values (smasense "
                             "simulate and convert record them); a preset name alone is "
                             "never opened")
        return None
    from ..parameters import preset_from_values

    return preset_from_values(rig.get("preset", "run preset"), values,
                              f"{source}: rig.preset_values")


def _check_suffix(path: Path, option: str = "out") -> str:
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise InputError(option, str(path), "must end in .csv or .parquet")
    return suffix


def check_run_output(path: str | Path, inputs=(), option: str = "out") -> Path:
    """A run or estimate file to write: its suffix, not an input, writable (before work)."""
    return check_output(path, option, inputs, suffixes=SUFFIXES)


def write_run(run: RunData, path: str | Path) -> Path:
    """Write atomically (no partial file on failure); a table that is empty or holds NaN
    or infinity, or metadata that is not finite, is refused and nothing is written."""
    path = Path(path)
    suffix = _check_suffix(path)
    if len(run.frame) == 0:
        raise InputError(str(path), None, "nothing to write: the table has no rows")
    check_finite_frame(run.frame, str(path))
    meta = dict(run.meta)
    meta.setdefault("format", FORMAT)
    text = dumps_json(meta, separators=(",", ":"))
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


def _parse_meta(raw: str, source: str) -> dict[str, Any]:
    try:
        meta = json.loads(raw)
    except ValueError as exc:
        raise InputError(source, "metadata", f"not valid JSON: {exc}") from None
    if not isinstance(meta, dict):
        raise InputError(source, "metadata", f"must be a JSON object, got {S.shown(meta)}")
    known = META_SPEC.read(meta, source)
    return known | {k: v for k, v in meta.items() if k not in META_SPEC.fields}


def _check_header(names: list[str], source: str) -> None:
    """A column named twice is ambiguous (pandas would rename the second): refuse it."""
    seen = set()
    for name in names:
        if name in seen:
            raise InputError(source, name, "column appears twice in the header")
        seen.add(name)


def read_table(path: str | Path, what: str = "run file", option: str = "RUN") -> RunData:
    """Any smasense table (run or estimate file) with its metadata checked against the
    metadata schema; the columns are checked by the readers that use them."""
    path = Path(path)
    src = str(path)
    S.require_file(path, src, what)
    suffix = _check_suffix(path, option)
    meta: dict[str, Any] = {}
    try:
        if suffix == ".csv":
            with path.open("r", encoding="utf-8") as fh:
                first = fh.readline()
                header = fh.readline() if first.startswith(CSV_PREFIX) else first
            skip = 0
            if first.startswith(CSV_PREFIX):
                meta = _parse_meta(first[len(CSV_PREFIX):], src)
                skip = 1
            _check_header(next(csv.reader([header]), []), src)
            frame = pd.read_csv(path, skiprows=skip, encoding="utf-8")
        else:
            import pyarrow.parquet as pq

            table = pq.read_table(path)
            raw = (table.schema.metadata or {}).get(b"smasense")
            if raw:
                try:
                    text = raw.decode("utf-8")
                except UnicodeDecodeError:
                    raise InputError(src, "metadata", "not UTF-8 text") from None
                meta = _parse_meta(text, src)
            frame = table.to_pandas()
    except InputError:
        raise
    except UnicodeDecodeError as exc:
        raise InputError(src, None, f"cannot read {what}: not UTF-8 text (byte {exc.start})"
                         ) from None
    except Exception as exc:  # a truncated or foreign file: one line naming it
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise InputError(src, None, f"cannot read {what}: {text[:200]}") from None
    return RunData(frame, meta)


def read_run(path: str | Path) -> RunData:
    """Read a run file written by smasense (or any file with the run columns): columns,
    ranges and the rig metadata are checked before anything uses them."""
    run = read_table(path)
    validate_run_frame(run.frame, str(path))
    if "rig" in run.meta:
        rig = run.meta["rig"]
        check_preset_values(rig, str(path))
        rate = rig.get("sample_rate_Hz")
        if rate is not None:
            dt = float(np.median(np.diff(run.frame["time_s"].to_numpy(float))))
            if abs(dt * rate - 1.0) > 0.01:
                raise InputError(str(path), "rig.sample_rate_Hz",
                                 f"{rate:g} Hz, but time_s advances {dt:g} s per sample "
                                 f"({1.0 / dt:.6g} Hz)")
    return run


ESTIMATOR_META_SPEC = S.Table({"estimator": S.string(), "preset": S.string(),
                               "preset_file": S.string(),
                               "stroke_tolerance": S.number(0.0, 1.0)}, strict=False)


def output_columns() -> tuple[str, ...]:
    """The registered systems' output columns (``delta_m``, ``theta_rad``, ...)."""
    return tuple(dict.fromkeys(spec.coordinate.column for spec in all_systems()))


def read_estimate(path: str | Path, option: str = "--estimate") -> RunData:
    """An estimate file of ``smasense estimate``: time and the output, finite, checked
    (``option``: what a wrong suffix is blamed on)."""
    est = read_table(path, "estimate file", option)
    src = str(path)
    f = est.frame
    outputs = output_columns()
    if "time_s" not in f or not set(outputs) & set(f.columns):
        raise InputError(src, "/".join(("time_s", *outputs)),
                         "missing column (not an estimate file?)")
    for col in f.columns:
        values = pd.to_numeric(f[col], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(values)
        if bad.any():
            raise InputError(src, col, f"NaN or non-numeric value at {data_row(np.argmax(bad))}")
        bound = 100.0 if col in outputs else 1e12  # m or rad; anything else
        if (np.abs(values) > bound).any():
            row = int(np.argmax(np.abs(values) > bound))
            raise InputError(src, col, f"{values[row]:g} at {data_row(row)} is beyond any actuator "
                             f"(|value| <= {bound:g})")
    if (np.diff(f["time_s"].to_numpy(float)) <= 0).any():
        raise InputError(src, "time_s", "time does not increase")
    if "estimator" in est.meta:
        est.meta["estimator"] = ESTIMATOR_META_SPEC.read(est.meta["estimator"], src,
                                                         "estimator")
    return est


# The range of every known column (lo, hi) by the end of its name: far outside it a value is
# a unit mistake or a damaged file (D20). Temperatures above absolute zero, ξ a fraction.
COLUMN_RANGES = {
    "_delta_m": (-10.0, 10.0), "_theta_rad": (-100.0, 100.0), "_temperature_K": (1e-9, 1e4),
    "_stress_Pa": (-1e11, 1e11), "_force_N": (-1e6, 1e6), "_xi": (0.0, 1.0),
    "_h_W_m2K": (0.0, 1e7), "_r_sma_ohm": (0.0, MAX_RESISTANCE_OHM), "_power_W": (0.0, 1e6),
    "_air_speed_m_per_s": (0.0, 1e3), "fan_level": (0.0, 4.0),
}


def _column_range(col: str) -> tuple[float, float]:
    for end, bounds in COLUMN_RANGES.items():
        if col.endswith(end):
            return bounds
    return (-1e12, 1e12)


def validate_run_frame(frame: pd.DataFrame, source: str) -> None:
    """Missing columns, NaN, values no DAQ reads, time going backwards, V_r <= 0, derived
    columns that do not follow from the channels: one error naming the field and the row."""
    for col in REQUIRED:
        if col not in frame.columns:
            raise InputError(source, col, "missing column")
    if len(frame) < 2:
        raise InputError(source, None, f"needs at least 2 samples, got {len(frame)}")

    def finite(col, lo=-math.inf, hi=math.inf):
        if frame[col].dtype == bool:
            raise InputError(source, col, "must be numbers, not true/false")
        values = pd.to_numeric(frame[col], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(values)
        if bad.any():
            raise InputError(source, col, f"NaN or non-numeric value at {data_row(np.argmax(bad))}")
        out = (values < lo) | (values > hi)
        if out.any():
            row = int(np.argmax(out))
            raise InputError(source, col, f"{values[row]:g} at {data_row(row)} is outside "
                             f"[{lo:g}, {hi:g}], what a rig reads")
        return values

    # the measured channels first, then what is derived from them
    t = finite("time_s", -1e12, 1e12)
    v_t = finite("v_total_V", -MAX_ABS_VOLTAGE_V, MAX_ABS_VOLTAGE_V)
    v_r = finite("v_r0_V", -MAX_ABS_VOLTAGE_V, MAX_ABS_VOLTAGE_V)
    dt = np.diff(t)
    if (dt <= 0).any():
        row = int(np.argmax(dt <= 0)) + 1
        raise InputError(source, "time_s", f"time does not increase at {data_row(row)} "
                         f"({t[row]:g} s after {t[row - 1]:g} s)")
    if (v_r <= 0).any():
        row = int(np.argmax(v_r <= 0))
        raise InputError(source, "v_r0_V", f"divider voltage <= 0 at {data_row(row)} "
                         f"({v_r[row]:g} V): R_sma = R0 (V_t - V_r)/V_r is undefined")
    v_sma = finite("v_sma_V", -MAX_ABS_VOLTAGE_V, MAX_ABS_VOLTAGE_V)
    # V_SMA = V_t - V_r, within the rounding of a file written to 10 digits
    off = np.abs(v_sma - (v_t - v_r)) > 1e-6 * (np.abs(v_t) + np.abs(v_r)) + 1e-9
    if off.any():
        row = int(np.argmax(off))
        raise InputError(source, "v_sma_V", f"{v_sma[row]:g} V at {data_row(row)} is not "
                         f"v_total_V - v_r0_V = {v_t[row] - v_r[row]:g} V")
    r = finite("r_sma_ohm", -MAX_RESISTANCE_OHM, MAX_RESISTANCE_OHM)
    if (r < MIN_RESISTANCE_OHM).any():
        row = int(np.argmax(r < MIN_RESISTANCE_OHM))
        raise InputError(source, "r_sma_ohm", f"resistance {r[row]:g} ohm at {data_row(row)}: "
                         f"below {MIN_RESISTANCE_OHM:g} ohm (V_t below V_r?)")
    # a sensor channel or a truth column, where present, has no gaps either: the errors
    # against it must mean something (D20)
    for col in frame.columns:
        if col.startswith(("measured_", "true_")) or col == "fan_level":
            finite(col, *_column_range(col))
        elif col.startswith("v_") and col.endswith("_V"):  # another sensor's voltage
            finite(col, -MAX_ABS_VOLTAGE_V, MAX_ABS_VOLTAGE_V)


# -- users' own data ------------------------------------------------------------------------
UNITS = {
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "min": 60.0},
    "voltage": {"V": 1.0, "mV": 1e-3},
    "length": {"m": 1.0, "mm": 1e-3, "um": 1e-6},
    "temperature": {"K": None, "degC": None, "degF": None},
    "angle": {"rad": 1.0, "deg": math.pi / 180.0},
    "force": {"N": 1.0, "mN": 1e-3},
}
BASE_MAPPED = {
    # run column: (mapping key, quantity, required); every system's rig has these
    "time_s": ("time", "time", True),
    "v_total_V": ("v_total", "voltage", True),
    "v_r0_V": ("v_r0", "voltage", True),
    "measured_temperature_K": ("temperature", "temperature", False),
}
FORMATS = ("csv", "parquet", "tdms")


def mapped_columns(system: str | None = None) -> dict[str, tuple[str, str, bool]]:
    """The run columns a column mapping may fill, with their roles: the rig's channels and
    the sensors of ``system`` (of every registered system if None)."""
    out = dict(BASE_MAPPED)
    for spec in ([system_spec(system)] if system else all_systems()):
        for role, (column, quantity) in spec.sensor_roles.items():
            out[column] = (role, quantity, False)
    return out


def _column_spec(quantity: str, required: bool) -> S.Field:
    # a unit is said, never assumed (D58): a laser's 5 (mm) read as metres is a wire of 5 m
    return S.table(S.Table({"name": S.string(required=True),
                            "unit": S.string(tuple(UNITS[quantity]), required=True)}),
                   required=required)


def mapping_spec() -> S.Table:
    """The schema of a column mapping (its column roles come from the registered systems)."""
    return S.Table({
        "source": S.table(S.Table({"format": S.string(FORMATS), "group": S.string()}),
                          default={}),
        "columns": S.table(S.Table({role: _column_spec(quantity, required)
                                    for role, quantity, required in mapped_columns().values()}),
                           required=True),
        "rig": S.table(S.Table(_rig_fields()), default={}),
    })


def _rig_fields() -> dict:
    """What a user says of the rig (a mapping's ``[rig]``, a live rig file)."""
    return {
        "system": S.Field("string", default="v-wire", check=check_system),
        "preset": S.string(),
        "model": S.string(MODELS),
        "hardening": S.string(HARDENING_KINDS),
        "yield": S.string(YIELD_KINDS),
        "series_resistor_ohm": S.number(1e-3, 1e6, default=5.0),
        "ambient_temperature_K": S.number(200.0, 450.0),
        "v_total_noise_V": S.number(0.0, 10.0),
        "v_r0_noise_V": S.number(0.0, 10.0),
    }


def _resolve_preset(rig: dict, folder: Path, src: str) -> None:
    """A named preset resolved now (a shipped name, or a path relative to ``folder``): the
    rig records its values, as a run file does."""
    if "preset" not in rig:
        return
    from ..parameters import load_preset, shipped_preset_names

    name = rig["preset"]
    if name not in shipped_preset_names() and not Path(name).is_absolute():
        name = str(folder / name)
    try:
        preset = load_preset(name)
    except InputError as exc:  # name the file where the preset was named
        text = str(exc).removeprefix("preset: ")
        raise InputError(src, "rig.preset", text) from None
    rig["preset_values"] = dict(preset.values)
    rig["preset_source"] = name
    rig["preset"] = preset.name


def load_rig(path: str | Path) -> dict[str, Any]:
    """A live rig file (``estimate - --follow --rig RIG.toml``): its ``[rig]`` table as the
    rig metadata of a run (system, preset values, R0, ambient, sample rate, noise)."""
    path = Path(path)
    src = str(path)
    spec = S.Table({"rig": S.table(S.Table({
        **_rig_fields(), "sample_rate_Hz": S.number(MIN_RATE_HZ, MAX_RATE_HZ,
                                                    required=True)}), required=True)})
    rig = spec.read(S.read_toml(path, "rig file"), src)["rig"]
    rig["system"] = system_spec(rig["system"]).name
    if "preset" not in rig:
        rig["preset"] = system_spec(rig["system"]).default_preset
    _resolve_preset(rig, path.parent, src)
    return rig


MAPPING_TABLES = ("source", "columns", "rig")


def _to_si(values: np.ndarray, quantity: str, unit: str) -> np.ndarray:
    if quantity == "temperature":
        if unit == "K":
            return values
        if unit == "degC":
            return values + 273.15
        return (values - 32.0) * 5.0 / 9.0 + 273.15
    return values * UNITS[quantity][unit]


def load_mapping(path: str | Path) -> dict[str, Any]:
    """A column mapping, checked against its schema; a named preset is resolved now (a
    shipped name, or a path relative to the mapping's folder)."""
    path = Path(path)
    src = str(path)
    data = mapping_spec().read(S.read_toml(path, "mapping file"), src)
    rig = data["rig"]
    rig["system"] = system_spec(rig["system"]).name
    mapped = mapped_columns(rig["system"])
    roles = {role for role, _, _ in mapped.values()}
    seen: dict[str, str] = {}
    for role, column in data["columns"].items():
        if role not in roles:
            raise InputError(src, f"columns.{role}", f"the {rig['system']} rig has no such "
                             f"channel; valid: {', '.join(sorted(roles))}")
        if column["name"] in seen:  # one channel cannot be two (V_r read as V_t: R = 0)
            raise InputError(src, f"columns.{role}", f"the same column {column['name']!r} as "
                             f"columns.{seen[column['name']]}")
        seen[column["name"]] = role
    _resolve_preset(rig, path.parent, src)
    data["_source"] = src
    return data


class _TdmsWarnings:
    """npTDMS reports a damaged file by logging warnings to stderr and reading on: collect
    them (they become the one error line) instead of letting them reach the terminal."""

    def __init__(self):
        self.messages: list[str] = []

    def filter(self, record) -> bool:
        self.messages.append(record.getMessage())
        return False

    def __enter__(self):
        from nptdms.log import log_manager

        self._handler = log_manager.console_handler
        self._handler.addFilter(self)
        return self

    def __exit__(self, *exc):
        self._handler.removeFilter(self)


def _read_columns(path: Path, fmt: str, group: str | None) -> dict[str, np.ndarray]:
    src = str(path)
    try:
        if fmt == "csv":
            frame = pd.read_csv(path, comment="#", encoding="utf-8")
            return {str(c): frame[c].to_numpy() for c in frame.columns}
        if fmt == "parquet":
            frame = pd.read_parquet(path)
            return {str(c): frame[c].to_numpy() for c in frame.columns}
        from nptdms import TdmsFile

        with _TdmsWarnings() as warned:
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
            columns = {ch.name: ch[:] for ch in chosen.channels()}
        if warned.messages:
            raise InputError(src, None, f"damaged TDMS file: {warned.messages[0]}")
        return columns
    except InputError:
        raise
    except UnicodeDecodeError as exc:
        raise InputError(src, None, f"cannot read as {fmt}: not UTF-8 text (byte {exc.start})"
                         ) from None
    except Exception as exc:  # a malformed file from another tool: say so in one line
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise InputError(src, None, f"cannot read as {fmt}: {text[:200]}") from None


def import_measurements(path: str | Path, mapping: dict[str, Any]) -> RunData:
    """Read a user's CSV, Parquet or TDMS file into the run format via a column mapping.

    R_sma and V_SMA are computed from V_t and V_r as the rig does (3.51).
    """
    path = Path(path)
    S.require_file(path, str(path), "data file")
    msrc = mapping.get("_source", "mapping")
    fmt = mapping.get("source", {}).get("format") or path.suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        raise InputError(msrc, "source.format", f"unknown format {fmt!r} (from the file's "
                         f"extension); valid: {', '.join(FORMATS)}")
    columns = _read_columns(path, fmt, mapping.get("source", {}).get("group"))
    out: dict[str, np.ndarray] = {}
    spec = mapping["columns"]
    rig = mapping.get("rig", {})
    system = system_spec(rig.get("system", "v-wire"), f"{msrc}: rig.system")
    mapped = mapped_columns(system.name)
    for run_col, (role, quantity, _) in mapped.items():
        if role not in spec:
            continue
        name = spec[role]["name"]
        if name not in columns:
            raise InputError(str(path), name, f"missing column (mapped as {role}); the file has "
                             f"{', '.join(map(str, list(columns)[:12]))}")
        try:
            raw = pd.to_numeric(pd.Series(columns[name]), errors="coerce").to_numpy(dtype=float)
        except (TypeError, ValueError):
            raise InputError(str(path), name, "not a column of numbers") from None
        out[run_col] = _to_si(raw, quantity, spec[role]["unit"])
    lengths = {len(v) for v in out.values()}
    if len(lengths) != 1:
        raise InputError(str(path), None, "mapped columns differ in length")
    r0 = float(rig.get("series_resistor_ohm", 5.0))
    frame = pd.DataFrame(out)
    frame["v_sma_V"] = frame["v_total_V"] - frame["v_r0_V"]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        frame["r_sma_ohm"] = r0 * frame["v_sma_V"] / frame["v_r0_V"]
    order = [c for c in ("time_s", "v_total_V", "v_r0_V", "v_sma_V", "r_sma_ohm",
                         *[c for c in mapped if c not in BASE_MAPPED], "measured_temperature_K")
             if c in frame]
    frame = frame[order]
    try:
        validate_run_frame(frame, str(path))
    except InputError as exc:
        if exc.field in mapped:  # name the user's column as well as the run's
            field = f"{spec[mapped[exc.field][0]]['name']} ({exc.field})"
            raise InputError(str(path), field, exc.problem) from None
        raise
    dt = np.diff(frame["time_s"].to_numpy())
    rate = 1.0 / float(np.median(dt))
    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        raise InputError(str(path), f"{spec['time']['name']} (time_s)",
                         f"{rate:.3g} samples per second is not a DAQ's rate (expected "
                         f"{MIN_RATE_HZ:g}-{MAX_RATE_HZ:g} Hz; is the unit right?)")
    if "preset_values" not in rig:
        from ..parameters import load_preset

        preset = load_preset(rig.get("preset", system.default_preset))
        preset_name, preset_values = preset.name, dict(preset.values)
    else:
        preset_name, preset_values = rig["preset"], rig["preset_values"]
    rig_meta = {
        "system": system.name,
        "preset": preset_name,
        "preset_values": preset_values,
        "model": rig.get("model", "modified"),
        "hardening": rig.get("hardening"),
        "yield": rig.get("yield"),
        "series_resistor_ohm": r0,
        "sample_rate_Hz": rate,
        "source_file": str(path),
    }
    if rig.get("preset_source"):
        rig_meta["preset_source"] = rig["preset_source"]
    for key in ("ambient_temperature_K", "v_total_noise_V", "v_r0_noise_V"):
        if key in rig:
            rig_meta[key] = float(rig[key])
    meta = {"format": FORMAT, "rig": rig_meta,
            "provenance": {"smasense": __version__, "imported_from": str(path),
                           "mapping": msrc}}
    return RunData(frame, meta)
