"""Resampling schemes for particle filters, in a registry (as the ``particles`` library).

Each scheme maps normalised weights ``w`` (N,) and a ``numpy.random.Generator`` to N
ancestor indices. Multinomial is the scheme of Sec. 4.3.2; systematic, stratified and
residual resampling have lower variance for the same expected counts.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError


def _inverse_cdf(w: np.ndarray, u: np.ndarray) -> np.ndarray:
    cdf = np.cumsum(w)
    cdf[-1] = 1.0  # guard the rounding of the last partial sum
    return np.minimum(np.searchsorted(cdf, u, side="right"), w.size - 1)


def multinomial(w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Independent draws from the weights (Sec. 4.3.2)."""
    return _inverse_cdf(w, rng.random(w.size))


def systematic(w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One uniform offset, N evenly spaced points."""
    n = w.size
    return _inverse_cdf(w, (rng.random() + np.arange(n)) / n)


def stratified(w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One uniform draw in each of N equal strata."""
    n = w.size
    return _inverse_cdf(w, (rng.random(n) + np.arange(n)) / n)


def residual(w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """floor(N w_i) copies of each particle, the rest multinomial on the residuals."""
    n = w.size
    counts = np.floor(n * w).astype(np.int64)
    idx = np.repeat(np.arange(n), counts)
    rest = n - idx.size
    if rest > 0:
        res = n * w - counts
        res /= res.sum()
        idx = np.concatenate([idx, _inverse_cdf(res, rng.random(rest))])
    return idx


RESAMPLERS = {
    "multinomial": multinomial,
    "systematic": systematic,
    "stratified": stratified,
    "residual": residual,
}


def get_resampler(name: str):
    try:
        return RESAMPLERS[name]
    except KeyError:
        raise InputError("resampling", name,
                         f"unknown scheme; valid: {', '.join(RESAMPLERS)}") from None
