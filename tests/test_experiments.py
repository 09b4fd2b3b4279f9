"""Virtual experiments: scenarios, the forced-cooling matrix, the measurement chain, run
files (CSV, Parquet), users' own data (CSV, Parquet, TDMS) and their bad input."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from smasense.cli import main
from smasense.errors import InputError
from smasense.experiments import (
    case_names,
    case_scenario,
    import_measurements,
    load_mapping,
    load_scenario,
    read_run,
    run_scenario,
    simulate_truth,
    write_run,
)
from smasense.experiments.cases import anchors
from smasense.sensors import resistance_from_channels, resistance_noise_std

RUN_COLUMNS = ("time_s", "v_total_V", "v_r0_V", "v_sma_V", "r_sma_ohm", "true_delta_m",
               "true_temperature_K", "true_stress_Pa", "true_xi", "true_h_W_m2K", "fan_level")


@pytest.fixture(scope="module")
def run_ph():
    return run_scenario(case_scenario("PH-L-V-medium"))


def test_case_matrix_names_and_fan_times():
    names = case_names()
    assert len(names) == 2 + 2 * 9 * 3
    assert "PH-L-natural" in names and "PC-L-IX-high" in names
    for proto in ("PH", "PC"):
        a = anchors(proto)
        assert a["transient"] < a["boundary"] < a["peak"]
        for roman, group, duration in (("I", "peak", 1), ("V", "transient", 3),
                                       ("IX", "boundary", 5)):
            sc = case_scenario(f"{proto}-L-{roman}-low")
            assert sc.fan[0].start_s == pytest.approx(a[group], abs=0.01)
            assert sc.fan[0].duration_s == duration and sc.fan[0].level == "low"
    # the anchors lie on the natural response as documented
    nat = simulate_truth(case_scenario("PH-L-natural"))
    a = anchors("PH")
    k = np.searchsorted(nat.time_s, a["peak"])
    window = (nat.time_s > a["transient"] - 10) & (nat.time_s < a["peak"] + 3)
    assert nat.output[k] == pytest.approx(nat.output[window].max(), rel=1e-9)


@pytest.mark.parametrize("bad", ["PH-L-X-low", "PH-L-I-loud", "PX-L-natural", "PH-NL"])
def test_unknown_case_lists_valid_pattern(bad):
    with pytest.raises(InputError, match="unknown case"):
        case_scenario(bad)


def test_run_has_required_columns_and_metadata(run_ph):
    f = run_ph.frame
    for col in RUN_COLUMNS:
        assert col in f.columns
    assert f.time_s.iloc[1] - f.time_s.iloc[0] == pytest.approx(0.05)
    meta = run_ph.meta
    assert meta["rig"]["preset"] == "wire-table4.3"
    assert meta["truth"]["seed"] == case_scenario("PH-L-V-medium").seed
    assert meta["provenance"]["smasense"]
    assert meta["truth"]["scenario"]["fan"][0]["level"] == "medium"
    assert (f.fan_level == 2).sum() == pytest.approx(3.0 * 20, abs=1)


def test_measurement_chain_derives_resistance_like_the_rig(run_ph):
    f = run_ph.frame
    r0 = run_ph.rig["series_resistor_ohm"]
    assert np.allclose(f.r_sma_ohm, resistance_from_channels(f.v_total_V, f.v_r0_V, r0))
    assert np.allclose(f.v_sma_V, f.v_total_V - f.v_r0_V)
    # measurement errors are consistent with the channels' noise, propagated
    from smasense.experiments.scenario import Rig

    std = resistance_noise_std(Rig(), f.v_total_V.to_numpy(), f.v_r0_V.to_numpy())
    z = (f.r_sma_ohm - f.true_r_sma_ohm) / std
    assert abs(z.mean()) < 0.1 and 0.85 < z.std() < 1.15
    # the laser channel: 10 µm noise, zero at rest
    err = f.measured_delta_m - f.true_delta_m
    assert abs(err.mean()) < 5e-6 and err.std() < 2e-5
    assert abs(f.measured_temperature_K - f.true_temperature_K).max() < 5.0


def test_same_seed_same_numbers_other_seed_other_noise():
    sc = case_scenario("PC-L-II-low")
    a, b = run_scenario(sc, seed=11), run_scenario(sc, seed=11)
    c = run_scenario(sc, seed=12)
    assert a.frame.equals(b.frame)
    assert not np.array_equal(a.frame.r_sma_ohm, c.frame.r_sma_ohm)
    assert np.array_equal(a.frame.true_delta_m, c.frame.true_delta_m)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_run_file_round_trip(tmp_path, run_ph, suffix):
    path = write_run(run_ph, tmp_path / f"run{suffix}")
    back = read_run(path)
    assert back.meta == json.loads(json.dumps(run_ph.meta))
    assert list(back.frame.columns) == list(run_ph.frame.columns)
    for col in run_ph.frame.columns:
        assert np.allclose(back.frame[col], run_ph.frame[col], rtol=1e-9, atol=0), col


def test_estimator_view_hides_truth(run_ph):
    seen = run_ph.without_truth()
    assert not any(c.startswith("true_") for c in seen.frame.columns)
    assert "fan_level" not in seen.frame.columns and "truth" not in seen.meta
    assert seen.rig == run_ph.rig


def test_truth_overrides_change_truth_only():
    from dataclasses import replace

    sc = case_scenario("PH-L-natural")
    plain = replace(sc, truth_overrides=())
    a, b = run_scenario(sc), run_scenario(plain)
    assert a.meta["rig"]["preset_values"] == b.meta["rig"]["preset_values"]
    assert not np.allclose(a.frame.true_r_sma_ohm, b.frame.true_r_sma_ohm)


# -- scenario files ----------------------------------------------------------------------
GOOD = """
[scenario]
name = "mine"
preset = "wire-table4.3"
time_step_s = 0.01
sample_rate_Hz = 20.0
seed = 3
[voltage]
points = [[0.0, 1.0], [10.0, 19.0], [20.0, 19.0], [30.0, 1.0], [40.0, 1.0]]
[[fan]]
start_s = 22.0
duration_s = 2.0
air_speed_m_per_s = 1.5
[truth_overrides]
h0_W_per_m2K = 1.1
"""


def test_scenario_file_round_trips_through_toml(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(GOOD)
    sc = load_scenario(path)
    assert sc.fan[0].air_speed_m_per_s == 1.5 and sc.truth_overrides == (("h0_W_per_m2K", 1.1),)
    again = tmp_path / "again.toml"
    again.write_text(sc.to_toml())
    assert load_scenario(again) == sc
    run = run_scenario(sc)
    assert run.frame.time_s.iloc[-1] == pytest.approx(40.0)
    assert (run.frame.fan_level == 4).any()


@pytest.mark.parametrize(
    "edit,field,fragment",
    [
        (lambda t: t.replace("seed = 3", "sed = 3"), "scenario.sed", "unknown key"),
        (lambda t: t.replace("sample_rate_Hz = 20.0", "sample_rate_Hz = 30.0"),
         "scenario.sample_rate_Hz", "whole multiple"),
        (lambda t: t.replace("[10.0, 19.0]", "[10.0, 25.0]"), "voltage.points[1]", "0-20 V"),
        (lambda t: t.replace("[20.0, 19.0]", "[5.0, 19.0]"), "voltage.points[2]",
         "backwards"),
        (lambda t: t.replace("air_speed_m_per_s = 1.5", 'level = "turbo"'), "fan[0].level",
         "unknown value"),
        (lambda t: t.replace("duration_s = 2.0", "duration_s = 30.0"), "fan[0].duration_s",
         "past the end"),
        (lambda t: t.replace("h0_W_per_m2K = 1.1", "h0 = 1.1"), "truth_overrides.h0",
         "not a preset key"),
        (lambda t: t.replace("[voltage]", "[voltages]"), "[voltages]", "unknown table"),
        (lambda t: t.replace('name = "mine"', 'name = "mine'), None, "malformed TOML"),
        (lambda t: t.replace('time_step_s = 0.01', 'time_step_s = "fast"'),
         "scenario.time_step_s", "must be a number"),
    ],
)
def test_bad_scenario_names_key(tmp_path, edit, field, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(edit(GOOD))
    with pytest.raises(InputError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg and fragment in msg
    if field:
        assert field in msg


# -- users' own data --------------------------------------------------------------------
MAPPING = """
[source]
format = "{fmt}"
{group}
[columns]
time = {{ name = "Time", unit = "ms" }}
v_total = {{ name = "Vt", unit = "V" }}
v_r0 = {{ name = "Vr", unit = "mV" }}
displacement = {{ name = "Laser", unit = "mm" }}
[rig]
preset = "wire-table4.3"
series_resistor_ohm = 5.0
ambient_temperature_K = 296.68
"""


def _raw_columns(run):
    f = run.frame
    return {"Time": f.time_s.to_numpy() * 1e3, "Vt": f.v_total_V.to_numpy(),
            "Vr": f.v_r0_V.to_numpy() * 1e3, "Laser": f.measured_delta_m.to_numpy() * 1e3}


def _check_imported(run, imported):
    f, g = run.frame, imported.frame
    for col in ("time_s", "v_total_V", "v_r0_V", "v_sma_V", "r_sma_ohm", "measured_delta_m"):
        assert np.allclose(g[col], f[col], rtol=1e-9, atol=1e-12), col
    assert imported.rig["sample_rate_Hz"] == pytest.approx(20.0)
    assert not imported.has_truth


@pytest.mark.parametrize("fmt", ["csv", "parquet", "tdms"])
def test_users_data_import(tmp_path, run_ph, fmt):
    raw = _raw_columns(run_ph)
    data = tmp_path / f"raw.{fmt}"
    if fmt == "csv":
        pd.DataFrame(raw).to_csv(data, index=False)
    elif fmt == "parquet":
        pd.DataFrame(raw).to_parquet(data)
    else:
        from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

        with TdmsWriter(data) as writer:
            writer.write_segment([RootObject(), GroupObject("Data")] + [
                ChannelObject("Data", name, np.asarray(values)) for name, values in raw.items()])
    mapping = tmp_path / "map.toml"
    mapping.write_text(MAPPING.format(fmt=fmt, group='group = "Data"' if fmt == "tdms" else ""))
    imported = import_measurements(data, load_mapping(mapping))
    _check_imported(run_ph, imported)
    out = tmp_path / "run.parquet"
    assert main(["convert", str(data), "--mapping", str(mapping), "--out", str(out)]) == 0
    _check_imported(run_ph, read_run(out))


@pytest.mark.parametrize(
    "damage,fragment",
    [
        (lambda d: d.drop(columns=["Vr"]), "Vr: missing column"),
        (lambda d: d.assign(Vt=np.where(np.arange(len(d)) == 7, np.nan, d.Vt)),
         "NaN or non-numeric value at data row 8"),
        (lambda d: d.assign(Time=np.where(np.arange(len(d)) == 9, 0.0, d.Time)),
         "time does not increase at data row 10"),
        (lambda d: d.assign(Vr=np.where(np.arange(len(d)) == 4, 0.0, d.Vr)),
         "divider voltage <= 0 at data row 5"),
    ],
)
def test_bad_user_data_one_line_exit_2_no_file(tmp_path, run_ph, capsys, damage, fragment):
    data = tmp_path / "raw.csv"
    damage(pd.DataFrame(_raw_columns(run_ph))).to_csv(data, index=False)
    mapping = tmp_path / "map.toml"
    mapping.write_text(MAPPING.format(fmt="csv", group=""))
    out = tmp_path / "run.csv"
    code = main(["convert", str(data), "--mapping", str(mapping), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and fragment in err and err.count("\n") == 1
    assert "Traceback" not in err and not out.exists()


def test_unknown_unit_named(tmp_path, run_ph, capsys):
    data = tmp_path / "raw.csv"
    pd.DataFrame(_raw_columns(run_ph)).to_csv(data, index=False)
    mapping = tmp_path / "map.toml"
    mapping.write_text(MAPPING.format(fmt="csv", group="").replace('unit = "mV"',
                                                                    'unit = "kV"'))
    code = main(["convert", str(data), "--mapping", str(mapping), "--out",
                 str(tmp_path / "o.csv")])
    err = capsys.readouterr().err
    assert code == 2 and "columns.v_r0" in err and "unknown value 'kV'" in err
    assert "valid: V, mV" in err


def test_a_column_without_its_unit_is_refused(tmp_path, run_ph, capsys):
    """D58: a laser column in mm whose unit is left out is refused, not read as metres."""
    data = tmp_path / "raw.csv"
    pd.DataFrame(_raw_columns(run_ph)).to_csv(data, index=False)
    mapping = tmp_path / "map.toml"
    mapping.write_text(MAPPING.format(fmt="csv", group="").replace(', unit = "mm"', ""))
    out = tmp_path / "o.csv"
    code = main(["convert", str(data), "--mapping", str(mapping), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and not out.exists()
    assert "columns.displacement.unit: missing value; valid: m, mm, um" in err


def test_bad_run_file_rejected(tmp_path, run_ph, capsys):
    path = tmp_path / "run.csv"
    write_run(run_ph, path)
    text = path.read_text().splitlines()
    text[20] = text[20].replace(text[20].split(",")[4], "nan", 1)
    broken = tmp_path / "broken.csv"
    broken.write_text("\n".join(text) + "\n")
    code = main(["plot", str(broken), "--out", str(tmp_path / "x.png")])
    err = capsys.readouterr().err
    assert code == 2 and "r_sma_ohm" in err and "row" in err
    assert not (tmp_path / "x.png").exists()


def test_cli_cases_simulate_plot(tmp_path, capsys):
    assert main(["cases"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    # 2 x (1 + 9 x 3) for the V-wire, 2 x (1 + 6 x 3) + NP-natural for the manipulator,
    # and the calibration run of each
    assert len(out) == 56 + 39 + 2 and out[0].startswith("PH-L-natural")
    assert sum(line.startswith(("CAL-L ", "CAL-NL ")) for line in out) == 2
    assert out[-2].startswith("NP-natural") and out[-1].startswith("CAL-NL")
    assert main(["cases", "--system", "NL"]) == 0
    assert len(capsys.readouterr().out.strip().splitlines()) == 39 + 1
    assert main(["cases", "--show", "PC-L-IV-high"]) == 0
    toml = capsys.readouterr().out
    assert 'level = "high"' in toml and "truth_overrides" in toml
    run = tmp_path / "run.parquet"
    assert main(["simulate", "PC-L-IV-high", "--out", str(run), "--seed", "5"]) == 0
    assert read_run(run).meta["truth"]["seed"] == 5
    fig = tmp_path / "run.png"
    assert main(["plot", str(run), "--out", str(fig)]) == 0
    assert fig.stat().st_size > 10000
    code = main(["simulate", "PC-L-IV-high", "--out", str(tmp_path / "run.txt")])
    assert code == 2 and "must end in .csv or .parquet" in capsys.readouterr().err
