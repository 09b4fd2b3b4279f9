"""``smasense calibrate``: a fit recovers known parameters (noiseless to 1e-3, noisy within
its reported 2σ), names what the data cannot see, and writes a preset the estimators carry
(docs/calibration.md, D29)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from smasense.calibration import calibrate_actuator, load_run
from smasense.calibration.fit import FreeParameter, analyse, select_identifiable
from smasense.experiments import case_scenario, run_scenario
from smasense.experiments.scenario import Rig
from smasense.parameters import load_preset

# what the truth's wire differs in, and what the fit frees: visible in a natural run
TRUTH = (("A_s_K", "+3"), ("H", 1.05), ("h0_W_per_m2K", 0.9), ("rho_M0_ohm_m", 1.03))
FREE = [k for k, _ in TRUTH]
BASE = load_preset("wire-table4.3")


def truth_value(key, change):
    return BASE[key] + float(change) if isinstance(change, str) else BASE[key] * change


def scenario(noise: bool, seed: int = 1):
    s = case_scenario("PH-L-natural")
    rig = Rig() if noise else Rig(v_total_noise_V=0.0, v_r0_noise_V=0.0, laser_noise_V=0.0,
                                  thermocouple_noise_K=0.0)
    return dataclasses.replace(s, rig=rig, truth_overrides=TRUTH, seed=seed)


def test_noiseless_fit_recovers_the_truth_to_1e_3():
    run = load_run(run_scenario(scenario(noise=False)), source="noiseless")
    res = calibrate_actuator([run], BASE, free=FREE, switches=())
    for key, change in TRUTH:
        truth = truth_value(key, change)
        assert res.summary.values[key] == pytest.approx(truth, rel=1e-3), key
        # the start was 3-10 % away: the fit moved, and all the way
        assert abs(res.summary.values[key] - BASE[key]) > 0.5 * abs(truth - BASE[key])
    assert res.metrics["runs"][0]["rms_pct"] < 0.01


def test_noisy_fits_hold_the_truth_within_their_2_sigma():
    inside, total = 0, 0
    for seed in (11, 12, 13, 14):
        run = load_run(run_scenario(scenario(noise=True, seed=seed)), source=f"seed {seed}")
        res = calibrate_actuator([run], BASE, free=FREE, switches=())
        assert 0.8 < res.summary.reduced_chi2 < 1.25  # the misfit is the sensors' noise
        for key, change in TRUTH:
            se = res.summary.std_errors[key]
            assert 0 < se < 0.01 * abs(BASE[key])  # a confident value, not a vague one
            inside += abs(res.summary.values[key] - truth_value(key, change)) <= 2 * se
            total += 1
    assert inside >= 0.9 * total


def test_what_the_data_cannot_see_is_named_not_identifiable():
    """λ and ρ enter the heat balance only as their product λρ: one of them is invisible
    given the other, and the selection says so instead of giving it a value."""
    run = load_run(run_scenario(scenario(noise=True)), source="confounded")
    among = ["H", "latent_heat_J_per_kg", "density_kg_per_m3"]
    res = calibrate_actuator([run], BASE, among=among, switches=())
    assert "H" in res.summary.values
    dropped = set(res.summary.not_identifiable)
    assert len(dropped & {"latent_heat_J_per_kg", "density_kg_per_m3"}) >= 1
    assert not dropped & set(res.summary.values)
    # freed explicitly, the pair gets standard errors larger than the values themselves
    # (the finite differences leave the columns collinear to about 1e-6), never confident
    both = calibrate_actuator([run], BASE, free=among, switches=())
    se, v = both.summary.std_errors, both.summary.values
    for key in ("latent_heat_J_per_kg", "density_kg_per_m3"):
        assert se[key] > 10 * abs(v[key]), key
    assert se["H"] < 0.01 * v["H"]


def test_identifiability_on_a_linear_model():
    """y = a x + b x + c z: a and b are exactly confounded; c is determined."""
    rng = np.random.default_rng(0)
    x, z = rng.standard_normal(200), rng.standard_normal(200)
    jac = np.column_stack([x, x, z])
    res = rng.standard_normal(200)
    a = analyse(["a", "b", "c"], jac, res)
    assert np.isinf(a.sd_u[:2]).all() and np.isfinite(a.sd_u[2])
    # the standard error of c is the least-squares one given the direction of x: z's part
    # orthogonal to x carries the information, sqrt(s² / |z - P_x z|²)
    z_perp = z - x * (x @ z) / (x @ x)
    assert a.sd_u[2] == pytest.approx(math.sqrt(a.reduced_chi2 / (z_perp @ z_perp)), rel=1e-9)
    kept, dropped = select_identifiable(["a", "b", "c"], jac, res)
    assert "c" in kept and len(dropped) == 1 and set(kept) | set(dropped) == {"a", "b", "c"}


@pytest.mark.parametrize("kind", ["factor", "offset", "log"])
def test_fit_coordinates_invert_and_differentiate(kind):
    p = FreeParameter("H", kind, 0.1)
    for u in (-2.0, 0.3, 1.7):
        v = p.value(0.034, u)
        assert p.u_of(0.034, v) == pytest.approx(u, rel=1e-12)
        h = 1e-6
        fd = (p.value(0.034, u + h) - p.value(0.034, u - h)) / (2 * h)
        assert p.slope(0.034, u) == pytest.approx(fd, rel=1e-7)


# -- the command line ----------------------------------------------------------------------
def _cli(capsys, *args):
    from smasense.cli import main

    code = main([str(a) for a in args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture(scope="module")
def calibration_files(tmp_path_factory):
    from smasense.experiments import write_run

    folder = tmp_path_factory.mktemp("calibrate")
    run = run_scenario(scenario(noise=True, seed=5))
    path = write_run(run, folder / "laser_run.csv")
    forced = dataclasses.replace(case_scenario("PC-L-II-high"), truth_overrides=TRUTH)
    return folder, path, write_run(run_scenario(forced), folder / "forced.csv")


def test_cli_calibrate_writes_a_preset_that_estimate_carries(calibration_files, capsys):
    import json

    from smasense.experiments.runfile import read_estimate

    folder, laser_run, forced = calibration_files
    out, report = folder / "mywire.toml", folder / "report"
    code, text, err = _cli(capsys, "calibrate", laser_run, "--free", ",".join(FREE),
                           "--forms", "none", "--out", out, "--report", report)
    assert code == 0, err
    assert "± " in text and "mywire.toml" in text
    mine = load_preset(out)
    for key, change in TRUTH:
        assert mine[key] == pytest.approx(truth_value(key, change), rel=2e-3), key
    assert mine["E_A_Pa"] == BASE["E_A_Pa"]  # what was not fitted comes from the base
    assert mine.calibration["base"] == "wire-table4.3"
    assert mine.calibration["runs"] == [str(laser_run)]
    assert set(mine.calibration["std_error"]) == set(FREE)
    assert 0 < mine["stroke_tolerance"] < 0.01
    assert {p.name for p in report.iterdir()} >= {"summary.md", "correlation.png",
                                                   "identifiability.png"}
    assert "| H |" in (report / "summary.md").read_text()
    code, text, _ = _cli(capsys, "params", "show", out)
    assert code == 0 and "calibrated from wire-table4.3" in text and "± " in text
    # the estimators carry the calibrated wire, and the estimate says so
    est = folder / "estimate.csv"
    code, text, err = _cli(capsys, "estimate", forced, "--estimator", "ekf", "--preset", out,
                           "--out", est, "--json")
    assert code == 0, err
    meta = read_estimate(est).meta["estimator"]
    assert meta["preset"] == "mywire" and meta["preset_file"] == str(out)
    assert meta["stroke_tolerance"] == mine["stroke_tolerance"]
    nominal = folder / "nominal.csv"
    code, text2, _ = _cli(capsys, "estimate", forced, "--estimator", "ekf", "--out", nominal,
                          "--json")
    assert json.loads(text)["rms_pct"] < json.loads(text2)["rms_pct"]


def _edited(folder, name, run, frame):
    from smasense.experiments import RunData, write_run

    return write_run(RunData(frame, run.meta), folder / name)


@pytest.mark.parametrize("bad", ["no-laser", "short", "still", "free-unknown", "free-switch",
                                 "out-not-toml"])
def test_cli_calibrate_refuses_bad_runs_in_one_line(calibration_files, capsys, bad):
    from smasense.experiments import read_run

    folder, laser_run, _ = calibration_files
    run = read_run(laser_run)
    f = run.frame
    args, expect = [], ""
    if bad == "no-laser":
        path, expect = _edited(folder, "nolaser.csv", run, f.drop(columns=["measured_delta_m",
                                                                          "v_laser_V"])), \
            "measured_delta_m"
    elif bad == "short":
        path, expect = _edited(folder, "short.csv", run, f.iloc[:150].copy()), "too short"
    elif bad == "still":
        g = f.copy()
        g["measured_delta_m"] = np.random.default_rng(0).normal(0, 1e-5, len(g))
        path, expect = _edited(folder, "still.csv", run, g), "no transformation"
    elif bad == "free-unknown":
        path, args, expect = laser_run, ["--free", "H,E_Q_Pa"], "E_Q_Pa"
    elif bad == "free-switch":
        path, args, expect = laser_run, ["--free", "hardening"], "cannot be fitted"
    else:
        path, args, expect = laser_run, [], "must end in .toml"
    out = laser_run if bad == "out-not-toml" else folder / f"out_{bad}.toml"
    before = laser_run.read_bytes()
    code, _, err = _cli(capsys, "calibrate", path, *args, "--out", out)
    assert code == 2
    assert err.count("\n") == 1 and expect in err and "Traceback" not in err
    assert laser_run.read_bytes() == before
    if bad != "out-not-toml":
        assert not out.exists()


# -- material tests ------------------------------------------------------------------------
def test_calibrate_material_reproduces_the_shipped_flexinol_preset(tmp_path, capsys):
    """tools/fit_flexinol.py is a call of calibrate-material; from the shipped values it
    returns them (a fixed point of the fit, within its standard errors) and their RMS."""
    import importlib.util
    from pathlib import Path

    from smasense.material import Material
    from smasense.reproduce.flexinol import compare, load_isobaric

    spec = importlib.util.spec_from_file_location(
        "fit_flexinol", Path(__file__).parents[1] / "tools" / "fit_flexinol.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    out = tmp_path / "flexinol-fit.toml"
    code, _, err = _cli(capsys, *tool.arguments(out=str(out)))
    assert code == 0, err
    fitted, shipped = load_preset(out), load_preset("flexinol-isobaric")
    se = fitted.calibration["std_error"]
    for key in tool.FREE:
        assert abs(fitted[key] - shipped[key]) <= 2 * se[key], key
    assert fitted["alpha_M_per_K"] == fitted["alpha_A_per_K"]  # one shared expansion
    cycles = load_isobaric()
    a = compare(Material.from_preset(fitted, "modified"), cycles).rms_strain_error
    b = compare(Material.from_preset(shipped, "modified"), cycles).rms_strain_error
    assert np.allclose(a, b, rtol=0.02) and (b < 0.0009).all()


def _pseudoelastic_file(path, preset, noise, seed=0):
    import pandas as pd

    from smasense.material import Material
    from smasense.material import kernels as K

    temp = 370.0
    eps = np.concatenate([np.linspace(0.002, 0.045, 300), np.linspace(0.045, 0.002, 300)])
    m = Material.from_preset(preset, "modified")
    s0 = m.initial_state(temp, xi=0.0, strain=float(eps[0]))
    states, _, _, done = K.run_path(m.p, s0, eps[1:].copy(), np.full(eps.size - 1, temp), True)
    assert done == eps.size
    sigma = states[:, K.S_SIG] + np.random.default_rng(seed).normal(0, noise, eps.size)
    pd.DataFrame({"temperature_K": temp, "strain": eps, "stress_Pa": sigma}).to_csv(
        path, index=False)
    return path


PSEUDO = {"A_f_K": 2.0, "M_s_K": -2.0, "H": 1.04, "C_A_Pa_per_K": 0.95}


def test_calibrate_material_pseudoelastic_recovers_known_parameters(tmp_path):
    from smasense.calibration.material import calibrate_material, load_material_test

    change = {k: BASE[k] + v if k.endswith("_K") else BASE[k] * v for k, v in PSEUDO.items()}
    truth = BASE.with_overrides(change)
    clean = load_material_test(_pseudoelastic_file(tmp_path / "clean.csv", truth, 0.0),
                               "pseudoelastic")
    res = calibrate_material([clean], BASE, free=list(PSEUDO))
    for key in PSEUDO:
        assert res.summary.values[key] == pytest.approx(truth[key], rel=1e-3), key
    inside = 0
    for seed in (1, 2, 3):
        noisy = load_material_test(_pseudoelastic_file(tmp_path / f"n{seed}.csv", truth, 2e5,
                                                       seed), "pseudoelastic")
        res = calibrate_material([noisy], BASE, free=list(PSEUDO))
        for key in PSEUDO:
            inside += abs(res.summary.values[key] - truth[key]) <= 2 * res.summary.std_errors[key]
    assert inside >= 11  # of 12


@pytest.mark.parametrize("bad", ["no-stress", "flat-temperature", "not-isothermal",
                                 "below-zero-kelvin", "strain-in-percent", "stress-in-kPa"])
def test_calibrate_material_refuses_bad_data_in_one_line(tmp_path, capsys, bad):
    import pandas as pd

    path = tmp_path / f"{bad}.csv"
    n = 100
    frame = pd.DataFrame({"temperature_K": np.linspace(300, 380, n),
                          "strain": np.linspace(0, 0.04, n), "stress_Pa": np.full(n, 1e8)})
    kind, expect = "isobaric", ""
    if bad == "no-stress":
        frame, expect = frame.drop(columns=["stress_Pa"]), "stress_Pa, stress_MPa"
    elif bad == "flat-temperature":
        frame["temperature_K"], expect = 330.0, "must cycle"
    elif bad == "below-zero-kelvin":
        frame.loc[9, "temperature_K"], expect = -500.0, "temperature_K: -500 K at data row 10"
    elif bad == "strain-in-percent":
        frame["strain"], expect = frame.strain * 100, "strain: 0.20202 at data row 6 is outside"
    elif bad == "stress-in-kPa":
        frame["stress_Pa"], expect = 1e8 * 1e3, "stress_Pa: 1e+11 Pa at data row 1"
    else:
        kind, expect = "pseudoelastic", "isothermal"
    frame.to_csv(path, index=False)
    out = tmp_path / "m.toml"
    code, _, err = _cli(capsys, "calibrate-material", path, "--kind", kind, "--base",
                        "wire-table4.3", "--out", out)
    assert code == 2 and err.count("\n") == 1 and expect in err and not out.exists()


def test_a_convert_mapping_names_the_calibrated_preset(calibration_files, capsys):
    """``[rig] preset = "mywire.toml"``: a converted run records the calibrated values, so
    every estimator on it carries the wire's preset without --preset."""
    import pandas as pd

    from smasense.estimators import FilterModel
    from smasense.experiments import read_run

    folder, laser_run, forced = calibration_files
    wire = folder / "wire_for_mapping.toml"
    code, _, err = _cli(capsys, "calibrate", laser_run, "--free", "H,A_s_K", "--forms", "none",
                        "--out", wire)
    assert code == 0, err
    f = read_run(forced).frame
    raw = folder / "daq.csv"
    pd.DataFrame({"Time": f.time_s, "Vt": f.v_total_V, "Vr": f.v_r0_V}).to_csv(raw, index=False)
    mapping = folder / "daq.toml"
    mapping.write_text('[columns]\ntime = { name = "Time", unit = "s" }\n'
                       'v_total = { name = "Vt", unit = "V" }\nv_r0 = { name = "Vr", unit = "V" }\n'
                       '[rig]\npreset = "wire_for_mapping.toml"\nambient_temperature_K = 296.68\n')
    out = folder / "converted.parquet"
    code, _, err = _cli(capsys, "convert", raw, "--mapping", mapping, "--out", out)
    assert code == 0, err
    rig = read_run(out).rig
    mine = load_preset(wire)
    assert rig["preset"] == "wire_for_mapping" and rig["preset_values"]["H"] == mine["H"]
    model = FilterModel.from_rig(rig)
    assert model.stroke_tolerance == mine["stroke_tolerance"]


# -- without the sensor (D37) --------------------------------------------------------------
# what R can tell of the wire: its transformation temperatures, convection and resistivity
R_TRUTH = (("A_s_K", "+3"), ("h0_W_per_m2K", 0.9), ("rho_M0_ohm_m", 1.03))
R_FREE = [k for k, _ in R_TRUTH]


def _sensorless_scenario(noise: bool):
    return dataclasses.replace(scenario(noise=noise), truth_overrides=R_TRUTH)


def test_sensorless_fit_recovers_what_r_tells_and_never_reads_the_sensor():
    from smasense.experiments import RunData

    data = run_scenario(_sensorless_scenario(noise=False))
    run = load_run(data, source="noiseless", use_sensor=False)
    assert run.y is None
    res = calibrate_actuator([run], BASE, free=R_FREE, switches=())
    for key, change in R_TRUTH:
        truth = truth_value(key, change)
        assert res.summary.values[key] == pytest.approx(truth, rel=1e-3), key
        assert abs(res.summary.values[key] - BASE[key]) > 0.5 * abs(truth - BASE[key])
    row = res.metrics["runs"][0]
    assert "rms_pct" not in row and row["rms_r_ohm"] < 1e-3
    # R cannot tell the stroke: the band keeps the uncalibrated preset's stroke term (D28)
    assert res.metrics["stroke_tolerance"] == 0.06
    assert res.preset["stroke_tolerance"] == 0.06
    # a sensor channel that says something else changes nothing
    frame = data.frame.copy()
    frame["measured_delta_m"] = 3.0 * frame["measured_delta_m"] + 1e-3
    bent = load_run(RunData(frame, data.meta), source="bent laser", use_sensor=False)
    again = calibrate_actuator([bent], BASE, free=R_FREE, switches=())
    assert again.summary.values == res.summary.values


def test_a_fit_on_r_alone_keeps_the_datasheet_stroke_term_or_a_narrower_one():
    """D42: the manipulator's preset carries a stroke tolerance of 1.0 (what its nominal
    stroke tells of a population wire's); after a fit on R alone the band keeps the
    datasheet's 0.06, the scale R cannot tell; a base calibrated with its sensor keeps its
    own narrower one."""
    from smasense.calibration.actuator import sensorless_stroke_tolerance
    from smasense.estimators.base import STROKE_TOLERANCE

    manipulator = load_preset("manipulator-table5.3")
    assert manipulator["stroke_tolerance"] == 1.0
    assert sensorless_stroke_tolerance(manipulator) == STROKE_TOLERANCE == 0.06
    assert sensorless_stroke_tolerance(BASE) == 0.06  # the V-wire's: no key
    assert sensorless_stroke_tolerance(BASE.with_overrides({"stroke_tolerance": 0.02},
                                                           where="test")) == 0.02


def test_sensorless_candidates_leave_out_what_only_scales_the_stroke():
    from smasense.calibration.actuator import STROKE_ONLY, candidates

    with_sensor = {p.key for p in candidates("v-wire", BASE)}
    alone = {p.key for p in candidates("v-wire", BASE, sensor=False)}
    assert with_sensor - alone == {"spring_stiffness_N_per_m", "D1_m", *STROKE_ONLY}
    assert {"A_s_K", "C_A_Pa_per_K", "h0_W_per_m2K", "rho_A0_ohm_m",
            "wire_diameter_m"} <= alone


def test_a_fit_refuses_runs_with_and_without_their_sensor():
    from smasense.errors import InputError

    data = run_scenario(_sensorless_scenario(noise=True))
    runs = [load_run(data, source="a"), load_run(data, source="b", use_sensor=False)]
    with pytest.raises(InputError, match="with and without their sensor"):
        calibrate_actuator(runs, BASE, free=R_FREE, switches=())


def test_cli_calibrate_without_the_sensor(tmp_path, capsys):
    folder = tmp_path
    run = run_scenario(_sensorless_scenario(noise=True))
    bare = _edited(folder, "no_laser_fit.csv", run,
                   run.frame.drop(columns=["measured_delta_m", "v_laser_V"]))
    out, report = folder / "self.toml", folder / "self_report"
    code, text, err = _cli(capsys, "calibrate", bare, "--no-sensor", "--free", ",".join(R_FREE),
                           "--forms", "none", "--out", out, "--report", report)
    assert code == 0, err
    assert "(no sensor)" in text and "output RMS" not in text
    mine = load_preset(out)
    for key, change in R_TRUTH:  # within 3 of the fit's own standard errors
        se = mine.calibration["std_error"][key]
        assert 0 < se < 0.01 * abs(BASE[key])
        assert abs(mine[key] - truth_value(key, change)) < 3 * se, key
    assert mine["stroke_tolerance"] == 0.06
    assert "– (no sensor)" in (report / "summary.md").read_text()
    # without --no-sensor the same file is refused, with the flag named
    code, _, err = _cli(capsys, "calibrate", bare, "--out", folder / "refused.toml")
    assert code == 2 and "--no-sensor" in err and not (folder / "refused.toml").exists()


def test_sensorless_calibration_refuses_a_run_where_r_does_not_move(tmp_path, capsys):
    from smasense.experiments import write_run

    still = dataclasses.replace(case_scenario("PH-L-natural"),
                                voltage_points=((0.0, 1.0), (30.0, 1.0)), duration_s=30.0)
    path = write_run(run_scenario(still), tmp_path / "rest.csv")
    code, _, err = _cli(capsys, "calibrate", path, "--no-sensor", "--out", tmp_path / "o.toml")
    assert code == 2 and err.count("\n") == 1
    assert "r_sma_ohm" in err and "R moves" in err and "Traceback" not in err
    assert not (tmp_path / "o.toml").exists()


# -- without the sensor, with one reading of the full stroke (D38) --------------------------
S_TRUTH = (*R_TRUTH, ("H", 1.05))


def _true_stroke(data) -> float:
    from smasense.calibration.actuator import predicted_stroke, zero_window

    x = data.frame.true_delta_m.to_numpy()
    return predicted_stroke("v-wire", x - x[zero_window(data.frame.time_s.to_numpy())].mean())


def test_a_stroke_reading_sets_h_and_the_band():
    """R cannot tell H (D37); one reading of the full stroke sets it, with the reading's
    uncertainty as the standard error and in the band."""
    data = run_scenario(dataclasses.replace(_sensorless_scenario(noise=False),
                                            truth_overrides=S_TRUTH))
    reading = _true_stroke(data)
    run = load_run(data, source="noiseless", use_sensor=False, stroke=reading)
    res = calibrate_actuator([run], BASE, free=R_FREE, switches=())
    truth = truth_value("H", 1.05)
    assert res.summary.values["H"] == pytest.approx(truth, rel=1e-3)
    assert res.preset["H"] == res.summary.values["H"]
    # the base was 5 % off; a 1 % reading gives H to about 1 %
    assert 0.005 * truth < res.summary.std_errors["H"] < 0.02 * truth
    row = res.metrics["runs"][0]
    assert row["stroke_fitted"] == pytest.approx(reading, rel=1e-4)
    assert res.metrics["stroke_tolerance"] == pytest.approx(0.01)
    n = len(res.summary.values)
    assert res.summary.correlation.shape == (n, n)
    # without the reading, H stays the base's: the reading is what moved it
    alone = calibrate_actuator([load_run(data, source="r", use_sensor=False)], BASE,
                               free=R_FREE, switches=())
    assert "H" not in alone.summary.values and alone.preset["H"] == BASE["H"]


def test_cli_calibrate_with_a_stroke_reading(tmp_path, capsys):
    from smasense.experiments import write_run

    data = run_scenario(dataclasses.replace(_sensorless_scenario(noise=True),
                                            truth_overrides=S_TRUTH))
    path = write_run(data, tmp_path / "first_run.csv")
    reading = _true_stroke(data) * 1.004  # a calliper a little off, within its 1 %
    out, report = tmp_path / "read.toml", tmp_path / "report"
    code, text, err = _cli(capsys, "calibrate", path, "--no-sensor", "--stroke",
                           f"{reading:.6g}", "--free", ",".join(R_FREE), "--forms", "none",
                           "--out", out, "--report", report)
    assert code == 0, err
    assert f"stroke: read {1e3 * reading:.3f} mm, fitted {1e3 * reading:.3f} mm, ±1 % in " \
        "the band" in text
    mine = load_preset(out)
    se = mine.calibration["std_error"]["H"]
    assert abs(mine["H"] - truth_value("H", 1.05)) < 3 * se < 0.04 * BASE["H"]
    assert mine["stroke_tolerance"] == 0.01
    assert "| H |" in (report / "summary.md").read_text()
    assert (report / "identifiability.png").is_file()


def test_cli_calibrate_refuses_a_bad_stroke_reading(tmp_path, capsys):
    from smasense.experiments import write_run

    data = run_scenario(_sensorless_scenario(noise=True))
    path = write_run(data, tmp_path / "run.csv")
    stroke = f"{_true_stroke(data):.6g}"
    out = tmp_path / "o.toml"
    bad = {
        ("--stroke", stroke): "--stroke: only without the sensor",
        ("--no-sensor", "--stroke", "-1e-3"): "--stroke: must be a positive number",
        ("--no-sensor", "--stroke-sd", "1e-4"): "--stroke-sd: needs --stroke",
        ("--no-sensor", "--stroke", stroke, "--stroke-sd", "0"): "--stroke-sd: must be above 0",
        ("--no-sensor", "--stroke", stroke, "--free", "A_s_K,H"): "leave H out of --free",
        # a reading in mm, not m: no H within ±50 % of the base's reaches it
        ("--no-sensor", "--stroke", "9.5", "--free", "A_s_K", "--forms", "none"):
            "check the reading and its unit",
    }
    for args, message in bad.items():
        code, _, err = _cli(capsys, "calibrate", path, *args, "--out", out)
        assert code == 2 and message in err and err.count("\n") == 1, (args, err)
        assert "Traceback" not in err and not out.exists()


def test_a_calibrated_manipulator_preset_keeps_its_geometry(tmp_path):
    """The wire's diameter belongs to both systems' tables: written in [v_wire], the file
    would read as a V-wire preset and lose the manipulator's link and pulley."""
    from smasense.calibration.presetfile import write_preset

    base = load_preset("manipulator-table5.3")
    run = load_run(run_scenario(case_scenario("PH-NL-natural")), source="nl")
    res = calibrate_actuator([run], base, free=["wire_diameter_m"], switches=())
    path = write_preset(res, "manipulator-table5.3", tmp_path / "nl.toml")
    assert "[manipulator]" in path.read_text() and "[v_wire]" not in path.read_text()
    mine = load_preset(path)
    assert mine["wire_diameter_m"] == pytest.approx(res.preset["wire_diameter_m"], rel=1e-3)
    for key in ("link_mass_kg", "payload_mass_kg", "torsional_stiffness_N_m_per_rad"):
        assert mine[key] == base[key], key
