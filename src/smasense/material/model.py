"""The material point: one object that holds the constants and updates states.

>>> from smasense.material import Material
>>> m = Material.from_preset("branco-table2.1", model="modified", hardening="cosine")
>>> s = m.initial_state(temperature=295.0)
>>> s2, tangent, branch = m.update_strain(s, 0.02, 295.0)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ReturnMappingError
from ..parameters import Preset, load_preset
from . import kernels as K
from .constants import MaterialConstants, derive_constants

BRANCH_NAMES = {K.ELASTIC: "elastic", K.FORWARD: "forward", K.REVERSE: "reverse"}


def describe_state(state: np.ndarray) -> str:
    s = state
    return (
        f"sigma={s[K.S_SIG]:.6g} Pa, xi={s[K.S_XI]:.6g}, eps_t={s[K.S_EPS_T]:.6g}, "
        f"xi_r={s[K.S_XI_R]:.6g}, last direction={int(s[K.S_DIR])}, eps={s[K.S_EPS]:.6g}, "
        f"T={s[K.S_T]:.6g} K"
    )


def _raise_for(status: int, state: np.ndarray, drive: str, value: float, temperature: float):
    what = "did not converge" if status == K.ERR_NO_CONVERGENCE else "got invalid input"
    raise ReturnMappingError(
        f"return mapping {what} at {drive}={value:.6g}, T={temperature:.6g} K from state "
        f"[{describe_state(state)}]"
    )


@dataclass(frozen=True)
class Material:
    """A 1-D SMA material model: preset + variant (model, hardening, yield threshold)."""

    preset: Preset
    constants: MaterialConstants

    @classmethod
    def from_preset(
        cls,
        preset: str | Preset = "wire-table4.3",
        model: str = "modified",
        hardening: str | None = None,
        yield_function: str | None = None,
        overrides: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> Material:
        p = load_preset(preset, overrides)
        return cls(p, derive_constants(p, model, hardening, yield_function, **kwargs))

    @property
    def p(self) -> np.ndarray:
        return self.constants.packed()

    @property
    def label(self) -> str:
        c = self.constants
        return f"{c.model} ({c.hardening} hardening, {c.yield_function} Y_f)"

    # -- states ---------------------------------------------------------------------------
    def initial_state(
        self, temperature: float, xi: float = 0.0, stress: float = 0.0, strain: float | None = None
    ) -> np.ndarray:
        """A state vector at rest. ξ = 0 counts as the end of a reverse branch (ξ_r = 1),
        ξ = 1 as the end of a forward branch (ξ_r = 0); an intermediate ξ has no history.

        Give either the stress (default 0) or the strain; the other follows from Eq. (3.19).
        """
        c = self.constants
        s = np.zeros(K.NS)
        s[K.S_XI] = xi
        s[K.S_EPS_T] = c.H * xi * (1.0 if stress >= 0 else -1.0)
        compliance = c.S_A + xi * c.delta_S
        alpha = c.alpha_A + xi * (c.alpha_M - c.alpha_A)
        thermal = alpha * (temperature - c.T0)
        if strain is not None:
            s[K.S_EPS] = strain
            s[K.S_SIG] = (strain - thermal - s[K.S_EPS_T]) / compliance
        else:
            s[K.S_SIG] = stress
            s[K.S_EPS] = compliance * stress + thermal + s[K.S_EPS_T]
        s[K.S_T] = temperature
        s[K.S_LAM] = c.H if stress >= 0 else -c.H
        if xi <= 0.0:
            s[K.S_DIR], s[K.S_XI_R] = -1.0, 1.0
        elif xi >= 1.0:
            s[K.S_DIR], s[K.S_XI_R] = 1.0, 0.0
        else:
            s[K.S_DIR], s[K.S_XI_R] = 0.0, xi
        return s

    # -- single updates (Python entry points; loops should call the kernels directly) ---
    def update_strain(self, state: np.ndarray, strain: float, temperature: float):
        """(state_n, ε, T) -> (state_{n+1}, [dσ/dε, dσ/dT, dξ/dε, dξ/dT], branch name)."""
        out = np.empty(K.NS)
        tan = np.empty(K.NT)
        st = K.update_strain(self.p, state, float(strain), float(temperature), out, tan)
        if st < 0:
            _raise_for(st, state, "strain", strain, temperature)
        return out, tan, BRANCH_NAMES[st]

    def update_stress(self, state: np.ndarray, stress: float, temperature: float):
        """(state_n, σ, T) -> (state_{n+1}, [dε/dσ, dε/dT, dξ/dσ, dξ/dT], branch name)."""
        out = np.empty(K.NS)
        tan = np.empty(K.NT)
        st = K.update_stress(self.p, state, float(stress), float(temperature), out, tan)
        if st < 0:
            _raise_for(st, state, "stress", stress, temperature)
        return out, tan, BRANCH_NAMES[st]

    def phi(self, state: np.ndarray, branch: str) -> float:
        """φ of the 'forward' or 'reverse' branch at a state (with its reversal history)."""
        return float(K.phi_of_state(self.p, state, branch == "forward"))
