"""Estimators side by side, with options, on the study's matrix or on population wires.

    python tools/compare_estimators.py --system v-wire --variant ekf --variant open-loop
    python tools/compare_estimators.py --system manipulator --variant open-loop --variant ekf
    python tools/compare_estimators.py --population-seed 123 --wires 4 \\
        --variant "study=pf:q_temperature=0.01,q_stress_transforming=1e5" --variant pf
    python tools/compare_estimators.py --population-seed 0 --first-wire 121 --wires 8 \
        --lstm net.pt        # a trained network on wires it neither trained on nor is judged on

Without ``--population-seed`` the runs are every case of the system's matrix (``smasense
cases --system S``: its PH, PC and NP cases, the study's wire), or those of ``--cases``;
with it, wires W01-W<wires> of the system's population at that seed on the robustness
grid's cases (``smasense reproduce robustness`` judges seed 0: choose settings on
another). A ``--variant`` is
``[LABEL=]ESTIMATOR[:key=value,...]``, the options those of ``make_estimator`` (numbers
only; PF-h's cooling prior as ``cooling.<field>``, e.g.
``cooling.proposal_on_rate_per_s=0.2``). Every estimate has seed 1 and one thread, as the
grids'. Printed: per variant the RMS error in % of δ_max (θ_span), mean, median and
worst, and the ±2σ coverage, mean (worst run); ``--per-run`` also every run's.
"""

from __future__ import annotations

import argparse
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import fields
from pathlib import Path

import numpy as np

from smasense.estimators import FilterModel, errors_against_truth, make_estimator
from smasense.estimators.particle import CoolingPrior
from smasense.experiments import case_scenario, run_scenario
from smasense.experiments.cases import case_names
from smasense.experiments.populations import MAX_WIRES
from smasense.reproduce.robustness import CASES, wire_name

# PF-h's cooling prior takes its scalar fields as ``cooling.<field>=value`` (the bounds stay)
COOLING_FIELDS = {f.name for f in fields(CoolingPrior) if f.type in ("float", float)}


def parse_variant(text: str) -> tuple[str, str, dict]:
    head, _, opts = text.partition(":")
    label, _, name = head.rpartition("=")
    options, cooling = {}, {}
    for item in filter(None, opts.split(",")):
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--variant {text!r}: option {item!r} is not key=value")
        key = key.strip()
        if key.startswith("cooling."):  # a field of PF-h's CoolingPrior
            field = key.removeprefix("cooling.")
            if field not in COOLING_FIELDS:
                raise ValueError(f"--variant {text!r}: {key!r} is no CoolingPrior field; "
                                 f"valid: {', '.join(sorted(COOLING_FIELDS))}")
            cooling[field] = float(value)
        else:
            options[key] = float(value)
    if cooling:
        options["cooling_prior"] = CoolingPrior(**cooling)
    return label or text, name.strip(), options


def one(task) -> tuple[str, list]:
    name, seed, variants, particles = task
    run = run_scenario(case_scenario(name, population_seed=seed) if seed is not None
                       else case_scenario(name))
    model = FilterModel.from_rig(run.rig)
    out = []
    for label, est, options in variants:
        if est == "lstm":  # a trained network (--lstm FILE)
            from smasense.estimators.lstm import LSTMEstimator, LSTMModel

            f = LSTMEstimator(LSTMModel.load(options["model_file"]), model)
        else:
            f = make_estimator(est, model, particles=particles, seed=1, threads=1, **options)
        m = errors_against_truth(f.run(run), run)
        out.append((label, m["rms_pct"], m["coverage_2sigma"]))
    return name, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", choices=sorted(CASES), default="v-wire")
    ap.add_argument("--variant", action="append", default=[],
                    help="[LABEL=]ESTIMATOR[:key=value,...] (repeatable)")
    ap.add_argument("--lstm", action="append", default=[], metavar="FILE",
                    help="a trained network (smasense train-lstm) beside the variants "
                         "(repeatable)")
    ap.add_argument("--population-seed", type=int, default=None)
    ap.add_argument("--wires", type=int, default=4)
    ap.add_argument("--first-wire", type=int, default=1,
                    help="the population's wires from this one (W<first>-W<first+wires-1>)")
    ap.add_argument("--particles", type=int, default=1000)
    ap.add_argument("--per-run", action="store_true")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cases", default=None,
                    help="comma-separated cases of the matrix (without --population-seed)")
    args = ap.parse_args()
    try:
        variants = [parse_variant(v) for v in args.variant]
    except ValueError as exc:
        ap.error(str(exc))
    if not variants and not args.lstm:
        ap.error("give at least one --variant or --lstm")
    for path in args.lstm:
        from smasense.errors import SmasenseError
        from smasense.estimators.lstm import LSTMModel

        try:
            LSTMModel.load(path, args.system)
        except (SmasenseError, OSError) as exc:
            ap.error(f"--lstm {path}: {exc}")
    lstm_variants = [(Path(p).stem, "lstm", {"model_file": p}) for p in args.lstm]
    if args.cases is not None and args.population_seed is not None:
        ap.error("--cases: only without --population-seed")
    if args.population_seed is None:
        names = case_names(args.system)
        if args.cases is not None:
            chosen = [c.strip() for c in args.cases.split(",") if c.strip()]
            unknown = [c for c in chosen if c not in names]
            if unknown or not chosen:
                ap.error(f"--cases: not cases of the {args.system} matrix: "
                         f"{', '.join(unknown) or '(none given)'}")
            names = chosen
        what = f"{args.system}: the {len(names)} cases of its matrix"
    else:
        last = args.first_wire + args.wires - 1
        if args.wires < 1 or args.first_wire < 1 or last > MAX_WIRES:
            ap.error(f"--first-wire and --wires must name wires within 1-{MAX_WIRES}, got "
                     f"{args.first_wire}-{last}")
        if args.population_seed < 0:
            ap.error(f"--population-seed must be >= 0, got {args.population_seed}")
        wires = range(args.first_wire, last + 1)
        names = [f"{wire_name(w)}/{c}" for w in wires for c in CASES[args.system]]
        what = (f"{args.system}: {wire_name(wires[0])}-{wire_name(wires[-1])} of population "
                f"seed {args.population_seed}, {len(names)} runs")
    # an unknown estimator or option is refused before the grid runs
    first = case_scenario(names[0], population_seed=args.population_seed) \
        if args.population_seed is not None else case_scenario(names[0])
    probe = FilterModel.from_rig(run_scenario(first).rig)
    for _, est, options in variants:
        try:
            make_estimator(est, probe, particles=args.particles, **options)
        except Exception as exc:  # noqa: BLE001 -- say what was wrong, in one line
            ap.error(f"--variant {est}: {exc}")
    tasks = [(n, args.population_seed, variants + lstm_variants, args.particles)
             for n in names]
    rows: dict[str, list] = {}
    # torch, loaded above to check the networks, does not survive a fork: its threads
    # deadlock the workers, which start afresh instead
    context = multiprocessing.get_context("spawn") if args.lstm else None
    with ProcessPoolExecutor(max(1, args.workers), mp_context=context) as pool:
        for name, out in pool.map(one, tasks):
            if args.per_run:
                print(name, "  ".join(f"{lab} {r:.2f} % ({c:.0%})" for lab, r, c in out),
                      flush=True)
            for lab, r, c in out:
                rows.setdefault(lab, []).append((r, c))
    print(what)
    print_summary({(lab,): values for lab, values in rows.items()}, ("variant",))


def print_summary(rows: dict[tuple, list], keys: tuple[str, ...]) -> None:
    """One markdown row per key: RMS mean, median, worst and the ±2σ coverage, mean (worst
    run), of its (rms_pct, coverage) pairs."""
    print("| " + " | ".join(keys) + " | RMS mean | median | worst | ±2σ coverage |")
    print("| --- " * (len(keys) + 4) + "|")
    for key, values in rows.items():
        a = np.array(values, float)
        band = ("no band" if np.isnan(a[:, 1]).all()  # (a network has none)
                else f"{100 * a[:, 1].mean():.1f} % ({100 * a[:, 1].min():.0f} %)")
        print("| " + " | ".join(str(k) for k in key)
              + f" | {a[:, 0].mean():.2f} | {np.median(a[:, 0]):.2f} | {a[:, 0].max():.2f} | "
              f"{band} |")


if __name__ == "__main__":
    main()
