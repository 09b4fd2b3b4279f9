"""The actuator systems, one spec each: what every other layer asks of a system.

A system is one module that defines its actuator class (a subclass of
:class:`~smasense.systems.actuator.Actuator` that packs its geometry into one of the compiled
mechanism kinds of :mod:`smasense.systems.coupled`), its rig's sensor channels, and a
:class:`SystemSpec`, registered with :func:`register_system`. The presets, scenarios, the
virtual rig, run files, the estimators, the LSTM, the case matrix and the command line read
the spec; none of them names a system. ``docs/systems.md`` shows how to add one.

>>> from smasense.systems import system_spec
>>> system_spec("NL").name, system_spec("manipulator").coordinate.column
('manipulator', 'theta_rad')
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ..errors import InputError
from ..schema import close_match


@dataclass(frozen=True)
class Coordinate:
    """The system's output: the generalised coordinate x of its mechanism.

    ``span``: how errors are normalised -- "max" (the reference's largest |x|, the V-wire's
    δ_max) or "range" (its range, the manipulator's θ_span).
    """

    symbol: str  # "delta", "theta"
    unit: str  # SI: "m", "rad"
    description: str  # "displacement δ", "link angle θ"
    display_unit: str  # what people read: "mm", "deg"
    display_scale: float  # SI value times this is in the display unit
    span: str = "max"
    span_label: str = "x_max"  # its name in metrics and tables: "delta_max", "theta_span"
    still_below: float = 1e-6  # a reference that moves less than this has no span
    # |x| beyond this no actuator of the kind reaches: an estimate there is a broken model
    # file (a coefficient of 1e300), not an estimate
    physical_limit: float = math.inf

    @property
    def column(self) -> str:
        """The estimate table's column: ``delta_m``, ``theta_rad``."""
        return f"{self.symbol}_{self.unit}"

    @property
    def truth_column(self) -> str:
        return f"true_{self.column}"

    @property
    def sensor_column(self) -> str:
        """The rig's sensor of the coordinate (laser, encoder): ``measured_delta_m``."""
        return f"measured_{self.column}"

    @property
    def prior_column(self) -> str:
        """The a-priori estimate of the Gaussian filters: ``delta_prior_m``."""
        return f"{self.symbol}_prior_{self.unit}"

    def span_of(self, values) -> float:
        import numpy as np

        values = np.asarray(values, dtype=float)
        if self.span == "range":
            return float(np.max(values) - np.min(values))
        return float(np.max(np.abs(values)))

    def shown_span(self, values) -> str:
        """What a run's coordinate covers: ``delta max 9.80 mm``, ``theta -37.0 to -7.5 deg``."""
        import numpy as np

        values = np.asarray(values, dtype=float)
        if self.span == "range":
            return f"{self.symbol} {self.shown(values.min(), 1)} to {self.shown(values.max(), 1)}"
        return f"{self.symbol} max {self.shown(self.span_of(values))}"

    def shown(self, value: float, digits: int = 2) -> str:
        """A value in the display unit: ``9.80 mm``, ``-7.5 deg``."""
        return f"{value * self.display_scale:.{digits}f} {self.display_unit}"


DISPLACEMENT = Coordinate("delta", "m", "displacement δ", "mm", 1e3, "max", "delta_max", 1e-6,
                          physical_limit=1.0)  # a metre: more than any actuator wire's length
ANGLE = Coordinate("theta", "rad", "link angle θ", "deg", 180.0 / math.pi, "range", "theta_span",
                   1e-5, physical_limit=2 * math.pi)  # a full turn of the link


@dataclass(frozen=True)
class SystemSpec:
    """Everything smasense needs to know of one actuator system.

    - ``actuator``: the class; ``actuator.from_preset(preset, ambient_temperature=...,
      series_resistor=..., model=..., hardening=..., yield_function=..., tolerances=...)``
    - ``measure(rig, rng, truth)``: the rig's sensor channels of this system from the
      sampled truth (a dict of arrays: ``time_s``, ``states``, the coordinate at rest
      ``x0``, the lagged temperature, ``sample_rate_Hz``, ``area_m2``); returns columns
    - ``sensor_roles``: column-mapping roles of those sensors for users' data,
      ``{role: (run column, quantity)}`` (quantities of ``experiments.runfile.UNITS``)
    - ``extra_truth(states, actuator)``: truth columns beyond the shared ones
    - ``cases``: the named forced-cooling matrix, if the study has one for the system:
      a tag (``L``), the protocols of PH and PC, the fan cases (roman numerals)
    - ``process_noise_temperature_K``: the particle filters' process noise on T
    - ``plain_pf_temperature_noise_K``: the plain PF's, if not that (D45)
    - ``transforming_stress_noise_Pa``: the plain PF's process noise on σ for a particle
      whose step ends mid-transformation (D45); elsewhere, and in PF-h, the study's 0.1 MPa
    - ``calibration_levels``: levels of the ``calibration`` protocol for the matrix's wire
      (the run a baseline map or a preset is fitted on, ``CAL-<tag>``)
    """

    name: str
    aliases: tuple[str, ...]
    actuator: type
    default_preset: str
    preset_group: str
    coordinate: Coordinate
    measure: Callable[[Any, Any, dict], dict]
    sensor_roles: dict[str, tuple[str, str]] = field(default_factory=dict)
    extra_truth: Callable[[Any, Any], dict] | None = None
    case_tag: str | None = None
    case_protocols: dict[str, str] = field(default_factory=dict)
    case_romans: tuple[str, ...] = ()
    process_noise_temperature_K: float = 0.01
    plain_pf_temperature_noise_K: float | None = None
    transforming_stress_noise_Pa: float = 6e6
    calibration_levels: dict[str, float] = field(default_factory=dict)
    sensor_name: str = "sensor"  # the rig's sensor of the coordinate, in figures: "laser"
    label: str = ""
    description: str = ""

    def __post_init__(self):
        if not self.label:
            object.__setattr__(self, "label", self.name)


_SYSTEMS: dict[str, SystemSpec] = {}
_ALIASES: dict[str, str] = {}


def register_system(spec: SystemSpec, replace: bool = False) -> SystemSpec:
    """Add a system; its name and aliases must be new (unless ``replace``)."""
    names = (spec.name, *spec.aliases)
    if not replace:
        for name in names:
            if name in _ALIASES:
                raise ValueError(f"system name {name!r} is taken by {_ALIASES[name]!r}")
    _SYSTEMS[spec.name] = spec
    for name in names:
        _ALIASES[name] = spec.name
    spec.actuator.SYSTEM = spec.name
    return spec


def unregister_system(name: str) -> None:
    """Remove a system (for tests that add one)."""
    spec = _SYSTEMS.pop(name)
    for alias in (spec.name, *spec.aliases):
        _ALIASES.pop(alias, None)


def system_names() -> tuple[str, ...]:
    return tuple(_SYSTEMS)


def all_systems() -> tuple[SystemSpec, ...]:
    return tuple(_SYSTEMS.values())


def system_spec(name: str, source: str = "system") -> SystemSpec:
    """The spec of a system by name or alias; one InputError that lists the valid names."""
    try:
        return _SYSTEMS[_ALIASES[name]]
    except (KeyError, TypeError):
        valid = ", ".join(f"{s.name} ({', '.join(s.aliases)})" if s.aliases else s.name
                          for s in _SYSTEMS.values())
        raise InputError(source, str(name), f"unknown system{close_match(name, _ALIASES)}; "
                         f"valid: {valid}") from None


def check_system(name: Any) -> str | None:
    """A schema check: None if ``name`` names a registered system, else the problem."""
    if isinstance(name, str) and name in _ALIASES:
        return None
    valid = ", ".join(_ALIASES)
    return f"unknown system {name!r}{close_match(str(name), _ALIASES)}; valid: {valid}"


def spec_of(actuator) -> SystemSpec:
    """The spec of an actuator object (by the class it was registered with)."""
    return system_spec(type(actuator).SYSTEM)
