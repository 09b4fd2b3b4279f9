"""Sensorless position control on population wires (docs/control.md): the staircase with two
3 s medium gusts, on each wire of the V-wire's ``tolerance`` population, with the PI on the
laser, on PF-h (the nominal preset, and the wire's own calibrated preset of ``smasense
calibrate``), on the EKF with the calibrated preset, and open loop (feedforward alone)."""

from __future__ import annotations

import time
from pathlib import Path

import pandas as pd

from ..control.loop import KI, KP, LEAD_FALL_S, LEAD_RISE_S
from ..plotting import plt, save_figure
from .common import Reproduction, write_table
from .grid import PF_PARTICLES, map_in_processes

WIRES = 20
MAX_SEEDS = 50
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
    out_dir, wire, feedback, calibrated, controller, particles, quick, seed = task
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
                      particles=particles, seed=seed, preset=preset, threads=1)
    m = res.metrics
    row = {"wire": f"W{wire:02d}", "feedback": _label(feedback, calibrated, controller),
           "seed": seed,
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


def _calibrate(task) -> Path:
    from .robustness import wire_preset

    out_dir, wire, quick = task
    return wire_preset(Path(out_dir), "v-wire", wire, quick)


def wire_numbers(quick: bool = False, wires: int | None = None,
                 first_wire: int = 1) -> range:
    """The wires a control reproduction closes its loops on: ``wires`` of them (20, or 2
    with ``quick``) from ``first_wire`` on, all of them in the population. The PI's preview
    leads were chosen on W01-W20 (D33): W21 on are wires they were not chosen on."""
    from ..experiments.populations import MAX_WIRES

    count = wires if wires is not None else (QUICK["wires"] if quick else WIRES)
    if count < 1:
        raise ValueError(f"wires must be 1 or more, got {count}")
    if not 1 <= first_wire <= MAX_WIRES:
        raise ValueError(f"first_wire must be 1 to {MAX_WIRES}, got {first_wire}")
    if first_wire + count - 1 > MAX_WIRES:
        raise ValueError(f"wires {first_wire}-{first_wire + count - 1} go past the "
                         f"population's last, W{MAX_WIRES}")
    return range(first_wire, first_wire + count)


def draws(feedback: str) -> bool:
    """Whether a feedback's loop depends on its estimator's seed: not the laser's, the open
    loop's or a Gaussian filter's (no draws), which close once per wire whatever the seeds."""
    from ..estimators import estimator_spec

    return feedback not in ("laser", "open-loop") and estimator_spec(feedback).samples


def loop_tasks(quick: bool = False, wires: int | None = None, first_wire: int = 1,
               seeds: int = 1) -> list[tuple]:
    """(wire, feedback, calibrated?, controller, seed) of every loop a reproduction closes:
    each sampling estimator's with seeds 1..``seeds``, the others' once (:func:`draws`)."""
    feedbacks = QUICK["feedbacks"] if quick else FEEDBACKS
    return [(w, fb, cal, ctl, seed) for w in wire_numbers(quick, wires, first_wire)
            for fb, cal, ctl in feedbacks
            for seed in (range(1, seeds + 1) if draws(fb) else range(1, 2))]


def wires_to_calibrate(out: Path, tasks: list[tuple]) -> list[int]:
    """The wires whose calibrated preset a loop of ``tasks`` needs and ``out`` lacks, each
    once, in order."""
    need = dict.fromkeys(w for w, _, calibrated, _, _ in tasks if calibrated)
    return [w for w in need
            if not (Path(out) / "presets" / f"calibrated_L_W{w:02d}.toml").is_file()]


def _groups(table: pd.DataFrame, seeds: int) -> pd.DataFrame:
    """Each feedback over every loop it closed; with several seeds, also how far its mean
    moves from seed to seed and its worst wire on average over the seeds (a closed loop is
    chaotic in its estimator's draws: one seed per wire is one draw of the figure)."""
    groups = (table.groupby("feedback", sort=False)
              .agg(wires=("wire", "nunique"), runs=("wire", "count"),
                   rms_mm_mean=("rms_mm", "mean"), rms_mm_worst=("rms_mm", "max"),
                   vs_laser_mean=("vs_laser", "mean"), max_mm_worst=("max_mm", "max"),
                   energy_J_mean=("energy_J", "mean"),
                   compute_us_mean=("compute_us_per_sample", "mean"),
                   compute_us_max=("compute_us_max", "max"))
            .reset_index())
    if seeds > 1:
        by_seed = table.groupby(["feedback", "seed"], sort=False).rms_mm.mean()
        by_wire = table.groupby(["feedback", "wire"], sort=False).rms_mm.mean()
        spread = by_seed.groupby(level=0)
        groups["seed_mean_min_mm"] = groups.feedback.map(spread.min())
        groups["seed_mean_max_mm"] = groups.feedback.map(spread.max())
        groups["wire_mean_worst_mm"] = groups.feedback.map(by_wire.groupby(level=0).max())
    return groups


def reproduce_control(out_dir: str | Path, quick: bool = False, workers: int | None = None,
                      particles: int | None = None, wires: int | None = None,
                      first_wire: int = 1, seeds: int = 1) -> Reproduction:
    """The staircase on each of the wires ``wire_numbers`` names, with every feedback; each
    loop whose feedback draws random numbers (a particle filter) once per estimator seed
    1..``seeds`` (the rig's noise is the wire's own draw, the same for every seed)."""
    if not 1 <= seeds <= MAX_SEEDS:
        raise ValueError(f"seeds must be 1 to {MAX_SEEDS}, got {seeds}")
    wire_numbers(quick, wires, first_wire)  # refused before anything is written
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    numbers = wire_numbers(quick, wires, first_wire)
    n_part = particles or (QUICK["particles"] if quick else PF_PARTICLES)
    loops = loop_tasks(quick, wires, first_wire, seeds)
    # the calibrations first (one per wire, one process per fit), so that no two loops fit
    # the same wire
    map_in_processes(_calibrate, [(str(out), w, quick) for w in wires_to_calibrate(out, loops)],
             workers, "calibrating wires")
    tasks = [(str(out), w, fb, cal, ctl, n_part, quick, seed)
             for w, fb, cal, ctl, seed in loops]
    rows = map_in_processes(_one, tasks, workers, "control runs")
    traces = {(r["wire"], r["feedback"], r["seed"]): r.pop("_trace") for r in rows}
    table = pd.DataFrame(rows)
    laser = table[table.feedback == "laser"].set_index("wire").rms_mm
    table["vs_laser"] = table.rms_mm / table.wire.map(laser)
    groups = _groups(table, seeds)
    cmd = "`smasense reproduce control --out DIR" + (" --quick" if quick else "") + (
        f" --wires {wires}" if wires is not None else "") + (
        f" --first-wire {first_wire}" if first_wire != 1 else "") + (
        f" --seeds {seeds}" if seeds != 1 else "") + "`"
    seeded = (f"each particle filter's loop with its seeds 1-{seeds} (the laser, the open "
              "loop and the EKF once: no draws); seed_mean_min/max: the lowest and highest "
              "of the per-seed means; wire_mean_worst: the worst wire's mean over the seeds; "
              if seeds > 1 else "the estimators' seed 1; ")
    note = ("Staircase 0-2-4-6-8-4-0 mm (15 s each after 5 s of rest), two 3 s medium gusts "
            f"(45 s, 85 s); truth: wires W{numbers[0]:02d}-W{numbers[-1]:02d} of the "
            "`tolerance` population (seed 0); RMS and max "
            "of the true δ against the reference after the rest; vs_laser: RMS over the "
            f"laser loop's RMS on the same wire; {seeded}compute: the feedback's and the "
            f"controller's time per 50 ms sample on one core. PI: KP {KP:g} V and KI {KI:g} "
            f"V/s per stroke, the steps previewed {LEAD_RISE_S:g} s (rise) and {LEAD_FALL_S:g} s "
            f"(fall); mpc: docs/control.md. {n_part} particles. Command: {cmd}.")
    written = write_table(table.drop(columns=["settling_s_max", "overshoot_pct_max"]), out,
                          "table_control_all", "Every closed-loop run", "{:.4g}", note)
    written += write_table(groups, out, "table_control", "Sensorless position control",
                           "{:.3g}", note)
    written.append(_figure(table, traces, out))
    summary = [f"  {g.feedback:22s} RMS mean {g.rms_mm_mean:.3f} mm (worst "
               f"{g.rms_mm_worst:.3f}), {g.vs_laser_mean:.2f}x the laser loop; "
               + (f"seed means {g.seed_mean_min_mm:.3f}-{g.seed_mean_max_mm:.3f} mm; "
                  if seeds > 1 else "")
               + f"{g.compute_us_mean:.0f} us per sample" for g in groups.itertuples()]
    return Reproduction("control", out, written, summary, {"all": table, "groups": groups},
                        time.perf_counter() - t_start)


def _figure(table: pd.DataFrame, traces: dict, out: Path) -> Path:
    """The loop where sensorless PF-h feedback does worst (its wire and seed), PF-h with the
    wire's calibrated preset where the table has it (the headline feedback; the nominal
    preset's is worst everywhere): every feedback's true δ on that wire, the estimators'
    with that seed."""
    pf = table[table.feedback == _label("pf-h", True)]
    if not len(pf):
        pf = table[table.feedback.str.startswith("pf-h")]
    worst = pf.loc[pf.rms_mm.idxmax()] if len(pf) else table.iloc[0]
    headline = worst.feedback if len(pf) else "PF-h"
    wire, seed = worst.wire, int(worst.seed)
    labels = dict.fromkeys(f for (w, f, _) in traces if w == wire)
    # a feedback without draws closed its loop once, as seed 1
    keys = [(wire, f, seed if (wire, f, seed) in traces else 1) for f in labels]
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    for key in keys:
        tr, name = traces[key], key[1]
        rms = table[(table.wire == wire) & (table.feedback == name)
                    & (table.seed == key[2])].rms_mm.iloc[0]
        axes[0].plot(tr["t"], tr["true"], lw=1.0, label=f"{name}: true δ (RMS {rms:.2f} mm)")
        axes[1].plot(tr["t"], tr["u"], lw=0.8, label=name)
    tr = traces[keys[0]]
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
    fig.suptitle(f"Staircase on {wire} (the loop where {headline} feedback is worst; "
                 f"estimator seed {seed})", fontsize=10)
    target = out / "control_staircase.png"
    save_figure(fig, target)
    return target


__all__ = ["loop_tasks", "reproduce_control", "wire_numbers", "wires_to_calibrate"]

