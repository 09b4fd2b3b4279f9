"""Chapter 5: self-sensing the rotary manipulator (Figs 5.13-5.32, Table 5.4).

Every case of the manipulator's matrix (``smasense cases --system NL``) is simulated with
its own noise seed and a truth that differs from the filters' nominal model
(``experiments.cases.TRUTH_OVERRIDES``, the fan's h(t)); the estimators see only V_SMA,
R_sma and the rig metadata, never the encoder or the force sensor. Errors are the true RMS
and the maximum of θ_est - θ_true, in degrees and in % of θ_span (the truth's range of
angles). The study's Table 5.4 (measured data, "RMS" without the square root,
docs/decisions.md D1) is shown beside ours.

- Fig. 5.13: natural cooling, PF against the truth (and the EKF/UKF, which hold up here);
- Table 5.4 and Figs 5.14-5.17: PF against PF-h at the high level, with normalised h;
- Figs 5.18-5.31: PF-h at the low and medium levels, cases I-VI;
- Fig. 5.32: the non-proportional case, angle and wire stress against the truth (and the
  force sensor), with the stress peak's angle beside the one the equations predict.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..estimators import estimator_color, estimator_label
from ..experiments import case_names, case_scenario, run_scenario
from ..experiments.cases import NP_CASE
from ..plotting import plt, save_figure
from ..systems import coupled as C
from ..systems.manipulator import Manipulator
from .common import Reproduction, case_table, grid_note, plot_cases, write_case_tables
from .grid import PF_PARTICLES, EstimationJob, run_grid

LEVELS = ("low", "medium", "high")
ROMAN = ("I", "II", "III", "IV", "V", "VI")
NATURAL = ("PH-NL-natural", "PC-NL-natural")
NATURAL_ESTIMATORS = ("ekf", "ukf", "pf", "pf-h")
QUICK_CASES = ("PH-NL-natural", "PC-NL-II-high", NP_CASE)

# Table 5.4: (RMS %, max %) of θ_span for the simple PF and the modified PF (PF-h)
TABLE_5_4 = {
    "PH-NL-I-high": ((11.13, 35.73), (10.41, 31.71)),
    "PH-NL-II-high": ((13.30, 44.98), (9.67, 29.23)),
    "PH-NL-III-high": ((15.90, 51.94), (9.95, 30.71)),
    "PC-NL-I-high": ((9.77, 33.45), (5.76, 19.03)),
    "PC-NL-II-high": ((16.28, 45.55), (8.67, 31.53)),
    "PC-NL-III-high": ((19.87, 50.88), (9.36, 35.73)),
}
STUDY_NATURAL_RMS_PCT = 4.75  # Sec. 5.7.1, both natural cases


def study_value(case: str, estimator: str):
    if case in TABLE_5_4 and estimator in ("pf", "pf-h"):
        return TABLE_5_4[case][0 if estimator == "pf" else 1]
    if case in NATURAL and estimator == "pf":
        return (STUDY_NATURAL_RMS_PCT, math.nan)
    return None


def jobs_for(cases, particles: int) -> list[EstimationJob]:
    jobs = []
    for case in cases:
        if case in NATURAL:
            ests = NATURAL_ESTIMATORS
        elif case == NP_CASE:
            ests = ("pf", "pf-h")
        elif case.endswith("-high"):
            ests = ("pf", "pf-h")
        else:
            ests = ("pf-h",)
        jobs += [EstimationJob(case, e, particles) for e in ests]
    return jobs


def jobs(quick: bool = False, particles: int | None = None) -> list[EstimationJob]:
    """The grid of this chapter (``jobs_for`` the matrix, or the quick subset)."""
    return jobs_for(list(QUICK_CASES) if quick else case_names("NL"),
                    particles or PF_PARTICLES)


def figure_specs():
    specs = [("fig5_13", "natural cooling", list(NATURAL), NATURAL_ESTIMATORS, "delta")]
    specs.append(("fig5_14", "PH I-III, high level", [f"PH-NL-{r}-high" for r in ROMAN[:3]],
                  ("pf", "pf-h"), "delta"))
    specs.append(("fig5_15", "PC I-III, high level", [f"PC-NL-{r}-high" for r in ROMAN[:3]],
                  ("pf", "pf-h"), "delta"))
    specs.append(("fig5_16", "normalised h, PH I-III, high level",
                  [f"PH-NL-{r}-high" for r in ROMAN[:3]], ("pf-h",), "h"))
    specs.append(("fig5_17", "normalised h, PC I-III, high level",
                  [f"PC-NL-{r}-high" for r in ROMAN[:3]], ("pf-h",), "h"))
    number = 18
    for proto, groups in (("PH", (ROMAN[:3], ROMAN[3:])), ("PC", (ROMAN[:3], ROMAN[3:]))):
        for romans in groups:
            levels = LEVELS[:2] if romans == ROMAN[:3] else LEVELS
            for level in levels:
                specs.append((f"fig5_{number}", f"{proto} {romans[0]}-{romans[-1]}, {level} level",
                              [f"{proto}-NL-{r}-{level}" for r in romans], ("pf-h",), "delta"))
                number += 1
            if romans == ROMAN[:3]:
                for level in LEVELS[:2]:
                    specs.append((f"fig5_{number}", f"normalised h, {proto} I-III, {level} level",
                                  [f"{proto}-NL-{r}-{level}" for r in romans], ("pf-h",), "h"))
                    number += 1
    return specs


def _np_figure(results, truth: pd.DataFrame, out: Path) -> tuple[Path, dict]:
    """Fig. 5.32: voltage, angle, stress; where the stress peaks."""
    act = Manipulator.from_preset(case_scenario(NP_CASE).preset)
    t = truth.time_s.to_numpy()
    k = int(np.argmax(truth.true_stress_Pa.to_numpy()))
    info = {"true_peak_deg": math.degrees(float(truth.true_theta_rad.iloc[k])),
            "quasi_static_peak_deg": math.degrees(act.peak_stress_angle)}
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    axes[0].plot(t, truth.v_total_V, "k-", lw=1)
    axes[0].set_ylabel("V_t [V]")
    axes[1].plot(t, np.degrees(truth.true_theta_rad), "k-", lw=1.4, label="true")
    axes[2].plot(t, truth.true_stress_Pa / 1e6, "k-", lw=1.4, label="true")
    axes[2].plot(t, truth.measured_force_N / act.q[C.Q_AREA] / 1e6, color="0.6", lw=0.6,
                 label="force sensor / A")
    for est in ("pf", "pf-h"):
        r = results.get((NP_CASE, est))
        if r is None or r.frame is None:
            continue
        e = r.frame
        axes[1].plot(e.time_s, np.degrees(e.theta_rad), color=estimator_color(est), lw=1,
                     label=f"{estimator_label(est)} (RMS {r.metrics['rms_pct']:.2f} %)")
        axes[2].plot(e.time_s, e.stress_Pa / 1e6, color=estimator_color(est), lw=1,
                     label=estimator_label(est))
        j = int(np.argmax(e.stress_Pa.to_numpy()))
        info[f"{est}_peak_deg"] = math.degrees(float(e.theta_rad.iloc[j]))
    axes[1].axhline(info["quasi_static_peak_deg"], color="0.5", ls=":", lw=1,
                    label=f"largest static stress, {info['quasi_static_peak_deg']:.1f}°")
    axes[1].set_ylabel("θ [°]")
    axes[2].set_ylabel("σ [MPa]")
    axes[2].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    for ax in axes[1:]:
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle("Fig. 5.32: non-proportional loading (θ0 = -5.8°)", fontsize=10)
    target = out / "fig5_32.png"
    save_figure(fig, target)
    return target, info


def reproduce_ch5(out_dir: str | Path, quick: bool = False, workers: int | None = None,
                  particles: int | None = None) -> Reproduction:
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cases = list(QUICK_CASES) if quick else case_names("NL")
    n_part = particles or PF_PARTICLES
    results = {(r.job.case, r.job.estimator): r
               for r in run_grid(jobs(quick, particles), workers, "Ch. 5 runs")}
    table = case_table(results, study_value)
    note = grid_note("ch5", quick, "θ_est - θ_true, in % of θ_span", f"{n_part} particles")
    cols = ["case", "estimator", "rms_deg", "rms_pct", "max_deg", "max_pct", "seconds",
            "study_rms_pct", "study_max_pct", "error"]
    written, subset = write_case_tables(table, cols, out, note)

    subset(list(NATURAL), NATURAL_ESTIMATORS, "table5_natural",
           "Natural cooling (Fig. 5.13; the study: 4.75 % RMS)")
    subset(list(TABLE_5_4), ("pf", "pf-h"), "table5_4", "Table 5.4: PF and PF-h, high level")
    subset([NP_CASE], ("pf", "pf-h"), "table5_np", "Non-proportional loading (Fig. 5.32)")

    truths = {case: run_scenario(case_scenario(case)).frame for case in cases}
    for spec in figure_specs():
        target = plot_cases(spec, results, truths, out)
        if target is not None:
            written.append(target)
    summary: list[str] = []
    if NP_CASE in truths:
        target, info = _np_figure(results, truths[NP_CASE], out)
        written.append(target)
        summary.append(f"  NP: wire stress peaks at theta = {info['true_peak_deg']:.1f} deg "
                     f"(largest static stress at {info['quasi_static_peak_deg']:.1f} deg; "
                     "inertia and damping move the dynamic peak)")
    for r in table[table.error.fillna("") != ""].itertuples():
        summary.append(f"  FAILED {r.case} {r.estimator}: {str(r.error).split('|')[0]}")
    nat = table[table.case.isin(NATURAL)]
    for est in NATURAL_ESTIMATORS:
        sub = nat[nat.estimator == est]
        if len(sub):
            summary.append(f"  {estimator_label(est):5s} natural RMS worst "
                           f"{sub.rms_pct.max():.2f} %")
    forced = table[~table.case.isin(NATURAL) & (table.case != NP_CASE)]
    for est in ("pf", "pf-h"):
        sub = forced[forced.estimator == est]
        if len(sub):
            summary.append(f"  {estimator_label(est):5s} forced RMS mean "
                           f"{sub.rms_pct.mean():.2f} %, worst {sub.rms_pct.max():.2f} % "
                           f"({len(sub)} cases)")
    npc = table[table.case == NP_CASE]
    for r in npc.itertuples():
        summary.append(f"  {estimator_label(r.estimator):5s} non-proportional RMS "
                       f"{r.rms_pct:.2f} %")
    return Reproduction('ch5', out, written, summary, {"all": table},
                        time.perf_counter() - t_start)
