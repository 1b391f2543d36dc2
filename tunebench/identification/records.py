"""Records from the machine: a CSV of time, valve input, position and optionally the chamber
pressures, read and checked into a :class:`Record` in SI units.

The header names each column with its unit in brackets; names are matched without case, units
exactly as listed (other columns are ignored)::

    time [s], u [V], x [m], p1 [Pa], p2 [Pa]

==========  =========================================  ===========================
column      accepted names                              units (converted to)
==========  =========================================  ===========================
time        ``time``, ``t``                             s, ms (s)
input       ``u``, ``input``, ``valve_input``           V, mV (V)
position    ``x``, ``position``, ``x_p``                m, mm, um (m)
pressures   ``p1``, ``p2`` (both or neither)            Pa, kPa, MPa, bar (Pa)
==========  =========================================  ===========================

Every problem is one :class:`IdentifyError` line naming the file and the column (and the row:
the file's line number): a missing column or unit, an unknown unit, a cell that is not a finite
number, time not strictly increasing, fewer than :data:`MIN_SAMPLES` samples, and (given the
plant, :meth:`Record.check_stroke`) a position outside the cylinder or its end stops.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np

from tunebench.display import text as display_text
from tunebench.errors import TunebenchError
from tunebench.model.plant import PlantParams

__all__ = ["COLUMNS", "MIN_SAMPLES", "IdentifyError", "Record", "read_record"]

MIN_SAMPLES = 20  # fewer cannot determine a parameter against noise
# column -> (accepted names, {unit: factor to SI}); p1 and p2 share the pressure units
_PRESSURE = {"Pa": 1.0, "kPa": 1e3, "MPa": 1e6, "bar": 1e5}
COLUMNS: dict[str, tuple[tuple[str, ...], dict[str, float]]] = {
    "time": (("time", "t"), {"s": 1.0, "ms": 1e-3}),
    "u": (("u", "input", "valve_input"), {"V": 1.0, "mV": 1e-3}),
    "x": (("x", "position", "x_p"), {"m": 1.0, "mm": 1e-3, "um": 1e-6}),
    "p1": (("p1",), _PRESSURE),
    "p2": (("p2",), _PRESSURE),
}


class IdentifyError(TunebenchError):
    """A record or an identification request that cannot be used; one line naming the file
    and the column or key."""


@dataclasses.dataclass(frozen=True, eq=False)
class Record:
    """One experiment: times t (s, strictly increasing), the valve input u (V) applied from
    each sample to the next, the position x (m), and the chamber pressures p1, p2 (Pa) or None;
    ``file``: where it was read from (for messages)."""

    t: np.ndarray
    u: np.ndarray
    x: np.ndarray
    p1: np.ndarray | None = None
    p2: np.ndarray | None = None
    file: str = ""

    @property
    def has_pressures(self) -> bool:
        return self.p1 is not None

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def check_stroke(self, plant: PlantParams) -> None:
        """Every position strictly inside the cylinder (both chamber volumes > 0) and within
        the end stops of ``plant``; else an IdentifyError naming the file, column and row."""
        lo = max(-plant.volume_1 / plant.piston_area, plant.stop_min)
        hi = min(plant.volume_2 / plant.annulus_area, plant.stop_max)
        outside = np.flatnonzero((self.x <= lo) | (self.x >= hi))
        if outside.size:
            k = int(outside[0])
            raise IdentifyError(
                f"{display_text(self.file)}: column 'x', sample {k + 1}: position"
                f" {float(self.x[k])!r} m outside the stroke ({lo:g}, {hi:g}) m"
            )


def _header(where: str, header: list[str]) -> dict[str, tuple[int, float]]:
    """column -> (index in the row, factor to SI) from the header's ``name [unit]`` cells."""
    found: dict[str, tuple[int, float]] = {}
    for i, cell in enumerate(header):
        name, bracket, unit = cell.strip().partition("[")
        name = name.strip().lower()
        column = next((c for c, (names, _) in COLUMNS.items() if name in names), None)
        if column is None:
            continue
        if column in found:
            raise IdentifyError(f"{where}: column '{cell.strip()}': a second {column} column")
        units = COLUMNS[column][1]
        unit = unit.strip().rstrip("]").strip()
        if not bracket or not unit:
            raise IdentifyError(
                f"{where}: column '{cell.strip()}': no unit; write it in brackets,"
                f" e.g. '{name} [{next(iter(units))}]' (units: {', '.join(units)})"
            )
        if unit not in units:
            raise IdentifyError(
                f"{where}: column '{cell.strip()}': unknown unit [{unit}] (units:"
                f" {', '.join(units)})"
            )
        found[column] = (i, units[unit])
    for column in ("time", "u", "x"):
        if column not in found:
            names = " or ".join(f"'{n}'" for n in COLUMNS[column][0])
            raise IdentifyError(f"{where}: no {column} column (header names {names} with a unit)")
    if ("p1" in found) != ("p2" in found):
        missing = "p2" if "p1" in found else "p1"
        raise IdentifyError(f"{where}: column '{missing}' missing: give both pressures or neither")
    return found


def read_record(path: str | Path) -> Record:
    """The record in ``path`` (a CSV with a header, see the module docstring), in SI units."""
    where = display_text(str(path))
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            rows = list(csv.reader(handle))
    except FileNotFoundError:
        raise IdentifyError(f"{where}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise IdentifyError(f"{where}: cannot read: {exc}") from None
    skip = 0  # leading comment lines ('#'), e.g. a line naming the record's source
    while skip < len(rows) and rows[skip] and rows[skip][0].lstrip().startswith("#"):
        skip += 1
    rows = rows[skip:]
    if not rows:
        raise IdentifyError(
            f"{where}: empty file: it needs a header, e.g. 'time [s], u [V], x [m]'"
        )
    columns = _header(where, rows[0])
    values: dict[str, list[float]] = {c: [] for c in columns}
    names = {c: rows[0][i].strip() for c, (i, _) in columns.items()}
    for line, row in enumerate(rows[1:], start=2 + skip):
        if not any(cell.strip() for cell in row):
            continue  # a blank line
        for column, (index, factor) in columns.items():
            cell = row[index].strip() if index < len(row) else ""
            try:
                value = float(cell)
            except ValueError:
                raise IdentifyError(
                    f"{where}: column '{names[column]}', row {line}: not a number: {cell!r}"
                ) from None
            if not math.isfinite(value):
                raise IdentifyError(
                    f"{where}: column '{names[column]}', row {line}: must be finite, got {cell!r}"
                )
            values[column].append(value * factor)
    n = len(values["time"])
    if n < MIN_SAMPLES:
        raise IdentifyError(
            f"{where}: column '{names['time']}': {n} samples, too short a record"
            f" (at least {MIN_SAMPLES})"
        )
    t = np.array(values["time"])
    bad = np.flatnonzero(np.diff(t) <= 0.0)
    if bad.size:
        k = int(bad[0]) + 1
        raise IdentifyError(
            f"{where}: column '{names['time']}' must be strictly increasing: {float(t[k])!r} after"
            f" {float(t[k - 1])!r} (sample {k + 1})"
        )
    pressures = [np.array(values[c]) if c in values else None for c in ("p1", "p2")]
    return Record(t, np.array(values["u"]), np.array(values["x"]), *pressures, file=str(path))
