"""Least-squares fit of the flexinol-isobaric preset to the real isobaric cycles.

Run:  python tools/fit_flexinol.py [DATA_DIR]   (default: the data shipped with smasense)

Fits the transformation temperatures, the boundary slopes C_M and C_A, H, E_M, one thermal
expansion coefficient and the four smooth-hardening exponents to the three cycles at once
(strain residuals, every sample), starting from the preset's current values, and prints the
[material] values to paste into src/smasense/presets/flexinol-isobaric.toml.
"""

from __future__ import annotations

import sys

import numpy as np
from scipy.optimize import least_squares

from smasense.material import Material
from smasense.parameters import load_preset
from smasense.reproduce.flexinol import compare, load_isobaric, simulate_cycle

NAMES = ["M_f_K", "dM_K", "A_s_K", "dA_K", "C_M_Pa_per_K", "C_A_Pa_per_K", "H", "E_M_Pa",
         "alpha_per_K", "n1", "n2", "n3", "n4"]
SCALE = np.array([1, 1, 1, 1, 1e6, 1e6, 0.01, 1e9, 1e-6, 1, 1, 1, 1], dtype=float)
LOWER = np.array([250, 1, 250, 1, 3e6, 3e6, 0.01, 10e9, -20e-6, 1, 1, 1, 1]) / SCALE
UPPER = np.array([400, 60, 400, 60, 20e6, 20e6, 0.08, 80e9, 40e-6, 20, 20, 20, 20]) / SCALE


def to_overrides(x):
    v = dict(zip(NAMES, x * SCALE, strict=True))
    return {
        "M_f_K": v["M_f_K"], "M_s_K": v["M_f_K"] + v["dM_K"],
        "A_s_K": v["A_s_K"], "A_f_K": v["A_s_K"] + v["dA_K"],
        "C_M_Pa_per_K": v["C_M_Pa_per_K"], "C_A_Pa_per_K": v["C_A_Pa_per_K"], "H": v["H"],
        "E_M_Pa": v["E_M_Pa"], "alpha_A_per_K": v["alpha_per_K"],
        "alpha_M_per_K": v["alpha_per_K"], "n1": v["n1"], "n2": v["n2"], "n3": v["n3"],
        "n4": v["n4"],
    }


def main(data_dir: str | None = None) -> None:
    cycles = load_isobaric(data_dir)
    base = load_preset("flexinol-isobaric")
    x0 = np.array([base["M_f_K"], base["M_s_K"] - base["M_f_K"], base["A_s_K"],
                   base["A_f_K"] - base["A_s_K"], base["C_M_Pa_per_K"], base["C_A_Pa_per_K"],
                   base["H"], base["E_M_Pa"], base["alpha_A_per_K"], base["n1"], base["n2"],
                   base["n3"], base["n4"]]) / SCALE

    def residuals(x):
        try:
            m = Material.from_preset(base, "modified", overrides=to_overrides(x))
        except ValueError:
            return np.full(sum(c.strain.size for c in cycles), 1.0)
        res = [simulate_cycle(m, c) - c.strain for c in cycles]
        r = np.concatenate(res)
        return np.where(np.isfinite(r), r, 1.0)

    fit = least_squares(residuals, np.clip(x0, LOWER, UPPER), bounds=(LOWER, UPPER),
                        x_scale="jac", diff_step=1e-4, max_nfev=3000)
    best = to_overrides(fit.x)
    m = Material.from_preset(base, "modified", overrides=best)
    print(compare(m, cycles).to_string(index=False))
    for key, value in best.items():
        print(f"{key} = {value:.6g}")


if __name__ == "__main__":
    main(*sys.argv[1:])
