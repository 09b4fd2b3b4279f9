"""Sensorless position control on population wires (docs/control.md): the staircase with two
3 s medium gusts, on each wire of the V-wire's ``tolerance`` population, with the PI on the
laser, on PF-h (the nominal preset, and the wire's own calibrated preset of ``smasense
calibrate``), on the EKF with the calibrated preset, and open loop (feedforward alone)."""

from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pandas as pd

from ..control.loop import KI, KP, LEAD_FALL_S, LEAD_RISE_S
from ..plotting import plt, save_figure
from ..progress import track
from .common import Reproduction, write_table
from .grid import PF_PARTICLES, default_workers

WIRES = 20
# (feedback, the wire's calibrated preset?, controller)
FEEDBACKS = (("laser", False, "pi"), ("pf-h", True, "pi"), ("pf-h", False, "pi"),
             ("ekf", True, "pi"), ("pf-h", True, "mpc"), ("open-loop", False, "pi"))
QUICK = {"wires": 2, "particles": 200,
         "feedbacks": (("laser", False, "pi"), ("pf-h", False, "pi"),
                       ("open-loop", False, "pi"))}


def _label(feedback: str, calibrated: bool, controller: str = "pi") -> str:
    name = f"{feedback} (calibrated)" if calibrated else feedback
    return name if controller == "pi" else f"{name}, {controller}"


def _one(task) -> dict:
    out_dir, wire, feedback, calibrated, controller, particles, quick = task
    from ..control import control_scenario, reference, run_control
    from ..parameters import load_preset
    from .robustness import wire_preset

    preset = None
    if calibrated:
        path = Path(out_dir) / "presets" / f"calibrated_L_W{wire:02d}.toml"
        if not path.is_file():  # each wire's preset once, shared by its feedbacks
            path = wire_preset(out_dir, "v-wire", wire, quick)
        preset = load_preset(path)
    sc = control_scenario(None, "v-wire", f"W{wire:02d}")
    res = run_control(sc, reference("staircase", "v-wire"), feedback, controller,
                      particles=particles, preset=preset, threads=1)
    m = res.metrics
    row = {"wire": f"W{wire:02d}", "feedback": _label(feedback, calibrated, controller),
           "rms_mm": m["rms_mm"], "max_mm": m["max_mm"], "energy_J": m["energy_J"],
           "overshoot_pct_max": m["overshoot_pct_max"],
           "settling_s_max": m["settling_s_max"],
           "compute_us_per_sample": m["compute_us_per_sample_mean"],
           "compute_us_max": m["compute_us_per_sample_max"]}
    f = res.run.frame
    row["_trace"] = {"t": f.time_s.to_numpy(), "true": f.true_delta_m.to_numpy() * 1e3,
                     "ref": f.delta_ref_m.to_numpy() * 1e3,
                     "fb": (f.feedback_delta_m.to_numpy() * 1e3 if "feedback_delta_m" in f
                            else None), "u": f.command_V.to_numpy(),
                     "fan": f.fan_level.to_numpy()}
    return row


def wire_numbers(quick: bool = False, wires: int | None = None,
                 first_wire: int = 1) -> range:
    """The wires a control reproduction closes its loops on: ``wires`` of them (20, or 2
    with ``quick``) from ``first_wire`` on. The PI's preview leads were chosen on W01-W20
    (D33): W21 on are wires they were not chosen on."""
    count = wires if wires is not None else (QUICK["wires"] if quick else WIRES)
    return range(first_wire, first_wire + count)


def reproduce_control(out_dir: str | Path, quick: bool = False, workers: int | None = None,
                      particles: int | None = None, wires: int | None = None,
                      first_wire: int = 1) -> Reproduction:
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    numbers = wire_numbers(quick, wires, first_wire)
    n_part = particles or (QUICK["particles"] if quick else PF_PARTICLES)
    feedbacks = QUICK["feedbacks"] if quick else FEEDBACKS
    # the calibrations first (one per wire), so that no two tasks fit the same wire
    if any(c for _, c, _ in feedbacks):
        from .robustness import wire_preset

        for w in track(numbers, "calibrating wires"):
            path = out / "presets" / f"calibrated_L_W{w:02d}.toml"
            if not path.is_file():
                wire_preset(out, "v-wire", w, quick)
    tasks = [(str(out), w, fb, cal, ctl, n_part, quick) for w in numbers
             for fb, cal, ctl in feedbacks]
    n = max(1, min(workers or default_workers(), len(tasks)))
    if n == 1:
        rows = [_one(t) for t in track(tasks, "control runs")]
    else:
        with ProcessPoolExecutor(n) as pool:
            rows = list(track(pool.map(_one, tasks), "control runs", total=len(tasks)))
    traces = {(r["wire"], r["feedback"]): r.pop("_trace") for r in rows}
    table = pd.DataFrame(rows)
    laser = table[table.feedback == "laser"].set_index("wire").rms_mm
    table["vs_laser"] = table.rms_mm / table.wire.map(laser)
    groups = (table.groupby("feedback", sort=False)
              .agg(wires=("wire", "count"), rms_mm_mean=("rms_mm", "mean"),
                   rms_mm_worst=("rms_mm", "max"), vs_laser_mean=("vs_laser", "mean"),
                   max_mm_worst=("max_mm", "max"), energy_J_mean=("energy_J", "mean"),
                   compute_us_mean=("compute_us_per_sample", "mean"),
                   compute_us_max=("compute_us_max", "max"))
            .reset_index())
    cmd = "`smasense reproduce control --out DIR" + (" --quick" if quick else "") + (
        f" --wires {wires}" if wires is not None else "") + (
        f" --first-wire {first_wire}" if first_wire != 1 else "") + "`"
    note = ("Staircase 0-2-4-6-8-4-0 mm (15 s each after 5 s of rest), two 3 s medium gusts "
            f"(45 s, 85 s); truth: wires W{numbers[0]:02d}-W{numbers[-1]:02d} of the "
            "`tolerance` population (seed 0); RMS and max "
            "of the true δ against the reference after the rest; vs_laser: RMS over the "
            "laser loop's RMS on the same wire; compute: the feedback's and the controller's "
            f"time per 50 ms sample on one core. PI: KP {KP:g} V and KI {KI:g} V/s per "
            f"stroke, the steps previewed {LEAD_RISE_S:g} s (rise) and {LEAD_FALL_S:g} s "
            f"(fall); mpc: docs/control.md. {n_part} particles. Command: {cmd}.")
    written = write_table(table.drop(columns=["settling_s_max", "overshoot_pct_max"]), out,
                          "table_control_all", "Every closed-loop run", "{:.4g}", note)
    written += write_table(groups, out, "table_control", "Sensorless position control",
                           "{:.3g}", note)
    written.append(_figure(table, traces, out))
    summary = [f"  {g.feedback:22s} RMS mean {g.rms_mm_mean:.3f} mm (worst "
               f"{g.rms_mm_worst:.3f}), {g.vs_laser_mean:.2f}x the laser loop; "
               f"{g.compute_us_mean:.0f} us per sample" for g in groups.itertuples()]
    return Reproduction("control", out, written, summary, {"all": table, "groups": groups},
                        time.perf_counter() - t_start)


def _figure(table: pd.DataFrame, traces: dict, out: Path) -> Path:
    """The wire where sensorless PF-h feedback does worst: every feedback's true δ."""
    pf = table[table.feedback.str.startswith("pf-h")]
    wire = pf.loc[pf.rms_mm.idxmax(), "wire"] if len(pf) else table.wire.iloc[0]
    names = [f for (w, f) in traces if w == wire]
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    for name in names:
        tr = traces[(wire, name)]
        rms = table[(table.wire == wire) & (table.feedback == name)].rms_mm.iloc[0]
        axes[0].plot(tr["t"], tr["true"], lw=1.0, label=f"{name}: true δ (RMS {rms:.2f} mm)")
        axes[1].plot(tr["t"], tr["u"], lw=0.8, label=name)
    tr = traces[(wire, names[0])]
    axes[0].plot(tr["t"], tr["ref"], "k--", lw=1.0, label="reference")
    for ax in axes:
        on = tr["fan"] > 0
        if on.any():
            ax.fill_between(tr["t"], 0, 1, where=on, color="tab:blue", alpha=0.15,
                            transform=ax.get_xaxis_transform(), label="fan")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    axes[0].set_ylabel("δ [mm]")
    axes[1].set_ylabel("supply [V]")
    axes[1].set_xlabel("time [s]")
    fig.suptitle(f"Staircase on {wire} (the wire where PF-h feedback is worst)", fontsize=10)
    target = out / "control_staircase.png"
    save_figure(fig, target)
    return target


__all__ = ["reproduce_control", "wire_numbers"]

