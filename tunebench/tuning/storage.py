"""Storage and studies: where trials live, the study's identity, and the in-memory mirror.

``--storage`` is an Optuna RDB URL (SQLite, PostgreSQL) or ``journal:PATH``. A study records
what it optimises (search space and objective) in its user attribute ``tunebench``; a study made
for something else is refused untouched. The sampler works on an in-memory copy of the study
(:class:`Mirror`), kept in step with the persistent one after every batch: asking against SQLite
directly costs ~0.6 s a trial with constant-liar TPE over 1000 trials, in memory ~15 ms.
"""

from __future__ import annotations

import contextlib
import json
import random
import re
import subprocess
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import optuna
from optuna.trial import FrozenTrial

from tunebench.defaults import DEFAULT_STORAGE
from tunebench.errors import TuneError
from tunebench.model.scenario import PAPER_SCENARIOS
from tunebench.tuning.objective import DEFAULT_MAX_SAT_FRACTION, DEFAULT_U_LIMIT, Objective
from tunebench.tuning.spaces import SearchSpace
from tunebench.tuning.workers import Worker
from tunebench.version import __version__

__all__ = [
    "DEFAULT_STORAGE",
    "Mirror",
    "default_study_name",
    "open_storage",
    "open_study",
    "redact",
]

_ATTR = "tunebench"  # study user attribute that records what the study optimises
T = TypeVar("T")


def printable(text: str) -> str:
    """``text`` fit for a terminal, a TOML file or a log: undecodable bytes of a path (kept by
    Python as lone surrogates) become ``\\xNN`` escapes instead of crashing the writer."""
    try:
        return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    except UnicodeEncodeError:
        return text.encode("utf-8", "backslashreplace").decode("utf-8")


def redact(url: str) -> str:
    """The storage URL with any password replaced, fit for messages and provenance."""
    return printable(re.sub(r"(://[^:/@]+:)[^@/]*@", r"\1***@", url))


# Errors of workers racing to create the same schema, version row or study: another process
# won, so the next attempt finds what it made. Matched on the message, which is all that the
# drivers (sqlite3, psycopg) have in common.
_RACES = (
    "already exists",
    "unique constraint",
    "duplicate key",
    "database is locked",
    "alembic_version",
    "version_info",
    "could not serialize",
    "deadlock detected",
)
_ATTEMPTS = 20


def _is_race(exc: BaseException) -> bool:
    if isinstance(exc, optuna.exceptions.DuplicatedStudyError):
        return True
    text = " ".join(str(e) for e in (exc, exc.__cause__, exc.__context__) if e is not None)
    return any(pattern in text.lower() for pattern in _RACES)


def _retry_races(action: Callable[[], T]) -> T:
    """Run ``action``; on a creation race retry after a short random pause (then give up)."""
    for attempt in range(_ATTEMPTS):
        try:
            return action()
        except Exception as exc:
            if attempt == _ATTEMPTS - 1 or not _is_race(exc):
                raise
            time.sleep(random.uniform(0.05, 0.3))
    raise AssertionError("unreachable")


def open_storage(url: str) -> optuna.storages.BaseStorage:
    """An Optuna storage: ``journal:PATH`` (a journal file) or any Optuna RDB URL.

    A relative SQLite path is relative to the working directory; its folder is created.
    Several workers may open a fresh SQLite file or an empty PostgreSQL database at once: the
    one that loses the race to create the schema retries and finds it made. A journal file
    that is not an Optuna journal is refused before anything is written to it.
    """
    try:
        if url.startswith("journal:"):
            path = Path(url.removeprefix("journal:").removeprefix("//"))
            _check_journal(path, url)
            if not path.parent.is_dir():  # a typo'd folder is not made silently
                raise TuneError(
                    f"--storage {redact(url)!r}: no folder {printable(str(path.parent))!r}"
                    " (create it first)"
                )
            backend = optuna.storages.journal.JournalFileBackend(str(path))
            return optuna.storages.JournalStorage(backend)
        kwargs: dict[str, Any] = {}
        match = re.match(r"sqlite:///(.+)$", url)
        if match and match.group(1) != ":memory:":
            Path(match.group(1)).parent.mkdir(parents=True, exist_ok=True)
            # several processes write one file: wait for the lock instead of failing at 5 s
            kwargs = {"engine_kwargs": {"connect_args": {"timeout": 120.0}}}
        return _retry_races(
            lambda: optuna.storages.get_storage(optuna.storages.RDBStorage(url, **kwargs))
        )
    except TuneError:
        raise
    except Exception as exc:  # sqlalchemy, drivers, the file system: all one-line errors
        raise TuneError(
            f"cannot open storage {redact(url)!r}: {_first_line(exc)}{_driver_hint(url, exc)}"
        ) from None


def _driver_hint(url: str, exc: BaseException) -> str:
    """What to install when a PostgreSQL URL fails for want of its driver (the base install
    has none; the ``postgres`` extra brings psycopg)."""
    if not url.startswith("postgres"):
        return ""
    chain = [exc, exc.__cause__, exc.__context__]
    if any(isinstance(e, ImportError) for e in chain) or "No module named" in str(exc):
        return "; install the PostgreSQL driver: pip install 'tunebench[postgres]'"
    return ""


def storage_file(url: str) -> Path | None:
    """The file a storage URL keeps its studies in (SQLite, journal), or None (a server)."""
    if url.startswith("journal:"):
        return Path(url.removeprefix("journal:").removeprefix("//"))
    match = re.match(r"sqlite:///(.+)$", url)
    if match and match.group(1) != ":memory:":
        return Path(match.group(1))
    return None


def storage_note(url: str) -> str:
    """A warning for provenance when the study cannot be found from the repository: its file
    is not committed (or is ignored), or it lives on a database server. Empty if committed."""
    path = storage_file(url)
    if path is None:
        return "the study lives on a database server, not in the repository"
    shown = printable(str(path))
    folder = path.resolve().parent
    if not folder.is_dir():
        return f"{shown} does not exist"

    def git(*args: str) -> subprocess.CompletedProcess[bytes]:
        return subprocess.run(
            ["git", "-C", str(folder), *args], capture_output=True, check=False, timeout=30
        )

    try:
        if git("rev-parse", "--is-inside-work-tree").returncode != 0:
            return f"{shown} is not in a git repository"
        if git("ls-files", "--error-unmatch", "--", path.name).returncode != 0:
            ignored = git("check-ignore", "-q", "--", path.name).returncode == 0
            return f"{shown} is not committed{' (git ignores it)' if ignored else ''}"
        if git("diff", "--quiet", "HEAD", "--", path.name).returncode != 0:
            return f"{shown} has changes that are not committed"
    except (OSError, subprocess.SubprocessError):
        return f"{shown}: git could not say whether it is committed"
    return ""


def _check_journal(path: Path, url: str) -> None:
    """Refuse an existing file that is not an Optuna journal (one JSON object a line)."""
    if not path.is_file() or path.stat().st_size == 0:
        return
    with path.open("rb") as fh:
        for number, line in enumerate(fh, start=1):
            if not line.endswith(b"\n") and line.startswith(b"{"):
                break  # the last line, being appended by another worker right now
            try:
                entry = json.loads(line)
            except ValueError:
                entry = None
            if not isinstance(entry, dict) or "op_code" not in entry:
                raise TuneError(
                    f"cannot open storage {redact(url)!r}: line {number} is not an Optuna"
                    " journal entry (not a journal file?); the file was not changed"
                )


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def default_study_name(controller: str, objective: Objective) -> str:
    """controller-metric-aggregate-scenarios[-uLIMIT][-mcN-seedS][-fast], e.g.
    ``abca-rms-mean-paper`` or ``abca-rms-cvar90-rig-table2+rig-step-mc16-seed1``."""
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
    if objective.monte_carlo:  # e.g. -mc16-seed1: how many draws per scenario, and their seed
        ident = objective.describe()
        counts, seeds = set(ident["samples"].values()), set(ident["sample_seed"].values())
        limit += f"-mc{counts.pop()}" if len(counts) == 1 else f"-mc{objective.n_loops}loops"
        limit += f"-seed{seeds.pop()}" if len(seeds) == 1 else ""
        if objective.max_fail_rate:
            limit += f"-fail{objective.max_fail_rate:g}"
    if objective.mode != "exact":
        limit += f"-{objective.mode}"
    return f"{controller}-{objective.metric}-{objective.aggregate}-{part}{limit}"


def _identity(
    space: SearchSpace, objective: Objective, early_abort: float | None = None
) -> dict[str, Any]:
    """What a study is made for; ``early_abort`` only when set (older studies stay valid)."""
    ident = {"search_space": space.describe(), "objective": objective.describe()}
    if early_abort is not None:
        ident["early_abort"] = early_abort
    return ident


def open_study(
    storage: optuna.storages.BaseStorage,
    name: str,
    space: SearchSpace,
    objective: Objective,
    url: str = "",
    early_abort: float | None = None,
) -> optuna.Study:
    """Load or create a minimising study, with one direction per objective metric; refuse one
    made for something else (another number of objectives, another ``early_abort`` factor or
    none), untouched.

    Workers starting together race to create the study and record its identity; the losers
    retry and load what the winner made.
    """
    wanted = _identity(space, objective, early_abort)
    where = f"study {name!r} in {redact(url) or 'the storage'}"
    return _retry_races(lambda: _open_study(storage, name, len(objective.metrics), wanted, where))


def _open_study(
    storage: optuna.storages.BaseStorage, name: str, n: int, wanted: dict[str, Any], where: str
) -> optuna.Study:
    """One attempt of :func:`open_study`: ``n`` objectives, the identity ``wanted``."""
    try:
        study = optuna.load_study(study_name=name, storage=storage)
    except KeyError:
        study = None
    except Exception as exc:
        raise TuneError(f"cannot read {where}: {_first_line(exc)}") from None
    if study is not None:
        if study.directions != [optuna.study.StudyDirection.MINIMIZE] * n:
            kind = "single-objective" if n == 1 else f"{n}-objective"
            raise TuneError(f"{where} is not a {kind} minimisation")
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
                storage=storage, study_name=name, directions=["minimize"] * n, load_if_exists=True
            )
        except Exception as exc:
            raise TuneError(f"cannot create {where}: {_first_line(exc)}") from None
    study.set_user_attr(_ATTR, {**wanted, "created_by": f"tunebench {__version__}"})
    # another worker may have recorded a different identity at the same moment: the last write
    # stands, and whoever lost finds out here
    _compare(where, optuna.load_study(study_name=name, storage=storage).user_attrs[_ATTR], wanted)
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
    if found.get("early_abort") != wanted.get("early_abort"):
        text = lambda f: "without --early-abort" if f is None else f"with --early-abort {f:g}"  # noqa: E731
        raise TuneError(
            f"{where} was tuned {text(found.get('early_abort'))}, not"
            f" {text(wanted.get('early_abort'))}; use another --study"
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
        + (
            f", Monte Carlo samples {desc['samples']} with seeds {desc.get('sample_seed')},"
            f" fail rate <= {desc.get('max_fail_rate')}"
            if "samples" in desc
            else ", nominal plant"
        )
    )


class Mirror:
    """The in-memory study the sampler works on, kept in step with the persistent one.

    The sampler is set once the worker knows its stream (after its first claim); finished
    stored trials are copied in, and trials told in memory are written into their claims.
    """

    def __init__(self, stored: optuna.Study) -> None:
        self.stored = stored
        self.memory = optuna.create_study(
            sampler=optuna.samplers.RandomSampler(), directions=stored.directions
        )
        self._mirrored: set[int] = set()  # numbers of stored trials present in memory
        self._numbers: dict[int, int] = {}  # memory trial number -> stored trial number

    def pull(self, finished: Sequence[FrozenTrial]) -> int:
        """Copy finished stored trials not yet in memory; returns how many are finished."""
        for trial in finished:
            if trial.number not in self._mirrored:
                self.memory.add_trial(trial)
                self._mirrored.add(trial.number)
                self._numbers[len(self.memory.get_trials(deepcopy=False)) - 1] = trial.number
        return len(finished)

    def push(
        self, worker: Worker, claims: Sequence[FrozenTrial], told: Sequence[FrozenTrial]
    ) -> int:
        """Write told memory trials into their claims; returns how many were stored."""
        with storage_errors(self.stored.study_name):
            done = worker.finish(claims, told)
        for claim, trial, ok in zip(claims, told, done, strict=True):
            # not ok: a claim retired while this worker was presumed dead; its result is
            # dropped (kept in memory for the sampler, never in the storage or the result)
            if ok:
                self._mirrored.add(claim.number)
                self._numbers[trial.number] = claim.number
        return sum(done)

    def is_stored(self, trial: FrozenTrial) -> bool:
        """Whether the memory trial is in the storage (pulled, or written into its claim)."""
        return trial.number in self._numbers

    def stored_number(self, trial: FrozenTrial) -> int:
        return self._numbers.get(trial.number, trial.number)


@contextlib.contextmanager
def storage_errors(study: str) -> Iterator[None]:
    try:
        yield
    except Exception as exc:  # a lost database connection, a locked file, ...
        raise TuneError(f"storage of study {study!r}: {_first_line(exc)}") from None
