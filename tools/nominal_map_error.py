"""What the nominal preset makes of the truth's own ξ and T: the error that a perfect reading
of the wire's state leaves (docs/robustness.md).

    python tools/nominal_map_error.py [--system v-wire|manipulator] [--population-seed 0]
        [--wires 20] [--workers 2] [--per-run]

A filter that reads R estimates the wire's state (T, σ, ξ) and reports the coordinate its
model puts with that state: for the nominal preset, the equilibrium of the nominal material
(its H, moduli, expansion) on the nominal rig (spring, geometry; the manipulator's dynamics)
at that ξ and T. Here that map is given the truth's own ξ and T, exactly, at every sample:
what a filter reading R could at best know of the wire's state. What is left is the error
of the map itself (a wire's H, its moduli, its spring and its D1 move δ at a given ξ). It
is no bound: a filter's error in ξ may cancel part of it on a given wire. Printed for the
robustness grid's runs (wires W01-W<wires> at the population seed, the grid's cases): the
RMS in % of δ_max (θ_span), mean, median and worst; ``--per-run`` also each run's.

Never an estimator: it reads the truth columns, which no estimator may.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from smasense import thermal
from smasense.estimators import FilterModel
from smasense.estimators.base import Estimator, rest_samples
from smasense.experiments import case_scenario, run_scenario
from smasense.experiments.populations import MAX_WIRES
from smasense.material import kernels as K
from smasense.reproduce.robustness import CASES, wire_name
from smasense.systems import coupled as W
from smasense.systems import system_spec


def _coordinate_at(p, q, xi, temp, x, xp, vp, ap, dt):
    """x with σ_material(ε(x), T, ξ) = σ_eq(x), ε^t = H ξ (the rule of ``reconstruct``
    with ξ given), from the guess x; and ε(x)."""
    d_t = temp - p[K.P_T0]
    s_x = p[K.P_S_A] + xi * p[K.P_DS]
    alpha = p[K.P_ALPHA_A] + xi * p[K.P_DALPHA]
    for _ in range(50):
        eps, deps, sig_eq, dsig_eq = W.kinematics(q, x, xp, vp, ap, dt)
        step = ((eps - alpha * d_t - p[K.P_H] * xi) / s_x - sig_eq) / (deps / s_x - dsig_eq)
        x -= step
        if abs(step) < 1e-15:
            break
    return x, W.kinematics(q, x, xp, vp, ap, dt)[0]


def nominal_coordinate(model: FilterModel, xi: np.ndarray, temp: np.ndarray,
                       resistance: np.ndarray | None = None) -> np.ndarray:
    """The coordinate of the nominal actuator at each sample's (ξ, T), stepped through time
    for the dynamic rig's Newmark history. With ``resistance``, ξ is not given but read
    from it at T, as the model's R(ξ, T, ε) (its resistivities, calibrated at rest, and its
    strain at the coordinate it puts there) says: ``xi`` is then unused."""
    p, q = model.p, model.q
    s0 = model.initial_state
    x, xp, vp, ap = s0[W.W_X], s0[W.W_X], 0.0, 0.0
    dt = model.dt
    dynamic = q[W.Q_KIND] == W.KIND_DYNAMIC
    geo = q[W.Q_LWIRE] / q[W.Q_AREA]
    out = np.empty(temp.size)
    for k in range(temp.size):
        if resistance is None:
            x = _coordinate_at(p, q, xi[k], temp[k], x, xp, vp, ap, dt)[0]
        else:
            eps = W.kinematics(q, x, xp, vp, ap, dt)[0]
            for _ in range(20):  # ξ from R at this ε, then ε at that ξ: R barely feels ε
                rho = resistance[k] / (geo * (1.0 + eps))
                rho_m, d_rho = thermal.resistivity(1.0, temp[k], q[W.Q_RA0], q[W.Q_RA1],
                                                    q[W.Q_RM0], q[W.Q_RM1], q[W.Q_AF],
                                                    q[W.Q_TA])[:2]
                x_i = min(1.0, max(0.0, 1.0 - (rho_m - rho) / d_rho))
                x_new, eps_new = _coordinate_at(p, q, x_i, temp[k], x, xp, vp, ap, dt)
                done = abs(eps_new - eps) < 1e-13
                x, eps = x_new, eps_new
                if done:
                    break
        out[k] = x
        if dynamic:
            vp, ap = W.newmark(x, xp, vp, ap, dt)[:2]
        xp = x
    return out


def one(task) -> tuple[str, float, float]:
    """(the run, the map of the truth's ξ and T, the map of ξ read from the truth's R at the
    truth's T): RMS in % of the coordinate's span."""
    name, seed = task
    run = run_scenario(case_scenario(name, population_seed=seed))
    f = run.frame
    n = rest_samples(f.time_s.to_numpy(float), f.v_total_V.to_numpy(float),
                     Estimator.calibration_max_s)
    # the filters' model: nominal, its resistivities scaled to the measured R at rest
    model = FilterModel.from_rig(run.rig).calibrated(f.r_sma_ohm.to_numpy(float)[:n])
    coord = system_spec(run.system).coordinate
    ref = f[coord.truth_column].to_numpy(float)
    temp = f["true_temperature_K"].to_numpy(float)
    span = coord.span_of(ref)
    x = nominal_coordinate(model, f["true_xi"].to_numpy(float), temp)
    x_r = nominal_coordinate(model, None, temp, f["true_r_sma_ohm"].to_numpy(float))
    return (name, 100.0 * float(np.sqrt(np.mean((x - ref) ** 2))) / span,
            100.0 * float(np.sqrt(np.mean((x_r - ref) ** 2))) / span)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", choices=sorted(CASES), default="v-wire")
    ap.add_argument("--population-seed", type=int, default=0)
    ap.add_argument("--wires", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--per-run", action="store_true")
    args = ap.parse_args()
    if not 1 <= args.wires <= MAX_WIRES:
        ap.error(f"--wires: must lie in 1..{MAX_WIRES}, got {args.wires}")
    names = [f"{wire_name(w)}/{case}" for w in range(1, args.wires + 1)
             for case in CASES[args.system]]
    tasks = [(n, args.population_seed) for n in names]
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        results = list(pool.map(one, tasks))
    rms = np.array([r[1:] for r in results])
    if args.per_run:
        for name, a, b in results:
            print(f"{name}: {a:.2f} {b:.2f}")
    print(f"{args.system}: {wire_name(1)}-{wire_name(args.wires)} of population seed "
          f"{args.population_seed}, {len(results)} runs; RMS % mean / median / worst")
    for j, what in enumerate(("the nominal preset's map of the truth's ξ and T",
                              "... of ξ read from the truth's R at the truth's T")):
        print(f"  {what}: {rms[:, j].mean():.2f} / {np.median(rms[:, j]):.2f} / "
              f"{rms[:, j].max():.2f}")

if __name__ == "__main__":
    main()
