"""Uniaxial drivers: strain- or stress-controlled paths, with or without a temperature path.

A path is a list of turning points joined by straight segments, each cut into
``steps_per_segment`` equal steps. A drive (strain or stress) path and a temperature path
run together segment by segment; either may be a single value, which is then held.

>>> from smasense.material import Material, run_strain_path
>>> m = Material.from_preset("branco-table2.1", hardening="cosine")
>>> path = run_strain_path(m, [0.0, 0.09, 0.0], temperature=295.0)
>>> round(float(path.stress.max()) / 1e6)   # MPa at 9 % strain
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..errors import InputError, ReturnMappingError
from . import kernels as K
from .model import BRANCH_NAMES, Material, describe_state


def piecewise_path(points: Sequence[float], steps_per_segment: int) -> np.ndarray:
    """The values after each step along straight segments between turning points."""
    pts = np.asarray(points, dtype=float)
    if pts.size < 2:
        return np.empty(0)
    j = np.arange(1, steps_per_segment + 1) / steps_per_segment
    segs = [a + (b - a) * j for a, b in zip(pts[:-1], pts[1:], strict=True)]
    return np.concatenate(segs)


def _align(drive: Sequence[float], temps: Sequence[float], steps: int, drive_name: str):
    drive = [float(x) for x in drive]
    temps = [float(x) for x in temps]
    if not drive:
        raise InputError(f"{drive_name}_points", None, "needs at least one value")
    if not temps:
        raise InputError("temperature", None, "needs at least one value")
    if steps < 1:
        raise InputError("steps_per_segment", None, f"must be >= 1, got {steps}")
    if any(t <= 0 or not np.isfinite(t) for t in temps):
        raise InputError("temperature", None, "temperatures must be finite and > 0 K")
    if any(not np.isfinite(x) for x in drive):
        raise InputError(f"{drive_name}_points", None, "values must be finite")
    if len(drive) > 1 and len(temps) > 1 and len(drive) != len(temps):
        raise InputError(
            "temperature", None,
            f"has {len(temps)} points but the {drive_name} path has {len(drive)}; give the "
            "same number of turning points, or a single value to hold",
        )
    if len(drive) == 1 and len(temps) == 1:
        raise InputError(f"{drive_name}_points", None, "a path needs at least two points")
    n_seg = max(len(drive), len(temps)) - 1
    drive_pts = drive if len(drive) > 1 else drive * (n_seg + 1)
    temp_pts = temps if len(temps) > 1 else temps * (n_seg + 1)
    return (
        np.asarray(drive_pts),
        np.asarray(temp_pts),
        piecewise_path(drive_pts, steps),
        piecewise_path(temp_pts, steps),
    )


@dataclass(frozen=True)
class MaterialPath:
    """The result of a driver: one row per step, row 0 the initial state."""

    material: Material
    control: str
    states: np.ndarray
    branch: np.ndarray
    tangents: np.ndarray
    drive: np.ndarray
    temps: np.ndarray

    @property
    def strain(self) -> np.ndarray:
        return self.states[:, K.S_EPS]

    @property
    def stress(self) -> np.ndarray:
        return self.states[:, K.S_SIG]

    @property
    def temperature(self) -> np.ndarray:
        return self.states[:, K.S_T]

    @property
    def xi(self) -> np.ndarray:
        return self.states[:, K.S_XI]

    def branch_names(self) -> list[str]:
        return ["initial"] + [BRANCH_NAMES[int(b)] for b in self.branch[1:]]

    def to_frame(self) -> pd.DataFrame:
        s = self.states
        return pd.DataFrame(
            {
                "step": np.arange(s.shape[0]),
                "strain": s[:, K.S_EPS],
                "stress_Pa": s[:, K.S_SIG],
                "temperature_K": s[:, K.S_T],
                "xi": s[:, K.S_XI],
                "branch": self.branch_names(),
                "transformation_strain": s[:, K.S_EPS_T],
                "xi_r": s[:, K.S_XI_R],
            }
        )

    def transformation_starts(self, refine: bool = True) -> pd.DataFrame:
        """Each step where a transformation starts after an elastic step or a reversal.

        With ``refine`` the start is located inside its step by bisection on the step
        fraction (the state where the step stops being elastic), so the reported stress
        does not depend on the step size; otherwise it is the last state before ξ changed.
        """
        rows = []
        prev = K.ELASTIC
        p = self.material.p
        out = np.empty(K.NS)
        tan = np.empty(K.NT)
        strain_driven = self.control == "strain"
        for k in range(1, self.branch.size):
            b = int(self.branch[k])
            if b in (K.FORWARD, K.REVERSE) and b != prev:
                start = self.states[k - 1].copy()
                if refine:
                    x0, t0 = start[K.S_EPS if strain_driven else K.S_SIG], start[K.S_T]
                    x1, t1 = self.drive[k - 1], self.temps[k - 1]
                    lo, hi = 0.0, 1.0
                    for _ in range(60):
                        mid = 0.5 * (lo + hi)
                        st = K.material_update(p, self.states[k - 1], x0 + mid * (x1 - x0),
                                                t0 + mid * (t1 - t0), out, tan,
                                                bool(strain_driven), K.ANY)
                        if st == K.ELASTIC:
                            lo = mid
                            start[:] = out
                        else:
                            hi = mid
                rows.append(
                    {
                        "step": k,
                        "branch": BRANCH_NAMES[b],
                        "stress_Pa": start[K.S_SIG],
                        "strain": start[K.S_EPS],
                        "temperature_K": start[K.S_T],
                        "xi_at_start": start[K.S_XI],
                    }
                )
            prev = b
        return pd.DataFrame(
            rows, columns=["step", "branch", "stress_Pa", "strain", "temperature_K", "xi_at_start"]
        )


def _run(material: Material, s0: np.ndarray, drive: np.ndarray, temps: np.ndarray,
         control: str) -> MaterialPath:
    states, branch, tangents, n_done = K.run_path(
        material.p, s0, drive, temps, control == "strain"
    )
    if n_done <= drive.size:  # the kernel stopped at row n_done
        k = n_done
        raise ReturnMappingError(
            f"return mapping failed at step {k} ({control}={drive[k - 1]:.6g}, "
            f"T={temps[k - 1]:.6g} K) from state [{describe_state(states[k - 1])}]"
        )
    return MaterialPath(material, control, states, branch, tangents, drive, temps)


def run_strain_path(
    material: Material,
    strain_points: Sequence[float],
    temperature: float | Sequence[float],
    steps_per_segment: int = 200,
    initial_xi: float = 0.0,
    initial_state: np.ndarray | None = None,
) -> MaterialPath:
    """Strain-controlled path; ``temperature`` is a value to hold or turning points."""
    temps = [temperature] if np.isscalar(temperature) else list(temperature)
    d_pts, t_pts, drive, tpath = _align(strain_points, temps, steps_per_segment, "strain")
    if initial_state is None:
        initial_state = material.initial_state(t_pts[0], xi=initial_xi, strain=d_pts[0])
    return _run(material, np.asarray(initial_state, dtype=float), drive, tpath, "strain")


def run_stress_path(
    material: Material,
    stress_points: Sequence[float],
    temperature: float | Sequence[float],
    steps_per_segment: int = 200,
    initial_xi: float | None = None,
    initial_state: np.ndarray | None = None,
) -> MaterialPath:
    """Stress-controlled path; ``temperature`` is a value to hold or turning points.

    By default the path starts fully martensitic (ξ = 1) when the first temperature lies
    below M_f shifted by σ/C_M, and austenitic otherwise.
    """
    temps = [temperature] if np.isscalar(temperature) else list(temperature)
    d_pts, t_pts, drive, tpath = _align(stress_points, temps, steps_per_segment, "stress")
    if initial_state is None:
        if initial_xi is None:
            m_f = material.constants.transformation_temperatures(d_pts[0])["M_f"]
            initial_xi = 1.0 if t_pts[0] < m_f else 0.0
        initial_state = material.initial_state(t_pts[0], xi=initial_xi, stress=d_pts[0])
    return _run(material, np.asarray(initial_state, dtype=float), drive, tpath, "stress")
