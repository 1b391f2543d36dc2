"""The interface of a storage backend: the writes a worker makes in bulk.

A :class:`~tunebench.tuning.workers.Worker` reads, beats and retires claims through Optuna's
public storage API, whatever the storage. Two of its operations write a whole batch: creating
the batch's claims and finishing them with the told trials. Through the public API each
parameter and attribute is a statement and a commit of its own (about 50 per ABCA trial), so
each kind of storage does these two its own way behind one :class:`Backend`, picked once when
the worker is made (:func:`tunebench.tuning.backends.backend_for`); as Optuna's
``optuna/storages/_heartbeat.py`` keeps its heartbeat protocol (``BaseHeartbeat``) apart from
the storages that implement it.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence

import optuna
from optuna.exceptions import UpdateFinishedTrialError
from optuna.trial import FrozenTrial

__all__ = ["CLAIM", "CLAIM_ATTRS", "PAPER", "Backend"]

# A claim's own system attributes (see tunebench.tuning.workers), set when it is created; a
# finish leaves them as they are and writes the told trial's others.
CLAIM = "tunebench:claim"  # token of the worker that claimed the trial
PAPER = "tunebench:paper"  # the claim is for the paper's gains
CLAIM_ATTRS = (CLAIM, PAPER)


class Backend(abc.ABC):
    """The bulk writes of a worker on one storage.

    ``finish`` turns claims into finished trials; a claim retired meanwhile (RUNNING ->
    PRUNED by another worker) cannot be updated, and its trial is not written. By default a
    batch is finished one trial at a time with :meth:`finish_one`.
    """

    def __init__(self, storage: optuna.storages.BaseStorage) -> None:
        self.storage = storage

    @abc.abstractmethod
    def create_claims(self, study_id: int, templates: Sequence[FrozenTrial]) -> None:
        """Create one RUNNING trial per template (its start time and system attributes),
        numbered as Optuna's ``create_new_trial`` numbers them."""

    @abc.abstractmethod
    def finish_one(self, trial_id: int, told: FrozenTrial) -> None:
        """Write ``told`` (parameters, attributes, intermediate values, state and values) into
        the claim ``trial_id``; UpdateFinishedTrialError if the claim was retired."""

    def finish(self, trial_ids: Sequence[int], told: Sequence[FrozenTrial]) -> list[bool]:
        """Write each told trial into its claim; False where the claim was retired."""
        done = []
        for trial_id, trial in zip(trial_ids, told, strict=True):
            try:
                self.finish_one(trial_id, trial)
                done.append(True)
            except UpdateFinishedTrialError:
                done.append(False)
        return done
