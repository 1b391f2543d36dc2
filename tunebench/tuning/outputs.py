"""Where ``tune`` puts its best gains: never over a better file for the same objective.

    place_gains(out, "pid", gains, provenance) -> Placed

``out`` is written (atomically) when it does not exist, when it records a worse or equal
objective value for the same objective, or with ``force``. Otherwise the existing file is kept
and this run's best goes beside it as ``<stem>.candidate.toml``: a quick ``tune --trials 8``
cannot replace the committed, CI-gated gains with worse ones. A file tuned for another
objective (metric, aggregate, scenarios, input limit) is not comparable, so it too is replaced
only with ``force``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from tunebench.controllers.gains import read_gains_file, write_gains_file
from tunebench.errors import TunebenchError, TuneError
from tunebench.model.plant import PlantParams
from tunebench.outdir import OutputError, check_file_writable

__all__ = ["Placed", "candidate_path", "check_writable", "place_gains"]

# Keys of a gains file's provenance that say what was optimised; older files lack
# ``objective_id`` and are compared on these.
_OBJECTIVE_KEYS = ("metric", "aggregate", "u_limit", "scenarios")


@dataclasses.dataclass(frozen=True)
class Placed:
    """``path``: the file written; ``kept``: the file left in place, if any, and ``why``."""

    path: Path
    kept: Path | None = None
    why: str = ""


def candidate_path(out: Path) -> Path:
    return out.with_name(f"{out.stem}.candidate.toml")


def check_writable(out: Path, option: str = "--out") -> None:
    """Refuse an ``out`` that cannot be written, before any trial is run
    (:func:`tunebench.outdir.check_file_writable`; nothing is created)."""
    try:
        check_file_writable(out, option)
    except OutputError as exc:
        raise TuneError(str(exc)) from None


def _same_objective(old: Mapping[str, Any], new: Mapping[str, Any]) -> bool:
    if "objective_id" in old:
        return old["objective_id"] == new["objective_id"]
    return all(old.get(k) == new.get(k) for k in _OBJECTIVE_KEYS)


def place_gains(
    out: str | Path,
    controller: str,
    gains: Mapping[str, Any],
    provenance: Mapping[str, Any],
    force: bool = False,
    models: Sequence[PlantParams] = (PlantParams(),),
) -> Placed:
    """Write the gains to ``out``, or beside it when ``out`` holds better ones (see above);
    ``models``: the controllers' models of the scenarios they were tuned on (validated on
    each, :func:`~tunebench.controllers.gains.write_gains_file`)."""
    out = Path(out)
    why = ""
    if out.exists() and not force:
        try:
            old = read_gains_file(out, controller).provenance
        except TunebenchError as exc:
            old, why = None, f"it is not a gains file of {controller} ({exc})"
        if old is not None:
            value = old.get("objective")
            if not _same_objective(old, provenance):
                why = "it was tuned for another objective"
            elif isinstance(value, (int, float)) and value < provenance["objective"]:
                why = f"it records a better objective ({value:.4g} < {provenance['objective']:.4g})"
            elif not isinstance(value, (int, float)) or math.isnan(value):
                why = "it records no objective value"
    if why:
        target = candidate_path(out)
        write_gains_file(target, controller, gains, provenance, models)
        return Placed(target, kept=out, why=why)
    write_gains_file(out, controller, gains, provenance, models)
    return Placed(out)
