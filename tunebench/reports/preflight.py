"""What the bench, simulate and report commands check before they simulate, and show meanwhile.

A command refuses up front, before a closed loop runs or a file is written, what could not
finish: a trace too large (:func:`trace_size`, :func:`check_trace_size`) and an output folder
it cannot write (:func:`check_out_dir`); both raise :class:`BenchError`. Once the checks pass,
:func:`progress_steps` (:mod:`tunebench.phases`) shows a progress bar on stderr while it
runs. A module of its own because the three commands share these and none of them owns
them (:mod:`tunebench.reports.bench`, :mod:`tunebench.reports.simulate` and
:mod:`tunebench.reports.reproduction` import it).

Traces cost memory (and, for ``simulate``, disk): their size is estimated before simulating
(:func:`trace_size`); above ``max_trace_mb`` the run is refused, above :data:`WARN_TRACE_MB` a
:class:`TraceSizeWarning` says how big.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import warnings
from collections.abc import Sequence
from pathlib import Path

from tunebench.defaults import DEFAULT_MAX_TRACE_MB, DEFAULT_OUT, TRACE_EVERY, WARN_TRACE_MB
from tunebench.errors import TunebenchError, TunebenchWarning
from tunebench.model.scenario import Scenario
from tunebench.phases import progress_steps  # shared with check and tune; re-exported
from tunebench.sim.batch import TRACE_COLUMNS

__all__ = [
    "DEFAULT_MAX_TRACE_MB",
    "DEFAULT_OUT",
    "TRACE_EVERY",
    "WARN_TRACE_MB",
    "BenchError",
    "TraceSize",
    "TraceSizeWarning",
    "check_out_dir",
    "check_trace_size",
    "progress_steps",
    "trace_size",
]

# Trace sizes. A trace value is a float64 in memory; in the CSV, the shortest repr of a float
# and its comma take 14-19 bytes in the shipped scenarios' traces (ABCA 18.6, PID 14.5), so 20
# errs high. The defaults (DEFAULT_OUT, TRACE_EVERY, DEFAULT_MAX_TRACE_MB, WARN_TRACE_MB) live in
# tunebench.defaults, which the command line's help reads without importing this module.
CSV_BYTES_PER_VALUE = 20


class BenchError(TunebenchError):
    """A bench request that cannot run: conflicting names, an unusable output folder."""


class TraceSizeWarning(TunebenchWarning):
    """A trace big enough to notice (above :data:`WARN_TRACE_MB`)."""


def check_out_dir(out: Path) -> None:
    """Fail now, before simulating, if ``out`` cannot take our files."""
    if out.exists() and not out.is_dir():
        raise BenchError(f"cannot write to output folder {out}: it is a file")
    above = out.parent
    while not above.exists() and above.parent != above:
        above = above.parent
    if not above.is_dir():  # mkdir would say "File exists"
        raise BenchError(f"cannot write to output folder {out}: {above} is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=out, prefix=".tunebench-probe.")
        os.close(fd)
        Path(probe).unlink()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise BenchError(f"cannot write to output folder {out}: {reason}") from None


@dataclasses.dataclass(frozen=True)
class TraceSize:
    """The estimated size of a batch's trace, before it is simulated."""

    members: int
    rows: int  # per member: the longest scenario's, as the simulator allocates
    memory_mb: float  # the trace array (and ``copies`` of it), 1 MB = 1e6 bytes
    csv_mb: float  # the trace CSV, 0 when none is written

    @property
    def largest_mb(self) -> float:
        return max(self.memory_mb, self.csv_mb)

    def describe(self) -> str:
        where = f"{_mb(self.csv_mb)} MB of CSV and " if self.csv_mb else ""
        shape = f"{self.members} x " if self.members > 1 else ""
        return (
            f"{where}{_mb(self.memory_mb)} MB of memory"
            f" ({shape}{self.rows:,} rows x {len(TRACE_COLUMNS)} values)"
        )


def _mb(value: float) -> str:
    return f"{value:,.0f}" if value >= 10.0 else f"{value:.2g}"


def trace_size(
    scenarios: Sequence[Scenario], per_scenario: int, every: int, *, csv: bool, copies: int = 1
) -> TraceSize:
    """The trace of ``per_scenario`` members on each scenario, every ``every`` steps.

    ``copies``: how many times the rows are held at once (the array, and a DataFrame of it).
    """
    rows = max(-(-sc.n_steps // every) for sc in scenarios)
    members = per_scenario * len(scenarios)
    values = rows * len(TRACE_COLUMNS)
    return TraceSize(
        members=members,
        rows=rows,
        memory_mb=copies * members * values * 8 / 1e6,
        csv_mb=(members * values * CSV_BYTES_PER_VALUE / 1e6) if csv else 0.0,
    )


def check_trace_size(size: TraceSize, max_trace_mb: float, remedy: str) -> None:
    """Refuse a trace above ``max_trace_mb``; warn above :data:`WARN_TRACE_MB`."""
    if size.largest_mb > max_trace_mb:
        raise BenchError(
            f"the trace would take about {size.describe()}, above --max-trace-mb"
            f" {max_trace_mb:g}; {remedy}, or raise --max-trace-mb"
        )
    if size.largest_mb > WARN_TRACE_MB:
        warnings.warn(f"the trace will take about {size.describe()}", TraceSizeWarning, 2)
