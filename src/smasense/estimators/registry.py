"""The estimators, one spec each: ``make_estimator`` and the command line find them here.

An estimator is a subclass of :class:`~smasense.estimators.base.Estimator` (``reset``,
``_current``, ``_step``) and an :class:`EstimatorSpec` registered with
:func:`register_estimator`; ``docs/estimators.md`` shows how to add one.

>>> from smasense.estimators import estimator_names
>>> "pf-h" in estimator_names()
True
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from ..errors import InputError
from ..schema import close_match


@dataclass(frozen=True)
class EstimatorSpec:
    """``build(model, particles=..., resampling=..., seed=..., **options)`` returns the
    estimator for a :class:`~smasense.estimators.model.FilterModel`. Every estimator takes
    ``particles``, ``resampling`` and ``seed`` (those that do not sample ignore them);
    ``model_file`` marks one that needs a trained model (``--model``): a file, or the
    model itself as ``trained=``; ``model_hint`` names the command that makes one.
    ``particles``: the count a sampling estimator takes when none is given, one that meets
    its documented accuracy in real time on one core (D49)."""

    name: str
    build: Callable
    description: str
    label: str = ""
    color: str = "tab:gray"
    model_file: bool = False
    model_hint: str = ""
    samples: bool = False  # whether particles, resampling and seed matter
    particles: int = 1000

    def __post_init__(self):
        if not self.label:
            object.__setattr__(self, "label", self.name)


_ESTIMATORS: dict[str, EstimatorSpec] = {}


def register_estimator(spec: EstimatorSpec, replace: bool = False) -> EstimatorSpec:
    if spec.name in _ESTIMATORS and not replace:
        raise ValueError(f"estimator {spec.name!r} is registered")
    _ESTIMATORS[spec.name] = spec
    return spec


def unregister_estimator(name: str) -> None:
    _ESTIMATORS.pop(name)


def estimator_names() -> tuple[str, ...]:
    return tuple(_ESTIMATORS)


def estimator_spec(name: str) -> EstimatorSpec:
    try:
        return _ESTIMATORS[name]
    except (KeyError, TypeError):
        raise InputError("estimator", str(name), f"unknown estimator"
                         f"{close_match(name, _ESTIMATORS)}; valid: "
                         f"{', '.join(_ESTIMATORS)}") from None


def make_estimator(name: str, model, particles: int | None = None,
                   resampling: str = "systematic", seed: int = 0, **options):
    """An estimator by name (the CLI's ``--estimator``) for a filter model. ``particles``:
    None for the estimator's own count (its spec's: 1000; ``pf-h-wire`` 4000, D49).
    ``threads``: the cores a particle filter propagates on (default all; the others run on
    one)."""
    spec = estimator_spec(name)
    if particles is None:
        particles = spec.particles
    threads = options.pop("threads", None)
    if threads is not None and spec.samples:  # the particle filters' cores (others: one)
        options["threads"] = threads
    model_file = options.pop("model_file", None)
    trained = options.pop("trained", None)
    if spec.model_file:
        if model_file is None and trained is None:
            raise InputError("model_file", None, f"estimator {name} needs a trained model"
                             + (f" ({spec.model_hint})" if spec.model_hint else ""))
        options.update(model_file=model_file, trained=trained)
    elif model_file is not None or trained is not None:
        takers = ", ".join(n for n, s in _ESTIMATORS.items() if s.model_file) or "none"
        raise InputError("model_file", None, f"estimator {name} takes no model file (those "
                         f"that do: {takers})")
    return spec.build(model, particles=particles, resampling=resampling, seed=seed, **options)
