"""The rig's measurement chain (Sec. 3.8, Figs 3.12-3.13): what every system's rig shares.

- the supply puts V_t across the wire in series with R0 = 5 Ω; the DAQ (NI 9219) samples
  V_t and the drop V_r across R0 on two channels, each with Gaussian noise and the ADC's
  quantisation (range / 2^bits);
- the rig derives the wire's resistance and voltage the way the study does:
  R_sma = R0 (V_t - V_r) / V_r (3.51) and V_SMA = V_t - V_r;
- a sensor read as a voltage is zeroed on its mean over the first 0.5 s at rest (the laser
  of Eq. 3.50, the encoder of Eq. 5.28), a thermocouple lags the wire (first order).

The sensors of one system (the V-wire's laser and thermocouple, the manipulator's encoder and
force sensor) are in that system's module. ``rig`` is any object with the fields of
:class:`smasense.experiments.scenario.Rig`.
"""

from __future__ import annotations

import math

import numpy as np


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


def measure_divider(rig, rng: np.random.Generator, v_total: np.ndarray,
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


def zeroed(volts: np.ndarray, sample_rate: float) -> np.ndarray:
    """Reading minus its mean over the first 0.5 s at rest."""
    n0 = max(1, int(round(0.5 * sample_rate)))
    return volts - volts[:n0].mean()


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


def sample_resistance_variance(r0: float, v_t: float, v_r: float, sd_total: float,
                               sd_r0: float) -> float:
    """:func:`resistance_variance` of one sample in plain floats, the same arithmetic (an
    estimator's per-sample path, where numpy's scalar machinery costs more than the sum)."""
    v_r = max(abs(v_r), 1e-12)
    a = r0 / v_r * sd_total
    # (a float's ** raises on overflow where numpy's gives inf)
    b = r0 * v_t / (v_r**2 if v_r < 1e150 else math.inf) * sd_r0
    return a * a + b * b


def resistance_noise_std(rig, v_t: np.ndarray, v_r: np.ndarray) -> np.ndarray:
    """Standard deviation of R_sma on a rig (:func:`resistance_variance`)."""
    return np.sqrt(resistance_variance(rig.series_resistor_ohm, v_t, v_r, rig.v_total_noise_V,
                                       rig.v_r0_noise_V))
