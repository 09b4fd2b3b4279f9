"""How much of an estimator's error on population wires is one scale per run (D54).

    python tools/stroke_scale.py NET.pt [--population-seed 0] [--wires 20]
        [--workers 2] [--per-wire]
    python tools/stroke_scale.py --filter pf [--system v-wire] [--particles 1000] ...

Runs the trained network (or the filter ``--filter``, on the nominal preset, seed 1, as
``tools/compare_estimators.py`` does) on the robustness grid's runs of its system (wires
W01-W<wires> at the population seed, the grid's cases) and prints its RMS in % of δ_max
(θ_span) as it is, then after the one factor on its excursion from the run's first sample
that fits each run best (least squares against the truth): what a perfect scale per run
would leave.
Then how much that best factor varies across wires (the standard deviation of the wires'
means) and within a wire over its cases (the mean of the wires' standard deviations): a
factor that is the wire's, and not the run's, is what one reading of the stroke can give
(``smasense calibrate-lstm``). Last, the rank correlation of the wires' factors with
their drawn H over the nominal preset's (the run's ``truth.wire_values``), the stroke's
scale R hardly shows (docs/robustness.md, item 1). ``--per-wire`` also prints each wire's
mean factor and H.

Never an estimator: it reads the truth columns, which no estimator may.
"""

from __future__ import annotations

import argparse
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from smasense.errors import SmasenseError
from smasense.experiments import case_scenario, run_scenario
from smasense.experiments.populations import MAX_WIRES
from smasense.reproduce.robustness import CASES, wire_name
from smasense.systems import system_spec


def truth(args):
    name, seed = args
    return name, run_scenario(case_scenario(name, population_seed=seed))


def filtered(args):
    """(name, the run, the filter's estimate of the coordinate) of one grid run."""
    name, seed, filter_name, particles = args
    from smasense.estimators import FilterModel, make_estimator

    run = run_scenario(case_scenario(name, population_seed=seed))
    options = {"particles": particles, "seed": 1, "threads": 1} if "pf" in filter_name else {}
    est = make_estimator(filter_name, FilterModel.from_rig(run.rig), **options).run(run)
    return name, run, est.frame[system_spec(run.system).coordinate.column].to_numpy(float)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("network", metavar="NET.pt", nargs="?")
    ap.add_argument("--filter", help="a filter instead of a network: pf, pf-h, ekf, ...")
    ap.add_argument("--system", default="v-wire", help="the filter's system (a network's is "
                    "its own)")
    ap.add_argument("--particles", type=int, default=1000)
    ap.add_argument("--population-seed", type=int, default=0)
    ap.add_argument("--wires", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--per-wire", action="store_true")
    args = ap.parse_args()
    if (args.network is None) == (args.filter is None):
        ap.error("give one of: a network file, --filter NAME")
    if not 1 <= args.wires <= MAX_WIRES:
        ap.error(f"--wires: must lie in 1..{MAX_WIRES}, got {args.wires}")
    if args.population_seed < 0 or args.workers < 1:
        ap.error("--population-seed must be at least 0 and --workers at least 1")
    if args.filter is not None:
        from smasense.estimators import ESTIMATORS

        if args.filter not in ESTIMATORS:
            ap.error(f"--filter: unknown estimator {args.filter!r}")
        try:
            system = system_spec(args.system, "--system").name
        except SmasenseError as exc:
            ap.error(str(exc))
        names = [f"{wire_name(w)}/{c}" for w in range(1, args.wires + 1)
                 for c in CASES[system]]
        with ProcessPoolExecutor(args.workers,
                                 mp_context=multiprocessing.get_context("fork")) as pool:
            done = list(pool.map(filtered, [(n, args.population_seed, args.filter,
                                             args.particles) for n in names]))
        runs = {n: r for n, r, _ in done}
        estimates = {n: e for n, _, e in done}
    else:
        from smasense.estimators.lstm import LSTMEstimator, LSTMModel

        try:
            network = LSTMModel.load(args.network)
        except SmasenseError as exc:
            ap.error(str(exc))
        system = network.system
        names = [f"{wire_name(w)}/{c}" for w in range(1, args.wires + 1)
                 for c in CASES[system]]
        # torch is loaded here: the workers that simulate start afresh rather than fork it
        with ProcessPoolExecutor(args.workers,
                                 mp_context=multiprocessing.get_context("spawn")) as pool:
            runs = dict(pool.map(truth, [(n, args.population_seed) for n in names]))
        estimates = {n: LSTMEstimator(network).run(runs[n]).frame[
            system_spec(system).coordinate.column].to_numpy(float) for n in names}
    coord = system_spec(system).coordinate
    cases = CASES[system]
    from smasense.parameters import load_preset

    rms, best, factor = [], [], []
    first = runs[names[0]]
    nominal_h = float(load_preset(first.rig["preset"])["H"])
    h_ratio = [float(runs[names[k * len(cases)]].meta["truth"]["wire_values"].get(
        "H", nominal_h)) / nominal_h for k in range(args.wires)]
    for name in names:
        run = runs[name]
        est = estimates[name]
        true = run.frame[coord.truth_column].to_numpy(float)
        span = coord.span_of(true)
        move = est - est[0]
        a = float(move @ (true - est[0]) / (move @ move))
        rms.append(100 * np.sqrt(np.mean((est - true) ** 2)) / span)
        best.append(100 * np.sqrt(np.mean((est[0] + a * move - true) ** 2)) / span)
        factor.append(a)
    for label, x in (("as estimated", rms), ("the best factor per run", best)):
        x = np.asarray(x)
        print(f"{label:24s} RMS mean {x.mean():5.2f} %, median {np.median(x):5.2f} %, "
              f"worst {x.max():5.2f} % ({len(x)} runs)")
    by_wire = np.asarray(factor).reshape(args.wires, len(cases))
    print(f"best factor: mean {by_wire.mean():.3f}; across wires (std of their means) "
          f"{by_wire.mean(axis=1).std():.3f}, within a wire (mean of their stds) "
          f"{by_wire.std(axis=1).mean():.3f}")
    if args.wires > 2:
        from scipy.stats import spearmanr

        rho, p = spearmanr(by_wire.mean(axis=1), h_ratio)
        print(f"rank correlation of the wires' factors with their H over the nominal's: "
              f"{rho:.2f} (p = {p:.2g}, {args.wires} wires)")
    if args.per_wire:
        for w, (row, h) in enumerate(zip(by_wire, h_ratio, strict=True), start=1):
            print(f"  {wire_name(w)} {row.mean():.3f} (within {row.std():.3f}), H x {h:.3f}")


if __name__ == "__main__":
    main()
