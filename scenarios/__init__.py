"""Scenario files: built-ins by name, or any TOML file by path.

>>> from scenarios import load_scenario
>>> sc = load_scenario("paper-dos", sets=["controller.k_u=[50, 50, 50]"], seed=3)
"""

from scenarios.loader import (
    SCENARIOS,
    describe_scenarios,
    dump_toml,
    load_scenario,
    resolve_controller,
)
from scenarios.schema import Scenario

#: The scenario ``make run`` runs and warm node processes are warmed on.
DEFAULT_SCENARIO = "paper-dos"

__all__ = [
    "DEFAULT_SCENARIO",
    "SCENARIOS",
    "Scenario",
    "describe_scenarios",
    "dump_toml",
    "load_scenario",
    "resolve_controller",
]
