"""The bad-input contract, fuzzed: every malformed file or option a user can give.

For each file kind (scenario, run file, column mapping and the data it maps, preset, LSTM
model) hypothesis draws malformed variants -- wrong TOML/JSON types, non-finite and absurd
numbers, unknown keys, missing tables, truncation, bytes that are not UTF-8 -- and for each
command that reads it the test asserts the contract of the README: exit code 2, exactly one
line on stderr (``smasense: error: ...``), no traceback, a pre-existing ``--out``
byte-for-byte unchanged, every input unchanged, no file written and no temporary file left.
Paths equal to an input, outputs that cannot be written and absurd sizes are checked for
every command that writes.
"""

from __future__ import annotations

import copy
import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from smasense.cli import main
from smasense.experiments import RunData, run_scenario, scenario_from_dict, write_run

FUZZ = settings(max_examples=40, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])
# invalid for every numeric key of every file (each has a finite range within ±1e299)
BAD_NUMBERS = [math.nan, math.inf, -math.inf, 1e300, -1e300, "7", True, [1.0, 2.0], {"a": 1.0}]
BAD_STRINGS = [3, 2.5, True, [1], {"a": "b"}, "no-such-choice-xyz"]

SCENARIO = {
    "scenario": {"name": "fuzz", "system": "v-wire", "preset": "wire-table4.3",
                 "duration_s": 12.0, "time_step_s": 0.01, "sample_rate_Hz": 20.0,
                 "ambient_temperature_K": 296.68, "seed": 3},
    "voltage": {"points": [[0.0, 1.0], [3.0, 1.0], [8.0, 12.0], [12.0, 1.0]]},
    "fan": [{"start_s": 6.0, "duration_s": 2.0, "level": "medium"}],
    "fan_model": {"time_constant_s": 0.5, "air_speed_high_m_per_s": 2.5},
    "rig": {"series_resistor_ohm": 5.0, "v_total_noise_V": 2e-3, "adc_bits": 24},
    "truth_overrides": {"h0_W_per_m2K": 1.05},
}
SCENARIO_NUMBERS = [("scenario", k) for k in ("duration_s", "time_step_s", "sample_rate_Hz",
                                               "ambient_temperature_K", "seed")] + [
    ("fan_model", "time_constant_s"), ("fan_model", "air_speed_high_m_per_s"),
    ("rig", "series_resistor_ohm"), ("rig", "v_total_noise_V"), ("rig", "adc_bits"),
    ("rig", "laser_zero_V"), ("truth_overrides", "h0_W_per_m2K")]
SCENARIO_STRINGS = [("scenario", k) for k in ("name", "system", "model", "hardening", "yield")]
BAD_POINTS = ["x", [[0.0, 1.0]], [[0.0, "a"], [1.0, 1.0]], [[1.0, 1.0], [2.0, 2.0]],
              [[0.0, 1.0], [0.0, 2.0]], [[0.0, 25.0], [1.0, 1.0]], [[0.0, math.nan], [1, 1]],
              [[0.0, 1.0, 2.0], [1.0, 1.0]], [[0.0, -1.0], [1.0, 1.0]], {"a": 1}]
BAD_LEVELS = [{"ramp_s": -20.0}, {"ramp_s": 0.0}, {"peaks_v": "x"}, {"peaks_v": [30.0]},
              {"full_v": math.nan}, {"pause_s": 1e300}, {"bogus": 1.0}, "levels",
              {"peaks_v": [1.0, math.inf]}]
BAD_FANS = ["x", [1], [{"start_s": -1.0, "duration_s": 1.0, "level": "low"}],
            [{"start_s": 1.0, "duration_s": 0.0, "level": "low"}],
            [{"start_s": 1.0, "duration_s": 1.0}],
            [{"start_s": 1.0, "duration_s": 1.0, "level": "low", "air_speed_m_per_s": 2.0}],
            [{"start_s": 1.0, "duration_s": 100.0, "level": "low"}],
            [{"start_s": 1.0, "duration_s": 3.0, "level": "low"},
             {"start_s": 2.0, "duration_s": 1.0, "level": "low"}],
            [{"start_s": 1.0, "duration_s": 1.0, "level": "loud"}],
            [{"start_s": 1.0, "duration_s": 1.0, "speed": 2.0, "level": "low"}]]


# -- the contract ---------------------------------------------------------------------------
class Workspace:
    """A folder of inputs and a pre-existing output, snapshotted before each command."""

    def __init__(self, root: Path):
        self.root = root

    def snapshot(self) -> dict[Path, bytes]:
        return {p: p.read_bytes() for p in self.root.rglob("*") if p.is_file()}


def refused(capsys, ws: Workspace, *argv) -> str:
    """Run the command; assert the bad-input contract; return the error line."""
    before = ws.snapshot()
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    err = captured.err
    assert code == 2, f"exit {code} for {argv}: {err or captured.out}"
    assert err.startswith("smasense: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err and "Warning" not in err, err
    after = ws.snapshot()
    assert after.keys() == before.keys(), f"files added or removed: {after.keys() ^ before.keys()}"
    for path, content in before.items():
        assert after[path] == content, f"{path} changed"
    return err


@pytest.fixture(scope="module")
def valid_run():
    sc = scenario_from_dict(copy.deepcopy(SCENARIO), "fuzz.toml")
    return run_scenario(sc)


@pytest.fixture
def ws(tmp_path, valid_run):
    """Inputs of every kind, valid, and an existing output file to protect."""
    write_run(valid_run, tmp_path / "run.csv")
    write_run(valid_run, tmp_path / "run.parquet")
    (tmp_path / "scenario.toml").write_text(tomli_w.dumps(SCENARIO))
    (tmp_path / "out.csv").write_text("precious\n")
    (tmp_path / "out.parquet").write_bytes(b"precious")
    (tmp_path / "out.png").write_bytes(b"precious")
    f = valid_run.frame
    pd.DataFrame({"Time": f.time_s * 1e3, "Vt": f.v_total_V, "Vr": f.v_r0_V,
                  "Laser": f.measured_delta_m * 1e3}).to_csv(tmp_path / "raw.csv", index=False)
    (tmp_path / "map.toml").write_text(tomli_w.dumps(MAPPING))
    shutil.copy(_preset_file(), tmp_path / "preset.toml")
    return Workspace(tmp_path)


def _preset_file() -> Path:
    from importlib import resources

    with resources.as_file(resources.files("smasense.presets") / "wire-table4.3.toml") as p:
        return Path(p)


def _fresh(ws: Workspace) -> Path:
    return Path(tempfile.mkdtemp(dir=ws.root, prefix="case-"))


def _set(data: dict, path: tuple, value):
    d = copy.deepcopy(data)
    node = d
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return d


def _write_toml_or_raw(target: Path, data: dict) -> None:
    """TOML where the value has a TOML form; values it cannot hold (None) are skipped."""
    target.write_text(tomli_w.dumps(data))


# -- scenarios --------------------------------------------------------------------------------
@FUZZ
@given(key=st.sampled_from(SCENARIO_NUMBERS), value=st.sampled_from(BAD_NUMBERS))
def test_scenario_bad_numbers(capsys, ws, key, value):
    case = _fresh(ws)
    scen = case / "s.toml"
    _write_toml_or_raw(scen, _set(SCENARIO, key, value))
    err = refused(capsys, ws, "simulate", scen, "--out", ws.root / "out.csv")
    assert key[-1] in err


@FUZZ
@given(key=st.sampled_from(SCENARIO_STRINGS), value=st.sampled_from(BAD_STRINGS))
def test_scenario_bad_strings(capsys, ws, key, value):
    if key[-1] == "name" and isinstance(value, str):
        value = 3  # any string is a name
    case = _fresh(ws)
    scen = case / "s.toml"
    _write_toml_or_raw(scen, _set(SCENARIO, key, value))
    refused(capsys, ws, "simulate", scen, "--out", ws.root / "out.parquet")


@FUZZ
@given(table=st.sampled_from(["voltage", "fan", "levels"]), index=st.integers(0, 9))
def test_scenario_bad_voltage_and_fans(capsys, ws, table, index):
    data = copy.deepcopy(SCENARIO)
    if table == "voltage":
        data["voltage"] = {"points": BAD_POINTS[index]}
    elif table == "fan":
        data["fan"] = BAD_FANS[index]
    else:
        data["voltage"] = {"protocol": "partial-heating",
                           "levels": BAD_LEVELS[index % len(BAD_LEVELS)]}
        del data["scenario"]["duration_s"]
        data["fan"] = []
    case = _fresh(ws)
    scen = case / "s.toml"
    _write_toml_or_raw(scen, data)
    refused(capsys, ws, "simulate", scen, "--out", ws.root / "out.csv")


@FUZZ
@given(damage=st.sampled_from(["unknown-table", "unknown-key", "no-scenario", "no-voltage",
                               "table-as-value", "utf8", "truncated", "empty", "zero-volts",
                               "huge", "rate"]))
def test_scenario_structure(capsys, ws, damage):
    data = copy.deepcopy(SCENARIO)
    text = None
    if damage == "unknown-table":
        data["extra"] = {"a": 1}
    elif damage == "unknown-key":
        data["scenario"]["duraton_s"] = 3.0
    elif damage == "no-scenario":
        del data["scenario"]
    elif damage == "no-voltage":
        del data["voltage"]
    elif damage == "table-as-value":
        data["rig"] = 3
    elif damage == "zero-volts":
        data["voltage"] = {"points": [[0.0, 0.0], [12.0, 0.0]]}
        data["fan"] = []
    elif damage == "huge":
        data["scenario"]["duration_s"] = 1e12
        data["fan"] = []
    elif damage == "rate":
        data["scenario"]["sample_rate_Hz"] = 30.0
    if damage in ("utf8", "truncated", "empty"):
        raw = tomli_w.dumps(data).encode()
        text = {"utf8": raw.replace(b"fuzz", b"fu\xff\xfez"), "empty": b"",
                "truncated": raw[: raw.index(b'preset = "') + 12]}[damage]
    case = _fresh(ws)
    scen = case / "s.toml"
    if text is None:
        _write_toml_or_raw(scen, data)
    else:
        scen.write_bytes(text)
    refused(capsys, ws, "simulate", scen, "--out", ws.root / "out.csv")


# -- run files --------------------------------------------------------------------------------
def _csv_with_meta(meta_text: str, frame: pd.DataFrame) -> str:
    return "# smasense-run: " + meta_text + "\n" + frame.to_csv(index=False)


RIG_BAD = [("series_resistor_ohm", -5.0), ("series_resistor_ohm", "5"), ("sample_rate_Hz", 0.0),
           ("sample_rate_Hz", "fast"), ("v_total_noise_V", -1.0), ("v_r0_noise_V", "x"),
           ("ambient_temperature_K", -3.0), ("system", "tripod"), ("preset_values", 3),
           ("preset_values", {"E_A_Pa": "x"}), ("preset_values", {"bogus": 1.0}),
           ("preset_values", None), ("model", "nope"), ("hardening", 7), ("adc_bits", 3.5),
           ("sample_rate_Hz", 40.0), ("sample_rate_Hz", 1e-300), ("series_resistor_ohm", 1e-320),
           ("preset_values", {"__patch__": {"wire_diameter_m": 1e-300}}),
           ("preset_values", {"__patch__": {"rho_A0_ohm_m": 1e-300}}),
           ("preset_values", {"__patch__": {"E_A_Pa": 1e300}}),
           ("preset_values", {"__patch__": {"h0_W_per_m2K": 1e300}})]


@FUZZ
@given(item=st.sampled_from(RIG_BAD), fmt=st.sampled_from(["csv", "parquet"]),
       command=st.sampled_from(["estimate", "plot"]))
def test_run_metadata_rig(capsys, ws, valid_run, item, fmt, command):
    key, value = item
    meta = copy.deepcopy(valid_run.meta)
    if value is None:
        meta["rig"].pop(key)
    elif isinstance(value, dict) and "__patch__" in value:
        meta["rig"][key].update(value["__patch__"])
    else:
        meta["rig"][key] = value
    case = _fresh(ws)
    target = case / f"r.{fmt}"
    _write_run_raw(target, valid_run.frame, json.dumps(meta))
    _run_command(capsys, ws, command, target)


@FUZZ
@given(meta=st.sampled_from(["[1, 2]", '"text"', "3", '{"rig": 3}', '{"rig": [1]}',
                             '{"rig": {"preset": "wire-table4.3"}}', "{not json", "null",
                             '{"rig": {"sample_rate_Hz": NaN}}']),
       fmt=st.sampled_from(["csv", "parquet"]))
def test_run_metadata_shape(capsys, ws, valid_run, meta, fmt):
    case = _fresh(ws)
    target = case / f"r.{fmt}"
    _write_run_raw(target, valid_run.frame, meta)
    _run_command(capsys, ws, "estimate", target)


COLUMN_DAMAGE = ["nan", "inf", "huge", "text", "drop", "one-row", "backwards", "vr-zero",
                 "r-negative", "laser-nan", "truth-nan", "boolean", "inconsistent", "r-tiny",
                 "duplicate-header", "laser-huge", "temperature-negative", "laser-volts-nan"]


@FUZZ
@given(damage=st.sampled_from(COLUMN_DAMAGE), row=st.integers(1, 200),
       column=st.sampled_from(["time_s", "v_total_V", "v_r0_V", "v_sma_V", "r_sma_ohm"]),
       fmt=st.sampled_from(["csv", "parquet"]), command=st.sampled_from(["estimate", "plot"]))
def test_run_columns(capsys, ws, valid_run, damage, row, column, fmt, command):
    f = valid_run.frame.copy()
    if damage == "nan":
        f[column] = f[column].astype(float)
        f.loc[row, column] = math.nan
    elif damage == "inf":
        f.loc[row, column] = math.inf
    elif damage == "huge":
        f.loc[row, column] = 1e300
    elif damage == "text":
        f[column] = f[column].astype(object)
        f.loc[row, column] = "n/a"
    elif damage == "drop":
        f = f.drop(columns=[column])
    elif damage == "one-row":
        f = f.iloc[:1]
    elif damage == "backwards":
        f.loc[row, "time_s"] = f.time_s.iloc[row - 1] - 1.0
    elif damage == "vr-zero":
        f.loc[row, "v_r0_V"] = 0.0
    elif damage == "r-negative":
        f.loc[row, "r_sma_ohm"] = -3.0
    elif damage == "laser-nan":
        f.loc[row, "measured_delta_m"] = math.nan
    elif damage == "truth-nan":
        f.loc[row, "true_delta_m"] = math.nan
    elif damage == "boolean":
        f[column] = f[column] > f[column].median()
    elif damage == "inconsistent":
        f.loc[row, "v_sma_V"] = f.v_sma_V.iloc[row] + 0.5
    elif damage == "r-tiny":
        f.loc[row, "r_sma_ohm"] = 1e-300
    elif damage == "laser-huge":
        f.loc[row, "measured_delta_m"] = 1e9
    elif damage == "temperature-negative":
        f.loc[row, "measured_temperature_K"] = -30.0
    elif damage == "laser-volts-nan":  # a sensor's raw voltage carries no gaps either (D20)
        f.loc[row, "v_laser_V"] = math.nan
    elif damage == "duplicate-header":
        f = f.rename(columns={"v_laser_V": column})
        fmt = "csv"
    case = _fresh(ws)
    target = case / f"r.{fmt}"
    if fmt == "parquet" and (f.dtypes.eq(object).any() or f.columns.duplicated().any()):
        fmt = "csv"
        target = case / "r.csv"
    _write_run_raw(target, f, json.dumps(valid_run.meta))
    _run_command(capsys, ws, command, target)


@FUZZ
@given(cut=st.floats(0.01, 0.99), fmt=st.sampled_from(["csv", "parquet"]),
       damage=st.sampled_from(["truncate", "utf8", "empty", "garbage"]))
def test_run_file_bytes(capsys, ws, cut, fmt, damage):
    raw = (ws.root / f"run.{fmt}").read_bytes()
    if damage == "truncate":
        if fmt == "csv":  # inside the metadata line: a CSV cut at a row is a shorter run
            first = raw.index(b"\n")
            raw = raw[: max(20, int(first * cut))]
        else:
            raw = raw[: int(len(raw) * cut)]
    elif damage == "utf8":
        k = int(len(raw) * cut) if fmt == "parquet" else raw.index(b"\n") // 2
        raw = raw[:k] + b"\xff\xfe\xfa" + raw[k + 3:]
        if fmt == "parquet":
            raw = raw[: len(raw) - 8]  # a damaged footer: never a valid file
    elif damage == "empty":
        raw = b""
    else:
        raw = bytes((i * 37) % 256 for i in range(500))
    case = _fresh(ws)
    target = case / f"r.{fmt}"
    target.write_bytes(raw)
    _run_command(capsys, ws, "estimate", target)


def _write_run_raw(target: Path, frame: pd.DataFrame, meta_text: str) -> None:
    if target.suffix == ".csv":
        target.write_text(_csv_with_meta(meta_text, frame))
    else:
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pandas(frame, preserve_index=False)
        table = table.replace_schema_metadata({b"smasense": meta_text.encode()})
        pq.write_table(table, target)


def _run_command(capsys, ws, command: str, target: Path) -> str:
    if command == "estimate":
        return refused(capsys, ws, "estimate", target, "--estimator", "ekf", "--out",
                       ws.root / "out.csv")
    return refused(capsys, ws, "plot", target, "--out", ws.root / "out.png")


# -- column mappings and the data they map -------------------------------------------------------
MAPPING = {
    "source": {"format": "csv"},
    "columns": {"time": {"name": "Time", "unit": "ms"}, "v_total": {"name": "Vt", "unit": "V"},
                "v_r0": {"name": "Vr", "unit": "V"},
                "displacement": {"name": "Laser", "unit": "mm"}},
    "rig": {"preset": "wire-table4.3", "series_resistor_ohm": 5.0,
            "ambient_temperature_K": 296.68},
}
MAPPING_BAD = [(("columns", "time"), 3), (("columns", "time", "unit"), 5),
               (("columns", "time", "unit"), "hours"), (("columns", "v_r0", "name"), ["Vr"]),
               (("columns", "v_total"), {"unit": "V"}), (("columns", "v_total"), {"name": "Vt"}),
               (("columns", "speed"), {"name": "S"}),
               (("rig", "series_resistor_ohm"), "x"), (("rig", "series_resistor_ohm"), math.nan),
               (("rig", "series_resistor_ohm"), 0.0), (("rig", "ambient_temperature_K"), 1e300),
               (("rig", "preset"), "no-such-preset"), (("rig", "preset"), "missing.toml"),
               (("rig", "system"), "tripod"), (("rig", "bogus"), 1.0),
               (("columns", "v_r0", "name"), "Vt"),  # one channel read as two
               (("source", "format"), "xlsx"), (("source", "group"), 3), (("extra",), {}),
               (("columns", "v_r0", "name"), "NoSuchColumn"), (("rig",), "x")]


@FUZZ
@given(item=st.sampled_from(MAPPING_BAD))
def test_mapping_bad_values(capsys, ws, item):
    path, value = item
    case = _fresh(ws)
    mapping = case / "m.toml"
    _write_toml_or_raw(mapping, _set(MAPPING, path, value))
    refused(capsys, ws, "convert", ws.root / "raw.csv", "--mapping", mapping, "--out",
            ws.root / "out.csv")


def test_a_mapping_without_its_rig_table_is_the_default_rig(capsys, ws):
    """An absent [rig] is the rig of its defaults (a V-wire, a 5 Ω resistor), as an empty
    one is; it used to end in a KeyError."""
    from smasense.experiments import read_run

    mapping = _fresh(ws) / "m.toml"
    mapping.write_text(tomli_w.dumps({k: v for k, v in MAPPING.items() if k != "rig"}))
    out = _fresh(ws) / "converted.csv"
    code = main(["convert", str(ws.root / "raw.csv"), "--mapping", str(mapping), "--out",
                 str(out)])
    assert code == 0, capsys.readouterr().err
    rig = read_run(out).rig
    assert rig["system"] == "v-wire" and rig["series_resistor_ohm"] == 5.0


@FUZZ
@given(damage=st.sampled_from(["nan-time", "text-vr", "vr-negative", "laser-nan", "missing",
                               "empty", "utf8", "one-row", "tdms-truncated", "tdms-garbage",
                               "parquet-garbage", "huge-volts"]),
       row=st.integers(1, 100))
def test_convert_bad_data(capsys, ws, damage, row):
    raw = pd.read_csv(ws.root / "raw.csv")
    case = _fresh(ws)
    data = case / "d.csv"
    mapping = dict(copy.deepcopy(MAPPING))
    if damage == "nan-time":
        raw.loc[row, "Time"] = math.nan
    elif damage == "text-vr":
        raw["Vr"] = raw.Vr.astype(object)
        raw.loc[row, "Vr"] = "overload"
    elif damage == "vr-negative":
        raw.loc[row, "Vr"] = -0.1
    elif damage == "laser-nan":
        raw.loc[row, "Laser"] = math.nan
    elif damage == "missing":
        raw = raw.drop(columns=["Vt"])
    elif damage == "one-row":
        raw = raw.iloc[:1]
    elif damage == "huge-volts":
        raw.loc[row, "Vt"] = 1e300
    if damage.startswith("tdms"):
        from nptdms import ChannelObject, TdmsWriter

        data = case / "d.tdms"
        with TdmsWriter(data) as w:
            w.write_segment([ChannelObject("Data", c, raw[c].to_numpy(float)) for c in raw])
        content = data.read_bytes()
        data.write_bytes(content[: len(content) // 2] if damage == "tdms-truncated"
                         else bytes(range(256)) * 4)
        mapping["source"] = {"format": "tdms"}
    elif damage == "parquet-garbage":
        data = case / "d.parquet"
        data.write_bytes(b"PAR1" + bytes(range(200)))
        mapping["source"] = {"format": "parquet"}
    elif damage == "empty":
        data.write_bytes(b"")
    elif damage == "utf8":
        data.write_bytes(raw.to_csv(index=False).encode().replace(b"Vt", b"V\xfft"))
    else:
        raw.to_csv(data, index=False)
    m = case / "m.toml"
    _write_toml_or_raw(m, mapping)
    refused(capsys, ws, "convert", data, "--mapping", m, "--out", ws.root / "out.parquet")


# -- presets --------------------------------------------------------------------------------
PRESET_BAD = [("[material]\nE_A_Pa = \"stiff\"\n", "E_A_Pa"), ("[material]\nE_A_Pa = nan\n",
              "E_A_Pa"), ("[material]\nH = 1e300\n", "H"), ("[material]\nM_f_K = -1.0\n", "M_f_K"),
              ("[material]\nbogus_key = 1.0\n", "bogus_key"), ("[heat]\nh0 = 1.0\n", "heat"),
              ("[thermal]\nE_A_Pa = 7e10\n", "E_A_Pa"), ("[model]\nhardening = 3\n", "hardening"),
              ("[model]\ndelta_cv_in_theta = \"maybe\"\n", "delta_cv_in_theta"),
              ("[preset]\nnotes = 3\n", "notes"), ("[preset]\nextends = \"no-such\"\n", "no-such"),
              ("[preset]\nname = [1]\n", "name"), ("material = 3\n", "material")]


@FUZZ
@given(item=st.sampled_from(PRESET_BAD),
       command=st.sampled_from(["show", "material", "simulate"]))
def test_preset_bad_values(capsys, ws, item, command):
    text, fragment = item
    case = _fresh(ws)
    preset = case / "p.toml"
    base = (ws.root / "preset.toml").read_text()
    # the damaged table replaces or extends the shipped preset's
    preset.write_text(_merge_toml(base, text))
    if command == "show":
        err = refused(capsys, ws, "params", "show", preset)
    elif command == "material":
        err = refused(capsys, ws, "material", "--preset", preset, "--temperature", "300",
                      "--strain-path", "0,0.02", "--out", ws.root / "out.csv")
    else:
        scen = case / "s.toml"
        _write_toml_or_raw(scen, _set(SCENARIO, ("scenario", "preset"), str(preset)))
        err = refused(capsys, ws, "simulate", scen, "--out", ws.root / "out.csv")
    assert fragment in err


def _merge_toml(base: str, extra: str) -> str:
    import tomllib

    data = tomllib.loads(base)
    try:
        patch = tomllib.loads(extra)
    except tomllib.TOMLDecodeError:
        return base + "\n" + extra
    for table, values in patch.items():
        if isinstance(values, dict) and isinstance(data.get(table), dict):
            data[table].update(values)
        else:
            data[table] = values
    return tomli_w.dumps(data)


@pytest.mark.parametrize("damage", ["utf8", "loop", "truncated"])
def test_preset_file_bytes(capsys, ws, damage):
    case = _fresh(ws)
    preset = case / "p.toml"
    base = (ws.root / "preset.toml").read_bytes()
    if damage == "utf8":
        preset.write_bytes(base.replace(b"Table", b"Ta\xffble", 1))
    elif damage == "truncated":
        preset.write_bytes(base[: base.index(b"=") + 3])
    else:
        preset.write_text('[preset]\nextends = "q.toml"\n')
        (case / "q.toml").write_text('[preset]\nextends = "p.toml"\n')
    refused(capsys, ws, "params", "show", preset)


# -- LSTM model files -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def model_blob():
    torch = pytest.importorskip("torch")
    from smasense.estimators.lstm import FEATURES, LSTMModel, build_network

    net = build_network(len(FEATURES), 4, 1)
    model = LSTMModel("v-wire", net, np.zeros(len(FEATURES)),
                      np.ones(len(FEATURES)), 0.004, 0.003, 4, 1, 0.05, 5)
    import io

    return torch.load(io.BytesIO(model.to_bytes()), weights_only=True)


@pytest.mark.parametrize("damage", ["garbage", "truncated", "zero-std", "nan-mean", "shape",
                                    "nan-weight", "huge", "format", "features", "not-a-dict",
                                    "missing-key", "system", "stroke-scale",
                                    "nan-stroke-scale", "negative-band", "inf-band"])
def test_lstm_model_file(capsys, ws, model_blob, damage):
    torch = pytest.importorskip("torch")
    case = _fresh(ws)
    path = case / "m.pt"
    blob = copy.deepcopy(model_blob)
    if damage == "zero-std":
        blob["feature_std"] = [1.0, 0.0, 1.0, 1.0, 1.0]
    elif damage == "nan-mean":
        blob["target_mean"] = math.nan
    elif damage == "shape":
        blob["state_dict"]["head.weight"] = torch.zeros(1, 7)
    elif damage == "nan-weight":
        blob["state_dict"]["head.bias"] = torch.tensor([math.nan])
    elif damage == "huge":
        blob["hidden"] = 90_000
        blob["layers"] = 900
    elif damage == "format":
        blob["format"] = "other/1"
    elif damage == "features":
        blob["features"] = ["v"]
    elif damage == "not-a-dict":
        blob = [1, 2, 3]
    elif damage == "missing-key":
        del blob["target_std"]
    elif damage == "system":
        blob["system"] = "tripod"
    elif damage == "stroke-scale":  # D54: outside what one reading may scale
        blob["stroke_scale"] = 7.0
    elif damage == "nan-stroke-scale":
        blob["stroke_scale"] = math.nan
    elif damage == "negative-band":  # D55: a standard deviation below zero
        blob["band_floor"] = -1e-4
    elif damage == "inf-band":
        blob["band_relative"] = math.inf
    if damage == "garbage":
        path.write_bytes(b"\x80\x02garbage" * 10)
    else:
        torch.save(blob, path)
        if damage == "truncated":
            path.write_bytes(path.read_bytes()[:200])
    refused(capsys, ws, "estimate", ws.root / "run.csv", "--estimator", "lstm", "--model", path,
            "--out", ws.root / "out.csv")
    refused(capsys, ws, "calibrate-lstm", ws.root / "run.csv", "--model", path, "--stroke",
            "0.009", "--out", ws.root / "out.pt")


# -- poly-map files and their calibration -------------------------------------------------------
def _map_text(valid_run, tmp: Path) -> str:
    from smasense.estimators.polymap import fit_map

    pmap, _ = fit_map(valid_run, degree=2)
    return pmap.save(tmp / "fitted.toml").read_text()


@pytest.mark.parametrize("damage", ["garbage", "utf8", "degree", "nan-coefficient",
                                    "zero-scale", "branch", "format", "system", "missing",
                                    "negative-residual", "variant"])
def test_poly_map_file(capsys, ws, valid_run, damage):
    case = _fresh(ws)
    text = _map_text(valid_run, case)
    (case / "fitted.toml").unlink()
    edits = {"degree": ("degree = 2", "degree = 3"),
             "nan-coefficient": ("all = [", "all = [nan, "),
             "zero-scale": ("r_scale_ohm = ", "r_scale_ohm = 0.0\nold_r_scale = "),
             "branch": ("[coefficients]\n", "[coefficients]\nheating = [1.0, 2.0, 3.0]\n"),
             "format": ("smasense-poly-map/1", "other/1"),
             "system": ('system = "v-wire"', 'system = "tripod"'),
             "missing": ("r_center_ohm = ", "old_center = "),
             "negative-residual": ("[residual_rms]\nall = ", "[residual_rms]\nall = -"),
             "variant": ('variant = "static"', 'variant = "spline"')}
    path = case / "m.toml"
    if damage == "garbage":
        path.write_bytes(b"\x00\x01 not toml [[[")
    elif damage == "utf8":
        path.write_bytes(text.encode() + b"\xff\xfe")
    else:
        old, new = edits[damage]
        assert old in text, (damage, text)
        path.write_text(text.replace(old, new, 1))
    refused(capsys, ws, "estimate", ws.root / "run.csv", "--estimator", "poly-map", "--model",
            path, "--out", ws.root / "out.csv")


@pytest.mark.parametrize("argv", [
    ["calibrate-map", "{run}", "--degree", "0", "--out", "{root}/m.toml"],
    ["calibrate-map", "{run}", "--degree", "40", "--out", "{root}/m.toml"],
    ["calibrate-map", "{run}", "--smoothing-s", "nan", "--out", "{root}/m.toml"],
    ["calibrate-map", "{run}", "--smoothing-s", "-1", "--out", "{root}/m.toml"],
    ["calibrate-map", "{run}", "--out", "{root}/m.csv"],
    ["calibrate-map", "{run}", "--out", "{run}"],
    ["calibrate-map", "{run}", "--out", "{root}/m.toml", "--residuals", "{run}"],
    ["calibrate-map", "{run}", "--out", "{root}/m.toml", "--residuals", "{root}/m.toml"],
    ["calibrate-map", "{root}/nolaser.csv", "--out", "{root}/m.toml"],
    ["estimate", "{run}", "--estimator", "poly-map", "--out", "{o}"],
    ["estimate", "{run}", "--estimator", "ekf", "--model", "{root}/scenario.toml", "--out", "{o}"],
])
def test_calibrate_map_bad_input(capsys, ws, valid_run, argv):
    r = ws.root
    f = valid_run.frame.drop(columns=["measured_delta_m"])
    write_run(RunData(f, valid_run.meta), r / "nolaser.csv")
    filled = [a.format(run=r / "run.csv", o=r / "out.csv", root=r) for a in argv]
    refused(capsys, ws, *filled)


# -- outputs that must not be written, absurd sizes --------------------------------------------
def test_out_equal_to_an_input_is_refused(capsys, ws):
    r = ws.root
    os.symlink(r / "run.csv", r / "link.csv")
    refused(capsys, ws, "estimate", r / "run.csv", "--estimator", "ekf", "--out", r / "run.csv")
    refused(capsys, ws, "estimate", r / "run.csv", "--estimator", "ekf", "--out", r / "link.csv")
    refused(capsys, ws, "estimate", r / "run.parquet", "--estimator", "pf", "--out",
            r / "run.parquet")
    refused(capsys, ws, "convert", r / "raw.csv", "--mapping", r / "map.toml", "--out",
            r / "raw.csv")
    refused(capsys, ws, "simulate", r / "scenario.toml", "--out", r / "scenario.toml")
    refused(capsys, ws, "material", "--preset", r / "preset.toml", "--temperature", "300",
            "--strain-path", "0,0.02", "--out", r / "preset.toml")
    refused(capsys, ws, "reproduce", "flexinol", "--data", r, "--out", r)


@pytest.mark.parametrize("where", ["parent-is-file", "proc", "sys", "is-a-folder"])
def test_out_that_cannot_be_written(capsys, ws, where):
    r = ws.root
    if where == "parent-is-file":
        target = r / "out.csv" / "x.csv"
    elif where in ("proc", "sys"):  # read-only places, even for root
        target = Path(f"/{where}/smasense-test/x.csv")
    else:
        (r / "folder.csv").mkdir()
        target = r / "folder.csv"
    refused(capsys, ws, "estimate", r / "run.csv", "--estimator", "ekf", "--out", target)
    refused(capsys, ws, "simulate", r / "scenario.toml", "--out", target)


@pytest.mark.parametrize("argv", [
    ["estimate", "{run}", "--estimator", "pf", "--particles", "1000000000000", "--out", "{o}"],
    ["estimate", "{run}", "--estimator", "pf", "--particles", "-1", "--out", "{o}"],
    ["estimate", "{run}", "--estimator", "pf", "--resampling", "bogus", "--out", "{o}"],
    ["estimate", "{run}", "--estimator", "nope", "--out", "{o}"],
    ["estimate", "{run}", "--estimator", "ekf", "--seed", "-1", "--out", "{o}"],
    ["material", "--temperature", "300", "--strain-path", "0,1e300,0", "--out", "{o}"],
    ["material", "--temperature", "300", "--stress-path", "0,1e300", "--out", "{o}"],
    ["material", "--temperature", "1e6", "--strain-path", "0,0.02", "--out", "{o}"],
    ["material", "--temperature", "nan", "--strain-path", "0,0.02", "--out", "{o}"],
    ["material", "--temperature", "300", "--strain-path", "0,inf", "--out", "{o}"],
    ["material", "--temperature", "300", "--strain-path", "0,0.02", "--steps-per-segment",
     "1000000000000", "--out", "{o}"],
    ["train-lstm", "--system", "linear", "--hidden", "100000000", "--layers", "1000",
     "--epochs", "1", "--out", "{root}/m.pt"],
    ["reproduce", "ch4", "--quick", "--workers", "1000000", "--out", "{root}/ch4"],
    ["reproduce", "ch4", "--quick", "--particles", "10000000000000", "--out", "{root}/ch4"],
    ["reproduce", "ch2", "--steps-per-segment", "100000000000", "--out", "{root}/ch2"],
    ["demo", "--out", "{o}"],
])
def test_absurd_options(capsys, monkeypatch, ws, argv):
    # a 4 GB machine: the refusals must not depend on how much memory this one has
    monkeypatch.setenv("SMASENSE_MEMORY_LIMIT", str(2 * 2**30))
    r = ws.root
    filled = [a.format(run=r / "run.csv", o=r / "out.csv", root=r) for a in argv]
    refused(capsys, ws, *filled)


@pytest.mark.parametrize("limit", ["inf", "1e400", "abc", "-5", "0"])
def test_a_bad_memory_limit_is_refused(capsys, monkeypatch, ws, limit):
    monkeypatch.setenv("SMASENSE_MEMORY_LIMIT", limit)
    r = ws.root
    refused(capsys, ws, "estimate", str(r / "run.csv"), "--estimator", "pf", "--particles",
            "100", "--out", str(r / "out.csv"))


def test_outputs_keep_the_usual_file_mode(capsys, ws):
    """An atomic write leaves the mode a new file gets (umask), or the replaced file's."""
    import os
    import stat

    out = _fresh(ws) / "e.csv"
    old = os.umask(0o022)
    try:
        assert main(["estimate", str(ws.root / "run.csv"), "--estimator", "ekf", "--out",
                     str(out)]) == 0
        assert stat.S_IMODE(out.stat().st_mode) == 0o644
        out.chmod(0o640)
        assert main(["estimate", str(ws.root / "run.csv"), "--estimator", "ekf", "--out",
                     str(out)]) == 0
        assert stat.S_IMODE(out.stat().st_mode) == 0o640
    finally:
        os.umask(old)
    capsys.readouterr()


def test_a_reference_that_never_moves_gives_no_percent_figure(capsys, ws, valid_run):
    """δ_max = 0: the errors in metres are given, the % figures are null with the reason."""
    f = valid_run.frame.copy()
    f["true_delta_m"] = 0.0
    target = _fresh(ws) / "still.csv"
    _write_run_raw(target, f, json.dumps(valid_run.meta))
    code = main(["estimate", str(target), "--estimator", "ekf", "--out",
                 str(ws.root / "e.csv"), "--json"])
    obj = json.loads(capsys.readouterr().out)
    assert code == 0 and obj["rms_pct"] is None and "does not move" in obj["metrics"]
    assert obj["rms_m"] >= 0


def test_json_output_is_strict(capsys, ws):
    code = main(["estimate", str(ws.root / "run.csv"), "--estimator", "ekf", "--out",
                 str(ws.root / "est.csv"), "--json"])
    out = capsys.readouterr().out
    assert code == 0
    json.loads(out, parse_constant=lambda c: pytest.fail(f"non-finite JSON literal {c}"))
    est = pd.read_csv(ws.root / "est.csv", comment="#")
    assert np.isfinite(est.select_dtypes("number").to_numpy()).all()


def test_interrupt_exits_130_with_one_line(capsys, monkeypatch, ws):
    import smasense.experiments as experiments

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(experiments, "read_run", interrupt)
    code = main(["estimate", str(ws.root / "run.csv"), "--estimator", "ekf", "--out",
                 str(ws.root / "o2.csv")])
    err = capsys.readouterr().err
    assert code == 130 and err == "smasense: interrupted\n"
