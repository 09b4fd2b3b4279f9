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

from .. import thermal
from ..errors import ParameterError
from ..material import Material
from ..material import kernels as K
from ..parameters import Preset, load_preset
from .actuator import Actuator, initial_state_vector
from .coupled import (
    INPUT_TOTAL,
    INPUT_WIRE,
    KIND_VWIRE,
    NQ,
    Q_AF,
    Q_AREA,
    Q_ASURF,
    Q_CVA,
    Q_CVM,
    Q_D1,
    Q_D2,
    Q_DIAM,
    Q_F0,
    Q_H0,
    Q_H1,
    Q_HOFF,
    Q_KIND,
    Q_KS,
    Q_L0,
    Q_LATENT,
    Q_LWIRE,
    Q_R0,
    Q_RA0,
    Q_RA1,
    Q_RM0,
    Q_RM1,
    Q_TA,
    Q_TOL_D,
    Q_TOL_SIG,
    Q_TOL_T,
    Q_VOL,
    coordinate_from_stress,
)

__all__ = ["INPUT_TOTAL", "INPUT_WIRE", "VWireActuator"]


@dataclass(frozen=True)
class VWireActuator(Actuator):
    """The V-wire actuator built from a preset: material, geometry, heat and resistance."""

    LABEL = "V-wire"
    COORDINATE = ("delta", "m")
    REQUIRED = ("wire_diameter_m", "wire_length_m", "spring_stiffness_N_per_m",
                "initial_stress_Pa", "initial_temperature_K", "D1_m", "h0_W_per_m2K",
                "h1_W_per_m2K3", "cv_A_J_per_m3K", "cv_M_J_per_m3K", "rho_A0_ohm_m",
                "rho_M0_ohm_m", "density_kg_per_m3")

    @classmethod
    def from_preset(
        cls,
        preset: str | Preset = "wire-table4.3",
        ambient_temperature: float | None = None,
        series_resistor: float = 5.0,
        model: str = "modified",
        hardening: str | None = None,
        yield_function: str | None = None,
        overrides: dict | None = None,
        tolerances: tuple[float, float, float, float] = (1e-8, 1e-9, 1.0, 1e-13),
    ) -> VWireActuator:
        """``tolerances``: return mapping (MPa of driving stress), heat balance (K),
        equilibrium (Pa) and the δ correction that ends the iteration (m); the defaults are
        those of the simulated truth."""
        pre = load_preset(preset, overrides)
        pre.require(cls.REQUIRED, "the V-wire actuator")
        mat = Material.from_preset(pre, model, hardening, yield_function,
                                   tolerance=tolerances[0])
        c = mat.constants
        d = pre["wire_diameter_m"]
        area = math.pi * d * d / 4.0
        length = pre["wire_length_m"]
        l_i = 0.5 * length
        d1 = pre["D1_m"]
        d2 = math.sqrt(l_i * l_i - d1 * d1)
        t_i = pre["initial_temperature_K"]
        sigma_i = pre["initial_stress_Pa"]
        t_a = t_i if ambient_temperature is None else float(ambient_temperature)
        if not t_a > 0:
            raise ParameterError("ambient_temperature_K", None, f"must be > 0 K, got {t_a:g}")
        # fully detwinned martensite under the initial stress fixes the initial strain and
        # hence the unstretched half length L0 = L_i / (1 + ε_i)
        s_mat = mat.initial_state(t_i, xi=1.0, stress=sigma_i)
        l0 = l_i / (1.0 + s_mat[K.S_EPS])
        scale = pre.get("h_temperature_scale", "celsius")
        q = np.zeros(NQ)
        q[Q_KIND] = KIND_VWIRE
        q[Q_LWIRE] = 2.0 * l0
        q[Q_L0], q[Q_D1], q[Q_D2] = l0, d1, d2
        q[Q_AREA], q[Q_DIAM] = area, d
        q[Q_ASURF] = math.pi * d * length
        q[Q_VOL] = area * length
        q[Q_KS] = pre["spring_stiffness_N_per_m"]
        q[Q_F0] = 2.0 * sigma_i * area * d1 / l_i
        q[Q_H0], q[Q_H1] = pre["h0_W_per_m2K"], pre["h1_W_per_m2K3"]
        q[Q_HOFF] = thermal.CELSIUS_OFFSET if scale == "celsius" else 0.0
        q[Q_CVA], q[Q_CVM] = pre["cv_A_J_per_m3K"], pre["cv_M_J_per_m3K"]
        q[Q_LATENT] = pre.get("latent_heat_J_per_kg", 0.0) * pre["density_kg_per_m3"]
        q[Q_TA] = t_a
        q[Q_RA0], q[Q_RA1] = pre["rho_A0_ohm_m"], pre.get("rho_A1_ohm_m_per_K", 0.0)
        q[Q_RM0], q[Q_RM1] = pre["rho_M0_ohm_m"], pre.get("rho_M1_ohm_m_per_K", 0.0)
        q[Q_AF] = c.A_f
        q[Q_R0] = series_resistor
        q[Q_TOL_T] = tolerances[1]
        q[Q_TOL_SIG] = tolerances[2]
        q[Q_TOL_D] = tolerances[3]
        q.setflags(write=False)
        return cls(mat, pre, q, initial_state_vector(q, s_mat, 0.0, t_i))

    def delta_from_stress(self, sigma: float) -> float:
        """Invert the equilibrium (3.28) for δ (what an estimator derives from its σ)."""
        return float(coordinate_from_stress(self.q, sigma, 0.0, 0.0, 0.0, 0.0, 0.0))
