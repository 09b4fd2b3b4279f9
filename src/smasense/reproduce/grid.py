"""Grids of estimation runs (case × estimator × seed), run on several processes.

Every task is independent: it simulates its case (the same run for every estimator, as
the case fixes the noise seed), runs one estimator and returns the metrics and the
estimate table. A failing task returns its error instead of stopping the grid.
"""

from __future__ import annotations

import os
import traceback
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass

import pandas as pd

from ..progress import track

PF_PARTICLES = 1000  # the particle count of the reproduction tables (the study used 20)


@dataclass(frozen=True)
class EstimationJob:
    case: str
    estimator: str
    particles: int = PF_PARTICLES
    seed: int = 1

    @property
    def key(self) -> str:
        n = f"-N{self.particles}" if self.estimator.startswith("pf") else ""
        return f"{self.case}__{self.estimator}{n}__seed{self.seed}"


@dataclass
class EstimationResult:
    job: EstimationJob
    metrics: dict | None
    frame: pd.DataFrame | None
    error: str | None = None

    def row(self) -> dict:
        out = asdict(self.job)
        if self.metrics:
            out.update({k: self.metrics[k] for k in ("rms_m", "max_m", "rms_deg", "max_deg",
                                                       "rms_pct", "max_pct", "seconds")
                        if k in self.metrics})
        out["error"] = self.error or ""
        return out


def run_estimation(job: EstimationJob) -> EstimationResult:
    """One task: simulate the case, estimate, score against the truth."""
    try:
        from ..estimators import FilterModel, errors_against_truth, make_estimator
        from ..experiments import case_scenario, run_scenario

        run = run_scenario(case_scenario(job.case))
        est = make_estimator(job.estimator, FilterModel.from_rig(run.rig),
                             particles=job.particles, seed=job.seed)
        result = est.run(run)
        keep = [c for c in ("time_s", "delta_m", "delta_m_std", "theta_rad", "theta_rad_std",
                            "temperature_K", "stress_Pa", "stress_Pa_std", "h_W_m2K",
                            "delta_prior_m", "theta_prior_rad") if c in result.frame]
        return EstimationResult(job, errors_against_truth(result, run), result.frame[keep])
    except Exception as exc:  # reported with its case; the other tasks go on
        return EstimationResult(job, None, None,
                                f"{type(exc).__name__}: {exc} | {traceback.format_exc(limit=2)}")


def default_workers() -> int:
    return max(1, min(os.cpu_count() or 1, 8))


def run_grid(jobs: Iterable[EstimationJob], workers: int | None = None,
             description: str = "estimation runs") -> list[EstimationResult]:
    """Run the jobs on ``workers`` processes (1: in this process); results in job order."""
    jobs = list(jobs)
    workers = default_workers() if workers is None else workers
    if workers <= 1 or len(jobs) <= 1:
        return [run_estimation(j) for j in track(jobs, description)]
    results: dict[EstimationJob, EstimationResult] = {}
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(run_estimation, j): j for j in jobs}
        for fut in track(as_completed(futures), description, total=len(futures)):
            results[futures[fut]] = fut.result()
    return [results[j] for j in jobs]
