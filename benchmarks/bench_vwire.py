"""Speed of the V-wire actuator simulator: a 200 s experiment at a 10 ms step, one core.

Run:  python benchmarks/bench_vwire.py [--repeat 7]

The experiment is the forced-cooling case PH-L-V-high extended to 200 s (partial-heating
protocol, high fan for 3 s during a transformation): 20 000 coupled steps (heat balance,
kinematics, equilibrium and the material update together). Reported: best of ``--repeat``
runs of the compiled simulation alone, and of the whole run (truth plus the measurement
chain and the run table).
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from smasense.experiments import case_scenario, run_scenario, simulate_truth  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    sc = replace(case_scenario("PH-L-V-high"), duration_s=200.0, time_step_s=0.01)
    simulate_truth(sc)  # compile and warm up
    run_scenario(sc)
    best_truth = best_run = float("inf")
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        truth = simulate_truth(sc)
        best_truth = min(best_truth, time.perf_counter() - t0)
        t0 = time.perf_counter()
        run_scenario(sc)
        best_run = min(best_run, time.perf_counter() - t0)
    steps = truth.time_s.size - 1
    print(f"200 s experiment, {steps} steps of 10 ms: simulation {best_truth * 1e3:.1f} ms "
          f"({steps / best_truth / 1e3:.0f} k steps/s, {200.0 / best_truth:.0f}x real time); "
          f"with measurement chain and run table {best_run * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
