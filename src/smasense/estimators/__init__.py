"""Self-sensing estimators (Chs 3-4, 6): EKF, UKF, particle filter, each also with the
heat-transfer coefficient h as an extra state, the LSTM network, and the baselines (the
Brinson-type EKF of Sec. 3.9, the empirical resistance-to-position map); one registry.

>>> from smasense.experiments import case_scenario, run_scenario
>>> from smasense.estimators import FilterModel, make_estimator
>>> run = run_scenario(case_scenario("PH-L-V-medium"))
>>> pf = make_estimator("pf-h", FilterModel.from_rig(run.rig), particles=200, seed=1)
>>> result = pf.run(run)                  # batch; or: for est in pf.filter(run): ...
"""

from __future__ import annotations

from .base import EstimateResult, Estimator, StepEstimate, errors_against_truth
from .kalman import EKF, UKF
from .model import FilterModel
from .particle import ParticleFilter
from .registry import (
    EstimatorSpec,
    estimator_names,
    estimator_spec,
    make_estimator,
    register_estimator,
    unregister_estimator,
)
from .resampling import RESAMPLERS, get_resampler

# the model-based filters (the LSTM, registered too, needs a trained network)
ESTIMATORS = ("ekf", "ukf", "pf", "ekf-h", "ukf-h", "pf-h")


def _gaussian(cls, estimate_h):
    def build(model, particles=20, resampling="systematic", seed=0, **options):
        return cls(model, estimate_h=estimate_h, **options)
    return build


def _particle(estimate_h):
    def build(model, particles=20, resampling="systematic", seed=0, **options):
        get_resampler(resampling)
        return ParticleFilter(model, particles, estimate_h=estimate_h, resampling=resampling,
                              seed=seed, **options)
    return build


def _particle_wire(model, particles=20, resampling="systematic", seed=0, **options):
    """PF-h with the wire-level unknowns of a real wire (D28); options override the prior."""
    from .particle import WIRE_PRIOR

    get_resampler(resampling)
    pf = ParticleFilter(model, particles, estimate_h=True, resampling=resampling, seed=seed,
                        **{**WIRE_PRIOR, **options})
    pf.name = "pf-h-wire"
    return pf


# D46: R_sma's variance for the open loop: the EKF's gain P H' / (H P H' + R) is then below
# 1e-11 of a kelvin per ohm, so the measurement moves nothing and the band is the model's own
# propagated spread
OPEN_LOOP_NOISE_OHM = 1e6


def _open_loop(model, particles=20, resampling="systematic", seed=0, **options):
    """The filters' model driven by the measured voltage alone (D46), its resistivity
    calibrated at rest as every filter's: the baseline that shows what reading R during the
    run buys."""
    ekf = EKF(model, **{"model_noise_ohm": OPEN_LOOP_NOISE_OHM, "innovation_window_s": 0.0,
                        "open_loop_gap_weight": 0.0,  # (it is its own open loop, D61)
                        **options})
    ekf.name = "open-loop"
    return ekf


def _lstm(model, particles=20, resampling="systematic", seed=0, model_file=None,
          trained=None, **options):
    from .lstm import LSTMEstimator, LSTMModel

    network = trained if trained is not None else LSTMModel.load(model_file,
                                                                 system=model.system)
    return LSTMEstimator(network, model, **options)


def _poly_map(model, particles=20, resampling="systematic", seed=0, model_file=None,
              trained=None, **options):
    from .polymap import PolyMap, PolyMapEstimator

    pmap = trained if trained is not None else PolyMap.load(model_file, system=model.system)
    return PolyMapEstimator(pmap, model, **options)


def _brinson(model, particles=20, resampling="systematic", seed=0, **options):
    from .brinson import BrinsonEKF

    return BrinsonEKF(model, **options)


for _spec in (
    EstimatorSpec("ekf", _gaussian(EKF, False), "extended Kalman filter on [T, σ] (Sec. 3.6)",
                  "EKF", "tab:blue"),
    EstimatorSpec("ukf", _gaussian(UKF, False), "unscented Kalman filter on [T, σ]", "UKF",
                  "tab:cyan"),
    EstimatorSpec("pf", _particle(False), "bootstrap particle filter (Sec. 4.3, Algorithm 1)",
                  "PF", "tab:green", samples=True),
    EstimatorSpec("ekf-h", _gaussian(EKF, True), "EKF with the heat-transfer factor "
                  "(Sec. 4.9.1)", "EKF-h", "tab:orange"),
    EstimatorSpec("ukf-h", _gaussian(UKF, True), "UKF with the heat-transfer factor", "UKF-h",
                  "tab:purple"),
    EstimatorSpec("pf-h", _particle(True), "particle filter with the heat-transfer factor "
                  "(Eq. 4.20)", "PF-h", "tab:red", samples=True),
    # six unknowns per particle: 4000 particles, where 1000 fall into wrong modes (D49)
    EstimatorSpec("pf-h-wire", _particle_wire, "PF-h that also estimates what a real wire "
                  "changes: its resistivity ratio, the rig's still-air h and the shift of its "
                  "transformation temperatures (D28)", "PF-h-wire", "darkred", samples=True,
                  particles=4000),
    EstimatorSpec("open-loop", _open_loop, "the filters' model driven by the measured "
                  "voltage alone, R read only at rest: what the measurement buys (D46)",
                  "open loop", "black"),
    EstimatorSpec("lstm", _lstm, "LSTM network from the electrical signals (Ch. 6)", "LSTM",
                  "tab:brown", model_file=True, model_hint="smasense train-lstm"),
    EstimatorSpec("brinson-ekf", _brinson, "EKF on a Brinson-type model (the baseline of "
                  "Sec. 3.9, a reconstruction of [84])", "Brinson EKF", "tab:olive"),
    EstimatorSpec("poly-map", _poly_map, "empirical polynomial map from R_sma to the output "
                  "(the firmware baseline of Sec. 3.1)", "poly map", "tab:gray",
                  model_file=True, model_hint="smasense calibrate-map"),
):
    register_estimator(_spec)


def estimator_label(name: str) -> str:
    return estimator_spec(name).label


def estimator_color(name: str) -> str:
    return estimator_spec(name).color


__all__ = [
    "EKF",
    "ESTIMATORS",
    "RESAMPLERS",
    "UKF",
    "EstimateResult",
    "Estimator",
    "EstimatorSpec",
    "FilterModel",
    "ParticleFilter",
    "StepEstimate",
    "errors_against_truth",
    "estimator_color",
    "estimator_label",
    "estimator_names",
    "estimator_spec",
    "make_estimator",
    "register_estimator",
    "unregister_estimator",
]
