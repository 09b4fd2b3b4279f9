"""Chapter 6: the LSTM network against PF-h on the Table 6.5 test runs (Figs 6.4-6.13).

One network per system is trained on the 24 runs of Table 6.5 (cases I, III, IV, VI, fan 1 s
and 5 s, PH and PC, three levels; four of them held out for early stopping) and tested on
the 12 runs of cases II and V (fan 3 s). PF-h (1000 particles) runs on the same test runs.
Errors are the true RMS and the maximum against the simulated truth, in % of δ_max (V-wire)
or θ_span (manipulator); the networks learn from the rig's laser or encoder channel.

- Figs 6.4, 6.5: validation runs (held out from training) of each system;
- Figs 6.6-6.9: the V-wire's test runs PH-L-II, PH-L-V, PC-L-II, PC-L-V at three levels;
- Figs 6.10-6.13: the manipulator's PH-NL-II, PH-NL-V, PC-NL-II, PC-NL-V;
- ``training_curves.png``: loss and validation RMS per epoch;
- ``table6_test.md``: RMS and maximum error of the LSTM and PF-h on every test run.

``--model-dir`` reuses networks saved by an earlier run (``lstm_v-wire.pt``,
``lstm_manipulator.pt``) instead of training them.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from ..estimators import errors_against_truth, estimator_label
from ..estimators.lstm import (
    LEVELS,
    LSTMEstimator,
    LSTMModel,
    TrainingConfig,
    require_torch,
    simulate_cases,
    testing_cases,
    train_lstm,
    training_cases,
)
from ..plotting import plt, save_figure
from ..systems import system_spec
from .common import Reproduction, plot_cases, write_study_values, write_table
from .grid import PF_PARTICLES, EstimationJob, EstimationResult, run_grid

# the chapter's two systems (registry names), their case tags and figure numbers
SYSTEMS = (("v-wire", "L"), ("manipulator", "NL"))
FIGURES = {"v-wire": ("fig6_4", 6), "manipulator": ("fig6_5", 10)}
# Sec. 6.7 and 6.8: the study's test errors (measured data), % of δ_max or θ_span
STUDY = {"v-wire": {"rms_pct": 2.5, "max_pct": 8.0}, "manipulator": {"rms_pct": 3.0,
                                                                      "max_pct": 8.0}}
QUICK_CONFIG = TrainingConfig(hidden=8, layers=1, epochs=3, window=200, validation_runs=1)


def run_names(system: str, quick: bool = False) -> tuple[list[str], list[str]]:
    """Training and test runs of Table 6.5 (quick, for CI: a few of each)."""
    train_names, test_names = training_cases(system), testing_cases(system)
    if quick:
        tag = dict(SYSTEMS)[system]
        train_names = [n for n in train_names if n.endswith("-high")][:3]
        test_names = [f"PH-{tag}-II-high", f"PC-{tag}-V-medium"]
    return train_names, test_names


def pf_jobs(quick: bool = False, particles: int | None = None) -> list[EstimationJob]:
    """PF-h on the test runs of both systems: this chapter's estimation grid."""
    n_part = particles or (200 if quick else PF_PARTICLES)
    return [EstimationJob(n, "pf-h", n_part) for system, _ in SYSTEMS
            for n in run_names(system, quick)[1]]


def training_config(quick: bool = False, epochs: int | None = None,
                    seed: int = 0) -> TrainingConfig:
    config = QUICK_CONFIG if quick else TrainingConfig()
    return TrainingConfig(**{**config.__dict__, "seed": seed,
                             **({"epochs": epochs} if epochs else {})})


def train_network(system: str, quick: bool = False, epochs: int | None = None,
                  seed: int = 0, progress: bool = False, threads: int | None = 1) -> bytes:
    """Simulate the training runs and train one network; the model file's bytes (a task
    that `reproduce all` sends to a dask worker). A worker is one core's share of the
    machine, so torch is held to ``threads`` there: a training with two threads beside two
    busy processes on two cores took 5 s per epoch against 0.8 s alone."""
    if threads:
        require_torch().set_num_threads(threads)
    data = simulate_cases(run_names(system, quick)[0], progress=progress)
    model, _ = train_lstm(data, system, training_config(quick, epochs, seed),
                          progress=progress)
    return model.to_bytes()


def _figure_specs(tag: str, first: int) -> list[tuple]:
    specs, number = [], first
    for proto in ("PH", "PC"):
        for roman in ("II", "V"):
            specs.append((f"fig6_{number}", f"test runs {proto}-{tag}-{roman}",
                          [f"{proto}-{tag}-{roman}-{lv}" for lv in LEVELS], ("lstm", "pf-h"),
                          "delta"))
            number += 1
    return specs


def _training_figure(histories: dict, out: Path) -> Path:
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    for option, h in histories.items():
        axes[0].semilogy(h["epoch"], h["train_loss"], label=option)
        axes[1].semilogy(h["epoch"], h["validation_rms"], label=option)
    axes[0].set_ylabel("training loss (normalised MSE)")
    axes[1].set_ylabel("validation RMS [m or rad]")
    for ax in axes:
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    target = out / "training_curves.png"
    save_figure(fig, target)
    return target


def reproduce_ch6(out_dir: str | Path, quick: bool = False, workers: int | None = None,
                  particles: int | None = None, epochs: int | None = None, seed: int = 0,
                  model_dir: str | Path | None = None, progress: bool = True) -> Reproduction:
    t_start = time.perf_counter()
    require_torch()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n_part = particles or (200 if quick else PF_PARTICLES)
    config = training_config(quick, epochs, seed)
    lines, rows, histories, written = [], [], {}, []
    for system, tag in SYSTEMS:
        option = system
        train_names, test_names = run_names(system, quick)
        saved = Path(model_dir) / f"lstm_{option}.pt" if model_dir else None
        if saved is not None and saved.is_file():
            model = LSTMModel.load(saved, system=system)
            lines.append(f"loaded {saved}")
        else:
            if saved is not None and not quick:
                raise InputError("model_dir", str(saved), "no such model file")
            data = simulate_cases(train_names, progress=progress)
            model, _ = train_lstm(data, system, config, progress=progress)
            target = model.save(out / f"lstm_{option}.pt")
            written.append(target)
            lines.append(f"  {option}: trained in {model.info['training_seconds']:.0f} s, "
                         f"best epoch {model.info['best_epoch']} of "
                         f"{model.info['epochs_run']}")
        if model.info.get("history"):
            histories[option] = model.info["history"]
        val_names = list(model.info.get("validation_cases") or [])
        runs = simulate_cases(test_names + val_names, progress=False)
        results = {}
        for name, run in zip(runs.names, runs.runs, strict=True):
            r = LSTMEstimator(model).run(run, source=name)
            results[(name, "lstm")] = EstimationResult(EstimationJob(name, "lstm", 0),
                                                       errors_against_truth(r, run), r.frame)
        jobs = [EstimationJob(n, "pf-h", n_part) for n in test_names]
        for r in run_grid(jobs, workers, f"PF-h on the {option} test runs"):
            results[(r.job.case, "pf-h")] = r
        for name in test_names:
            for est in ("lstm", "pf-h"):
                r = results[(name, est)]
                m = r.metrics or {}
                rows.append({"system": option, "case": name, "estimator": est,
                             "rms_pct": m.get("rms_pct", np.nan),
                             "max_pct": m.get("max_pct", np.nan),
                             "rms": m.get("rms_deg", m.get("rms_m", np.nan) * 1e3),
                             "unit": system_spec(system).coordinate.display_unit,
                             "study_rms_pct": STUDY[system]["rms_pct"] if est == "lstm"
                             else np.nan,
                             "error": r.error or ""})
        truths = {n: run.frame for n, run in zip(runs.names, runs.runs, strict=True)}
        fig_val, first_test_figure = FIGURES[system]
        specs = [(fig_val, f"validation runs (held out from training), {option}", val_names,
                  ("lstm",), "delta")]
        specs += _figure_specs(tag, first_test_figure)
        for spec in specs:
            target = plot_cases(spec, results, truths, out)
            if target is not None:
                written.append(target)
    table = pd.DataFrame(rows)
    cmd = "`smasense reproduce ch6 --out DIR" + (" --quick" if quick else "") + "`"
    note = ("RMS: true root mean square of the output error against the simulated truth, "
            "in % of δ_max (v-wire) or θ_span (manipulator); rms in mm or degrees. "
            "study_rms_pct: the study's reported LSTM test RMS (measured data, Secs 6.7-6.8). "
            f"PF-h with {n_part} particles. Command: {cmd}.")
    written += write_table(table, out, "table6_test", "LSTM and PF-h on the test runs "
                           "(Table 6.5: cases II and V, fan 3 s)", note=note)
    written += write_study_values(table, out, keys=("system", "case", "estimator"))
    if histories:
        written.append(_training_figure(histories, out))
    summary = lines
    for option in table.system.unique():
        for est in ("lstm", "pf-h"):
            sub = table[(table.system == option) & (table.estimator == est)]
            summary.append(f"  {option:11s} {estimator_label(est):5s} test RMS mean "
                           f"{sub.rms_pct.mean():.2f} %, worst {sub.rms_pct.max():.2f} %, max "
                           f"error worst {sub.max_pct.max():.2f} % ({len(sub)} runs)")
    return Reproduction("ch6", out, written, summary, {"test": table},
                        time.perf_counter() - t_start)
