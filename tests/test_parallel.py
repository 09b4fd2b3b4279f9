"""The particle filters on every core (D30): the same estimates, bit for bit, whatever the
number of threads -- the draws are made by the filter's generator before the propagation,
each particle reads only its own row."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smasense.estimators import FilterModel, make_estimator
from smasense.experiments import case_scenario, run_scenario


@pytest.fixture(scope="module")
def short_forced_run():
    from smasense.experiments import RunData

    run = run_scenario(case_scenario("PC-L-II-high"))
    return RunData(run.frame.iloc[:900].reset_index(drop=True), run.meta)


@pytest.mark.parametrize(("name", "options"), [("pf-h", {}), ("pf-h-wire", {}),
                                               ("pf-h", {"move_steps": 1})])  # (D48)
def test_estimates_do_not_depend_on_the_thread_count(short_forced_run, name, options):
    """... on one core PF-h's sample is one compiled call, the companion EKF's step in it
    (D64); on two the companion steps on its own and the propagation runs in parallel: the
    estimates and the companion's state are the same bit for bit."""
    model = FilterModel.from_rig(short_forced_run.rig)
    frames, companions = [], []
    for threads in (1, 2):
        est = make_estimator(name, model, particles=200, seed=4, threads=threads, **options)
        frames.append(est.run(short_forced_run).frame)
        assert est.describe()["threads"] == min(threads, numba.config.NUMBA_NUM_THREADS)
        companions.append(np.concatenate([est._companion.x, est._companion.P.ravel(),
                                          est._companion.s]))
    for col in ("delta_m", "delta_m_std", "temperature_K", "stress_Pa", "h_W_m2K", "ess"):
        assert np.array_equal(frames[0][col].to_numpy(), frames[1][col].to_numpy()), col
    assert np.array_equal(*companions)


def test_parallel_kernel_equals_the_serial_one(short_forced_run):
    from smasense.estimators.particle import (
        BLOCK,
        propagate_particles,
        propagate_particles_parallel,
    )

    model = FilterModel.from_rig(short_forced_run.rig)
    pf = make_estimator("pf-h", model, particles=5 * BLOCK + 7, seed=2, threads=1)
    pf.run(short_forced_run)  # a cloud that has been through heating and a fan
    m = pf.model
    rng = np.random.default_rng(9)
    n = pf.n_particles
    noise, uniforms = rng.standard_normal((n, 4)), rng.random((n, 2))
    outs = []
    for kernel in (propagate_particles, propagate_particles_parallel):
        states, pars, loglik = np.empty_like(pf.states), np.empty_like(pf.pars), np.empty(n)
        failed = kernel(m.p, m.q, pf.states, pf.pars, pf._prior, pf._sample, noise, uniforms,
                        pf.q_std, states, pars, loglik)
        outs.append((failed, states, pars, loglik))
    assert outs[0][0] == outs[1][0]
    for a, b in zip(outs[0][1:], outs[1][1:], strict=True):
        assert np.array_equal(a, b)
    assert np.isfinite(outs[0][3]).sum() > n // 2  # a real step, not all failures


def test_the_kernels_cache_is_found_once_compiled(short_forced_run):
    """The first-run notice (D31) looks for numba's cache of the actuator kernels: once a
    kernel has run, it is there."""
    from smasense.cli import _kernels_cached

    make_estimator("ekf", FilterModel.from_rig(short_forced_run.rig)).run(short_forced_run)
    assert _kernels_cached()


def test_an_empty_numba_cache_dir_means_a_first_run(monkeypatch, tmp_path):
    """With NUMBA_CACHE_DIR set numba caches there alone, in the folder of the kernels'
    digest (D51): an empty one is a first run, whatever the package's own folder holds (the
    notice and the bar then show), and so is a cache of other sources beside it."""
    from smasense import kernel_cache
    from smasense.cli import _kernels_cached

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert not _kernels_cached()
    stale = tmp_path / "smasense-0123456789abcdef" / "systems_x"
    stale.mkdir(parents=True)
    (stale / "coupled.system_step-391.py311.nbi").write_bytes(b"")
    assert not _kernels_cached()
    here = tmp_path / f"smasense-{kernel_cache.digest()}" / "systems_x"
    here.mkdir(parents=True)
    (here / "coupled.system_step-391.py311.nbi").write_bytes(b"")
    assert _kernels_cached()


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 20000), k=st.integers(0, 6),
       before=st.integers(0, 3))
@settings(max_examples=300, deadline=None)
def test_the_injections_draw_is_numpys_choice(seed, n, k, before):
    """The injection's own draw of k of n indices is ``choice(n, k, replace=False)``: the
    same indices and the generator left in the same state (a 32-bit half buffered by an
    earlier bounded draw included), so the filters' figures do not move."""
    from smasense.estimators.particle import choose_without_replacement

    k = min(k, n)
    ours, numpys = np.random.default_rng(seed), np.random.default_rng(seed)
    for rng in (ours, numpys):
        rng.integers(0, 1000, size=before)  # (an odd count leaves half a word buffered)
    assert np.array_equal(choose_without_replacement(ours, n, k),
                          numpys.choice(n, size=k, replace=False))
    assert ours.bit_generator.state == numpys.bit_generator.state
    assert np.array_equal(ours.integers(0, 7, size=3), numpys.integers(0, 7, size=3))
