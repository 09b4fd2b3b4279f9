"""Helpers shared by the reproductions: tables written as Markdown and CSV."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..fileio import atomic_path, write_text_atomic


def write_table(frame: pd.DataFrame, out_dir: Path, stem: str, title: str,
                float_format: str = "{:.4g}", note: str = "") -> list[Path]:
    """Write ``stem.csv`` and ``stem.md``; returns the two paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path = out_dir / f"{stem}.csv"
    md_path = out_dir / f"{stem}.md"
    with atomic_path(csv_path) as tmp:
        frame.to_csv(tmp, index=False)
    write_text_atomic(md_path, markdown_table(frame, title, float_format, note))
    return [csv_path, md_path]


def markdown_table(frame: pd.DataFrame, title: str = "", float_format: str = "{:.4g}",
                   note: str = "") -> str:
    def fmt(v):
        if isinstance(v, float):
            return float_format.format(v)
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
