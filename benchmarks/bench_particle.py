"""Speed of the particle filters on a forced-cooling case, one core.

Run:  python benchmarks/bench_particle.py [--case PC-L-III-high] [--particles 20,200,1000,5000]
      [--estimator pf-h] [--repeat 2] [--json]

Reported for each N:
- the whole filter (online, one ``step`` per sample: propagation, weights, resampling, the
  estimate, the companion EKF of PF-h): seconds, particle-steps per second and the real-time
  factor at the run's sample rate (run duration / compute time);
- the compiled propagation kernel alone (material update, heat balance, equilibrium and
  likelihood of every particle) in particle-steps per second;
- linearity: the cost per particle-step relative to the largest N, and the cost of the
  first half of the run against the whole;
- the EKF, UKF, EKF-h and UKF-h on the same run: microseconds per step;
- memory in online mode: the Python memory the filter holds after a quarter of the run
  and after the whole run (tracemalloc); equal figures mean it does not grow with length.
"""

from __future__ import annotations

import argparse
import json
import os
import time
import tracemalloc

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from smasense.estimators import FilterModel, make_estimator  # noqa: E402
from smasense.estimators.particle import propagate_particles  # noqa: E402
from smasense.experiments import RunData, case_scenario, run_scenario  # noqa: E402


def time_filter(est, run: RunData) -> float:
    t0 = time.perf_counter()
    for _ in est.filter(run):
        pass
    return time.perf_counter() - t0


def time_kernel(est, run: RunData, steps: int = 200) -> float:
    """Particle-steps per second of the propagation kernel alone, along the run's first
    ``steps`` transforming samples (the filter's own cloud, resampled as it goes)."""
    f = run.without_truth().frame
    v, r = f.v_sma_V.to_numpy(), f.r_sma_ohm.to_numpy()
    est.reset()
    m = est.model
    n = est.n_particles
    start = int(np.argmax(v > 2.0))  # from the first heating: transforming steps included
    spent = 0.0
    for k in range(start, min(start + steps, len(v))):
        noise = est.rng.standard_normal((n, 4))
        uniforms = est.rng.random((n, 2))
        t0 = time.perf_counter()
        propagate_particles(m.p, m.q, est.states, est.hs, est.regimes, est.kas,
                            est.estimates_h, est._prior, v[k], m.dt, noise, uniforms,
                            est.q_std, r[k], 0.05, est._out_states, est._out_hs,
                            est._out_regimes, est._loglik)
        spent += time.perf_counter() - t0
        est.step(v[k], r[k])  # keep the cloud on the data
    return n * (min(start + steps, len(v)) - start) / spent


def online_memory(est, run: RunData) -> dict:
    """Python memory held by the filter after a quarter of the run and after all of it, in
    a pure online loop (one ``step`` per sample, nothing kept by the caller)."""
    f = run.without_truth().frame
    v, r = f.v_sma_V.to_numpy(), f.r_sma_ohm.to_numpy()
    vt, vr = f.v_total_V.to_numpy(), f.v_r0_V.to_numpy()
    est.calibrate_resistance(r[:20])
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    held = {}
    quarter = len(v) // 4
    for k in range(1, len(v)):
        est.step(v[k], r[k], vt[k], vr[k])
        if k == quarter:
            held["quarter_run_bytes"] = tracemalloc.get_traced_memory()[0] - base
    held["whole_run_bytes"] = tracemalloc.get_traced_memory()[0] - base
    held["peak_bytes"] = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    return held


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="PC-L-III-high")
    ap.add_argument("--estimator", default="pf-h", choices=["pf", "pf-h"])
    ap.add_argument("--particles", default="20,200,1000,5000")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--json", action="store_true", help="one JSON object instead of text")
    args = ap.parse_args()
    counts = [int(x) for x in args.particles.split(",")]
    run = run_scenario(case_scenario(args.case))
    half = RunData(run.frame.iloc[: len(run.frame) // 2].reset_index(drop=True), run.meta)
    model = FilterModel.from_rig(run.rig)
    samples = len(run.frame) - 1
    duration = float(run.frame.time_s.iloc[-1] - run.frame.time_s.iloc[0])
    make_estimator(args.estimator, model, particles=20).run(half)  # compile and warm up
    rows = []
    for n in counts:
        est = make_estimator(args.estimator, model, particles=n, seed=1)
        best = min(time_filter(est, run) for _ in range(args.repeat))
        best_half = min(time_filter(est, half) for _ in range(args.repeat))
        rows.append({"particles": n, "seconds": best,
                     "particle_steps_per_s": n * samples / best,
                     "real_time_factor": duration / best,
                     "kernel_particle_steps_per_s": time_kernel(est, run),
                     "half_run_cost_ratio": best_half / best})
    per = [r["seconds"] / r["particles"] for r in rows]
    for r, c in zip(rows, per, strict=True):
        r["cost_per_particle_vs_largest_N"] = c / per[-1]
    est = make_estimator(args.estimator, model, particles=counts[min(2, len(counts) - 1)],
                         seed=1)
    mem = online_memory(est, run)
    gaussian = []
    for name in ("ekf", "ukf", "ekf-h", "ukf-h"):
        g = make_estimator(name, model)
        best = min(time_filter(g, run) for _ in range(args.repeat))
        gaussian.append({"estimator": name, "us_per_step": best / samples * 1e6,
                         "real_time_factor": duration / best})
    if args.json:
        print(json.dumps({"case": args.case, "estimator": args.estimator, "samples": samples,
                          "duration_s": duration, "rows": rows, "memory": mem,
                          "gaussian": gaussian}))
        return
    print(f"{args.estimator} on {args.case}: {samples} samples, {duration:.0f} s of data "
          f"at {samples / duration:.0f} Hz")
    print(f"{'N':>6} {'seconds':>8} {'particle-steps/s':>17} {'real time x':>12} "
          f"{'kernel steps/s':>15} {'cost/N rel.':>11} {'half/whole':>10}")
    for r in rows:
        print(f"{r['particles']:>6} {r['seconds']:>8.2f} {r['particle_steps_per_s']:>17.3g} "
              f"{r['real_time_factor']:>12.1f} {r['kernel_particle_steps_per_s']:>15.3g} "
              f"{r['cost_per_particle_vs_largest_N']:>11.2f} {r['half_run_cost_ratio']:>10.2f}")
    print(f"online memory (N = {est.n_particles}): {mem['quarter_run_bytes'] / 1e3:.1f} kB "
          f"held after a quarter of the run, {mem['whole_run_bytes'] / 1e3:.1f} kB after all "
          f"of it (peak {mem['peak_bytes'] / 1e3:.1f} kB)")
    print("Gaussian filters on the same run: " + ", ".join(
        f"{g['estimator']} {g['us_per_step']:.0f} us/step ({g['real_time_factor']:.0f}x real "
        "time)" for g in gaussian))


if __name__ == "__main__":
    main()
