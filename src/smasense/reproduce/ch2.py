"""Chapter 2: minor hysteresis loops of the three models (Figs 2.3-2.5).

Two pseudoelastic strain cycles at T0 = 295 K on the Table 2.1 material (Fig. 2.3):

- case (a), reversal during the forward transformation: 0 -> 9 % -> 0 -> 5 % -> 0;
- case (b), reversal during the reverse transformation: 9 % -> 0 -> 9 % -> 4 % -> 9 %,
  starting fully martensitic at 9 %.

Fig. 2.4 gives each model its own hardening (Boyd-Lagoudas polynomial, D12; the
Branco et al. reconstruction, D11, with the polynomial form standing in for Eq. (17)
of [58], which is not at hand; the modified model with cosine hardening and the linear
and exponential Y_f). Fig. 2.5 uses the cosine hardening for all three, as the study does.
"""

from __future__ import annotations

import time
from pathlib import Path

import pandas as pd

from ..material import Material, run_strain_path
from ..plotting import plt, save_figure
from ..progress import track
from .common import Reproduction, write_table

PRESET = "branco-table2.1"
TEMPERATURE_K = 295.0
CASES = {
    "a": {"points": [0.0, 0.09, 0.0, 0.05, 0.0], "initial_xi": 0.0,
          "title": "reversal during forward transformation"},
    "b": {"points": [0.09, 0.0, 0.09, 0.04, 0.09], "initial_xi": 1.0,
          "title": "reversal during reverse transformation"},
}
# (label, model, hardening, yield, line style)
FIG_2_4 = [
    ("Boyd-Lagoudas [52]", "boyd-lagoudas", "polynomial", None, dict(color="k", ls=":")),
    ("Branco et al. [58] (reconstruction)", "branco", "polynomial", None,
     dict(color="m", ls="--")),
    ("Modified, linear $Y_f$", "modified", "cosine", "linear", dict(color="r", ls="-")),
    ("Modified, exponential $Y_f$", "modified", "cosine", "exponential",
     dict(color="b", ls="-")),
]
FIG_2_5 = [
    ("Boyd-Lagoudas [52]", "boyd-lagoudas", "cosine", None, dict(color="k", ls=":")),
    ("Branco et al. [58] (reconstruction)", "branco", "cosine", None, dict(color="m", ls="--")),
    ("Modified, exponential $Y_f$", "modified", "cosine", "exponential",
     dict(color="b", ls="-")),
]
GAMMAS = (1.0, 3.0, 10.0, 30.0)


def _run_case(material: Material, case: str, steps: int):
    spec = CASES[case]
    return run_strain_path(material, spec["points"], TEMPERATURE_K, steps,
                           initial_xi=spec["initial_xi"])


def _figure(models, case: str, steps: int, title: str, rows: list, figure: str):
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for label, model, hardening, yf, style in models:
        mat = Material.from_preset(PRESET, model, hardening, yf)
        path = _run_case(mat, case, steps)
        ax.plot(path.strain * 100, path.stress / 1e6, label=label, lw=1.6, **style)
        starts = path.transformation_starts()
        ax.plot(starts.strain * 100, starts.stress_Pa / 1e6, "o", ms=3.5,
                color=style["color"], alpha=0.8)
        pd_ = mat.constants.phase_diagram(TEMPERATURE_K)
        for n, r in enumerate(starts.itertuples(), start=1):
            ref = pd_["sigma_Ms"] if r.branch == "forward" else pd_["sigma_As"]
            rows.append({
                "figure": figure, "case": case, "model": label.replace("$", ""),
                "hardening": hardening, "start": n, "branch": r.branch,
                "loop": "major" if r.xi_at_start in (0.0, 1.0) else "minor",
                "xi_at_start": r.xi_at_start, "start_stress_MPa": r.stress_Pa / 1e6,
                "phase_diagram_MPa": ref / 1e6,
            })
    ax.set_xlabel("strain [%]")
    ax.set_ylabel("stress [MPa]")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    return fig


def reproduce_ch2(out_dir: str | Path, steps_per_segment: int = 600) -> Reproduction:
    """Write Figs 2.3, 2.4 a/b, 2.5 a/b, gamma_effect.png and the start-stress table."""
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    rows: list[dict] = []
    jobs = [(fig_name, models, what, case)
            for fig_name, models, what in (("fig2_4", FIG_2_4, "each model's own hardening"),
                                           ("fig2_5", FIG_2_5, "cosine hardening for all"))
            for case in CASES]
    for fig_name, models, what, case in track(jobs, "Ch. 2 figures"):
        title = (f"Fig. {fig_name[3]}.{fig_name[5]}({case}): {CASES[case]['title']}, "
                 f"{what}, T = {TEMPERATURE_K:g} K")
        fig = _figure(models, case, steps_per_segment, title, rows, f"{fig_name}{case}")
        target = out / f"{fig_name}{case}.png"
        save_figure(fig, target)
        written.append(target)

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    for ax, (case, spec) in zip(axes, CASES.items(), strict=True):
        pts = [100 * x for x in spec["points"]]
        ax.plot(range(len(pts)), pts, "k-o", ms=4)
        ax.set_xticks(range(len(pts)))
        ax.set_xlabel("turning point")
        ax.set_ylabel("strain [%]")
        ax.set_title(f"Fig. 2.3({case}): {spec['title']}, T = {TEMPERATURE_K:g} K", fontsize=10)
        ax.grid(alpha=0.3)
    target = out / "fig2_3.png"
    save_figure(fig, target)
    written.append(target)

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4))
    for ax, case in zip(axes, CASES, strict=True):
        lin = Material.from_preset(PRESET, "modified", "cosine", "linear")
        p = _run_case(lin, case, steps_per_segment)
        ax.plot(p.strain * 100, p.stress / 1e6, "k--", lw=1.2, label="linear $Y_f$ (2.18)")
        for g in GAMMAS:
            mat = Material.from_preset(PRESET, "modified", "cosine", "exponential", {"gamma": g})
            p = _run_case(mat, case, steps_per_segment)
            ax.plot(p.strain * 100, p.stress / 1e6, lw=1.3, label=f"exponential, $\\gamma$ = {g:g}")
        ax.set_title(f"case ({case}): {CASES[case]['title']}", fontsize=10)
        ax.set_xlabel("strain [%]")
        ax.set_ylabel("stress [MPa]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    fig.suptitle("Effect of $\\gamma$ in the exponential $Y_f$ (2.20) on the minor loops "
                 "(modified model, cosine hardening; preset default $\\gamma$ = 10)", fontsize=10)
    target = out / "gamma_effect.png"
    save_figure(fig, target)
    written.append(target)

    table = pd.DataFrame(rows)
    note = (
        "Start stresses are located inside their step by bisection (independent of the step "
        "size). phase_diagram_MPa is sigma_Ms = C_M (T - M_s) for forward starts and "
        "sigma_As = C_A (T - A_s) for reverse starts at T = 295 K; the few-MPa difference on "
        "the major loop is the Delta-S term the calibration neglects. Command: "
        f"`smasense reproduce ch2 --out DIR --steps-per-segment {steps_per_segment}`."
    )
    written += write_table(table, out, "table_start_stress",
                           "Transformation start stress after each reversal", note=note)
    summary: list[str] = []
    minor = table[(table.loop == "minor") & (table.figure == "fig2_5a")]
    for r in minor.itertuples():
        summary.append(f"  case a, {r.model:<36} minor-loop {r.branch} start at "
                     f"{r.start_stress_MPa:7.2f} MPa (phase diagram {r.phase_diagram_MPa:.2f})")
    return Reproduction('ch2', out, written, summary, {"start_stress": table},
                        time.perf_counter() - t_start)
