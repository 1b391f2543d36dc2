"""tunebench: reproduce, tune and benchmark ESSVSC servo controllers (ABCA, BSMCA, PID)."""

import importlib
from typing import Any

from tunebench._numba_cache import drop_stale_cache

drop_stale_cache()  # before anything compiled is loaded

# ruff: noqa: E402

from tunebench.errors import TunebenchError
from tunebench.version import __version__

# Every other public name is imported when first used (PEP 562): numba, scipy and pandas (the
# simulator, the scenarios), optuna and scipy.stats (tuning, the gate) take seconds to import,
# and the command line's help and its one-line errors need none of them.
_LAZY = {
    "PAPER_CONTROLLERS": "tunebench.controllers",
    "REGISTRY": "tunebench.controllers",
    "Controller": "tunebench.controllers",
    "get_controller": "tunebench.controllers",
    "PlantParams": "tunebench.model.plant",
    "PAPER_SCENARIOS": "tunebench.model.scenario",
    "Scenario": "tunebench.model.scenario",
    "ScenarioError": "tunebench.model.scenario",
    "available_scenarios": "tunebench.model.scenario",
    "load_scenario": "tunebench.model.scenario",
    "Disturbance": "tunebench.model.signals",
    "Reference": "tunebench.model.signals",
    "TRACE_COLUMNS": "tunebench.sim.batch",
    "Abort": "tunebench.sim.batch",
    "Member": "tunebench.sim.batch",
    "Result": "tunebench.sim.batch",
    "simulate": "tunebench.sim.batch",
    "simulate_batch": "tunebench.sim.batch",
    "METRICS": "tunebench.sim.metrics",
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
