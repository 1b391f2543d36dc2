"""What a storage holds: its studies, one study's runs and trials, and a CSV of the trials.

list_studies("sqlite:///results/studies.db") -> [StudySummary, ...]
show_study(url, "abca-rms-mean-paper", csv="trials.csv") -> StudyDetail
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState
from rich.table import Table

from tunebench.controllers.gains import write_atomic
from tunebench.display import fits
from tunebench.errors import TuneError
from tunebench.outdir import check_file_writable
from tunebench.tuning.storage import open_storage, printable, redact, storage_file
from tunebench.tuning.workers import ABORTED, CLAIM, RUN_PREFIX, run_records

__all__ = [
    "StudyDetail",
    "StudySummary",
    "list_studies",
    "render_studies",
    "render_study",
    "show_study",
]


@dataclasses.dataclass(frozen=True)
class StudySummary:
    """One study: what it tunes and optimises, how many trials, its best value, its runs."""

    name: str
    controller: str  # "" for a study tunebench did not make
    objective: str
    complete: int
    failed: int
    running: int  # claims of workers at work (or dead and not yet retired)
    best: float | None  # the best feasible value
    runs: int
    aborted: int = 0  # stopped by tune --early-abort (PRUNED, counted in the budget)


@dataclasses.dataclass(frozen=True)
class StudyDetail:
    summary: StudySummary
    identity: dict[str, Any]  # the study's user attribute "tunebench"
    runs: dict[str, dict[str, Any]]  # run key -> record, oldest first
    best_trial: FrozenTrial | None
    csv: str | None = None  # where the trials were written


def _objective_text(identity: dict[str, Any]) -> str:
    obj = identity.get("objective", {})
    if not obj:
        return ""
    metric = " + ".join(obj["objectives"]) if obj.get("objectives") else obj.get("metric")
    return (
        f"{metric} ({obj.get('aggregate')}) over {', '.join(obj.get('scenarios', []))};"
        f" |u| <= {obj.get('u_limit')} V"
    )


def _feasible(trial: FrozenTrial) -> bool:
    return trial.state == TrialState.COMPLETE and not any(
        v > 0.0 for v in trial.constraints.values()
    )


def _summary(study: optuna.Study) -> tuple[StudySummary, FrozenTrial | None]:
    attrs = study.user_attrs
    identity = attrs.get("tunebench", {})
    trials = study.get_trials(deepcopy=False)
    # a multi-objective study has a front (tune --pareto), not a best value
    single = len(study.directions) == 1
    feasible = [t for t in trials if single and _feasible(t) and t.value is not None]
    best = min(feasible, key=lambda t: t.value) if feasible else None
    count = lambda state: sum(t.state == state for t in trials)  # noqa: E731
    summary = StudySummary(
        name=study.study_name,
        controller=identity.get("search_space", {}).get("controller", ""),
        objective=_objective_text(identity),
        complete=count(TrialState.COMPLETE),
        failed=count(TrialState.FAIL),
        running=sum(t.state == TrialState.RUNNING and CLAIM in t.system_attrs for t in trials),
        best=None if best is None else float(best.value),
        runs=sum(k.startswith(RUN_PREFIX) for k in attrs),
        aborted=sum(t.state == TrialState.PRUNED and t.user_attrs.get(ABORTED) is True
                    for t in trials),
    )  # fmt: skip
    return summary, best


def _open_existing(url: str) -> optuna.storages.BaseStorage:
    """Open a storage for reading: a missing SQLite or journal file is an error, not created."""
    path = storage_file(url)
    if path is not None and not path.is_file():
        raise TuneError(f"no storage file {printable(str(path))} (from {redact(url)!r})")
    return open_storage(url)


def list_studies(url: str) -> list[StudySummary]:
    """Every study in the storage, by name."""
    storage = _open_existing(url)
    names = sorted(s.study_name for s in storage.get_all_studies())
    return [_summary(optuna.load_study(study_name=n, storage=storage))[0] for n in names]


def show_study(url: str, name: str, csv: str | Path | None = None) -> StudyDetail:
    """One study in full; ``csv``: also write its trials (parameters, values, states, user
    attributes) there, one row a trial, dicts and lists as JSON."""
    if csv is not None:
        check_file_writable(csv, "--csv")
    storage = _open_existing(url)
    names = sorted(s.study_name for s in storage.get_all_studies())
    if name not in names:
        raise TuneError(
            f"no study {name!r} in {redact(url)}"
            + (f" (studies: {', '.join(names)})" if names else " (it holds no study)")
        )
    study = optuna.load_study(study_name=name, storage=storage)
    summary, best = _summary(study)
    attrs = study.user_attrs
    runs = run_records(attrs)
    if csv is not None:
        frame = study.trials_dataframe(
            attrs=("number", "state", "value", "datetime_start", "datetime_complete", "params",
                   "user_attrs"),
        )  # fmt: skip
        for column in frame.columns:
            if frame[column].dtype == object:
                frame[column] = frame[column].map(_cell)
        write_atomic(csv, frame.to_csv(index=False).encode())
    return StudyDetail(
        summary, attrs.get("tunebench", {}), runs, best, None if csv is None else str(csv)
    )


def _cell(value: Any) -> Any:
    if isinstance(value, (dict, list, tuple)):
        return json.dumps(value)
    return value


def _value(value: float | None) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.4g}"


def render_studies(studies: list[StudySummary], url: str, console: Any) -> None:
    """A table of the studies; where it does not fit the terminal, one block per study (its
    name whole on a line of its own: ``studies show NAME`` needs it)."""
    title = f"studies in {redact(url)}"
    table = Table(title=title)
    numbers = ("complete", "failed", "running", "best", "runs")
    for column in ("study", "controller", "objective", *numbers):
        table.add_column(column, justify="right" if column in numbers else "left", no_wrap=True)
    for s in studies:
        table.add_row(
            s.name, s.controller or "(not tunebench)", s.objective, str(s.complete),
            str(s.failed), str(s.running), _value(s.best), str(s.runs),
        )  # fmt: skip
    if fits(console, table):
        console.print(table)
        return
    console.print(title, markup=False, highlight=False)
    for s in studies:
        console.print()
        console.print(f"{s.name}  ({s.controller or 'not made by tunebench'})", markup=False,
                      highlight=False, no_wrap=True, overflow="ignore", crop=False)  # fmt: skip
        console.print(f"  {s.objective}", markup=False, highlight=False)
        console.print(
            f"  {s.complete} complete, {s.failed} failed, {s.running} running; best"
            f" {_value(s.best)}; {s.runs} run{'s' if s.runs != 1 else ''}",
            markup=False,
            highlight=False,
        )


def render_study(detail: StudyDetail, console: Any) -> None:
    s = detail.summary
    console.print(f"study {s.name!r}: {s.controller or '(not made by tunebench)'}; {s.objective}")
    console.print(
        f"{s.complete} complete, {s.failed} failed,"
        + (f" {s.aborted} aborted early," if s.aborted else "")
        + f" {s.running} claimed now; best {_value(s.best)}"
        + ("" if detail.best_trial is None else f" (trial {detail.best_trial.number})")
    )
    if detail.best_trial is not None:
        who = detail.best_trial.user_attrs
        if who.get("paper"):
            console.print("best trial: the paper's gains")
        elif "sampler" in who:
            console.print(
                f"best trial proposed by run {who.get('run')}: sampler {who['sampler']},"
                f" seed {who.get('seed')}, worker {who.get('worker')}"
            )
    fields = ("host", "sampler", "seed", "stream", "batch", "budget", "trials", "started",
              "ended")  # fmt: skip
    table = Table(title="runs")
    for column in ("run", *fields):
        table.add_column(column, no_wrap=True)
    for key, run in detail.runs.items():
        table.add_row(key, *(str(run.get(c, "")) for c in fields))
    if fits(console, table):
        console.print(table)
    else:  # one block per run, its key whole on a line of its own
        console.print("runs", markup=False, highlight=False)
        for key, run in detail.runs.items():
            console.print(f"  {key}", markup=False, highlight=False, crop=False)
            said = [f"{c} {run[c]}" for c in fields[:-2] if run.get(c, "") != ""]
            console.print(f"    {', '.join(said)}", markup=False, highlight=False)
            when = " to ".join(str(run[c]) for c in fields[-2:] if run.get(c, "") != "")
            console.print(f"    {when}", markup=False, highlight=False)
    if detail.csv:
        console.print(f"trials written to {printable(detail.csv)}")
