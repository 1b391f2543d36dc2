"""Identification: the plant's parameters from records made on the machine, with their
uncertainty (docs/identification.md). ``records``: reading and checking a record CSV;
``estimate``: weighted nonlinear least squares on replayed trajectories."""

from tunebench.identification.estimate import Identification, identify, replay_scenario
from tunebench.identification.records import IdentifyError, Record, read_record

__all__ = [
    "Identification",
    "IdentifyError",
    "Record",
    "identify",
    "read_record",
    "replay_scenario",
]
