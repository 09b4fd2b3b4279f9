"""The LSTM estimator of Ch. 6: features, a tiny training run, saving and loading, the CLI.

The full-size networks are trained by `smasense reproduce ch6` and
`benchmarks/bench_lstm.py`; here a network of 8 units is trained for a few epochs.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from smasense.cli import main  # noqa: E402
from smasense.errors import InputError  # noqa: E402
from smasense.estimators import errors_against_truth  # noqa: E402
from smasense.estimators import lstm as lstm_module  # noqa: E402
from smasense.estimators.lstm import (  # noqa: E402
    FEATURES,
    STUDY_FEATURES,
    LSTMEstimator,
    LSTMModel,
    TrainingConfig,
    lstm_features,
    simulate_cases,
    train_lstm,
    training_cases,
    with_stroke_reading,
)
from smasense.experiments import write_run  # noqa: E402

from .conftest import assert_rms_within_bands  # noqa: E402

TINY = TrainingConfig(hidden=8, layers=1, epochs=4, window=200, batch_size=16,
                      validation_runs=1, seed=3)


@pytest.fixture(scope="module")
def data():
    return simulate_cases(["PH-L-I-high", "PC-L-I-high", "PH-L-IV-low"], progress=False)


@pytest.fixture(scope="module")
def trained(data):
    return train_lstm(data, "v-wire", TINY, progress=False)


def test_table_6_5_cases():
    """24 training runs (cases I, III, IV, VI) and 12 test runs (II, V) per system."""
    for system, tag in (("v-wire", "L"), ("manipulator", "NL")):
        train, test = training_cases(system), lstm_module.testing_cases(system)
        assert len(train) == 24 and len(test) == 12
        assert not set(train) & set(test)
        assert f"PC-{tag}-VI-high" in train and f"PH-{tag}-V-low" in test
        assert not any("-II-" in n or "-V-" in n for n in train)


def test_features_are_causal_differences_and_power():
    t = np.array([0.0, 0.05, 0.10, 0.20])
    v = np.array([1.0, 2.0, 2.0, 4.0])
    r = np.array([70.0, 69.0, 69.5, 69.5])
    x = lstm_features(t, v, r)
    assert x.shape == (4, len(FEATURES))
    np.testing.assert_allclose(x[:, 1], [0.0, 20.0, 0.0, 20.0])
    np.testing.assert_allclose(x[:, 3], [0.0, -20.0, 10.0, 0.0])
    np.testing.assert_allclose(x[:, 4], v**2 / r)
    np.testing.assert_allclose(x[:, 5], r / 70.0)  # D44: R over the run's first sample
    np.testing.assert_allclose(lstm_features(t[2:], v[2:], r[2:], r_first=70.0)[:, 5],
                               r[2:] / 70.0)
    # a feature at sample k never depends on later samples
    x2 = lstm_features(t[:3], v[:3], r[:3])
    np.testing.assert_array_equal(x2, x[:3])


def test_lstm_reaches_the_study_accuracy():
    """A small network (2 x 16 units, 60 epochs on eight runs, about 10 s) self-senses two
    forced-cooling runs it never saw within the study's 2.5 % RMS of δ_max (Sec. 6.7)."""
    names = ["PH-L-I-high", "PC-L-I-high", "PH-L-IV-medium", "PC-L-IV-medium", "PH-L-VI-low",
             "PC-L-VI-low", "PH-L-III-medium", "PC-L-III-low"]
    config = TrainingConfig(hidden=16, layers=2, epochs=60, window=200, batch_size=16,
                            validation_runs=1, seed=1, patience=15)
    model, _ = train_lstm(simulate_cases(names, progress=False), "v-wire", config,
                          progress=False)
    for run in simulate_cases(["PH-L-II-high", "PC-L-V-medium"], progress=False).runs:
        err = errors_against_truth(LSTMEstimator(model).run(run), run)
        assert err["rms_pct"] < 2.5, err


def test_training_loss_falls(trained):
    model, history = trained
    assert history["train_loss"][-1] < history["train_loss"][0]
    assert model.info["validation_cases"] and model.info["training_cases"]
    assert model.info["best_epoch"] >= 1


def test_training_is_deterministic_for_a_seed(data, trained):
    model, history = trained
    again, history2 = train_lstm(data, "v-wire", TINY, progress=False)
    assert history["train_loss"] == history2["train_loss"]
    for k, v in model.network.state_dict().items():
        assert torch.equal(v, again.network.state_dict()[k])
    _, history3 = train_lstm(data, "v-wire", TrainingConfig(**{**TINY.__dict__, "seed": 4}),
                             progress=False)
    assert history["train_loss"] != history3["train_loss"]


def test_saved_model_round_trips_and_online_equals_batch(tmp_path, data, trained):
    model, _ = trained
    path = model.save(tmp_path / "m.pt")
    loaded = LSTMModel.load(path)
    run = data.runs[0]
    a = LSTMEstimator(model).run(run).frame.delta_m.to_numpy()
    b = LSTMEstimator(loaded).run(run).frame.delta_m.to_numpy()
    np.testing.assert_array_equal(a, b)
    online = np.array([e.output for e in LSTMEstimator(loaded).filter(run)])
    np.testing.assert_allclose(online, a, atol=1e-9)
    assert loaded.info["training_cases"] == model.info["training_cases"]
    assert loaded.info["package_version"]
    assert errors_against_truth(LSTMEstimator(loaded).run(run), run)["rms_pct"] > 0


def test_a_network_of_the_studys_five_inputs_is_trained_saved_and_read(tmp_path, data):
    """D44: ``features="study"`` (train-lstm --study-features) trains on Sec. 6.6's five
    inputs; its file says so and is read back as such, online equal to batch."""
    model, _ = train_lstm(data, "v-wire", TrainingConfig(**{**TINY.__dict__,
                                                            "features": "study"}),
                          progress=False)
    assert model.features == STUDY_FEATURES and len(model.feature_mean) == 5
    assert model.network.lstm.input_size == 5
    loaded = LSTMModel.load(model.save(tmp_path / "study.pt"))
    assert loaded.features == STUDY_FEATURES
    run = data.runs[1]
    batch = LSTMEstimator(loaded).run(run).frame.delta_m.to_numpy()
    online = np.array([e.output for e in LSTMEstimator(loaded).filter(run)])
    np.testing.assert_allclose(online, batch, atol=1e-9)
    with pytest.raises(InputError, match="feature set"):
        train_lstm(data, "v-wire", TrainingConfig(**{**TINY.__dict__, "features": "r"}),
                   progress=False)


def test_a_model_is_refused_for_the_other_system(tmp_path, trained):
    model, _ = trained
    path = model.save(tmp_path / "m.pt")
    with pytest.raises(InputError, match="trained for the v-wire"):
        LSTMModel.load(path, system="manipulator")
    nl = simulate_cases(["PH-NL-II-high"], progress=False).runs[0]
    with pytest.raises(InputError, match="rig.system"):
        LSTMEstimator(model).run(nl)


def test_estimate_cli_with_lstm(tmp_path, data, trained, capsys):
    model, _ = trained
    path = model.save(tmp_path / "m.pt")
    run_file = write_run(data.runs[2], tmp_path / "run.parquet")
    out = tmp_path / "est.csv"
    rc = main(["estimate", str(run_file), "--estimator", "lstm", "--model", str(path),
               "--out", str(out), "--json"])
    assert rc == 0
    obj = json.loads(capsys.readouterr().out)
    assert set(obj) == {"rms_pct", "max_pct", "rms_m", "max_m", "rms_mm", "max_mm",
                        "coverage_2sigma", "seconds"}
    assert 0.0 < obj["coverage_2sigma"] <= 1.0  # its band (D55)
    assert out.exists()
    # no model: one-line error, exit 2, no output file
    out2 = tmp_path / "est2.csv"
    assert main(["estimate", str(run_file), "--estimator", "lstm", "--out", str(out2)]) == 2
    assert "--model" in capsys.readouterr().err and not out2.exists()
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a model")
    assert main(["estimate", str(run_file), "--estimator", "lstm", "--model", str(bad),
                 "--out", str(out2)]) == 2
    err = capsys.readouterr().err
    assert "bad.pt" in err and len(err.strip().splitlines()) == 1 and not out2.exists()


def test_train_lstm_cli_and_the_other_system_refused(tmp_path, capsys):
    """`smasense train-lstm` on the 24 Table 6.5 runs (a tiny network, one epoch)."""
    out = tmp_path / "lin.pt"
    assert main(["train-lstm", "--system", "v-wire", "--out", str(out), "--epochs", "1",
                 "--hidden", "4", "--layers", "1"]) == 0
    assert "trained on 20 runs, validated on 4" in capsys.readouterr().out
    model = LSTMModel.load(out)
    assert model.system == "v-wire" and len(model.info["training_cases"]) == 20
    assert set(model.info["training_cases"]) | set(model.info["validation_cases"]) == set(
        training_cases("v-wire"))
    nl = write_run(simulate_cases(["PC-NL-II-low"], progress=False).runs[0],
                   tmp_path / "nl.csv")
    est = tmp_path / "e.csv"
    assert main(["estimate", str(nl), "--estimator", "lstm", "--model", str(out),
                 "--out", str(est)]) == 2
    err = capsys.readouterr().err
    assert "trained for the v-wire" in err and "manipulator" in err and not est.exists()
    assert main(["train-lstm", "--system", "linear", "--out", str(tmp_path / "x.txt")]) == 2
    assert main(["train-lstm", "--system", "tripod", "--out", str(out)]) == 2
    capsys.readouterr()
    assert main(["train-lstm", "--system", "v-wire", "--out", str(tmp_path / "v.pt"),
                 "--validation-runs", "24"]) == 2  # refused before any run is simulated
    err = capsys.readouterr().err
    assert "--validation-runs" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "v.pt").exists()


def test_train_lstm_on_a_population_trains_as_population_training_does(tmp_path,
                                                                       monkeypatch):
    """D53: with --population-wires the defaults are POPULATION_TRAINING's (whole runs,
    64 units, 12 validation runs); flags given still override them."""
    seen = []

    def record(data, system, config, progress=True):
        seen.append((data, config))
        raise InputError("train", None, "stop here")

    monkeypatch.setattr(lstm_module, "simulate_cases", lambda names: names)
    monkeypatch.setattr(lstm_module, "train_lstm", record)
    args = ["train-lstm", "--system", "v-wire", "--out", str(tmp_path / "p.pt")]
    assert main(args + ["--population-wires", "3"]) == 2
    assert main(args + ["--population-wires", "3", "--context", "windows", "--hidden", "8"]) == 2
    assert main(args) == 2
    (names, pop), (_, flags), (nominal_names, nominal) = seen
    assert len(names) == 27 and names[-1].startswith("W23/") and len(nominal_names) == 24
    expected = lstm_module.POPULATION_TRAINING
    assert (pop.context, pop.hidden, pop.validation_runs, pop.batch_size, pop.patience) == (
        "runs", 64, 12, 16, 30) == (expected.context, expected.hidden,
                                    expected.validation_runs, expected.batch_size,
                                    expected.patience)
    assert (flags.context, flags.hidden, flags.validation_runs) == ("windows", 8, 12)
    assert nominal == TrainingConfig()


def test_reproduce_ch6_quick(tmp_path):
    """The CI version of `reproduce ch6`: tiny networks, a few runs, PF-h beside them."""
    import pandas as pd

    from smasense.reproduce.ch6 import reproduce_ch6

    lines = reproduce_ch6(tmp_path, quick=True, workers=1, progress=False)
    table = pd.read_csv(tmp_path / "table6_test.csv")
    # PF-h's documented figures of this command (docs/testing.md); the quick networks
    # (8 units, 3 epochs) only show the machinery, test_lstm_reaches_the_study_accuracy
    # checks a trained one
    assert_rms_within_bands(table[table.estimator == "pf-h"], {
        ("PH-L-II-high", "pf-h"): 0.546, ("PC-L-V-medium", "pf-h"): 0.611,
        ("PH-NL-II-high", "pf-h"): 1.793, ("PC-NL-V-medium", "pf-h"): 4.079})
    assert set(table.system) == {"v-wire", "manipulator"}
    assert set(table.estimator) == {"lstm", "pf-h"}
    assert "error" not in table and table.notna().all().all() and len(table) == 8
    for name in ("fig6_4.png", "fig6_6.png", "fig6_10.png", "training_curves.png",
                 "lstm_v-wire.pt", "lstm_manipulator.pt", "table6_test.md"):
        assert (tmp_path / name).exists(), name
    # a second run reuses the saved networks
    again = reproduce_ch6(tmp_path / "again", quick=True, workers=1, model_dir=tmp_path,
                          progress=False)
    assert any(line.startswith("loaded") for line in again)
    assert any("LSTM" in line for line in lines)


def test_training_through_whole_runs_carries_the_state_from_window_to_window(data):
    """D53: ``context="runs"`` trains on every run from its start, in windows whose state
    is the previous window's. With the learning rate at 0 the network does not change, so
    the first epoch's loss is the untrained network's error over its training runs run
    whole, as in use; training windows of 2 s context (``"windows"``) see something else."""
    frozen = TrainingConfig(**{**TINY.__dict__, "epochs": 1, "learning_rate": 0.0})
    for context, same in (("runs", True), ("windows", False)):
        config = TrainingConfig(**{**frozen.__dict__, "context": context})
        model, history = train_lstm(data, "v-wire", config, progress=False)
        idx = [data.names.index(n) for n in model.info["training_cases"]]
        sq = np.concatenate([(model.predict(data.features[i]) - data.targets[i]) ** 2
                             for i in idx])
        whole_runs = float(np.mean(sq)) / model.target_std ** 2
        assert (history["train_loss"][0] == pytest.approx(whole_runs, rel=1e-4)) is same
    with pytest.raises(InputError, match="context"):
        train_lstm(data, "v-wire", TrainingConfig(**{**TINY.__dict__, "context": "run"}),
                   progress=False)


def _stroke_of(model, run):
    from smasense.calibration.actuator import predicted_stroke

    y = LSTMEstimator(model).run(run).frame.delta_m.to_numpy()
    return y, predicted_stroke("v-wire", y - y[0])


def test_a_stroke_reading_scales_the_network_about_the_wire_at_rest(tmp_path, data, trained):
    """D54: scaled by one reading, the network's full stroke on that run is the reading;
    its output at rest does not move (the excursion is scaled, not the coordinate); the
    scale is the reading over the unscaled network's stroke, not compounded; it is saved,
    and the online estimator gives what the batch one does."""
    from dataclasses import replace

    model, _ = trained
    # an output at rest far from zero, as a manipulator's angle is: scaling about zero
    # instead of about the first sample would move it
    shifted = replace(model, target_mean=model.target_mean + 0.05)
    run = data.runs[0]
    y0, own = _stroke_of(shifted, run)
    wire = with_stroke_reading(shifted, run, 1.2 * own)
    assert wire.stroke_scale == pytest.approx(1.2, rel=1e-12)
    y1, scaled = _stroke_of(wire, run)
    assert scaled == pytest.approx(1.2 * own, rel=1e-9)
    assert y1[0] == pytest.approx(y0[0], abs=1e-12) and abs(y0[0]) > 0.04
    np.testing.assert_allclose(y1 - y1[0], 1.2 * (y0 - y0[0]), atol=1e-12)
    assert with_stroke_reading(wire, run, 0.9 * own).stroke_scale == pytest.approx(0.9)
    loaded = LSTMModel.load(wire.save(tmp_path / "wire.pt"))
    assert loaded.stroke_scale == wire.stroke_scale
    assert LSTMEstimator(loaded).describe()["stroke_scale"] == wire.stroke_scale
    assert loaded.info["stroke_reading"] == pytest.approx(1.2 * own)
    other = data.runs[1]
    batch = LSTMEstimator(loaded).run(other).frame.delta_m.to_numpy()
    online = np.array([e.output for e in LSTMEstimator(loaded).filter(other)])
    np.testing.assert_allclose(online, batch, atol=1e-9)
    assert not np.allclose(batch, LSTMEstimator(shifted).run(other).frame.delta_m)
    # a file written before D54 has no scale: it reads as 1; before D55, no band
    blob = torch.load(model.save(tmp_path / "old.pt"), weights_only=True)
    for key in ("stroke_scale", "band_floor", "band_relative"):
        del blob[key]
    torch.save(blob, tmp_path / "old.pt")
    old = LSTMModel.load(tmp_path / "old.pt")
    assert old.stroke_scale == 1.0 and not old.has_band
    est = LSTMEstimator(old).run(other)
    assert "delta_m_std" not in est.frame
    assert errors_against_truth(est, other)["coverage_2sigma"] is None


def test_calibrate_lstm_cli_and_a_reading_it_cannot_be_scaled_to(tmp_path, data, trained,
                                                                 capsys):
    model, _ = trained
    net = model.save(tmp_path / "m.pt")
    run = data.runs[2]
    run_file = write_run(run, tmp_path / "first.csv")
    _, own = _stroke_of(model, run)
    out = tmp_path / "wire.pt"
    assert main(["calibrate-lstm", str(run_file), "--model", str(net), "--stroke",
                 f"{1.1 * own:.9g}", "--out", str(out)]) == 0
    assert "output scaled by 1.1000" in capsys.readouterr().out
    assert LSTMModel.load(out).stroke_scale == pytest.approx(1.1, rel=1e-6)
    out2 = tmp_path / "wire2.pt"
    assert main(["calibrate-lstm", str(run_file), "--model", str(net), "--stroke",
                 f"{0.9 * own:.9g}", "--out", str(out2), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["stroke_scale"] == pytest.approx(0.9, rel=1e-6) and obj["out"] == str(out2)
    assert obj["band_floor"] == model.band_floor and obj["stroke_of_network"] == pytest.approx(own)
    # a reading in mm, not m; no number; the input as output: one line, exit 2, nothing
    for stroke, target, says in ((f"{1e3 * own:g}", "x.pt", "unit"),
                                 ("nan", "x.pt", "positive number"),
                                 (f"{own:g}", "m.pt", "never overwrites")):
        assert main(["calibrate-lstm", str(run_file), "--model", str(net), "--stroke",
                     stroke, "--out", str(tmp_path / target)]) == 2
        err = capsys.readouterr().err
        assert says in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x.pt").exists()
    assert LSTMModel.load(net).stroke_scale == 1.0


def test_the_robustness_grid_judges_each_network_scaled_by_the_wires_reading(tmp_path,
                                                                           trained,
                                                                           monkeypatch):
    """D54 in `reproduce robustness --lstm`: each network as trained and scaled for each
    wire by the reading its stroke-calibrated preset gets; a reading it cannot be scaled
    to is reported and the other wires go on (workers spawned: torch ran here)."""
    from dataclasses import replace

    import pandas as pd

    from smasense.reproduce import robustness

    model, _ = trained
    # the tiny network's stroke is about half a wire's: doubled, a reading scales it
    net = replace(model, target_std=2 * model.target_std).save(tmp_path / "tiny.pt")
    reading = robustness.stroke_reading
    wire_of = {}

    def calliper(run, wire):
        wire_of[wire] = reading(run, wire)
        return wire_of[wire] * (100.0 if wire == 2 else 1.0)  # W02's read in the wrong unit

    monkeypatch.setattr(robustness, "stroke_reading", calliper)
    rep = robustness.reproduce_robustness(tmp_path / "rob", quick=True, workers=2,
                                          lstm_models=(str(net),), only=("lstm",),
                                          systems=("v-wire",))
    table = pd.read_csv(tmp_path / "rob" / "table_all.csv")
    rows = table.groupby("estimator").case.apply(set).to_dict()
    assert rows["lstm (tiny)"] == {"W01/PH-L-natural", "W01/PC-L-II-high",
                                   "W02/PH-L-natural", "W02/PC-L-II-high"}
    assert rows["lstm (tiny + stroke reading)"] == {"W01/PH-L-natural", "W01/PC-L-II-high"}
    scaled = LSTMModel.load(tmp_path / "rob" / "networks" / "W01" / "tiny+stroke.pt")
    assert scaled.info["stroke_reading"] == wire_of[1]
    assert not (tmp_path / "rob" / "networks" / "W02" / "tiny+stroke.pt").exists()
    refused = (tmp_path / "rob" / "refused_fits.md").read_text()
    assert "W02" in refused and "tiny + stroke reading" in refused
    assert any("FIT REFUSED W02" in line for line in rep.summary)
    # on the natural run it was scaled on, the scaled network's stroke is the reading
    nat = table[(table.case == "W01/PH-L-natural")].set_index("estimator")
    assert nat.loc["lstm (tiny + stroke reading)", "rms_pct"] != nat.loc["lstm (tiny)",
                                                                          "rms_pct"]


def test_the_band_is_fitted_by_maximum_likelihood_to_known_residuals():
    """D55: residuals drawn with σ² = a² + (b·|y − y0|)² give back a and b (known answer,
    60 000 samples: within a few per cent), and the fitted band holds 95 % of them."""
    rng = np.random.default_rng(5)
    a, b = 2e-4, 0.06
    outputs, labels = [], []
    for k in range(6):
        y = 9e-3 * np.sin(np.linspace(0, np.pi * (1 + k % 3), 10_000)) ** 2
        sd = np.sqrt(a**2 + (b * np.abs(y - y[0])) ** 2)
        outputs.append(y)
        labels.append(y - sd * rng.standard_normal(y.size))
    floor, relative = lstm_module.fit_band(outputs, labels)
    assert floor == pytest.approx(a, rel=0.03) and relative == pytest.approx(b, rel=0.03)
    y = np.concatenate(outputs)
    sd = np.sqrt(floor**2 + (relative * np.abs(y)) ** 2)
    inside = np.mean(np.abs(y - np.concatenate(labels)) <= 2 * sd)
    assert inside == pytest.approx(0.9545, abs=0.005)


def test_training_fits_the_band_on_the_held_out_runs(data, trained):
    """D55: a trained network's band is the maximum-likelihood band of its validation
    runs' residuals (with_band on them gives it again), and it is saved."""
    model, _ = trained
    assert model.has_band and model.band_floor > 0 and model.band_relative >= 0
    held = [data.runs[data.names.index(n)] for n in model.info["band_cases"]]
    assert model.info["band_cases"] == model.info["validation_cases"]
    again = lstm_module.with_band(model, held)
    assert again.band_floor == pytest.approx(model.band_floor, rel=1e-9)
    assert again.band_relative == pytest.approx(model.band_relative, rel=1e-9, abs=1e-12)
    run = data.runs[0]
    frame = LSTMEstimator(model).run(run).frame
    y = frame.delta_m.to_numpy()
    np.testing.assert_allclose(frame.delta_m_std, np.hypot(
        model.band_floor, model.band_relative * np.abs(y - y[0])), rtol=1e-12)
    online = np.array([e.output_std for e in LSTMEstimator(model).filter(run)])
    np.testing.assert_allclose(online, frame.delta_m_std, rtol=1e-6)


def test_reproduce_all_trains_and_judges_the_population_networks(tmp_path):
    """`reproduce all` trains the robustness table's population networks (D53) as tasks,
    beside Ch. 6's, skips those already written, and the table judges every network
    there is; the quick one is a population network (whole runs, two wires, a band)."""
    from smasense.reproduce import robustness
    from smasense.reproduce.all_chapters import robustness_networks, trainings

    keys = [t[0] for t in trainings(tmp_path, ("robustness",), True)]
    assert keys == ["train-population-v-wire", "train-population-manipulator"]
    both = trainings(tmp_path, ("ch6", "robustness", "ch4"), True)
    assert [t[0] for t in both][:2] == ["train-v-wire", "train-manipulator"] and len(both) == 4
    assert trainings(tmp_path, ("ch4",), True) == []
    content = robustness.train_population_network("v-wire", quick=True)
    target = robustness.population_network_file(tmp_path / "robustness", "v-wire")
    assert target == tmp_path / "robustness" / "lstm_population_L.pt"
    target.parent.mkdir()
    target.write_bytes(content)
    assert [t[0] for t in trainings(tmp_path, ("robustness",), True)] == [
        "train-population-manipulator"]
    assert robustness_networks(tmp_path) == (str(target),)
    (tmp_path / "ch6").mkdir()
    (tmp_path / "ch6" / "lstm_v-wire.pt").write_bytes(content)
    assert robustness_networks(tmp_path) == (str(tmp_path / "ch6" / "lstm_v-wire.pt"),
                                             str(target))
    model = LSTMModel.load(target)
    wires = {n.split("/")[0] for n in model.info["training_cases"]
             + model.info["validation_cases"] if n.startswith("W")}
    assert wires == {"W21", "W22"} and model.info["config"]["context"] == "runs"
    assert model.has_band
    full = lstm_module.POPULATION_TRAINING
    assert robustness.POPULATION_WIRES == 96 and (full.context, full.hidden) == ("runs", 64)
