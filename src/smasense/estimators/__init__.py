"""Self-sensing estimators (Chs 3-4): EKF, UKF, particle filter, each also with the
heat-transfer coefficient h as an extra state.

>>> from smasense.experiments import case_scenario, run_scenario
>>> from smasense.estimators import FilterModel, make_estimator
>>> run = run_scenario(case_scenario("PH-L-V-medium"))
>>> pf = make_estimator("pf-h", FilterModel.from_rig(run.rig), particles=200, seed=1)
>>> result = pf.run(run)                  # batch; or: for est in pf.filter(run): ...
"""

from __future__ import annotations

from ..errors import InputError
from .base import EstimateResult, Estimator, StepEstimate, errors_against_truth
from .kalman import EKF, UKF
from .model import FilterModel
from .particle import ParticleFilter
from .resampling import RESAMPLERS

ESTIMATORS = ("ekf", "ukf", "pf", "ekf-h", "ukf-h", "pf-h")


def make_estimator(name: str, model: FilterModel, particles: int = 20,
                   resampling: str = "systematic", seed: int = 0, **options) -> Estimator:
    """An estimator by name (the CLI's ``--estimator``)."""
    if name not in ESTIMATORS:
        raise InputError("--estimator", name, f"unknown estimator; valid: {', '.join(ESTIMATORS)}")
    with_h = name.endswith("-h")
    base = name.removesuffix("-h")
    if base == "ekf":
        return EKF(model, estimate_h=with_h, **options)
    if base == "ukf":
        return UKF(model, estimate_h=with_h, **options)
    return ParticleFilter(model, particles, estimate_h=with_h, resampling=resampling, seed=seed,
                          **options)


__all__ = [
    "EKF",
    "ESTIMATORS",
    "RESAMPLERS",
    "UKF",
    "EstimateResult",
    "Estimator",
    "FilterModel",
    "ParticleFilter",
    "StepEstimate",
    "errors_against_truth",
    "make_estimator",
]
