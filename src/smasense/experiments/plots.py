"""Figures of run files: voltage, resistance, displacement and temperature against time."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..plotting import plt, save_figure
from ..systems import system_spec
from .runfile import RunData

LEVEL_NAMES = {1: "low", 2: "medium", 3: "high", 4: "custom"}
LEVEL_SHADE = {1: 0.12, 2: 0.2, 3: 0.3, 4: 0.2}


def fan_intervals(time: np.ndarray, level: np.ndarray) -> list[tuple[float, float, int]]:
    """(start, end, level) of each run of consecutive samples with the fan on."""
    out = []
    on = level > 0
    k = 0
    while k < len(level):
        if on[k]:
            j = k
            while j + 1 < len(level) and level[j + 1] == level[k]:
                j += 1
            end = time[j + 1] if j + 1 < len(time) else time[j]
            out.append((float(time[k]), float(end), int(level[k])))
            k = j + 1
        else:
            k += 1
    return out


def shade_fan(ax, run: RunData) -> None:
    if "fan_level" not in run.frame:
        return
    f = run.frame
    for i, (a, b, lvl) in enumerate(fan_intervals(f.time_s.to_numpy(), f.fan_level.to_numpy())):
        ax.axvspan(a, b, color="tab:blue", alpha=LEVEL_SHADE.get(lvl, 0.2), lw=0,
                   label=f"fan ({LEVEL_NAMES.get(lvl, lvl)})" if i == 0 else None)


def plot_run(run: RunData, path: str | Path, title: str | None = None,
             estimates: dict[str, object] | None = None) -> Path:
    """Four panels against time, fan intervals shaded: voltages, resistance, the output (δ,
    or the manipulator's θ) and the temperature; ``estimates`` adds their estimates."""
    f = run.frame
    t = f.time_s.to_numpy()
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    ax = axes[0]
    ax.plot(t, f.v_total_V, color="0.35", lw=1, label="$V_t$ (wire + $R_0$)")
    ax.plot(t, f.v_sma_V, color="tab:red", lw=1, label="$V_{SMA}$")
    ax.set_ylabel("voltage [V]")
    ax = axes[1]
    ax.plot(t, f.r_sma_ohm, color="tab:purple", lw=0.8, label="$R_{sma}$ measured (3.51)")
    if "true_r_sma_ohm" in f:
        ax.plot(t, f.true_r_sma_ohm, color="k", lw=0.8, ls="--", label="true")
    ax.set_ylabel("resistance [Ω]")
    ax = axes[2]
    spec = system_spec(run.system)
    coord = spec.coordinate
    col, scale, sensor = coord.column, coord.display_scale, spec.sensor_name
    label = f"{coord.description} [{coord.display_unit}]"
    if f"measured_{col}" in f:
        ax.plot(t, f[f"measured_{col}"] * scale, color="0.5", lw=0.8, label=sensor)
    if f"true_{col}" in f:
        ax.plot(t, f[f"true_{col}"] * scale, color="k", lw=1.2, label="true")
    for name, est in (estimates or {}).items():
        if col in est:
            ax.plot(est["time_s"], np.asarray(est[col]) * scale, lw=1.2, label=name)
    ref_col = f"{coord.symbol}_ref_{coord.unit}"
    if ref_col in f:  # a closed-loop run (smasense control): the reference and the feedback
        ax.plot(t, f[ref_col] * scale, color="tab:green", lw=1.0, ls="--", label="reference")
        if f"feedback_{col}" in f:
            fb = run.meta.get("control", {}).get("feedback", "feedback")
            ax.plot(t, f[f"feedback_{col}"] * scale, color="tab:red", lw=0.8,
                    label=f"feedback ({fb})")
    ax.set_ylabel(label)
    ax = axes[3]
    if "measured_temperature_K" in f:
        ax.plot(t, f.measured_temperature_K - 273.15, color="0.5", lw=0.8, label="thermocouple")
    if "true_temperature_K" in f:
        ax.plot(t, f.true_temperature_K - 273.15, color="k", lw=1.2, label="true")
    for name, est in (estimates or {}).items():
        if "temperature_K" in est:
            ax.plot(est["time_s"], np.asarray(est["temperature_K"]) - 273.15, lw=1.2, label=name)
    ax.set_ylabel("temperature [°C]")
    ax.set_xlabel("time [s]")
    for ax in axes:
        shade_fan(ax, run)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    name = title or run.meta.get("truth", {}).get("scenario", {}).get("scenario", {}).get(
        "name") or run.rig.get("source_file", "run")
    fig.suptitle(str(name), fontsize=10)
    save_figure(fig, path)
    return Path(path)
