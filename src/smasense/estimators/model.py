"""The estimators' model of the V-wire actuator: built from a run's rig metadata only.

State. The filters' state is [T, σ] (Sec. 3.6, 4.6) or [T, σ, h] (Sec. 4.9). Each mean,
sigma point or particle also carries the full internal state of the actuator (ξ, ε^t, the
reversal history, δ, R; D16), because the response depends on history. Whenever a
filter changes T or σ (a finite-difference perturbation, a sigma point, process noise, a
measurement update) the internal state is rebuilt from (T, σ) so that it stays consistent:
δ from the equilibrium (3.28), ε = ψ(σ) from the kinematics, then ξ from the constitutive
equation (3.19) with ε^t = H ξ,

    ξ = (ψ(σ) - S_A σ - α_A (T - T0)) / (ΔS σ + Δα (T - T0) + H),

clipped to [0, 1] (if clipped, σ is re-solved with that ξ so that equilibrium holds);
the reversal history (ξ_r, direction, Y_f amplitude) is kept from the state it came from.
A state that was fully martensitic or fully austenitic stays so when the new ξ lies within
``PURE_SNAP`` of it: in a pure phase σ follows from T through the equilibrium, and a small
stress perturbation is not a partial transformation (it would only be undone by the next
step's return mapping, at the cost of a transformation corrector every step).

Process model: one time step of the actuator (``systems.coupled.system_step``) with the
measured wire voltage V_SMA as input and the sample period as step; h from h0 + h1 T² or,
for the ``-h`` filters, h = c (h0 + h1 T²) with the state's factor c. Estimating the factor
rather than h itself keeps the known temperature dependence of natural convection (3.11)
in the model: the random walk (4.20) then only has to carry what the model does not know,
a fan or a draught, and c = 1 is the nominal model. Measurement model: the wire's resistance (4.8).
Measurement noise: the variance of R_sma that the rig's two divider channels produce
(``sensors.sample_resistance_variance``, in ``Estimator.measurement_variance``), plus each
estimator's model-error floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .. import thermal
from ..errors import InputError
from ..material import kernels as K
from ..systems import Actuator, SystemSpec, spec_of, system_spec
from ..systems import coupled as W
from ..systems.coupled import INPUT_WIRE

PURE_SNAP = 0.02
# the Newton iterations that rebuild a state from (T, σ) stop at a step below this [m or
# rad]: converging quadratically, the error left is below rounding (D56)
REBUILD_STEP_TOL = 1e-9
# The estimators' process model needs far less precision than the simulated truth: its
# process noise is 0.1 MPa and 0.01 K per step. Return mapping to 1e-4 MPa of driving
# stress, heat balance to 1e-3 K, equilibrium to 1 kPa, δ to 0.1 µm: ten to a hundred
# times below the noise.
FILTER_TOLERANCES = (1e-4, 1e-3, 1000.0, 1e-7)
# the Gaussian filters differentiate the model by finite differences (1 mK, 1 kPa): their
# model must be converged far below those steps, or the Jacobians are solver noise
PRECISE_TOLERANCES = (1e-8, 1e-9, 1.0, 1e-13)


# the filters' per-particle and per-point functions allocate nothing: compiled without
# numba's reference counting, as the step they call (D40, D41)
@njit(cache=True, _nrt=False)
def reconstruct(p, q, s_ref, temp, sigma, out, snap):
    """A consistent system state at (T, σ) with the history of ``s_ref`` (D16), in ``out``.

    ``snap``: how far from a pure phase of ``s_ref`` a new ξ is still snapped to it (the
    particle filters' default; the Gaussian filters pass 0 so that their finite
    differences see how σ moves ξ).
    """
    for i in range(W.NW):
        out[i] = s_ref[i]
    # the equilibrium of the step that led to s_ref (for the manipulator, its Newmark rule
    # from the previous step: the rebuilt state keeps the same history)
    xp, vp, ap, step_dt = s_ref[W.W_XP], s_ref[W.W_VP], s_ref[W.W_AP], s_ref[W.W_DT]
    x, eps = W.coordinate_and_strain(q, sigma, s_ref[W.W_X], xp, vp, ap, step_dt,
                                     REBUILD_STEP_TOL)
    dt = temp - p[K.P_T0]
    h_t = p[K.P_H]
    den = p[K.P_DS] * sigma + p[K.P_DALPHA] * dt + h_t
    xi = (eps - p[K.P_S_A] * sigma - p[K.P_ALPHA_A] * dt) / den
    xi_ref = s_ref[K.S_XI]
    pure = (xi_ref == 0.0 or xi_ref == 1.0) and abs(xi - xi_ref) < snap
    if xi < 0.0 or xi > 1.0 or pure:
        xi = xi_ref if pure else min(1.0, max(0.0, xi))
        # σ with this ξ: solve σ_material(ε(x), T, ξ) = σ_eq(x) for x
        s_x = p[K.P_S_A] + xi * p[K.P_DS]
        alpha = p[K.P_ALPHA_A] + xi * p[K.P_DALPHA]
        if pure:  # the reference's own x is this equilibrium at its T and ξ: the nearer guess
            x = s_ref[W.W_X]
        for _ in range(50):
            eps, deps, sig_eq, dsig_eq = W.kinematics(q, x, xp, vp, ap, step_dt)
            sig_m = (eps - alpha * dt - h_t * xi) / s_x
            f = sig_m - sig_eq
            step = f / (deps / s_x - dsig_eq)
            x -= step
            # ε and σ_eq at the new x along their slopes: exact to rounding (D56)
            eps -= deps * step
            sigma = sig_eq - dsig_eq * step
            if abs(step) < REBUILD_STEP_TOL:
                break
    out[K.S_SIG] = sigma
    out[K.S_XI] = xi
    out[K.S_EPS_T] = h_t * xi
    out[K.S_EPS] = eps
    out[K.S_T] = temp
    out[W.W_X] = x
    if q[W.Q_KIND] == W.KIND_DYNAMIC and step_dt > 0.0:
        out[W.W_VEL], out[W.W_ACC] = W.newmark(x, xp, vp, ap, step_dt)[:2]
    out[W.W_R] = W.resistance(q, xi, temp, eps)[0]


@njit(cache=True, _nrt=False)
def measured_resistance(q, s, k_a):
    """R of a state with its austenite resistivity scaled by k_a (1: the model's R).

    The ``-h`` estimators estimate k_a: the calibration at rest fixes the martensite
    resistivity of the wire at hand, the austenite one is only known to a few percent, and
    a wrong one would make hot austenite and cooler, partly transformed wire trade places.
    """
    if k_a == 1.0:
        return s[W.W_R]
    rho, drho_dxi, _ = thermal.resistivity(s[K.S_XI], s[K.S_T], q[W.Q_RA0], q[W.Q_RA1],
                                           q[W.Q_RM0], q[W.Q_RM1], q[W.Q_AF], q[W.Q_TA])
    rho_a = rho - s[K.S_XI] * drho_dxi
    return s[W.W_R] * (rho + (k_a - 1.0) * rho_a * (1.0 - s[K.S_XI])) / rho


@njit(cache=True, _nrt=False)
def step_state(p, q, s, v_sma, h_scale, dt, out, mat, tan, sub):
    """One process-model step from a full state; returns the status of ``system_step``.

    ``h_scale``: NaN for the nominal convection h0 + h1 T², else the factor c of
    h = c (h0 + h1 T²) that the ``-h`` filters estimate. A perturbed state (a sigma point,
    a particle after process noise) can sit far off its transformation surface, and one
    long step from it may fail to converge: the step is then retried as 2, 4, ... 32 equal
    sub-steps with the same input, from ``sub`` (scratch of the state's size: the caller's,
    so that nothing is allocated here, D41).
    """
    kind = np.int64(INPUT_WIRE)  # a variable, as the simulator's: one compiled system_step
    st = W.system_step(p, q, s, v_sma, kind, 0.0, h_scale, dt, out, mat, tan)
    if st >= 0:
        return st
    n = 2
    while n <= 32:
        for i in range(W.NW):
            sub[i] = s[i]
        ok = True
        for _ in range(n):
            st = W.system_step(p, q, sub, v_sma, kind, 0.0, h_scale, dt / n, out, mat, tan)
            if st < 0:
                ok = False
                break
            for i in range(W.NW):
                sub[i] = out[i]
        if ok:
            return st
        n *= 2
    return st


@dataclass(frozen=True)
class FilterModel:
    """What every estimator is built from (never from truth columns): the actuator of a
    registered system with its nominal preset, the sample period and the divider."""

    actuator: Actuator
    dt: float
    r0: float
    v_total_noise: float
    v_r0_noise: float
    preset_name: str
    resistance_scale: float = 1.0
    # the preset's ``stroke_tolerance`` (None: the estimators' default, D28); where the
    # preset came from when it is not the run's own (``estimate --preset``, D29)
    stroke_tolerance: float | None = None
    preset_origin: str = ""
    # the preset's memory of the Gaussian filters' learnt model error (D43; 0: off)
    innovation_window_s: float = 0.0

    @property
    def p(self) -> np.ndarray:
        return self.actuator.p

    @property
    def q(self) -> np.ndarray:
        return self.actuator.q

    @property
    def initial_state(self) -> np.ndarray:
        return self.actuator.initial_state

    @property
    def spec(self) -> SystemSpec:
        """The registered system of the actuator."""
        return spec_of(self.actuator)

    @property
    def system(self) -> str:
        return self.spec.name

    @property
    def output_column(self) -> str:
        """The estimate table's name for the output: ``delta_m``, ``theta_rad``, ..."""
        return self.spec.coordinate.column

    @property
    def prior_column(self) -> str:
        return self.spec.coordinate.prior_column

    def h_natural(self, temperature: float) -> float:
        q = self.q
        return float(q[W.Q_H0] + q[W.Q_H1] * (temperature - q[W.Q_HOFF]) ** 2)

    def calibrated(self, r_rest: np.ndarray) -> FilterModel:
        """The model with its resistance scaled to the run's resistance at rest.

        At the start of a run the actuator is in its known initial state (T_i, σ_i, full
        martensite), the state every filter starts from; the mean measured R_sma there,
        over the model's R at that state, is the factor by which this wire's resistance per
        length differs from the nominal one (diameter and length tolerances, the batch's
        resistivity). Both phases' resistivities are scaled by it, in the measurement model
        and in the Joule heating alike, as the laser is zeroed at rest (3.50).
        """
        import dataclasses

        r_model = float(self.actuator.initial_state[W.W_R])
        k = float(np.mean(r_rest)) / (r_model / self.resistance_scale)
        q = np.array(self.actuator.q)
        for i in (W.Q_RA0, W.Q_RA1, W.Q_RM0, W.Q_RM1):
            q[i] = self.actuator.q[i] / self.resistance_scale * k
        q.setflags(write=False)
        s0 = np.array(self.actuator.initial_state)
        s0[W.W_R] = r_model / self.resistance_scale * k
        s0.setflags(write=False)
        act = dataclasses.replace(self.actuator, q=q, initial_state=s0)
        return dataclasses.replace(self, actuator=act, resistance_scale=k)

    def with_tolerances(self, tolerances) -> FilterModel:
        """The same model solved to other tolerances (see ``VWireActuator.from_preset``)."""
        import dataclasses

        mat = self.actuator.material
        mat = dataclasses.replace(mat, constants=dataclasses.replace(mat.constants,
                                                                     tolerance=tolerances[0]))
        q = np.array(self.actuator.q)
        q[W.Q_TOL_T], q[W.Q_TOL_SIG], q[W.Q_TOL_D] = tolerances[1:]
        q.setflags(write=False)
        act = dataclasses.replace(self.actuator, material=mat, q=q)
        return dataclasses.replace(self, actuator=act)

    @classmethod
    def from_rig(cls, rig: dict, source: str = "run metadata",
                 preset=None) -> FilterModel:
        """The nominal model of a run: preset values and rig settings from its metadata.

        The metadata is checked against its schema first. It must carry the preset's
        values (``rig.preset_values``, which smasense records in every run it writes):
        a name in metadata is never opened as a file (docs/decisions.md, D21). ``preset``
        (a :class:`~smasense.parameters.Preset`, e.g. the user's calibrated wire): the
        model carries it instead of the run's recorded preset (D29).
        """
        from ..experiments.runfile import check_preset_values, check_rig_meta

        rig = check_rig_meta(rig, source)
        system = rig["system"]
        origin = ""
        if preset is not None:
            origin = preset.origin or preset.name
        else:
            # the nominal values the run was recorded with (the truth's overrides are not
            # in the rig metadata and never reach an estimator)
            preset = check_preset_values(rig, source)
        if preset is None:
            raise InputError(source, "rig.preset_values", "missing: the model needs the "
                             "preset's values")
        rate = rig.get("sample_rate_Hz")
        if rate is None:
            raise InputError(source, "rig.sample_rate_Hz", "missing value")
        r0 = rig.get("series_resistor_ohm", 5.0)
        act = system_spec(system).actuator.from_preset(
            preset, ambient_temperature=rig.get("ambient_temperature_K"), series_resistor=r0,
            model=rig.get("model") or "modified", hardening=rig.get("hardening"),
            yield_function=rig.get("yield"), tolerances=FILTER_TOLERANCES)
        return cls(act, 1.0 / float(rate), r0, float(rig.get("v_total_noise_V", 2e-3)),
                   float(rig.get("v_r0_noise_V", 5e-4)), preset.name,
                   stroke_tolerance=preset.get("stroke_tolerance"), preset_origin=origin,
                   innovation_window_s=float(preset.get("innovation_window_s", 0.0)))


def check_inputs(v_sma: np.ndarray, r_sma: np.ndarray) -> None:
    if not (np.all(np.isfinite(v_sma)) and np.all(np.isfinite(r_sma))):
        raise InputError("run", "v_sma_V/r_sma_ohm", "NaN in the estimator's inputs")
    if math.isnan(float(np.min(r_sma))) or np.min(r_sma) <= 0:
        raise InputError("run", "r_sma_ohm", "resistance must be > 0")
