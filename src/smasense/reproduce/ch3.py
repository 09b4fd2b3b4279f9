"""Chapter 3: validation of the EKF against a fine-step simulation (Figs 3.5, 3.6).

The study integrates the Table 3.1/3.2 actuator with a 0.01 s step to make a reference,
then runs its EKF with a 0.5 s time update, so that the a-priori estimate carries a large
discretisation error that the resistance measurement must correct. Its voltage input
(Fig. 3.5a) is only drawn; ours is a stepped profile with the same intent, "a combination
of partial and complete phase transformation": a partial heating step (ξ falls to about
0.5), a full cycle, a partial cooling step (ξ rises to about 0.25), a full cycle.

Unlike the study, the EKF sees the resistance through the rig's measurement chain (noise
on both divider channels, ADC resolution), never the simulator's noise-free value, and the
truth differs from nothing else: this figure isolates the time-step error, as the study's
does. The open-loop model at the same 0.5 s step (the a-priori without any correction)
is shown beside it, which tells how much of the a-priori error the measurement removes.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import SmasenseError
from ..estimators import FilterModel, errors_against_truth, make_estimator
from ..estimators.base import rest_samples
from ..estimators.model import step_state
from ..experiments import run_scenario
from ..experiments.scenario import scenario_from_dict
from ..plotting import plt, save_figure
from .common import Reproduction, write_table

PRESET = "wire-table3.2"
TRUTH_STEP_S = 0.01
FILTER_STEP_S = 0.5
REST_V = 1.0
# (duration s, supply voltage V): the stepped input of our Fig. 3.5a
STEPS = ((5.0, REST_V), (25.0, 9.5), (20.0, REST_V), (20.0, 20.0), (25.0, 7.5), (20.0, 20.0),
         (25.0, REST_V))


def voltage_points(steps=STEPS) -> list[list[float]]:
    pts, t = [[0.0, steps[0][1]]], 0.0
    for duration, volts in steps:
        pts.append([t + 0.01, volts])  # a 10 ms edge: a step for the 0.5 s filter
        t += duration
        pts.append([t, volts])
    return pts


def scenario(seed: int = 3):
    duration = sum(d for d, _ in STEPS)
    return scenario_from_dict({
        "scenario": {"name": "ch3-ekf-validation", "preset": PRESET, "seed": seed,
                     "time_step_s": TRUTH_STEP_S, "sample_rate_Hz": 1.0 / FILTER_STEP_S,
                     "duration_s": duration},
        "voltage": {"points": voltage_points()},
    }, source="reproduce ch3")


def open_loop_delta(model: FilterModel, v_sma: np.ndarray) -> np.ndarray:
    """The filter's own model stepped at the filter's step with no measurement update."""
    from ..material import kernels as K
    from ..systems import coupled as W

    s = np.array(model.initial_state, dtype=float)
    nxt, mat, tan = np.empty(W.NW), np.empty(K.NS), np.empty(K.NT)
    out = [s[W.W_DELTA]]
    for v in v_sma[1:]:
        if step_state(model.p, model.q, s, float(v), math.nan, model.dt, nxt, mat, tan) < 0:
            raise SmasenseError("reproduce ch3: the open-loop model failed to converge")
        s[:] = nxt
        out.append(s[W.W_DELTA])
    return np.array(out)


def reproduce_ch3(out_dir: str | Path, seed: int = 3) -> Reproduction:
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = run_scenario(scenario(seed), command="smasense reproduce ch3")
    f = run.frame
    model = FilterModel.from_rig(run.rig)
    rows, estimates = [], {}
    for name in ("ekf", "ukf"):
        result = make_estimator(name, model).run(run)
        estimates[name] = result.frame
        m = errors_against_truth(result, run)
        prior = result.frame.delta_prior_m.to_numpy(float)[1:] - f.true_delta_m.to_numpy()[1:]
        rows.append({"estimator": name, "estimate": "a-priori",
                     "rms_pct": 100 * np.sqrt(np.mean(prior**2)) / m["delta_max_m"],
                     "max_pct": 100 * np.max(np.abs(prior)) / m["delta_max_m"],
                     "seconds": m["seconds"]})
        rows.append({"estimator": name, "estimate": "posterior", "rms_pct": m["rms_pct"],
                     "max_pct": m["max_pct"], "seconds": m["seconds"]})
    delta_max = float(np.max(np.abs(f.true_delta_m)))
    n_rest = rest_samples(f.time_s.to_numpy(), f.v_total_V.to_numpy(), 10.0)
    t_loop = time.perf_counter()
    loop = open_loop_delta(model.calibrated(f.r_sma_ohm.to_numpy()[:n_rest]), f.v_sma_V.to_numpy())
    seconds = time.perf_counter() - t_loop
    e = loop - f.true_delta_m.to_numpy()
    rows.append({"estimator": "model only", "estimate": "open loop at 0.5 s",
                 "rms_pct": 100 * np.sqrt(np.mean(e**2)) / delta_max,
                 "max_pct": 100 * np.max(np.abs(e)) / delta_max, "seconds": seconds})
    table = pd.DataFrame(rows)
    note = (f"Truth: {PRESET} at a {TRUTH_STEP_S} s step; filters at {FILTER_STEP_S} s on the "
            "noisy divider channels. Errors in % of δ_max = "
            f"{delta_max * 1e3:.2f} mm (true RMS). Command: `smasense reproduce ch3 --out DIR`.")
    written = write_table(table, out, "table3_validation", "EKF validation (Fig. 3.6)",
                          float_format="{:.3g}", note=note)

    t = f.time_s.to_numpy()
    fig, (a, b) = plt.subplots(2, 1, figsize=(9, 5.2), sharex=True)
    a.plot(t, f.v_sma_V, "k-", lw=1)
    a.set_ylabel("V_SMA [V]")
    a.set_title("Fig. 3.5 (a): voltage across the wire", fontsize=9)
    b.plot(t, f.r_sma_ohm, "k.", ms=2, label="measured (noisy channels)")
    b.set_ylabel("R_SMA [Ω]")
    b.set_xlabel("time [s]")
    b.set_title("Fig. 3.5 (b): resistance", fontsize=9)
    b.legend(fontsize=8)
    target = out / "fig3_5.png"
    save_figure(fig, target)
    written.append(target)

    ekf = estimates["ekf"]
    fig, (a, b) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    a.plot(t, f.true_delta_m * 1e3, "k:", lw=1.8, label=f"model, {TRUTH_STEP_S} s step")
    a.plot(t, ekf.delta_prior_m * 1e3, "b-", lw=0.9, label="EKF a-priori")
    a.plot(t, ekf.delta_m * 1e3, "r-", lw=0.9, label="EKF posterior")
    a.set_ylabel("δ [mm]")
    a.legend(fontsize=8)
    a.set_title("Fig. 3.6 (a): displacement", fontsize=9)
    b.plot(t, (ekf.delta_prior_m - f.true_delta_m) / delta_max, "b-", lw=0.9, label="a-priori")
    b.plot(t, (ekf.delta_m - f.true_delta_m) / delta_max, "r-", lw=0.9, label="posterior")
    b.set_ylabel("error / δ_max")
    b.set_xlabel("time [s]")
    b.legend(fontsize=8)
    b.set_title("Fig. 3.6 (b): normalised error", fontsize=9)
    target = out / "fig3_6.png"
    save_figure(fig, target)
    written.append(target)

    summary: list[str] = []
    for r in rows:
        summary.append(f"  {r['estimator']:10s} {r['estimate']:18s} RMS {r['rms_pct']:.2f} % "
                     f"max {r['max_pct']:.2f} % of δ_max")
    return Reproduction('ch3', out, written, summary, {"validation": table},
                        time.perf_counter() - t_start)
