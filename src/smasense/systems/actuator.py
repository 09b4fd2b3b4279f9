"""What every actuator system shares: the frozen record built from a preset, the initial
state vector, and the simulation over per-step inputs with an error naming the failed step.
A system adds its ``from_preset`` (geometry into ``q``) and what its coordinate means."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .. import thermal
from ..errors import ReturnMappingError
from ..material import Material
from ..material import kernels as K
from ..parameters import Preset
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
