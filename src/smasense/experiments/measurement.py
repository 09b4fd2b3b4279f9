"""The rig's measurement chain (Sec. 3.8, Figs 3.12-3.13).

- the supply puts V_t across the wire in series with R0 = 5 Ω; the DAQ (NI 9219) samples
  V_t and the drop V_r across R0 on two channels, each with Gaussian noise and the ADC's
  quantisation (range / 2^bits);
- the rig derives the wire's resistance and voltage the way the study does:
  R_sma = R0 (V_t - V_r) / V_r (3.51) and V_SMA = V_t - V_r;
- the laser displacement sensor gives a voltage, δ = 25 mm/V · (V_out - V_i) (3.50), with
  V_i the mean reading over the first 0.5 s at rest;
- a fine thermocouple reads the wire temperature with a first-order lag and noise;
- the manipulator's rotary encoder gives 0.5-4.5 V over 0-320°, θ = 80 (V_out - V_i) in
  degrees (5.28), with V_i the mean reading over the first 0.5 s at rest (so the measured
  angle is relative to θ_0, to which it is added back); its force sensor gives the force
  along the wire (F_z of the calibrated 6-axis sensor) with noise.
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


def measure_divider(rig: Rig, rng: np.random.Generator, v_total: np.ndarray,
                    r_true: np.ndarray) -> dict:
    """The two divider channels and what the rig derives from them (3.51)."""
    n = v_total.size
    v_r_true = divider_voltages(v_total, r_true, rig.series_resistor_ohm)
    noise_t = rng.standard_normal(n) * rig.v_total_noise_V
    noise_r = rng.standard_normal(n) * rig.v_r0_noise_V
    v_t = quantize(v_total + noise_t, rig.v_total_range_V, rig.adc_bits)
    v_r = quantize(v_r_true + noise_r, rig.v_r0_range_V, rig.adc_bits)
    with np.errstate(divide="ignore", invalid="ignore"):
        r_sma = np.where(v_r > 0, resistance_from_channels(v_t, v_r, rig.series_resistor_ohm),
                         np.nan)
    return {"v_total_V": v_t, "v_r0_V": v_r, "v_sma_V": v_t - v_r, "r_sma_ohm": r_sma}


def _zeroed(volts: np.ndarray, sample_rate: float) -> np.ndarray:
    """Reading minus its mean over the first 0.5 s at rest."""
    n0 = max(1, int(round(0.5 * sample_rate)))
    return volts - volts[:n0].mean()


def measure(rig: Rig, rng: np.random.Generator, v_total: np.ndarray, r_true: np.ndarray,
            delta_true: np.ndarray, temp_lagged: np.ndarray, sample_rate: float) -> dict:
    """The V-wire rig: divider, laser (3.50) and thermocouple."""
    n = v_total.size
    cols = measure_divider(rig, rng, v_total, r_true)
    noise_l = rng.standard_normal(n) * rig.laser_noise_V
    noise_tc = rng.standard_normal(n) * rig.thermocouple_noise_K
    laser = quantize(rig.laser_zero_V + delta_true * 1e3 / rig.laser_gain_mm_per_V + noise_l,
                     10.0, rig.adc_bits)
    cols["v_laser_V"] = laser
    cols["measured_delta_m"] = rig.laser_gain_mm_per_V * _zeroed(laser, sample_rate) * 1e-3
    cols["measured_temperature_K"] = temp_lagged + noise_tc
    return cols


def measure_manipulator(rig: Rig, rng: np.random.Generator, v_total: np.ndarray,
                        r_true: np.ndarray, theta_true: np.ndarray, theta0: float,
                        force_true: np.ndarray, sample_rate: float) -> dict:
    """The manipulator rig: divider, rotary encoder (5.28) and force sensor."""
    n = v_total.size
    cols = measure_divider(rig, rng, v_total, r_true)
    noise_e = rng.standard_normal(n) * rig.encoder_noise_V
    noise_f = rng.standard_normal(n) * rig.force_noise_N
    encoder = quantize(rig.encoder_zero_V + np.degrees(theta_true - theta0)
                       / rig.encoder_gain_deg_per_V + noise_e, 10.0, rig.adc_bits)
    cols["v_encoder_V"] = encoder
    cols["measured_theta_rad"] = theta0 + np.radians(rig.encoder_gain_deg_per_V
                                                     * _zeroed(encoder, sample_rate))
    cols["measured_force_N"] = force_true + noise_f
    return cols


def resistance_variance(r0: float, v_t, v_r, sd_total: float, sd_r0: float):
    """Var(R_sma) from the two channels' noise (first-order propagation of Eq. 3.51):
    dR/dV_t = R0 / V_r, dR/dV_r = -R0 V_t / V_r², so the resistance is far noisier at low
    current, which an estimator's measurement model must know. V_r is floored at 1e-12 V:
    an absurd sample yields a huge (finite or inf) variance, never a division error, and a
    filter then treats it as uninformative."""
    v_r = np.maximum(np.abs(v_r), 1e-12)
    with np.errstate(over="ignore"):
        a = r0 / v_r * sd_total
        b = r0 * v_t / v_r**2 * sd_r0
        return a * a + b * b


def resistance_noise_std(rig: Rig, v_t: np.ndarray, v_r: np.ndarray) -> np.ndarray:
    """Standard deviation of R_sma on a rig (:func:`resistance_variance`)."""
    return np.sqrt(resistance_variance(rig.series_resistor_ohm, v_t, v_r, rig.v_total_noise_V,
                                       rig.v_r0_noise_V))
