"""The model against real measurements: isobaric heating/cooling cycles of a Flexinol wire.

Data: shipped with the package (``smasense/data/flexinol-isobaric``, from the public
repository Mecanon/morphing_wing under the MIT licence beside the files), three files
``filtered_data_{50,100,200}MPa.txt`` with columns temperature [°C], strain [-] (offset so
that its minimum is 0) and stress [MPa]. The model is driven at the
nominal stress along the measured temperature sequence, starting fully martensitic, and its
strain is offset the same way (minimum 0) before comparison.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError, data_row
from ..material import Material
from ..material import kernels as K
from ..plotting import plt, save_figure
from .common import Reproduction, write_table

STRESSES_MPA = (50, 100, 200)
CELSIUS = 273.15


@dataclass(frozen=True)
class IsobaricCycle:
    nominal_stress_Pa: float
    temperature_K: np.ndarray
    strain: np.ndarray
    stress_Pa: np.ndarray


def shipped_data_dir() -> Path:
    """The Flexinol measurements that ship with smasense (with their MIT licence)."""
    from importlib import resources

    return Path(str(resources.files("smasense.data") / "flexinol-isobaric"))


def load_isobaric(data_dir: str | Path | None = None) -> list[IsobaricCycle]:
    """Read the three cycles; every problem names the file and what is wrong."""
    data_dir = shipped_data_dir() if data_dir is None else Path(data_dir)
    cycles = []
    for mpa in STRESSES_MPA:
        path = data_dir / f"filtered_data_{mpa}MPa.txt"
        if not path.is_file():
            raise InputError(str(path), None, "file not found (the shipped data is in "
                             f"{shipped_data_dir()}; see SOURCE.md there)")
        try:
            raw = np.loadtxt(path, dtype=float)
        except ValueError as exc:
            raise InputError(str(path), None, f"not a whitespace-separated table: {exc}") from None
        if raw.ndim != 2 or raw.shape[1] != 3:
            raise InputError(str(path), None, f"expected 3 columns, got shape {raw.shape}")
        if not np.all(np.isfinite(raw)):
            row = int(np.argmax(~np.all(np.isfinite(raw), axis=1)))
            raise InputError(str(path), data_row(row), "NaN or infinite value")
        cycles.append(IsobaricCycle(mpa * 1e6, raw[:, 0] + CELSIUS, raw[:, 1], raw[:, 2] * 1e6))
    return cycles


def simulate_cycle(material: Material, cycle: IsobaricCycle) -> np.ndarray:
    """Model strain along the measured temperatures at the nominal stress, offset to min 0."""
    sigma = cycle.nominal_stress_Pa
    temps = cycle.temperature_K
    s0 = material.initial_state(temps[0], xi=1.0, stress=sigma)
    drive = np.full(temps.size - 1, sigma)
    states, branch, _, n_done = K.run_path(material.p, s0, drive, temps[1:].copy(), False)
    if n_done <= drive.size:
        return np.full(temps.size, np.nan)
    strain = states[:, K.S_EPS]
    return strain - strain.min()


def rms(a: np.ndarray, b: np.ndarray) -> float:
    """The true root-mean-square difference (D1)."""
    return float(np.sqrt(np.mean((a - b) ** 2)))


def compare(material: Material, cycles: list[IsobaricCycle]) -> pd.DataFrame:
    rows = []
    for cyc in cycles:
        model = simulate_cycle(material, cyc)
        rows.append({
            "stress_MPa": cyc.nominal_stress_Pa / 1e6,
            "rms_strain_error": rms(model, cyc.strain),
            "max_strain_error": float(np.max(np.abs(model - cyc.strain))),
            "measured_recovery": float(cyc.strain.max()),
            "model_recovery": float(np.nanmax(model)),
        })
    return pd.DataFrame(rows)


def reproduce_flexinol(data_dir: str | Path | None, out_dir: str | Path,
                       preset: str = "flexinol-isobaric") -> Reproduction:
    t_start = time.perf_counter()
    out = Path(out_dir)
    cycles = load_isobaric(data_dir)
    material = Material.from_preset(preset, "modified")
    table = compare(material, cycles)

    fig, axes = plt.subplots(1, len(cycles), figsize=(13, 4), sharey=True)
    for ax, cyc, row in zip(axes, cycles, table.itertuples(), strict=True):
        model = simulate_cycle(material, cyc)
        ax.plot(cyc.temperature_K - CELSIUS, cyc.strain * 100, ".", ms=2.5, color="0.4",
                label="measured (Flexinol)")
        ax.plot(cyc.temperature_K - CELSIUS, model * 100, "-", color="C3", lw=1.5,
                label=f"model ({material.constants.hardening} hardening)")
        ax.set_title(f"{cyc.nominal_stress_Pa / 1e6:g} MPa: RMS error "
                     f"{row.rms_strain_error * 100:.3f} % strain", fontsize=10)
        ax.set_xlabel("temperature [°C]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("strain [%] (minimum = 0)")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Isobaric thermal cycles: preset {material.preset.name} against "
                 "measurement", fontsize=10)
    out.mkdir(parents=True, exist_ok=True)
    target = out / "flexinol_isobaric.png"
    save_figure(fig, target)
    note = ("RMS is the true root mean square of the strain difference over every sample of "
            "the cycle. Command: `smasense reproduce flexinol --out DIR` (the shipped data).")
    written = [target, *write_table(table, out, "flexinol_rms", "Model against Flexinol "
                                    "isobaric cycles", float_format="{:.5f}", note=note)]
    summary: list[str] = []
    for r in table.itertuples():
        summary.append(f"  {r.stress_MPa:5.0f} MPa: RMS strain error "
                     f"{r.rms_strain_error * 100:.3f} % "
                     f"(max {r.max_strain_error * 100:.3f} %), recovery measured "
                     f"{r.measured_recovery * 100:.2f} %, model {r.model_recovery * 100:.2f} %")
    return Reproduction('flexinol', out, written, summary, {"rms": table},
                        time.perf_counter() - t_start)
