"""``smasense calibrate --report DIR``: measured against fitted signals with their residuals,
the correlation matrix of the fitted parameters, how well the data determine each candidate,
and a Markdown summary."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..fileio import write_text_atomic
from ..parameters import SCHEMA
from ..plotting import plt, save_figure
from ..systems import system_spec


def _fit_figure(result, k: int, target: Path) -> Path:
    run = result.runs[k]
    pred = result.predictions()[k]
    coord = system_spec(run.system).coordinate
    sc, unit = coord.display_scale, coord.display_unit
    channels = [] if run.y is None else [(f"{coord.symbol} [{unit}]", run.y * sc, pred.y * sc)]
    channels.append(("R_sma [Ω]", run.r, pred.r))
    if run.temperature is not None:
        channels.append(("T [K]", run.temperature, pred.temperature))
    fig, axes = plt.subplots(2 * len(channels), 1, figsize=(10, 2.0 * 2 * len(channels)),
                             sharex=True, gridspec_kw={"height_ratios": [2, 1] * len(channels)})
    t = run.time_s
    for i, (label, measured, fitted) in enumerate(channels):
        ax, res = axes[2 * i], axes[2 * i + 1]
        ax.plot(t, measured, color="0.5", lw=0.8, label="measured")
        ax.plot(t, fitted, color="tab:red", lw=1.0, label="fitted model")
        ax.set_ylabel(label)
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(alpha=0.3)
        err = fitted - measured
        res.plot(t, err, color="tab:red", lw=0.6)
        res.axhline(0, color="k", lw=0.5)
        res.set_ylabel(f"residual (RMS {np.sqrt(np.mean(err ** 2)):.3g})", fontsize=7)
        res.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{run.source}: measured and fitted", fontsize=10)
    save_figure(fig, target)
    return target


def _correlation_figure(result, target: Path) -> Path:
    keys = list(result.summary.values)
    c = result.summary.correlation
    n = max(len(keys), 1)
    fig, ax = plt.subplots(figsize=(1.0 + 0.42 * n, 0.8 + 0.42 * n))
    im = ax.imshow(c if keys else np.zeros((1, 1)), vmin=-1, vmax=1, cmap="RdBu_r")
    ax.set_xticks(range(len(keys)), keys, rotation=90, fontsize=7)
    ax.set_yticks(range(len(keys)), keys, fontsize=7)
    for i in range(len(keys)):
        for j in range(len(keys)):
            if abs(c[i, j]) >= 0.5 and i != j:
                ax.text(j, i, f"{c[i, j]:.2f}", ha="center", va="center", fontsize=5)
    fig.colorbar(im, ax=ax, shrink=0.8, label="correlation")
    ax.set_title("Correlation of the fitted parameters", fontsize=9)
    save_figure(fig, target)
    return target


def _identifiability_figure(result, target: Path) -> Path:
    """Each candidate's standard error in units of its tolerance: the fitted ones at the
    fit, the dropped ones when they were dropped (above the limit)."""
    s = result.summary
    rows = [(k, v, True) for k, v in s.extra.get("sd_u", {}).items()]
    rows += [(k, v, False) for k, v in s.not_identifiable.items()]
    fig, ax = plt.subplots(figsize=(8, 0.8 + 0.25 * len(rows)))
    y = np.arange(len(rows))
    vals = [min(v, 1e3) if math.isfinite(v) else 1e3 for _, v, _ in rows]
    ax.barh(y, vals, color=["tab:green" if ok else "tab:gray" for *_, ok in rows])
    ax.set_yticks(y, [k for k, *_ in rows], fontsize=7)
    ax.set_xscale("log")
    ax.axvline(result.metrics.get("sd_limit", 0.3), color="k", ls="--", lw=0.8,
               label="limit: identifiable below")
    ax.set_xlabel("standard error / tolerance (green: fitted, grey: fixed at the base value)")
    ax.invert_yaxis()
    ax.legend(fontsize=7)
    save_figure(fig, target)
    return target


def summary_markdown(result, out_preset: Path | None, command: str = "") -> str:
    s, base = result.summary, result.base
    lines = [f"# Calibration of {base.name}", ""]
    if command:
        lines += [f"Command: `{command}`", ""]
    lines += [f"Runs: {', '.join(r.source for r in result.runs)}. Preset written: "
              f"`{out_preset}`." if out_preset else "", "",
              f"Fit: {s.evaluations} model evaluations in {result.seconds:.1f} s; reduced "
              f"chi-square {s.reduced_chi2:.3g} (1 when the misfit is the sensors' noise).", ""]
    if result.forms:
        lines += ["Model forms tried (cost = half the sum of squared scaled residuals):", ""]
        for f in result.forms:
            form = ", ".join(f"{k} = {v}" for k, v in f.items() if k != "cost")
            lines.append(f"- {form or 'base form'}: cost {f['cost']:.6g}")
        lines.append("")
    lines += ["| parameter | unit | base | fitted | std. error | change |",
              "| --- | --- | --- | --- | --- | --- |"]
    for k, v in s.values.items():
        b = base[k]
        change = f"{v - b:+.3g} K" if SCHEMA[k].unit == "K" else f"{100 * (v / b - 1):+.2f} %"
        lines.append(f"| {k} | {SCHEMA[k].unit} | {b:.6g} | {v:.6g} | {s.std_errors[k]:.2g} "
                     f"| {change} |")
    lines.append("")
    if s.not_identifiable:
        lines += ["Not identifiable from these runs (kept at the base value; standard error "
                  "in units of the tolerance when dropped):", ""]
        for k, v in s.not_identifiable.items():
            lines.append(f"- {k} = {base[k]:.6g} {SCHEMA[k].unit} (±{v:.3g} tolerances)")
        lines.append("")
    lines += ["| run | samples | output RMS | output max | RMS % of span | R RMS [Ω] | "
              "T RMS [K] |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for r, run in zip(result.metrics["runs"], result.runs, strict=True):
        coord = system_spec(run.system).coordinate
        t_rms = f"{r['rms_temperature_K']:.3g}" if "rms_temperature_K" in r else "–"
        output = ("– (no sensor) | – | –" if run.y is None else
                  f"{coord.shown(r['rms_output'])} | {coord.shown(r['max_output'])} | "
                  f"{r['rms_pct']:.3f}")
        lines.append(f"| {r['run']} | {r['samples']} | {output} | {r['rms_r_ohm']:.3g} | "
                     f"{t_rms} |")
    lines += ["", f"Stroke tolerance written for the estimators' band (D29): "
              f"{result.metrics['stroke_tolerance']:.3g}.", "",
              "Figures: `fit_<run>.png` (measured, fitted, residuals), `correlation.png`, "
              "`identifiability.png`.", ""]
    return "\n".join(lines)


def write_report(result, out_dir: str | Path, out_preset: Path | None = None,
                 command: str = "") -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for k, run in enumerate(result.runs):
        stem = Path(run.source).stem.replace("/", "_") or f"run{k + 1}"
        written.append(_fit_figure(result, k, out / f"fit_{k + 1}_{stem}.png"))
    written.append(_correlation_figure(result, out / "correlation.png"))
    written.append(_identifiability_figure(result, out / "identifiability.png"))
    target = out / "summary.md"
    write_text_atomic(target, summary_markdown(result, out_preset, command))
    written.append(target)
    return written


def _material_figure(result, target: Path) -> Path:
    tests = result.tests
    fig, axes = plt.subplots(1, len(tests), figsize=(4.5 * len(tests), 4), squeeze=False)
    for ax, test in zip(axes[0], tests, strict=True):
        model = result.problem.predict(result.preset, test)
        if test.kind == "isobaric":
            x, scale, ylabel = test.temperature_K, 100.0, "strain [%] (minimum = 0)"
            ax.set_xlabel("temperature [K]")
            title = f"{test.level / 1e6:.0f} MPa"
        else:
            x, scale, ylabel = test.strain * 100, 1e-6, "stress [MPa]"
            ax.set_xlabel("strain [%]")
            title = f"{test.level:.1f} K"
        ax.plot(x, test.measured * scale, ".", ms=2, color="0.5", label="measured")
        ax.plot(x, model * scale, "-", color="tab:red", lw=1.2, label="fitted model")
        err = model - test.measured
        rms = np.sqrt(np.mean(err ** 2)) * scale
        ax.set_title(f"{Path(test.source).name}: {title}, RMS {rms:.3g}", fontsize=8)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    save_figure(fig, target)
    return target


def material_summary(result, out_preset: Path | None, command: str = "") -> str:
    s, base = result.summary, result.base
    lines = [f"# Material calibration of {base.name} ({result.metrics['kind']} tests)", ""]
    if command:
        lines += [f"Command: `{command}`", ""]
    lines += [f"Preset written: `{out_preset}`." if out_preset else "", "",
              f"Fit: {s.evaluations} model evaluations in {result.seconds:.1f} s; reduced "
              f"chi-square {s.reduced_chi2:.3g} (1 when the misfit is the data's noise; above, "
              "model error, which widens the standard errors).", "",
              "| parameter | unit | base | fitted | std. error |",
              "| --- | --- | --- | --- | --- |"]
    for k, v in s.values.items():
        lines.append(f"| {k} | {SCHEMA[k].unit} | {base[k]:.6g} | {v:.6g} | "
                     f"{s.std_errors[k]:.2g} |")
    for k, source in s.extra.get("tied", {}).items():
        lines.append(f"| {k} | {SCHEMA[k].unit} | {base[k]:.6g} | {result.preset[k]:.6g} | "
                     f"(= {source}) |")
    lines.append("")
    if s.not_identifiable:
        lines += ["Not identifiable (kept at the base value): "
                  + ", ".join(s.not_identifiable), ""]
    lines += ["| test | held at | rows | RMS | max |", "| --- | --- | --- | --- | --- |"]
    for r in result.metrics["tests"]:
        lines.append(f"| {r['test']} | {r['level']:.6g} | {r['rows']} | {r['rms']:.3g} | "
                     f"{r['max']:.3g} |")
    lines += ["", "Figures: `fit.png`, `correlation.png`, `identifiability.png`.", ""]
    return "\n".join(lines)


def write_material_report(result, out_dir: str | Path, out_preset: Path | None = None,
                          command: str = "") -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [_material_figure(result, out / "fit.png"),
               _correlation_figure(result, out / "correlation.png"),
               _identifiability_figure(result, out / "identifiability.png")]
    target = out / "summary.md"
    write_text_atomic(target, material_summary(result, out_preset, command))
    return [*written, target]
