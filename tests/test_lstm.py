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
    assert obj["coverage_2sigma"] is None  # the network gives no band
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
