"""Refit the flexinol-isobaric preset to the real isobaric cycles: a call of
``smasense calibrate-material`` (the same fit any user runs on their own material tests).

Run:  python tools/fit_flexinol.py [DATA_DIR] [--out FILE.toml]
      (default: the data shipped with smasense, flexinol-fit.toml)

Fits the transformation temperatures, C_M and C_A, H, E_M, one thermal expansion shared by
both phases and the four smooth-hardening exponents to the three cycles at once (strain
residuals, every sample) from the shipped preset's values, and writes a preset whose
[material] values are those of src/smasense/presets/flexinol-isobaric.toml (tests hold it).
"""

from __future__ import annotations

import sys

from smasense.cli import main as smasense
from smasense.reproduce.flexinol import STRESSES_MPA, shipped_data_dir

FREE = ("M_f_K", "M_s_K", "A_s_K", "A_f_K", "C_M_Pa_per_K", "C_A_Pa_per_K", "H", "E_M_Pa",
        "alpha_A_per_K", "n1", "n2", "n3", "n4")


def arguments(data_dir: str | None = None, out: str = "flexinol-fit.toml") -> list[str]:
    folder = shipped_data_dir() if data_dir is None else data_dir
    files = [f"{folder}/filtered_data_{mpa}MPa.txt" for mpa in STRESSES_MPA]
    return ["calibrate-material", *files, "--kind", "isobaric", "--base",
            "flexinol-isobaric", "--free", ",".join(FREE), "--out", out]


if __name__ == "__main__":
    args = sys.argv[1:]
    out = "flexinol-fit.toml"
    if "--out" in args:
        i = args.index("--out")
        out = args[i + 1]
        del args[i:i + 2]
    sys.exit(smasense(arguments(*args[:1], out=out)))
