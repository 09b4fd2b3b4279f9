"""Chapter 4: the estimators on the virtual forced-cooling matrix (Tables 4.4-4.7, Figs
4.7-4.33).

Every case of ``smasense cases`` is simulated with its own noise seed and a truth that
differs from the filters' nominal model (``experiments.cases.TRUTH_OVERRIDES``, the fan's
h(t)); each estimator sees only V_SMA, R_sma and the rig metadata. Errors are the true
RMS and the maximum of δ_est - δ_true, in % of δ_max (the run's largest true δ, 9.8 mm).
The study's printed values (Tables 4.4-4.7, real measurements; their "RMS" lacks the square
root, docs/decisions.md D1) are shown beside ours where it gives them.
"""

from __future__ import annotations

import time
from pathlib import Path

from ..estimators import estimator_label
from ..experiments import case_names, case_scenario, run_scenario
from ..experiments.cases import DURATIONS_S, GROUPS, ROMAN
from .common import (
    Reproduction,
    case_table,
    grid_note,
    plot_cases,
    write_case_tables,
    write_table,
)
from .grid import PF_PARTICLES, EstimationJob, run_grid
from .study_values import study_value

ESTIMATORS = ("ekf", "pf", "ekf-h", "pf-h", "ukf-h")
# the baselines beside them (docs/baselines.md): the Brinson-type EKF of Sec. 3.9 and the
# cubic resistance-to-displacement map, fitted on the wire's calibration run CAL-L
BASELINES = ("brinson-ekf", "poly-map")
QUICK_CASES = ("PH-L-natural", "PC-L-natural", "PH-L-II-medium", "PC-L-V-high")
QUICK_PARTICLES = 1000
LEVELS = ("low", "medium", "high")


def figure_specs():
    """(name, title, cases, estimators, quantity) like the study's Figs 4.7-4.33."""
    specs = [("fig4_7", "natural cooling", ["PH-L-natural", "PC-L-natural"], ("ekf", "pf"),
              "delta")]
    specs.append(("fig4_8", "PH I-III, medium level", [f"PH-L-{r}-medium" for r in ROMAN[:3]],
                  ("ekf", "pf"), "delta"))
    number = 9
    for proto, groups in (("PH", ("peak", "transient", "boundary")),
                          ("PC", ("peak", "transient", "boundary"))):
        for group in groups:
            romans = GROUPS[group]
            for level in LEVELS:
                cases = [f"{proto}-L-{r}-{level}" for r in romans]
                specs.append((f"fig4_{number}", f"{proto} {romans[0]}-{romans[-1]}, {level} level",
                              cases, ("ekf-h", "pf-h"), "delta"))
                number += 1
            if group == "peak":
                for level in LEVELS:
                    cases = [f"{proto}-L-{r}-{level}" for r in romans]
                    specs.append((f"fig4_{number}", f"normalised h, {proto} {romans[0]}-"
                                  f"{romans[-1]}, {level} level", cases, ("ekf-h", "pf-h"), "h"))
                    number += 1
            if proto == "PH" and group == "transient":
                number += 1  # Fig. 4.18 (estimated R) is not reproduced
    specs.append(("fig4_baselines", "the baselines beside EKF and PF-h",
                  ["PH-L-natural", "PC-L-natural", "PC-L-V-high"],
                  ("ekf", "pf-h", *BASELINES), "delta"))
    return specs


def _group(case: str) -> tuple[str, str, str]:
    proto, _, kind, *rest = case.split("-")
    if kind == "natural":
        return proto, "natural", "-"
    group = next(g for g, members in GROUPS.items() if kind in members)
    return proto, group, rest[0]


def _duration(case: str) -> float:
    kind = case.split("-")[2]
    for members in GROUPS.values():
        if kind in members:
            return DURATIONS_S[members.index(kind)]
    return 0.0


def baseline_map(out_dir: str | Path, system: str = "L") -> Path:
    """Fit the firmware baseline (a cubic δ(R_sma), ``smasense calibrate-map`` defaults)
    on the calibration run of the matrix's wire (``CAL-L``, with the laser); its file."""
    from ..estimators.polymap import fit_map
    from ..experiments.cases import calibration_scenario

    pmap, _ = fit_map(run_scenario(calibration_scenario(system)), source=f"CAL-{system}")
    return pmap.save(Path(out_dir) / "maps" / f"poly-map_{system}.toml")


def jobs(quick: bool = False, particles: int | None = None,
         map_file: str | Path | None = None) -> list[EstimationJob]:
    """The grid of this chapter: every case with every estimator (and the plain UKF where
    every method is compared: natural cooling, Table 4.4), and the baselines (the map's
    jobs only with its file, :func:`baseline_map`)."""
    cases = list(QUICK_CASES) if quick else case_names()
    n_part = particles or (QUICK_PARTICLES if quick else PF_PARTICLES)
    out = [EstimationJob(c, e, n_part) for c in cases for e in ESTIMATORS]
    out += [EstimationJob(c, "ukf", n_part) for c in cases if c.endswith("natural")]
    out += [EstimationJob(c, "brinson-ekf", n_part) for c in cases]
    if map_file is not None:
        out += [EstimationJob(c, "poly-map", n_part, model_file=str(map_file)) for c in cases]
    return out


def reproduce_ch4(out_dir: str | Path, quick: bool = False, workers: int | None = None,
                  particles: int | None = None) -> Reproduction:
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cases = list(QUICK_CASES) if quick else case_names()
    n_part = particles or (QUICK_PARTICLES if quick else PF_PARTICLES)
    map_file = baseline_map(out)
    results = {(r.job.case, r.job.estimator): r
               for r in run_grid(jobs(quick, particles, map_file), workers, "Ch. 4 runs")}
    def describe(case):
        proto, group, level = _group(case)
        return {"protocol": proto, "stage": group, "level": level, "fan_s": _duration(case)}

    table = case_table(results, study_value, describe)
    for col in ("rms_m", "max_m"):
        table[col.replace("_m", "_mm")] = table[col] * 1e3
    note = grid_note("ch4", quick, "δ_est - δ_true, in % of δ_max",
                     f"{n_part} particles for pf and pf-h")
    cols = ["case", "estimator", "rms_mm", "rms_pct", "max_mm", "max_pct", "seconds",
            "study_rms_pct", "study_max_pct", "error"]
    written, subset = write_case_tables(table, cols, out, note)

    subset(["PH-L-natural", "PC-L-natural"], (*ESTIMATORS, "ukf", *BASELINES), "table4_4",
           "Table 4.4: natural cooling (and the baselines)")
    subset([f"PH-L-{r}-medium" for r in ROMAN[:3]], ("ekf", "pf"), "table4_5",
           "Table 4.5: PH I-III, medium level, EKF and PF")
    subset([f"PH-L-{r}-{lv}" for lv in LEVELS for r in ROMAN[:3]], ("ekf-h", "pf-h"),
           "table4_6", "Table 4.6: PH I-III, EKF-h and PF-h")
    subset([f"PC-L-{r}-{lv}" for lv in LEVELS for r in ROMAN[:3]], ("ekf-h", "pf-h"),
           "table4_7", "Table 4.7: PC I-III, EKF-h and PF-h")

    ok = table[table.error.fillna("") == ""]
    groups = (ok.groupby(["protocol", "stage", "estimator"], sort=False)
              .agg(cases=("case", "nunique"), mean_rms_pct=("rms_pct", "mean"),
                   worst_rms_pct=("rms_pct", "max"), worst_max_pct=("max_pct", "max"))
              .reset_index())
    view = (groups.pivot_table(index=["protocol", "stage"], columns="estimator",
                               values="worst_rms_pct", sort=False).reset_index())
    view.columns = [str(c) if c in ("protocol", "stage") else f"worst RMS % {c}"
                    for c in view.columns]
    written += write_table(groups, out, "table_groups", "Worst RMS error per case group",
                           float_format="{:.2f}", note=note, view=view)

    truths = {}
    for case in cases:
        truths[case] = run_scenario(case_scenario(case)).frame
    for spec in figure_specs():
        target = plot_cases(spec, results, truths, out)
        if target is not None:
            written.append(target)

    summary: list[str] = []
    failures = table[table.error != ""]
    for r in failures.itertuples():
        summary.append(f"  FAILED {r.case} {r.estimator}: {r.error.split('|')[0]}")
    forced = table[table.stage != "natural"]
    for est in (*ESTIMATORS, "ukf", *BASELINES):
        nat = table[(table.stage == "natural") & (table.estimator == est)]
        frc = forced[forced.estimator == est]
        head = f"  {estimator_label(est):11s} natural RMS {nat.rms_pct.max():.2f} %"
        summary.append(f"{head} (worst); forced RMS mean {frc.rms_pct.mean():.2f} %, worst "
                       f"{frc.rms_pct.max():.2f} %" if len(frc) else head)
    return Reproduction('ch4', out, written, summary, {"all": table, "groups": groups},
                        time.perf_counter() - t_start)
