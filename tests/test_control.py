"""Sensorless position control on the virtual rig (``smasense control``, docs/control.md)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from smasense.control import control_scenario, reference, run_control
from smasense.control.loop import KI, KP, PI, V_MAX, V_MIN, Feedforward, Setpoint
from smasense.control.references import STROKE
from smasense.estimators import FilterModel
from smasense.experiments.simulate import rig_metadata


@pytest.fixture(scope="module")
def nominal():
    return control_scenario(None)


def test_feedforward_branches_are_monotone_and_hysteretic(nominal):
    ff = Feedforward(FilterModel.from_rig(rig_metadata(nominal)))
    assert np.all(np.diff(ff.heating) >= 0) and np.all(np.diff(ff.cooling) >= 0)
    assert ff.heating[-1] > 0.9 * STROKE["v-wire"]  # the full stroke within 20 V
    # holding 4 mm needs more supply on the way up than on the way down (the hysteresis)
    assert ff(4e-3, rising=True) > ff(4e-3, rising=False) + 0.5


def test_pi_saturates_without_winding_up():
    pi = PI(STROKE["v-wire"], None, 0.05, KP, KI)
    for _ in range(400):  # the wire never moves: the error stays one stroke
        u = pi.update(STROKE["v-wire"], 0.0, rising=True)
    assert u == V_MAX
    held = pi.integral
    for _ in range(100):
        pi.update(STROKE["v-wire"], 0.0, rising=True)
    assert pi.integral == held  # no integration while saturated the same way
    u = pi.update(0.0, STROKE["v-wire"], rising=False)  # overshoot: comes off at once
    assert u < V_MAX and u >= V_MIN


def test_the_setpoint_previews_steps_and_holds_the_branch_of_the_last_one():
    ref = reference("staircase", "v-wire")  # ... 6 -> 8 at 65 s, 8 -> 4 at 80 s, 4 -> 0 at 95 s
    sp = Setpoint(ref, lead_rise=0.1, lead_fall=0.3)
    seen = {t: sp(t) for t in np.arange(0.01, 110.0, 0.02).round(2)}
    assert seen[64.87] == (0.006, True) and seen[64.91] == (0.008, True)  # the rise 0.1 s early
    assert seen[79.69][0] == 0.008 and seen[79.71] == (0.004, False)  # the fall 0.3 s early
    # after the fall the level is held on the cooling branch, until the next rise
    assert not any(seen[t][1] for t in seen if 79.71 <= t < 110.0)
    assert all(seen[t][1] for t in seen if 20.0 <= t < 79.69)
    plain = Setpoint(ref)
    assert [plain(t)[0] for t in (79.99, 80.01)] == [0.008, 0.004]
    sine = reference("sine", "v-wire")  # continuous: tracked as it is
    assert Setpoint(sine, 0.1, 0.2)(42.0) == (float(sine(42.0)), float(sine(43.0)) >= sine(42.0))


def test_the_laser_loop_tracks_and_open_loop_does_not(nominal):
    ref = reference("staircase", "v-wire")
    laser = run_control(nominal, ref, "laser").metrics
    open_loop = run_control(nominal, ref, "open-loop").metrics
    # docs/control.md: 0.174 mm, step transients included (0.29 without the preview)
    assert laser["rms_mm"] < 0.25
    assert open_loop["rms_mm"] > 3 * laser["rms_mm"]


def test_cli_control_writes_a_run_that_plot_draws(tmp_path, capsys):
    from smasense.cli import main
    from smasense.experiments import read_run

    out = tmp_path / "loop.csv"
    code = main(["control", "--feedback", "ekf", "--reference", "ramp", "--out", str(out),
                 "--json"])
    text = capsys.readouterr().out
    assert code == 0
    metrics = json.loads(text)
    assert metrics["feedback"] == "ekf" and metrics["rms_mm"] < 1.5  # blind to the gusts
    run = read_run(out)
    f = run.frame
    assert {"delta_ref_m", "feedback_delta_m", "command_V", "true_delta_m"} <= set(f.columns)
    assert f.command_V.between(V_MIN, V_MAX).all()
    assert run.meta["control"]["kp"] == KP
    assert main(["plot", str(out), "--out", str(tmp_path / "loop.png")]) == 0
    assert (tmp_path / "loop.png").stat().st_size > 10_000


@pytest.mark.parametrize("args,expect", [
    (["--feedback", "sonar"], "unknown feedback"),
    (["--reference", "zigzag"], "unknown reference"),
    (["--controller", "lqr"], "valid: pi, mpc"),
    (["--feedback", "lstm"], "--model"),
    (["--wire", "X7"], "W01"),
    (["--lead-fall", "-1"], "--lead-fall: -1: must be within 0-5 s"),
    (["--lead-rise", "nan"], "--lead-rise: nan"),
])
def test_cli_control_refuses_in_one_line(tmp_path, capsys, args, expect):
    from smasense.cli import main

    out = tmp_path / "x.csv"
    code = main(["control", *args, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and expect in err and err.count("\n") == 1 and not out.exists()


@pytest.mark.parametrize("text,expect", [
    ("", "not a readable CSV"),
    ("time_s,delta_ref_m\n0,0\n1e9,0.002\n", "time_s: ends at 1e+09 s"),
    ("time_s,delta_ref_m\n0,0\n5,1\n", "beyond the actuator's stroke"),
    ("time_s,delta_ref_m\n0,0\n5,-0.002\n10,0\n", "delta_ref_m: -0.002 at time_s = 5 is "
     "below rest"),  # (D59)
])
def test_cli_control_refuses_a_bad_reference_file(tmp_path, capsys, text, expect):
    from smasense.cli import main

    ref, out = tmp_path / "ref.csv", tmp_path / "x.csv"
    ref.write_text(text)
    code = main(["control", "--feedback", "laser", "--reference", str(ref), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and expect in err and err.count("\n") == 1 and not out.exists()


def test_reproduce_control_quick(tmp_path):
    from smasense.reproduce.control import reproduce_control

    rep = reproduce_control(tmp_path, quick=True, workers=1)
    groups = rep.tables["groups"].set_index("feedback")
    assert set(groups.index) == {"laser", "pf-h", "open-loop"} and (groups.wires == 2).all()
    assert groups.loc["laser", "rms_mm_mean"] < 0.25
    assert groups.loc["open-loop", "rms_mm_mean"] > 3 * groups.loc["laser", "rms_mm_mean"]
    assert (tmp_path / "table_control.md").is_file()
    assert (tmp_path / "control_staircase.png").stat().st_size > 10_000


def test_reproduce_control_on_wires_the_controller_was_not_tuned_on(tmp_path):
    """--first-wire 21 --wires 1 --seeds 2: the loops close on W21 alone, the one wire the
    table names; PF-h's loop once per seed, each its own draw, the laser's once."""
    from smasense.reproduce.control import reproduce_control

    rep = reproduce_control(tmp_path, quick=True, workers=1, wires=1, first_wire=21, seeds=2)
    table = rep.tables["all"]
    assert set(table.wire) == {"W21"}
    groups = rep.tables["groups"].set_index("feedback")
    assert (groups.wires == 1).all()
    assert groups.runs.to_dict() == {"laser": 1, "pf-h": 2, "open-loop": 1}
    pf = table[table.feedback == "pf-h"].set_index("seed").rms_mm
    assert sorted(pf.index) == [1, 2] and pf[1] != pf[2]
    g = groups.loc["pf-h"]
    assert g.seed_mean_min_mm == pf.min() and g.seed_mean_max_mm == pf.max()
    assert g.wire_mean_worst_mm == pytest.approx(pf.mean())
    assert groups.loc["laser", "seed_mean_min_mm"] == groups.loc["laser", "rms_mm_mean"]
    text = (tmp_path / "table_control.md").read_text()
    assert "wires W21-W21" in text and "--wires 1 --first-wire 21 --seeds 2" in text


@pytest.mark.parametrize("args,expect", [
    (["--wires", "0"], "--wires: must be 1 or more"),
    (["--first-wire", "0"], "--first-wire: must be 1 to 999"),
    (["--first-wire", "990"], "--first-wire: wires 990-1009 go past"),
    (["--first-wire", "990", "--wires", "20"], "--wires: wires 990-1009 go past"),
    (["--workers", "1000"], "--workers"),  # 120 loops: 1000 processes would start
    (["--first-wire", "x"], "--first-wire"),
    (["--seeds", "0"], "--seeds: must be 1 to 50"),
    (["--seeds", "51"], "--seeds: must be 1 to 50"),
])
def test_reproduce_control_refuses_wires_outside_the_population(tmp_path, capsys, args,
                                                                expect):
    from smasense.cli import main

    out = tmp_path / "ctl"
    code = main(["reproduce", "control", "--out", str(out), *args])
    err = capsys.readouterr().err
    assert code == 2 and expect in err and err.count("\n") == 1 and not out.exists()


@pytest.mark.parametrize("args,first,count", [
    (["--first-wire", "980"], 980, None),
    (["--first-wire", "999", "--wires", "1"], 999, 1),
    (["--first-wire", "998", "--quick"], 998, None),
    (["--quick", "--wires", "1", "--workers", "1000"], 1, 1),  # 3 loops: 3 processes
])
def test_reproduce_control_takes_wires_up_to_the_populations_last(tmp_path, monkeypatch,
                                                                   args, first, count):
    import smasense.reproduce.control as rc
    from smasense.cli import main

    asked = {}

    def stub(out, **kw):
        asked.update(kw)
        raise SystemExit(0)  # the checks passed: no work

    monkeypatch.setattr(rc, "reproduce_control", stub)
    with pytest.raises(SystemExit) as done:
        main(["reproduce", "control", "--out", str(tmp_path / "ctl"), *args])
    assert done.value.code == 0
    assert asked["first_wire"] == first and asked["wires"] == count


def test_the_wires_a_reproduction_calibrates(tmp_path):
    """Each wire whose calibrated loops are asked for, once, unless its preset is there."""
    from smasense.reproduce.control import loop_tasks, wire_numbers, wires_to_calibrate

    (tmp_path / "presets").mkdir()
    (tmp_path / "presets" / "calibrated_L_W22.toml").write_text("")
    loops = loop_tasks(wires=3, first_wire=21, seeds=2)
    assert wires_to_calibrate(tmp_path, loops) == [21, 23]
    assert wires_to_calibrate(tmp_path, loop_tasks(quick=True, first_wire=21)) == []
    # the laser, the open loop and the EKF once (no draws), PF-h's three loops once a seed
    assert len(loops) == 3 * (3 + 3 * 2)
    assert {seed for _, fb, _, _, seed in loops if fb == "ekf"} == {1}
    for bad in ({"wires": 0}, {"first_wire": 0}, {"first_wire": 999, "wires": 2}):
        with pytest.raises(ValueError):
            wire_numbers(**bad)


def test_mpc_tracks_on_the_filter_model(nominal):
    """The predictive controller on the laser (its shadow): within the supply's range, better
    than open loop (docs/control.md: 0.48 mm against the PI's 0.17 mm on this wire)."""
    ref = reference("staircase", "v-wire")
    mpc = run_control(nominal, ref, "laser", "mpc")
    u = mpc.run.frame.command_V
    assert u.between(V_MIN, V_MAX).all() and mpc.metrics["controller"] == "mpc"
    assert mpc.metrics["rms_mm"] < 0.6
    # open loop 1.29 mm on this wire (the nominal preset's feedforward alone)
    assert mpc.metrics["rms_mm"] < 0.5 * run_control(nominal, ref, "open-loop").metrics["rms_mm"]


def test_mpc_on_the_estimators_state_tracks(nominal):
    """The predictive controller on the EKF's posterior (its mean's state is the prediction's
    start, corrected by the measurements each sample): better than open loop
    (docs/control.md: 0.54 mm on this wire)."""
    ref = reference("staircase", "v-wire")
    mpc = run_control(nominal, ref, "ekf", "mpc")
    assert mpc.run.frame.command_V.between(V_MIN, V_MAX).all()
    assert mpc.metrics["rms_mm"] < 0.6
    # open loop 1.29 mm on this wire (the nominal preset's feedforward alone)
    assert mpc.metrics["rms_mm"] < 0.5 * run_control(nominal, ref, "open-loop").metrics["rms_mm"]


def test_the_feedback_estimator_takes_its_own_parameters(nominal):
    """``estimator_options`` reach the estimator: a model-noise floor twenty times the
    default makes the EKF trust R less, and the loop differs."""
    ref = reference("ramp", "v-wire")
    plain = run_control(nominal, ref, "ekf").run.frame.feedback_delta_m
    loose = run_control(nominal, ref, "ekf", estimator_options={"model_noise_ohm": 1.0})
    assert not np.allclose(plain, loose.run.frame.feedback_delta_m, atol=1e-5)


def test_the_supply_that_holds_a_level_scales_as_the_root_of_h(nominal):
    """D34's premise, on the model itself: at a steady state V²/R = h A (T - T_a), and the
    state that holds a displacement does not depend on h -- so with h doubled (h0 and h1
    of the preset), the same displacement is held at sqrt(2) times the supply."""
    rig = rig_metadata(nominal)
    base = FilterModel.from_rig(rig)
    pre = base.actuator.preset
    doubled = pre.with_overrides({"h0_W_per_m2K": 2.0 * pre["h0_W_per_m2K"],
                                  "h1_W_per_m2K3": 2.0 * pre["h1_W_per_m2K3"]})
    levels = np.arange(1.0, 28.0, 0.25)
    ff1 = Feedforward(base, levels)
    ff2 = Feedforward(FilterModel.from_rig(rig, preset=doubled), levels)
    for target in (2e-3, 4e-3, 6e-3):
        for rising in (True, False):
            assert ff2(target, rising) == pytest.approx(np.sqrt(2.0) * ff1(target, rising),
                                                        rel=0.005)
            # the PI on the nominal model, told h is doubled, supplies what the model with
            # h doubled needs (no error: the feedforward alone)
            pi = PI(STROKE["v-wire"], ff1, 0.05)
            assert pi.update(target, target, rising, cooling=2.0) == pytest.approx(
                min(ff2(target, rising), V_MAX), rel=0.005)


# a closed loop on one seed is a chaotic function of round-off (resampling picks other
# copies when a weight moves in its last digits): what the loops are judged by is a mean
# over seeds, and a sensitivity to round-off is no regression
FEEDFORWARD_SEEDS = (1, 2, 3, 4, 5, 6)


@pytest.fixture(scope="module")
def nominal_loops(nominal):
    """PF-h loops on the nominal wire, 1000 particles: (cooling feedforward, learnt model
    noise, seed) -> result."""
    ref = reference("staircase", "v-wire")
    keys = [(ccf, False, seed) for ccf in (True, False) for seed in FEEDFORWARD_SEEDS]
    return {(ccf, learn, seed): run_control(nominal, ref, "pf-h", cooling_feedforward=ccf,
                                            learn_model_noise=learn, seed=seed)
            for ccf, learn, seed in keys + [(True, True, 1)]}


def _after_the_first_gust_mm(nominal, result) -> float:
    """RMS of the true δ against the reference over the 3 s after the first gust [mm]."""
    f = result.run.frame
    t = f.time_s.to_numpy()
    x = f.true_delta_m.to_numpy()
    err = x - x[0] - f.delta_ref_m.to_numpy()
    end = nominal.fan[0].end_s
    window = (t > end) & (t < end + 3.0)
    return float(np.sqrt(np.mean(err[window] ** 2))) * 1e3


def test_the_cooling_feedforward_follows_the_estimate_of_h_through_a_gust(nominal,
                                                                          nominal_loops):
    """PF-h's h over the model's natural convection scales the feedforward (D34): about 1
    before the first gust, well above 1 inside it; switched off, the ratio stays 1. Where it
    helps is the seconds after a gust (the integrator winds up less in it, and the supply
    comes down with the estimate of h after it): the RMS in the 3 s after the first gust,
    averaged over seeds 1-6 on the nominal wire (1000 particles, the fixed model-error
    floor), is lower with it. Seed by seed it is not always (D34 has the figures)."""
    runs = {ccf: nominal_loops[(ccf, False, 1)] for ccf in (True, False)}
    f = runs[True].run.frame
    t, ratio = f.time_s.to_numpy(), f.cooling_ratio.to_numpy()
    first = nominal.fan[0]
    assert np.median(ratio[(t > 8.0) & (t < first.start_s)]) == pytest.approx(1.0, abs=0.1)
    assert np.median(ratio[(t > first.start_s + 1.0) & (t < first.end_s)]) > 1.5
    assert np.all(runs[False].run.frame.cooling_ratio == 1.0)
    assert runs[True].run.meta["control"]["cooling_feedforward"] is True
    after = {ccf: np.mean([_after_the_first_gust_mm(nominal, nominal_loops[(ccf, False, s)])
                           for s in FEEDFORWARD_SEEDS]) for ccf in (True, False)}
    assert after[True] < after[False]


def test_the_loop_learns_the_model_noise_by_default(nominal, nominal_loops):
    """D35: the loop's PF-h learns the size of its model error from the residuals unless
    told not to. It pays on calibrated population wires (docs/control.md: 0.250 -> 0.226 mm
    on 20, 0.307 -> 0.262 on ten others); on the nominal wire, the filter's own model, it
    costs little or nothing, within the seeds' spread (D35 has the figures): the bound
    here."""
    import inspect

    assert inspect.signature(run_control).parameters["learn_model_noise"].default is True
    learnt, fixed = nominal_loops[(True, True, 1)], nominal_loops[(True, False, 1)]
    assert learnt.run.meta["control"]["learn_model_noise"] is True
    assert fixed.run.meta["control"]["learn_model_noise"] is False
    assert not np.array_equal(learnt.run.frame.feedback_delta_m, fixed.run.frame.feedback_delta_m)
    assert learnt.metrics["rms_mm"] < 1.35 * fixed.metrics["rms_mm"]
    assert fixed.metrics["rms_mm"] < 0.45
