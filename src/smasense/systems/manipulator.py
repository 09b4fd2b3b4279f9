"""The SMA wire actuated 1-DOF rotary manipulator of Ch. 5 (Figs 5.1, 5.3; Table 5.3).

A wire of unstretched length L_0 runs over pulleys 1 and 3 on the link's axis and pulls the
link up (θ grows, counter-clockwise from the horizontal) against a torsional spring K_θ,
neutral at the initial angle θ_0, and the weight of link and payload.

Kinematics, Eq. (5.8): L_0 (1 + ε_0) - L_0 (1 + ε) = 2 R_p (θ - θ_0), so

    ε = ε_0 - (2 R_p / L_0) (θ - θ_0).

The printed Eq. (5.9) has a plus sign; it contradicts (5.8) (a rising link must shorten the
wire) and is not used.

Equation of motion, Eq. (5.10):

    I_l θ̈ + c θ̇ + K_θ (θ - θ_0) + (M_p + M_l / 2) g L_l cos θ = σ A e,

integrated with Newmark-β (γ = 1/2, β = 1/4; Eqs 5.13-5.23) inside the coupled step of
:mod:`smasense.systems.coupled`. The quasi-static stress σ(θ) = [K_θ (θ - θ_0) + m g L cos θ]
/ (A e) is largest where K_θ = m g L sin θ: θ = asin(K_θ / (m g L)) = 15.2° for Table 5.3
(the study reports "about 12°" from its force sensor, Sec. 5.7.3).

At rest the spring is neutral, so the wire alone holds the weight: σ_i = m g L cos θ_0 / (A e)
(356 MPa at θ_0 = -37°); the initial strain ε_0 is that of fully detwinned martensite under
σ_i (Table 5.3 does not give it), and the installed length is L_0 (1 + ε_0). Resistance
(5.11): R = ρ(ξ, T) L_0 (1 + ε) / A.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import sensors
from ..errors import ParameterError
from ..material import kernels as K
from . import coupled as C
from .actuator import Actuator, initial_state_vector, pack_wire
from .registry import ANGLE, SystemSpec, register_system

DEFAULT_PRESET = "manipulator-table5.3"


@dataclass(frozen=True)
class Manipulator(Actuator):
    """The rotary manipulator built from a preset: wire, link, spring, heat and resistance."""

    LABEL = "manipulator"
    COORDINATE = ("theta", "rad")
    REQUIRED = ("wire_diameter_m", "initial_temperature_K", "link_mass_kg", "payload_mass_kg",
                "link_length_m", "wire_offset_m", "link_inertia_kg_m2",
                "torsional_stiffness_N_m_per_rad", "damping_N_m_s_per_rad", "gravity_m_per_s2",
                "unstretched_wire_length_m", "pulley_radius_m", "initial_angle_rad",
                "h0_W_per_m2K", "h1_W_per_m2K3", "cv_A_J_per_m3K", "cv_M_J_per_m3K",
                "rho_A0_ohm_m", "rho_M0_ohm_m", "density_kg_per_m3")

    DEFAULT_PRESET = DEFAULT_PRESET

    @classmethod
    def _pack(cls, pre, mat, ambient_temperature, series_resistor, tolerances):
        """The link is the dynamic mechanism of :mod:`~smasense.systems.coupled` with
        ε = ε_0 - (2 R_p / L_0)(θ - θ_0) (5.8), the torsional spring neutral at θ_0 and the
        weight's torque (M_p + M_l/2) g L_l cos θ, through the wire's offset e (5.10)."""
        d = pre["wire_diameter_m"]
        area = math.pi * d * d / 4.0
        theta0 = pre["initial_angle_rad"]
        if not -math.pi / 2 < theta0 < math.pi / 2:
            raise ParameterError(pre.origin or pre.name, "initial_angle_rad",
                                 f"must lie between -pi/2 and pi/2, got {theta0:g}")
        mgl = ((pre["payload_mass_kg"] + 0.5 * pre["link_mass_kg"]) * pre["gravity_m_per_s2"]
               * pre["link_length_m"])
        arm = pre["wire_offset_m"]
        sigma_i = mgl * math.cos(theta0) / (area * arm)
        if not sigma_i > 0:
            raise ParameterError(pre.origin or pre.name, "initial_angle_rad",
                                 "the wire must carry the link's weight at rest (sigma_i > 0)")
        t_i = pre["initial_temperature_K"]
        s_mat = mat.initial_state(t_i, xi=1.0, stress=sigma_i)
        l0 = pre["unstretched_wire_length_m"]
        installed = l0 * (1.0 + s_mat[K.S_EPS])
        q = np.zeros(C.NQ)
        q[C.Q_KIND] = C.KIND_DYNAMIC
        pack_wire(q, pre, mat, installed, l0, ambient_temperature, series_resistor, tolerances)
        q[C.Q_DYN_EPS0] = s_mat[K.S_EPS]
        q[C.Q_DYN_SLOPE] = -(2.0 * pre["pulley_radius_m"] / l0)
        q[C.Q_DYN_X0] = theta0
        q[C.Q_DYN_INERTIA] = pre["link_inertia_kg_m2"]
        q[C.Q_DYN_STIFFNESS] = pre["torsional_stiffness_N_m_per_rad"]
        q[C.Q_DYN_DAMPING] = pre["damping_N_m_s_per_rad"]
        q[C.Q_DYN_LOAD] = 0.0
        q[C.Q_DYN_LOAD_COS] = mgl
        q[C.Q_DYN_ARM] = arm
        q.setflags(write=False)
        return cls(mat, pre, q, initial_state_vector(q, s_mat, theta0, t_i))

    @property
    def initial_stress(self) -> float:
        return float(self.initial_state[K.S_SIG])

    def static_stress(self, theta):
        """σ that holds the link still at θ (spring and weight), Eq. (5.10) without rates."""
        q = self.q
        theta = np.asarray(theta, dtype=float)
        torque = (q[C.Q_DYN_STIFFNESS] * (theta - q[C.Q_DYN_X0])
                  + q[C.Q_DYN_LOAD_COS] * np.cos(theta))
        return torque / (q[C.Q_AREA] * q[C.Q_DYN_ARM])

    @property
    def peak_stress_angle(self) -> float:
        """θ where the quasi-static wire stress is largest: K_θ = m g L sin θ."""
        ratio = self.q[C.Q_DYN_STIFFNESS] / self.q[C.Q_DYN_LOAD_COS]
        return math.asin(ratio) if ratio < 1.0 else math.pi / 2

    def force(self, states: np.ndarray) -> np.ndarray:
        """The force along the wire, σ A [N] (what the force sensor measures)."""
        return states[..., K.S_SIG] * self.q[C.Q_AREA]


def measure_manipulator(rig, rng: np.random.Generator, truth: dict) -> dict:
    """The manipulator rig's channels: the divider, the rotary encoder (0.5-4.5 V over
    0-320°, θ = 80 (V_out - V_i) in degrees, Eq. 5.28, zeroed at rest so that the measured
    angle is relative to θ_0, to which it is added back) and the force sensor (F_z of the
    calibrated 6-axis sensor, with noise)."""
    n = truth["v_total"].size
    cols = sensors.measure_divider(rig, rng, truth["v_total"], truth["r"])
    noise_e = rng.standard_normal(n) * rig.encoder_noise_V
    noise_f = rng.standard_normal(n) * rig.force_noise_N
    theta0 = truth["x0"]
    encoder = sensors.quantize(rig.encoder_zero_V + np.degrees(truth["x"] - theta0)
                               / rig.encoder_gain_deg_per_V + noise_e, 10.0, rig.adc_bits)
    cols["v_encoder_V"] = encoder
    cols["measured_theta_rad"] = theta0 + np.radians(
        rig.encoder_gain_deg_per_V * sensors.zeroed(encoder, truth["sample_rate_Hz"]))
    cols["measured_force_N"] = truth["stress"] * truth["area"] + noise_f
    return cols


def manipulator_truth(states: np.ndarray, actuator: Manipulator) -> dict:
    """The truth beyond the shared columns: the force along the wire."""
    return {"true_force_N": actuator.force(states)}


MANIPULATOR = register_system(SystemSpec(
    name="manipulator", aliases=("NL", "rotary"), actuator=Manipulator,
    default_preset=DEFAULT_PRESET, preset_group="manipulator", coordinate=ANGLE,
    measure=measure_manipulator,
    sensor_roles={"angle": ("measured_theta_rad", "angle"), "force": ("measured_force_N",
                                                                       "force")},
    extra_truth=manipulator_truth, case_tag="NL",
    case_protocols={"PH": "triangular-partial-heating", "PC": "triangular-partial-cooling"},
    case_romans=("I", "II", "III", "IV", "V", "VI"),
    # its stroke ends mid-transformation, where 1 K moves the link by about 1.6 deg: a few
    # percent of error in h there is a kelvin or two that the particles must be free to
    # follow from R (tuned on PH-NL and PC-NL natural)
    process_noise_temperature_K=0.2, sensor_name="encoder", label="manipulator",
    # between the triangles of Fig. 5.11 (peaks 19-17 V, dips 16.5-13.5 V)
    calibration_levels={"partial_peak_v": 18.5, "partial_dip_v": 15.75},
    description="the SMA wire actuated 1-DOF rotary manipulator (Ch. 5)"))
