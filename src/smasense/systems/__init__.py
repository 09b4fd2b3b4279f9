"""Actuator systems (Chs 3-5): the material model coupled with heat balance, kinematics,
equilibrium or dynamics, and the wire's resistance."""

from .vwire import INPUT_TOTAL, INPUT_WIRE, VWireActuator

__all__ = ["INPUT_TOTAL", "INPUT_WIRE", "VWireActuator"]
