"""What the resistance tells PF-h: the residual of its belief through a fan.

Run:  python tools/pf_residuals.py PC-L-IX-low [--seed 1] [--particles 1000] [--every 10]

Steps PF-h online over a case of the virtual matrix and prints, every ``--every`` samples
around the fan, the measured R_sma (a 10-sample mean) minus the weighted mean of the
particles' resistance, the true and estimated δ, T and h, the weight of the particles that
believe in a fan, and the ESS. A residual within the noise while the fan runs means that
the no-fan belief explains the measurement: the data cannot tell (docs/estimators.md).
The truth columns are read here only to print them beside the estimate.
"""

from __future__ import annotations

import argparse

import numpy as np

from smasense.estimators import FilterModel, make_estimator
from smasense.estimators.base import rest_samples
from smasense.estimators.model import measured_resistance
from smasense.experiments import case_scenario, run_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--particles", type=int, default=1000)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--margin", type=float, default=4.0, help="seconds shown around the fan")
    ap.add_argument("--start", type=float, default=0.0, help="without a fan: first time shown")
    ap.add_argument("--end", type=float, default=1e9, help="without a fan: last time shown")
    args = ap.parse_args()
    run = run_scenario(case_scenario(args.case))
    f = run.frame
    pf = make_estimator("pf-h", FilterModel.from_rig(run.rig), particles=args.particles,
                        seed=args.seed)
    seen = run.without_truth().frame
    v, r = seen.v_sma_V.to_numpy(), seen.r_sma_ohm.to_numpy()
    vt, vr = seen.v_total_V.to_numpy(), seen.v_r0_V.to_numpy()
    t = seen.time_s.to_numpy()
    pf.calibrate_resistance(r[:rest_samples(t, vt, pf.calibration_max_s)])
    angle = "true_theta_rad" in f
    truth = f.true_theta_rad.to_numpy() if angle else f.true_delta_m.to_numpy()
    scale, unit = (180.0 / np.pi, "deg") if angle else (1e3, "mm")
    fan = f.fan_level.to_numpy() > 0
    lo, hi = ((t[fan].min() - args.margin, t[fan].max() + args.margin) if fan.any()
              else (args.start, args.end))
    print(f"{args.case}: fan {t[fan].min():.2f}-{t[fan].max():.2f} s" if fan.any() else
          f"{args.case}: no fan")
    print(f" t [s]  resid [ohm]  output true/PF-h [{unit}]   T true/PF-h [K]   h true/PF-h   "
          "fan weight   ESS")
    errors = []
    for k in range(1, len(v)):
        est = pf.step(v[k], r[k], vt[k], vr[k])
        errors.append(est.output - truth[k])
        if k % args.every or not lo <= t[k] <= hi:
            continue
        w = pf._weights()
        r_part = np.array([measured_resistance(pf.model.q, pf.states[i], pf.kas[i])
                           for i in range(pf.n_particles)])
        resid = r[max(0, k - 5):k + 5].mean() - w @ r_part
        print(f"{t[k]:6.1f}  {resid:+10.3f}   {truth[k] * scale:6.2f} / "
              f"{est.output * scale:5.2f}      {f.true_temperature_K.iloc[k]:6.1f} / "
              f"{est.temperature_K:6.1f}   {f.true_h_W_m2K.iloc[k]:4.0f} / {est.h_W_m2K:4.0f}"
              f"      {w @ (pf.regimes == 1):5.2f}    {est.ess:5.0f}")
    span = truth.max() - truth.min() if angle else np.abs(truth).max()
    rms = np.sqrt(np.mean(np.square(errors))) / span * 100
    print(f"RMS over the run: {rms:.2f} % of " + ("theta_span" if angle else "delta_max"))


if __name__ == "__main__":
    main()
