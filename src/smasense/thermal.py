"""Heat transfer and resistivity of a thin SMA wire (Eqs 3.9-3.11, 4.8-4.10; D4, D10, D17).

- natural convection: h = h0 + h1 T², Eq. (3.11), with T in °C or K as the preset says
  (D17: the Table 4.3 constants are consistent with the rig only for T in °C);
- forced convection under the fan: a cylinder in cross-flow, Churchill-Bernstein correlation,
  air properties at the film temperature (D10). The fan's air speed per level is a
  property of the virtual rig, never of an estimator;
- mixed convection: Nu³ = Nu_natural³ + Nu_forced³ (Churchill's combination for assisting
  flows), i.e. h = (h_nat³ + h_forced³)^(1/3), so a stopped fan gives back h_nat exactly;
- resistivities: ρ_M = ρ_M0 + ρ_M1 (T - T_a), ρ_A = ρ_A0 + ρ_A1 (T - A_f), mixed linearly in ξ.

The compiled functions are used inside the systems' time-step kernels.
"""

from __future__ import annotations

import math

from numba import njit

CELSIUS_OFFSET = 273.15
P_ATM = 101325.0  # Pa
R_AIR = 287.05  # J/(kg K)
PRANDTL_AIR = 0.71


@njit(cache=True, inline="always")
def h_natural(h0, h1, temp, offset):
    """h0 + h1 T², T = temp - offset (offset 273.15 for the °C reading); and dh/dT."""
    tc = temp - offset
    return h0 + h1 * tc * tc, 2.0 * h1 * tc


@njit(cache=True)
def air_properties(film_temp):
    """(thermal conductivity [W/m K], kinematic viscosity [m^2/s]) of dry air at 1 atm.

    k: power-law fit to tabulated values 250-400 K (0.0263 W/m K at 300 K, within 1 %);
    μ: Sutherland's law (μ0 = 1.716e-5 Pa s at 273.15 K, S = 110.4 K); ρ = p / (R T).
    """
    t = film_temp
    k = 0.0263 * (t / 300.0) ** 0.84
    mu = 1.716e-5 * (t / 273.15) ** 1.5 * (273.15 + 110.4) / (t + 110.4)
    rho = P_ATM / (R_AIR * t)
    return k, mu / rho


@njit(cache=True)
def h_forced_cylinder(air_speed, diameter, wire_temp, ambient_temp):
    """Churchill-Bernstein h [W/m^2 K] of a cylinder in cross-flow (0 for still air)."""
    if air_speed <= 0.0:
        return 0.0
    film = 0.5 * (wire_temp + ambient_temp)
    k, nu = air_properties(film)
    re = air_speed * diameter / nu
    pr = PRANDTL_AIR
    nusselt = 0.3 + (0.62 * math.sqrt(re) * pr ** (1.0 / 3.0)) / (
        (1.0 + (0.4 / pr) ** (2.0 / 3.0)) ** 0.25
    ) * (1.0 + (re / 282000.0) ** 0.625) ** 0.8
    return nusselt * k / diameter


@njit(cache=True, inline="always")
def h_mixed(h_nat, dh_nat, h_forced):
    """(h, dh/dT) of mixed convection, Nu³ = Nu_nat³ + Nu_forced³ (h_forced held fixed)."""
    if h_forced <= 0.0:
        return h_nat, dh_nat
    total = (h_nat**3 + h_forced**3) ** (1.0 / 3.0)
    return total, dh_nat * (h_nat / total) ** 2


@njit(cache=True, inline="always")
def resistivity(xi, temp, rho_a0, rho_a1, rho_m0, rho_m1, a_f, t_ambient):
    """(ρ, ∂ρ/∂ξ, ∂ρ/∂T) of Eqs (3.38), (4.9), (4.10) [ohm m]."""
    rho_m = rho_m0 + rho_m1 * (temp - t_ambient)
    rho_a = rho_a0 + rho_a1 * (temp - a_f)
    rho = rho_a + xi * (rho_m - rho_a)
    return rho, rho_m - rho_a, rho_a1 + xi * (rho_m1 - rho_a1)
