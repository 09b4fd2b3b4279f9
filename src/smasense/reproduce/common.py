"""Helpers shared by the reproductions: tables written as Markdown and CSV, figures of
estimates against the truth."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..estimators import estimator_color, estimator_label
from ..fileio import atomic_path, check_finite_frame, write_text_atomic
from ..plotting import plt, save_figure
from ..systems import all_systems


@dataclass
class Reproduction:
    """What a reproduction made: the files it wrote, its tables, the findings in a line
    each, and how long it took. ``lines()`` is what the command line prints."""

    chapter: str
    out_dir: Path
    files: list[Path] = field(default_factory=list)
    summary: list[str] = field(default_factory=list)
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    seconds: float = 0.0

    def lines(self) -> list[str]:
        return [f"wrote {p}" for p in self.files] + self.summary

    def __iter__(self):  # so that ``for line in reproduce_ch4(...)`` reads the lines
        return iter(self.lines())


def _is_study(col) -> bool:
    return str(col).startswith("study_")


def write_table(frame: pd.DataFrame, out_dir: Path, stem: str, title: str,
                float_format: str = "{:.4g}", note: str = "",
                view: pd.DataFrame | None = None) -> list[Path]:
    """Write ``stem.csv`` and ``stem.md``; returns the two paths.

    The CSV holds our results only, every value present (D20): rows of failed tasks
    (``error`` set) and the study's printed values (``study_*``) are left out of it --
    :func:`write_study_values` and :func:`write_case_tables` write those in their own
    files. The Markdown (``view`` if given, else the frame) puts the study's values beside
    ours, "–" where the study gives none.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path = out_dir / f"{stem}.csv"
    md_path = out_dir / f"{stem}.md"
    data = frame
    if "error" in data:
        data = data[data["error"].fillna("").astype(str) == ""]
    data = data.drop(columns=[c for c in data.columns if _is_study(c) or c == "error"])
    check_finite_frame(data, str(csv_path), "table")
    with atomic_path(csv_path) as tmp:
        data.to_csv(tmp, index=False)
    write_text_atomic(md_path, markdown_table(frame if view is None else view, title,
                                              float_format, note))
    return [csv_path, md_path]


def write_study_values(table: pd.DataFrame, out_dir: Path, keys=("case", "estimator")
                       ) -> list[Path]:
    """The study's printed values of a table, one row per value it gives (long format:
    ``case, estimator, quantity, value``), as ``study_values.csv``."""
    rows = []
    for col in [c for c in table.columns if _is_study(c)]:
        for rec in table[[*keys, col]].dropna().itertuples(index=False):
            rows.append({**dict(zip(keys, rec[:-1], strict=True)),
                         "quantity": col.removeprefix("study_"), "value": float(rec[-1])})
    if not rows:
        return []
    frame = pd.DataFrame(rows).drop_duplicates()
    path = out_dir / "study_values.csv"
    with atomic_path(path) as tmp:
        frame.to_csv(tmp, index=False)
    return [path]


def case_table(results: dict, study_value, describe=lambda case: {}) -> pd.DataFrame:
    """One row per (case, estimator) of a grid's results: what ``describe(case)`` says of
    the case, the metrics, and the study's printed (RMS %, max %) where it gives them."""
    rows = []
    for (case, est), r in results.items():
        row = {"case": case, **describe(case), "estimator": est}
        row.update(r.row())
        ref = study_value(case, est)
        row["study_rms_pct"] = ref[0] if ref else np.nan
        row["study_max_pct"] = ref[1] if ref else np.nan
        rows.append(row)
    return pd.DataFrame(rows)


def grid_note(chapter: str, quick: bool, quantity: str, particles: str) -> str:
    """The note under a grid's tables: what the errors are and the command that made them."""
    cmd = f"`smasense reproduce {chapter} --out DIR" + (" --quick" if quick else "") + "`"
    return (f"RMS is the true root mean square of {quantity} over the run. study_*: the "
            "study's printed values (measured data; its RMS lacks the square root, "
            f"docs/decisions.md D1). Command: {cmd} ({particles}).")


def write_case_tables(table: pd.DataFrame, cols: list[str], out_dir: Path, note: str):
    """``table_all`` (every case and estimator), the study's values and the failed tasks,
    and a function that writes a subset of it, ``subset(cases, estimators, stem, title)``;
    the written paths collect in the list."""
    written = write_table(table[cols], out_dir, "table_all", "Every case and estimator",
                          note=note)
    written += write_study_values(table, out_dir)
    failed = table[table["error"].fillna("").astype(str) != ""] if "error" in table else []
    if len(failed):
        written += write_table(failed[["case", "estimator"]].assign(
            failure=failed["error"].astype(str).str.split("|").str[0].str.strip()),
            out_dir, "failed_tasks", "Tasks that failed")

    def subset(cases, estimators, stem: str, title: str) -> None:
        sub = table[table.case.isin(list(cases)) & table.estimator.isin(list(estimators))]
        if len(sub):
            written.extend(write_table(sub[cols], out_dir, stem, title, note=note))

    return written, subset


def markdown_table(frame: pd.DataFrame, title: str = "", float_format: str = "{:.4g}",
                   note: str = "") -> str:
    def fmt(v):
        if isinstance(v, float):
            return float_format.format(v) if np.isfinite(v) else "–"
        return str(v)

    lines = []
    if title:
        lines += [f"### {title}", ""]
    lines.append("| " + " | ".join(str(c) for c in frame.columns) + " |")
    lines.append("| " + " | ".join("---" for _ in frame.columns) + " |")
    for row in frame.itertuples(index=False):
        lines.append("| " + " | ".join(fmt(v) for v in row) + " |")
    if note:
        lines += ["", note]
    return "\n".join(lines) + "\n"


def plot_cases(spec, results, truths, out: Path) -> Path | None:
    """One panel per case: the true output (δ in mm, or θ in degrees) or h / h_i, and
    each estimator's; the fan's intervals shaded. ``spec`` is (name, title, cases,
    estimators, quantity) with quantity "delta" (the output) or "h"."""
    name, title, cases, estimators, quantity = spec
    cases = [c for c in cases if c in truths]
    if not cases:
        return None
    fig, axes = plt.subplots(len(cases), 1, figsize=(10, 2.6 * len(cases)), sharex=True,
                             squeeze=False)
    for ax, case in zip(axes[:, 0], cases, strict=True):
        f = truths[case]
        t = f.time_s.to_numpy()
        fan = f.fan_level.to_numpy() > 0
        if fan.any():
            edges = np.flatnonzero(np.diff(np.r_[0, fan.astype(int), 0]))
            for a, b in zip(edges[::2], edges[1::2], strict=True):
                ax.axvspan(t[a], t[min(b, len(t) - 1)], color="tab:blue", alpha=0.15, lw=0)
        h_i = float(f.true_h_W_m2K.iloc[0])
        coord = next(s.coordinate for s in all_systems() if s.coordinate.truth_column in f)
        col, scale = coord.column, coord.display_scale
        unit = f"{coord.description.split()[-1]} [{coord.display_unit}]"
        if quantity == "delta":
            ax.plot(t, f[f"true_{col}"] * scale, "k-", lw=1.4, label="true")
            ax.set_ylabel(unit)
        else:
            ax.plot(t, f.true_h_W_m2K / h_i, "k-", lw=1.2, label="true h / h_i")
            ax.set_ylabel("h / h_i")
        for est in estimators:
            r = results.get((case, est))
            if r is None or r.frame is None:
                continue
            e = r.frame
            if quantity == "delta":
                ax.plot(e.time_s, e[col] * scale, color=estimator_color(est), lw=1.0,
                        label=f"{estimator_label(est)} (RMS {r.metrics['rms_pct']:.2f} %)")
            elif "h_W_m2K" in e:
                ax.plot(e.time_s, e.h_W_m2K / h_i, color=estimator_color(est), lw=1.0,
                        label=estimator_label(est))
        ax.set_title(case, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"{name.replace('fig', 'Fig. ').replace('_', '.')}: {title}", fontsize=10)
    target = out / f"{name}.png"
    save_figure(fig, target)
    return target
