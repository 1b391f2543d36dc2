"""Several workers on one study: claims against the budget, leases, and the runs' records.

A worker (one ``tunebench tune`` process) never evaluates a trial it has not claimed. A claim
is a RUNNING trial in the study, created in one storage transaction with the claiming worker's
token in its system attribute ``tunebench:claim`` and no parameters; the worker finishes the
same trial in place with the parameters, values and attributes once the batch is simulated.
So a single worker's trials keep the numbers they had before claims existed, and a study's
finished trials are the only ones with parameters.

**Exact budgets.** Optuna numbers a study's trials under a lock on the study row (RDB) or in
log order (journal), so trial numbers are a total order, and a trial is visible to every
reader once a higher-numbered trial is. A worker claims ``k`` trials, reads the study back
and keeps claim ``c`` only if

    finished trials + RUNNING claims numbered below c (its own kept ones included) < budget

and releases the rest (state PRUNED, no parameters). Finished trials are COMPLETE, FAIL, and
PRUNED with parameters and the user attribute ``aborted`` (``tune --early-abort``). A finished
trial was a kept claim; each
kept claim counted every kept claim below it (running or finished by then), so no more than
``budget`` claims are ever kept. Racing workers can only under-claim, never over-claim; they
claim again while the study holds fewer finished trials than the budget.

**A killed worker.** Each worker records itself in the study's system attribute
``tunebench:worker:<token>`` (host, pid, process start time, lease) and bumps a heartbeat
counter there at every step of its loop. A claim is dead when its worker is known gone:
the same host with no such process (seen at once), or a heartbeat that has not changed for the
worker's lease (``--lease``, default 60 s), measured on the observer's own monotonic clock,
so clocks of different machines need not agree. Any worker retires a dead claim (RUNNING ->
PRUNED); that transition is exclusive in every storage, so a worker presumed dead that finishes
late finds its claim retired and drops that result instead of overshooting. Optuna's own
heartbeat covers ``study.optimize`` only, not ask-and-tell, and RDB storages only.

**The paper's gains.** A claim may carry ``tunebench:paper``: the worker will evaluate the
paper's gains there. It asks for it when the study has no finished paper trial and no running
paper claim; of racing paper claims the lowest-numbered one keeps it, so the paper's gains are
evaluated once per study.

**Bulk writes.** Making a batch's claims and finishing them are the two writes of a whole batch;
each kind of storage does them its own way (:mod:`tunebench.tuning.backends`: an RDB in one
transaction, a journal in one append), picked once when the worker is made.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import os
import socket
import time
import uuid
from collections.abc import Mapping, Sequence
from typing import Any

import optuna
from optuna.exceptions import UpdateFinishedTrialError
from optuna.trial import FrozenTrial, TrialState

from tunebench.defaults import DEFAULT_LEASE

# trial system attributes of a claim: the claiming worker's token, and whether it is for the
# paper's gains (defined with the backends, which leave them as they are when finishing)
from tunebench.tuning.backends import CLAIM, PAPER, backend_for

__all__ = [
    "ABORTED",
    "CLAIM",
    "DEFAULT_LEASE",
    "PAPER",
    "RUN_PREFIX",
    "WORKER_PREFIX",
    "StudyView",
    "Worker",
    "is_finished",
    "read_view",
    "run_records",
]

WORKER_PREFIX = "tunebench:worker:"  # study system attribute per worker: record and heartbeat
RUN_PREFIX = "run:"  # study user attribute per run: sampler, seed, trials (the history)
FINISHED = (TrialState.COMPLETE, TrialState.FAIL)
ABORTED = "aborted"  # trial user attribute: stopped by tune --early-abort (state PRUNED)


def is_finished(trial: FrozenTrial) -> bool:
    """COMPLETE, FAIL, or PRUNED by an early abort (it has parameters and counts in the budget;
    a claim given back or retired is PRUNED with neither)."""
    return trial.state in FINISHED or (
        trial.state == TrialState.PRUNED and trial.user_attrs.get(ABORTED) is True
    )


@dataclasses.dataclass(frozen=True)
class StudyView:
    """One read of a study: its trials and its workers' records."""

    trials: list[FrozenTrial]
    workers: dict[str, dict[str, Any]]  # token -> record

    @property
    def finished(self) -> list[FrozenTrial]:
        return [t for t in self.trials if is_finished(t)]

    @property
    def claims(self) -> list[FrozenTrial]:
        return [t for t in self.trials if t.state == TrialState.RUNNING and CLAIM in t.system_attrs]

    def has_paper(self) -> bool:
        """A finished paper trial or a running paper claim."""
        return any(t.user_attrs.get("paper") for t in self.finished) or any(
            t.system_attrs.get(PAPER) for t in self.claims
        )


def read_view(storage: optuna.storages.BaseStorage, study_id: int) -> StudyView:
    trials = storage.get_all_trials(study_id, deepcopy=False)
    attrs = storage.get_study_system_attrs(study_id)
    workers = {
        k.removeprefix(WORKER_PREFIX): v
        for k, v in attrs.items()
        if k.startswith(WORKER_PREFIX) and isinstance(v, dict)
    }
    return StudyView(trials, workers)


def run_records(attrs: Mapping[str, Any]) -> dict[str, Any]:
    """The runs' records among a study's user attributes (``run:<key>``), by key, oldest
    first (a key starts with the run's start time)."""
    return {k.removeprefix(RUN_PREFIX): attrs[k] for k in sorted(attrs) if k.startswith(RUN_PREFIX)}


def _process_start(pid: int) -> str | None:
    """The kernel's start time of process ``pid`` (Linux), to tell a reused pid apart."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            fields = fh.read().rsplit(b")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return None if fields[0] == b"Z" else fields[19].decode()  # a zombie is gone


def _process_gone(pid: int, start: str | None) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        pass  # exists, another user's
    now = _process_start(pid)
    if os.path.exists("/proc/self/stat"):
        return now is None or (start is not None and now != start)
    return False


class Worker:
    """This process as a worker of one study: its record, heartbeat, claims and finishes.

    ``budget`` is the study's total of finished trials (``--trials``); ``lease`` (s) is how
    long other hosts wait for this worker's heartbeat before they retire its claims.
    """

    def __init__(
        self,
        storage: optuna.storages.BaseStorage,
        study_id: int,
        budget: int,
        lease: float = DEFAULT_LEASE,
    ) -> None:
        self.storage = storage
        self.backend = backend_for(storage)  # how this storage takes a batch's writes
        self.study_id = study_id
        self.budget = budget
        self.lease = lease
        self.token = uuid.uuid4().hex[:12]
        self.host = socket.gethostname()
        self.pid = os.getpid()
        self._beat = 0
        self._seen: dict[str, tuple[Any, float]] = {}  # token -> (last heartbeat, when seen)
        self.beat()

    # --- record and heartbeat ---

    def beat(self) -> None:
        """Write this worker's record with a new heartbeat value."""
        self._beat += 1
        record = {
            "host": self.host,
            "pid": self.pid,
            "start": _process_start(self.pid),
            "lease": self.lease,
            "beat": self._beat,
            "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        }
        self.storage.set_study_system_attr(self.study_id, WORKER_PREFIX + self.token, record)

    def record_run(self, key: str, run: dict[str, Any]) -> None:
        """The run's entry in the study's history (a user attribute of its own: no races)."""
        self.storage.set_study_user_attr(self.study_id, RUN_PREFIX + key, run)

    # --- liveness ---

    def is_dead(self, token: str, view: StudyView) -> bool:
        """Whether the worker ``token`` is known gone (see the module docstring)."""
        if token == self.token:
            return False
        record = view.workers.get(token)
        if record is None:  # claims are made after the record; treat as silent from now on
            record = {}
        if record.get("host") == self.host and isinstance(record.get("pid"), int):
            if _process_gone(record["pid"], record.get("start")):
                return True
        beat = record.get("beat")
        now = time.monotonic()
        last = self._seen.get(token)
        if last is None or last[0] != beat:
            self._seen[token] = (beat, now)
            return False
        lease = record.get("lease", DEFAULT_LEASE)
        lease = lease if isinstance(lease, (int, float)) else DEFAULT_LEASE
        return now - last[1] > lease

    def retire_dead(self, view: StudyView) -> int:
        """Retire the claims of dead workers (RUNNING -> PRUNED); returns how many."""
        retired = 0
        for trial in view.claims:
            if self.is_dead(trial.system_attrs[CLAIM], view):
                with contextlib.suppress(UpdateFinishedTrialError):
                    self.storage.set_trial_state_values(trial._trial_id, TrialState.PRUNED)
                    retired += 1
        return retired

    # --- claims ---

    def claim(self, most: int, view: StudyView) -> tuple[list[FrozenTrial], bool, StudyView]:
        """Claim up to ``most`` trials against the budget.

        Returns the kept claims (ascending numbers), whether the first is for the paper's
        gains, and the view read after claiming. No claim is kept when the budget is spent or
        claimed by others; the caller waits while other claims are running.
        """
        free = self.budget - len(view.finished) - len(view.claims)
        k = min(most, free)
        if k <= 0:
            return [], False, view
        want_paper = not view.has_paper()
        now = datetime.datetime.now()
        templates = [
            FrozenTrial(
                number=-1,
                state=TrialState.RUNNING,
                value=None,
                datetime_start=now,
                datetime_complete=None,
                params={},
                distributions={},
                user_attrs={},
                system_attrs={CLAIM: self.token, PAPER: want_paper and i == 0},
                intermediate_values={},
                trial_id=-1,
            )
            for i in range(k)
        ]
        self.backend.create_claims(self.study_id, templates)
        after = read_view(self.storage, self.study_id)
        n_finished = len(after.finished)
        mine = [t for t in after.claims if t.system_attrs[CLAIM] == self.token]
        others = sorted(t.number for t in after.claims if t.system_attrs[CLAIM] != self.token)
        kept: list[FrozenTrial] = []
        for trial in mine:  # get_all_trials is in number order
            below = sum(1 for n in others if n < trial.number) + len(kept)
            if n_finished + below < self.budget:
                kept.append(trial)
            else:
                with contextlib.suppress(UpdateFinishedTrialError):
                    self.storage.set_trial_state_values(trial._trial_id, TrialState.PRUNED)
        paper = False
        if kept and kept[0].system_attrs.get(PAPER):
            first = kept[0].number
            paper = not any(t.user_attrs.get("paper") for t in after.finished) and not any(
                t.system_attrs.get(PAPER) and t.number < first for t in after.claims
            )
            if not paper:
                self.storage.set_trial_system_attr(kept[0]._trial_id, PAPER, False)
        return kept, paper, after

    def finish(self, claims: Sequence[FrozenTrial], told: Sequence[FrozenTrial]) -> list[bool]:
        """Write each told trial into its claim; False where the claim was retired meanwhile
        (on an RDB storage the whole batch is one transaction, see the backends)."""
        return self.backend.finish([c._trial_id for c in claims], told)

    def release_all(self) -> None:
        """Give back every claim this worker still holds (Ctrl-C): RUNNING -> PRUNED.

        Read from the storage, not from the loop's list: the interrupt may come while the
        claims are being made.
        """
        for trial in read_view(self.storage, self.study_id).claims:
            if trial.system_attrs[CLAIM] == self.token:
                with contextlib.suppress(UpdateFinishedTrialError):
                    self.storage.set_trial_state_values(trial._trial_id, TrialState.PRUNED)
