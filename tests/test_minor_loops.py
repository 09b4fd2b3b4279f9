"""Known answers after a reversal at a partial ξ_r (Sec. 2.4, Figs 2.1 and 2.5).

- modified model: an elastic segment, then transformation at the major loop's start stress;
- original Boyd-Lagoudas: elastic until the major loop at the same ξ;
- Branco et al. (reconstruction): transformation at once;
- every variant rejoins the major loop at ξ = 0 or 1;
- no closed isothermal cycle dissipates a negative energy (∮σ dε >= 0).
"""

from __future__ import annotations

import numpy as np
import pytest

from smasense.material import Material, run_strain_path
from smasense.material import kernels as K

from .conftest import bisect_stress
from .test_calibration import exact_root

# (preset, hardening, temperature) for pseudoelastic minor loops
SETUPS = [
    ("branco-table2.1", "cosine", 295.0),
    ("branco-table2.1", "polynomial", 295.0),
    ("wire-table4.3", "smooth", 381.0),
]


def free_strain(m, temp):
    """Strain of stress-free austenite at temp (thermal expansion from T0)."""
    c = m.constants
    return c.alpha_A * (temp - c.T0)


def plateau(m, temp):
    """Strains at the start and finish of the forward major-loop plateau."""
    path = run_strain_path(m, [free_strain(m, temp), 0.12], temp, steps_per_segment=2000)
    xi = path.xi
    return path.strain[np.argmax(xi > 0)], path.strain[np.argmax(xi >= 1.0)]


def minor_after_forward(m, temp, fraction=0.6):
    e_a, e_b = plateau(m, temp)
    peak = e_a + fraction * (e_b - e_a)
    e0 = free_strain(m, temp)
    path = run_strain_path(m, [e0, peak, e0], temp, steps_per_segment=1500)
    k_peak = 1500
    return path, k_peak


def minor_after_reverse(m, temp, fraction=0.5):
    e_a, e_b = plateau(m, temp)
    top = e_b + 0.01
    e0 = free_strain(m, temp)
    path = run_strain_path(m, [e0, top, e0], temp, steps_per_segment=2000)
    # strain of the reverse plateau's middle, found on the unloading branch
    unload = slice(2001, None)
    xi = path.xi[unload]
    eps = path.strain[unload]
    low = eps[np.argmax(xi < 1.0 - fraction)]
    path = run_strain_path(m, [e0, top, low, top], temp, steps_per_segment=1500)
    return path, 3000


@pytest.mark.parametrize("preset,hardening,temp", SETUPS)
def test_modified_elastic_then_major_start_stress(preset, hardening, temp):
    m = Material.from_preset(preset, "modified", hardening)
    c = m.constants
    pd = c.phase_diagram(temp)

    path, k = minor_after_forward(m, temp)
    xi_r = path.xi[k]
    assert 0.2 < xi_r < 0.9
    after = path.branch[k + 1:]
    first = k + 1 + int(np.argmax(after == K.REVERSE))
    assert first > k + 2, "an elastic segment must follow the reversal"
    assert np.all(path.xi[k:first] == xi_r)
    start = path.transformation_starts()
    restart = start[start.step == first].iloc[0]
    assert restart.branch == "reverse"
    assert restart.stress_Pa == pytest.approx(exact_root(c, pd["sigma_As"]), rel=1e-8)

    path, k = minor_after_reverse(m, temp)
    xi_r = path.xi[k]
    assert 0.2 < xi_r < 0.9
    after = path.branch[k + 1:]
    first = k + 1 + int(np.argmax(after == K.FORWARD))
    assert first > k + 2
    assert np.all(path.xi[k:first] == xi_r)
    start = path.transformation_starts()
    restart = start[start.step == first].iloc[0]
    assert restart.branch == "forward"
    assert restart.stress_Pa == pytest.approx(exact_root(c, pd["sigma_Ms"]), rel=1e-8)
    assert path.states[-1, K.S_XI_R] == pytest.approx(xi_r)


@pytest.mark.parametrize("preset,hardening,temp", SETUPS)
def test_boyd_lagoudas_elastic_until_major_loop(preset, hardening, temp):
    m = Material.from_preset(preset, "boyd-lagoudas", hardening)
    top = 1.3 * m.constants.phase_diagram(temp)["sigma_Mf"]

    path, k = minor_after_forward(m, temp)
    xi_r = path.xi[k]
    first = k + 1 + int(np.argmax(path.branch[k + 1:] == K.REVERSE))
    restart = path.transformation_starts().set_index("step").loc[first]
    martensite = m.initial_state(temp, xi=1.0, stress=top)
    major = bisect_stress(m, martensite, temp, top, 0.0, lambda x: x <= xi_r)
    assert restart.stress_Pa == pytest.approx(major, rel=1e-7)

    path, k = minor_after_reverse(m, temp)
    xi_r = path.xi[k]
    first = k + 1 + int(np.argmax(path.branch[k + 1:] == K.FORWARD))
    restart = path.transformation_starts().set_index("step").loc[first]
    austenite = m.initial_state(temp, xi=0.0, stress=0.0)
    major = bisect_stress(m, austenite, temp, 0.0, top, lambda x: x >= xi_r)
    assert restart.stress_Pa == pytest.approx(major, rel=1e-7)


@pytest.mark.parametrize("preset,hardening,temp", SETUPS)
def test_branco_transforms_at_once(preset, hardening, temp):
    m = Material.from_preset(preset, "branco", hardening)
    for build, branch in ((minor_after_forward, K.REVERSE), (minor_after_reverse, K.FORWARD)):
        path, k = build(m, temp)
        assert path.branch[k] != branch
        assert path.branch[k + 1] == branch, "no elastic segment after the reversal"
        restart = path.transformation_starts().set_index("step").loc[k + 1]
        assert restart.stress_Pa == pytest.approx(path.stress[k], rel=1e-9)


@pytest.mark.parametrize("model", ["modified", "boyd-lagoudas", "branco"])
@pytest.mark.parametrize("preset,hardening,temp", SETUPS)
def test_minor_loops_rejoin_major_loop(model, preset, hardening, temp):
    """Stress-controlled: after a partial forward (reverse) transformation the minor branch
    reaches ξ = 0 (ξ = 1) exactly where the major loop does, at σ_Af (σ_Mf) of the
    calibration's exact root."""
    m = Material.from_preset(preset, model, hardening)
    c = m.constants
    pd = c.phase_diagram(temp)
    out = np.empty(K.NS)
    tan = np.empty(K.NT)

    # partial forward to the middle of the plateau, then unload: where does ξ reach 0?
    mid = 0.5 * (exact_root(c, pd["sigma_Ms"]) + exact_root(c, pd["sigma_Mf"]))
    s = m.initial_state(temp, xi=0.0)
    assert K.update_stress(m.p, s, mid, temp, out, tan) == K.FORWARD
    reversal = out.copy()
    assert 0.05 < reversal[K.S_XI] < 0.95
    sigma_end = bisect_stress(m, reversal, temp, mid, 0.0, lambda x: x <= 0.0)
    assert sigma_end == pytest.approx(exact_root(c, pd["sigma_Af"]), rel=1e-7)

    # partial reverse from full martensite, then reload: where does ξ reach 1?
    top = 1.3 * pd["sigma_Mf"]
    mid = 0.5 * (exact_root(c, pd["sigma_As"]) + exact_root(c, pd["sigma_Af"]))
    s = m.initial_state(temp, xi=1.0, stress=top)
    assert K.update_stress(m.p, s, mid, temp, out, tan) == K.REVERSE
    reversal = out.copy()
    assert 0.05 < reversal[K.S_XI] < 0.95
    sigma_end = bisect_stress(m, reversal, temp, mid, top, lambda x: x >= 1.0)
    assert sigma_end == pytest.approx(exact_root(c, pd["sigma_Mf"]), rel=1e-7)


def cycle_work(path) -> float:
    """∮ σ dε along a path (trapezoid rule) [J/m^3]."""
    return float(np.trapezoid(path.stress, path.strain))


@pytest.mark.parametrize("model", ["modified", "boyd-lagoudas", "branco"])
@pytest.mark.parametrize("preset,hardening,temp", SETUPS)
def test_closed_cycles_dissipate(model, preset, hardening, temp):
    """Isothermal strain cycles that return to ε = 0 (and so to ξ = 0, σ = 0 above A_f)
    with nested minor loops: the net work done on the material is the dissipated energy
    and is not negative; a purely elastic cycle dissipates nothing."""
    m = Material.from_preset(preset, model, hardening)
    e_a, e_b = plateau(m, temp)
    e0 = free_strain(m, temp)
    span = e_b - e_a
    cycles = [
        [e0, e_b + 0.005, e0],  # major loop
        [e0, e_a + 0.5 * span, e0],  # minor loop after a partial forward transformation
        [e0, e_b + 0.005, e_a + 0.3 * span, e_a + 0.8 * span, e_a + 0.5 * span, e0],
        [e0, 0.5 * (e0 + e_a), e0],  # elastic
    ]
    for pts in cycles:
        path = run_strain_path(m, pts, temp, steps_per_segment=800)
        assert path.xi[-1] == 0.0
        assert abs(path.stress[-1]) < 1.0
        work = cycle_work(path)
        if pts[1] < e_a:
            assert abs(work) < 1e-6 * abs(float(np.trapezoid(np.abs(path.stress), path.strain)) + 1)
        else:
            assert work > 0.0


def test_nested_reversals_update_xi_r():
    """ξ_r is history (D14): the ξ at which the current branch started."""
    m = Material.from_preset("branco-table2.1", "modified", "cosine")
    e_a, e_b = plateau(m, 295.0)
    span = e_b - e_a
    pts = [0.0, e_a + 0.7 * span, e_a + 0.2 * span, e_a + 0.6 * span]
    path = run_strain_path(m, pts, 295.0, steps_per_segment=1000)
    dirs = path.states[:, K.S_DIR]
    xi_r = path.states[:, K.S_XI_R]
    changes = np.flatnonzero(np.diff(dirs) != 0) + 1
    assert len(changes) >= 2
    for k in changes:
        assert xi_r[k] == path.xi[k - 1]
    # forward from full austenite has ξ_r = 0
    first_fwd = int(np.argmax(path.branch == K.FORWARD))
    assert xi_r[first_fwd] == 0.0


def test_h_of_table_2_1_completes_the_forward_transformation_at_9_percent():
    """D6: with H = 0.05 the 9 % strain of Fig. 2.3 completes the forward transformation at
    295 K with margin (σ_Mf/E_M + H = 0.0854), and the 5 % and 4 % reversals of Fig. 2.3
    lie inside it."""
    m = Material.from_preset("branco-table2.1", "modified", "cosine", "exponential")
    assert m.preset["H"] == 0.05
    path = run_strain_path(m, [0.0, 0.09], 295.0, steps_per_segment=900)
    full = np.flatnonzero(path.xi >= 1.0)
    assert full.size and path.strain[full[0]] == pytest.approx(0.0854, abs=0.002)
    for reversal in (0.05, 0.04):
        k = int(np.argmin(np.abs(path.strain - reversal)))
        assert 0.1 < path.xi[k] < 0.9
