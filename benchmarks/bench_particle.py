"""Speed of the particle filters on a forced-cooling case, on 1 and on all cores.

Run:  python benchmarks/bench_particle.py [--case PC-L-III-high] [--particles 20,200,1000,5000]
      [--threads 1,2] [--estimator pf-h] [--repeat 2] [--json] [--kernel-only]
      [[--kernel-only] --against REV [--pairs 10]] [--breakdown]

Reported for each N and thread count:
- the whole filter (online, one ``step`` per sample: propagation, weights, resampling, the
  estimate, the companion EKF of PF-h): seconds, particle-steps per second and the real-time
  factor at the run's sample rate (run duration / compute time);
- the compiled propagation kernel alone (material update, heat balance, equilibrium and
  likelihood of every particle) in particle-steps per second;
- the fixed cost per sample: the whole filter at N = 20 per sample, and the companion EKF
  alone per sample;
- linearity: the cost per particle-step relative to the largest N, and the cost of the
  first half of the run against the whole;
- the EKF, UKF, EKF-h and UKF-h on the same run: microseconds per step;
- memory in online mode: the Python memory the filter holds after a quarter of the run
  and after the whole run (tracemalloc); equal figures mean it does not grow with length.

``--breakdown``: where the whole filter's time goes, for each N and thread count: each
compiled call the filter makes (the propagation kernel, Bayes' rule, the estimate's moments,
the resampling's gather, the injection; on one core the first three and the companion EKF
are one call, D64), each draw of its generator, the companion EKF, and the rest (Python),
as shares of the run.

``--kernel-only --against REV``: the package of git revision REV (``git archive``), loaded
under another name in the same process with its own numba cache, and the two propagation
kernels timed pass by pass, alternately, ``--pairs`` times: on a machine whose speed varies
by half between minutes, the median ratio is the figure to trust (separate processes
differed by more than the change they were to measure, D51). ``--against REV`` alone does
the same for the whole filter, the two stepped in turns of 20 samples over the run.
"""

from __future__ import annotations

import argparse
import importlib
import io
import itertools
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
import tracemalloc
from pathlib import Path

import numba
import numpy as np

from smasense.estimators import FilterModel, make_estimator
from smasense.estimators import particle as PARTICLE
from smasense.experiments import RunData, case_scenario, run_scenario


def time_filter(est, run: RunData) -> float:
    t0 = time.perf_counter()
    for _ in est.filter(run):
        pass
    return time.perf_counter() - t0


class _TimedGenerator:
    """A ``numpy.random.Generator`` whose methods add their time to ``acc`` (the draws are
    the generator's own: the filter's results do not change)."""

    def __init__(self, rng, acc: dict):
        self._rng, self._acc = rng, acc

    def __getattr__(self, name):
        attr = getattr(self._rng, name)
        return _timed(attr, self._acc, f"draws: {name}") if callable(attr) else attr


def _timed(fn, acc: dict, label: str):
    def call(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            acc[label] = acc.get(label, 0.0) + time.perf_counter() - t0
    return call


def breakdown(est, run: RunData) -> tuple[float, dict]:
    """(seconds of the whole run, {part: seconds}) with each part timed call by call."""
    acc: dict = {}
    it = est.filter(run)
    next(it)  # the first sample builds the filter (its generator among it)
    est.rng = _TimedGenerator(est.rng, acc)
    est._propagate = _timed(est._propagate, acc, "propagation kernel")
    if est._companion is not None:
        est._companion.advance = _timed(est._companion.advance, acc, "companion EKF")
    names = {"weigh": "Bayes' rule", "weighted_moments": "estimate's moments",
             "gather_particles": "resampling's gather", "inject_particles": "injection",
             # on one core the four above the gather are one compiled call (D64)
             "filter_sample": "the one-core sample (companion EKF, propagation, Bayes' rule, "
                              "moments)"}
    saved = {name: getattr(PARTICLE, name) for name in names}
    try:
        for name, label in names.items():  # the filter finds them in its module at each call
            setattr(PARTICLE, name, _timed(saved[name], acc, label))
        t0 = time.perf_counter()
        for _ in it:
            pass
        total = time.perf_counter() - t0
    finally:
        for name, fn in saved.items():
            setattr(PARTICLE, name, fn)
    return total, acc


def kernel_pass(est, run: RunData, particle_module=None, steps: int = 200):
    """A function that runs the propagation kernel alone (serial, or parallel on the
    filter's threads) once over recorded inputs and returns its particle-steps per second:
    the inputs of the run's first ``steps`` transforming samples are recorded along the
    filter's own run (its cloud, its draws) -- nothing else in the timed loop.
    ``particle_module``: the filter's ``estimators.particle`` (another revision's, for
    ``--against``)."""
    pm = particle_module or PARTICLE
    f = run.without_truth().frame
    v, r = f.v_sma_V.to_numpy(), f.r_sma_ohm.to_numpy()
    est.reset()
    m = est.model
    n = est.n_particles
    kernel = pm.propagate_particles if est.threads == 1 else pm.propagate_particles_parallel
    start = int(np.argmax(v > 2.0))  # from the first heating: transforming steps included
    recorded = []
    for k in range(start, min(start + steps, len(v))):
        sample = est._sample.copy()
        sample[pm.SM_V_SMA], sample[pm.SM_R], sample[pm.SM_VAR_R] = v[k], r[k], 0.05
        recorded.append((est.states.copy(), est.pars.copy(), sample,
                         est.rng.standard_normal(est._noise.shape), est.rng.random((n, 2))))
        est.step(v[k], r[k])  # keep the cloud on the data
    out_states, out_pars, loglik = (np.empty_like(est.states), np.empty_like(est.pars),
                                    np.empty(n))

    def one_pass() -> float:
        numba.set_num_threads(est.threads)
        t0 = time.perf_counter()
        for states, pars, sample, noise, uniforms in recorded:
            kernel(m.p, m.q, states, pars, est._prior, sample, noise, uniforms, est.q_std,
                   out_states, out_pars, loglik)
        return n * len(recorded) / (time.perf_counter() - t0)

    return one_pass


def time_kernel(est, run: RunData, steps: int = 200, passes: int = 3) -> float:
    """Particle-steps per second of the propagation kernel alone, best of ``passes``
    passes over the recorded inputs of :func:`kernel_pass`."""
    one_pass = kernel_pass(est, run, steps=steps)
    return max(one_pass() for _ in range(passes))


def package_at(rev: str):
    """The ``smasense`` package of git revision ``rev``, imported as ``smasense_<rev>`` (its
    imports within the package are relative), with its numba cache apart from this tree's."""
    root = Path(__file__).resolve().parents[1]
    try:
        blob = subprocess.run(["git", "archive", rev, "src/smasense"], cwd=root,
                              capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        print(f"bench_particle: --against {rev}: git has no src/smasense at that revision",
              file=sys.stderr)
        sys.exit(2)
    name = "smasense_" + "".join(c if c.isalnum() else "_" for c in rev)
    base = Path(tempfile.mkdtemp(prefix="smasense-against-"))
    with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
        tar.extractall(base, filter="data")
    (base / "src" / "smasense").rename(base / name)
    here = os.environ.get("NUMBA_CACHE_DIR")  # this tree's folder (D51): the other's apart
    sys.path.insert(0, str(base))
    try:
        pkg = importlib.import_module(name)
        for sub in ("estimators", "estimators.particle", "experiments"):
            importlib.import_module(f"{name}.{sub}")
    finally:
        sys.path.remove(str(base))
        if here is not None:
            os.environ["NUMBA_CACHE_DIR"] = here
            numba.config.CACHE_DIR = here
    return pkg


def interleaved(est_a, run_a, est_b, run_b, chunk: int = 20) -> tuple[float, float]:
    """Particle-steps per second of two whole filters, each over its own run, stepped in
    turns of ``chunk`` samples: both see the same minutes of a machine whose speed drifts
    (whole runs one after the other, seconds apart, do not). The one that goes first
    alternates from turn to turn; each filter's first estimate (the initial state, before
    any propagation) is not counted, as in the whole runs of :func:`main`."""
    its = [iter(est_a.filter(run_a)), iter(est_b.filter(run_b))]
    seconds, samples = [0.0, 0.0], [-1, -1]
    live = [True, True]
    turn = 0
    while any(live):
        for k in ((0, 1) if turn % 2 == 0 else (1, 0)):
            if not live[k]:
                continue
            t0 = time.perf_counter()
            for _ in range(chunk):
                if next(its[k], None) is None:
                    live[k] = False
                    break
                samples[k] += 1
            seconds[k] += time.perf_counter() - t0
        turn += 1
    return (est_a.n_particles * samples[0] / seconds[0],
            est_b.n_particles * samples[1] / seconds[1])


def against(args, run: RunData, other) -> None:
    """This tree and ``other`` (:func:`package_at`), alternately, ``--pairs`` times for
    each N and thread count: the kernels pass by pass over this tree's recorded run
    (``--kernel-only``), or the whole filters in turns of a few samples
    (:func:`interleaved`), each package simulating the case itself (``--against`` alone).
    Seed 1."""
    ours = sys.modules[make_estimator.__module__.split(".")[0]]
    what = "passes" if args.kernel_only else "runs of the whole filter, in turns"
    for n in [int(x) for x in args.particles.split(",")]:
        for th in dict.fromkeys(int(x) for x in args.threads.split(",")):
            passes = []
            for pkg in (ours, other):
                own = pkg.experiments.run_scenario(pkg.experiments.case_scenario(args.case))
                m = pkg.estimators.FilterModel.from_rig(own.rig)
                est = pkg.estimators.make_estimator(args.estimator, m, particles=n, seed=1,
                                                    threads=th)
                if args.kernel_only:
                    passes.append(kernel_pass(est, run, pkg.estimators.particle))
                    passes[-1]()  # compile and warm up
                else:
                    for _ in itertools.islice(est.filter(own), 200):  # compile and warm up
                        pass
                    passes.append((est, own))
            here, there = [], []
            for _ in range(args.pairs):
                if args.kernel_only:
                    here.append(passes[0]())
                    there.append(passes[1]())
                else:
                    a, b = interleaved(*passes[0], *passes[1])
                    here.append(a)
                    there.append(b)
            ratio = np.median(np.array(here) / np.array(there))
            print(f"N = {n}, {th} thread(s): this tree {np.median(here) / 1e6:.3f}, "
                  f"{args.against} {np.median(there) / 1e6:.3f} M particle-steps/s (medians of "
                  f"{args.pairs} alternating {what}; median ratio {ratio:.3f})")


def companion_cost(model, run: RunData) -> float:
    """Seconds per sample of PF-h's companion EKF alone (its share of the fixed cost)."""
    from smasense.estimators.kalman import EKF

    # (PF-h's companion: no open loop beside it, D61)
    ekf = EKF(model, estimate_h=False, calibrate=False, open_loop_gap_weight=0.0)
    f = run.without_truth().frame
    v, r = f.v_sma_V.to_numpy(), f.r_sma_ohm.to_numpy()
    ekf.reset()
    t0 = time.perf_counter()
    for k in range(1, len(v)):
        ekf.update(v[k], r[k], 0.05)
    return (time.perf_counter() - t0) / (len(v) - 1)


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
    ap.add_argument("--estimator", default="pf-h", choices=["pf", "pf-h", "pf-h-wire"])
    ap.add_argument("--particles", default="20,200,1000,5000")
    ap.add_argument("--threads", default=f"1,{numba.config.NUMBA_NUM_THREADS}")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--json", action="store_true", help="one JSON object instead of text")
    ap.add_argument("--kernel-only", action="store_true",
                    help="only the propagation kernel's particle-steps/s (for A/B runs)")
    ap.add_argument("--against", metavar="REV", help="also time git revision REV's whole "
                    "filter (with --kernel-only: its kernel), alternately in this process, "
                    "and print the ratio")
    ap.add_argument("--pairs", type=int, default=10, help="alternating passes of --against")
    ap.add_argument("--breakdown", action="store_true",
                    help="only where the whole filter's time goes, part by part")
    args = ap.parse_args()
    if args.pairs < 1:
        ap.error("--pairs must be >= 1")
    if args.against and (args.breakdown or args.json):
        ap.error("--against prints its own ratios: not with --breakdown or --json")
    other = package_at(args.against) if args.against else None  # before any work
    counts = [int(x) for x in args.particles.split(",")]
    thread_counts = list(dict.fromkeys(int(x) for x in args.threads.split(",")))
    run = run_scenario(case_scenario(args.case))
    half = RunData(run.frame.iloc[: len(run.frame) // 2].reset_index(drop=True), run.meta)
    model = FilterModel.from_rig(run.rig)
    samples = len(run.frame) - 1
    duration = float(run.frame.time_s.iloc[-1] - run.frame.time_s.iloc[0])
    for th in thread_counts:  # compile and warm up both kernels
        make_estimator(args.estimator, model, particles=200, threads=th).run(half)
    if other is not None:
        against(args, run, other)
        return
    if args.breakdown:
        for n in counts:
            for th in thread_counts:
                est = make_estimator(args.estimator, model, particles=n, seed=1, threads=th)
                total, parts = breakdown(est, run)
                rest = total - sum(parts.values())
                shares = sorted(parts.items(), key=lambda kv: -kv[1]) + [("the rest", rest)]
                print(f"N = {n}, {est.threads} thread(s): {total:.2f} s; " + ", ".join(
                    f"{label} {100 * s / total:.1f} %" for label, s in shares))
        return
    if args.kernel_only:
        for n in counts:
            print(f"N = {n}: kernel " + ", ".join(
                f"{th} thread(s) {time_kernel(est, run) / 1e6:.3f} M particle-steps/s"
                for th in thread_counts
                for est in [make_estimator(args.estimator, model, particles=n, seed=1,
                                           threads=th)]))
        return
    rows = []
    for n in counts:
        for th in thread_counts:
            est = make_estimator(args.estimator, model, particles=n, seed=1, threads=th)
            best = min(time_filter(est, run) for _ in range(args.repeat))
            best_half = min(time_filter(est, half) for _ in range(args.repeat))
            rows.append({"particles": n, "threads": est.threads, "seconds": best,
                         "particle_steps_per_s": n * samples / best,
                         "real_time_factor": duration / best,
                         "us_per_sample": best / samples * 1e6,
                         "kernel_particle_steps_per_s": time_kernel(est, run),
                         "half_run_cost_ratio": best_half / best})
    companion_us = companion_cost(model, run) * 1e6
    for th in thread_counts:
        mine = [r for r in rows if r["threads"] == min(th, numba.config.NUMBA_NUM_THREADS)]
        for r in mine:
            r["cost_per_particle_vs_largest_N"] = (r["seconds"] / r["particles"]) / (
                mine[-1]["seconds"] / mine[-1]["particles"])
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
                          "companion_ekf_us_per_sample": companion_us,
                          "gaussian": gaussian}))
        return
    print(f"{args.estimator} on {args.case}: {samples} samples, {duration:.0f} s of data "
          f"at {samples / duration:.0f} Hz")
    print(f"{'N':>6} {'threads':>7} {'seconds':>8} {'particle-steps/s':>17} {'real time x':>12} "
          f"{'kernel steps/s':>15} {'cost/N rel.':>11} {'half/whole':>10}")
    for r in rows:
        print(f"{r['particles']:>6} {r['threads']:>7} {r['seconds']:>8.2f} "
              f"{r['particle_steps_per_s']:>17.3g} "
              f"{r['real_time_factor']:>12.1f} {r['kernel_particle_steps_per_s']:>15.3g} "
              f"{r['cost_per_particle_vs_largest_N']:>11.2f} {r['half_run_cost_ratio']:>10.2f}")
    print(f"online memory (N = {est.n_particles}): {mem['quarter_run_bytes'] / 1e3:.1f} kB "
          f"held after a quarter of the run, {mem['whole_run_bytes'] / 1e3:.1f} kB after all "
          f"of it (peak {mem['peak_bytes'] / 1e3:.1f} kB)")
    fixed = [r for r in rows if r["particles"] == min(counts) and r["threads"] == 1]
    if fixed:
        print(f"fixed cost per sample: {fixed[0]['us_per_sample']:.0f} us at N = "
              f"{fixed[0]['particles']} on one core, of which the companion EKF "
              f"{companion_us:.0f} us")
    print("Gaussian filters on the same run: " + ", ".join(
        f"{g['estimator']} {g['us_per_step']:.0f} us/step ({g['real_time_factor']:.0f}x real "
        "time)" for g in gaussian))


if __name__ == "__main__":
    main()
