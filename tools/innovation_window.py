"""The Gaussian filters with and without the model error they learn from their innovations (D43).

    python tools/innovation_window.py --system manipulator            # the judged wires, 80 runs
    python tools/innovation_window.py --system v-wire --windows 0,3   # 120 runs
    python tools/innovation_window.py --system manipulator --seed 123 --wires 4   # development
    python tools/innovation_window.py --cases PH-NL-natural,NP-natural --estimators ekf,ukf

Every (wire, case) of the robustness grid (``smasense reproduce robustness``: W01-W20 of the
system's population, seed 0, its cases) is estimated by EKF, EKF-h and UKF-h with each
``--windows`` value of ``innovation_window_s`` (seconds; 0 is off, ``preset`` the preset's),
the nominal preset in the filter, seed 1, as the grid does. Printed: per estimator and window
the RMS error in % of δ_max (θ_span), mean, median and worst, and the ±2σ coverage, mean
(worst run). ``--cases``: these named cases (the study's wire, ``smasense cases``) instead of
the population's.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

from compare_estimators import print_summary  # (tools/ is the script's folder)
from smasense.estimators import FilterModel, errors_against_truth, make_estimator
from smasense.experiments import case_scenario, run_scenario
from smasense.reproduce.robustness import CASES, wire_name

ESTIMATORS = ("ekf", "ekf-h", "ukf-h")


def _window(text: str) -> float | None:
    return None if text == "preset" else float(text)


def one(task) -> list[tuple]:
    seed, name, estimators, windows = task
    run = run_scenario(case_scenario(name, population_seed=seed))
    model = FilterModel.from_rig(run.rig)
    out = []
    for est in estimators:
        for w in windows:
            f = make_estimator(est, model, seed=1, threads=1, innovation_window_s=_window(w))
            m = errors_against_truth(f.run(run), run)
            out.append((est, w, m["rms_pct"], m["coverage_2sigma"]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", choices=sorted(CASES), default="manipulator")
    ap.add_argument("--windows", default="0,preset",
                    help="comma-separated innovation windows [s], or 'preset'")
    ap.add_argument("--wires", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0, help="population seed (the grid's: 0)")
    ap.add_argument("--cases", default=None, help="comma-separated case names instead")
    ap.add_argument("--estimators", default=",".join(ESTIMATORS))
    ap.add_argument("--per-run", action="store_true", help="also print every run's errors")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    estimators = tuple(e.strip() for e in args.estimators.split(","))
    if not 1 <= args.wires <= 99:
        ap.error(f"--wires must lie in 1-99, got {args.wires}")
    windows = tuple(w.strip() for w in args.windows.split(","))
    for w in windows:
        if w != "preset" and not float(w) >= 0.0:
            ap.error(f"--windows: {w!r} is not a time >= 0 s or 'preset'")
    if args.cases:
        names = [c.strip() for c in args.cases.split(",")]
        for name in names:
            case_scenario(name)  # an unknown name is refused before any work
        what = ", ".join(names)
    else:
        names = [f"{wire_name(w)}/{c}" for w in range(1, args.wires + 1)
                 for c in CASES[args.system]]
        what = f"{args.system}, W01-W{args.wires:02d} of seed {args.seed}"
    tasks = [(args.seed, name, estimators, windows) for name in names]
    rows: dict[tuple, list] = {}
    with ProcessPoolExecutor(max(1, args.workers)) as pool:
        for (_, name, _, _), result in zip(tasks, pool.map(one, tasks), strict=True):
            for est, w, rms, cov in result:
                if args.per_run:
                    print(f"{name} {est} window {w}: RMS {rms:.2f} %, coverage {cov:.1%}")
                rows.setdefault((est, w), []).append((rms, cov))
    print(f"{what}: {len(tasks)} runs")
    print_summary(rows, ("estimator", "window"))


if __name__ == "__main__":
    main()
