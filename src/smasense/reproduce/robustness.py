"""Self-sensing wires smasense was not built from: every estimator on a population of wires
drawn from tolerance bands (docs/populations.md, docs/robustness.md).

The filters keep the nominal preset; the truth of each run is wire ``Wnn`` of the
population (``tolerance`` for the V-wire, ``tolerance-manipulator`` for the manipulator),
drawn with seed 0. The empirical map is fitted on each wire's own calibration run
(``Wnn/CAL-L``, with the laser), as a user would; PF-h and the EKF also run with each
wire's own presets (VARIANTS: fitted with the laser, on R alone, on R and a stroke reading).
The table gives, per estimator, the mean and worst RMS (% of δ_max, or of θ_span) and how
often its ±2σ band holds the truth.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import SmasenseError
from ..estimators import estimator_color, estimator_label
from ..experiments import case_scenario, run_scenario
from ..plotting import plt, save_figure
from .common import Reproduction, write_table
from .grid import PF_PARTICLES, EstimationJob, run_grid

POPULATION_SEED = 0
WIRES = 20
CASES = {
    "v-wire": ("PH-L-natural", "PC-L-natural", "PH-L-V-medium", "PC-L-II-high",
               "PC-L-VIII-low", "PH-L-III-high"),
    "manipulator": ("PH-NL-natural", "PC-NL-natural", "PH-NL-II-medium", "PC-NL-V-high"),
}
ESTIMATORS = {
    "v-wire": ("ekf", "ukf", "pf", "ekf-h", "pf-h", "pf-h-wire", "ukf-h", "brinson-ekf",
               "poly-map", "open-loop"),
    "manipulator": ("ekf", "ukf", "pf", "ekf-h", "pf-h", "pf-h-wire", "ukf-h", "poly-map",
                    "open-loop"),
}
QUICK = {"wires": 2, "cases": {"v-wire": ("PH-L-natural", "PC-L-II-high")}, "particles": 200}
# the estimators that also run with each wire's own calibrated preset (issue 14, D29)
CALIBRATED = ("pf-h", "ekf")
# how each wire's own preset is fitted on its PH-natural run: the file prefix, the table's
# label, and what the fit sees -- the laser (encoder, D29); the resistance alone (D37); the
# resistance and one calliper (protractor) reading of the full stroke (D38)
VARIANTS = {
    "calibrated": ("(calibrated)", {"sensor": True}),
    "self-calibrated": ("(self-calibrated)", {"sensor": False}),
    "stroke-calibrated": ("(self-calibrated + stroke)", {"sensor": False, "stroke": True}),
}
# the virtual calliper: the true full stroke read with 1 % noise (STROKE_READING_SD), one
# draw per wire from this seed
READING_SEED = 38
# a network scaled by the wire's stroke reading (D54): its file's stem ends so
STROKE_SUFFIX = "+stroke"
TAGS = {"v-wire": "L", "manipulator": "NL"}


# the population networks `reproduce all` trains and judges beside the filters (D53): as
# `smasense train-lstm --population-wires 96` does; quick, a tiny one on two wires
POPULATION_WIRES = 96
QUICK_POPULATION_WIRES = 2


def population_network_file(out_dir: str | Path, system: str) -> Path:
    """Where `reproduce all` keeps a system's population network: ``lstm_population_L.pt``."""
    return Path(out_dir) / f"lstm_population_{TAGS[system]}.pt"


def train_population_network(system: str, quick: bool = False, seed: int = 0,
                             threads: int | None = 1) -> bytes:
    """The network `smasense train-lstm --system SYSTEM --population-wires 96` trains (D53),
    as a model file's bytes (a task of `reproduce all`, held to ``threads`` as Ch. 6's
    trainings are); ``quick``: a tiny one on Ch. 6's quick runs and two wires, for CI."""
    from dataclasses import replace

    from ..estimators.lstm import (
        POPULATION_TRAINING,
        population_training_cases,
        require_torch,
        simulate_cases,
        train_lstm,
        training_cases,
    )

    if threads:
        require_torch().set_num_threads(threads)
    if quick:
        from .ch6 import QUICK_CONFIG, run_names

        names = run_names(system, True)[0] + population_training_cases(
            system, QUICK_POPULATION_WIRES)
        config = replace(QUICK_CONFIG, context="runs", seed=seed)
    else:
        names = training_cases(system) + population_training_cases(system, POPULATION_WIRES)
        config = replace(POPULATION_TRAINING, seed=seed)
    model, _ = train_lstm(simulate_cases(names, progress=False), system, config,
                          progress=False)
    return model.to_bytes()


def shown(name: str) -> str:
    """A table name as people read it: ``PF-h``, ``LSTM (lstm_population_L)``."""
    base, _, rest = name.partition(" ")
    return estimator_label(base) + (f" {rest}" if rest else "")


def wire_name(wire: int) -> str:
    return f"W{wire:02d}"


def wire_map(out_dir: Path, system: str, wire: int) -> Path:
    """The cubic map of ``smasense calibrate-map`` fitted on the wire's own calibration
    run, with its laser (a user's one run with the sensor)."""
    from ..estimators.polymap import fit_map

    name = f"{wire_name(wire)}/CAL-{TAGS[system]}"
    pmap, _ = fit_map(run_scenario(case_scenario(name)), source=name)
    return pmap.save(Path(out_dir) / "maps" / f"poly-map_{TAGS[system]}_{wire_name(wire)}.toml")


def stroke_reading(run, wire: int) -> float:
    """The virtual calliper (protractor) on a run: its true full stroke, zeroed as the fit
    zeroes, with the reading's 1 % noise (one seeded draw per wire)."""
    from ..calibration.actuator import STROKE_READING_SD, predicted_stroke, zero_window
    from ..systems import system_spec

    system = system_spec(run.rig["system"]).name
    f = run.frame
    x = f[system_spec(system).coordinate.truth_column].to_numpy(float)
    t = f.time_s.to_numpy(float)
    x = x - x[zero_window(t)].mean()
    z = np.random.default_rng([READING_SEED, wire]).standard_normal()
    return predicted_stroke(system, x) * (1.0 + STROKE_READING_SD * z)


def wire_networks(out_dir: Path, lstm_models: tuple, quick: bool = False,
                  wires: int | None = None, systems: tuple[str, ...] = ()) -> dict:
    """Each trained network scaled for each wire by one calliper (protractor) reading of
    its own natural partial-heating run (D54; the reading the stroke-calibrated presets
    get, D38): ({(system, wire): [network files]}, written under ``networks/``; and why
    each refused scaling was refused, keyed (system, wire, the network's row))."""
    from ..estimators.lstm import LSTMModel, with_stroke_reading

    networks = [LSTMModel.load(path) for path in lstm_models]
    out, refused = {}, {}
    for system, (n, _, _) in plan(quick, wires, systems).items():
        own = [(Path(path), net) for path, net in zip(lstm_models, networks, strict=True)
               if net.system == system]
        for wire in range(1, n + 1) if own else ():
            name = f"{wire_name(wire)}/PH-{TAGS[system]}-natural"
            run = run_scenario(case_scenario(name))
            reading = stroke_reading(run, wire)
            target = Path(out_dir) / "networks" / wire_name(wire)
            target.mkdir(parents=True, exist_ok=True)
            for path, net in own:
                file = target / f"{path.stem}{STROKE_SUFFIX}.pt"
                try:
                    scaled = with_stroke_reading(net, run, reading, name)
                except SmasenseError as exc:  # a reading it cannot be scaled to: listed
                    refused[(system, wire, network_label(file))] = str(exc)  # as fits are
                    continue
                out.setdefault((system, wire), []).append(str(scaled.save(file)))
    return out, refused


def wire_preset(out_dir: Path, system: str, wire: int, quick: bool = False,
                variant: str = "calibrated") -> Path:
    """The preset of ``smasense calibrate`` fitted on the wire's own natural partial-heating
    run, as ``variant`` (VARIANTS) says: with its laser (encoder), the user's one run with
    the sensor; on the same run's resistance alone (``--no-sensor``, D37); or on R and a
    reading of the run's full stroke (``--no-sensor --stroke``, D38). ``quick``: the base's
    model form kept (one search instead of two)."""
    from ..calibration import calibrate_actuator, load_run
    from ..calibration.presetfile import write_preset
    from ..parameters import load_preset

    name = f"{wire_name(wire)}/PH-{TAGS[system]}-natural"
    run = run_scenario(case_scenario(name))
    base_name = run.rig["preset"]
    kwargs = {"switches": ()} if quick else {}
    sees = VARIANTS[variant][1]
    reading = stroke_reading(run, wire) if sees.get("stroke") else None
    result = calibrate_actuator([load_run(run, source=name, use_sensor=sees["sensor"],
                                          stroke=reading)],
                                load_preset(base_name), **kwargs)
    target = (Path(out_dir) / "presets"
              / f"{variant}_{TAGS[system]}_{wire_name(wire)}.toml")
    target.parent.mkdir(parents=True, exist_ok=True)
    flag = ("" if sees["sensor"] else " --no-sensor") + (
        f" --stroke {reading:.6g}" if reading is not None else "")
    return write_preset(result, base_name, target,
                        f"smasense calibrate {name}{flag} (in reproduce robustness)")


def _calibrate_one(args) -> tuple:
    """((system, wire, variant), the preset file or None, why the fit refused or "")."""
    out_dir, system, wire, quick, variant = args
    try:
        return (system, wire, variant), wire_preset(out_dir, system, wire, quick, variant), ""
    except SmasenseError as exc:  # what `smasense calibrate` would refuse (a reading H
        return (system, wire, variant), None, str(exc)  # cannot explain): reported, not fatal


def all_presets(out_dir: Path, quick: bool = False, workers: int | None = None,
                wires: int | None = None, variants: tuple[str, ...] = tuple(VARIANTS),
                systems: tuple[str, ...] = ()) -> tuple[dict, dict]:
    """Every wire's own presets, one per variant, fitted in parallel (one process per fit):
    (the preset files, and why each refused fit was refused), both keyed (system, wire,
    variant)."""
    from .grid import map_in_processes

    tasks = [(out_dir, system, wire, quick, variant)
             for system, (n, _, _) in plan(quick, wires, systems).items()
             for wire in range(1, n + 1) for variant in variants]
    done = map_in_processes(_calibrate_one, tasks, workers, "calibrating wires")
    return ({key: path for key, path, _ in done if path is not None},
            {key: why for key, path, why in done if path is None})


def plan(quick: bool = False, wires: int | None = None, systems: tuple[str, ...] = ()
         ) -> dict:
    """(system -> (wires, cases, estimators)) of the full or the quick grid; ``wires``: the
    first that many wires instead of the grid's; ``systems``: these systems alone."""
    if quick:
        grid = {s: (wires or QUICK["wires"], cases, ESTIMATORS[s])
                for s, cases in QUICK["cases"].items()}
    else:
        grid = {s: (wires or WIRES, CASES[s], ESTIMATORS[s]) for s in CASES}
    return {s: v for s, v in grid.items() if not systems or s in systems}


def variant_label(variant: str) -> str:
    """A refused fit's row: a preset variant's label, or a scaled network's own row."""
    return VARIANTS[variant][0] if variant in VARIANTS else variant


def network_label(model_file: str | Path) -> str:
    """A network's name in the table, by its file: ``lstm (lstm_population_L)``, and
    ``lstm (lstm_population_L + stroke reading)`` scaled for the wire (D54)."""
    stem = Path(model_file).stem
    if stem.endswith(STROKE_SUFFIX):
        return f"lstm ({stem.removesuffix(STROKE_SUFFIX)} + stroke reading)"
    return f"lstm ({stem})"


def label(job: EstimationJob) -> str:
    """The table's name of a job's estimator: an LSTM by its network's file, a filter with
    the wire's calibrated preset as such."""
    if job.estimator == "lstm" and job.model_file:
        return network_label(job.model_file)
    if job.preset:
        return f"{job.estimator} {VARIANTS[Path(job.preset).stem.split('_')[0]][0]}"
    return job.estimator


def jobs(quick: bool = False, particles: int | None = None,
         maps: dict | None = None, lstm_models: tuple = (),
         only: tuple[str, ...] = (), presets: dict | None = None,
         wires: int | None = None, systems: tuple[str, ...] = (),
         wire_nets: dict | None = None) -> list[EstimationJob]:
    """Every (wire, case, estimator); the maps' jobs only with their files (:func:`wire_map`,
    by (system, wire)); each trained network of ``lstm_models`` on its system's runs, and
    scaled for the wire by its stroke reading (``wire_nets``, :func:`wire_networks`); the
    ``CALIBRATED`` filters again with each wire's own presets (``presets``, by (system,
    wire, variant), VARIANTS)."""
    n_part = particles or (QUICK["particles"] if quick else PF_PARTICLES)
    networks = {}
    if lstm_models:
        from ..estimators.lstm import LSTMModel

        for path in lstm_models:
            networks.setdefault(LSTMModel.load(path).system, []).append(str(path))
    out = []
    for system, (n, cases, estimators) in plan(quick, wires, systems).items():
        for wire in range(1, n + 1):
            for case in cases:
                for est in estimators:
                    if only and est not in only:
                        continue
                    if est == "poly-map":
                        if maps is None:
                            continue
                        out.append(EstimationJob(f"{wire_name(wire)}/{case}", est, n_part,
                                                 model_file=str(maps[(system, wire)])))
                    else:
                        out.append(EstimationJob(f"{wire_name(wire)}/{case}", est, n_part))
                if presets is not None:
                    out += [EstimationJob(f"{wire_name(wire)}/{case}", est, n_part,
                                          preset=str(path))
                            for (s, w, _), path in presets.items() if (s, w) == (system, wire)
                            for est in CALIBRATED if not only or est in only]
                for path in (*networks.get(system, ()),
                             *(wire_nets or {}).get((system, wire), ())):
                    out.append(EstimationJob(f"{wire_name(wire)}/{case}", "lstm", n_part,
                                             model_file=path))
    return out


def all_maps(out_dir: Path, quick: bool = False, wires: int | None = None,
             systems: tuple[str, ...] = ()) -> dict:
    return {(system, wire): wire_map(out_dir, system, wire)
            for system, (n, _, _) in plan(quick, wires, systems).items()
            for wire in range(1, n + 1)}


def summarise(table: pd.DataFrame) -> pd.DataFrame:
    ok = table[table.error.fillna("") == ""]
    return (ok.groupby(["system", "estimator"], sort=False)
            .agg(runs=("case", "count"), mean_rms_pct=("rms_pct", "mean"),
                 worst_rms_pct=("rms_pct", "max"), worst_max_pct=("max_pct", "max"),
                 coverage_mean_pct=("coverage_pct", "mean"),
                 coverage_worst_pct=("coverage_pct", "min"))
            .reset_index())


def plot_worst(table: pd.DataFrame, results: dict, out: Path) -> list[Path]:
    """For each (system, estimator): the run where it is worst, truth against the estimate
    and its ±2σ band."""
    written = []
    ok = table[table.error.fillna("") == ""]
    for system, rows in ok.groupby("system", sort=False):
        worst = rows.loc[rows.groupby("estimator", sort=False).rms_pct.idxmax()]
        fig, axes = plt.subplots(len(worst), 1, figsize=(10, 2.4 * len(worst)), squeeze=False,
                                 layout="constrained")
        for ax, row in zip(axes[:, 0], worst.itertuples(), strict=True):
            run = run_scenario(case_scenario(row.case)).frame
            r = results[(row.case, row.estimator)]
            col = "delta_m" if "true_delta_m" in run else "theta_rad"
            scale, unit = (1e3, "mm") if col == "delta_m" else (180 / np.pi, "deg")
            t = run.time_s.to_numpy()
            ax.plot(t, run[f"true_{col}"] * scale, "k-", lw=1.3, label="true")
            e = r.frame
            color = estimator_color(row.estimator.split(" ")[0])
            ax.plot(e.time_s, e[col] * scale, color=color, lw=1.0,
                    label=f"{shown(row.estimator)} (RMS {row.rms_pct:.2f} %)")
            if f"{col}_std" in e:
                lo = (e[col] - 2 * e[f"{col}_std"]) * scale
                hi = (e[col] + 2 * e[f"{col}_std"]) * scale
                ax.fill_between(e.time_s, lo, hi, color=color, alpha=0.2, lw=0,
                                label=f"±2σ (holds the truth {row.coverage_pct:.0f} %)")
            ax.set_title(f"{row.case}: worst run of {shown(row.estimator)}",
                         fontsize=9)
            ax.set_ylabel(unit)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="upper right")
        axes[-1, 0].set_xlabel("time [s]")
        fig.suptitle(f"Worst population run of each estimator ({system})", fontsize=10)
        target = out / f"worst_{TAGS[system]}.png"
        save_figure(fig, target)
        written.append(target)
    return written


def reproduce_robustness(out_dir: str | Path, quick: bool = False, workers: int | None = None,
                         particles: int | None = None, lstm_models: tuple = (),
                         only: tuple[str, ...] = (), wires: int | None = None,
                         systems: tuple[str, ...] = (), fits: bool = True) -> Reproduction:
    """The table and figures; ``lstm_models``: trained networks to judge beside the filters
    (``smasense train-lstm``, with or without ``--population-wires``); ``only``: these
    estimators of the grid alone (the networks are always judged); ``wires``: the first
    that many wires of the population; ``systems``: these systems alone; ``fits=False``: no
    filter with a wire's own fitted preset and no network scaled by the wire's stroke
    reading (the nominal rows alone)."""
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n_part = particles or (QUICK["particles"] if quick else PF_PARTICLES)
    maps = all_maps(out, quick, wires, systems) if not only or "poly-map" in only else None
    presets, refused = (all_presets(out, quick, workers, wires, systems=systems)
                        if fits and (not only or set(only) & set(CALIBRATED)) else (None, {}))
    wire_nets, refused_nets = (wire_networks(out, lstm_models, quick, wires, systems)
                               if fits and lstm_models else (None, {}))
    refused = {**refused, **refused_nets}
    results = {(r.job.case, label(r.job)): r
               for r in run_grid(jobs(quick, particles, maps, lstm_models, only, presets,
                                      wires, systems, wire_nets), workers,
                                 "population runs")}
    rows = []
    for (case, name), r in results.items():
        system = "manipulator" if "-NL-" in case else "v-wire"
        row = {"system": system, **r.row(), "estimator": name}
        cov = (r.metrics or {}).get("coverage_2sigma")
        row["coverage_pct"] = np.nan if cov is None else 100 * cov
        rows.append(row)
    table = pd.DataFrame(rows)
    cmd = ("`smasense reproduce robustness --out DIR" + (" --quick" if quick else "")
           + (f" --wires {wires}" if wires else "")
           + (f" --estimators {','.join(only)}" if only else "")
           + (f" --systems {','.join(systems)}" if systems else "")
           + "".join(f" --lstm {Path(path).name}" for path in lstm_models)
           + ("" if fits else " --no-fits") + "`")
    note = (f"Truth: wires of the populations `tolerance` / `tolerance-manipulator` (seed "
            f"{POPULATION_SEED}, docs/populations.md); the filters have the nominal preset "
            "unless their name says otherwise (below). RMS: true root mean square in % of "
            "δ_max (θ_span); coverage: share of samples whose truth lies inside the "
            "estimate's ±2σ band (– : no band). poly-map is fitted "
            "on each wire's own calibration run; '(calibrated)': the filter carries the preset "
            "smasense calibrate fitted on the wire's own PH-natural run with its laser "
            "(encoder); '(self-calibrated)': fitted on the same run's resistance alone "
            "(--no-sensor); '(self-calibrated + stroke)': and one calliper reading of that "
            "run's full stroke (--stroke, 1 % noise); a network '+ stroke reading': its "
            "output scaled by the same reading (smasense calibrate-lstm, D54). Command: "
            f"{cmd} ({n_part} particles).")
    cols = ["system", "case", "estimator", "rms_pct", "max_pct", "coverage_pct", "seconds",
            "error"]
    ok = table[table.error.fillna("") == ""]
    # the CSVs hold every value (D20): an estimator without a band (a network saved before
    # D55) has no coverage, so coverage has its own files; the Markdown shows "–" there
    banded = ok[ok.coverage_pct.notna()]
    written = write_table(ok[cols[:-3] + ["seconds"]], out, "table_all",
                          "Every population run", note=note, view=ok[cols[:-1]])
    written += write_table(banded[["system", "case", "estimator", "coverage_pct"]], out,
                           "coverage_all", "±2σ coverage of every run with a band", note=note)
    failed = table[table.error.fillna("") != ""]
    if len(failed):
        written += write_table(failed[["case", "estimator"]].assign(
            failure=failed.error.str.split("|").str[0].str.strip()), out, "failed_tasks",
            "Tasks that failed")
    if refused:
        written += write_table(pd.DataFrame(
            [{"system": sys_, "wire": wire_name(w), "preset": variant_label(v), "reason": why}
             for (sys_, w, v), why in sorted(refused.items())]), out, "refused_fits",
            "Fits and scalings refused, and their runs left out of the table")
    groups = summarise(table)
    cov_cols = ["coverage_mean_pct", "coverage_worst_pct"]
    written += write_table(groups.drop(columns=cov_cols), out, "table_robustness",
                           "Estimators on wires they were not built from", "{:.2f}", note,
                           view=groups)
    written += write_table(groups[groups.coverage_mean_pct.notna()][
        ["system", "estimator", "runs", *cov_cols]], out, "coverage_robustness",
        "How often each ±2σ band holds the truth", "{:.1f}", note)
    written += plot_worst(table, results, out)
    summary = [f"  FAILED {r.case} {r.estimator}: {r.error.split('|')[0]}"
               for r in failed.itertuples()]
    summary += [f"  FIT REFUSED {wire_name(w)} {variant_label(v)} ({sys_}): {why}"
                for (sys_, w, v), why in sorted(refused.items())]
    for g in groups.itertuples():
        cov = ("no band" if np.isnan(g.coverage_mean_pct)
               else f"±2σ holds the truth {g.coverage_mean_pct:.0f} % (worst run "
                    f"{g.coverage_worst_pct:.0f} %)")
        summary.append(f"  {g.system:11s} {shown(g.estimator):11s} RMS mean "
                       f"{g.mean_rms_pct:5.2f} %, worst {g.worst_rms_pct:5.2f} % ({g.runs} runs); "
                       f"{cov}")
    return Reproduction("robustness", out, written, summary, {"all": table, "groups": groups},
                        time.perf_counter() - t_start)
