"""The tuning objective: one error metric per closed loop, aggregated over the loops.

A multi-objective study (``objectives``, 2 or 3 metrics, e.g. rms and u_tv: the Pareto front
of :mod:`tunebench.tuning.pareto`) aggregates each metric over the same loops in the same way; the
first is ``metric`` and judges the trial as before, and one objective is exactly the
single-objective case.

A gain set is simulated on every scenario, or on every scenario x Monte Carlo sample of its
``[uncertainty]`` (all gain sets of a batch in one compiled call), and judged by
:meth:`Objective.judge`: its value (the aggregate of the metric over those loops, see
:func:`tunebench.sim.metrics.aggregate`), whether it failed, and by how much it exceeds the limits
(Optuna constraints): the valve demand before the command limit, the fraction of steps at that
limit and, with samples, the fraction of loops that failed.

Failures are counted, not ignored. On the nominal scenarios (no samples) a loop that diverges
fails the trial, as it always did. With samples, a loop fails when it diverges or loses
tracking (rms above :data:`~tunebench.sim.metrics.DEFAULT_LOST_FRACTION` of the reference
amplitude); the fraction of failed loops above ``max_fail_rate`` (default 0) makes the trial
infeasible, and a trial whose aggregate is not finite (e.g. the worst loop diverged) fails.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from tunebench.controllers import Controller, get_controller
from tunebench.errors import TunebenchError, TuneError
from tunebench.model.scenario import Scenario
from tunebench.sim import metrics
from tunebench.sim.batch import ABORTED, Abort, Member, simulate_batch
from tunebench.sim.metrics import (  # the limits live with the metrics; re-exported here
    DEFAULT_LOST_FRACTION,
    DEFAULT_MAX_SAT_FRACTION,
    DEFAULT_U_LIMIT,
    EFFORT_METRICS,
    effort_violations,
)

__all__ = [
    "AGGREGATES",
    "DEFAULT_MAX_SAT_FRACTION",
    "DEFAULT_U_LIMIT",
    "OBJECTIVE_METRICS",
    "PARETO_METRICS",
    "TUNE_MODES",
    "EarlyAbort",
    "Evaluation",
    "Objective",
    "effort_violations",
]

# Error metrics where smaller is better (see metrics.py); the objective picks one.
OBJECTIVE_METRICS: tuple[str, ...] = ("rms", "max_abs", "iae", "std", "peak_to_peak")
# A multi-objective study may also minimise an effort: error against effort is the trade-off.
PARETO_METRICS: tuple[str, ...] = OBJECTIVE_METRICS + EFFORT_METRICS
AGGREGATES: tuple[str, ...] = metrics.AGGREGATES  # mean, max, p90, p95, cvar90, worst
# The simulator's arithmetic a study runs in: exact (the default, bit for bit the scalar
# kernel) or fast (within 1e-9, see simulator.MODES); part of the study's identity.
TUNE_MODES: tuple[str, ...] = ("exact", "fast")


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """One gain set over the objective's loops; ``value`` is None for a failed trial.

    ``constraints`` (name -> excess over the limit; > 0 makes the trial infeasible):
    ``u_demand_over_limit`` (V), ``sat_fraction_over_limit`` and, with Monte Carlo samples,
    ``fail_rate_over_limit``.
    """

    value: float | None
    scores: tuple[float, ...]  # the metric per scenario (aggregated over its samples)
    u_demand_max_abs: float  # V, the largest valve input asked for on any loop that ran
    sat_fraction: float  # the largest fraction of steps at the command limit on any loop
    reason: str = ""  # why it failed
    constraints: dict[str, float] = dataclasses.field(default_factory=dict)
    fail_rate: float = 0.0  # Monte Carlo: the fraction of loops diverged or lost
    failed_loops: int = 0
    values: tuple[float, ...] = ()  # every objective, value first (set by Objective.evaluate)
    # early abort (Objective.evaluate's abort_above): stopped, its lower bound then, the step
    aborted: bool = False
    bound: float = math.nan
    aborted_step: int = -1
    member_steps: int = 0  # the steps of its loops run in full (0: not simulated)
    member_steps_saved: int = 0  # of which an early abort did not run

    @property
    def feasible(self) -> bool:
        return self.value is not None and not any(v > 0.0 for v in self.constraints.values())

    def violations(self, objective: Objective) -> str:
        """Which limits the gains break, for a trial's fail_reason and for check."""
        text = effort_violations(
            self.u_demand_max_abs, self.sat_fraction, objective.u_limit, objective.max_sat_fraction
        )
        if objective.monte_carlo and self.fail_rate > objective.max_fail_rate:
            text += "; " if text else ""
            text += (
                f"{self.failed_loops} of {objective.n_loops} loops diverged or lost tracking"
                f" (fail rate {self.fail_rate:.3g} > max_fail_rate {objective.max_fail_rate:g})"
            )
        return text


@dataclasses.dataclass(frozen=True)
class Objective:
    """A metric of one controller's closed loops, aggregated over scenarios x samples.

    ``u_limit`` (V) bounds the valve input the gains may ask for on any loop: the paper's
    scenarios do not saturate the valve, so without a bound the search would buy tracking with
    inputs of kilovolts. A gain set over the bound is infeasible (an Optuna constraint
    u_max_abs - u_limit > 0), never the best. ``inf`` switches it off.

    ``samples``: Monte Carlo samples per scenario (None: each scenario's ``[uncertainty]
    samples``; 0: the nominal scenarios), drawn with ``sample_seed`` (None: each scenario's);
    ``max_fail_rate``: the largest fraction of those loops that may diverge or lose tracking
    (rms above ``lost_fraction`` of the reference amplitude).

    ``controller``: a registered controller, or its name, resolved here once (as
    :class:`~tunebench.sim.batch.Member` does): the objective carries the controller.
    """

    controller: type[Controller]
    scenarios: tuple[Scenario, ...]
    metric: str = "rms"
    aggregate: str = "mean"
    u_limit: float = DEFAULT_U_LIMIT
    max_sat_fraction: float = DEFAULT_MAX_SAT_FRACTION
    samples: int | None = None
    sample_seed: int | None = None
    max_fail_rate: float = 0.0
    lost_fraction: float = DEFAULT_LOST_FRACTION
    objectives: tuple[str, ...] = ()  # several: a multi-objective study, metric first
    mode: str = "exact"  # the simulator's arithmetic (simulator.MODES): exact or fast
    # the closed loops: every scenario's samples, scenario-major (set in __post_init__)
    loops: tuple[Scenario, ...] = dataclasses.field(default=(), init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "controller", get_controller(self.controller))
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
        if not 0.0 <= self.max_fail_rate <= 1.0:
            raise TuneError(f"--max-fail-rate must be in [0, 1], got {self.max_fail_rate!r}")
        if not self.lost_fraction > 0.0:
            raise TuneError(f"--lost-fraction must be > 0, got {self.lost_fraction!r}")
        if self.mode not in TUNE_MODES:
            raise TuneError(f"--mode must be one of {', '.join(TUNE_MODES)}, got {self.mode!r}")
        if not self.scenarios:
            raise TuneError("no scenarios to tune on")
        names = [sc.name for sc in self.scenarios]
        if len(set(names)) != len(names):
            raise TuneError(f"scenario names repeat: {', '.join(names)}")
        drawn = [sc.samples(self.samples, self.sample_seed) for sc in self.scenarios]
        object.__setattr__(self, "loops", tuple(s for draws in drawn for s in draws))

    @property
    def scenario_names(self) -> tuple[str, ...]:
        return tuple(sc.name for sc in self.scenarios)

    @property
    def metrics(self) -> tuple[str, ...]:
        """What the study minimises: ``metric``, or every one of a multi-objective study."""
        return self.objectives or (self.metric,)

    @property
    def monte_carlo(self) -> bool:
        """True when the loops are Monte Carlo samples (not the nominal scenarios)."""
        return any(s.sample >= 0 for s in self.loops)

    @property
    def n_loops(self) -> int:
        return len(self.loops)

    @property
    def member_steps(self) -> int:
        """The steps one gain set's evaluation simulates: every loop's, summed."""
        return sum(loop.n_steps for loop in self.loops)

    @property
    def sample_seeds(self) -> dict[str, int]:
        """Scenario name -> the seed its samples are drawn with (Monte Carlo scenarios only)."""
        return {
            sc.name: sc.draw_seed(self.sample_seed)
            for sc in self.scenarios
            if any(s.sample >= 0 and s.name == sc.name for s in self.loops)
        }

    def describe(self) -> dict[str, Any]:
        """JSON-able identity: metric, aggregate, scenario names and a digest of their content
        (their ``[uncertainty]`` too), the limits, and with samples how many and their seeds."""
        digest = hashlib.sha256()
        for sc in self.scenarios:
            digest.update(repr(dataclasses.replace(sc, source="")).encode())
        identity = {
            "metric": self.metric,
            **({"objectives": list(self.objectives)} if self.objectives else {}),
            "aggregate": self.aggregate,
            "scenarios": list(self.scenario_names),
            "scenario_digest": digest.hexdigest()[:16],
            "u_limit": self.u_limit if math.isfinite(self.u_limit) else "inf",
            "u_limit_on": "demand",  # judged before the command limit (since the rig issue)
            "max_sat_fraction": self.max_sat_fraction,
        }
        if self.mode != "exact":  # fast values differ from exact ones at 1e-12: never mixed
            identity["mode"] = self.mode
        if self.monte_carlo:  # the nominal objective's identity is what it was before
            identity |= {
                "samples": {sc.name: sum(s.name == sc.name for s in self.loops)
                            for sc in self.scenarios},
                "sample_seed": self.sample_seeds,
                "max_fail_rate": self.max_fail_rate,
                "lost_fraction": self.lost_fraction,
            }  # fmt: skip
        return identity

    def combine(self, scores: Sequence[float]) -> float:
        return metrics.aggregate(np.asarray(scores, dtype=float), self.aggregate)

    def check_early_abort(self) -> None:
        """Refuse an early abort where it could not be exact (one-line TuneError)."""
        if self.objectives:
            raise TuneError(
                "--early-abort: a multi-objective study needs every trial's true values (its"
                " front); give one objective"
            )
        if self.metric not in metrics.BOUNDED_METRICS:
            raise TuneError(
                f"--early-abort: metric {self.metric!r} has no lower bound while a loop runs"
                f" (bounded: {', '.join(metrics.BOUNDED_METRICS)})"
            )

    def evaluate(
        self,
        gain_sets: Sequence[Mapping[str, Any]],
        abort_above: float | None = None,
        check_every: int | None = None,
    ) -> list[Evaluation]:
        """Every gain set on every loop (scenario x sample) in one batch simulation.

        ``abort_above``: stop a gain set's loops as soon as its lower bound exceeds this value
        (checked every ``check_every`` steps, default the simulator's chunk), see
        :class:`EarlyAbort`; such a gain set's Evaluation is ``aborted``, with no value.
        """
        ctrl = self.controller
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
            members += [Member(loop, ctrl, gains, label=f"set{i}") for loop in self.loops]
        if members:
            n = self.n_loops
            n_total = np.array([m.scenario.n_steps for m in members], dtype=np.int64)
            rule = None
            if abort_above is not None:
                self.check_early_abort()
                dt = np.array([m.scenario.dt for m in members])
                rule = EarlyAbort(self.metric, self.aggregate, abort_above, n, n_total, dt)
            if rule is not None and check_every is None:
                check_every = max(1, -(-int(n_total.max()) // ABORT_LOOKS))
            abort = None if rule is None else Abort(rule, every=check_every)
            table = simulate_batch(members, abort=abort, mode=self.mode).metrics
            columns = (self.metric, "u_demand_max_abs", "sat_fraction", "diverged", "rms")
            columns += self.metrics[1:]
            per_set = [table[c].to_numpy().reshape(len(valid), n) for c in columns]
            full = n_total.reshape(len(valid), n).sum(axis=1)
            saved = np.zeros(len(valid), dtype=np.int64)
            if rule is not None:
                ran = table["aborted_step"].to_numpy()
                saved = np.where(ran >= 0, n_total - ran, 0).reshape(len(valid), n).sum(axis=1)
            for row, i in enumerate(valid):
                steps = {"member_steps": int(full[row]), "member_steps_saved": int(saved[row])}
                if rule is not None and row in rule.stopped:
                    bound, step = rule.stopped[row]
                    nan = math.nan
                    out[i] = Evaluation(
                        None, (nan,) * len(self.scenarios), nan, nan,
                        f"aborted after {step} steps: lower bound {bound:.6g} > {abort_above:.6g}",
                        aborted=True, bound=bound, aborted_step=step, **steps,
                    )  # fmt: skip
                    continue
                ev = self.judge(*(a[row] for a in per_set[:5]))
                ev = dataclasses.replace(ev, **steps)
                out[i] = self._objective_values(ev, [a[row] for a in per_set[5:]])
        return [ev for ev in out if ev is not None]

    def _objective_values(self, ev: Evaluation, others: Sequence[np.ndarray]) -> Evaluation:
        """``ev`` with every objective's value: the first is ``ev.value``, the others (their
        metric per loop) aggregated the same way; a trial with one of them not finite fails."""
        if ev.value is None:
            return ev
        values = [ev.value]
        for metric, per_loop in zip(self.metrics[1:], others, strict=True):
            values.append(self.combine(per_loop))
            if not math.isfinite(values[-1]):
                reason = f"{self.aggregate} of {metric} is not finite"
                return dataclasses.replace(ev, value=None, reason=reason)
        return dataclasses.replace(ev, values=tuple(values))

    def judge(
        self,
        scores: np.ndarray,
        u_demand: np.ndarray,
        sat_fraction: np.ndarray,
        diverged: np.ndarray,
        rms: np.ndarray | None = None,
    ) -> Evaluation:
        """One gain set's metrics per loop (:attr:`loops` order) -> its value, or why it failed,
        and how far it is over the limits (the valve demand before clipping, the saturation
        and, with samples, the fail rate). ``rms`` (default ``scores``) judges lost tracking."""
        if not self.monte_carlo:
            return self._judge_nominal(scores, u_demand, sat_fraction, diverged)
        scores = np.asarray(scores, dtype=float)
        rms = scores if rms is None else np.asarray(rms, dtype=float)
        diverged = np.asarray(diverged, dtype=bool)
        amplitudes = np.array([s.reference.amplitude for s in self.loops])
        lost = metrics.lost_tracking(diverged, rms, amplitudes, self.lost_fraction)
        failed = lost | ~np.isfinite(scores)
        per_scenario = []
        for sc in self.scenarios:
            mine = np.array([s.name == sc.name for s in self.loops])
            per_scenario.append(metrics.aggregate(scores[mine], self.aggregate))
        value = metrics.aggregate(scores, self.aggregate)
        reason = ""
        if not math.isfinite(value):
            reason = (
                f"{self.aggregate} of {self.metric} is not finite: {int(diverged.sum())} of"
                f" {self.n_loops} loops diverged"
            )
        ran = ~diverged
        peak = float(np.max(u_demand[ran])) if ran.any() else math.inf
        sat = float(np.max(sat_fraction[ran])) if ran.any() else math.inf
        fail_rate = float(failed.mean())
        constraints = {
            "u_demand_over_limit": peak - self.u_limit,
            "sat_fraction_over_limit": sat - self.max_sat_fraction,
            "fail_rate_over_limit": fail_rate - self.max_fail_rate,
        }
        return Evaluation(
            None if reason else value, tuple(per_scenario), peak, sat, reason, constraints,
            fail_rate, int(failed.sum()),
        )  # fmt: skip

    def _judge_nominal(
        self,
        scores: np.ndarray,
        u_demand: np.ndarray,
        sat_fraction: np.ndarray,
        diverged: np.ndarray,
    ) -> Evaluation:
        """The nominal scenarios, one loop each: a divergence fails the trial (as before)."""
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
        peak = float(np.max(u_demand))
        sat = float(np.max(sat_fraction))
        constraints = {
            "u_demand_over_limit": peak - self.u_limit,
            "sat_fraction_over_limit": sat - self.max_sat_fraction,
        }
        return Evaluation(value, tuple(float(s) for s in scores), peak, sat, reason, constraints)


# The bound must exceed the threshold by this much (relative): numpy's p90/p95 interpolation
# lo + (hi - lo) frac may round a few ulps (~1e-16) against its monotonicity.
ABORT_MARGIN = 1e-12
# How often the rule looks, by default: this many times over the longest loop (a look costs a
# copy of the batch's accumulators, ~1 ms; a 25 s loop is looked at every 0.8 s).
ABORT_LOOKS = 32


class EarlyAbort:
    """The abort rule of one batch: stop a gain set once the aggregate of its loops' lower
    bounds exceeds ``threshold`` (x (1 + ABORT_MARGIN)); called by the simulator between
    chunks (``simulator.Abort.stop``). Members are gain set-major, ``n_loops`` a gain set.

    Why it is exact. A loop's bound b_j (:func:`tunebench.sim.metrics.lower_bounds`; +inf once the
    loop diverged, whose value is +inf) never exceeds its final value v_j. Every aggregate is
    non-decreasing in each of its arguments: the mean (a sum of them over n), the max, the
    order statistics and so the p90/p95 interpolation between two of them with weights
    1 - frac, frac >= 0, and cvar90 (the mean of the k largest: the sum of the k largest is
    non-decreasing in each value). Raising b_j to v_j one loop at a time therefore never lowers
    the aggregate: aggregate(b) <= aggregate(v), the gain set's value. A gain set stopped at
    aggregate(b) > threshold would have ended above the threshold; with the threshold
    FACTOR x the best value found before (FACTOR >= 1) it could never have been the best.
    The sums and the mean are monotone in floating point as well (each rounded addition is);
    the interpolation's rounding is what ABORT_MARGIN covers.

    ``stopped``: gain-set row -> (its bound when stopped, the steps its loops had run).
    """

    def __init__(
        self,
        metric: str,
        aggregate: str,
        threshold: float,
        n_loops: int,
        n_total: np.ndarray,
        dt: np.ndarray,
    ) -> None:
        if metric not in metrics.BOUNDED_METRICS:
            raise TuneError(
                f"--early-abort: metric {metric!r} has no lower bound while a loop runs"
                f" (bounded: {', '.join(metrics.BOUNDED_METRICS)})"
            )
        self.metric, self.aggregate, self.threshold = metric, aggregate, float(threshold)
        self.n_loops, self.n_total, self.dt = n_loops, n_total, dt
        self.stopped: dict[int, tuple[float, int]] = {}

    def bounds(self, acc: np.ndarray, reason: np.ndarray) -> np.ndarray:
        """Every member's lower bound; +inf for a diverged one."""
        b = metrics.lower_bounds(acc, self.n_total, self.dt, self.metric)
        return np.where((reason > 0) & (reason != ABORTED), math.inf, b)

    def __call__(self, acc: np.ndarray, done: np.ndarray, reason: np.ndarray) -> np.ndarray:
        n = self.n_loops
        per_set = self.bounds(acc, reason).reshape(-1, n)
        running = ((reason == 0) & (done < self.n_total)).reshape(-1, n)
        stop = np.zeros(per_set.shape[0], dtype=bool)
        for row in np.flatnonzero(running.any(axis=1)):
            if row in self.stopped:
                continue
            bound = metrics.aggregate(per_set[row], self.aggregate)
            if bound > self.threshold * (1.0 + ABORT_MARGIN):
                stop[row] = True
                self.stopped[int(row)] = (bound, int(done.reshape(-1, n)[row].max()))
        return np.repeat(stop, n)
