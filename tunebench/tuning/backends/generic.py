"""Any storage through Optuna's public storage API, one call per parameter and attribute
(the in-memory storage, or a storage of a kind this package has no bulk path for)."""

from __future__ import annotations

from collections.abc import Sequence

from optuna.trial import FrozenTrial

from tunebench.tuning.backends.base import CLAIM_ATTRS, Backend

__all__ = ["GenericBackend"]


class GenericBackend(Backend):
    """Claims made and finished one trial at a time."""

    def create_claims(self, study_id: int, templates: Sequence[FrozenTrial]) -> None:
        for template in templates:
            self.storage.create_new_trial(study_id, template_trial=template)

    def finish_one(self, trial_id: int, told: FrozenTrial) -> None:
        """State last: a kill before it leaves a running claim."""
        storage = self.storage
        for name, value in told.params.items():
            dist = told.distributions[name]
            storage.set_trial_param(trial_id, name, dist.to_internal_repr(value), dist)
        for key, value in told.user_attrs.items():
            storage.set_trial_user_attr(trial_id, key, value)
        for key, value in told.system_attrs.items():
            if key not in CLAIM_ATTRS:
                storage.set_trial_system_attr(trial_id, key, value)
        for step, value in told.intermediate_values.items():  # an early-aborted trial's bound
            storage.set_trial_intermediate_value(trial_id, step, value)
        storage.set_trial_state_values(trial_id, told.state, told.values)
