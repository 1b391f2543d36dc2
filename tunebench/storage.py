"""Storage and studies: where trials live, the study's identity, and the in-memory mirror.

``--storage`` is an Optuna RDB URL (SQLite, PostgreSQL) or ``journal:PATH``. A study records
what it optimises (search space and objective) in its user attribute ``tunebench``; a study made
for something else is refused untouched. The sampler works on an in-memory copy of the study
(:class:`Mirror`), kept in step with the persistent one after every batch: asking against SQLite
directly costs ~0.6 s a trial with constant-liar TPE over 1000 trials, in memory ~15 ms.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState

import tunebench
from tunebench.errors import TuneError
from tunebench.objective import DEFAULT_U_LIMIT, Objective
from tunebench.scenario import PAPER_SCENARIOS
from tunebench.spaces import SearchSpace

__all__ = [
    "DEFAULT_STORAGE",
    "Mirror",
    "default_study_name",
    "open_storage",
    "open_study",
    "redact",
]

DEFAULT_STORAGE = "sqlite:///results/studies.db"
_ATTR = "tunebench"  # study user attribute that records what the study optimises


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
    )


class Mirror:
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
