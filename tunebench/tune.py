"""Tuning: a batched Optuna search over one controller's gains, written to a gains file.

    tune_controller("abca") -> TuneResult; results/gains/abca.toml

One step of the loop asks ``batch`` trials, simulates every trial x scenario in ONE
:func:`~tunebench.simulator.simulate_batch` call and tells all of them. The parts:

- **Search spaces** (:data:`SPACES`, one per tunable controller): every gain log-uniform over
  two decades either side of the paper's value. ABCA's bounds on theta_hat are searched as gaps
  below and above the model's nominal theta (theta_min = theta_n - gap_min,
  theta_max = theta_n + gap_max, both gaps > 0), so theta_min < theta_n < theta_max holds by
  construction and theta_hat(0) = theta_n is always admissible. The paper's gains are a point of
  every space and are enqueued as trial 0, so the tuned objective is never worse than the paper's.
- **Objective** (:class:`Objective`): one error metric (rms, max_abs, iae, ...) per scenario,
  aggregated over the scenarios by mean or max. A trial whose closed loop diverges on any
  scenario is a FAILED trial with the reason in its user attribute ``fail_reason``.
- **Storage**: the sampler reads and writes an in-memory copy of the study; each finished batch
  is then written to the persistent storage (``--storage``, an Optuna RDB URL or
  ``journal:PATH``) and trials other processes wrote there are read back. Only finished trials
  ever reach the storage, so a run killed at any point leaves no half-done trial behind, and
  the same command resumes where the storage stands (``--trials`` is the study's total). The
  reason is speed: with constant-liar TPE, asking against SQLite directly costs ~0.6 s a
  trial on average over 1000 trials; in memory ~15 ms.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import hashlib
import importlib.util
import math
import os
import re
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from optuna.distributions import FloatDistribution
from optuna.trial import FrozenTrial, TrialState

import tunebench
from tunebench.controllers import get_controller
from tunebench.errors import TunebenchError
from tunebench.gains import write_gains_file
from tunebench.plant import PlantParams
from tunebench.scenario import PAPER_SCENARIOS, Scenario, load_scenario
from tunebench.simulator import Member, simulate_batch

__all__ = [
    "AGGREGATES",
    "DEFAULT_MAX_SAT_FRACTION",
    "DEFAULT_STORAGE",
    "DEFAULT_U_LIMIT",
    "OBJECTIVE_METRICS",
    "SAMPLERS",
    "SPACES",
    "Evaluation",
    "Objective",
    "SearchSpace",
    "TuneError",
    "TuneResult",
    "open_storage",
    "search_space",
    "tune_controller",
]

# Error metrics where smaller is better (see metrics.py); the objective picks one.
OBJECTIVE_METRICS: tuple[str, ...] = ("rms", "max_abs", "iae", "std", "peak_to_peak")
AGGREGATES: tuple[str, ...] = ("mean", "max")
SAMPLERS: tuple[str, ...] = ("tpe", "cmaes", "gp", "random")
DEFAULT_STORAGE = "sqlite:///results/studies.db"
DEFAULT_U_LIMIT = 10.0  # V, the usual rated input of a servo valve
# At most 1 % of the control steps with the demand at the command limit: a loop that tracks
# within its actuator saturates only in short transients (the paper's ABCA on rig-table2:
# 0.0008 %), while the best ABCA a search finds with neither effort bound sits at the limit in
# 53 % of the steps (README "A realistic rig").
DEFAULT_MAX_SAT_FRACTION = 0.01
DECADES = 2.0  # each search range spans the paper's value / 10^2 .. * 10^2
_ATTR = "tunebench"  # study user attribute that records what the study optimises


class TuneError(TunebenchError):
    """Bad tuning input: an unknown name, an impossible budget, an incompatible study."""


# --- search spaces -----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SearchSpace:
    """Optuna parameters of one controller and the map between them and its gains.

    ``decode`` turns trial parameters into a (partial) gains dict the controller resolves;
    ``encode`` is its inverse on gains that lie in the space (used to enqueue the paper's).
    ``anchor`` records what decoding depends on besides the parameters (ABCA's nominal theta).
    """

    controller: str
    distributions: dict[str, FloatDistribution]
    decode: Callable[[Mapping[str, float]], dict[str, Any]]
    encode: Callable[[Mapping[str, Any]], dict[str, float]]
    anchor: dict[str, Any] = dataclasses.field(default_factory=dict)

    def describe(self) -> dict[str, Any]:
        """JSON-able identity of the space; a study may only be resumed with an equal one."""
        return {
            "controller": self.controller,
            "params": {
                name: [d.low, d.high, d.log] for name, d in sorted(self.distributions.items())
            },
            "anchor": self.anchor,
        }

    def contains(self, params: Mapping[str, float]) -> bool:
        return set(params) == set(self.distributions) and all(
            d.low <= params[n] <= d.high for n, d in self.distributions.items()
        )


def _around(value: float) -> FloatDistribution:
    """Log-uniform over two decades either side of ``value`` (> 0)."""
    return FloatDistribution(value * 10.0**-DECADES, value * 10.0**DECADES, log=True)


def _scalar_space(name: str, model: PlantParams) -> SearchSpace:
    """Every gain a positive scalar searched around its paper value (BSMCA, PID)."""
    paper = get_controller(name).defaults(model)
    names = [g.name for g in get_controller(name).gains if not g.switch]
    return SearchSpace(
        controller=name,
        distributions={n: _around(float(paper[n])) for n in names},
        decode=lambda params: {n: float(params[n]) for n in names},
        encode=lambda gains: {n: float(gains[n]) for n in names},
    )


def _bsmca_space(model: PlantParams) -> SearchSpace:
    """k1, k2, k3, eta (switching gain, N/s), phi (boundary layer, N)."""
    return _scalar_space("bsmca", model)


def _pid_space(model: PlantParams) -> SearchSpace:
    """kp, ki, kd."""
    return _scalar_space("pid", model)


def _abca_space(model: PlantParams) -> SearchSpace:
    """k1, k2, k3, Gamma (4) and the projection bounds as gaps around the nominal theta.

    theta = [B, A_f, d_n, C_t] (abca.py); the nominal theta_n is the model's
    [B, A_f, 0, C_t]. Each gap range spans two decades either side of the default gap for this
    model (the paper's bounds moved to the model, abca.model_bounds: for the paper's plant
    theta_min = [60, 0, -30, 4e-12], theta_max = [100, 20, 30, 1e-11] around
    [80, 10, 0, 9e-12]), so theta3, whose nominal is 0, gets 0.3 .. 3000 N either side. The
    lower gaps of B, A_f and C_t stop at the nominal itself: theta_min >= 0, their physical
    sign. A gap whose default is 0 (a model without friction, say) is not searched.
    """
    from tunebench.controllers.abca import SIGN_LIMITED

    ctrl = get_controller("abca")
    base = ctrl.defaults(model)
    nominal = tuple(float(v) for v in base["theta0"])
    gap_min = np.asarray(nominal) - np.asarray(base["theta_min"])
    gap_max = np.asarray(base["theta_max"]) - np.asarray(nominal)
    dists = {n: _around(float(base[n])) for n in ("k1", "k2", "k3")}
    for j in range(4):
        dists[f"gamma_{j + 1}"] = _around(float(base["gamma"][j]))
    for j in range(4):
        if gap_min[j] > 0.0:
            low = _around(float(gap_min[j]))
            high = min(low.high, nominal[j]) if SIGN_LIMITED[j] else low.high
            dists[f"theta_min_gap_{j + 1}"] = FloatDistribution(low.low, high, log=True)
    for j in range(4):
        if gap_max[j] > 0.0:
            dists[f"theta_max_gap_{j + 1}"] = _around(float(gap_max[j]))

    def bound(params: Mapping[str, float], key: str, j: int, sign: float) -> float:
        name = f"{key}_gap_{j + 1}"
        return nominal[j] + sign * params[name] if name in params else float(base[key][j])

    def decode(params: Mapping[str, float]) -> dict[str, Any]:
        return {
            "k1": float(params["k1"]),
            "k2": float(params["k2"]),
            "k3": float(params["k3"]),
            "gamma": [float(params[f"gamma_{j + 1}"]) for j in range(4)],
            "theta_min": [bound(params, "theta_min", j, -1.0) for j in range(4)],
            "theta_max": [bound(params, "theta_max", j, +1.0) for j in range(4)],
        }

    def encode(gains: Mapping[str, Any]) -> dict[str, float]:
        params = {n: float(gains[n]) for n in ("k1", "k2", "k3")}
        for j in range(4):
            params[f"gamma_{j + 1}"] = float(gains["gamma"][j])
            params[f"theta_min_gap_{j + 1}"] = nominal[j] - float(gains["theta_min"][j])
            params[f"theta_max_gap_{j + 1}"] = float(gains["theta_max"][j]) - nominal[j]
        return {k: v for k, v in params.items() if k in dists}

    return SearchSpace("abca", dists, decode, encode, anchor={"theta_nominal": list(nominal)})


# The tunable controllers, name -> space builder given the controllers' believed plant.
SPACES: dict[str, Callable[[PlantParams], SearchSpace]] = {
    "abca": _abca_space,
    "bsmca": _bsmca_space,
    "pid": _pid_space,
}


def search_space(controller: str, model: PlantParams | None = None) -> SearchSpace:
    """The search space of a tunable controller for the believed plant ``model``."""
    name = get_controller(controller).name
    if name not in SPACES:
        raise TuneError(f"controller {name!r} has no search space (tunable: {', '.join(SPACES)})")
    return SPACES[name](model or PlantParams())


# --- objective ---------------------------------------------------------------------------------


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
            columns = (self.metric, "u_demand_max_abs", "sat_fraction", "diverged")
            per_set = [table[c].to_numpy().reshape(len(valid), n) for c in columns]
            for row, i in enumerate(valid):
                out[i] = self.judge(*(a[row] for a in per_set))
        return [ev for ev in out if ev is not None]

    def judge(
        self,
        scores: np.ndarray,
        u_demand: np.ndarray,
        sat_fraction: np.ndarray,
        diverged: np.ndarray,
    ) -> Evaluation:
        """One gain set's metrics per scenario -> its value, or why it failed, and how far it
        is over the effort limits (the valve demand before clipping, and the saturation)."""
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


# --- storage and studies -----------------------------------------------------------------------


def redact(url: str) -> str:
    """The storage URL with any password replaced, fit for messages and provenance."""
    return re.sub(r"(://[^:/@]+:)[^@/]*@", r"\1***@", url)


def open_storage(url: str) -> optuna.storages.BaseStorage:
    """An Optuna storage: ``journal:PATH`` (a journal file) or any Optuna RDB URL.

    A relative SQLite path is relative to the working directory; its folder is created.
    """
    try:
        if url.startswith("journal:"):
            path = Path(url.removeprefix("journal:").removeprefix("//"))
            path.parent.mkdir(parents=True, exist_ok=True)
            backend = optuna.storages.journal.JournalFileBackend(str(path))
            return optuna.storages.JournalStorage(backend)
        match = re.match(r"sqlite:///(.+)$", url)
        if match and match.group(1) != ":memory:":
            Path(match.group(1)).parent.mkdir(parents=True, exist_ok=True)
        return optuna.storages.get_storage(url)
    except Exception as exc:  # sqlalchemy, drivers, the file system: all one-line errors
        raise TuneError(f"cannot open storage {redact(url)!r}: {_first_line(exc)}") from None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def default_study_name(controller: str, objective: Objective) -> str:
    """controller-metric-aggregate-scenarios[-uLIMIT], e.g. ``abca-rms-mean-paper``."""
    names = objective.scenario_names
    if names == PAPER_SCENARIOS:
        part = "paper"
    else:
        part = "+".join(names)
        if len(part) > 80:
            part = f"{len(names)}-scenarios-{objective.describe()['scenario_digest'][:8]}"
    limit = "" if objective.u_limit == DEFAULT_U_LIMIT else f"-u{objective.u_limit:g}V"
    if objective.max_sat_fraction != DEFAULT_MAX_SAT_FRACTION:
        limit += f"-sat{objective.max_sat_fraction:g}"
    return f"{controller}-{objective.metric}-{objective.aggregate}-{part}{limit}"


def _identity(space: SearchSpace, objective: Objective) -> dict[str, Any]:
    return {"search_space": space.describe(), "objective": objective.describe()}


def open_study(
    storage: optuna.storages.BaseStorage,
    name: str,
    space: SearchSpace,
    objective: Objective,
    url: str = "",
) -> optuna.Study:
    """Load or create a minimising study; refuse one made for something else, untouched."""
    wanted = _identity(space, objective)
    where = f"study {name!r} in {redact(url) or 'the storage'}"
    try:
        study = optuna.load_study(study_name=name, storage=storage)
    except KeyError:
        study = None
    except Exception as exc:
        raise TuneError(f"cannot read {where}: {_first_line(exc)}") from None
    if study is not None:
        if study.directions != [optuna.study.StudyDirection.MINIMIZE]:
            raise TuneError(f"{where} is not a single-objective minimisation")
        found = study.user_attrs.get(_ATTR)
        n_trials = len(study.get_trials(deepcopy=False))
        if found is None and n_trials:
            raise TuneError(f"{where} was not made by tunebench tune; use another --study")
        if found is not None:
            _compare(where, found, wanted)
            return study
    else:
        try:
            study = optuna.create_study(
                storage=storage, study_name=name, direction="minimize", load_if_exists=True
            )
        except Exception as exc:
            raise TuneError(f"cannot create {where}: {_first_line(exc)}") from None
    study.set_user_attr(_ATTR, {**wanted, "created_by": f"tunebench {tunebench.__version__}"})
    return study


def _compare(where: str, found: Mapping[str, Any], wanted: Mapping[str, Any]) -> None:
    have_space, want_space = found.get("search_space", {}), wanted["search_space"]
    if have_space.get("controller") != want_space["controller"]:
        raise TuneError(
            f"{where} tunes {have_space.get('controller')!r}, not {want_space['controller']!r};"
            " use another --study"
        )
    if have_space != want_space:
        raise TuneError(
            f"{where} has another search space for {want_space['controller']}"
            f" (made by {found.get('created_by', 'another version')}); use another --study"
        )
    have, want = found.get("objective", {}), wanted["objective"]
    if have != want:
        changed = {k: v for k, v in have.items() if k != "scenario_digest"} == {
            k: v for k, v in want.items() if k != "scenario_digest"
        }
        raise TuneError(
            f"{where} optimises {_objective_text(have)}, not {_objective_text(want)}"
            f"{' (the scenario files changed)' if changed else ''}; use another --study"
        )


def _objective_text(desc: Mapping[str, Any]) -> str:
    scenarios = ", ".join(desc.get("scenarios", []))
    return (
        f"{desc.get('metric')} ({desc.get('aggregate')}) over {scenarios}"
        f" with |u| <= {desc.get('u_limit')} V"
        + (f", sat_fraction <= {desc['max_sat_fraction']}" if "max_sat_fraction" in desc else "")
    )


class _Mirror:
    """The in-memory study the sampler works on, kept in step with the persistent one."""

    def __init__(
        self,
        stored: optuna.Study,
        storage: optuna.storages.BaseStorage,
        sampler: optuna.samplers.BaseSampler,
    ) -> None:
        self.stored = stored
        self.memory = optuna.create_study(sampler=sampler, direction="minimize")
        self._storage = storage
        self._study_id = storage.get_study_id_from_name(stored.study_name)
        self._mirrored: set[int] = set()  # numbers of stored trials present in memory
        self._numbers: dict[int, int] = {}  # memory trial number -> stored trial number

    def pull(self) -> int:
        """Copy finished stored trials not yet in memory; returns the stored finished count."""
        with _storage_errors(self.stored.study_name):
            finished = self.stored.get_trials(
                deepcopy=False, states=(TrialState.COMPLETE, TrialState.FAIL)
            )
        for trial in finished:
            if trial.number not in self._mirrored:
                self.memory.add_trial(trial)
                self._mirrored.add(trial.number)
                self._numbers[len(self.memory.get_trials(deepcopy=False)) - 1] = trial.number
        return len(finished)

    def push(self, trials: Sequence[FrozenTrial]) -> None:
        """Write finished memory trials to the storage, each in one transaction."""
        with _storage_errors(self.stored.study_name):
            for trial in trials:
                trial_id = self._storage.create_new_trial(self._study_id, template_trial=trial)
                number = self._storage.get_trial_number_from_id(trial_id)
                self._mirrored.add(number)
                self._numbers[trial.number] = number

    def stored_number(self, trial: FrozenTrial) -> int:
        return self._numbers.get(trial.number, trial.number)


@contextlib.contextmanager
def _storage_errors(study: str) -> Iterator[None]:
    try:
        yield
    except Exception as exc:  # a lost database connection, a locked file, ...
        raise TuneError(f"storage of study {study!r}: {_first_line(exc)}") from None


# --- samplers ----------------------------------------------------------------------------------


def make_sampler(name: str, seed: int, batch: int) -> optuna.samplers.BaseSampler:
    """tpe: multivariate TPE with constant liar (a batch asked at once stays diverse);
    cmaes: CMA-ES with one generation per batch, centred on the paper's gains (every
    range is symmetric about them in log scale, and CMA-ES starts at the centre);
    gp: Gaussian-process BO (needs PyTorch); random: uniform in the (log) space."""
    if name == "tpe":
        return optuna.samplers.TPESampler(seed=seed, constant_liar=True, multivariate=True)
    if name == "cmaes":
        if importlib.util.find_spec("cmaes") is None:
            raise TuneError("sampler 'cmaes' needs the cmaes package: pip install cmaes")
        return optuna.samplers.CmaEsSampler(seed=seed, popsize=max(batch, 2))
    if name == "gp":
        if importlib.util.find_spec("torch") is None:
            raise TuneError("sampler 'gp' needs PyTorch, which is not installed: pip install torch")
        return optuna.samplers.GPSampler(seed=seed, deterministic_objective=True)
    if name == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    raise TuneError(f"unknown sampler {name!r} (samplers: {', '.join(SAMPLERS)})")


def _sampler_seed(seed: int, n_stored: int) -> int:
    """The sampler's seed: ``seed`` on a fresh study, a fresh stream on each resume.

    Re-seeding a resumed run with the bare seed would replay the random start of the first
    run and evaluate the same points again.
    """
    if n_stored == 0:
        return seed
    return int(np.random.SeedSequence([seed, n_stored]).generate_state(1)[0])


# --- the loop ----------------------------------------------------------------------------------


@dataclasses.dataclass
class TuneResult:
    """What a tuning run found; ``timings`` splits the wall time (s)."""

    controller: str
    study: str
    storage: str
    objective: Objective
    sampler: str
    seed: int
    batch: int
    trials: int  # finished trials in the study at the end
    new_trials: int  # of which this run added
    failed: int  # failed trials in the study
    infeasible: int  # complete trials over the effort limits
    best_number: int
    best_value: float
    best_gains: dict[str, Any]
    best_scores: tuple[float, ...]
    paper_value: float
    paper_gains: dict[str, Any]
    paper_scores: tuple[float, ...]
    out: str | None
    wall: float
    timings: dict[str, float]


def _check_budget(trials: int, batch: int, timeout: float | None) -> None:
    if isinstance(trials, bool) or trials <= 0:
        raise TuneError(f"--trials must be > 0, got {trials!r}")
    if isinstance(batch, bool) or batch <= 0:
        raise TuneError(f"--batch must be > 0, got {batch!r}")
    if timeout is not None and not timeout > 0:
        raise TuneError(f"--timeout must be > 0 seconds, got {timeout!r}")


def _common_model(controller: str, scenarios: Sequence[Scenario]) -> PlantParams:
    """The believed plant the search space hangs on; the scenarios must agree on the paper
    gains it gives (ABCA's theta_hat(0) is the model's nominal theta)."""
    ctrl = get_controller(controller)
    first = scenarios[0]
    paper = ctrl.defaults(first.model)
    for sc in scenarios[1:]:
        if ctrl.defaults(sc.model) != paper:
            raise TuneError(
                f"scenarios {first.name!r} and {sc.name!r} give {ctrl.name} different default"
                " gains (their [model] differs); tune them in separate studies"
            )
    return first.model


def _evaluate_and_tell(
    memory: optuna.Study,
    asked: Sequence[optuna.trial.Trial],
    space: SearchSpace,
    objective: Objective,
    timings: dict[str, float],
    infeasible_fails: bool = False,
) -> list[Evaluation]:
    """Simulate a batch of asked trials and tell each its value (or FAIL with the reason).

    A trial over the input limit is told its value with the constraint set, which TPE and GP
    learn from; ``infeasible_fails`` makes it FAIL instead, for CMA-ES, which would otherwise
    rank it by its value alone.
    """
    t0 = time.perf_counter()
    evals = objective.evaluate([space.decode(tr.params) for tr in asked])
    t1 = time.perf_counter()
    for trial, ev in zip(asked, evals, strict=True):
        trial.set_user_attr(
            "scores", dict(zip(objective.scenario_names, _json(ev.scores), strict=True))
        )
        trial.set_user_attr("u_demand_max_abs", _json([ev.u_demand_max_abs])[0])
        trial.set_user_attr("sat_fraction", _json([ev.sat_fraction])[0])
        over = ev.value is not None and not ev.feasible
        if over and not infeasible_fails:
            for name, excess in ev.constraints.items():
                if math.isfinite(excess):
                    trial.set_constraint(name, excess)
        if ev.value is None or (over and infeasible_fails):
            reason = ev.reason or ev.violations(objective)
            trial.set_user_attr("fail_reason", reason)
            memory.tell(trial, state=TrialState.FAIL)
        else:
            memory.tell(trial, ev.value)
    timings["simulation"] += t1 - t0
    timings["sampler"] += time.perf_counter() - t1
    return evals


def _json(values: Sequence[float]) -> list[float | None]:
    """JSON has no inf: a diverged score is stored as null."""
    return [v if math.isfinite(v) else None for v in values]


@dataclasses.dataclass
class _Progress:
    """The rich progress bar on stderr when there is a console (the table goes to stdout)."""

    console: Any = None
    total: int = 0

    def __enter__(self) -> _Progress:
        self._bar = None
        if self.console is not None:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("best {task.fields[best]}"),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                console=Console(stderr=True),
            )
            self._bar.__enter__()
            self._task = self._bar.add_task("trials", total=self.total, best="-")
        return self

    def update(self, done: int, best: float | None) -> None:
        if self._bar is not None:
            self._bar.update(
                self._task, completed=done, best="-" if best is None else f"{best:.4g}"
            )

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Optuna's per-trial log lines and experimental warnings would drown the progress bar."""
    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            yield
    finally:
        optuna.logging.set_verbosity(verbosity)


class TuneInterrupted(KeyboardInterrupt):
    """Ctrl-C during a run; the message says what the storage keeps."""


def tune_controller(
    controller: str,
    *,
    scenarios: Sequence[str | Path | Scenario] | None = None,
    metric: str = "rms",
    aggregate: str = "mean",
    u_limit: float = DEFAULT_U_LIMIT,
    max_sat_fraction: float = DEFAULT_MAX_SAT_FRACTION,
    sampler: str = "tpe",
    batch: int = 64,
    trials: int = 200,
    timeout: float | None = None,
    seed: int | None = None,
    storage: str = DEFAULT_STORAGE,
    study: str | None = None,
    out: str | Path | None = None,
    console: Any = None,
) -> TuneResult:
    """Tune ``controller`` until its study holds ``trials`` finished trials (or ``timeout`` s).

    ``scenarios``: names or .toml paths, default :data:`PAPER_SCENARIOS`. ``seed``: the
    sampler's seed (drawn and recorded when None). ``out``: the gains file, default
    ``results/gains/CONTROLLER.toml``. ``console``: a rich Console for the progress bar
    (on stderr) and the final table; None is silent. Every input is checked before the
    storage is touched; an existing study made for another controller, search space or
    objective raises TuneError and is left as it was.
    """
    wall0 = time.perf_counter()
    ctrl = get_controller(controller)
    if ctrl.name not in SPACES:
        raise TuneError(
            f"controller {ctrl.name!r} has no search space (tunable: {', '.join(SPACES)})"
        )
    if sampler not in SAMPLERS:
        raise TuneError(f"unknown sampler {sampler!r} (samplers: {', '.join(SAMPLERS)})")
    _check_budget(trials, batch, timeout)
    if seed is None:
        seed = int.from_bytes(os.urandom(4), "little")
    if not 0 <= seed < 2**32:
        raise TuneError(f"--seed must be in [0, 2^32), got {seed!r}")
    loaded = tuple(load_scenario(s) for s in (scenarios or PAPER_SCENARIOS))
    objective = Objective(ctrl.name, loaded, metric, aggregate, u_limit, max_sat_fraction)
    model = _common_model(ctrl.name, loaded)
    space = search_space(ctrl.name, model)
    paper_gains = ctrl.defaults(model)
    paper_params = space.encode(paper_gains)
    if not space.contains(paper_params):
        raise TuneError(f"the paper's {ctrl.name} gains lie outside its search space here")
    make_sampler(sampler, seed, batch)  # a missing optional dependency fails before storage
    name = study or default_study_name(ctrl.name, objective)
    out_path = Path(out) if out is not None else Path("results") / "gains" / f"{ctrl.name}.toml"

    timings = {"simulation": 0.0, "sampler": 0.0, "storage": 0.0}
    with _quiet():
        t0 = time.perf_counter()
        backend = open_storage(storage)
        stored = open_study(backend, name, space, objective, storage)
        n_start = _finished(stored)
        mirror = _Mirror(
            stored, backend, make_sampler(sampler, _sampler_seed(seed, n_start), batch)
        )
        n_done = mirror.pull()
        timings["storage"] += time.perf_counter() - t0
        if n_done == 0:
            mirror.memory.enqueue_trial(paper_params, user_attrs={"paper": True})
        deadline = None if timeout is None else time.perf_counter() + timeout
        try:
            with _Progress(console, trials) as bar:
                bar.update(n_done, _best(mirror.memory))
                while n_done < trials:
                    t0 = time.perf_counter()
                    asked = [
                        mirror.memory.ask(space.distributions)
                        for _ in range(min(batch, trials - n_done))
                    ]
                    timings["sampler"] += time.perf_counter() - t0
                    _evaluate_and_tell(
                        mirror.memory, asked, space, objective, timings, sampler == "cmaes"
                    )
                    t0 = time.perf_counter()
                    told = mirror.memory.get_trials(deepcopy=False)
                    mirror.push([told[tr.number] for tr in asked])
                    n_done = mirror.pull()
                    timings["storage"] += time.perf_counter() - t0
                    bar.update(n_done, _best(mirror.memory))
                    if deadline is not None and time.perf_counter() >= deadline:
                        break
        except KeyboardInterrupt:
            kept = _finished(stored)
            raise TuneInterrupted(
                f"study {name!r} keeps {kept} finished trials; run the same command to resume"
            ) from None
        result = _result(
            ctrl.name, name, storage, objective, sampler, seed, batch, mirror, n_start, space,
            paper_gains, out_path,
        )  # fmt: skip
    result.wall = time.perf_counter() - wall0
    result.timings = timings
    write_gains_file(out_path, ctrl.name, result.best_gains, _provenance(result))
    if console is not None:
        render_result(result, console)
    return result


def _finished(study: optuna.Study) -> int:
    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.FAIL)))


def _best(study: optuna.Study) -> float | None:
    try:
        return study.best_value
    except ValueError:
        return None


def _scores(trial: FrozenTrial, names: Sequence[str]) -> tuple[float, ...]:
    scores = trial.user_attrs.get("scores", {})
    return tuple(math.inf if scores.get(n) is None else float(scores[n]) for n in names)


def _result(
    controller: str,
    name: str,
    storage: str,
    objective: Objective,
    sampler: str,
    seed: int,
    batch: int,
    mirror: _Mirror,
    n_start: int,
    space: SearchSpace,
    paper_gains: dict[str, Any],
    out: Path,
) -> TuneResult:
    everything = mirror.memory.get_trials(deepcopy=False)
    complete = [t for t in everything if t.state == TrialState.COMPLETE]
    feasible = [t for t in complete if not any(v > 0.0 for v in t.constraints.values())]
    if not feasible:
        raise TuneError(
            f"no trial of study {name!r} is usable: {len(everything) - len(complete)} failed,"
            f" {len(complete)} over the effort limits (see their fail_reason, u_demand_max_abs,"
            " sat_fraction)"
        )
    best = min(feasible, key=lambda t: t.value)  # the first of equals: the paper's if tied
    paper = next((t for t in everything if t.user_attrs.get("paper")), None)
    if paper is None or paper.state != TrialState.COMPLETE:
        ev = objective.evaluate([paper_gains])[0]
        paper_value, paper_scores = (math.inf if ev.value is None else ev.value), ev.scores
    else:
        paper_value, paper_scores = paper.value, _scores(paper, objective.scenario_names)
    return TuneResult(
        controller=controller,
        study=name,
        storage=redact(storage),
        objective=objective,
        sampler=sampler,
        seed=seed,
        batch=batch,
        trials=len(everything),
        new_trials=len(everything) - n_start,
        failed=len(everything) - len(complete),
        infeasible=len(complete) - len(feasible),
        best_number=mirror.stored_number(best),
        best_value=float(best.value),
        best_gains=space.decode(best.params),
        best_scores=_scores(best, objective.scenario_names),
        paper_value=float(paper_value),
        paper_gains=paper_gains,
        paper_scores=paper_scores,
        out=str(out),
        wall=0.0,
        timings={},
    )


def _provenance(result: TuneResult) -> dict[str, Any]:
    return {
        "tunebench": tunebench.__version__,
        "study": result.study,
        "storage": result.storage,
        "trial": result.best_number,
        "objective": result.best_value,
        "paper_objective": result.paper_value,
        "metric": result.objective.metric,
        "aggregate": result.objective.aggregate,
        "u_limit": result.objective.u_limit,
        "max_sat_fraction": result.objective.max_sat_fraction,
        "scenarios": list(result.objective.scenario_names),
        "sampler": result.sampler,
        "seed": result.seed,
        "batch": result.batch,
        "trials": result.trials,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }


def format_gain(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(f"{float(v):.4g}" for v in value) + "]"
    return f"{float(value):.4g}"


def render_result(result: TuneResult, console: Any) -> None:
    """The best gains beside the paper's, both objectives and the per-scenario metric."""
    from rich.table import Table

    obj = result.objective
    table = Table(
        title=f"{result.controller}: tuned (trial {result.best_number}) vs paper",
        caption=f"study {result.study!r} in {result.storage}",
    )
    table.add_column("")
    table.add_column("paper", justify="right")
    table.add_column("tuned", justify="right")
    for gain in get_controller(result.controller).gains:
        if gain.name in result.best_gains:
            table.add_row(
                gain.name,
                format_gain(result.paper_gains[gain.name]),
                format_gain(result.best_gains[gain.name]),
            )
    table.add_section()
    table.add_row(
        f"objective: {obj.metric} ({obj.aggregate})",
        f"{result.paper_value:.4g}",
        f"[bold]{result.best_value:.4g}[/bold]",
    )
    for name, paper, best in zip(
        obj.scenario_names, result.paper_scores, result.best_scores, strict=True
    ):
        table.add_row(f"  {obj.metric} on {name}", f"{paper:.4g}", f"{best:.4g}")
    console.print(table)
    t = result.timings
    console.print(
        f"{result.trials} trials in the study ({result.new_trials} new, {result.failed} failed,"
        f" {result.infeasible} over the effort limits |u_demand| <= {obj.u_limit:g} V,"
        f" sat_fraction <= {obj.max_sat_fraction:g});"
        f" {result.wall:.1f} s: simulation {t['simulation']:.1f} s, sampler {t['sampler']:.1f} s,"
        f" storage {t['storage']:.1f} s"
    )
    console.print(f"best gains written to {result.out}")
