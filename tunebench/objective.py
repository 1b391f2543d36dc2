"""The tuning objective: one error metric per scenario, aggregated over the scenarios.

A gain set is simulated on every scenario (all gain sets of a batch in one compiled call) and
judged by :meth:`Objective._judge`: its value, whether it failed (diverged, metric not finite)
and by how much it exceeds the valve-input limit (an Optuna constraint).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from tunebench.controllers import get_controller
from tunebench.errors import TunebenchError, TuneError
from tunebench.scenario import Scenario
from tunebench.simulator import Member, simulate_batch

__all__ = ["AGGREGATES", "DEFAULT_U_LIMIT", "OBJECTIVE_METRICS", "Evaluation", "Objective"]

# Error metrics where smaller is better (see metrics.py); the objective picks one.
OBJECTIVE_METRICS: tuple[str, ...] = ("rms", "max_abs", "iae", "std", "peak_to_peak")
AGGREGATES: tuple[str, ...] = ("mean", "max")
DEFAULT_U_LIMIT = 10.0  # V, the usual rated input of a servo valve


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """One gain set over the objective's scenarios; ``value`` is None for a failed trial."""

    value: float | None
    scores: tuple[float, ...]  # the metric per scenario, inf where the loop diverged
    u_max_abs: float  # V, the largest valve input over all scenarios
    reason: str = ""  # why it failed
    excess: float = 0.0  # V, u_max_abs - u_limit; > 0 makes the trial infeasible

    @property
    def feasible(self) -> bool:
        return self.value is not None and not self.excess > 0.0


@dataclasses.dataclass(frozen=True)
class Objective:
    """A metric of one controller's closed loop per scenario, aggregated over scenarios.

    ``u_limit`` (V) bounds the valve input the gains may ask for on any scenario: the paper's
    scenarios do not saturate the valve, so without a bound the search would buy tracking with
    inputs of kilovolts. A gain set over the bound is infeasible (an Optuna constraint
    u_max_abs - u_limit > 0), never the best. ``inf`` switches it off.
    """

    controller: str
    scenarios: tuple[Scenario, ...]
    metric: str = "rms"
    aggregate: str = "mean"
    u_limit: float = DEFAULT_U_LIMIT

    def __post_init__(self) -> None:
        object.__setattr__(self, "controller", get_controller(self.controller).name)
        if self.metric not in OBJECTIVE_METRICS:
            raise TuneError(
                f"unknown metric {self.metric!r} (metrics: {', '.join(OBJECTIVE_METRICS)})"
            )
        if self.aggregate not in AGGREGATES:
            raise TuneError(
                f"unknown aggregate {self.aggregate!r} (aggregates: {', '.join(AGGREGATES)})"
            )
        if not self.u_limit > 0.0:
            raise TuneError(f"--u-limit must be > 0 V, got {self.u_limit!r}")
        if not self.scenarios:
            raise TuneError("no scenarios to tune on")
        names = [sc.name for sc in self.scenarios]
        if len(set(names)) != len(names):
            raise TuneError(f"scenario names repeat: {', '.join(names)}")

    @property
    def scenario_names(self) -> tuple[str, ...]:
        return tuple(sc.name for sc in self.scenarios)

    def describe(self) -> dict[str, Any]:
        """JSON-able identity: metric, aggregate, scenario names and a digest of their content."""
        digest = hashlib.sha256()
        for sc in self.scenarios:
            digest.update(repr(dataclasses.replace(sc, source="")).encode())
        return {
            "metric": self.metric,
            "aggregate": self.aggregate,
            "scenarios": list(self.scenario_names),
            "scenario_digest": digest.hexdigest()[:16],
            "u_limit": self.u_limit if math.isfinite(self.u_limit) else "inf",
        }

    def combine(self, scores: Sequence[float]) -> float:
        return float(np.mean(scores) if self.aggregate == "mean" else np.max(scores))

    def evaluate(self, gain_sets: Sequence[Mapping[str, Any]]) -> list[Evaluation]:
        """Every gain set on every scenario in one batch simulation."""
        ctrl = get_controller(self.controller)
        out: list[Evaluation | None] = [None] * len(gain_sets)
        members = []
        valid = []
        for i, gains in enumerate(gain_sets):
            try:
                for sc in self.scenarios:
                    ctrl.resolve(gains, sc.model)
            except TunebenchError as exc:
                out[i] = Evaluation(None, (math.inf,) * len(self.scenarios), math.inf, str(exc))
                continue
            valid.append(i)
            members += [Member(sc, ctrl.name, gains, label=f"set{i}") for sc in self.scenarios]
        if members:
            table = simulate_batch(members).metrics
            n = len(self.scenarios)
            scores = table[self.metric].to_numpy().reshape(len(valid), n)
            u_max = table["u_max_abs"].to_numpy().reshape(len(valid), n)
            diverged = table["diverged"].to_numpy().reshape(len(valid), n)
            for row, i in enumerate(valid):
                out[i] = self._judge(scores[row], u_max[row], diverged[row])
        return [ev for ev in out if ev is not None]

    def _judge(self, scores: np.ndarray, u_max: np.ndarray, diverged: np.ndarray) -> Evaluation:
        names = self.scenario_names
        reason = ""
        if diverged.any():
            reason = "diverged on " + ", ".join(
                n for n, d in zip(names, diverged, strict=True) if d
            )
        elif not np.isfinite(scores).all():
            bad = [n for n, s in zip(names, scores, strict=True) if not math.isfinite(s)]
            reason = f"{self.metric} not finite on " + ", ".join(bad)
        value = None if reason else self.combine(scores)
        peak = float(np.max(u_max))
        return Evaluation(
            value, tuple(float(s) for s in scores), peak, reason, excess=peak - self.u_limit
        )
