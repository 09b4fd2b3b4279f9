"""Sensorless position control on the virtual rig: a controller closes the loop on an
estimator's output (or on the laser, or not at all), the truth stepping with the commanded
supply voltage and the scenario's fan events (docs/control.md)."""

from .loop import ControlResult, control_scenario, run_control
from .references import REFERENCES, reference

__all__ = ["REFERENCES", "ControlResult", "control_scenario", "reference", "run_control"]
