"""Model constants derived from the phase diagram (Sec. 2.4, Appendices A-C, D12–D18).

Every variant is calibrated on the same four points of the σ-T phase diagram (start and
finish of the forward and reverse transformation) and, for the modified model, on the two
partial-transformation start conditions 6 and 7 of Sec. 2.4. The constants are branch
specific: ρΔs0 = -C H with C = C_M on the forward branch and C = C_A on the reverse branch
(D15), and ρΔu0, a3, Y1 + a4 follow from it on each branch.

Notation used throughout (one branch b ∈ {forward, reverse}):

    Θ_b(σ, T, ξ) = σΛ + ½σ²ΔS + σΔα(T-T0) - ΔC_v[(T-T0) - T ln(T/T0)]
                   + ρΔs0_b T - ρΔu0_b - g_b(ξ) - a3_b                       (3.23)
    φ_forward = Θ_f - Y_f(ξ),   φ_reverse = -Θ_r - Y_r(ξ)                   (2.13)
    Y_f(ξ) = K_f + A_f(ξ_r) L_f(ξ)/L_f(ξ_r),   Y_r(ξ) = K_r + A_r(ξ_r) L_r(ξ)/L_r(ξ_r)

where g_b = ∂h_f/∂ξ - (a3 ± a4) is the shape of the hardening slope and K_b = Y1 + a4.
a4 cancels from every φ (D13); it is computed here only to report the Gibbs energy
continuity of condition 5. The amplitudes A_f = g_f(0) - g_f(ξ_r) and A_r = g_r(ξ_r) - g_r(1)
are the products Y2 ξ_r L_f(ξ_r) and Y3 (1-ξ_r) L_r(ξ_r) of Eqs (2.19), (2.21), (4.7): they
stay finite at ξ_r ∈ {0, 1}, where Y2 and Y3 themselves are 0/0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ParameterError
from ..parameters import HARDENING_KINDS, YIELD_KINDS, Preset
from . import kernels as K

MODELS = ("modified", "boyd-lagoudas", "branco")
DEFAULT_TOLERANCE = 1e-8  # on φ, in MPa of driving stress (φ / (H * 1 MPa))
DEFAULT_MAX_ITERATIONS = 100

_HARD_CODE = {
    "polynomial": K.HARD_POLYNOMIAL,
    "cosine": K.HARD_COSINE,
    "smooth": K.HARD_SMOOTH,
}
_YIELD_CODE = {
    "constant": K.YIELD_CONSTANT,
    "linear": K.YIELD_LINEAR,
    "exponential": K.YIELD_EXPONENTIAL,
    "branco": K.YIELD_BRANCO,
}


@dataclass(frozen=True)
class BranchConstants:
    """Constants of one transformation branch (forward A→M or reverse M→A)."""

    rho_ds0: float  # ρΔs0 = -C H [J/(m^3 K)]
    rho_du0: float  # ρΔu0 = ½ ρΔs0 (M_s + A_f) [J/m^3]
    a3: float  # [J/m^3]
    k: float  # Y1 + a4 [J/m^3]
    c: float  # coefficient of g(ξ) [J/m^3]
    n_a: float = 1.0  # smooth exponent on ξ
    n_b: float = 1.0  # smooth exponent on (1 - ξ)


@dataclass(frozen=True)
class MaterialConstants:
    """Everything the compiled return mapping needs, with the choices that produced it."""

    model: str
    hardening: str
    yield_function: str
    E_A: float
    E_M: float
    alpha_A: float
    alpha_M: float
    H: float
    T0: float
    delta_cv: float
    gamma: float
    M_f: float
    M_s: float
    A_s: float
    A_f: float
    C_M: float
    C_A: float
    calibration_stress: float
    forward: BranchConstants
    reverse: BranchConstants
    tolerance: float = DEFAULT_TOLERANCE
    max_iterations: int = DEFAULT_MAX_ITERATIONS
    # derived from the fields on first use; not an init field, so that a copy made with
    # dataclasses.replace never inherits the packing of the values it replaced
    _packed: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def S_A(self) -> float:
        return 1.0 / self.E_A

    @property
    def delta_S(self) -> float:
        return 1.0 / self.E_M - 1.0 / self.E_A

    def packed(self) -> np.ndarray:
        """The flat float64 array that the numba kernels read (layout ``kernels.P_*``): a
        writable copy, so that every kernel sees the one array type its per-particle copies
        have too (a read-only p would compile the whole model a second time, D32)."""
        if self._packed is not None:
            return self._packed.copy()
        p = np.zeros(K.NP)
        p[K.P_S_A] = 1.0 / self.E_A
        p[K.P_DS] = self.delta_S
        p[K.P_ALPHA_A] = self.alpha_A
        p[K.P_DALPHA] = self.alpha_M - self.alpha_A
        p[K.P_H] = self.H
        p[K.P_T0] = self.T0
        p[K.P_DCV] = self.delta_cv
        p[K.P_GAMMA] = self.gamma
        p[K.P_HARD] = _HARD_CODE[self.hardening]
        p[K.P_YIELD] = _YIELD_CODE[self.yield_function]
        p[K.P_TOL] = self.tolerance
        p[K.P_MAXIT] = self.max_iterations
        p[K.P_PHI_SCALE] = self.H * 1e6
        for base, b in ((K.P_FWD, self.forward), (K.P_REV, self.reverse)):
            p[base + K.B_RDS0] = b.rho_ds0
            p[base + K.B_RDU0] = b.rho_du0
            p[base + K.B_A3] = b.a3
            p[base + K.B_K] = b.k
            p[base + K.B_C] = b.c
            p[base + K.B_NA] = b.n_a
            p[base + K.B_NB] = b.n_b
        p.setflags(write=False)
        object.__setattr__(self, "_packed", p)
        return p.copy()

    # -- phase diagram ----------------------------------------------------------------------
    def phase_diagram(self, temperature: float) -> dict[str, float]:
        """Transformation stresses of the σ-T diagram at a temperature [Pa] (Sec. 2.4)."""
        t = temperature
        return {
            "sigma_Ms": self.C_M * (t - self.M_s),
            "sigma_Mf": self.C_M * (t - self.M_f),
            "sigma_As": self.C_A * (t - self.A_s),
            "sigma_Af": self.C_A * (t - self.A_f),
        }

    def transformation_temperatures(self, stress: float) -> dict[str, float]:
        """Transformation temperatures at a stress [K]: shifted by σ/C (Clausius-Clapeyron)."""
        return {
            "M_s": self.M_s + stress / self.C_M,
            "M_f": self.M_f + stress / self.C_M,
            "A_s": self.A_s + stress / self.C_A,
            "A_f": self.A_f + stress / self.C_A,
        }

    # -- hardening and yield, in plain Python (for reports and tests) ----------------------
    def hardening_slope(self, branch: str, xi: float) -> float:
        """g_b(ξ), the ξ-dependent part of ∂h_f/∂ξ."""
        b = self.forward if branch == "forward" else self.reverse
        kind = _HARD_CODE[self.hardening]
        return float(K.hardening_slope(kind, b.c, b.n_a, b.n_b, float(xi)))

    def hardening_energy(self, branch: str, xi: float) -> float:
        """The ξ-dependent part of h_f(ξ) exactly as Eqs (2.17), (4.6) and D12 write it."""
        b = self.forward if branch == "forward" else self.reverse
        if self.hardening == "polynomial":
            return 0.5 * b.c * xi * xi
        if self.hardening == "cosine":
            u = 2.0 * xi - 1.0
            return 0.5 * b.c * (math.pi * u - u * math.acos(u) + math.sqrt(max(0.0, 1 - u * u)))
        return b.c * (xi ** (b.n_a + 1) / (b.n_a + 1) + (1 - xi) ** (b.n_b + 1) / (b.n_b + 1))

    def yield_parameters(self, xi_r: float) -> dict[str, float]:
        """Y1, Y2, Y3 and a4 at a reversal ξ_r, in the study's notation [J/m^3].

        Y2 and Y3 are 0/0 at the major loop (ξ_r = 0 forward, ξ_r = 1 reverse); what enters
        the model are the finite products ``Y2_xi_r_L`` and ``Y3_1mxi_r_L``.
        """
        xi_r = float(xi_r)
        a_f = self.hardening_slope("forward", 0.0) - self.hardening_slope("forward", xi_r)
        a_r = self.hardening_slope("reverse", xi_r) - self.hardening_slope("reverse", 1.0)
        if self.yield_function in ("constant", "branco"):
            a_f = a_r = 0.0
        a4 = self.a4(xi_r)
        lf, lr = self._l_forward(xi_r), self._l_reverse(xi_r)
        out = {
            "a4": a4,
            "Y1_forward": self.forward.k - a4,
            "Y1_reverse": self.reverse.k - a4,
            "Y2_xi_r_L": a_f,
            "Y3_1mxi_r_L": a_r,
        }
        out["Y2"] = a_f / (xi_r * lf) if xi_r > 0 and lf > 0 else math.nan
        out["Y3"] = a_r / ((1 - xi_r) * lr) if xi_r < 1 and lr > 0 else math.nan
        return out

    def a4(self, xi_r: float) -> float:
        """a4 from the continuity of h_f at the reversal ξ_r (condition 5 of Sec. 2.4).

        h_f^fwd(ξ_r) = h_f^rev(ξ_r) with h_f^b = E_b(ξ) + (a3_b ± a4) ξ gives
        a4 = [E_r(ξ_r) - E_f(ξ_r) + (a3_r - a3_f) ξ_r] / (2 ξ_r).
        For the cosine form this is Eq. (A.14) with the sign of its square-root term
        corrected (the printed minus sign breaks the continuity it is derived from; see
        docs/material.md). At ξ_r -> 0 the limit is taken.
        """
        xi_r = max(float(xi_r), 1e-12)
        diff = self.hardening_energy("reverse", xi_r) - self.hardening_energy("forward", xi_r)
        return (diff + (self.reverse.a3 - self.forward.a3) * xi_r) / (2.0 * xi_r)

    def _l_forward(self, xi: float) -> float:
        if self.yield_function == "exponential":
            return math.expm1(self.gamma * (1 - xi))
        return 1 - xi

    def _l_reverse(self, xi: float) -> float:
        if self.yield_function == "exponential":
            return math.expm1(self.gamma * xi)
        return xi

    def describe(self) -> dict[str, float | str]:
        """Derived constants, for ``smasense params show --derived`` and reports."""
        out: dict[str, float | str] = {
            "model": self.model,
            "hardening": self.hardening,
            "yield_function": self.yield_function,
            "delta_S_per_Pa": self.delta_S,
            "calibration_stress_Pa": self.calibration_stress,
            "delta_cv_in_theta_J_per_m3K": self.delta_cv,
        }
        for name, b in (("forward", self.forward), ("reverse", self.reverse)):
            out[f"{name}.rho_ds0_J_per_m3K"] = b.rho_ds0
            out[f"{name}.rho_du0_J_per_m3"] = b.rho_du0
            out[f"{name}.a3_J_per_m3"] = b.a3
            out[f"{name}.Y1_plus_a4_J_per_m3"] = b.k
            out[f"{name}.hardening_coefficient_J_per_m3"] = b.c
        return out


def resolve_options(
    preset: Preset,
    model: str = "modified",
    hardening: str | None = None,
    yield_function: str | None = None,
) -> tuple[str, str, str]:
    """Check and complete the (model, hardening, yield) choice; errors name the option."""
    if model not in MODELS:
        raise ParameterError("model", model, f"unknown model; valid: {', '.join(MODELS)}")
    if hardening is not None and hardening not in HARDENING_KINDS:
        raise ParameterError(
            "hardening", hardening, f"unknown hardening; valid: {', '.join(HARDENING_KINDS)}"
        )
    if yield_function is not None and yield_function not in YIELD_KINDS:
        raise ParameterError(
            "yield_function", yield_function,
            f"unknown yield threshold; valid: {', '.join(YIELD_KINDS)}"
        )
    if model == "boyd-lagoudas":
        if yield_function not in (None, "constant"):
            raise ParameterError(
                "yield_function", yield_function,
                "the original Boyd-Lagoudas model has a constant threshold; the modified "
                "model has the linear and exponential ones",
            )
        return model, hardening or "polynomial", "constant"
    if model == "branco":
        if yield_function is not None:
            raise ParameterError(
                "yield_function", yield_function,
                "the Branco et al. reconstruction has its own threshold; a yield function "
                "applies to the modified model",
            )
        return model, hardening or preset.get("hardening", "cosine"), "branco"
    yf = yield_function or preset.get("yield_function", "exponential")
    if yf == "constant":
        raise ParameterError(
            "yield_function", yf,
            "a constant threshold is the original model: the model boyd-lagoudas"
        )
    return model, hardening or preset.get("hardening", "cosine"), yf


def derive_constants(
    preset: Preset,
    model: str = "modified",
    hardening: str | None = None,
    yield_function: str | None = None,
    *,
    tolerance: float = DEFAULT_TOLERANCE,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
) -> MaterialConstants:
    """Derive all model constants from a preset (Eqs 2.19, 2.21, 4.7 and D12)."""
    model, hardening, yield_function = resolve_options(preset, model, hardening, yield_function)
    v = preset
    M_f, M_s, A_s, A_f = v["M_f_K"], v["M_s_K"], v["A_s_K"], v["A_f_K"]
    C_M, C_A, H, T0 = v["C_M_Pa_per_K"], v["C_A_Pa_per_K"], v["H"], v["T0_K"]
    E_A, E_M = v["E_A_Pa"], v["E_M_Pa"]
    delta_S = 1.0 / E_M - 1.0 / E_A

    gamma = 1.0
    if yield_function == "exponential":
        preset.require(["gamma"], "the exponential yield threshold (2.20)")
        gamma = v["gamma"]
    n = (1.0, 1.0, 1.0, 1.0)
    if hardening == "smooth":
        preset.require(["n1", "n2", "n3", "n4"], "smooth hardening (4.6)")
        n = (v["n1"], v["n2"], v["n3"], v["n4"])

    delta_cv = 0.0
    if v.get("delta_cv_in_theta", False):
        preset.require(["cv_A_J_per_m3K", "cv_M_J_per_m3K"], "the Delta-C_v term of Theta")
        delta_cv = v["cv_M_J_per_m3K"] - v["cv_A_J_per_m3K"]

    # The ΔS terms the calibration neglects are met exactly at one stress σ_c:
    # a3 carries ½σ_c²ΔS. The study's choice (A.15, C.19) is the mean square of the
    # phase-diagram stresses at T0; a preset may name σ_c instead (calibration_stress_Pa).
    if "calibration_stress_Pa" in v:
        sigma_c_sq = v["calibration_stress_Pa"] ** 2
    else:
        s_ms, s_mf = C_M * (T0 - M_s), C_M * (T0 - M_f)
        s_as, s_af = C_A * (T0 - A_s), C_A * (T0 - A_f)
        if hardening == "smooth":
            sigma_c_sq = (s_ms**2 + s_af**2 + s_mf**2 + s_as**2) / 4.0
        else:
            sigma_c_sq = (s_ms**2 + s_af**2) / 2.0
    a3_ds = 0.5 * sigma_c_sq * delta_S

    def branch(c_slope: float, which: str) -> BranchConstants:
        rds0 = -c_slope * H
        rdu0 = 0.5 * rds0 * (M_s + A_f)
        if hardening == "smooth":
            a3 = rds0 * (-M_s + M_f + A_s - A_f) / 4.0 + a3_ds
            k = rds0 * (M_s + M_f - A_s - A_f) / 4.0
            if which == "forward":
                c, na, nb = 0.5 * rds0 * (M_f - M_s), n[0], n[1]  # ½ a1, a1 of (4.7)
            else:
                c, na, nb = 0.5 * rds0 * (A_s - A_f), n[2], n[3]  # ½ a2
            return BranchConstants(rds0, rdu0, a3, k, c, na, nb)
        a3 = a3_ds
        k = 0.5 * rds0 * (M_s - A_f)  # (A.13), and D12 for the polynomial form
        span = (M_s - M_f) if which == "forward" else (A_f - A_s)
        if hardening == "cosine":
            c = -rds0 * span / math.pi  # -ρΔs0 / a1, a1 = π / (M_s - M_f)  (A.7, A.11)
        else:
            c = -rds0 * span  # ρ b^M = -ρΔs0 (M_s - M_f), ρ b^A = -ρΔs0 (A_f - A_s)
        return BranchConstants(rds0, rdu0, a3, k, c)

    return MaterialConstants(
        model=model, hardening=hardening, yield_function=yield_function,
        E_A=E_A, E_M=E_M, alpha_A=v["alpha_A_per_K"], alpha_M=v["alpha_M_per_K"], H=H, T0=T0,
        delta_cv=delta_cv, gamma=gamma, M_f=M_f, M_s=M_s, A_s=A_s, A_f=A_f, C_M=C_M, C_A=C_A,
        calibration_stress=math.sqrt(sigma_c_sq),
        forward=branch(C_M, "forward"), reverse=branch(C_A, "reverse"),
        tolerance=tolerance, max_iterations=max_iterations,
    )
