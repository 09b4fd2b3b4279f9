"""The command line: outputs, and bad input answered in one line with exit code 2."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from smasense.cli import main


def run(capsys, *args):
    code = main(list(args))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_help_lists_every_command(capsys):
    code, out, _ = run(capsys, "--help")
    assert code == 0
    for command in ("params", "material", "reproduce", "demo"):
        assert command in out


def test_params_list_one_line_per_preset_with_source(capsys):
    code, out, _ = run(capsys, "params", "list")
    assert code == 0
    lines = out.strip().splitlines()
    assert any("wire-table4.3" in ln and "Table 4.3" in ln for ln in lines)
    assert any("branco-table2.1" in ln and "Table 2.1" in ln for ln in lines)
    assert any("wire-table3.2" in ln and "Table 3.2" in ln for ln in lines)


def test_params_show_json_and_override(capsys):
    code, out, _ = run(capsys, "params", "show", "wire-table4.3", "--json", "--set", "H=0.04",
                       "--derived")
    assert code == 0
    info = json.loads(out)
    assert info["values"]["H"] == 0.04 and info["units"]["E_A_Pa"] == "Pa"
    assert info["overridden"] == ["H"]
    assert info["derived"]["hardening"] == "smooth"
    code, out, _ = run(capsys, "params", "show", "branco-table2.1")
    assert code == 0 and "E_A_Pa" in out and "note:" in out


def test_material_writes_csv_with_required_columns(tmp_path, capsys):
    target = tmp_path / "loop.csv"
    code, out, err = run(capsys, "material", "--preset", "branco-table2.1", "--model", "modified",
                         "--hardening", "cosine", "--yield", "linear", "--temperature", "295",
                         "--strain-path", "0,0.09,0,0.05,0", "--steps-per-segment", "100",
                         "--out", str(target))
    assert code == 0, err
    frame = pd.read_csv(target)
    for col in ("strain", "stress_Pa", "temperature_K", "xi", "branch"):
        assert col in frame.columns
    assert len(frame) == 401
    assert set(frame.branch) >= {"initial", "elastic", "forward", "reverse"}
    assert "reverse  starts" in out


def test_material_stress_and_temperature_paths(tmp_path, capsys):
    target = tmp_path / "thermal.csv"
    code, _, err = run(capsys, "material", "--preset", "wire-table4.3", "--stress-path", "1.5e8",
                       "--temperature-path", "300,400,300", "--out", str(target))
    assert code == 0, err
    frame = pd.read_csv(target)
    assert frame.xi.iloc[0] == 1.0 and frame.xi.min() == 0.0 and frame.xi.iloc[-1] == 1.0


@pytest.mark.parametrize(
    "args,fragment",
    [
        (["--preset", "nope"], "unknown preset"),
        (["--model", "lagoudas"], "--model: lagoudas: unknown model"),  # the CLI's flag
        (["--hardening", "cubic"], "--hardening: cubic: unknown hardening"),
        (["--strain-path", "0,abc"], "not a number"),
        (["--temperature", "-5"], "--temperature: must lie in [1, 2000] K, got -5"),
        (["--strain-path", "0,0.01", "--temperature-path", "295,-1"], "must be >= 1 K"),
        (["--set", "H=2"], "H: must lie in [1e-05, 0.2]"),
        (["--set", "Hmax=2"], "unknown key"),
        (["--model", "boyd-lagoudas", "--yield", "linear"], "constant threshold"),
        (["--bogus"], "No such option"),
    ],
)
def test_bad_input_one_line_exit_2_no_file(tmp_path, capsys, args, fragment):
    target = tmp_path / "out.csv"
    base = {"--preset": "branco-table2.1", "--temperature": "295", "--strain-path": "0,0.05",
            "--out": str(target)}
    given = dict(zip(args[::2], args[1::2], strict=False))
    argv = ["material"]
    for key, value in {**base, **given}.items():
        argv += [key, value]
    if args == ["--bogus"]:
        argv.append("--bogus")
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("smasense: error:")
    assert fragment in err
    assert "Traceback" not in err
    assert not target.exists()
    assert not list(tmp_path.iterdir())


def test_missing_drive_and_mismatched_paths(tmp_path, capsys):
    target = tmp_path / "x.csv"
    code, _, err = run(capsys, "material", "--temperature", "300", "--out", str(target))
    assert code == 2 and "give exactly one" in err
    code, _, err = run(capsys, "material", "--strain-path", "0,0.01,0", "--temperature-path",
                       "300,310", "--out", str(target))
    assert code == 2 and "same number of turning points" in err
    assert not target.exists()


def test_reproduce_ch2(tmp_path, capsys):
    code, out, err = run(capsys, "reproduce", "ch2", "--out", str(tmp_path), "--steps-per-segment",
                         "150")
    assert code == 0, err
    for name in ("fig2_3.png", "fig2_4a.png", "fig2_4b.png", "fig2_5a.png", "fig2_5b.png",
                 "gamma_effect.png", "table_start_stress.md", "table_start_stress.csv"):
        assert (tmp_path / name).stat().st_size > 0
    table = pd.read_csv(tmp_path / "table_start_stress.csv")
    minor = table[(table.loop == "minor") & (table.figure == "fig2_5a")].set_index("model")
    modified = minor.loc["Modified, exponential Y_f"]
    assert modified.start_stress_MPa == pytest.approx(
        table[(table.figure == "fig2_5a") & (table.branch == "reverse")].start_stress_MPa.iloc[0])
    assert minor.loc["Boyd-Lagoudas [52]"].start_stress_MPa < modified.start_stress_MPa
    assert minor.loc["Branco et al. [58] (reconstruction)"].start_stress_MPa > (
        modified.start_stress_MPa)


def test_reproduce_flexinol(tmp_path, capsys):
    """On the measurements that ship with the package: it runs on any installation."""
    code, out, err = run(capsys, "reproduce", "flexinol", "--out", str(tmp_path))
    assert code == 0, err
    table = pd.read_csv(tmp_path / "flexinol_rms.csv")
    assert list(table.stress_MPa) == [50, 100, 200]
    assert (table.rms_strain_error < 0.0009).all()  # below 0.09 % strain at every stress


def test_reproduce_flexinol_missing_data(tmp_path, capsys):
    code, _, err = run(capsys, "reproduce", "flexinol", "--data", str(tmp_path / "none"),
                       "--out", str(tmp_path / "o"))
    assert code == 2 and "file not found" in err


def test_calibrate_map_then_estimate(tmp_path, capsys):
    """The firmware baseline from the command line: fit on one run with the laser, write
    the per-sample fit, estimate another run with the map."""
    from smasense.estimators.polymap import PolyMap
    from smasense.experiments import read_run

    cal, other = tmp_path / "cal.parquet", tmp_path / "run.csv"
    assert main(["simulate", "CAL-L", "--out", str(cal)]) == 0
    assert main(["simulate", "PH-L-natural", "--out", str(other)]) == 0
    capsys.readouterr()
    code, out, err = run(capsys, "calibrate-map", str(cal), "--variant", "power", "--out",
                         str(tmp_path / "map.toml"), "--residuals", str(tmp_path / "fit.csv"),
                         "--json")
    assert code == 0, err
    fit = json.loads(out)
    assert fit["run"] == str(cal) and fit["samples"] == len(read_run(cal).frame)
    assert 0 < fit["rms_pct"] < 3.0  # δ(R, P) on its own calibration run
    pmap = PolyMap.load(tmp_path / "map.toml")
    assert pmap.variant == "power" and len(pmap.coefficients["all"]) == 10
    residuals = pd.read_csv(tmp_path / "fit.csv", comment="#")
    assert {"r_sma_smoothed_ohm", "power_smoothed_W", "fitted_delta_m",
            "residual_m"} <= set(residuals.columns)
    code, out, err = run(capsys, "estimate", str(other), "--estimator", "poly-map", "--model",
                         str(tmp_path / "map.toml"), "--out", str(tmp_path / "est.csv"),
                         "--json")
    assert code == 0, err
    metrics = json.loads(out)
    assert 0 < metrics["rms_pct"] < 5.0
    est = pd.read_csv(tmp_path / "est.csv", comment="#")
    assert list(est.columns) == ["time_s", "delta_m", "delta_m_std"]


@pytest.fixture(scope="module")
def overwrite_inputs(tmp_path_factory):
    """Inputs a command reads besides its run: a preset chain (child extends parent extends
    a shipped preset), a reference, a scenario naming the child preset, a material test."""
    d = tmp_path_factory.mktemp("inputs")
    assert main(["simulate", "PH-L-natural", "--out", str(d / "run.csv")]) == 0
    (d / "parent.toml").write_text('[preset]\nname = "parent"\nextends = "wire-table4.3"\n')
    (d / "child.toml").write_text('[preset]\nname = "child"\nextends = "parent.toml"\n')
    (d / "ref.csv").write_text("time_s,delta_ref_m\n0,0\n5,0\n10,0.002\n20,0.002\n")
    (d / "sc.toml").write_text('[scenario]\nname = "short"\nsystem = "v-wire"\n'
                               'preset = "child.toml"\ntime_step_s = 0.01\n'
                               'sample_rate_Hz = 20.0\nseed = 1\n'
                               '[voltage]\npoints = [[0.0, 1.0], [5.0, 20.0], [20.0, 1.0]]\n')
    (d / "mat.csv").write_text("temperature_K,strain,stress_Pa\n300,0.04,1e8\n360,0.0,1e8\n")
    # the same chain under names a run output may take (a preset file is TOML by any name)
    (d / "pparent.csv").write_text((d / "parent.toml").read_text())
    (d / "pchild.csv").write_text('[preset]\nname = "child"\nextends = "pparent.csv"\n')
    (d / "scen.csv").write_text((d / "sc.toml").read_text().replace("child.toml",
                                                                    "pchild.csv"))
    return d


@pytest.mark.parametrize("argv,option", [
    (["calibrate", "run.csv", "--base", "child.toml", "--out", "child.toml"], "--out"),
    (["calibrate", "run.csv", "--base", "child.toml", "--out", "parent.toml"], "--out"),
    (["calibrate-material", "mat.csv", "--kind", "isobaric", "--base", "child.toml",
      "--out", "parent.toml"], "--out"),
    (["control", "--feedback", "laser", "--reference", "ref.csv", "--out", "ref.csv"], "--out"),
    (["control", "scen.csv", "--feedback", "laser", "--out", "scen.csv"], "--out"),
    (["control", "scen.csv", "--feedback", "laser", "--out", "pparent.csv"], "--out"),
    (["simulate", "scen.csv", "--out", "pparent.csv"], "--out"),
    (["estimate", "run.csv", "--estimator", "ekf", "--preset", "pchild.csv", "--out",
      "pparent.csv"], "--out"),
    (["material", "--preset", "pchild.csv", "--temperature", "300", "--strain-path",
      "0,0.01", "--out", "pparent.csv"], "--out"),
    (["calibrate", "run.csv", "--report", "fit.toml", "--out", "fit.toml"], "--report"),
    (["calibrate-map", "run.csv", "--out", "map.toml", "--residuals", "map.toml"],
     "--residuals"),
])
def test_no_output_overwrites_an_input_or_another_output(overwrite_inputs, capsys,
                                                         monkeypatch, argv, option):
    """The file named, a preset the named one extends, a scenario's preset, a reference:
    each refused as --out before any work, in one line; two outputs of one command may
    not be one file."""
    d = overwrite_inputs
    monkeypatch.chdir(d)
    before = {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()}
    code, _, err = run(capsys, *argv)
    assert code == 2 and err.count("\n") == 1 and err.startswith(f"smasense: error: {option}")
    assert ("never overwrites an input" in err) == (option == "--out")
    assert {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()} == before


def test_preset_files_follow_the_extends_chain(tmp_path):
    from smasense.parameters import preset_files

    (tmp_path / "a.toml").write_text('[preset]\nextends = "b.toml"\n')
    (tmp_path / "b.toml").write_text('[preset]\nextends = "a.toml"\n')  # a loop ends
    (tmp_path / "c.toml").write_text('[preset]\nextends = "wire-table4.3"\n')
    assert preset_files(tmp_path / "a.toml") == [tmp_path / "a.toml", tmp_path / "b.toml"]
    assert preset_files(tmp_path / "c.toml") == [tmp_path / "c.toml"]
    assert preset_files("wire-table4.3") == [] and preset_files(None) == []


@pytest.mark.parametrize("argv,expect", [
    (["robustness", "--estimators", ""], "--estimators: empty list"),
    (["robustness", "--systems", ""], "--systems: empty list"),
    (["robustness", "--estimators", "ekf,"], "--estimators: empty item in 'ekf,'"),
    (["all", "--chapters", "ch2,,ch4"], "--chapters: empty item"),
    (["all", "--data", "nope", "--chapters", "flexinol"], "nope/filtered_data_50MPa.txt"),
    (["ch6", "--epochs", "100000000"], "--epochs: at most 100000"),
])
def test_reproductions_refuse_before_any_work(tmp_path, capsys, argv, expect):
    """Each of these used to start its grid (or to skip a chapter and write a report)."""
    out = tmp_path / "rp"
    code, _, err = run(capsys, "reproduce", argv[0], "--out", str(out), *argv[1:])
    assert code == 2 and err.count("\n") == 1 and expect in err
    assert not out.exists()


@pytest.mark.parametrize("argv,expect", [
    (["demo", "--out", ""], "Invalid value for '--out': empty path"),
    (["simulate", "folder", "--out", "o.csv"], "folder: is a folder, not a scenario file"),
    (["params", "show", "folder"], "folder: is a folder, not a preset file"),
    (["estimate", "run.csv", "--estimator", "pf-h", "--particles", "20", "--threads",
      "100000", "--out", "e.csv"], "--threads: must be 1 to 1024, got 100000"),
    (["plot", "run.csv", "--estimate", "pin.png", "--out", "p.png"],
     "--estimate: pin.png: must end in .csv or .parquet"),
    (["simulate", "nopreset.toml", "--out", "o.csv"],
     "nopreset.toml: scenario.preset: nope: unknown preset"),
    (["simulate", "badtruth.toml", "--out", "o.csv"],
     "badtruth.toml: truth_overrides.E_A_Pa: must lie in"),
])
def test_errors_name_what_is_wrong(overwrite_inputs, capsys, monkeypatch, argv, expect):
    d = overwrite_inputs
    monkeypatch.chdir(d)
    (d / "folder").mkdir(exist_ok=True)
    (d / "pin.png").write_bytes(b"")
    scenario = (d / "sc.toml").read_text()
    (d / "nopreset.toml").write_text(scenario.replace('"child.toml"', '"nope"'))
    (d / "badtruth.toml").write_text(scenario + '[truth_overrides]\nE_A_Pa = "=-75e9"\n')
    before = sorted(p.name for p in d.iterdir())
    code, _, err = run(capsys, *argv)
    assert code == 2 and err.count("\n") == 1 and expect in err, err
    assert sorted(p.name for p in d.iterdir()) == before


def test_an_estimate_no_actuator_can_make_is_its_models_fault(overwrite_inputs, capsys,
                                                              monkeypatch):
    """A finite but absurd model file (a poly-map coefficient of 1e300) is refused with the
    model named, nothing written; it used to write δ = 1e300 m on every row."""
    d = overwrite_inputs
    monkeypatch.chdir(d)
    (d / "huge.toml").write_text(
        'format = "smasense-poly-map/1"\nsystem = "v-wire"\nvariant = "static"\ndegree = 1\n'
        'smoothing_s = 0.1\nswitch_band_ohm = 0.2\nr_center_ohm = 48.0\nr_scale_ohm = 2.5\n'
        'p_center_W = 3.0\np_scale_W = 3.5\n[coefficients]\nall = [1e300, 0.01]\n'
        '[residual_rms]\nall = 0.001\n')
    code, _, err = run(capsys, "estimate", "run.csv", "--estimator", "poly-map", "--model",
                       "huge.toml", "--out", "e.csv")
    assert code == 2 and err.count("\n") == 1, err
    assert "--model huge.toml: delta_m: the estimate is 1e+300 m" in err
    assert not (d / "e.csv").exists()


@pytest.mark.parametrize("argv,expect", [
    (["cases", "--wires", "3"], "--wires: 3: only with --population"),
    (["cases", "--seed", "7"], "--seed: 7: only with --population"),
    (["control", "--feedback", "laser", "--model", "m.pt", "--out", "c.csv"],
     "--model: m.pt: --feedback laser takes no model file"),
    (["estimate", "run.csv", "--estimator", "ekf", "--particles", "100", "--out", "e.csv"],
     "--particles: 100: --estimator ekf has no particles"),
    (["estimate", "future.csv", "--estimator", "ekf", "--out", "e.csv"],
     "future.csv: format: unknown value 'smasense-run/9'"),
    (["calibrate", "run.csv", "./run.csv", "--out", "c.toml"],
     "RUN: run.csv: given twice"),  # click normalises ./run.csv
])
def test_an_option_that_would_be_ignored_is_refused(overwrite_inputs, capsys, monkeypatch,
                                                    argv, expect):
    """... and a run file of a format this smasense does not write, read as if it were."""
    monkeypatch.chdir(overwrite_inputs)
    text = (overwrite_inputs / "run.csv").read_text()
    (overwrite_inputs / "future.csv").write_text(text.replace('"smasense-run/1"',
                                                              '"smasense-run/9"', 1))
    code, _, err = run(capsys, *argv)
    assert code == 2 and err.count("\n") == 1 and expect in err, err
