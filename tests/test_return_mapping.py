"""The return mapping as a numerical method: consistent tangents against finite differences,
convergence to the stated tolerance, clean failure, and properties on random paths."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from smasense.errors import ReturnMappingError
from smasense.material import Material, run_strain_path, run_stress_path
from smasense.material import kernels as K

VARIANTS = [
    ("branco-table2.1", "modified", "cosine", "exponential"),
    ("branco-table2.1", "modified", "cosine", "linear"),
    ("branco-table2.1", "boyd-lagoudas", "polynomial", None),
    ("branco-table2.1", "branco", "cosine", None),
    ("wire-table4.3", "modified", "smooth", "exponential"),
    ("wire-table4.3", "branco", "smooth", None),
]


def _materials():
    return [Material.from_preset(p, mdl, h, y) for p, mdl, h, y in VARIANTS]


MATERIALS = _materials()


def _transforming_rows(path, every=37):
    rows = np.flatnonzero((path.branch == K.FORWARD) | (path.branch == K.REVERSE))
    inside = [k for k in rows if 1e-3 < path.xi[k] < 1 - 1e-3 and 1e-3 < path.xi[k - 1] < 1 - 1e-3]
    return inside[::every]


@pytest.mark.parametrize("m", MATERIALS, ids=[f"{v[0]}-{v[1]}-{v[2]}" for v in VARIANTS])
def test_strain_tangent_matches_finite_differences(m):
    temp = m.constants.A_f + 35.0
    e0 = m.constants.alpha_A * (temp - m.constants.T0)
    path = run_strain_path(m, [e0, 0.1, e0 + 0.02, 0.08], temp, steps_per_segment=400)
    rows = _transforming_rows(path)
    assert len(rows) >= 4
    out = np.empty(K.NS)
    tan = np.empty(K.NT)
    for k in rows:
        s_n = path.states[k - 1]
        eps, t = path.strain[k], path.temperature[k]
        he, ht = 1e-9, 1e-5

        def sig_xi(e, tt, s_n=s_n):
            assert K.update_strain(m.p, s_n, e, tt, out, tan) > 0
            return out[K.S_SIG], out[K.S_XI]

        assert K.update_strain(m.p, s_n, eps, t, out, tan) > 0
        analytic = tan.copy()
        (sp, xp), (sm, xm) = sig_xi(eps + he, t), sig_xi(eps - he, t)
        (tp, xtp), (tm, xtm) = sig_xi(eps, t + ht), sig_xi(eps, t - ht)
        fd = [(sp - sm) / (2 * he), (tp - tm) / (2 * ht),
              (xp - xm) / (2 * he), (xtp - xtm) / (2 * ht)]
        for i, name in enumerate(["dsig/deps", "dsig/dT", "dxi/deps", "dxi/dT"]):
            scale = abs(analytic[i]) + {0: 1e6, 1: 1e3, 2: 1e-3, 3: 1e-6}[i]
            assert abs(analytic[i] - fd[i]) <= 2e-4 * scale, (name, k, analytic[i], fd[i])
        # the transforming tangent is softer than the elastic one
        assert analytic[K.T_DSIG_DEPS] < 1.0 / (m.constants.S_A + path.xi[k] * m.constants.delta_S)


@pytest.mark.parametrize("m", MATERIALS, ids=[f"{v[0]}-{v[1]}-{v[2]}" for v in VARIANTS])
def test_stress_tangent_matches_finite_differences(m):
    c = m.constants
    sigma = 150e6
    shifted = c.transformation_temperatures(sigma)
    path = run_stress_path(m, [sigma], [shifted["M_f"] - 10, shifted["A_f"] + 10,
                                        0.5 * (shifted["M_s"] + shifted["M_f"])],
                           steps_per_segment=400)
    rows = _transforming_rows(path, every=23)
    assert len(rows) >= 4
    out = np.empty(K.NS)
    tan = np.empty(K.NT)
    for k in rows:
        s_n = path.states[k - 1]
        t = path.temperature[k]
        hs, ht = 1e-3, 1e-6

        def eps_xi(sg, tt, s_n=s_n):
            assert K.update_stress(m.p, s_n, sg, tt, out, tan) > 0
            return out[K.S_EPS], out[K.S_XI]

        assert K.update_stress(m.p, s_n, sigma, t, out, tan) > 0
        analytic = tan.copy()
        (ep, xp), (em, xm) = eps_xi(sigma + hs, t), eps_xi(sigma - hs, t)
        (etp, xtp), (etm, xtm) = eps_xi(sigma, t + ht), eps_xi(sigma, t - ht)
        fd = [(ep - em) / (2 * hs), (etp - etm) / (2 * ht), (xp - xm) / (2 * hs),
              (xtp - xtm) / (2 * ht)]
        for i in range(4):
            scale = abs(analytic[i]) + {0: 1e-12, 1: 1e-6, 2: 1e-12, 3: 1e-4}[i]
            assert abs(analytic[i] - fd[i]) <= 2e-4 * scale, (i, k, analytic[i], fd[i])


def test_transforming_states_meet_tolerance(table21_cosine):
    m = table21_cosine
    path = run_strain_path(m, [0.0, 0.09, 0.02, 0.07], 295.0, steps_per_segment=500)
    tol = m.constants.tolerance * m.constants.H * 1e6
    for k in np.flatnonzero(path.branch > 0):
        if 0.0 < path.xi[k] < 1.0:
            assert abs(K.active_phi(m.p, path.states[k])) <= tol


def test_iteration_cap_gives_error_naming_the_state():
    m = Material.from_preset("branco-table2.1", "modified", "cosine", max_iterations=1)
    s = m.initial_state(295.0)
    with pytest.raises(ReturnMappingError) as err:
        m.update_strain(s, 0.04, 295.0)
    text = str(err.value)
    assert "did not converge" in text and "xi=" in text and "sigma=" in text
    with pytest.raises(ReturnMappingError, match="step"):
        run_strain_path(m, [0.0, 0.05], 295.0, steps_per_segment=5)


def test_invalid_input_is_reported_not_propagated(table21_cosine):
    m = table21_cosine
    s = m.initial_state(295.0)
    with pytest.raises(ReturnMappingError, match="invalid input"):
        m.update_strain(s, float("nan"), 295.0)
    with pytest.raises(ReturnMappingError, match="invalid input"):
        m.update_strain(s, 0.01, -1.0)


def test_update_contract_does_not_modify_input_state(table21_cosine):
    m = table21_cosine
    s = m.initial_state(295.0)
    before = s.copy()
    s1, tangent, branch = m.update_strain(s, 0.03, 295.0)
    assert np.array_equal(s, before)
    assert branch == "forward" and s1[K.S_XI] > 0
    assert tangent.shape == (K.NT,)


def test_vectorised_update_equals_single_updates(table21_cosine):
    m = table21_cosine
    rng = np.random.default_rng(7)
    n = 64
    states = np.array([m.initial_state(295.0) for _ in range(n)])
    eps = rng.uniform(0.0, 0.09, n)
    temps = rng.uniform(280.0, 320.0, n)
    out = np.empty_like(states)
    tan = np.empty((n, K.NT))
    status = np.empty(n, dtype=np.int64)
    K.update_strain_many(m.p, states, eps, temps, out, tan, status)
    for i in range(n):
        s1, t1, _ = m.update_strain(states[i], eps[i], temps[i])
        assert np.array_equal(out[i], s1) and np.array_equal(tan[i], t1)


# -- properties on random load paths (hypothesis) -----------------------------------------
turning = st.lists(
    st.tuples(st.floats(-0.01, 0.1), st.floats(200.0, 420.0)), min_size=2, max_size=8
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(points=turning, which=st.integers(0, len(VARIANTS) - 1), steps=st.integers(3, 60))
def test_random_strain_temperature_paths(points, which, steps):
    """No NaN, ξ stays in [0, 1], and every transforming step ends on its surface."""
    m = MATERIALS[which]
    strains = [p[0] for p in points]
    temps = [p[1] for p in points]
    path = run_strain_path(m, strains, temps, steps_per_segment=steps)
    assert np.all(np.isfinite(path.states))
    assert np.all((path.xi >= 0.0) & (path.xi <= 1.0))
    tol = m.constants.tolerance * m.constants.H * 1e6
    for k in np.flatnonzero(path.branch > 0):
        if 0.0 < path.xi[k] < 1.0:
            assert abs(K.active_phi(m.p, path.states[k])) <= tol, k


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    points=st.lists(st.tuples(st.floats(0.0, 6e8), st.floats(250.0, 450.0)), min_size=2,
                    max_size=8),
    which=st.integers(0, len(VARIANTS) - 1),
    steps=st.integers(3, 60),
)
def test_random_stress_temperature_paths(points, which, steps):
    m = MATERIALS[which]
    path = run_stress_path(m, [p[0] for p in points], [p[1] for p in points],
                           steps_per_segment=steps)
    assert np.all(np.isfinite(path.states))
    assert np.all((path.xi >= 0.0) & (path.xi <= 1.0))
    tol = m.constants.tolerance * m.constants.H * 1e6
    for k in np.flatnonzero(path.branch > 0):
        if 0.0 < path.xi[k] < 1.0:
            assert abs(K.active_phi(m.p, path.states[k])) <= tol, k


def _check_trial_against_the_update(m, path, strain_driven):
    out, tan = np.empty(K.NS), np.empty(K.NT)
    handed = [K.S_LAM, K.S_XI_R, K.S_AMP, K.S_AMP_S]
    kept = [i for i in range(K.NS) if i not in handed]
    transforming = 0
    for k in range(len(path.branch) - 1):
        s, nxt = path.states[k], path.states[k + 1]
        x_in = nxt[K.S_EPS] if strain_driven else nxt[K.S_SIG]
        b = K.material_update(m.p, s, x_in, nxt[K.S_T], out, tan, strain_driven, K.TRIAL)
        assert b == path.branch[k + 1], k
        assert np.array_equal(out[kept], s[kept]), k
        if b == K.ELASTIC:
            assert np.array_equal(out[handed], s[handed]), k
        else:
            transforming += 1
            assert np.array_equal(out[handed], nxt[handed]), k
    return transforming


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(points=turning, which=st.integers(0, len(VARIANTS) - 1), steps=st.integers(3, 40))
def test_the_trial_names_the_branch_the_update_takes(points, which, steps):
    """D39: ``allowed=TRIAL`` (the actuator step's predictor) returns the branch the full
    update takes from the same state and input, leaves the state as it was, and hands over
    the Λ, ξ_r and Y_f amplitude the transforming step then uses."""
    m = MATERIALS[which]
    path = run_strain_path(m, [p[0] for p in points], [p[1] for p in points],
                           steps_per_segment=steps)
    _check_trial_against_the_update(m, path, True)


@pytest.mark.parametrize("which", [0, 3, 4])
def test_the_trial_on_stress_driven_thermal_cycles(which):
    """D39, stress held: a thermal cycle with a partial reversal transforms on both branches
    and the trial agrees with the update at every step."""
    m = MATERIALS[which]
    t = m.constants.transformation_temperatures(150e6)
    temps = [t["M_f"] - 10, t["A_f"] + 10, 0.5 * (t["M_s"] + t["M_f"]), t["A_f"] + 10]
    path = run_stress_path(m, [150e6], temps, steps_per_segment=120)
    assert _check_trial_against_the_update(m, path, False) > 100


def _check_trial_against_plain_phi(m, path, strain_driven):
    """Each step's branch against φ of both branches at its trial, through the plain
    functions the update's trial shares parts between (D50): elastic only if neither
    exceeds the tolerance, a transforming branch only if its own does."""
    tol = m.constants.tolerance * m.constants.H * 1e6
    for k in range(len(path.branch) - 1):
        s, nxt = path.states[k], path.states[k + 1]
        xi, temp = s[K.S_XI], nxt[K.S_T]
        if strain_driven:
            c = m.p
            s_x = c[K.P_S_A] + xi * c[K.P_DS]
            alpha = c[K.P_ALPHA_A] + xi * c[K.P_DALPHA]
            sig = (nxt[K.S_EPS] - alpha * (temp - c[K.P_T0]) - s[K.S_EPS_T]) / s_x
        else:
            sig = nxt[K.S_SIG]
        f = {b: (K.phi_of_trial(m.p, s, sig, temp, b == K.FORWARD)
                 if (xi < 1 - 1e-14 if b == K.FORWARD else xi > 1e-14) else -np.inf)
             for b in (K.FORWARD, K.REVERSE)}
        b = path.branch[k + 1]
        if b == K.ELASTIC:
            assert max(f.values()) <= tol, k
        else:
            assert f[b] > tol, k


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(points=turning, which=st.integers(0, len(VARIANTS) - 1), steps=st.integers(3, 40))
def test_the_trial_decides_on_the_plain_transformation_functions(points, which, steps):
    m = MATERIALS[which]
    path = run_strain_path(m, [p[0] for p in points], [p[1] for p in points],
                           steps_per_segment=steps)
    _check_trial_against_plain_phi(m, path, True)


@pytest.mark.parametrize("which", range(len(VARIANTS)))
def test_the_trial_decides_on_the_plain_functions_on_stress_driven_cycles(which):
    m = MATERIALS[which]
    t = m.constants.transformation_temperatures(150e6)
    temps = [t["M_f"] - 10, t["A_f"] + 10, 0.5 * (t["M_s"] + t["M_f"]), t["A_f"] + 10]
    path = run_stress_path(m, [150e6], temps, steps_per_segment=120)
    _check_trial_against_plain_phi(m, path, False)


def test_a_replaced_material_packs_its_own_values():
    """The packed array is derived from the fields: a copy with another tolerance (as the
    Gaussian filters make of their model) packs the new tolerance, not the cached old one."""
    import dataclasses

    from smasense.estimators import FilterModel
    from smasense.estimators.model import FILTER_TOLERANCES, PRECISE_TOLERANCES
    from smasense.experiments import case_scenario, run_scenario

    c = Material.from_preset("wire-table4.3").constants
    assert c.packed()[K.P_TOL] == c.tolerance
    other = dataclasses.replace(c, tolerance=3e-5)
    assert other.packed()[K.P_TOL] == 3e-5 and c.packed()[K.P_TOL] == c.tolerance
    run = run_scenario(dataclasses.replace(case_scenario("PH-L-natural"), duration_s=5.0))
    model = FilterModel.from_rig(run.rig)
    assert model.p[K.P_TOL] == FILTER_TOLERANCES[0]  # packed before the copy is made
    assert model.with_tolerances(PRECISE_TOLERANCES).p[K.P_TOL] == PRECISE_TOLERANCES[0]
