"""tunebench: reproduce, tune and benchmark ESSVSC servo controllers (ABCA, BSMCA, PID)."""

import importlib
from typing import Any

from tunebench._numba_cache import drop_stale_cache

drop_stale_cache()  # before anything compiled is loaded

# ruff: noqa: E402

from tunebench.controllers import PAPER_CONTROLLERS, REGISTRY, Controller, get_controller
from tunebench.errors import TunebenchError
from tunebench.model.plant import PlantParams
from tunebench.model.scenario import (
    PAPER_SCENARIOS,
    Scenario,
    ScenarioError,
    available_scenarios,
    load_scenario,
)
from tunebench.model.signals import Disturbance, Reference
from tunebench.sim.batch import TRACE_COLUMNS, Abort, Member, Result, simulate, simulate_batch
from tunebench.sim.metrics import METRICS
from tunebench.version import __version__

# Imported when first used: the gate needs scipy.stats and tuning needs optuna (0.5-1 s of
# imports together) that simulate, bench and report never use.
_LAZY = {
    "CheckReport": "tunebench.tuning.check",
    "check_gains": "tunebench.tuning.check",
    "SPACES": "tunebench.tuning.loop",
    "Objective": "tunebench.tuning.loop",
    "SearchSpace": "tunebench.tuning.loop",
    "TuneResult": "tunebench.tuning.loop",
    "search_space": "tunebench.tuning.loop",
    "tune_controller": "tunebench.tuning.loop",
    "Identification": "tunebench.identification",
    "IdentifyError": "tunebench.identification",
    "identify": "tunebench.identification",
    "read_record": "tunebench.identification",
    "MarginSearch": "tunebench.margins",
    "search_margins": "tunebench.margins",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'tunebench' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})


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
    "Identification",
    "IdentifyError",
    "MarginSearch",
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
    "identify",
    "load_scenario",
    "read_record",
    "search_margins",
    "search_space",
    "simulate",
    "simulate_batch",
    "tune_controller",
]
