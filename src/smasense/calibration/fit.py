"""Bounded nonlinear least squares with an identifiability analysis (docs/calibration.md,
docs/decisions.md D29): what every calibration of smasense shares.

A fit works in scaled coordinates u, one per free parameter, where u = 1 is the
parameter's typical tolerance (1 K of a transformation temperature, 10 % of a modulus), so
that the Jacobian's columns are comparable and a standard error in u says how much the data
narrow the tolerance band. The residuals are scaled by the noise of their channel, so that
the sum of squares is a chi-square when the model is right; when it is not, the reduced
chi-square s² > 1 and the covariance s² (JᵀJ)⁻¹ widens with it.

Identifiability: a parameter is kept free when the data pin it to a small part of its
tolerance (its standard error in u below ``SD_LIMIT``) jointly with the others; the rest are
removed one at a time, the least determined first (largest standard error given the others),
and fixed at their base values. The singular values of the scaled Jacobian of every
candidate are reported beside it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

SD_LIMIT = 0.3  # a free parameter's standard error, in units of its tolerance (u), at most
RCOND = 1e-9  # singular values below this times the largest are zero (exact confounding)
FAILED_RESIDUAL = 1e3  # each scaled residual of a trial the model cannot run (rejected)


@dataclass(frozen=True)
class FreeParameter:
    """A preset key as a fit coordinate u.

    ``kind``: "factor" (value = base (1 + scale u)), "offset" (value = base + scale u, a
    temperature in K) or "log" (value = base exp(scale u), an exponent). ``lo``, ``hi``:
    bounds of u.
    """

    key: str
    kind: str
    scale: float
    lo: float = -3.0
    hi: float = 3.0
    unit: str = "K"  # of an offset's scale
    tied: tuple[str, ...] = ()  # keys that take the same value (one shared expansion)

    def value(self, base: float, u: float) -> float:
        if self.kind == "offset":
            return base + self.scale * u
        if self.kind == "log":
            return base * math.exp(self.scale * u)
        return base * (1.0 + self.scale * u)

    def slope(self, base: float, u: float) -> float:
        """d value / d u (for standard errors in the key's unit)."""
        if self.kind == "offset":
            return self.scale
        if self.kind == "log":
            return base * self.scale * math.exp(self.scale * u)
        return base * self.scale

    def u_of(self, base: float, value: float) -> float:
        if self.kind == "offset":
            return (value - base) / self.scale
        if self.kind == "log":
            return math.log(value / base) / self.scale
        return (value / base - 1.0) / self.scale

    @property
    def tolerance(self) -> str:
        """What u = 1 means, in words."""
        if self.kind == "offset":
            return f"{self.scale:g} {self.unit}"
        return f"{100 * self.scale:g} %"


@dataclass
class Analysis:
    """The linearised statistics at a fit: in u, for the parameters ``keys``."""

    keys: list[str]
    jacobian: np.ndarray
    residuals: np.ndarray
    singular_values: np.ndarray
    covariance_u: np.ndarray
    reduced_chi2: float
    dof: int

    @property
    def sd_u(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.covariance_u), 0.0))

    @property
    def correlation(self) -> np.ndarray:
        sd = self.sd_u
        with np.errstate(invalid="ignore", divide="ignore"):
            c = self.covariance_u / np.outer(sd, sd)
        c[~np.isfinite(c)] = 0.0
        np.fill_diagonal(c, 1.0)
        return c


def analyse(keys: Sequence[str], jac: np.ndarray, res: np.ndarray) -> Analysis:
    """Covariance s² (JᵀJ)⁺ of the scaled coordinates; an exactly confounded direction
    (singular value below RCOND of the largest) gets an infinite variance."""
    m, n = jac.shape
    dof = max(m - n, 1)
    s2 = float(res @ res) / dof
    if n == 0:
        return Analysis([], jac, res, np.zeros(0), np.zeros((0, 0)), s2, dof)
    _, sv, vt = np.linalg.svd(jac, full_matrices=False)
    big = sv > RCOND * sv[0] if sv.size and sv[0] > 0 else np.zeros(sv.size, bool)
    inv = np.zeros_like(sv)
    inv[big] = 1.0 / sv[big] ** 2
    cov = (vt.T * inv) @ vt * max(s2, 1e-300)
    if not big.all():
        # a direction the data cannot see: every parameter in it is unknown
        for k in np.flatnonzero(~big):
            cov[np.abs(vt[k]) > 1e-6, np.abs(vt[k]) > 1e-6] = np.inf
    return Analysis(list(keys), jac, res, sv, cov, s2, dof)


def select_identifiable(keys: Sequence[str], jac: np.ndarray, res: np.ndarray,
                        sd_limit: float = SD_LIMIT, keep: Sequence[str] = ()) -> tuple[
        list[str], dict[str, float]]:
    """The keys the data pin to within ``sd_limit`` jointly; the others with the standard
    error (in u) each had when it was removed, least determined first. ``keep``: never
    removed (the user's explicit free set)."""
    free = list(keys)
    dropped: dict[str, float] = {}
    while free:
        cols = [keys.index(k) for k in free]
        a = analyse(free, jac[:, cols], res)
        sd = a.sd_u
        order = [i for i in np.argsort(-sd) if free[i] not in keep]
        if not order or sd[order[0]] <= sd_limit:
            break
        worst = order[0]
        dropped[free[worst]] = float(sd[worst])
        del free[worst]
    return free, dropped


@dataclass
class LocalFit:
    u: np.ndarray
    cost: float
    evaluations: int
    jacobian: np.ndarray
    residuals: np.ndarray
    status: str


def local_fit(residual: Callable[[np.ndarray], np.ndarray], params: Sequence[FreeParameter],
              u0: np.ndarray, max_nfev: int | None = None,
              callback: Callable[[int], None] | None = None) -> LocalFit:
    """Bounded trust-region reflective least squares from ``u0`` (scipy ``trf``)."""
    lo = np.array([p.lo for p in params], float)
    hi = np.array([p.hi for p in params], float)
    u0 = np.clip(np.asarray(u0, float), lo + 1e-9, hi - 1e-9)
    calls = [0]

    def fun(u):
        calls[0] += 1
        if callback is not None:
            callback(calls[0])
        return residual(u)

    if len(params) == 0:
        r = fun(u0)
        return LocalFit(u0, 0.5 * float(r @ r), 1, np.zeros((r.size, 0)), r, "nothing free")
    sol = least_squares(fun, u0, bounds=(lo, hi), method="trf", x_scale=1.0,
                        diff_step=1e-4, xtol=1e-10, ftol=1e-10, gtol=1e-10,
                        max_nfev=max_nfev or 60 * (len(params) + 1))
    return LocalFit(sol.x, float(sol.cost), calls[0], sol.jac, sol.fun, sol.message)


@dataclass
class FitSummary:
    """What a calibration writes: values, standard errors and the identifiability report."""

    values: dict[str, float]
    std_errors: dict[str, float]
    fixed: dict[str, float]
    not_identifiable: dict[str, float]  # key -> its standard error in u when it was dropped
    correlation: np.ndarray
    singular_values: np.ndarray
    reduced_chi2: float
    cost: float
    evaluations: int
    extra: dict = field(default_factory=dict)
