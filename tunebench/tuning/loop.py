"""Tuning: a batched Optuna search over one controller's gains, written to a gains file.

    tune_controller("abca") -> TuneResult; results/gains/abca.toml
    run_tuning(TuneSpec.build("abca", trials=1000)) -> the same

One step of the loop asks ``batch`` trials, simulates every trial x scenario in ONE
:func:`~tunebench.sim.batch.simulate_batch` call and tells all of them. The parts live in their
own modules: what a run is asked to do, checked, in :mod:`tunebench.tuning.spec`, the search
spaces in :mod:`tunebench.tuning.spaces`, the objective in :mod:`tunebench.tuning.objective`,
the samplers in :mod:`tunebench.tuning.samplers`, storages, studies and the in-memory mirror in
:mod:`tunebench.tuning.storage`, the result, its files and its table in
:mod:`tunebench.tuning.result`; this module holds the loop.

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
import signal
import threading
import time
import warnings
from collections.abc import Iterator, Sequence
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from tunebench.controllers import Controller
from tunebench.errors import TuneError
from tunebench.phases import compile_seconds, say_if_long
from tunebench.tuning.objective import (
    AGGREGATES,
    DEFAULT_MAX_SAT_FRACTION,
    DEFAULT_U_LIMIT,
    OBJECTIVE_METRICS,
    Evaluation,
    Objective,
)
from tunebench.tuning.result import TuneResult, format_gain, place, render_result, tuned_result
from tunebench.tuning.samplers import SAMPLERS, CachedTPESampler, make_sampler, sampler_seed
from tunebench.tuning.spaces import SPACES, SearchSpace, search_space
from tunebench.tuning.spec import TuneSpec
from tunebench.tuning.storage import (
    DEFAULT_STORAGE,
    Mirror,
    default_study_name,
    open_storage,
    open_study,
    printable,
    redact,
    storage_errors,
)
from tunebench.tuning.workers import ABORTED, StudyView, Worker, read_view
from tunebench.version import __version__

# the tuner's public names, in one place (scripts and tests import them from here)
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
    "TuneInterrupted",
    "TuneResult",
    "TuneSpec",
    "default_study_name",
    "format_gain",
    "open_storage",
    "open_study",
    "redact",
    "run_tuning",
    "search_space",
    "tune_controller",
]

# --- the parts of a step ------------------------------------------------------------------------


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
    t0, compiled0 = time.perf_counter(), compile_seconds()
    evals = objective.evaluate([space.decode(tr.params) for tr in asked], abort_above)
    t1 = time.perf_counter()
    compiled = compile_seconds() - compiled0  # the command line's compile phase, apart
    timings["compile"] = timings.get("compile", 0.0) + compiled
    t0 += compiled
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


# --- the loop ----------------------------------------------------------------------------------


def tune_controller(
    controller: str | type[Controller], *, console: Any = None, **options: Any
) -> TuneResult:
    """Tune ``controller`` until its study holds ``trials`` finished trials (or ``timeout`` s).

    ``options``: the keyword options of :meth:`~tunebench.tuning.spec.TuneSpec.build` (the
    scenarios, the objective and its limits, the storage, the run, the output), every one
    checked before the storage is touched; an existing study made for another controller,
    search space or objective raises TuneError and is left as it was. ``console``: a rich
    Console for the progress bar (on stderr) and the final table; None is silent. Any number of
    processes may run this on one study at once (see :mod:`tunebench.tuning.workers`).
    """
    return run_tuning(TuneSpec.build(controller, **options), console)


@dataclasses.dataclass
class _Session:
    """This worker's run on its study: what it opened, its record in the study's history, who
    proposed its trials, where its time went, how many trials it stored."""

    spec: TuneSpec
    storage: optuna.storages.BaseStorage
    study: optuna.Study  # the stored study
    worker: Worker
    mirror: Mirror
    key: str  # the run's key in the study's history (study user attribute run:<key>)
    record: dict[str, Any]
    timings: dict[str, float]
    tags: dict[str, Any]  # who proposed a trial, set on each asked one
    n_start: int  # finished trials in the study when the run began
    added: int = 0  # trials this run stored

    def view(self) -> StudyView:
        return read_view(self.storage, self.study._study_id)


def run_tuning(spec: TuneSpec, console: Any = None) -> TuneResult:
    """Run the tune ``spec`` describes (see :func:`tune_controller`)."""
    wall0 = time.perf_counter()
    with _quiet():
        session = _open(spec)
        left = max(0, spec.run.trials - session.n_start)  # a rerun tops the study up
        per_trial = spec.objective
        say_if_long(f"tuning {left} trials", left * per_trial.n_loops,
                    left * per_trial.member_steps, spec.objective.mode)  # fmt: skip
        try:
            with _Progress(console, spec.run.trials) as bar:
                _loop(session, bar)
        except KeyboardInterrupt:
            try:
                _interrupted(session)  # raises TuneInterrupted
            except TuneInterrupted:
                raise
            except KeyboardInterrupt:  # a second Ctrl-C while this worker stops
                raise TuneInterrupted(
                    f"study {spec.store.study!r} keeps its finished trials; run the same"
                    " command to resume (a second Ctrl-C: the best so far may not be written)"
                ) from None
        with storage_errors(spec.store.study):
            session.mirror.pull(session.view().finished)
            _end_run(session)
        result = _result(session)
    result.wall = time.perf_counter() - wall0
    result.timings = session.timings
    result.placed = place(result, spec)
    result.out = printable(str(result.placed.path))
    if console is not None:
        render_result(result, console)
    return result


def _open(spec: TuneSpec) -> _Session:
    """Open the storage and the study, join it as a worker, record this run, read what the
    study holds."""
    timings = {"simulation": 0.0, "sampler": 0.0, "storage": 0.0}
    started = datetime.datetime.now(datetime.UTC)
    run = spec.run
    t0 = time.perf_counter()
    storage = open_storage(spec.store.url)
    stored = open_study(
        storage, spec.store.study, spec.space, spec.objective, spec.store.url,
        spec.goal.early_abort,
    )  # fmt: skip
    with storage_errors(spec.store.study):
        worker = Worker(storage, stored._study_id, run.trials, spec.store.lease)
        record = {
            "worker": worker.token, "host": printable(worker.host), "pid": worker.pid,
            "sampler": run.sampler, "seed": run.seed, "batch": run.batch, "budget": run.trials,
            "started": started.isoformat(timespec="seconds"), "trials": 0,
            "tunebench": __version__,
        }  # fmt: skip
        if spec.goal.early_abort is not None:
            record |= {"early_abort": spec.goal.early_abort, "aborted": 0, "member_steps": 0,
                       "member_steps_saved": 0}  # fmt: skip
        key = f"{started:%Y%m%dT%H%M%S.%f}-{worker.token}"
        worker.record_run(key, record)
        view = read_view(storage, stored._study_id)
    mirror = Mirror(stored)
    n_start = mirror.pull(view.finished)
    timings["storage"] += time.perf_counter() - t0
    tags = {"run": key, "worker": worker.token, "sampler": run.sampler, "seed": run.seed}
    return _Session(spec, storage, stored, worker, mirror, key, record, timings, tags, n_start)


def _loop(s: _Session, bar: _Progress) -> None:
    """Claim, simulate and store batches until the study holds its budget of finished trials,
    or the timeout has passed (a batch always runs)."""
    run = s.spec.run
    deadline = None if run.timeout is None else time.perf_counter() + run.timeout
    bar.update(s.n_start, _best(s.mirror.memory))
    while True:
        t0 = time.perf_counter()
        with _interrupt_after(), storage_errors(s.spec.store.study):
            s.worker.beat()
            view = s.view()
            if s.worker.retire_dead(view):
                view = s.view()
            n_done = s.mirror.pull(view.finished)
            claims, paper, view = (
                s.worker.claim(run.batch, view) if n_done < run.trials else ([], False, view)
            )
        s.timings["storage"] += time.perf_counter() - t0
        bar.update(n_done, _best(s.mirror.memory))
        if not claims:
            if n_done >= run.trials or (deadline and time.perf_counter() >= deadline):
                break
            time.sleep(s.spec.store.poll if view.claims else 0.0)  # others hold the rest
            continue
        _batch(s, claims, paper)
        if deadline is not None and time.perf_counter() >= deadline:
            break


def _batch(s: _Session, claims: Sequence[FrozenTrial], paper: bool) -> None:
    """Ask one trial per claim (the paper's gains first if the claim is for them), simulate
    and tell them, write them into their claims."""
    spec, memory = s.spec, s.mirror.memory
    t0 = time.perf_counter()
    if "sampler_seed" not in s.tags:  # this worker's stream: seed and first claim
        s.tags["sampler_seed"] = sampler_seed(spec.run.seed, claims[0].number)
        memory.sampler = make_sampler(spec.run.sampler, s.tags["sampler_seed"], spec.run.batch)
        s.record["sampler_seed"] = s.tags["sampler_seed"]
        s.record["stream"] = claims[0].number
        s.worker.record_run(s.key, s.record)
    if paper:
        memory.enqueue_trial(spec.paper_params, user_attrs={"paper": True})
    early_abort = spec.goal.early_abort
    best = _best_feasible(s.mirror) if early_abort is not None else None
    asked = [memory.ask(spec.space.distributions) for _ in claims]
    for trial in asked:  # who proposed it, for the gains file's provenance
        for key, value in s.tags.items():
            if key in ("run", "worker") or not trial.user_attrs.get("paper"):
                trial.set_user_attr(key, value)
    s.timings["sampler"] += time.perf_counter() - t0
    evals = _evaluate_and_tell(
        memory, asked, spec.space, spec.objective, s.timings, spec.run.sampler == "cmaes",
        None if best is None else early_abort * best,
    )  # fmt: skip
    if early_abort is not None:
        s.record["aborted"] += sum(ev.aborted for ev in evals)
        s.record["member_steps"] += sum(ev.member_steps for ev in evals)
        s.record["member_steps_saved"] += sum(ev.member_steps_saved for ev in evals)
    t0 = time.perf_counter()
    told = memory.get_trials(deepcopy=False)
    with _interrupt_after():
        s.added += s.mirror.push(s.worker, claims, [told[tr.number] for tr in asked])
    s.timings["storage"] += time.perf_counter() - t0


def _interrupted(s: _Session) -> None:
    """Ctrl-C: give back this worker's claims, close its run, write the best so far; raise
    TuneInterrupted saying what the study keeps."""
    with contextlib.suppress(Exception):
        s.worker.release_all()
        _end_run(s)
    name = s.spec.store.study
    kept = len(s.view().finished)
    message = f"study {name!r} keeps {kept} finished trials; run the same command to resume"
    with contextlib.suppress(TuneError):
        written = place(_result(s), s.spec)
        message += f"; best so far written to {printable(str(written.path))}"
    raise TuneInterrupted(message) from None


def _result(s: _Session) -> TuneResult:
    result = tuned_result(s.spec, s.mirror, s.added)
    if s.spec.goal.early_abort is not None:
        result.member_steps = s.record["member_steps"]
        result.member_steps_saved = s.record["member_steps_saved"]
    return result


def _best_feasible(mirror: Mirror) -> float | None:
    """The best feasible value stored in the study (an early abort's reference): complete,
    within the limits, in the storage (not a result dropped because its claim was retired)."""
    values = [
        t.value
        for t in mirror.memory.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        if mirror.is_stored(t) and not any(v > 0.0 for v in t.constraints.values())
    ]
    return min(values) if values else None


def _end_run(s: _Session) -> None:
    s.record["trials"] = s.added
    s.record["ended"] = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    s.worker.record_run(s.key, s.record)


def _best(study: optuna.Study) -> float | None:
    if len(study.directions) > 1:  # a front has no best value
        return None
    try:
        return study.best_value
    except ValueError:
        return None
