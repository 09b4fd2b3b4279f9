"""Matplotlib set-up shared by every figure (headless backend, atomic PNG writes)."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")  # figures are files; no screen is needed or assumed
import matplotlib.pyplot as plt  # noqa: E402

from .fileio import atomic_path  # noqa: E402

__all__ = ["plt", "save_figure"]


def save_figure(fig, path: str | os.PathLike, dpi: int = 130) -> None:
    """Write a figure as PNG without leaving a partial file behind, then close it."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png", bbox_inches="tight")
    plt.close(fig)
