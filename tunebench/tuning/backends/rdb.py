"""An RDB storage (SQLite, PostgreSQL): a batch's claims and finishes in one transaction each.

These paths use Optuna's RDB models and session helper, as its own ``create_new_trial`` does:
Optuna's public API commits every parameter and attribute on its own (about 50 statements and
a commit per ABCA trial), which made storage the largest cost of a batch. A batch's rows go in
with one bulk INSERT per table, and its claims are read and locked with one SELECT: a handful
of statements per batch instead of a few per trial. Importing this module imports SQLAlchemy
and Optuna's RDB models (a quarter of a second): :func:`tunebench.tuning.backends.backend_for`
imports it for an RDB storage only, which has loaded them already.
"""

from __future__ import annotations

import datetime
import json
from collections.abc import Sequence
from typing import Any

import optuna
import sqlalchemy
from optuna.distributions import distribution_to_json
from optuna.exceptions import UpdateFinishedTrialError
from optuna.storages._rdb import models
from optuna.storages._rdb.storage import _create_scoped_session
from optuna.trial import FrozenTrial, TrialState

from tunebench.tuning.backends.base import CLAIM_ATTRS, Backend

__all__ = ["RDBBackend"]


class RDBBackend(Backend):
    """Bulk claims and finishes on the RDB storage itself (the one under Optuna's cache)."""

    storage: optuna.storages.RDBStorage

    def create_claims(self, study_id: int, templates: Sequence[FrozenTrial]) -> None:
        """Create the claims in one transaction, under the study-row lock that numbers trials.

        The numbers are those of Optuna's ``create_new_trial``: the count of the study's trials
        with a lower id. The lock keeps other trials of the study out of the batch's range of
        ids, so a claim's number is the first claim's count plus the rank of its id.
        """
        with _create_scoped_session(self.storage.scoped_session) as session:
            models.StudyModel.find_or_raise_by_id(study_id, session, for_update=True)
            rows = [
                models.TrialModel(
                    study_id=study_id,
                    number=None,
                    state=TrialState.RUNNING,
                    datetime_start=template.datetime_start,
                    datetime_complete=None,
                )
                for template in templates
            ]
            session.add_all(rows)
            session.flush()  # the ids
            ranked = sorted(rows, key=lambda row: row.trial_id)
            first = ranked[0].count_past_trials(session)
            for rank, row in enumerate(ranked):
                row.number = first + rank
            _insert(
                session,
                models.TrialSystemAttributeModel,
                [
                    {"trial_id": row.trial_id, "key": key, "value_json": json.dumps(value)}
                    for row, template in zip(rows, templates, strict=True)
                    for key, value in template.system_attrs.items()
                ],
            )

    def finish(self, trial_ids: Sequence[int], told: Sequence[FrozenTrial]) -> list[bool]:
        """The whole batch in one transaction (one commit instead of one per trial); if a claim
        of it was retired, each trial is then written on its own."""
        try:
            _finish(self.storage, trial_ids, told)
            return [True] * len(trial_ids)
        except UpdateFinishedTrialError:
            return super().finish(trial_ids, told)

    def finish_one(self, trial_id: int, told: FrozenTrial) -> None:
        _finish(self.storage, [trial_id], [told])


def _insert(session: Any, model: Any, rows: list[dict[str, Any]]) -> None:
    """One bulk INSERT of ``rows`` into ``model``'s table (an executemany)."""
    if rows:
        session.execute(sqlalchemy.insert(model), rows)


def _finish(
    storage: optuna.storages.RDBStorage, trial_ids: Sequence[int], told: Sequence[FrozenTrial]
) -> None:
    """One transaction: the claims become the finished trials at once, or none does."""
    with _create_scoped_session(storage.scoped_session) as session:
        now = datetime.datetime.now()
        found = (
            session.query(models.TrialModel)
            .filter(models.TrialModel.trial_id.in_(list(trial_ids)))
            .with_for_update()  # row locks on PostgreSQL; SQLite locks the file at the first write
            .all()
        )
        by_id = {row.trial_id: row for row in found}
        for trial_id in trial_ids:
            if trial_id not in by_id:
                raise KeyError(f"No trial with trial_id {trial_id} exists.")
            storage.check_trial_is_updatable(trial_id, by_id[trial_id].state)  # retired meanwhile
        rows = _rows(trial_ids, told)
        for model, table in (
            (models.TrialParamModel, "params"),
            (models.TrialUserAttributeModel, "user"),
            (models.TrialSystemAttributeModel, "system"),
            (models.TrialIntermediateValueModel, "steps"),
            (models.TrialValueModel, "values"),
        ):
            _insert(session, model, rows[table])
        for trial_id, trial in zip(trial_ids, told, strict=True):
            row = by_id[trial_id]
            row.state = trial.state
            row.datetime_complete = now


def _rows(trial_ids: Sequence[int], told: Sequence[FrozenTrial]) -> dict[str, list[dict[str, Any]]]:
    """The rows of the told trials, per table: parameters, user and system attributes (the
    claim's own are already there), intermediate values, values (one per objective)."""
    rows: dict[str, list[dict[str, Any]]] = {
        "params": [], "user": [], "system": [], "steps": [], "values": []
    }  # fmt: skip
    for trial_id, trial in zip(trial_ids, told, strict=True):
        for name, value in trial.params.items():
            dist = trial.distributions[name]
            rows["params"].append({"trial_id": trial_id, "param_name": name,
                                   "param_value": dist.to_internal_repr(value),
                                   "distribution_json": distribution_to_json(dist)})  # fmt: skip
        rows["user"] += [
            {"trial_id": trial_id, "key": k, "value_json": json.dumps(v)}
            for k, v in trial.user_attrs.items()
        ]
        rows["system"] += [
            {"trial_id": trial_id, "key": k, "value_json": json.dumps(v)}
            for k, v in trial.system_attrs.items()
            if k not in CLAIM_ATTRS
        ]
        for step, value in trial.intermediate_values.items():  # an early abort's bound
            stored, kind = models.TrialIntermediateValueModel.intermediate_value_to_stored_repr(
                value
            )
            rows["steps"].append({"trial_id": trial_id, "step": step,
                                  "intermediate_value": stored,
                                  "intermediate_value_type": kind})  # fmt: skip
        for k, value in enumerate(trial.values or ()):
            stored, kind = models.TrialValueModel.value_to_stored_repr(value)
            rows["values"].append({"trial_id": trial_id, "objective": k, "value": stored,
                                   "value_type": kind})  # fmt: skip
    return rows
