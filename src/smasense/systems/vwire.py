"""The spring-biased V-shaped SMA wire actuator of Chs 3-4 (Figs 3.2, 3.3, 4.1).

Geometry (Fig. 3.3): the wire runs from the support Y1 to the spring's end X and back to
Y2; each half has the current length L_c = sqrt((D1 - δ)² + D2²) = L0 (1 + ε) (3.32), where
δ is the spring's compression, D1 the distance from X to the supports' line along the spring
axis and D2 = sqrt(L_i² - D1²) half the supports' spacing; L_i is the installed half length.

Force equilibrium at X (3.28): 2 σ A cos θ_c = F0 + K_s δ, cos θ_c = (D1 - δ)/L_c, with the
spring's preload F0 = 2 σ_i A cos θ_i balancing the initial stress. (The study writes
2(σ - σ_i) A cos θ_c = K_s δ, which treats the preload as turning with the wire; the two
differ by σ_i (cos θ_i / cos θ_c - 1), below 2 MPa over the actuator's stroke.)

Heat balance (3.9), resistance (4.8) R = ρ(ξ, T) · 2 L_c / A and the time step, which solves
temperature, spring compression, stress, strain and ξ together, are those of every system:
:mod:`smasense.systems.coupled`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import sensors
from ..material import kernels as K
from . import coupled as C
from .actuator import Actuator, initial_state_vector, pack_wire
from .coupled import INPUT_TOTAL, INPUT_WIRE, coordinate_from_stress
from .registry import DISPLACEMENT, SystemSpec, register_system

__all__ = ["INPUT_TOTAL", "INPUT_WIRE", "VWIRE", "VWireActuator"]


@dataclass(frozen=True)
class VWireActuator(Actuator):
    """The V-wire actuator built from a preset: material, geometry, heat and resistance."""

    LABEL = "V-wire"
    COORDINATE = ("delta", "m")
    REQUIRED = ("wire_diameter_m", "wire_length_m", "spring_stiffness_N_per_m",
                "initial_stress_Pa", "initial_temperature_K", "D1_m", "h0_W_per_m2K",
                "h1_W_per_m2K3", "cv_A_J_per_m3K", "cv_M_J_per_m3K", "rho_A0_ohm_m",
                "rho_M0_ohm_m", "density_kg_per_m3")

    DEFAULT_PRESET = "wire-table4.3"

    @classmethod
    def _pack(cls, pre, mat, ambient_temperature, series_resistor, tolerances):
        d = pre["wire_diameter_m"]
        area = math.pi * d * d / 4.0
        length = pre["wire_length_m"]
        l_i = 0.5 * length
        d1 = pre["D1_m"]
        d2 = math.sqrt(l_i * l_i - d1 * d1)
        t_i = pre["initial_temperature_K"]
        sigma_i = pre["initial_stress_Pa"]
        # fully detwinned martensite under the initial stress fixes the initial strain and
        # hence the unstretched half length L0 = L_i / (1 + ε_i)
        s_mat = mat.initial_state(t_i, xi=1.0, stress=sigma_i)
        l0 = l_i / (1.0 + s_mat[K.S_EPS])
        q = np.zeros(C.NQ)
        q[C.Q_KIND] = C.KIND_V_GEOMETRY
        pack_wire(q, pre, mat, length, 2.0 * l0, ambient_temperature, series_resistor,
                  tolerances)
        q[C.Q_L0], q[C.Q_D1], q[C.Q_D2] = l0, d1, d2
        q[C.Q_KS] = pre["spring_stiffness_N_per_m"]
        q[C.Q_F0] = 2.0 * sigma_i * area * d1 / l_i
        q.setflags(write=False)
        return cls(mat, pre, q, initial_state_vector(q, s_mat, 0.0, t_i))

    def delta_from_stress(self, sigma: float) -> float:
        """Invert the equilibrium (3.28) for δ (what an estimator derives from its σ)."""
        return float(coordinate_from_stress(self.q, sigma, 0.0, 0.0, 0.0, 0.0, 0.0))


def measure_vwire(rig, rng: np.random.Generator, truth: dict) -> dict:
    """The V-wire rig's channels: the divider, the laser (δ = 25 mm/V (V_out - V_i), Eq.
    3.50, zeroed at rest) and a thermocouple (a first-order lag and noise)."""
    n = truth["v_total"].size
    cols = sensors.measure_divider(rig, rng, truth["v_total"], truth["r"])
    noise_l = rng.standard_normal(n) * rig.laser_noise_V
    noise_tc = rng.standard_normal(n) * rig.thermocouple_noise_K
    laser = sensors.quantize(rig.laser_zero_V + truth["x"] * 1e3 / rig.laser_gain_mm_per_V
                             + noise_l, 10.0, rig.adc_bits)
    cols["v_laser_V"] = laser
    cols["measured_delta_m"] = (rig.laser_gain_mm_per_V
                                * sensors.zeroed(laser, truth["sample_rate_Hz"]) * 1e-3)
    cols["measured_temperature_K"] = truth["temperature_lagged"] + noise_tc
    return cols


VWIRE = register_system(SystemSpec(
    name="v-wire", aliases=("L", "linear"), actuator=VWireActuator,
    default_preset="wire-table4.3", preset_group="v_wire", coordinate=DISPLACEMENT,
    measure=measure_vwire,
    sensor_roles={"displacement": ("measured_delta_m", "length")},
    case_tag="L", case_protocols={"PH": "partial-heating", "PC": "partial-cooling"},
    case_romans=("I", "II", "III", "IV", "V", "VI", "VII", "VIII", "IX"),
    process_noise_temperature_K=0.01, sensor_name="laser", label="V-wire",
    plain_pf_temperature_noise_K=0.05,  # the EKF's (D45)
    # between the matrix's heating peaks (17-14 V) and cooling dips (12.5-9.5 V)
    calibration_levels={"partial_peak_v": 16.0, "partial_dip_v": 11.75},
    description="the spring-biased V-shaped wire (Chs 3-4)"))
