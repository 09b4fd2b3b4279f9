"""Shared fixtures and helpers for the test suite."""

from __future__ import annotations

import numpy as np
import pytest

from smasense.material import Material
from smasense.material import kernels as K
from smasense.systems import coupled as W

# (preset, hardening) pairs of the calibration tests: every hardening on a pseudoelastic
# material (Table 2.1) and on the actuator wire (Table 4.3, which carries n1..n4).
HARDENING_CASES = [
    ("branco-table2.1", "polynomial"),
    ("branco-table2.1", "cosine"),
    ("wire-table4.3", "smooth"),
    ("wire-table4.3", "cosine"),
    ("wire-table4.3", "polynomial"),
]


def xi_after_stress(m: Material, state: np.ndarray, stress: float, temperature: float) -> float:
    """ξ reached by one stress-driven update from ``state`` (ξ(σ) at fixed T is monotone)."""
    out = np.empty(K.NS)
    tan = np.empty(K.NT)
    st = K.update_stress(m.p, state, stress, temperature, out, tan)
    assert st >= 0
    return out[K.S_XI]


def bisect_stress(m, state, temperature, lo, hi, predicate, iterations=80):
    """Smallest stress in [lo, hi] (or largest, if lo > hi) at which predicate(ξ) holds."""
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if predicate(xi_after_stress(m, state, mid, temperature)):
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


@pytest.fixture(scope="session")
def table21_cosine():
    return Material.from_preset("branco-table2.1", "modified", "cosine", "exponential")


def assert_rms_within_bands(table, expected: dict, rel: float = 0.15, abs_: float = 0.05,
                            keys=("case", "estimator")) -> None:
    """Each (case, estimator) RMS of a reproduction table within a band around its
    documented value (docs/testing.md: the quick subsets' figures, measured by the command
    in the test); tight enough that a planted bug that doubles an error fails."""
    got = {tuple(getattr(r, k) for k in keys): r.rms_pct for r in table.itertuples()}
    assert set(got) == set(expected), set(got) ^ set(expected)
    for key, value in expected.items():
        lo, hi = value * (1 - rel) - abs_, value * (1 + rel) + abs_
        assert lo <= got[key] <= hi, f"{key}: RMS {got[key]:.3f} % outside [{lo:.3f}, {hi:.3f}]"


@pytest.hookimpl(trylast=True)  # after -k / -m have deselected
def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.name == "test_every_kernel_is_compiled_once":
            item.module.start_in_background(config)
            config.stash[COMPILE_MODULE] = item.module
            break


def pytest_unconfigure(config):
    module = config.stash.get(COMPILE_MODULE, None)
    if module is not None:
        module.stop_background(config)


COMPILE_MODULE = pytest.StashKey[object]()


def assert_band_adds_the_gap(a, b, ref, kappa):
    """Twin estimates ``a`` (κ = 0) and ``b`` (κ) of one sample: the same means, and b's
    variance of δ, T and σ a's plus κ × the squared gap to the state ``ref``, to 1e-12.
    Returns the gap in δ."""
    assert (a.output, a.temperature_K, a.stress_Pa) == (b.output, b.temperature_K,
                                                         b.stress_Pa)
    for mean, std_a, std_b, col in ((b.output, a.output_std, b.output_std, W.W_X),
                                    (b.temperature_K, a.temperature_std, b.temperature_std,
                                     K.S_T),
                                    (b.stress_Pa, a.stress_std, b.stress_std, K.S_SIG)):
        assert std_b ** 2 == pytest.approx(std_a ** 2 + kappa * (mean - ref[col]) ** 2,
                                           rel=1e-12, abs=1e-300)
    return abs(b.output - ref[W.W_X])
