"""tunebench: reproduce, tune and benchmark ESSVSC servo controllers (ABCA, BSMCA, PID)."""

from tunebench._numba_cache import drop_stale_cache

drop_stale_cache()  # before anything compiled is loaded

# ruff: noqa: E402

from tunebench.check import CheckReport, check_gains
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
from tunebench.simulator import TRACE_COLUMNS, Abort, Member, Result, simulate, simulate_batch
from tunebench.tune import SPACES, Objective, SearchSpace, TuneResult, search_space, tune_controller

__version__ = "0.1.0"

__all__ = [
    "METRICS",
    "PAPER_CONTROLLERS",
    "PAPER_SCENARIOS",
    "REGISTRY",
    "SPACES",
    "TRACE_COLUMNS",
    "Abort",
    "CheckReport",
    "Controller",
    "Disturbance",
    "Member",
    "Objective",
    "PlantParams",
    "Reference",
    "Result",
    "Scenario",
    "ScenarioError",
    "SearchSpace",
    "TuneResult",
    "TunebenchError",
    "__version__",
    "available_scenarios",
    "check_gains",
    "get_controller",
    "load_scenario",
    "search_space",
    "simulate",
    "simulate_batch",
    "tune_controller",
]
