"""The MCMC move after resampling (D48): it restarts each copy from its own ancestor and
leaves the one-step posterior where the weights put it."""

from __future__ import annotations

import numpy as np
import pytest

from smasense.errors import InputError
from smasense.estimators import FilterModel, make_estimator
from smasense.experiments import RunData, case_scenario, run_scenario
from smasense.material import kernels as K

# PH-L-natural's wire is mid-transformation (true ξ about 0.5) at sample 335: there R says
# much about T, so the posterior of one step is far narrower than its prediction
MID = 336


@pytest.fixture(scope="module")
def heating_run():
    run = run_scenario(case_scenario("PH-L-natural"))
    return RunData(run.frame.iloc[:MID].reset_index(drop=True), run.meta)


def moved_last_step(run, **options):
    """The last sample's weighted cloud before resampling and the cloud after the move."""
    pf = make_estimator("pf", FilterModel.from_rig(run.rig), particles=3000, seed=5,
                        threads=1, ess_threshold=1.0, **options)
    seen = {}
    resample, move = pf._resample, pf._move

    def recording_resample(w, rng):
        seen["w"], seen["before"] = w.copy(), pf.states.copy()
        return resample(w, rng)

    def recording_move(idx):
        seen["resampled"] = pf.states.copy()
        move(idx)
        seen["moved"] = pf.states.copy()

    pf._resample, pf._move = recording_resample, recording_move
    pf.run(run)
    return pf, seen


def weighted(x, w):
    mu = float(w @ x)
    return mu, float(np.sqrt(w @ (x - mu) ** 2))


def test_a_move_that_barely_proposes_returns_each_copy_to_where_it_was(heating_run):
    """Proposals within 1e-6 of a copy's own draws, stepped from its ancestor, land where the
    copy is: stepping from the wrong particle, or from the copy itself, would not."""
    pf, seen = moved_last_step(heating_run, q_temperature=2.0, move_steps=1,
                               move_correlation=1.0 - 1e-12)
    gap = np.abs(seen["moved"][:, K.S_T] - seen["resampled"][:, K.S_T])
    assert gap.max() < 1e-3
    assert pf.describe()["move_acceptance"] > 0.3


def test_the_move_keeps_the_posterior_of_the_step(heating_run):
    """Independent proposals from the process noise, accepted by the likelihood ratio, give
    the weights' mean and spread of ξ after many moves. Accepting every proposal would give
    the prediction's spread, which this sample (R with a floor of 0.01 ohm) makes about
    twice as wide."""
    pf, seen = moved_last_step(heating_run, q_temperature=2.0, model_noise_ohm=0.01,
                               move_steps=25, move_correlation=0.0)
    post_mu, post_sd = weighted(seen["before"][:, K.S_XI], seen["w"])
    pred_sd = float(np.std(seen["before"][:, K.S_XI]))
    moved = seen["moved"][:, K.S_XI]
    assert pred_sd > 1.6 * post_sd  # the test can tell a wrong move from a right one
    assert abs(moved.mean() - post_mu) < 0.2 * post_sd
    assert abs(moved.std() / post_sd - 1.0) < 0.12
    # and the copies are no longer copies
    assert np.unique(moved).size > 0.5 * moved.size > np.unique(seen["resampled"][:, K.S_XI]).size
    assert 0.0 < pf.describe()["move_acceptance"] < 0.95


@pytest.mark.parametrize("options", [{"move_steps": -1}, {"move_steps": 1.5},
                                     {"move_correlation": 1.0}, {"move_correlation": -0.1}])
def test_move_settings_out_of_range_are_refused(heating_run, options):
    with pytest.raises(InputError, match="move_"):
        make_estimator("pf", FilterModel.from_rig(heating_run.rig), particles=10, **options)
