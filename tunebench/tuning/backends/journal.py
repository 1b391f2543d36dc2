"""A journal file (``journal:PATH``): a batch's finish appended in one write.

Claims are made as on any storage (:class:`~tunebench.tuning.backends.generic.GenericBackend`).
Finishing writes every operation of the batch as Optuna's journal would log them one by one,
but in one append (one line each, in one ``write``), so a killed worker leaves a claim either
untouched or finished; replaying the log then says which claims became our trials (a retired
claim rejects our operations on replay). This uses the journal's log format and replay, which
are Optuna's internals (``optuna.storages.journal._storage``).
"""

from __future__ import annotations

import datetime
from collections.abc import Sequence
from typing import Any

import optuna
from optuna.distributions import distribution_to_json
from optuna.exceptions import UpdateFinishedTrialError
from optuna.storages.journal._storage import JournalOperation as Op
from optuna.trial import FrozenTrial

from tunebench.tuning.backends.base import CLAIM_ATTRS
from tunebench.tuning.backends.generic import GenericBackend

__all__ = ["JournalBackend"]


class JournalBackend(GenericBackend):
    """Claims one at a time, finishes in one append to the journal."""

    storage: optuna.storages.JournalStorage

    def finish(self, trial_ids: Sequence[int], told: Sequence[FrozenTrial]) -> list[bool]:
        storage = self.storage
        complete = datetime.datetime.now(datetime.UTC).isoformat(timespec="microseconds")
        with storage._thread_lock:
            worker_id = storage._replay_result.worker_id
            logs: list[dict[str, Any]] = []
            for trial_id, trial in zip(trial_ids, told, strict=True):
                logs += _operations(trial_id, trial, complete)
            storage._backend.append_logs([{**log, "worker_id": worker_id} for log in logs])
            for _ in range(len(logs) + 1):  # each rejected operation of ours raises once
                try:
                    storage._sync_with_backend()
                    break
                except UpdateFinishedTrialError:
                    continue
        return [
            storage.get_trial(trial_id).state == trial.state
            and bool(storage.get_trial(trial_id).params)
            for trial_id, trial in zip(trial_ids, told, strict=True)
        ]


def _operations(trial_id: int, trial: FrozenTrial, complete: str) -> list[dict[str, Any]]:
    """The journal's operations that finish claim ``trial_id`` as ``trial``, state last."""
    logs: list[dict[str, Any]] = []
    for name, value in trial.params.items():
        dist = trial.distributions[name]
        logs.append({"op_code": Op.SET_TRIAL_PARAM, "trial_id": trial_id,
                     "param_name": name, "param_value_internal": dist.to_internal_repr(value),
                     "distribution": distribution_to_json(dist)})  # fmt: skip
    for key, value in trial.user_attrs.items():
        logs.append({"op_code": Op.SET_TRIAL_USER_ATTR, "trial_id": trial_id,
                     "user_attr": {key: value}})  # fmt: skip
    for key, value in trial.system_attrs.items():
        if key not in CLAIM_ATTRS:
            logs.append({"op_code": Op.SET_TRIAL_SYSTEM_ATTR, "trial_id": trial_id,
                         "system_attr": {key: value}})  # fmt: skip
    for step, value in trial.intermediate_values.items():
        logs.append({"op_code": Op.SET_TRIAL_INTERMEDIATE_VALUE, "trial_id": trial_id,
                     "step": step, "intermediate_value": value})  # fmt: skip
    logs.append({"op_code": Op.SET_TRIAL_STATE_VALUES, "trial_id": trial_id,
                 "state": trial.state, "values": trial.values,
                 "datetime_complete": complete})  # fmt: skip
    return logs
