"""The README's main job: a demonstration on built-in defaults.

It reproduces the Chapter 2 minor-loop study and runs one forced-cooling case of the
virtual rig (PH-L-V-medium) into a run file and its figure; later issues add the
estimators to it.
"""

from __future__ import annotations

from pathlib import Path

from .experiments import case_scenario, run_scenario, write_run
from .experiments.plots import plot_run
from .reproduce.ch2 import reproduce_ch2

DEMO_CASE = "PH-L-V-medium"


def run_demo(out_dir: str | Path) -> list[str]:
    out = Path(out_dir)
    lines = [f"smasense demo -> {out}/", "Chapter 2: minor loops of the three models"]
    lines += reproduce_ch2(out / "ch2", steps_per_segment=400)
    sc = case_scenario(DEMO_CASE)
    run = run_scenario(sc, command="smasense demo")
    run_path = write_run(run, out / f"{DEMO_CASE}.parquet")
    fig = plot_run(run, out / f"{DEMO_CASE}.png")
    f = run.frame
    lines += [
        f"Virtual rig: {DEMO_CASE} ({sc.description})",
        f"wrote {run_path}", f"wrote {fig}",
        f"  {len(f)} samples at {sc.sample_rate_Hz:g} Hz; true delta max "
        f"{f.true_delta_m.max() * 1e3:.2f} mm; R_sma {f.r_sma_ohm.min():.2f}-"
        f"{f.r_sma_ohm.max():.2f} ohm",
    ]
    return lines
