"""Tuning: a batched Optuna search over one controller's gains, written to a gains file.

    tune_controller("abca") -> TuneResult; results/gains/abca.toml

One step of the loop asks ``batch`` trials, simulates every trial x scenario in ONE
:func:`~tunebench.sim.batch.simulate_batch` call and tells all of them. The parts live in their
own modules: the search spaces in :mod:`tunebench.tuning.spaces`, the objective in
:mod:`tunebench.tuning.objective`, the samplers in :mod:`tunebench.tuning.samplers`, storages,
studies and the in-memory mirror in :mod:`tunebench.tuning.storage`; this module holds the loop,
the result and its provenance.

- **The loop** (one worker): claim up to ``batch`` trials against the study's budget
  (:mod:`tunebench.tuning.workers`), ask them of the sampler's in-memory copy of the study,
  simulate, tell, write each into its claim, read back what other workers finished; until the study
  holds ``--trials`` finished trials. A killed worker leaves finished trials and at most one batch
  of claims without parameters, which other workers retire; the same command resumes.
- **Streams**: a worker's sampler seed is ``--seed`` for the first claim of a fresh study (so a
  single worker's run is what it was before workers existed) and is derived from the seed and
  the number of its first claim otherwise, so workers with one ``--seed`` draw different points.
- **Output**: the best feasible trial's gains go to ``--out`` by the rule of
  :mod:`tunebench.tuning.outputs`; its provenance names the run that proposed that trial.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import math
import os
import signal
import threading
import time
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from optuna.trial import FrozenTrial, TrialState

from tunebench.controllers import get_controller
from tunebench.controllers.gains import read_gains_file
from tunebench.errors import TunebenchError, TuneError
from tunebench.model.plant import PlantParams
from tunebench.model.scenario import PAPER_SCENARIOS, Scenario, load_scenario
from tunebench.tuning import fronts
from tunebench.tuning import pareto as maths
from tunebench.tuning.objective import (
    AGGREGATES,
    DEFAULT_MAX_SAT_FRACTION,
    DEFAULT_U_LIMIT,
    OBJECTIVE_METRICS,
    Evaluation,
    Objective,
)
from tunebench.tuning.outputs import Placed, check_writable, place_gains
from tunebench.tuning.samplers import SAMPLERS, CachedTPESampler, make_sampler, sampler_seed
from tunebench.tuning.spaces import SPACES, SearchSpace, search_space
from tunebench.tuning.storage import (
    DEFAULT_STORAGE,
    Mirror,
    default_study_name,
    open_storage,
    open_study,
    printable,
    redact,
    storage_errors,
    storage_note,
)
from tunebench.tuning.workers import ABORTED, DEFAULT_LEASE, RUN_PREFIX, Worker, read_view
from tunebench.version import __version__

__all__ = [
    "AGGREGATES",
    "DEFAULT_MAX_SAT_FRACTION",
    "DEFAULT_STORAGE",
    "DEFAULT_U_LIMIT",
    "OBJECTIVE_METRICS",
    "SAMPLERS",
    "SPACES",
    "CachedTPESampler",
    "Evaluation",
    "Objective",
    "SearchSpace",
    "TuneError",
    "TuneResult",
    "default_study_name",
    "open_storage",
    "open_study",
    "redact",
    "search_space",
    "tune_controller",
]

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
    proposer: dict[str, Any] = dataclasses.field(default_factory=dict)  # of the best trial
    runs: dict[str, Any] = dataclasses.field(default_factory=dict)  # the study's history
    storage_note: str = ""  # e.g. that the study's database is not committed
    placed: Placed | None = None  # where the gains went, and why

    best_is_paper: bool = False  # the paper's gains were not beaten
    best_fail_rate: float = 0.0  # Monte Carlo: the best trial's share of failed loops
    # several objectives: the chosen point's values, the front and how the point was chosen
    best_values: tuple[float, ...] = ()
    front: Any = None  # pandas DataFrame, the rows of the --pareto file
    picked: str = ""
    pareto: str | None = None  # the front file written
    # --early-abort: the factor, trials stopped in the study, member-steps of this run's loops
    # in full and how many of them the aborts saved
    early_abort: float | None = None
    aborted: int = 0
    member_steps: int = 0
    member_steps_saved: int = 0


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
    abort_above: float | None = None,
) -> list[Evaluation]:
    """Simulate a batch of asked trials and tell each its value (or FAIL with the reason).

    A trial over the effort limits is told its value with the constraints set, which TPE and GP
    learn from; ``infeasible_fails`` makes it FAIL instead, for CMA-ES, which would otherwise
    rank it by its value alone.

    ``abort_above`` (``--early-abort`` x the best feasible value before the batch): a trial
    whose lower bound exceeds it is stopped and told PRUNED, its bound reported as the
    intermediate value at the step it stopped (TPE ranks pruned trials by it, among the worse
    ones; CMA-ES and GP skip them as they skip failed ones), with user attributes ``aborted``,
    ``aborted_step``, ``aborted_bound`` and ``aborted_threshold``.
    """
    t0 = time.perf_counter()
    evals = objective.evaluate([space.decode(tr.params) for tr in asked], abort_above)
    t1 = time.perf_counter()
    for trial, ev in zip(asked, evals, strict=True):
        if ev.aborted:
            trial.set_user_attr(ABORTED, True)
            trial.set_user_attr("aborted_step", ev.aborted_step)
            trial.set_user_attr("aborted_bound", ev.bound)
            trial.set_user_attr("aborted_threshold", abort_above)
            trial.set_user_attr("member_steps_saved", ev.member_steps_saved)
            trial.report(ev.bound, ev.aborted_step)
            memory.tell(trial, state=TrialState.PRUNED)
            continue
        trial.set_user_attr(
            "scores", dict(zip(objective.scenario_names, _json(ev.scores), strict=True))
        )
        trial.set_user_attr("u_demand_max_abs", _json([ev.u_demand_max_abs])[0])
        trial.set_user_attr("sat_fraction", _json([ev.sat_fraction])[0])
        if objective.monte_carlo:
            trial.set_user_attr("fail_rate", ev.fail_rate)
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
            memory.tell(trial, list(ev.values) if objective.objectives else ev.value)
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


@contextlib.contextmanager
def _interrupt_after() -> Iterator[None]:
    """Hold Ctrl-C until the block is done: a claim half made or a trial half written would
    leave an open transaction (and, on SQLite, a held lock) behind the interrupt. A process
    started with SIGINT ignored (a background job, ``nohup``) keeps ignoring it here too."""
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    ):
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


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
    samples: int | None = None,
    sample_seed: int | None = None,
    max_fail_rate: float = 0.0,
    objectives: Sequence[str] = (),
    pick: Sequence[str] = (),
    pareto: str | Path | None = None,
    sampler: str = "tpe",
    batch: int = 64,
    trials: int = 200,
    timeout: float | None = None,
    seed: int | None = None,
    storage: str = DEFAULT_STORAGE,
    study: str | None = None,
    out: str | Path | None = None,
    force: bool = False,
    lease: float = DEFAULT_LEASE,
    poll: float = 1.0,
    console: Any = None,
    early_abort: float | None = None,
    mode: str = "exact",
) -> TuneResult:
    """Tune ``controller`` until its study holds ``trials`` finished trials (or ``timeout`` s).

    ``scenarios``: names or .toml paths, default :data:`PAPER_SCENARIOS`. ``samples``,
    ``sample_seed``: Monte Carlo samples of each scenario's ``[uncertainty]`` (default the
    file's; 0 = the nominal scenarios), every trial on all of them, ``aggregate`` over the
    loops; ``max_fail_rate``: the fraction of those loops that may diverge or lose tracking
    (see :class:`~tunebench.tuning.objective.Objective`). ``seed``: the
    sampler's seed (drawn and recorded when None). ``out``: the gains file, default
    ``results/gains/CONTROLLER.toml``; an existing one with a better objective for the same
    objective is kept unless ``force`` (see :func:`tunebench.tuning.outputs.place_gains`).
    ``lease`` (s): how long other hosts wait for this worker's heartbeat before they take
    back its claims; ``poll`` (s): how often a worker with nothing left to claim looks again.
    ``console``: a rich Console for the progress bar (on stderr) and the final table; None is
    silent. Every input is checked before the storage is touched; an existing study made for
    another controller, search space or objective raises TuneError and is left as it was.
    Any number of processes may run this on one study at once (see :mod:`tunebench.tuning.workers`).

    ``objectives`` (2 or 3 metrics, the first an error; one is ``metric``): a multi-objective
    study; its non-dominated feasible trials go to ``pareto`` (default ``OUT-pareto.csv``
    beside ``out``) and the gains file holds the knee of that front, or with ``pick`` (bounds
    like ``"u_tv<=2000"``) the lowest first objective within the bounds
    (:mod:`tunebench.tuning.pareto`).

    ``early_abort`` (FACTOR >= 1, off by default): stop a trial's loops once its lower bound
    (:class:`~tunebench.tuning.objective.EarlyAbort`) exceeds FACTOR x the best feasible value
    stored before its batch; such a trial could never have been the best. Only for one objective
    with a bounded metric (rms, max_abs, iae, peak_to_peak); the factor is part of the study's
    identity and default name (``-abortF``) and of the gains file's provenance.

    ``mode``: the simulator's arithmetic, "exact" (default) or "fast" (the lane kernel's fast
    mode, within 1e-9 of exact and faster on big batches); part of the study's identity and,
    when fast, of its default name (``-fast``) and the provenance. ``check`` judges the gains
    in exact mode either way.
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
    if not (lease > 0 and math.isfinite(lease)):
        raise TuneError(f"--lease must be > 0 seconds, got {lease!r}")
    if seed is None:
        seed = int.from_bytes(os.urandom(4), "little")
    if not 0 <= seed < 2**32:
        raise TuneError(f"--seed must be in [0, 2^32), got {seed!r}")
    loaded = tuple(load_scenario(s) for s in (scenarios or PAPER_SCENARIOS))
    objective = Objective(
        ctrl.name, loaded, metric, aggregate, u_limit, max_sat_fraction, samples, sample_seed,
        max_fail_rate, objectives=tuple(objectives), mode=mode,
    )  # fmt: skip
    multi = bool(objective.objectives)
    if early_abort is not None:
        number = isinstance(early_abort, (int, float)) and not isinstance(early_abort, bool)
        if not (number and math.isfinite(early_abort) and early_abort >= 1):
            raise TuneError(
                f"--early-abort must be a factor >= 1 (a stopped trial then ends above the best),"
                f" got {early_abort!r}"
            )
        early_abort = float(early_abort)
        objective.check_early_abort()
    if (pick or pareto is not None) and not multi:
        raise TuneError("--pick and --pareto need two or three --objective")
    bounds = maths.parse_pick(pick, objective.metrics) if pick else ()
    if multi and sampler == "cmaes":
        raise TuneError(
            "--sampler cmaes minimises one objective; with several --objective use tpe,"
            " nsga2, gp or random"
        )
    model = _common_model(ctrl.name, loaded)
    space = search_space(ctrl.name, model)
    paper_gains = ctrl.defaults(model)
    paper_params = space.encode(paper_gains)
    if not space.contains(paper_params):
        raise TuneError(f"the paper's {ctrl.name} gains lie outside its search space here")
    make_sampler(sampler, seed, batch)  # a missing optional dependency fails before storage
    name = study or _study_name(ctrl.name, objective, early_abort)
    out_path = Path(out) if out is not None else Path("results") / "gains" / f"{ctrl.name}.toml"
    check_writable(out_path)  # before the first trial, not after the last
    pareto_path = None
    if multi:
        pareto_path = Path(pareto) if pareto is not None else pareto_file(out_path)
        if pareto_path.is_dir():
            raise TuneError(f"--pareto {printable(str(pareto_path))} is a folder; give a file")

    timings = {"simulation": 0.0, "sampler": 0.0, "storage": 0.0}
    started = datetime.datetime.now(datetime.UTC)
    with _quiet():
        t0 = time.perf_counter()
        backend = open_storage(storage)
        stored = open_study(backend, name, space, objective, storage, early_abort)
        with storage_errors(name):
            worker = Worker(backend, stored._study_id, trials, lease)
            run_key = f"{started:%Y%m%dT%H%M%S.%f}-{worker.token}"
            run = {
                "worker": worker.token, "host": printable(worker.host), "pid": worker.pid,
                "sampler": sampler, "seed": seed, "batch": batch, "budget": trials,
                "started": started.isoformat(timespec="seconds"), "trials": 0,
                "tunebench": __version__,
            }  # fmt: skip
            if early_abort is not None:
                run |= {"early_abort": early_abort, "aborted": 0, "member_steps": 0,
                        "member_steps_saved": 0}  # fmt: skip
            worker.record_run(run_key, run)
            view = read_view(backend, stored._study_id)
        mirror = Mirror(stored)
        n_start = mirror.pull(view.finished)
        timings["storage"] += time.perf_counter() - t0
        tags = {"run": run_key, "worker": worker.token, "sampler": sampler, "seed": seed}
        deadline = None if timeout is None else time.perf_counter() + timeout
        added = 0
        try:
            with _Progress(console, trials) as bar:
                bar.update(n_start, _best(mirror.memory))
                while True:
                    t0 = time.perf_counter()
                    with _interrupt_after(), storage_errors(name):
                        worker.beat()
                        view = read_view(backend, stored._study_id)
                        if worker.retire_dead(view):
                            view = read_view(backend, stored._study_id)
                        n_done = mirror.pull(view.finished)
                        claims, paper, view = (
                            worker.claim(batch, view) if n_done < trials else ([], False, view)
                        )
                    timings["storage"] += time.perf_counter() - t0
                    bar.update(n_done, _best(mirror.memory))
                    if not claims:
                        if n_done >= trials or (deadline and time.perf_counter() >= deadline):
                            break
                        time.sleep(poll if view.claims else 0.0)  # others hold the rest
                        continue
                    t0 = time.perf_counter()
                    if "sampler_seed" not in tags:  # this worker's stream: seed and first claim
                        tags["sampler_seed"] = sampler_seed(seed, claims[0].number)
                        mirror.memory.sampler = make_sampler(sampler, tags["sampler_seed"], batch)
                        run["sampler_seed"] = tags["sampler_seed"]
                        run["stream"] = claims[0].number
                        worker.record_run(run_key, run)
                    if paper:
                        mirror.memory.enqueue_trial(paper_params, user_attrs={"paper": True})
                    best = _best_feasible(mirror) if early_abort is not None else None
                    asked = [mirror.memory.ask(space.distributions) for _ in claims]
                    for trial in asked:  # who proposed it, for the gains file's provenance
                        for key, value in tags.items():
                            if key in ("run", "worker") or not trial.user_attrs.get("paper"):
                                trial.set_user_attr(key, value)
                    timings["sampler"] += time.perf_counter() - t0
                    evals = _evaluate_and_tell(
                        mirror.memory, asked, space, objective, timings, sampler == "cmaes",
                        None if best is None else early_abort * best,
                    )  # fmt: skip
                    if early_abort is not None:
                        run["aborted"] += sum(ev.aborted for ev in evals)
                        run["member_steps"] += sum(ev.member_steps for ev in evals)
                        run["member_steps_saved"] += sum(ev.member_steps_saved for ev in evals)
                    t0 = time.perf_counter()
                    told = mirror.memory.get_trials(deepcopy=False)
                    with _interrupt_after():
                        added += mirror.push(worker, claims, [told[tr.number] for tr in asked])
                    timings["storage"] += time.perf_counter() - t0
                    if deadline is not None and time.perf_counter() >= deadline:
                        break
        except KeyboardInterrupt:
            with contextlib.suppress(Exception):
                worker.release_all()
                _end_run(worker, run_key, run, added)
            kept = len(read_view(backend, stored._study_id).finished)
            message = f"study {name!r} keeps {kept} finished trials; run the same command to resume"
            with contextlib.suppress(TuneError):
                result = _result(
                    ctrl.name, name, storage, objective, sampler, seed, batch, mirror, n_start,
                    added, space, paper_gains, out_path, bounds,
                )  # fmt: skip
                _abort_figures(result, early_abort, run)
                written = _place(result, out_path, pareto_path, force)
                message += f"; best so far written to {printable(str(written.path))}"
            raise TuneInterrupted(message) from None
        with storage_errors(name):
            n_done = mirror.pull(read_view(backend, stored._study_id).finished)
            _end_run(worker, run_key, run, added)
        result = _result(
            ctrl.name, name, storage, objective, sampler, seed, batch, mirror, n_start, added,
            space, paper_gains, out_path, bounds,
        )  # fmt: skip
        _abort_figures(result, early_abort, run)
    result.wall = time.perf_counter() - wall0
    result.timings = timings
    result.placed = _place(result, out_path, pareto_path, force)
    result.out = printable(str(result.placed.path))
    if console is not None:
        render_result(result, console)
    return result


def _abort_figures(result: TuneResult, early_abort: float | None, run: dict[str, Any]) -> None:
    result.early_abort = early_abort
    if early_abort is not None:
        result.member_steps = run["member_steps"]
        result.member_steps_saved = run["member_steps_saved"]


def _best_feasible(mirror: Mirror) -> float | None:
    """The best feasible value stored in the study (an early abort's reference): complete,
    within the limits, in the storage (not a result dropped because its claim was retired)."""
    values = [
        t.value
        for t in mirror.memory.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        if mirror.is_stored(t) and not any(v > 0.0 for v in t.constraints.values())
    ]
    return min(values) if values else None


def _end_run(worker: Worker, key: str, run: dict[str, Any], added: int) -> None:
    run["trials"] = added
    run["ended"] = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    worker.record_run(key, run)


def _finished(study: optuna.Study) -> int:
    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.FAIL)))


def _best(study: optuna.Study) -> float | None:
    if len(study.directions) > 1:  # a front has no best value
        return None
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
    mirror: Mirror,
    n_start: int,
    added: int,
    space: SearchSpace,
    paper_gains: dict[str, Any],
    out: Path,
    bounds: Sequence[maths.Bound] = (),
) -> TuneResult:
    everything = [
        t
        for t in mirror.memory.get_trials(deepcopy=False)
        if t.state.is_finished() and mirror.is_stored(t)
    ]
    complete = [t for t in everything if t.state == TrialState.COMPLETE]
    feasible = [t for t in complete if not any(v > 0.0 for v in t.constraints.values())]
    if not feasible:
        raise TuneError(
            f"no trial of study {name!r} is usable: {len(everything) - len(complete)} failed,"
            f" {len(complete)} over the effort limits (see their fail_reason, u_demand_max_abs,"
            " sat_fraction)"
        )
    picked, front = "", None
    if objective.objectives:
        best, front, picked = _choose(controller, objective, feasible, mirror, space, bounds)
    else:
        best = min(feasible, key=lambda t: t.value)  # the first of equals: the paper's if tied
    paper = next((t for t in everything if t.user_attrs.get("paper")), None)
    if paper is None or paper.state != TrialState.COMPLETE:
        ev = objective.evaluate([paper_gains])[0]
        paper_value, paper_scores = (math.inf if ev.value is None else ev.value), ev.scores
    else:
        paper_value, paper_scores = paper.values[0], _scores(paper, objective.scenario_names)
    return TuneResult(
        controller=controller,
        study=name,
        storage=redact(storage),
        objective=objective,
        sampler=sampler,
        seed=seed,
        batch=batch,
        trials=len(everything),
        new_trials=added,
        failed=sum(t.state == TrialState.FAIL for t in everything),
        aborted=sum(t.state == TrialState.PRUNED for t in everything),
        infeasible=len(complete) - len(feasible),
        best_number=mirror.stored_number(best),
        best_value=float(best.values[0]),
        best_values=tuple(float(v) for v in best.values),
        front=front,
        picked=picked,
        best_gains=space.decode(best.params),
        best_scores=_scores(best, objective.scenario_names),
        best_fail_rate=float(best.user_attrs.get("fail_rate", 0.0)),
        paper_value=float(paper_value),
        paper_gains=paper_gains,
        paper_scores=paper_scores,
        out=printable(str(out)),
        wall=0.0,
        timings={},
        proposer=_proposer(best),
        best_is_paper=bool(best.user_attrs.get("paper")),
        runs=_runs(mirror.stored),
        storage_note=storage_note(storage),
    )


def _choose(
    controller: str,
    objective: Objective,
    feasible: Sequence[FrozenTrial],
    mirror: Mirror,
    space: SearchSpace,
    bounds: Sequence[maths.Bound],
) -> tuple[FrozenTrial, Any, str]:
    """The point of a multi-objective study's front that goes into the gains file: the knee,
    or the lowest first objective within ``bounds``; the front's rows; how it was chosen."""
    values = np.array([t.values for t in feasible], dtype=float)
    on = np.flatnonzero(maths.non_dominated(values))
    points = values[on]
    metrics = objective.metrics
    if bounds:
        i = maths.pick(points, metrics, bounds)
        how = (
            f"lowest {metrics[0]} with {', '.join(str(b) for b in bounds)}"
            f" of the {len(on)}-point front"
        )
    else:
        i = maths.knee(points)
        how = (
            f"knee of the {len(on)}-point front (farthest from the"
            f" {'line' if len(metrics) == 2 else 'plane'} through its extremes,"
            " log10-normalised objectives)"
        )
    chosen = [feasible[j] for j in on]
    table = fronts.front_table(
        controller,
        metrics,
        [mirror.stored_number(t) for t in chosen],
        points,
        [space.decode(t.params) for t in chosen],
    )
    return chosen[i], table, how


def pareto_file(out: Path) -> Path:
    """The default --pareto: ``results/gains/pid.toml`` -> ``results/gains/pid-pareto.csv``."""
    return out.with_name(f"{out.stem}-pareto.csv")


def _study_name(controller: str, objective: Objective, early_abort: float | None = None) -> str:
    """The default study name; a multi-objective study names all its objectives, an early
    abort its factor (``-abort2``)."""
    name = default_study_name(controller, objective)
    if objective.objectives:
        head = f"{controller}-{objective.metric}-"
        name = f"{controller}-{'+'.join(objective.objectives)}-" + name.removeprefix(head)
    if early_abort is not None:
        name += f"-abort{early_abort:g}"
    return name


def _place(result: TuneResult, out: Path, pareto: Path | None, force: bool) -> Placed:
    """Write the gains file (:func:`~tunebench.tuning.outputs.place_gains`) and, for several
    objectives, the front file first (the gains file names it)."""
    if pareto is not None:
        result.pareto = printable(str(pareto))
        fronts.write_front(pareto, result.front, _front_meta(result))
        # a multi-objective study's point is re-chosen from its whole front at every run:
        # the file of the same study is replaced, whatever its first objective
        same = _recorded_objective_id(out, result.controller) == result.objective.describe()
        force = force or same
    return place_gains(out, result.controller, result.best_gains, _provenance(result), force)


def _recorded_objective_id(out: Path, controller: str) -> Any:
    try:
        return read_gains_file(out, controller).provenance.get("objective_id")
    except (TunebenchError, OSError):
        return None


def _portable(path: str) -> str:
    """A scenario file as a front file records it: relative to the working directory when it
    lies under it (a front committed from a repository names ``scenarios/...``, not the
    machine's absolute path), else as given; a reader falls back to the scenario's name."""
    if not path:
        return path
    try:
        return Path(path).resolve().relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return path


def _front_meta(result: TuneResult) -> dict[str, Any]:
    """The first line of a front file: what it is a front of."""
    obj = result.objective
    return {
        "tunebench": __version__,
        "study": result.study,
        "storage": result.storage,
        "objectives": list(obj.metrics),
        "aggregate": obj.aggregate,
        "scenarios": list(obj.scenario_names),
        "scenario_files": [_portable(sc.source) for sc in obj.scenarios],
        "objective_id": obj.describe(),
        # what `front --paper/--gains` needs to simulate a point on the same loops
        "objective_args": {
            "aggregate": obj.aggregate,
            "u_limit": obj.u_limit if math.isfinite(obj.u_limit) else "inf",
            "max_sat_fraction": obj.max_sat_fraction,
            "samples": obj.samples,
            "sample_seed": obj.sample_seed,
            "max_fail_rate": obj.max_fail_rate,
            "lost_fraction": obj.lost_fraction,
        },
        "trials": result.trials,
        "chosen_trial": result.best_number,
        "picked": result.picked,
    }


def _proposer(trial: FrozenTrial) -> dict[str, Any]:
    """Sampler, seed, stream and worker of the run that proposed ``trial``, from its own
    attributes (a trial of the paper's gains was proposed by no sampler)."""
    attrs = trial.user_attrs
    return {k: attrs[k] for k in ("sampler", "seed", "sampler_seed", "worker", "run") if k in attrs}


def _runs(study: optuna.Study) -> dict[str, Any]:
    """The study's history of runs, oldest first (study user attributes ``run:<key>``)."""
    attrs = study._storage.get_study_user_attrs(study._study_id)
    return {k.removeprefix(RUN_PREFIX): attrs[k] for k in sorted(attrs) if k.startswith(RUN_PREFIX)}


def _provenance(result: TuneResult) -> dict[str, Any]:
    """What the gains file records. sampler, seed and worker are those of the run that proposed
    the best trial (not of this run, which may have resumed someone else's study)."""
    who = result.proposer
    best_run = result.runs.get(who.get("run", ""), {})
    prov = {
        "tunebench": __version__,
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
        **_sampling(result),
        "sampler": who.get("sampler", "unknown (the trial predates run records)"),
        "seed": who.get("seed"),
        "batch": best_run.get("batch", result.batch),
        "trials": result.trials,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "objective_id": result.objective.describe(),
        "runs": len(result.runs),
    }
    if result.early_abort is not None:  # the search stopped trials that could not be the best
        prov["early_abort"] = result.early_abort
    if result.objective.mode != "exact":
        prov["mode"] = result.objective.mode
    if prov["seed"] is None:  # the paper's gains, or a trial from before run records
        del prov["seed"]
    if result.best_is_paper:
        prov["sampler"] = "none (the paper's gains)"
    for key in ("sampler_seed", "worker", "run"):
        if key in who:
            prov[key] = who[key]
    if result.storage_note:
        prov["storage_note"] = result.storage_note
    if result.objective.objectives:
        prov["objectives"] = list(result.objective.metrics)
        prov["objective_values"] = dict(
            zip(result.objective.metrics, result.best_values, strict=True)
        )
        prov["picked"] = result.picked
        if result.pareto is not None:
            prov["pareto"] = result.pareto
    return prov


def _sampling(result: TuneResult) -> dict[str, Any]:
    """The Monte Carlo part of the provenance: samples per scenario, ``sample_seed`` (one int
    when every scenario shares it, which ``check`` refuses to reuse), ``max_fail_rate`` and the
    best trial's ``fail_rate``."""
    objective = result.objective
    if not objective.monte_carlo:
        return {}
    ident = objective.describe()
    seeds = set(objective.sample_seeds.values())
    return {
        "samples": ident["samples"],
        "sample_seed": seeds.pop() if len(seeds) == 1 else objective.sample_seeds,
        "max_fail_rate": objective.max_fail_rate,
        "fail_rate": result.best_fail_rate,
        "lost_fraction": objective.lost_fraction,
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
    if result.early_abort is not None:
        share = result.member_steps_saved / result.member_steps if result.member_steps else 0.0
        console.print(
            f"early abort at {result.early_abort:g}x the best: {result.aborted} trials of the"
            f" study stopped; this run simulated"
            f" {result.member_steps - result.member_steps_saved:,} of {result.member_steps:,}"
            f" member-steps ({100 * share:.1f} % saved)"
        )
    placed = result.placed
    if placed is not None and placed.kept is not None:
        console.print(
            f"kept {printable(str(placed.kept))}: {placed.why}; this run's best written to"
            f" {result.out} (--force overwrites)"
        )
    else:
        console.print(f"best gains written to {result.out}")
    if result.objective.objectives:
        values = ", ".join(
            f"{m} {v:.4g}" for m, v in zip(obj.metrics, result.best_values, strict=True)
        )
        console.print(
            f"the gains file holds trial {result.best_number}, the {result.picked}: {values}"
        )
        if result.pareto is not None:
            console.print(f"front written to {result.pareto} ({len(result.front)} points)")
    if result.storage_note:
        console.print(f"note: {result.storage_note} (recorded in the gains file)")
