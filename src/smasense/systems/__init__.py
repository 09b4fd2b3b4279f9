"""Actuator systems (Chs 3-5): the material model coupled with heat balance, kinematics,
equilibrium or dynamics, and the wire's resistance; one registry of them.

- :class:`VWireActuator` -- the spring-biased V-shaped wire (Chs 3-4), system ``v-wire``
- :class:`Manipulator` -- the rotary manipulator (Ch. 5), system ``manipulator``
- :func:`register_system`, :func:`system_spec` -- the registry every layer reads
  (:mod:`smasense.systems.registry`; ``docs/systems.md`` shows how to add a system)
- :mod:`smasense.systems.coupled` -- the compiled time step every system shares
"""

# isort: off
# the V-wire registers first: the study's order, in listings and the case matrix
from .vwire import INPUT_TOTAL, INPUT_WIRE, VWIRE, VWireActuator
from .manipulator import MANIPULATOR, Manipulator
# isort: on
from .actuator import Actuator
from .registry import (
    ANGLE,
    DISPLACEMENT,
    Coordinate,
    SystemSpec,
    all_systems,
    check_system,
    register_system,
    spec_of,
    system_names,
    system_spec,
    unregister_system,
)

__all__ = [
    "ANGLE",
    "DISPLACEMENT",
    "INPUT_TOTAL",
    "INPUT_WIRE",
    "MANIPULATOR",
    "VWIRE",
    "Actuator",
    "Coordinate",
    "Manipulator",
    "SystemSpec",
    "VWireActuator",
    "all_systems",
    "check_system",
    "register_system",
    "spec_of",
    "system_names",
    "system_spec",
    "unregister_system",
]
