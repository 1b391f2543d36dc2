"""tunebench: reproduce, tune and benchmark ESSVSC servo controllers (ABCA, BSMCA, PID)."""

from tunebench._numba_cache import drop_stale_cache

drop_stale_cache()  # before anything compiled is loaded

# ruff: noqa: E402

from tunebench.controllers import PAPER_CONTROLLERS, REGISTRY, Controller, get_controller
from tunebench.errors import TunebenchError
from tunebench.metrics import METRICS
from tunebench.plant import PlantParams
from tunebench.scenario import (
    PAPER_SCENARIOS,
    Scenario,
    ScenarioError,
    available_scenarios,
    load_scenario,
)
from tunebench.signals import Disturbance, Reference
from tunebench.simulator import TRACE_COLUMNS, Member, Result, simulate, simulate_batch

__version__ = "0.1.0"

__all__ = [
    "METRICS",
    "PAPER_CONTROLLERS",
    "PAPER_SCENARIOS",
    "REGISTRY",
    "TRACE_COLUMNS",
    "Controller",
    "Disturbance",
    "Member",
    "PlantParams",
    "Reference",
    "Result",
    "Scenario",
    "ScenarioError",
    "TunebenchError",
    "__version__",
    "available_scenarios",
    "get_controller",
    "load_scenario",
    "simulate",
    "simulate_batch",
]
