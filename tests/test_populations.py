"""Wire populations and the truth-override grammar (D27): a truth drawn from tolerance bands."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smasense.errors import InputError
from smasense.experiments import case_scenario, run_scenario
from smasense.experiments.populations import population, population_names
from smasense.experiments.scenario import scenario_from_dict
from smasense.experiments.simulate import truth_preset
from smasense.parameters import load_preset

NOMINAL = load_preset("wire-table4.3")


def _with(overrides):
    return replace(case_scenario("PH-L-natural"), truth_overrides=tuple(overrides.items()))


def test_override_grammar_factor_offset_value_switch():
    """A number scales, "+x"/"-x" shifts, "=x" sets, a switch or a choice is the value."""
    pre = truth_preset(_with({"H": 1.1, "A_s_K": "+4", "M_f_K": "-2.5",
                              "calibration_stress_Pa": "=1e8", "delta_cv_in_theta": True,
                              "hardening": "cosine"}))
    assert pre["H"] == pytest.approx(0.034 * 1.1, rel=1e-15)
    assert pre["A_s_K"] == pytest.approx(334.0, abs=1e-12)
    assert pre["M_f_K"] == pytest.approx(302.5, abs=1e-12)
    assert pre["calibration_stress_Pa"] == 1e8
    assert pre["delta_cv_in_theta"] is True and pre["hardening"] == "cosine"
    assert load_preset("wire-table4.3")["A_s_K"] == 330.0  # the nominal is untouched


def test_override_model_form_reaches_the_truth():
    """The switches change the simulated truth (not only the preset record)."""
    base = run_scenario(_with({})).frame.true_delta_m.to_numpy()
    for overrides in ({"delta_cv_in_theta": True}, {"gamma": "=5"},
                      {"calibration_stress_Pa": "=1e8"}, {"n2": 0.8}):
        other = run_scenario(_with(overrides)).frame.true_delta_m.to_numpy()
        assert np.max(np.abs(other - base)) > 1e-6, overrides


@pytest.mark.parametrize("value, problem", [
    ("4", "offset"), ("+x", "number"), (True, "number"), (0.0, ""), ("=nan", "finite"),
])
def test_bad_override_values(value, problem):
    data = tomllib.loads(case_scenario("PH-L-natural").to_toml())
    data["truth_overrides"] = {"A_s_K": value}
    with pytest.raises(InputError) as err:
        scenario_from_dict(data, "s.toml")
    assert "truth_overrides.A_s_K" in str(err.value) and problem in str(err.value)


def test_bad_override_keys_and_switches():
    data = tomllib.loads(case_scenario("PH-L-natural").to_toml())
    for table, field in (({"A_s": 1.0}, "truth_overrides.A_s"),
                         ({"delta_cv_in_theta": 1.0}, "truth_overrides.delta_cv_in_theta"),
                         ({"hardening": "wavy"}, "truth_overrides.hardening")):
        data["truth_overrides"] = table
        with pytest.raises(InputError, match=field.replace(".", r"\.")):
            scenario_from_dict(data, "s.toml")
    # an offset that breaks a relation of the phase diagram is caught on use, named
    sc = _with({"A_s_K": "+30"})
    with pytest.raises(Exception, match="A_s_K"):
        truth_preset(sc)


def test_scenario_round_trip_keeps_overrides_and_wire():
    sc = case_scenario("W07/PH-L-V-medium")
    back = scenario_from_dict(tomllib.loads(sc.to_toml()), "w.toml")
    assert back.truth_overrides == sc.truth_overrides and back.wire == sc.wire
    assert truth_preset(back).values == truth_preset(sc).values


def test_draw_is_reproducible_and_independent_of_the_wire_count():
    pop = population("tolerance")
    assert pop.draw(3, 7) == pop.draw(3, 7)
    assert pop.draw(3, 7) != pop.draw(4, 7) and pop.draw(3, 7) != pop.draw(3, 8)
    a = case_scenario("W07/PC-L-natural", "tolerance", 3)
    assert a.truth_overrides == pop.draw(3, 7) and a.wire == "tolerance seed 3 W07"


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), wire=st.integers(1, 999))
def test_drawn_wires_lie_in_their_bands(seed, wire):
    """Every draw is inside its documented band, and every drawn wire is a valid preset."""
    for name in population_names():
        pop = population(name)
        sc = replace(case_scenario("PH-L-natural" if pop.system == "v-wire" else "PH-NL-natural"),
                     truth_overrides=pop.draw(seed, wire))
        pre, nom = truth_preset(sc), load_preset(sc.preset)
        shifts = [pre[k] - nom[k] for k in ("M_f_K", "M_s_K", "A_s_K", "A_f_K")]
        assert all(abs(s) <= 6.0 + 1e-9 for s in shifts)
        assert max(shifts) - min(shifts) <= 2.0 + 1e-9  # one batch shift, ±1 K each
        for key, lo, hi in (("H", 0.9, 1.1), ("E_M_Pa", 0.9, 1.1), ("h0_W_per_m2K", 0.8, 1.2),
                            ("rho_A0_ohm_m", 0.95, 1.05), ("wire_diameter_m", 0.975, 1.025),
                            ("n2", 0.8, 1.25)):
            assert lo - 1e-12 <= pre[key] / nom[key] <= hi + 1e-12, key
        assert 5.0 <= pre["gamma"] <= 20.0
        assert 100e6 <= pre["calibration_stress_Pa"] <= 200e6
        if pop.system == "v-wire":
            assert abs(pre["D1_m"] - nom["D1_m"]) <= 1e-3 + 1e-12


def test_population_covers_its_switch_and_bands():
    """Over 200 wires the switch is on about half the time and the bands are filled."""
    pop = population("tolerance")
    draws = [dict(pop.draw(0, w)) for w in range(1, 201)]
    on = sum(d["delta_cv_in_theta"] for d in draws)
    assert 70 <= on <= 130
    h = np.array([d["H"] for d in draws])
    assert h.min() < 0.92 and h.max() > 1.08


def test_population_wire_runs_and_records_its_truth():
    run = run_scenario(case_scenario("W03/PC-L-natural"))
    truth = run.meta["truth"]
    assert truth["wire"] == "tolerance seed 0 W03"
    drawn = truth_preset(case_scenario("W03/PC-L-natural"))
    assert truth["wire_values"]["A_f_K"] == drawn["A_f_K"] != NOMINAL["A_f_K"]
    assert run.rig["preset_values"] == dict(NOMINAL.values)  # the filters' model is nominal
    nominal = run_scenario(case_scenario("PC-L-natural")).frame
    assert math.isfinite(run.frame.true_delta_m.max())
    assert np.max(np.abs(run.frame.true_delta_m - nominal.true_delta_m)) > 2e-4


def test_manipulator_population_and_mismatch():
    sc = case_scenario("W02/PH-NL-natural")
    assert sc.wire.startswith("tolerance-manipulator seed 0 W02")
    with pytest.raises(InputError, match="tolerance"):
        case_scenario("W02/PH-NL-natural", "tolerance")
    for bad in ("W0/PH-L-natural", "X07/PH-L-natural", "W1000/PH-L-natural", "W07/PH-L-x"):
        with pytest.raises(InputError):
            case_scenario(bad)


def test_cli_lists_and_simulates_population_wires(tmp_path, capsys):
    from smasense.cli import main
    from smasense.experiments import read_run

    assert main(["cases", "--population", "tolerance", "--wires", "8", "--seed", "2"]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert "W07/PH-L-V-medium" in listed and "W08/CAL-L" in listed
    assert not any(line.startswith("W09/") for line in listed)
    assert sum(line.startswith("# W") for line in listed) == 8
    out = tmp_path / "w07.parquet"
    assert main(["simulate", "W07/PH-L-V-medium", "--population-seed", "2", "--out",
                 str(out)]) == 0
    run = read_run(out)
    assert run.meta["truth"]["wire"] == "tolerance seed 2 W07"
    assert run.meta["truth"]["truth_overrides"] == {
        k: v for k, v in population("tolerance").draw(2, 7)}
    capsys.readouterr()
    # a population on a scenario file, or on a case that is not a wire case: refused
    toml = tmp_path / "s.toml"
    toml.write_text(case_scenario("PH-L-natural").to_toml())
    for argv in (["simulate", str(toml), "--population", "tolerance"],
                 ["simulate", "PH-L-natural", "--population", "tolerance"],
                 ["simulate", "W07/PH-L-natural", "--population", "tolerance-manipulator"],
                 ["cases", "--population", "tolerance", "--wires", "0"]):
        target = tmp_path / "x.csv"
        assert main([*argv, "--out", str(target)] if argv[0] == "simulate" else argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--population" in err or "--wires" in err
        assert not target.exists()


def test_each_presets_stroke_tolerance_is_its_populations_spread():
    """D28, D42: the band's stroke term of an uncalibrated preset is the RMS relative error
    of the nominal stroke for a wire of its population (measured on seed 123, never the
    robustness table's seed 0): 0.06 for the V-wire; 1.0 for the manipulator, whose nominal
    20 V plateau sits at the edge of the link's stroke, so that most wires go further."""
    from smasense.estimators.base import STROKE_TOLERANCE
    from smasense.experiments.populations import stroke_spread
    from smasense.parameters import load_preset

    wire = stroke_spread("PH-L-natural", "tolerance", wires=30)
    assert 0.7 * STROKE_TOLERANCE < wire["rms_about_1"] < 1.4 * STROKE_TOLERANCE
    arm = stroke_spread("PH-NL-natural", "tolerance-manipulator", wires=30)
    tolerance = load_preset("manipulator-table5.3")["stroke_tolerance"]
    assert 0.8 * tolerance < arm["rms_about_1"] < 1.25 * tolerance
    assert arm["mean"] > 1.5 and arm["ratios"].min() < 0.8  # beyond it, and short of it
    # the nominal wire itself is the ratio's 1 (no truth overrides in the reference)
    assert wire["ratios"].shape == (30,) and abs(wire["mean"] - 1.0) < 0.05
    with pytest.raises(InputError, match="1 to"):
        stroke_spread("PH-L-natural", "tolerance", wires=0)
