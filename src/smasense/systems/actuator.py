"""What every actuator system shares: the frozen record built from a preset, the initial
state vector, and the simulation over per-step inputs with an error naming the failed step.
A system adds its ``from_preset`` (geometry into ``q``) and what its coordinate means."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .. import thermal
from ..errors import ParameterError, ReturnMappingError
from ..material import Material
from ..material import kernels as K
from ..parameters import Preset, load_preset
from . import coupled as C


@dataclass(frozen=True)
class Actuator:
    """An actuator: its material, preset, the packed parameters ``q`` of
    :mod:`~smasense.systems.coupled` and the initial state (read-only arrays)."""

    material: Material
    preset: Preset
    q: np.ndarray
    initial_state: np.ndarray

    LABEL: ClassVar[str] = "actuator"     # in error messages
    COORDINATE: ClassVar[tuple[str, str]] = ("x", "")  # the generalised coordinate and unit
    SYSTEM: ClassVar[str] = ""  # the registry's name, set by ``register_system``
    DEFAULT_PRESET: ClassVar[str] = "wire-table4.3"
    REQUIRED: ClassVar[tuple[str, ...]] = ()  # preset keys the system needs

    @classmethod
    def from_preset(cls, preset: str | Preset | None = None,
                    ambient_temperature: float | None = None, series_resistor: float = 5.0,
                    model: str = "modified", hardening: str | None = None,
                    yield_function: str | None = None, overrides: dict | None = None,
                    tolerances: tuple[float, float, float, float] = (1e-8, 1e-9, 1.0, 1e-13)):
        """The actuator of a preset (default: the system's own).

        ``tolerances``: return mapping (MPa of driving stress), heat balance (K), the
        mechanism's equilibrium or equation of motion (Pa of wire stress) and the
        correction of the coordinate that ends the iteration (m or rad); the defaults are
        those of the simulated truth. A system implements :meth:`_pack`.
        """
        pre = load_preset(cls.DEFAULT_PRESET if preset is None else preset, overrides)
        pre.require(cls.REQUIRED, f"the {cls.LABEL}")
        mat = Material.from_preset(pre, model, hardening, yield_function,
                                   tolerance=tolerances[0])
        return cls._pack(pre, mat, ambient(pre, ambient_temperature), series_resistor,
                         tolerances)

    @classmethod
    def _pack(cls, pre: Preset, mat: Material, ambient_temperature: float,
              series_resistor: float, tolerances) -> Actuator:
        """Pack the system's geometry into ``q`` (one of the mechanism kinds of
        :mod:`~smasense.systems.coupled`, and :func:`pack_wire`) and build the actuator."""
        raise NotImplementedError

    @property
    def p(self) -> np.ndarray:
        return self.material.p

    @property
    def ambient_temperature(self) -> float:
        return float(self.q[C.Q_TA])

    def simulate(self, volts: np.ndarray, dt: float, air_speed: np.ndarray | None = None,
                 h_scale: np.ndarray | None = None, mode: int = C.INPUT_TOTAL,
                 initial_state: np.ndarray | None = None) -> np.ndarray:
        """States after each step for the given per-step inputs (row 0: the initial state)."""
        volts = np.ascontiguousarray(volts, dtype=float)
        n = volts.size
        air = np.zeros(n) if air_speed is None else np.ascontiguousarray(air_speed, float)
        hg = np.full(n, np.nan) if h_scale is None else np.ascontiguousarray(h_scale, float)
        s0 = self.initial_state if initial_state is None else initial_state
        states, status, k = C.simulate_system(self.p, self.q, np.array(s0, dtype=float),
                                              volts, air, hg, float(dt), mode)
        if status < 0:
            name, unit = self.COORDINATE
            raise ReturnMappingError(
                f"{self.LABEL} step {k} (t = {k * dt:.4g} s, V = {volts[k]:.4g} V) did not "
                f"converge (code {status}) from T = {states[k, K.S_T]:.6g} K, "
                f"sigma = {states[k, K.S_SIG]:.6g} Pa, xi = {states[k, K.S_XI]:.6g}, "
                f"{name} = {states[k, C.W_X]:.6g} {unit}")
        return states


def pack_wire(q: np.ndarray, pre: Preset, mat: Material, installed_length: float,
              unstretched_length: float, ambient_temperature: float, series_resistor: float,
              tolerances) -> None:
    """Fill the slots every system shares: the wire (its cross-section, the surface and
    volume of the installed wire, the unstretched length of the resistance), convection
    (3.11), heat capacities and latent heat times the density (D4), the ambient, the
    resistivities (4.9), (4.10), the series resistor and the solver's tolerances."""
    d = pre["wire_diameter_m"]
    area = math.pi * d * d / 4.0
    q[C.Q_AREA], q[C.Q_DIAM] = area, d
    q[C.Q_ASURF] = math.pi * d * installed_length
    q[C.Q_VOL] = area * installed_length
    q[C.Q_LWIRE] = unstretched_length
    q[C.Q_H0], q[C.Q_H1] = pre["h0_W_per_m2K"], pre["h1_W_per_m2K3"]
    scale = pre.get("h_temperature_scale", "celsius")
    q[C.Q_HOFF] = thermal.CELSIUS_OFFSET if scale == "celsius" else 0.0
    q[C.Q_CVA], q[C.Q_CVM] = pre["cv_A_J_per_m3K"], pre["cv_M_J_per_m3K"]
    q[C.Q_LATENT] = pre.get("latent_heat_J_per_kg", 0.0) * pre["density_kg_per_m3"]
    q[C.Q_TA] = ambient_temperature
    q[C.Q_RA0], q[C.Q_RA1] = pre["rho_A0_ohm_m"], pre.get("rho_A1_ohm_m_per_K", 0.0)
    q[C.Q_RM0], q[C.Q_RM1] = pre["rho_M0_ohm_m"], pre.get("rho_M1_ohm_m_per_K", 0.0)
    q[C.Q_AF] = mat.constants.A_f
    q[C.Q_R0] = series_resistor
    q[C.Q_TOL_T], q[C.Q_TOL_SIG], q[C.Q_TOL_D] = tolerances[1:]


def ambient(pre: Preset, ambient_temperature: float | None) -> float:
    """The ambient temperature: given, or the preset's initial temperature."""
    t_a = pre["initial_temperature_K"] if ambient_temperature is None else float(
        ambient_temperature)
    if not t_a > 0:
        raise ParameterError("ambient_temperature_K", None, f"must be > 0 K, got {t_a:g}")
    return t_a


def initial_state_vector(q: np.ndarray, s_mat: np.ndarray, x0: float,
                         temperature: float) -> np.ndarray:
    """The read-only system state at rest: material state ``s_mat`` (full martensite),
    coordinate ``x0`` (also the previous step's), resistance and natural convection."""
    s0 = np.zeros(C.NW)
    s0[: K.NS] = s_mat
    s0[C.W_X] = x0
    s0[C.W_XP] = x0
    s0[C.W_R] = C.resistance(q, 1.0, temperature, s_mat[K.S_EPS])[0]
    s0[C.W_H] = thermal.h_natural(q[C.Q_H0], q[C.Q_H1], temperature, q[C.Q_HOFF])[0]
    s0.setflags(write=False)
    return s0
