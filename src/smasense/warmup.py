"""Compile the numba kernels before a command needs them (D31, D32).

The first run of a command on a machine compiles every kernel it uses (about a minute on 2
cores) and numba caches them; every later run loads the cache. ``compile_kernels`` runs a
tiny workload through each group of kernels in turn -- the material model, the actuator,
the Kalman filters, the particle filters on one and on all cores -- so that the first run
can show a progress bar by group (``smasense compile``, and any compiling command at a
terminal when the cache is missing) instead of a silent minute.
"""

from __future__ import annotations

import functools
from collections.abc import Callable


def _material() -> None:
    from .material import Material, run_strain_path, run_stress_path

    m = Material.from_preset("wire-table4.3")
    run_strain_path(m, [0.0, 0.05, 0.0], 340.0, steps_per_segment=20)
    run_stress_path(m, [150e6, 150e6, 150e6], [300.0, 380.0, 300.0], steps_per_segment=20)


@functools.cache
def _short_run():
    """The short run the estimator groups share."""
    from .experiments import RunData, case_scenario, run_scenario

    full = run_scenario(case_scenario("PH-L-V-medium"))
    # through the first heating and the fan: every branch of the models is reached
    return RunData(full.frame.iloc[:400].reset_index(drop=True), full.meta)


def _estimate(name: str, **kw) -> None:
    from .estimators import FilterModel, make_estimator

    run = _short_run()
    make_estimator(name, FilterModel.from_rig(run.rig), seed=1, **kw).run(run)


def _gaussian() -> None:
    _estimate("ekf")
    _estimate("ukf-h")


def _particle() -> None:
    _estimate("pf-h", particles=20, threads=1)
    _estimate("pf-h", particles=200)  # on every core (D30)


STAGES: tuple[tuple[str, Callable[[], None]], ...] = (
    ("material model", _material),
    ("actuator model", _short_run),
    ("Kalman filters", _gaussian),
    ("particle filters", _particle),
)


def compile_kernels(report: Callable[[int, str], None] | None = None) -> None:
    """Run every group of kernels once (compiling what the cache lacks); ``report(done,
    label)`` before each group (the groups done, the one that starts) and at the end."""
    for k, (label, stage) in enumerate(STAGES):
        if report is not None:
            report(k, label)
        stage()
    if report is not None:
        report(len(STAGES), "")
