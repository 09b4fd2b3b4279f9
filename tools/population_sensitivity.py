"""How much each tolerance band moves the V-wire's truth on the same voltage (docs/robustness.md).

    python tools/population_sensitivity.py
    python tools/population_sensitivity.py --stroke-spread [--wires 60 --seed 123]

For PH-L-natural and PC-L-natural: the truth of the nominal wire against the truth with one
group of preset keys at the edge of its band (the truth-override grammar of D27): the RMS and
the largest difference of δ in % of δ_max, and the RMS difference of R_sma. What moves R
the filters can follow; what moves δ and not R (H, C_A/C_M, the moduli) they cannot.

``--stroke-spread``: the full stroke (largest |x - x_0| of the truth) of each of ``--wires``
wires of ``tolerance`` on PH-L-natural and of ``tolerance-manipulator`` on PH-NL-natural,
against the nominal wire's: the mean, the std and the RMS about 1 of the ratio, its range
(the stroke tolerance of the estimators' band, D28, is the V-wire's; seed 123, never the
seed the robustness table is judged on).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from smasense.experiments import case_scenario, run_scenario
from smasense.experiments.populations import MAX_WIRES, stroke_spread

GROUPS = {
    "T +5 K": {"M_f_K": "+5", "M_s_K": "+5", "A_s_K": "+5", "A_f_K": "+5"},
    "T -5 K": {"M_f_K": "-5", "M_s_K": "-5", "A_s_K": "-5", "A_f_K": "-5"},
    "H +10 %": {"H": 1.1},
    "C_A, C_M +10 %": {"C_A_Pa_per_K": 1.1, "C_M_Pa_per_K": 1.1},
    "E_A, E_M +10 %": {"E_A_Pa": 1.1, "E_M_Pa": 1.1},
    "gamma 5": {"gamma": "=5"},
    "gamma 20": {"gamma": "=20"},
    "Delta-C_v on": {"delta_cv_in_theta": True},
    "n1-n4 x1.25": {"n1": 1.25, "n2": 1.25, "n3": 1.25, "n4": 1.25},
    "sigma_cal 100 MPa": {"calibration_stress_Pa": "=1e8"},
    "sigma_cal 200 MPa": {"calibration_stress_Pa": "=2e8"},
    "h0, h1 +20 %": {"h0_W_per_m2K": 1.2, "h1_W_per_m2K3": 1.2},
    "rho_A0, rho_M0 +5 %": {"rho_A0_ohm_m": 1.05, "rho_M0_ohm_m": 1.05},
    "diameter +2.5 %": {"wire_diameter_m": 1.025},
    "spring +5 %": {"spring_stiffness_N_per_m": 1.05},
    "D1 +1 mm": {"D1_m": "+1e-3"},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stroke-spread", action="store_true")
    ap.add_argument("--wires", type=int, default=60)
    ap.add_argument("--seed", type=int, default=123)
    args = ap.parse_args()
    if args.stroke_spread and not 1 <= args.wires <= MAX_WIRES:
        ap.exit(2, f"{ap.prog}: error: --wires: must be 1 to {MAX_WIRES}, got {args.wires}\n")
    if args.stroke_spread:
        print("| case | population | nominal stroke | ratio mean | std | RMS about 1 | range |"
              "\n| --- | --- | --- | --- | --- | --- | --- |")
        for case, pop in (("PH-L-natural", "tolerance"),
                          ("PH-NL-natural", "tolerance-manipulator")):
            r = stroke_spread(case, pop, args.wires, args.seed)
            print(f"| {case} | {pop} ({args.wires} wires, seed {args.seed}) | "
                  f"{r['nominal']:.4g} | {r['mean']:.3f} | {r['std']:.3f} | "
                  f"{r['rms_about_1']:.3f} | {r['ratios'].min():.2f}-{r['ratios'].max():.2f} |")
        return
    for case in ("PH-L-natural", "PC-L-natural"):
        nominal = replace(case_scenario(case), truth_overrides=())
        f0 = run_scenario(nominal).frame
        d0, r0 = f0.true_delta_m.to_numpy(), f0.true_r_sma_ohm.to_numpy()
        span = d0.max()
        print(f"| {case} | δ RMS % | δ max % | R RMS [ohm] |\n| --- | --- | --- | --- |")
        for name, overrides in GROUPS.items():
            f = run_scenario(replace(nominal, truth_overrides=tuple(overrides.items()))).frame
            d, r = f.true_delta_m.to_numpy(), f.true_r_sma_ohm.to_numpy()
            print(f"| {name} | {100 * np.sqrt(np.mean((d - d0) ** 2)) / span:.2f} | "
                  f"{100 * np.max(np.abs(d - d0)) / span:.1f} | "
                  f"{np.sqrt(np.mean((r - r0) ** 2)):.3f} |")
        print()


if __name__ == "__main__":
    main()
