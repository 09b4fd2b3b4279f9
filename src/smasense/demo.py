"""The README's main job: a demonstration on built-in defaults.

It reproduces the Chapter 2 minor-loop study, runs one forced-cooling case of the virtual
rig (PH-L-V-medium: a medium fan for 3 s during the first partial heating) into a run file,
and self-senses it with the EKF, EKF-h, UKF-h and PF-h (1000 particles): a figure of the
estimates against the truth and a metrics table (true RMS and maximum δ error, compute time).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from .estimators import FilterModel, errors_against_truth, make_estimator
from .experiments import case_scenario, run_scenario, write_run
from .experiments.plots import plot_run
from .reproduce.ch2 import reproduce_ch2
from .reproduce.common import write_table

DEMO_CASE = "PH-L-V-medium"
DEMO_ESTIMATORS = ("ekf", "ekf-h", "ukf-h", "pf-h")
DEMO_PARTICLES = 1000


def run_demo(out_dir: str | Path) -> list[str]:
    out = Path(out_dir)
    lines = [f"smasense demo -> {out}/", "Chapter 2: minor loops of the three models"]
    lines += reproduce_ch2(out / "ch2", steps_per_segment=400).lines()
    sc = case_scenario(DEMO_CASE)
    run = run_scenario(sc, command="smasense demo")
    run_path = write_run(run, out / f"{DEMO_CASE}.parquet")
    f = run.frame
    lines += [
        f"Virtual rig: {DEMO_CASE} ({sc.description})",
        f"wrote {run_path}",
        f"  {len(f)} samples at {sc.sample_rate_Hz:g} Hz; true delta max "
        f"{f.true_delta_m.max() * 1e3:.2f} mm; R_sma {f.r_sma_ohm.min():.2f}-"
        f"{f.r_sma_ohm.max():.2f} ohm",
        "Self-sensing from V_SMA and R_sma alone (the filters never see the truth):",
    ]
    model = FilterModel.from_rig(run.rig)
    rows, estimates = [], {}
    for name in DEMO_ESTIMATORS:
        est = make_estimator(name, model, particles=DEMO_PARTICLES, seed=1)
        result = est.run(run)
        m = errors_against_truth(result, run)
        estimates[name] = result.frame
        rows.append({"estimator": name, "rms_mm": m["rms_m"] * 1e3, "rms_pct": m["rms_pct"],
                     "max_mm": m["max_m"] * 1e3, "max_pct": m["max_pct"],
                     "seconds": result.seconds,
                     "real_time_factor": float(f.time_s.iloc[-1]) / result.seconds})
        lines.append(f"  {name:6s} RMS {m['rms_m'] * 1e3:.3f} mm ({m['rms_pct']:.2f} % of "
                     f"delta_max), max {m['max_pct']:.1f} %, {result.seconds:.2f} s")
    note = (f"Case {DEMO_CASE}; pf-h with {DEMO_PARTICLES} particles, seed 1. True RMS of "
            "δ_est - δ_true, % of δ_max. Command: `smasense demo`.")
    written = write_table(pd.DataFrame(rows), out, "estimates_metrics",
                          f"Self-sensing {DEMO_CASE}", note=note)
    fig = plot_run(run, out / f"{DEMO_CASE}.png", estimates=estimates)
    lines += [f"wrote {p}" for p in written] + [f"wrote {fig}"]
    return lines
