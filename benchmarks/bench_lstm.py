"""Training time of the Ch. 6 LSTM networks on this machine (target: under 10 minutes each).

Run:  python benchmarks/bench_lstm.py [--system linear|manipulator|both] [--epochs N]
                                      [--out DIR] [--json]

Each network (3 LSTM layers of 30 units, the default TrainingConfig) is trained on the 24
Table 6.5 runs of its system, with early stopping on 4 held-out runs, on every core torch
uses by default. Reported: simulation and training wall time, epochs run, seconds per epoch,
the best validation RMS, and the test RMS on the 12 test runs in % of δ_max or θ_span (true
RMS against the simulated truth). The models are saved to --out.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from smasense.estimators import errors_against_truth
from smasense.estimators.lstm import (
    LSTMEstimator,
    TrainingConfig,
    simulate_cases,
    testing_cases,
    train_lstm,
    training_cases,
)


def bench(option: str, epochs: int | None, out: Path) -> dict:
    system = option
    t0 = time.perf_counter()
    data = simulate_cases(training_cases(system), progress=False)
    t_sim = time.perf_counter() - t0
    config = TrainingConfig(**({"epochs": epochs} if epochs else {}))
    model, history = train_lstm(data, system, config, progress=True)
    model.save(out / f"lstm_{option}.pt")
    test = simulate_cases(testing_cases(system), progress=False)
    rms, mx = [], []
    t1 = time.perf_counter()
    for run in test.runs:
        m = errors_against_truth(LSTMEstimator(model).run(run), run)
        rms.append(m["rms_pct"])
        mx.append(m["max_pct"])
    t_inf = (time.perf_counter() - t1) / len(test.runs)
    return {"system": option, "simulate_s": round(t_sim, 1),
            "train_s": round(model.info["training_seconds"], 1),
            "epochs_run": model.info["epochs_run"], "best_epoch": model.info["best_epoch"],
            "s_per_epoch": round(model.info["training_seconds"] / model.info["epochs_run"], 2),
            "test_rms_pct_mean": round(float(np.mean(rms)), 2),
            "test_rms_pct_worst": round(float(np.max(rms)), 2),
            "test_max_pct_worst": round(float(np.max(mx)), 2),
            "inference_s_per_run": round(t_inf, 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", choices=["v-wire", "manipulator", "both"], default="both")
    ap.add_argument("--epochs", type=int, default=None)
    ap.add_argument("--out", type=Path, default=Path("lstm-models"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    options = ["v-wire", "manipulator"] if args.system == "both" else [args.system]
    rows = [bench(o, args.epochs, args.out) for o in options]
    if args.json:
        print(json.dumps(rows))
        return
    for r in rows:
        print(f"{r['system']:11s} train {r['train_s']:6.1f} s ({r['epochs_run']} epochs, "
              f"{r['s_per_epoch']} s each, best {r['best_epoch']}), simulate "
              f"{r['simulate_s']} s; test RMS mean {r['test_rms_pct_mean']} %, worst "
              f"{r['test_rms_pct_worst']} %, max error worst {r['test_max_pct_worst']} %")


if __name__ == "__main__":
    main()
