"""The bench: scenarios x controllers x gain sets, one batch, Table 2-style tables and files.

A bench row set is a controller with a gain set: the paper's gains (label ``paper``), a gains
file given with ``--gains`` (label = the file's stem), or a tuned file found in
``results/gains/``. Every row set runs on every scenario, all in one compiled batch.

Outputs, written into a fresh folder that replaces ``--out`` whole at the end (see
:mod:`tunebench.outdir`: after a ``kill -9`` the folder holds one complete run, and figures of
earlier runs are gone; files the bench does not own, like ``simulate``'s, are kept):

- ``table.csv``: long format, one row per scenario x controller x gains, columns
  :data:`ROW_KEYS` (the same keys as ``--format json``); metrics of a diverged run are ``inf``;
- ``table.md``: one table per scenario in the paper's Table 2 layout, and who wins;
- ``summary.json``: tunebench version, date, integrator, each scenario file's text and SHA-256,
  each gain set with its source and provenance, the resolved gains of every run, the rows;
- figures like the paper's Figs. 3-5 (see :mod:`tunebench.reports.plots`), one file stem per
  scenario (:func:`tunebench.reports.plots.file_stem`).

With Monte Carlo samples (``--samples``, a scenario's ``[uncertainty]``) every row set runs on
every sample of every scenario, and a row is one scenario x controller x gains summarised over
its samples (:mod:`tunebench.reports.robust`: for each metric m the median ``m``, ``m_p95``,
``m_worst``, then ``samples``, ``diverged_rate``, ``lost_rate``); ``samples.csv`` keeps every
sample's metrics, ``box-*.png`` shows the rms distribution per scenario and ``worst-*.png`` the
error of each row set's worst sample (re-simulated with its trace).

Traces cost memory (and, for ``simulate``, disk): their size is estimated before simulating
(:func:`trace_size`); above ``max_trace_mb`` the run is refused, above :data:`WARN_TRACE_MB` a
:class:`TraceSizeWarning` says how big.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as dt
import functools
import hashlib
import io
import json
import math
import os
import sys
import tempfile
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from rich import box
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    SpinnerColumn,
    TextColumn,
    TimeElapsedColumn,
)
from rich.table import Table

from tunebench.controllers import PAPER_CONTROLLERS, get_controller
from tunebench.controllers.gains import GainSet, GainsFileError, read_gains_file
from tunebench.display import output_console, text
from tunebench.errors import TunebenchError, TunebenchWarning
from tunebench.model.scenario import (
    PAPER_SCENARIOS,
    Scenario,
    ScenarioError,
    available_scenarios,
    load_scenario,
    shadowed_scenarios,
)
from tunebench.outdir import check_replaceable, owned_by, replaced_folder, write_together
from tunebench.reports.robust import (
    DEFAULT_LOST_FRACTION,
    SUMMARY_KEYS,
    SUMMARY_NOTE,
    markdown_summary,
    rich_summary_tables,
    summarise,
    worst_samples,
)
from tunebench.sim.batch import TRACE_COLUMNS, Member, Result, simulate_batch
from tunebench.sim.metrics import METRICS
from tunebench.version import __version__

__all__ = [
    "DEFAULT_OUT",
    "FORMATS",
    "ROW_KEYS",
    "TABLE_LAYOUT",
    "TUNED_GAINS_DIR",
    "Bench",
    "BenchError",
    "MonteCarloBench",
    "TraceSize",
    "TraceSizeWarning",
    "bench",
    "bench_figures",
    "check_out_dir",
    "list_scenarios",
    "load_scenarios",
    "markdown_tables",
    "records",
    "run",
    "run_bench",
    "scenario_overview",
    "select_gain_sets",
    "simulate_one",
    "summary",
    "table_csv",
    "trace_size",
    "winners",
    "write_outputs",
]

DEFAULT_OUT = Path("results/bench")
TUNED_GAINS_DIR = Path("results/gains")  # relative to the working directory
FORMATS = ("table", "csv", "markdown", "json")
TRACE_EVERY = 10  # trace every 10 steps: 2 ms at the paper's dt, enough for the figures
# Trace sizes. A trace value is a float64 in memory; in the CSV, the shortest repr of a float
# and its comma take 14-19 bytes in the shipped scenarios' traces (ABCA 18.6, PID 14.5), so 20
# errs high. Refused above DEFAULT_MAX_TRACE_MB (memory or CSV, whichever is larger): 1 GB is
# more than any figure or analysis of ours needs, and well inside a CI runner's 7 GB of memory.
CSV_BYTES_PER_VALUE = 20
DEFAULT_MAX_TRACE_MB = 1000.0
WARN_TRACE_MB = 250.0
# The bench's files in its folder (dropped when a new run replaces it; others are kept).
BENCH_FILES = (
    "table.csv", "table.md", "summary.json", "tracking.png", "error-*.png", "zoom-*.png",
    "samples.csv", "box-*.png", "worst-*.png",
)  # fmt: skip

# One bench row: identification, the metrics, the diverged flag (also the JSON keys).
ROW_KEYS: tuple[str, ...] = (
    "scenario",
    "controller",
    "gains",
    *METRICS,
    "diverged",
    "diverged_t",
    "diverged_reason",
)
# Table 2's layout (Max .. Peak to peak), then what the paper leaves out. Our "Rms" is the
# root mean square; the paper's "Rms" column holds the standard deviation, our "Std".
TABLE_LAYOUT: tuple[tuple[str, str], ...] = (
    ("Max", "max"),
    ("Min", "min"),
    ("Mean", "mean"),
    ("Rms", "rms"),
    ("Peak to peak", "peak_to_peak"),
    ("Std", "std"),
    ("Max abs", "max_abs"),
    ("Max abs u (V)", "u_max_abs"),
    ("Max abs u demand (V)", "u_demand_max_abs"),
    ("Sat", "sat_fraction"),
    ("u TV (V/s)", "u_tv"),
    ("Diverged", "diverged"),
)
_UNITS_NOTE = (
    "Error e = x_p - x_d in m, valve input u in V. Rms is sqrt(mean(e^2)); the paper's Table 2"
    ' column "Rms" holds the standard deviation, so compare it with Std. u demand: what the'
    " controller asked for, before the command limit; Sat: fraction of steps at that limit;"
    " u TV: total variation of the applied input per second (chattering)."
)


class BenchError(TunebenchError):
    """A bench request that cannot run: conflicting names, an unusable output folder."""


class TraceSizeWarning(TunebenchWarning):
    """A trace big enough to notice (above :data:`WARN_TRACE_MB`)."""


@dataclasses.dataclass
class Bench:
    """A finished bench: what ran (scenarios x gain sets, scenario-major) and what came out."""

    scenarios: list[Scenario]
    gain_sets: list[GainSet]
    result: Result
    created: str  # ISO 8601, UTC

    @property
    def table(self) -> pd.DataFrame:
        """The long table, columns :data:`ROW_KEYS`, row i = batch member i."""
        return self.result.metrics[list(ROW_KEYS)]

    def member_index(self, scenario: str, gain_set: GainSet) -> int:
        s = [sc.name for sc in self.scenarios].index(scenario)
        return s * len(self.gain_sets) + self.gain_sets.index(gain_set)

    def rows(self, scenario: str) -> list[tuple[str, pd.DataFrame]]:
        """(label, trace) of every row set on ``scenario``, as :mod:`tunebench.reports.plots`
        takes."""
        return [
            (
                f"{gs.controller} ({gs.label})",
                self.result.trace_frame(self.member_index(scenario, gs)),
            )
            for gs in self.gain_sets
        ]


@dataclasses.dataclass
class MonteCarloBench:
    """A finished Monte Carlo bench: every row set on every sample of every scenario."""

    scenarios: list[Scenario]
    gain_sets: list[GainSet]
    result: Result  # every sample's loop, no trace; row i = member i
    worst: Result | None  # the worst sample of each scenario x row set, traced (figures)
    lost_fraction: float
    sample_seed: int | None  # None: each scenario's own
    created: str

    @property
    def samples(self) -> pd.DataFrame:
        """One row per loop: :data:`ROW_KEYS` and ``sample``."""
        return self.result.metrics[[*ROW_KEYS[:3], "sample", *ROW_KEYS[3:]]]

    @functools.cached_property
    def table(self) -> pd.DataFrame:
        """One row per scenario x controller x gains, columns :data:`SUMMARY_KEYS`."""
        amplitudes = {sc.name: sc.reference.amplitude for sc in self.scenarios}
        return summarise(self.result.metrics, amplitudes, self.lost_fraction)

    def worst_rows(self, scenario: str) -> list[tuple[str, pd.DataFrame]]:
        """(label, trace) of every row set's worst sample on ``scenario``."""
        assert self.worst is not None
        rows = []
        for i, m in enumerate(self.worst.members):
            if m.scenario.name == scenario:
                rms = self.worst.metrics.at[i, "rms"]
                label = f"{m.controller.name} ({m.label}): worst sample {m.scenario.sample}"
                rows.append((f"{label}, rms {rms:.3g} m", self.worst.trace_frame(i)))
        return rows

    def rms_boxes(self, scenario: str) -> list[tuple[str, np.ndarray]]:
        frame = self.result.metrics
        on = frame[frame["scenario"] == scenario]
        return [
            (f"{gs.controller} ({gs.label})",
             on[(on["controller"] == gs.controller) & (on["gains"] == gs.label)]["rms"].to_numpy())
            for gs in self.gain_sets
        ]  # fmt: skip


# --- what to run -------------------------------------------------------------------------


def load_scenarios(specs: Sequence[str | Path] | None) -> list[Scenario]:
    """Scenarios by name or path; the five paper scenarios when none are given."""
    scenarios = [load_scenario(s) for s in (specs or PAPER_SCENARIOS)]
    seen: dict[str, Scenario] = {}
    unique = []
    for sc in scenarios:
        if sc.name in seen:
            first = seen[sc.name]
            if Path(first.source).resolve() == Path(sc.source).resolve():
                continue
            raise BenchError(
                f"two scenarios are named {sc.name!r} ({first.source}, {sc.source}); rename one"
            )
        seen[sc.name] = sc
        unique.append(sc)
    return unique


def tuned_gains_files(folder: Path | None = TUNED_GAINS_DIR) -> list[Path]:
    """The tuned gains files ``tune`` leaves in ``folder`` (none when it does not exist); not
    the ``<stem>.candidate.toml`` it leaves beside one it kept
    (:func:`tunebench.tuning.outputs.candidate_path`): a candidate is no tuned result until
    promoted."""
    if folder is None or not folder.is_dir():
        return []
    return sorted(p for p in folder.glob("*.toml") if not p.name.endswith(".candidate.toml"))


def select_gain_sets(
    controllers: Sequence[str] | None = None,
    gains_files: Sequence[str | Path] = (),
    tuned_dir: Path | None = TUNED_GAINS_DIR,
) -> list[GainSet]:
    """The row sets: each controller at the paper's gains, then the gains files.

    ``controllers``: default the paper's three. A ``gains_files`` entry for a controller not
    asked for is an error; a tuned file in ``tuned_dir`` for one not asked for is skipped.
    """
    names = list(dict.fromkeys(get_controller(c).name for c in (controllers or PAPER_CONTROLLERS)))
    sets = [GainSet(name, {}, "paper") for name in names]
    explicit = []
    for path in gains_files:
        asked = names[0] if controllers and len(names) == 1 else None
        gs = read_gains_file(path, asked)
        if controllers and gs.controller not in names:
            raise GainsFileError(
                f"{path}: key 'controller' is {gs.controller!r}, but only"
                f" {', '.join(names)} were asked for"
            )
        explicit.append(gs)
    tuned = [read_gains_file(p) for p in tuned_gains_files(tuned_dir)]
    tuned = [gs for gs in tuned if gs.controller in names]
    for gs in explicit:  # e.g. an openloop file with the default controllers: rows of its own
        if gs.controller not in names:
            names.append(gs.controller)
    seen_files: set[Path] = set()
    labels = {(gs.controller, gs.label) for gs in sets}
    for gs in [*explicit, *tuned]:
        key = Path(gs.path).resolve()
        if key in seen_files:
            continue
        seen_files.add(key)
        if (gs.controller, gs.label) in labels:  # same stem twice: name it by its path
            gs = dataclasses.replace(gs, label=text(gs.path))
        labels.add((gs.controller, gs.label))
        sets.append(gs)
    # Table order: by controller (in the order asked), the paper's gains first.
    return sorted(sets, key=lambda gs: names.index(gs.controller))


def plan(scenarios: Sequence[Scenario], gain_sets: Sequence[GainSet]) -> list[Member]:
    """One batch member per scenario x gain set, scenario-major."""
    return [
        Member(sc, gs.controller, gs.gains, label=gs.label) for sc in scenarios for gs in gain_sets
    ]


def check_out_dir(out: Path) -> None:
    """Fail now, before simulating, if ``out`` cannot take our files."""
    if out.exists() and not out.is_dir():
        raise BenchError(f"cannot write to output folder {out}: it is a file")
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


# --- running -----------------------------------------------------------------------------


@contextlib.contextmanager
def progress_steps(enabled: bool, total: int) -> Iterator[Callable[[str], None]]:
    """A rich progress bar on stderr, advanced by calling ``step(description)`` per stage;
    none when stderr is not a terminal (a CI log would get a stray blank line, nothing else)."""
    if not enabled or not sys.stderr.isatty():
        yield lambda description: None
        return
    columns = (
        SpinnerColumn(),
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=Console(stderr=True), transient=True) as progress:
        task = progress.add_task("starting", total=total)
        started = False

        def step(description: str) -> None:
            nonlocal started
            if started:
                progress.advance(task)
            started = True
            progress.update(task, description=description)

        yield step
        progress.update(task, completed=total)


def run(
    scenarios: Sequence[Scenario],
    gain_sets: Sequence[GainSet],
    *,
    trace: bool = True,
    step: Callable[[str], None] = lambda description: None,
) -> Bench:
    """Simulate every scenario x gain set in one batch."""
    members = plan(scenarios, gain_sets)
    step(f"simulating {len(members)} closed loops (the first run compiles, ~10 s)")
    result = simulate_batch(members, trace=trace, trace_every=TRACE_EVERY)
    created = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    return Bench(list(scenarios), list(gain_sets), result, created)


def run_monte_carlo(
    scenarios: Sequence[Scenario],
    gain_sets: Sequence[GainSet],
    samples: int | None = None,
    sample_seed: int | None = None,
    *,
    lost_fraction: float = DEFAULT_LOST_FRACTION,
    trace: bool = True,
    step: Callable[[str], None] = lambda description: None,
) -> MonteCarloBench:
    """Every scenario x gain set x Monte Carlo sample in one batch, then (``trace``) the worst
    sample of each scenario x gain set again with its trace, for the figures (a member equals
    its single run bit for bit, so the re-run is that sample)."""
    if not lost_fraction > 0.0:
        raise BenchError(f"--lost-fraction must be > 0, got {lost_fraction!r}")
    drawn = [sc.samples(samples, sample_seed) for sc in scenarios]
    members = [
        Member(sample, gs.controller, gs.gains, label=gs.label)
        for draws in drawn
        for gs in gain_sets
        for sample in draws
    ]
    step(f"simulating {len(members)} closed loops (the first run compiles, ~10 s)")
    result = simulate_batch(members)
    worst = None
    if trace:
        step("tracing the worst sample of each row set")
        picked = worst_samples(result.metrics).index
        worst = simulate_batch([members[i] for i in picked], trace=True, trace_every=TRACE_EVERY)
    created = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    return MonteCarloBench(
        list(scenarios), list(gain_sets), result, worst, lost_fraction, sample_seed, created
    )


def run_bench(
    scenarios: Sequence[str | Path] | None = None,
    controllers: Sequence[str] | None = None,
    gains_files: Sequence[str | Path] = (),
    *,
    tuned_dir: Path | None = TUNED_GAINS_DIR,
    trace: bool = True,
) -> Bench:
    """The default bench, or the scenarios x row sets asked for (see :func:`select_gain_sets`)."""
    gain_sets = select_gain_sets(controllers, gains_files, tuned_dir)
    return run(load_scenarios(scenarios), gain_sets, trace=trace)


# --- reading the results -----------------------------------------------------------------


def _row_name(row: pd.Series | dict[str, Any]) -> str:
    return f"{row['controller']} ({row['gains']})"


def winners(table: pd.DataFrame, metric: str = "max_abs") -> list[str]:
    """Per scenario, one line: who has the smallest ``metric`` and by what factor."""
    lines = []
    for scenario, rows in table.groupby("scenario", sort=False):
        ok = rows[~rows["diverged"]].sort_values(metric, kind="stable")
        diverged = [_row_name(r) for _, r in rows[rows["diverged"]].iterrows()]
        tail = f"; diverged: {', '.join(diverged)}" if diverged else ""
        if ok.empty:
            lines.append(f"{scenario}: every run diverged{tail}")
            continue
        best = ok.iloc[0]
        head = f"{scenario}: {_row_name(best)} wins, {metric} = {best[metric]:.3e}"
        others = [
            f"{_ratio(r[metric], best[metric])} below {_row_name(r)}"
            for _, r in ok.iloc[1:].iterrows()
        ]
        lines.append(head + (" - " + ", ".join(others) if others else "") + tail)
    return lines


def _ratio(value: float, best: float) -> str:
    return "inf x" if best == 0.0 else f"{value / best:.3g}x"


def _cell(value: Any) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, str):
        return value or "-"
    if isinstance(value, (float, np.floating)) and math.isnan(value):
        return "-"
    return f"{value:.3e}"


def rich_tables(bench: Bench) -> list[Table]:
    """One rich table per scenario, rows = row sets, columns :data:`TABLE_LAYOUT`."""
    tables = []
    for sc in bench.scenarios:
        rows = bench.table[bench.table["scenario"] == sc.name]
        table = Table(
            title=f"{sc.name}: {sc.description}" if sc.description else sc.name,
            box=box.SIMPLE_HEAD,
            padding=(0, 1),
            title_justify="left",
        )
        table.add_column("Controller", no_wrap=True)
        table.add_column("Gains", no_wrap=True)
        for title, _ in TABLE_LAYOUT:
            table.add_column(title, justify="right", no_wrap=True)
        for _, row in rows.iterrows():
            cells = [_cell(row[key]) for _, key in TABLE_LAYOUT]
            style = "red" if row["diverged"] else None
            table.add_row(row["controller"], str(row["gains"]), *cells, style=style)
        tables.append(table)
    return tables


def _median_table(bench: MonteCarloBench) -> pd.DataFrame:
    """The summary with ``diverged`` = the median loop diverged, for :func:`winners`."""
    table = bench.table
    return table.assign(diverged=~np.isfinite(table["max_abs"].to_numpy(dtype=float)))


def _mc_markdown(bench: MonteCarloBench) -> str:
    names = [sc.name for sc in bench.scenarios]
    wins = dict(zip(names, winners(_median_table(bench)), strict=True))
    lines = [
        "# tunebench bench (Monte Carlo)",
        "",
        f"tunebench {__version__}, {bench.created}, integrator RK4. {_UNITS_NOTE}",
        "",
    ]
    for sc in bench.scenarios:
        n = sum(m.scenario.name == sc.name for m in bench.result.members) // len(bench.gain_sets)
        nominal = all(m.scenario.sample < 0 for m in bench.result.members
                      if m.scenario.name == sc.name)  # fmt: skip
        lines.append(
            f"- {sc.name}: the nominal scenario (no [uncertainty])"
            if nominal
            else f"- {sc.name}: {n} samples of its [uncertainty], seed {_draw_seed(bench, sc)}."
        )
    lines.append("")
    pairs = [(sc.name, sc.description) for sc in bench.scenarios]
    return "\n".join(lines + markdown_summary(bench.table, pairs, wins, bench.lost_fraction))


def _draw_seed(bench: MonteCarloBench, sc: Scenario) -> int:
    """The seed the samples of ``sc`` were drawn with."""
    return sc.draw_seed(bench.sample_seed)


def markdown_tables(bench: Bench | MonteCarloBench) -> str:
    """``table.md``: the Table 2 layout per scenario, in Markdown, with who wins."""
    if isinstance(bench, MonteCarloBench):
        return _mc_markdown(bench)
    lines = [
        "# tunebench bench",
        "",
        f"tunebench {__version__}, {bench.created}, integrator RK4. {_UNITS_NOTE}",
        "",
    ]
    wins = dict(zip([sc.name for sc in bench.scenarios], winners(bench.table), strict=True))
    for sc in bench.scenarios:
        rows = bench.table[bench.table["scenario"] == sc.name]
        lines += [f"## {sc.name}", ""]
        if sc.description:
            lines += [sc.description, ""]
        header = ["Controller", "Gains", *(title for title, _ in TABLE_LAYOUT)]
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "---|" * 2 + "---:|" * len(TABLE_LAYOUT))
        for _, row in rows.iterrows():
            cells = [row["controller"], str(row["gains"])]
            cells += [_cell(row[key]) for _, key in TABLE_LAYOUT]
            lines.append("| " + " | ".join(cells) + " |")
        lines += ["", f"Winner (max abs error): {wins[sc.name]}", ""]
    return "\n".join(lines)


def _finite(value: Any) -> Any:
    """JSON has no inf/NaN: non-finite numbers become null; numpy scalars become Python."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (tuple, list, np.ndarray)):
        return [_finite(v) for v in value]
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    return value


def records(table: pd.DataFrame, keys: Sequence[str] = ROW_KEYS) -> list[dict[str, Any]]:
    """The rows as JSON-ready dicts with ``keys`` (default :data:`ROW_KEYS`; inf -> None)."""
    return [{key: _finite(row[key]) for key in keys} for row in table.to_dict(orient="records")]


def _keys(bench: Bench | MonteCarloBench) -> tuple[str, ...]:
    return SUMMARY_KEYS if isinstance(bench, MonteCarloBench) else ROW_KEYS


def summary(bench: Bench | MonteCarloBench, files: Sequence[Path] = ()) -> dict[str, Any]:
    """``summary.json``: where every number came from."""
    scenarios = []
    for sc in bench.scenarios:
        toml = Path(sc.source).read_text(encoding="utf-8") if sc.source else ""
        scenarios.append(
            {
                "name": sc.name,
                "source": text(sc.source),
                "sha256": hashlib.sha256(toml.encode()).hexdigest(),
                "toml": toml,
            }
        )
    gain_sets = [
        {
            "controller": gs.controller,
            "label": gs.label,
            "source": text(gs.path) if gs.path else "paper (the controller's defaults)",
            "gains": gs.gains,
            "provenance": gs.provenance,
        }
        for gs in bench.gain_sets
    ]
    if isinstance(bench, MonteCarloBench):
        return _finite(
            {
                "tunebench_version": __version__,
                "created": bench.created,
                "integrator": "rk4",
                "monte_carlo": {
                    sc.name: {
                        "samples": sum(m.scenario.name == sc.name for m in bench.result.members)
                        // len(bench.gain_sets),
                        "sample_seed": _draw_seed(bench, sc),
                        "uncertainty": sc.uncertainty.describe(),
                    }
                    for sc in bench.scenarios
                },
                "lost_fraction": bench.lost_fraction,
                "scenarios": scenarios,
                "gain_sets": gain_sets,
                "winners": winners(_median_table(bench)),
                "rows": records(bench.table, SUMMARY_KEYS),
                "files": [p.name for p in files],
            }
        )
    runs = []
    for member, row in zip(bench.result.members, records(bench.table), strict=True):
        ctrl = member.controller
        runs.append({**row, "resolved_gains": ctrl.resolve(member.gains, member.scenario.model)})
    return _finite(
        {
            "tunebench_version": __version__,
            "created": bench.created,
            "integrator": "rk4",
            "trace_every": TRACE_EVERY,
            "scenarios": scenarios,
            "gain_sets": gain_sets,
            "winners": winners(bench.table),
            "runs": runs,
            "files": [p.name for p in files],
        }
    )


def table_csv(table: pd.DataFrame) -> str:
    """The long table as CSV; floats keep all their digits (``repr``)."""
    buf = io.StringIO()
    table.to_csv(buf, index=False)
    return buf.getvalue()


def bench_figures(bench: Bench | MonteCarloBench) -> list[tuple[str, Callable[[], Any]]]:
    """(file name, drawing function) of every bench figure, drawn lazily one by one: a draw
    may redraw the figure the previous draw of its kind returned (one figure per scenario, the
    same panels), so render each figure before drawing the next."""
    from tunebench.reports import plots  # matplotlib is slow to import; only when needed

    last: dict[str, Any] = {}  # kind -> the figure drawn last

    def again(kind: str, draw: Callable[[Any], Any]) -> Any:
        last[kind] = draw(last.get(kind))
        return last[kind]

    if isinstance(bench, MonteCarloBench):
        out: list[tuple[str, Callable[[], Any]]] = []
        for sc in bench.scenarios:
            stem = plots.file_stem(sc.name)
            out.append(
                (f"box-{stem}.png",
                 lambda sc=sc: plots.box_figure(sc.name, bench.rms_boxes(sc.name), "rms"))
            )  # fmt: skip
            out.append(
                (f"worst-{stem}.png",
                 lambda sc=sc: again("error", lambda into: plots.error_figure(
                     sc.name, bench.worst_rows(sc.name), into)))
            )  # fmt: skip
        return out

    rows = functools.cache(bench.rows)  # each trace a DataFrame once, not once per figure
    figures: list[tuple[str, Callable[[], Any]]] = [
        (
            "tracking.png",
            lambda: plots.tracking_figure([(s.name, rows(s.name)) for s in bench.scenarios]),
        )
    ]
    for sc in bench.scenarios:
        stem = plots.file_stem(sc.name)
        figures.append(
            (f"error-{stem}.png",
             lambda sc=sc: again("error", lambda into: plots.error_figure(
                 sc.name, rows(sc.name), into)))
        )  # fmt: skip
        figures.append(
            (f"zoom-{stem}.png",
             lambda sc=sc: again("zoom", lambda into: plots.zoom_figure(
                 sc.name, sc.duration, rows(sc.name), into)))
        )  # fmt: skip
    return figures


def _previous_run(out: Path) -> list[str]:
    """The files the bench run now in ``out`` wrote (its summary.json's list), if any."""
    try:
        files = json.loads((out / "summary.json").read_text(encoding="utf-8")).get("files", [])
    except (OSError, ValueError, AttributeError):
        return []
    return [f for f in files if isinstance(f, str)] if isinstance(files, list) else []


def write_outputs(
    bench: Bench | MonteCarloBench,
    out: Path,
    plots: bool = True,
    step: Callable[[str], None] = lambda description: None,
) -> list[Path]:
    """Write table.csv, table.md, summary.json and (``plots``) the figures; they replace the
    previous run in ``out`` in one step (:func:`tunebench.outdir.replaced_folder`)."""
    names = []
    owned = owned_by(_previous_run(out), BENCH_FILES)
    with replaced_folder(out, owned) as stage:
        step("writing tables")
        tables = [("table.csv", table_csv(bench.table))]
        if isinstance(bench, MonteCarloBench):
            tables.append(("samples.csv", table_csv(bench.samples)))
        tables.append(("table.md", markdown_tables(bench)))
        for name, body in tables:
            (stage / name).write_bytes(body.encode())
            names.append(name)
        if plots:
            from tunebench.reports.plots import png_bytes  # matplotlib: only when drawing

            for name, draw in bench_figures(bench):
                step(f"plotting {name}")
                (stage / name).write_bytes(png_bytes(draw()))
                names.append(name)
        step("writing summary.json")
        names.append("summary.json")
        doc = json.dumps(summary(bench, [out / n for n in names]), indent=2, allow_nan=False)
        (stage / "summary.json").write_bytes((doc + "\n").encode())
    return [out / name for name in names]


def bench(
    scenarios: Sequence[str | Path] | None = None,
    controllers: Sequence[str] | None = None,
    gains_files: Sequence[str | Path] = (),
    *,
    out: Path = DEFAULT_OUT,
    fmt: str = "table",
    plots: bool = True,
    tuned_dir: Path | None = TUNED_GAINS_DIR,
    max_trace_mb: float = DEFAULT_MAX_TRACE_MB,
    samples: int | None = None,
    sample_seed: int | None = None,
    lost_fraction: float = DEFAULT_LOST_FRACTION,
    console: Console | None = None,
) -> Bench | MonteCarloBench:
    """The ``bench`` command: run, write the files into ``out``, print in ``fmt``.

    ``fmt``: table (rich tables and who wins), csv, markdown or json (a JSON array with keys
    :data:`ROW_KEYS`, nothing else on stdout, no progress bar). ``max_trace_mb``: refuse
    figures whose traces would take more memory (MB) than this. ``samples``, ``sample_seed``:
    Monte Carlo samples of each scenario's ``[uncertainty]`` (default the file's; 0 = the
    nominal scenarios, the bench of Table 2); then a row summarises the samples (keys
    :data:`~tunebench.reports.robust.SUMMARY_KEYS`), tracking counts as lost above ``lost_fraction``
    of the reference amplitude.
    """
    if fmt not in FORMATS:
        raise BenchError(f"unknown format {fmt!r} (formats: {', '.join(FORMATS)})")
    console = console or output_console()
    # Bad names and files fail here, before anything is simulated or written.
    loaded = load_scenarios(scenarios)
    gain_sets = select_gain_sets(controllers, gains_files, tuned_dir)
    if plots:
        size = trace_size(loaded, len(gain_sets), TRACE_EVERY, csv=False)
        check_trace_size(size, max_trace_mb, "shorten the scenarios or use --no-plots")
    check_replaceable(out)
    check_out_dir(out)
    monte_carlo = any(d.sample >= 0 for sc in loaded for d in sc.samples(samples, sample_seed))
    if monte_carlo:
        with progress_steps(fmt != "json", total=5 + (2 * len(loaded) if plots else 0)) as step:
            result: Bench | MonteCarloBench = run_monte_carlo(
                loaded, gain_sets, samples, sample_seed, lost_fraction=lost_fraction,
                trace=plots, step=step,
            )  # fmt: skip
            written = write_outputs(result, out, plots=plots, step=step)
        _print(result, fmt, console, out, written)
        return result
    n_figures = (1 + 2 * len(loaded)) if plots else 0
    with progress_steps(fmt != "json", total=3 + n_figures) as step:
        result = run(loaded, gain_sets, trace=plots, step=step)
        written = write_outputs(result, out, plots=plots, step=step)
    _print(result, fmt, console, out, written)
    return result


def _print(
    result: Bench | MonteCarloBench, fmt: str, console: Console, out: Path, written: list[Path]
) -> None:
    if fmt == "json":
        rows = records(result.table, _keys(result))
        console.file.write(json.dumps(rows, indent=2, allow_nan=False) + "\n")
    elif fmt == "csv":
        console.file.write(table_csv(result.table))
    elif fmt == "markdown":
        console.file.write(markdown_tables(result) + "\n")
    elif isinstance(result, MonteCarloBench):
        pairs = [(sc.name, sc.description) for sc in result.scenarios]
        for table in rich_summary_tables(result.table, pairs):
            console.print(table)
        note = SUMMARY_NOTE.format(lost=100 * result.lost_fraction)
        console.print(_UNITS_NOTE, note, markup=False, highlight=False)
        for line in winners(_median_table(result)):
            console.print(line + " (medians)", markup=False, highlight=False)
        console.print(f"wrote {len(written)} files to {text(out)}", markup=False, highlight=False)
    else:
        for table in rich_tables(result):
            console.print(table)
        console.print(_UNITS_NOTE)
        for line in winners(result.table):
            console.print(line, markup=False, highlight=False)
        console.print(f"wrote {len(written)} files to {text(out)}", markup=False, highlight=False)


# --- one closed loop ---------------------------------------------------------------------


def simulate_one(
    controller: str,
    scenario: str | Path = "paper-table2",
    gains_file: str | Path | None = None,
    *,
    out: Path = DEFAULT_OUT,
    fmt: str = "table",
    every: int = TRACE_EVERY,
    max_trace_mb: float = DEFAULT_MAX_TRACE_MB,
    samples: int | None = None,
    sample_seed: int | None = None,
    console: Console | None = None,
) -> tuple[Result, list[Path]]:
    """The ``simulate`` command: one closed loop; print its metrics, write trace and plot.

    Files in ``out``: ``simulate-<scenario>-<controller>-<gains>.csv`` (the trace every
    ``every`` steps, columns :data:`tunebench.TRACE_COLUMNS`) and the same name ``.png``,
    written together (both or neither). A trace whose CSV or memory would exceed
    ``max_trace_mb`` (MB) is refused before simulating.
    ``fmt``: table, or json (one object with :data:`ROW_KEYS`, ``trace_csv`` and ``plot``).

    With Monte Carlo samples (``samples``, ``sample_seed``; default the scenario's): every
    sample runs (one batch); the table has one row per sample, ``...-samples.csv`` holds them,
    and the trace and plot are the worst sample's (largest rms, a diverged one first). The
    returned Result is the batch of samples; json adds ``samples`` (a list of rows).
    """
    from tunebench.reports import plots

    if fmt not in ("table", "json"):
        raise BenchError(f"unknown format {fmt!r} (formats: table, json)")
    if every < 1:
        raise BenchError(f"--every must be >= 1 (steps between trace rows), got {every}")
    console = console or output_console()
    name = get_controller(controller).name
    sc = load_scenario(scenario)
    gs = read_gains_file(gains_file, name) if gains_file else GainSet(name, {}, "paper")
    # The array and the DataFrame made of it are held at once.
    size = trace_size([sc], 1, every, csv=True, copies=2)
    check_trace_size(size, max_trace_mb, "write fewer rows with a larger --every")
    check_out_dir(out)
    stem = "-".join(plots.file_stem(s) for s in ("simulate", sc.name, name, gs.label))
    draws = sc.samples(samples, sample_seed)
    monte_carlo = draws[0].sample >= 0
    paths = [out / f"{stem}.csv", out / f"{stem}.png"]
    if monte_carlo:
        seed = sc.draw_seed(sample_seed)
        stem += f"-mc{len(draws)}-seed{seed}"
        paths = [out / f"{stem}-worst.csv", out / f"{stem}-worst.png", out / f"{stem}-samples.csv"]
    title = f"{sc.name}: {name} ({gs.label})"
    with progress_steps(fmt != "json", total=4 if monte_carlo else 3) as step:
        step(f"simulating {name} on {sc.name}")
        batch = None
        if monte_carlo:
            batch = simulate_batch([Member(d, name, gs.gains, label=gs.label) for d in draws])
            k = int(worst_samples(batch.metrics).index[0])
            title += f": worst of {len(draws)} samples (sample {k})"
            step(f"tracing sample {k}")
            member = batch.members[k]
        else:
            member = Member(sc, name, gs.gains, label=gs.label)
        result = simulate_batch([member], trace=True, trace_every=every)
        frame = result.trace_frame(0)
        row = result.metrics.iloc[0]
        if row["diverged"]:  # the trace ends there; say when and why
            title += f": diverged at t = {row['diverged_t']:.6g} s ({row['diverged_reason']})"
        step("plotting")
        png = plots.png_bytes(plots.trace_figure(frame, title))
        step("writing the trace")
        files = [
            (paths[0], lambda fh: frame.to_csv(fh, index=False)),
            (paths[1], lambda fh: fh.write(png)),
        ]
        if batch is not None:
            per_sample = batch.metrics[[*ROW_KEYS[:3], "sample", *ROW_KEYS[3:]]]
            files.append((paths[2], lambda fh: per_sample.to_csv(fh, index=False)))
        write_together(files)
    if batch is not None:
        return _print_samples(batch, title, fmt, console, paths), paths
    row = records(result.metrics)[0]
    if fmt == "json":
        row |= {"trace_csv": text(paths[0]), "plot": text(paths[1])}
        console.file.write(json.dumps(row, indent=2, allow_nan=False) + "\n")
    else:
        table = Table(title=title, box=box.SIMPLE_HEAD)
        table.add_column("metric")
        table.add_column("value", justify="right", no_wrap=True)
        for key in ROW_KEYS[3:]:
            table.add_row(key, _cell(result.metrics.loc[0, key]))
        console.print(table)
        console.print(_UNITS_NOTE)
        for path in paths:
            console.print(f"wrote {text(path)}", markup=False, highlight=False)
    return result, paths


SAMPLE_COLUMNS = ("rms", "max_abs", "u_demand_max_abs", "sat_fraction", "u_tv", "diverged")


def _print_samples(
    batch: Result, title: str, fmt: str, console: Console, paths: list[Path]
) -> Result:
    """``simulate --samples``: one row per sample, then the summary over them."""
    sc = batch.members[0].scenario
    row = summarise(batch.metrics, {sc.name: sc.reference.amplitude}).iloc[0]
    if fmt == "json":
        doc = {
            "summary": {k: _finite(row[k]) for k in SUMMARY_KEYS},
            "samples": records(batch.metrics, (*ROW_KEYS[:3], "sample", *ROW_KEYS[3:])),
            "trace_csv": text(paths[0]),
            "plot": text(paths[1]),
            "samples_csv": text(paths[2]),
        }
        console.file.write(json.dumps(doc, indent=2, allow_nan=False) + "\n")
        return batch
    first = batch.members[0]
    heading = f"{sc.name}: {first.controller.name} ({first.label}) per sample"
    table = Table(title=escape(heading), box=box.SIMPLE_HEAD)
    table.add_column("sample", justify="right")
    for key in SAMPLE_COLUMNS:
        table.add_column(key, justify="right", no_wrap=True)
    for i, m in enumerate(batch.members):
        cells = [_cell(batch.metrics.loc[i, key]) for key in SAMPLE_COLUMNS]
        table.add_row(str(m.scenario.sample), *cells)
    console.print(table)
    console.print(
        f"rms median {row['rms']:.3e} m, p95 {row['rms_p95']:.3e}, worst {row['rms_worst']:.3e};"
        f" lost {row['lost_rate']:.3g}, diverged {row['diverged_rate']:.3g} of"
        f" {int(row['samples'])} samples. {title}.",
        markup=False,
        highlight=False,
    )
    for path in paths:
        console.print(f"wrote {text(path)}", markup=False, highlight=False)
    return batch


# --- what scenarios there are ------------------------------------------------------------


def _disturbance_text(sc: Scenario) -> str:
    terms = []
    for d in sc.disturbances:
        if d.kind in ("sine", "cosine"):
            terms.append(f"{d.kind} {d.amplitude:g} N {d.frequency:g} Hz")
        elif d.kind == "step":
            terms.append(f"step {d.amplitude:g} N at {d.start:g} s")
        elif d.kind == "ramp":
            terms.append(f"ramp {d.amplitude:g} N/s from {d.start:g} s")
        else:
            terms.append(f"pulse {d.amplitude:g} N, {d.start:g}-{d.start + d.width:g} s")
    return " + ".join(terms) or "none"


def _changed(obj: Any, base: Any) -> list[str]:
    return [
        f"{f.name}={getattr(obj, f.name):g}"
        for f in dataclasses.fields(obj)
        if getattr(obj, f.name) != getattr(base, f.name)
    ]


def _realism_text(sc: Scenario) -> str:
    """What makes the scenario depart from the paper's ideal set-up."""
    from tunebench.model.plant import PlantParams
    from tunebench.model.signals import Reference

    parts = []
    if changed := _changed(sc.plant, PlantParams()):
        parts.append("plant " + ", ".join(changed))
    if changed := _changed(sc.model, sc.plant):
        parts.append("model " + ", ".join(changed))
    if changed := _changed(sc.reference, Reference()):
        parts.append("reference " + ", ".join(changed))
    if math.isfinite(sc.u_max):
        parts.append(f"u_max {sc.u_max:g} V")
    if not sc.actuator.instant:
        parts.append(f"valve {sc.actuator.bandwidth:g} Hz, zeta {sc.actuator.damping:g}")
    if sc.actuator.delay:
        parts.append(f"delay {sc.actuator.delay} periods")
    if sc.sensor.noise_std > 0.0:
        parts.append(f"noise {sc.sensor.noise_std:g} m (seed {sc.sensor.seed})")
    if sc.sensor.resolution > 0.0:
        parts.append(f"resolution {sc.sensor.resolution:g} m")
    if sc.sensor.velocity != "ideal":
        parts.append(f"velocity by {sc.sensor.velocity} at {sc.sensor.velocity_cutoff:g} Hz")
    if sc.sensor.pressure_noise_std > 0.0 or sc.sensor.pressure_resolution > 0.0:
        parts.append(
            f"pressure noise {sc.sensor.pressure_noise_std:g} Pa,"
            f" resolution {sc.sensor.pressure_resolution:g} Pa"
        )
    if sc.uncertainty.draws:
        parts.append(
            f"uncertainty {', '.join(f'{d.table}.{d.name}' for d in sc.uncertainty.draws)}"
            f" ({sc.uncertainty.samples} samples)"
        )
    x_p, v, p1, p2 = sc.initial
    if x_p or v or p1 is not None or p2 is not None:
        parts.append(f"initial state {', '.join(f'{x:g}' for x in sc.initial_state()[:4])}")
    return "; ".join(parts) or "none (paper plant, ideal sensor)"


def scenario_overview() -> list[dict[str, Any]]:
    """Every scenario that can be named: name, duration, dt, disturbance, realism, source;
    ``shadows``: the shipped file a ./scenarios file hides; ``error``: why a file cannot be
    loaded (its other fields are then None), so one broken file does not hide the rest."""
    rows = []
    local = (Path.cwd() / "scenarios").resolve()
    hidden = shadowed_scenarios()
    for name, path in available_scenarios().items():
        row: dict[str, Any] = {
            "name": name,
            "duration": None,
            "dt": None,
            "disturbance": None,
            "realism": None,
            "source": "./scenarios" if path.resolve().parent == local else "shipped",
            "shadows": text(hidden[name]) if name in hidden else None,
            "path": text(path),
            "description": None,
            "error": None,
        }
        try:
            sc = load_scenario(path)
        except ScenarioError as exc:
            row["error"] = str(exc)
        else:
            row |= {
                "duration": sc.duration,
                "dt": sc.dt,
                "disturbance": _disturbance_text(sc),
                "realism": _realism_text(sc),
                "description": sc.description,
            }
        rows.append(row)
    return rows


def list_scenarios(fmt: str = "table", console: Console | None = None) -> list[dict[str, Any]]:
    """The ``scenarios`` command: :func:`scenario_overview` as a table or JSON."""
    if fmt not in ("table", "json"):
        raise BenchError(f"unknown format {fmt!r} (formats: table, json)")
    console = console or output_console()
    rows = scenario_overview()
    if fmt == "json":
        console.file.write(json.dumps(rows, indent=2) + "\n")
        return rows
    table = Table(box=box.SIMPLE_HEAD, title="Scenarios (name them with --scenario)")
    for title in ("Name", "Duration (s)", "dt (s)", "Disturbance f", "Realism", "Source"):
        table.add_column(title, overflow="fold")
    for row in rows:
        source = row["source"] + (", shadows the shipped file" if row["shadows"] else "")
        if row["error"]:
            table.add_row(
                row["name"], "-", "-", f"BROKEN: {escape(row['error'])}", "", source, style="red"
            )
            continue
        table.add_row(
            row["name"],
            f"{row['duration']:g}",
            f"{row['dt']:g}",
            row["disturbance"],
            row["realism"],
            source,
        )
    console.print(table)
    return rows
