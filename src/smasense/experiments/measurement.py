"""The rig's measurement chain (Sec. 3.8, Figs 3.12-3.13).

- the supply puts V_t across the wire in series with R0 = 5 Ω; the DAQ (NI 9219) samples
  V_t and the drop V_r across R0 on two channels, each with Gaussian noise and the ADC's
  quantisation (range / 2^bits);
- the rig derives the wire's resistance and voltage the way the study does:
  R_sma = R0 (V_t - V_r) / V_r (3.51) and V_SMA = V_t - V_r;
- the laser displacement sensor gives a voltage, δ = 25 mm/V · (V_out - V_i) (3.50), with
  V_i the mean reading over the first 0.5 s at rest;
- a fine thermocouple reads the wire temperature with a first-order lag and noise.
"""

from __future__ import annotations

import numpy as np

from .scenario import Rig


def quantize(values: np.ndarray, full_range: float, bits: int) -> np.ndarray:
    """Round to the ADC's step over ±full_range and clip to the range."""
    lsb = 2.0 * full_range / 2**bits
    return np.clip(np.round(values / lsb) * lsb, -full_range, full_range)


def divider_voltages(v_total: np.ndarray, r_sma: np.ndarray, r0: float) -> np.ndarray:
    """The true drop across R0 for a supply voltage across wire + R0."""
    return v_total * r0 / (r0 + r_sma)


def resistance_from_channels(v_t: np.ndarray, v_r: np.ndarray, r0: float) -> np.ndarray:
    """Eq. (3.51): R_sma = R0 (V_t - V_r) / V_r."""
    return r0 * (v_t - v_r) / v_r


def first_order_lag(signal: np.ndarray, dt: float, tau: float) -> np.ndarray:
    """Exact discretisation of a first-order lag (sensor time constant tau)."""
    if tau <= 0:
        return signal.copy()
    a = np.exp(-dt / tau)
    out = np.empty_like(signal)
    acc = signal[0]
    for i, x in enumerate(signal):
        acc = x + (acc - x) * a
        out[i] = acc
    return out


def measure(rig: Rig, rng: np.random.Generator, v_total: np.ndarray, r_true: np.ndarray,
            delta_true: np.ndarray, temp_lagged: np.ndarray, sample_rate: float) -> dict:
    """Sample every channel; returns the run-file columns the rig produces."""
    n = v_total.size
    v_r_true = divider_voltages(v_total, r_true, rig.series_resistor_ohm)
    noise_t = rng.standard_normal(n) * rig.v_total_noise_V
    noise_r = rng.standard_normal(n) * rig.v_r0_noise_V
    noise_l = rng.standard_normal(n) * rig.laser_noise_V
    noise_tc = rng.standard_normal(n) * rig.thermocouple_noise_K
    v_t = quantize(v_total + noise_t, rig.v_total_range_V, rig.adc_bits)
    v_r = quantize(v_r_true + noise_r, rig.v_r0_range_V, rig.adc_bits)
    laser = quantize(rig.laser_zero_V + delta_true * 1e3 / rig.laser_gain_mm_per_V + noise_l,
                     10.0, rig.adc_bits)
    n0 = max(1, int(round(0.5 * sample_rate)))
    v_i = laser[:n0].mean()
    with np.errstate(divide="ignore", invalid="ignore"):
        r_sma = np.where(v_r > 0, resistance_from_channels(v_t, v_r, rig.series_resistor_ohm),
                         np.nan)
    return {
        "v_total_V": v_t,
        "v_r0_V": v_r,
        "v_sma_V": v_t - v_r,
        "r_sma_ohm": r_sma,
        "v_laser_V": laser,
        "measured_delta_m": rig.laser_gain_mm_per_V * (laser - v_i) * 1e-3,
        "measured_temperature_K": temp_lagged + noise_tc,
    }


def resistance_noise_std(rig: Rig, v_t: np.ndarray, v_r: np.ndarray) -> np.ndarray:
    """Standard deviation of R_sma from the two channels' noise (first-order propagation).

    dR/dV_t = R0 / V_r, dR/dV_r = -R0 V_t / V_r²: the resistance is far noisier at low
    current, which an estimator's measurement model must know.
    """
    r0 = rig.series_resistor_ohm
    a = r0 / v_r * rig.v_total_noise_V
    b = r0 * v_t / v_r**2 * rig.v_r0_noise_V
    return np.sqrt(a * a + b * b)
