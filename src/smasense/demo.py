"""The README's main job: a demonstration on built-in defaults.

For now it is the Chapter 2 minor-loop study (figures and the start-stress table);
later issues replace it with a forced-cooling self-sensing case.
"""

from __future__ import annotations

from pathlib import Path

from .reproduce.ch2 import reproduce_ch2


def run_demo(out_dir: str | Path) -> list[str]:
    out = Path(out_dir)
    lines = [f"smasense demo: Chapter 2 minor loops of the three models -> {out}/"]
    lines += reproduce_ch2(out, steps_per_segment=400)
    return lines
