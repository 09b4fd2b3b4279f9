"""Calibration: fit a preset to the user's own wire (``smasense calibrate``) from runs with
the coordinate's sensor, with an identifiability report (docs/calibration.md, D29)."""

from .actuator import CalibrationResult, CalibrationRun, calibrate_actuator, load_run
from .fit import FreeParameter, analyse, select_identifiable

__all__ = ["CalibrationResult", "CalibrationRun", "FreeParameter", "analyse",
           "calibrate_actuator", "load_run", "select_identifiable"]
