"""Virtual experiments (Chs 3-5): protocols, scenarios, the forced-cooling matrix, the
measurement chain and run files."""

from .cases import case_names, case_scenario
from .runfile import RunData, import_measurements, load_mapping, read_run, read_table, write_run
from .scenario import Scenario, load_scenario, scenario_from_dict
from .simulate import run_scenario, simulate_truth

__all__ = [
    "RunData",
    "Scenario",
    "case_names",
    "case_scenario",
    "import_measurements",
    "load_mapping",
    "load_scenario",
    "read_run",
    "read_table",
    "run_scenario",
    "scenario_from_dict",
    "simulate_truth",
    "write_run",
]
