"""The tuning objective: one error metric per scenario, aggregated over the scenarios.

A multi-objective study (``objectives``, 2 or 3 metrics, e.g. rms and u_tv: the Pareto front
of :mod:`tunebench.pareto`) aggregates each metric the same way; the first is ``metric``, and
one objective is exactly the single-objective case.

A gain set is simulated on every scenario (all gain sets of a batch in one compiled call) and
judged by :meth:`Objective.judge`: its value, whether it failed (diverged, metric not finite)
and by how much it exceeds the effort limits (Optuna constraints): the valve demand before the
command limit, and the fraction of steps at that limit.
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
from tunebench.metrics import EFFORT_METRICS
from tunebench.scenario import Scenario
from tunebench.simulator import Member, simulate_batch

__all__ = [
    "AGGREGATES",
    "DEFAULT_MAX_SAT_FRACTION",
    "DEFAULT_U_LIMIT",
    "OBJECTIVE_METRICS",
    "PARETO_METRICS",
    "Evaluation",
    "Objective",
    "effort_violations",
]

# Error metrics where smaller is better (see metrics.py); the objective picks one.
OBJECTIVE_METRICS: tuple[str, ...] = ("rms", "max_abs", "iae", "std", "peak_to_peak")
# A multi-objective study may also minimise an effort: error against effort is the trade-off.
PARETO_METRICS: tuple[str, ...] = OBJECTIVE_METRICS + EFFORT_METRICS
AGGREGATES: tuple[str, ...] = ("mean", "max")
DEFAULT_U_LIMIT = 10.0  # V, the usual rated input of a servo valve
# At most 1 % of the control steps with the demand at the command limit: a loop that tracks
# within its actuator saturates only in short transients (the paper's ABCA on rig-table2:
# 0.0008 %), while the best ABCA a search finds with neither effort bound sits at the limit in
# 53 % of the steps (README "A realistic rig").
DEFAULT_MAX_SAT_FRACTION = 0.01


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """One gain set over the objective's scenarios; ``value`` is None for a failed trial.

    ``constraints`` (name -> excess over the limit; > 0 makes the trial infeasible):
    ``u_demand_over_limit`` (V) and ``sat_fraction_over_limit``.
    """

    value: float | None
    scores: tuple[float, ...]  # the metric per scenario, inf where the loop diverged
    u_demand_max_abs: float  # V, the largest valve input asked for on any scenario
    sat_fraction: float  # the largest fraction of steps at the command limit on any scenario
    reason: str = ""  # why it failed
    constraints: dict[str, float] = dataclasses.field(default_factory=dict)
    values: tuple[float, ...] = ()  # every objective (value first) of a multi-objective study

    @property
    def feasible(self) -> bool:
        return self.value is not None and not any(v > 0.0 for v in self.constraints.values())

    def violations(self, objective: Objective) -> str:
        """Which effort limits the gains break, for a trial's fail_reason and for check."""
        return effort_violations(
            self.u_demand_max_abs, self.sat_fraction, objective.u_limit, objective.max_sat_fraction
        )


def effort_violations(
    u_demand: float, sat_fraction: float, u_limit: float, max_sat_fraction: float
) -> str:
    """'' when within both effort limits, else what is over which limit."""
    parts = []
    if not u_demand <= u_limit:
        parts.append(f"asks for |u| up to {u_demand:.4g} V > u_limit {u_limit:.4g} V")
    if not sat_fraction <= max_sat_fraction:
        parts.append(
            f"at the command limit in {100 * sat_fraction:.3g} % of the steps"
            f" > max_sat_fraction {100 * max_sat_fraction:.3g} %"
        )
    return "; ".join(parts)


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
    max_sat_fraction: float = DEFAULT_MAX_SAT_FRACTION
    objectives: tuple[str, ...] = ()  # several: a multi-objective study, metric first

    def __post_init__(self) -> None:
        object.__setattr__(self, "controller", get_controller(self.controller).name)
        objectives = tuple(self.objectives)
        if len(objectives) == 1:  # one objective is the single-objective study
            object.__setattr__(self, "metric", objectives[0])
            objectives = ()
        object.__setattr__(self, "objectives", objectives)
        if objectives:
            if not 2 <= len(objectives) <= 3:
                raise TuneError(f"--objective: 2 or 3 objectives, got {len(objectives)}")
            for m in objectives:
                if m not in PARETO_METRICS:
                    raise TuneError(
                        f"--objective: unknown metric {m!r} (metrics: {', '.join(PARETO_METRICS)})"
                    )
            if objectives[0] not in OBJECTIVE_METRICS:
                raise TuneError(
                    f"--objective: the first objective is the error, one of"
                    f" {', '.join(OBJECTIVE_METRICS)}; got {objectives[0]!r}"
                )
            if len(set(objectives)) != len(objectives):
                raise TuneError(f"--objective: a metric repeats: {', '.join(objectives)}")
            object.__setattr__(self, "metric", objectives[0])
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
        if not 0.0 <= self.max_sat_fraction <= 1.0:
            raise TuneError(f"--max-sat-fraction must be in [0, 1], got {self.max_sat_fraction!r}")
        if not self.scenarios:
            raise TuneError("no scenarios to tune on")
        names = [sc.name for sc in self.scenarios]
        if len(set(names)) != len(names):
            raise TuneError(f"scenario names repeat: {', '.join(names)}")

    @property
    def scenario_names(self) -> tuple[str, ...]:
        return tuple(sc.name for sc in self.scenarios)

    @property
    def metrics(self) -> tuple[str, ...]:
        """What the study minimises: ``metric``, or every one of a multi-objective study."""
        return self.objectives or (self.metric,)

    def describe(self) -> dict[str, Any]:
        """JSON-able identity: metric, aggregate, scenario names and a digest of their content."""
        digest = hashlib.sha256()
        for sc in self.scenarios:
            digest.update(repr(dataclasses.replace(sc, source="")).encode())
        multi = {"objectives": list(self.objectives)} if self.objectives else {}
        return {
            "metric": self.metric,
            **multi,
            "aggregate": self.aggregate,
            "scenarios": list(self.scenario_names),
            "scenario_digest": digest.hexdigest()[:16],
            "u_limit": self.u_limit if math.isfinite(self.u_limit) else "inf",
            "u_limit_on": "demand",  # judged before the command limit (since the rig issue)
            "max_sat_fraction": self.max_sat_fraction,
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
                inf = math.inf
                out[i] = Evaluation(None, (inf,) * len(self.scenarios), inf, inf, str(exc))
                continue
            valid.append(i)
            members += [Member(sc, ctrl.name, gains, label=f"set{i}") for sc in self.scenarios]
        if members:
            table = simulate_batch(members).metrics
            n = len(self.scenarios)
            columns = (*self.metrics, "u_demand_max_abs", "sat_fraction", "diverged")
            per_set = [table[c].to_numpy().reshape(len(valid), n) for c in columns]
            k = len(self.metrics)
            for row, i in enumerate(valid):
                first, *others = (a[row] for a in per_set[:k])
                out[i] = self.judge(first, *(a[row] for a in per_set[k:]), others=others)
        return [ev for ev in out if ev is not None]

    def judge(
        self,
        scores: np.ndarray,
        u_demand: np.ndarray,
        sat_fraction: np.ndarray,
        diverged: np.ndarray,
        others: Sequence[np.ndarray] = (),
    ) -> Evaluation:
        """One gain set's metrics per scenario -> its value, or why it failed, and how far it
        is over the effort limits (the valve demand before clipping, and the saturation).
        ``others``: the other objectives' metrics per scenario, in ``objectives`` order."""
        names = self.scenario_names
        reason = ""
        if diverged.any():
            reason = "diverged on " + ", ".join(
                n for n, d in zip(names, diverged, strict=True) if d
            )
        for metric, values in zip(self.metrics, (scores, *others), strict=True):
            if reason:
                break
            if not np.isfinite(values).all():
                bad = [n for n, s in zip(names, values, strict=True) if not math.isfinite(s)]
                reason = f"{metric} not finite on " + ", ".join(bad)
        value = None if reason else self.combine(scores)
        values = () if reason else (value, *(self.combine(v) for v in others))
        peak = float(np.max(u_demand))
        sat = float(np.max(sat_fraction))
        constraints = {
            "u_demand_over_limit": peak - self.u_limit,
            "sat_fraction_over_limit": sat - self.max_sat_fraction,
        }
        scores_ = tuple(float(s) for s in scores)
        return Evaluation(value, scores_, peak, sat, reason, constraints, values)
