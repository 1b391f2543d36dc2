"""Front files, the figure of fronts, and ``tunebench front``.

    write_front("results/gains/pid-pareto.csv", table, meta)    # what tune --pareto writes
    report = front_report(["abca-pareto.csv", "pid-pareto.csv"], paper=True, png="fronts.png")
    render_fronts(report, console)

**The front file** is a CSV: the columns :data:`META_COLUMNS` (controller, trial), the
objectives, then the gains (a vector gain ``gamma`` as ``gamma[0]``, ...), sorted by the first
objective; an optional first line ``# tunebench-front {...}`` records what it is a front of
(study, scenarios, the objective's arguments), which ``--paper`` and ``--gains`` simulate on.
:func:`read_front` refuses a file that is not a front in one line naming the file and the
column.

**The figure** is a log-log PNG (where the values allow) of error against effort, each axis
labelled with its metric's quantity and unit, each front as the step function the dominance
statement reads, its knee and the marked gains of its controller in its colour
(:func:`fronts_figure`, :func:`plot_fronts`; matplotlib's Agg backend, imported when a figure
is drawn: it is slow to import).

**``tunebench front``** (:func:`front_report`, :func:`render_fronts`) reads fronts that share
their objectives, marks points, and compares them with :func:`tunebench.tuning.pareto.dominance`;
only :func:`mark_points` simulates (the paper's gains and gains files, through
:class:`tunebench.tuning.objective.Objective`, on the loops a front's first line records).
"""

from __future__ import annotations

import dataclasses
import io
import json
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from rich import box
from rich.markup import escape
from rich.table import Table

from tunebench.controllers import PAPER_CONTROLLERS, Controller, get_controller
from tunebench.controllers.gains import read_gains_file, write_atomic
from tunebench.display import fixed3, text
from tunebench.errors import TunebenchError, TunebenchWarning
from tunebench.model.scenario import load_scenario
from tunebench.outdir import check_file_writable
from tunebench.sim.metrics import METRICS, UNITS, metric_label
from tunebench.tuning.objective import Objective
from tunebench.tuning.pareto import Dominance, as_points, dominance, extreme, knee, non_dominated

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "META_COLUMNS",
    "META_PREFIX",
    "Front",
    "FrontFileError",
    "FrontReport",
    "Mark",
    "compare_fronts",
    "flat_gains",
    "front_report",
    "front_table",
    "fronts_figure",
    "load_fronts",
    "mark_points",
    "plot_fronts",
    "read_front",
    "render_fronts",
    "write_front",
]

# The columns of a front file before the objectives; the gains follow the objectives.
META_COLUMNS: tuple[str, ...] = ("controller", "trial")
META_PREFIX = "# tunebench-front "  # the optional first line: JSON metadata


class FrontFileError(TunebenchError):
    """A front file that cannot be used; the message names the file and the column."""


# --- front files -------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Front:
    """One controller's front: ``table`` has META_COLUMNS, the objectives, then the gains."""

    controller: str
    objectives: tuple[str, ...]
    table: pd.DataFrame
    path: str = ""
    label: str = ""
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)  # study, scenarios, ...

    @property
    def points(self) -> np.ndarray:
        return self.table[list(self.objectives)].to_numpy(dtype=float)

    @property
    def gain_columns(self) -> list[str]:
        skip = {*META_COLUMNS, *self.objectives}
        return [c for c in self.table.columns if c not in skip]


def flat_gains(gains: Mapping[str, Any]) -> dict[str, float]:
    """A gains dict as CSV columns: a vector gain ``gamma`` becomes ``gamma[0]``, ..."""
    out: dict[str, float] = {}
    for name, value in gains.items():
        if isinstance(value, (list, tuple)):
            for i, v in enumerate(value):
                out[f"{name}[{i}]"] = float(v)
        else:
            out[name] = float(value)
    return out


def front_table(
    controller: str,
    objectives: Sequence[str],
    trials: Sequence[int],
    values: Any,
    gains: Sequence[Mapping[str, Any]],
) -> pd.DataFrame:
    """The rows of a front file, sorted by the first objective."""
    values = as_points(values)
    rows = []
    for number, vals, g in zip(trials, values, gains, strict=True):
        row: dict[str, Any] = {"controller": controller, "trial": int(number)}
        row.update({m: float(v) for m, v in zip(objectives, vals, strict=True)})
        row.update(flat_gains(g))
        rows.append(row)
    table = pd.DataFrame(rows, columns=None if rows else [*META_COLUMNS, *objectives])
    if rows:
        table = table.sort_values([*objectives, "trial"], kind="stable").reset_index(drop=True)
    return table


def write_front(
    path: str | Path, table: pd.DataFrame, meta: Mapping[str, Any] | None = None
) -> None:
    """Write a front file atomically (never half-written); floats round-trip exactly.

    ``meta`` (JSON-able: study, scenarios, aggregate, limits, version) goes in a first line
    ``# tunebench-front {...}``, which :func:`read_front` returns as ``Front.meta``.
    """
    buf = io.StringIO()
    if meta:
        buf.write(f"{META_PREFIX}{json.dumps(dict(meta), sort_keys=True)}\n")
    table.to_csv(buf, index=False, float_format="%.17g", lineterminator="\n")
    write_atomic(path, buf.getvalue().encode())


def read_front(path: str | Path) -> Front:
    """Read and validate a front file; one-line :class:`FrontFileError` naming the file and
    the column. The objectives are the columns after ``trial`` that name metrics."""
    source = str(path)
    meta, table = _read(path)
    objectives = _objective_columns(list(table.columns), source)
    if table.empty:
        raise FrontFileError(f"{source}: the front has no rows")
    controllers = table["controller"].dropna().unique()
    if table["controller"].isna().any() or len(controllers) != 1:
        raise FrontFileError(f"{source}: column 'controller' must name one controller in every row")
    _numbers(table, objectives, source)
    points = table[objectives].to_numpy(dtype=float)
    if not non_dominated(points).all():
        row = int(np.flatnonzero(~non_dominated(points))[0])
        raise FrontFileError(
            f"{source}: row {row + 1} (trial {table['trial'].iloc[row]}) is dominated by"
            " another row: not a Pareto front"
        )
    return Front(str(controllers[0]), tuple(objectives), table, source, str(controllers[0]), meta)


def _read(path: str | Path) -> tuple[dict[str, Any], pd.DataFrame]:
    """A front file's first line (its metadata, {} without one) and its CSV table."""
    source = str(path)
    try:
        content = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FrontFileError(f"{source}: no such front file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FrontFileError(f"{source}: cannot read: {exc}") from None
    meta: dict[str, Any] = {}
    if content.startswith(META_PREFIX):
        first, _, content = content.partition("\n")
        try:
            meta = json.loads(first[len(META_PREFIX) :])
        except json.JSONDecodeError as exc:
            raise FrontFileError(
                f"{source}: line 1: not JSON after {META_PREFIX!r}: {exc}"
            ) from None
        if not isinstance(meta, dict):
            raise FrontFileError(f"{source}: line 1: the metadata must be a JSON object")
    try:
        table = pd.read_csv(io.StringIO(content), dtype={"controller": str})
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise FrontFileError(f"{source}: not a CSV front file: {first}") from None
    return meta, table


def _objective_columns(columns: list[str], source: str) -> list[str]:
    """The objectives of a front file's columns, which must start with META_COLUMNS."""
    if len(set(columns)) != len(columns):
        dup = next(c for c in columns if columns.count(c) > 1)
        raise FrontFileError(f"{source}: column {dup!r} appears twice")
    for i, name in enumerate(META_COLUMNS):
        if i >= len(columns) or columns[i] != name:
            raise FrontFileError(
                f"{source}: column {i + 1} must be {name!r} (a front file starts with"
                f" {', '.join(META_COLUMNS)}, then the objectives)"
            )
    objectives = []
    for c in columns[len(META_COLUMNS) :]:
        if c not in METRICS:
            break
        objectives.append(c)
    if not 2 <= len(objectives) <= 3:
        raise FrontFileError(
            f"{source}: needs 2 or 3 objective columns after 'trial' (metrics:"
            f" {', '.join(METRICS)}), found {len(objectives)}"
        )
    return objectives


def _numbers(table: pd.DataFrame, objectives: list[str], source: str) -> None:
    """Turn the trial, objective and gain columns into numbers in place: trial numbers, finite
    objectives >= 0, finite gains; the first cell that is not names its column and row."""
    columns = list(table.columns)
    for c in ("trial", *objectives, *columns[len(META_COLUMNS) + len(objectives) :]):
        values = pd.to_numeric(table[c], errors="coerce")
        bad = ~np.isfinite(values.to_numpy(dtype=float))
        if c in objectives:
            bad |= values.to_numpy(dtype=float) < 0
        if c == "trial":
            bad |= values.to_numpy(dtype=float) % 1 != 0
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            what = {"trial": "a trial number"}.get(
                c, "a finite number >= 0" if c in objectives else "a finite number"
            )
            raise FrontFileError(
                f"{source}: column {c!r} row {row + 1}: {table[c].iloc[row]!r} is not {what}"
            )
        table[c] = values.astype(int) if c == "trial" else values.astype(float)


# --- the figure --------------------------------------------------------------------------------


def fronts_figure(
    fronts: Sequence[np.ndarray],
    labels: Sequence[str],
    objectives: Sequence[str],
    marks: Sequence[tuple[str, float, float]] = (),
    knees: Sequence[int | None] = (),
    mark_fronts: Sequence[int | None] = (),
) -> Figure:
    """The figure (log-log where the values allow) of error (first objective) against effort
    (second), each axis its metric's quantity and unit: each front as the step function the
    dominance statement reads, its points, its knee; ``marks`` (label, effort, error) as single
    marked points, each in the colour of its front (``mark_fronts``: the index of the front of
    the mark's controller, None for a controller without one: a colour no front has)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # matplotlib: slow to import
    from matplotlib.figure import Figure

    # more than a few entries hide fronts inside the axes: the legend goes beside them
    beside = len(fronts) + len(marks) > 6
    fig = Figure(figsize=(10.5 if beside else 7.0, 5.0), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    # the fronts take the colour cycle's first colours, marks without a front the next ones
    colours = [f"C{i}" for i in range(10)]
    knees = list(knees) + [None] * (len(fronts) - len(knees))
    mark_fronts = list(mark_fronts) + [None] * (len(marks) - len(mark_fronts))
    for i, (f, label, k) in enumerate(zip(fronts, labels, knees, strict=True)):
        f = as_points(f)
        colour = colours[i % len(colours)]
        order = np.argsort(f[:, 1], kind="stable")
        x, y = f[order, 1], np.minimum.accumulate(f[order, 0])
        ax.step(x, y, where="post", color=colour, label=f"{label} ({len(f)} points)")
        ax.plot(f[:, 1], f[:, 0], "o", ms=3, color=colour)
        if k is not None:
            ax.plot(f[k, 1], f[k, 0], "*", ms=12, color=colour, mec="k")
    spare = len(fronts)
    for (label, effort, error), j in zip(marks, mark_fronts, strict=True):
        if j is None:
            j, spare = spare, spare + 1
        ax.plot(effort, error, "X", ms=9, mec="k", color=colours[j % len(colours)], label=label)
    allp = np.vstack(
        [as_points(f)[:, :2] for f in fronts] + [[[err, eff]] for _, eff, err in marks]
    )
    if (allp[:, 1] > 0).all():
        ax.set_xscale("log")
    if (allp[:, 0] > 0).all():
        ax.set_yscale("log")
    ax.set_xlabel(metric_label(objectives[1]))
    ax.set_ylabel(metric_label(objectives[0]))
    ax.set_title(f"Pareto fronts: {objectives[0]} vs {objectives[1]} (★ knee, X marked gains)")
    ax.grid(True, which="both", alpha=0.3)
    if beside:
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    else:
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_fronts(
    path: str | Path,
    fronts: Sequence[np.ndarray],
    labels: Sequence[str],
    objectives: Sequence[str],
    marks: Sequence[tuple[str, float, float]] = (),
    knees: Sequence[int | None] = (),
    mark_fronts: Sequence[int | None] = (),
) -> None:
    """:func:`fronts_figure` as a PNG, written atomically."""
    fig = fronts_figure(fronts, labels, objectives, marks, knees, mark_fronts)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    write_atomic(path, buf.getvalue())


def _mark_fronts(fronts: Sequence[Front], marks: Sequence[Mark]) -> list[int | None]:
    """Each mark's front in the figure: the one its controller's point was simulated under
    (:func:`mark_points`), None for a controller without a front."""
    out: list[int | None] = []
    for m in marks:
        ours = [i for i, f in enumerate(fronts) if f.controller == m.controller]
        out.append(next((i for i in ours if fronts[i].label == m.front), ours[0] if ours else None))
    return out


# --- tunebench front ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Mark:
    """A single marked point of the figure and the table: the paper's gains, a gains file."""

    label: str
    values: tuple[float, ...]  # the fronts' objectives, in their order
    front: str = ""  # the front whose scenarios it was simulated on
    controller: str = ""  # its controller's name, as the fronts and gains files give it


@dataclasses.dataclass(frozen=True)
class FrontReport:
    """What ``tunebench front`` prints: the fronts, their knees, the comparison, the marks."""

    fronts: tuple[Front, ...]
    knees: tuple[int, ...]
    dominance: Dominance | None  # None for a single front
    marks: tuple[Mark, ...] = ()
    png: str | None = None


def _labels(fronts: Sequence[Front]) -> list[str]:
    """Controller names; file stems where a controller repeats, paths where stems repeat."""
    names = [f.controller for f in fronts]
    if len(set(names)) == len(names):
        return names
    names = [Path(f.path).stem for f in fronts]
    if len(set(names)) == len(names):
        return names
    return [f.path for f in fronts]


def load_fronts(paths: Sequence[str | Path]) -> list[Front]:
    """Read front files that share their objectives; labelled for the comparison. Fronts
    recorded for other scenarios or another aggregate are compared with a warning."""
    if not paths:
        raise FrontFileError("no front file given")
    seen: dict[Path, str | Path] = {}
    for p in paths:
        key = Path(p).resolve()
        if key in seen:
            also = "" if str(seen[key]) == str(p) else f" (also as {text(seen[key])})"
            raise FrontFileError(f"front file {text(p)} is given twice{also}; one a front")
        seen[key] = p
    fronts = [read_front(p) for p in paths]
    first = fronts[0]
    for f in fronts[1:]:
        if f.objectives != first.objectives:
            raise FrontFileError(
                f"{f.path}: objectives {', '.join(f.objectives)} differ from"
                f" {first.path}'s {', '.join(first.objectives)}; fronts compare on the same ones"
            )
        for key in ("scenarios", "aggregate"):
            if key in f.meta and key in first.meta and f.meta[key] != first.meta[key]:
                warnings.warn(
                    f"{f.path} and {first.path} were tuned for different {key}"
                    f" ({f.meta[key]} vs {first.meta[key]}); the comparison mixes them",
                    TunebenchWarning,
                    stacklevel=2,
                )
    return [
        dataclasses.replace(f, label=lab) for f, lab in zip(fronts, _labels(fronts), strict=True)
    ]


def compare_fronts(
    fronts: Sequence[Front], marks: Sequence[Mark] = (), png: str | Path | None = None
) -> FrontReport:
    """Knees, the dominance statement (two fronts or more) and the figure of ``fronts``."""
    knees = tuple(knee(f.points) for f in fronts)
    objectives = fronts[0].objectives
    stated = None
    if len(fronts) >= 2:
        stated = dominance([f.points for f in fronts], [f.label for f in fronts], objectives)
    if png is not None:
        plot_fronts(
            png,
            [f.points for f in fronts],
            [f.label for f in fronts],
            objectives,
            [(m.label, m.values[1], m.values[0]) for m in marks],
            knees,
            _mark_fronts(fronts, marks),
        )
    return FrontReport(
        tuple(fronts), knees, stated, tuple(marks), None if png is None else str(png)
    )


def render_fronts(report: FrontReport, console: Any) -> None:
    """One table of every front's extremes and knee and the marked points, then the
    dominance statement, a sentence a line."""
    objectives = report.fronts[0].objectives
    units = [UNITS.get(m, "") for m in objectives]

    def cells(values: Sequence[float]) -> list[str]:  # an error in µm, three digits
        return [fixed3(1e6 * v if u == "m" else v) for v, u in zip(values, units, strict=True)]

    table = Table(
        title=f"Pareto fronts: {', '.join(objectives)} (lower is better)",
        box=box.SIMPLE_HEAD,
        title_justify="left",
    )
    table.add_column("front", no_wrap=True)
    table.add_column("point", no_wrap=True)
    table.add_column("trial", justify="right", no_wrap=True)
    for m, u in zip(objectives, units, strict=True):
        shown = "µm" if u == "m" else u
        table.add_column(f"{m} ({shown})" if shown not in ("", "1") else m, justify="right",
                         no_wrap=True)  # fmt: skip
    for f, k in zip(report.fronts, report.knees, strict=True):
        p = f.points
        rows = [("lowest " + objectives[0], int(np.argmin(p[:, 0])))]
        rows.append(("knee", k))
        rows.append(("lowest " + objectives[1], extreme(p[:, [1, 0, *range(2, p.shape[1])]], 0)))
        for i, (what, r) in enumerate(rows):
            table.add_row(
                f"{text(f.label)} ({len(p)} points)" if i == 0 else "",
                what,
                str(int(f.table["trial"].iloc[r])),
                *cells(p[r]),
            )
        table.add_section()
    marked = Table(box=box.SIMPLE_HEAD, title_justify="left")
    marked.add_column("marked gains (simulated)", overflow="fold")  # wraps, never cut
    for column in table.columns[3:]:
        marked.add_column(column.header, justify="right", no_wrap=True)
    for m in report.marks:
        where = f", on {m.front}'s scenarios" if m.front else ""
        marked.add_row(escape(text(m.label) + where), *cells(m.values))
    console.print(table)
    if report.marks:
        console.print(marked)
    if report.dominance is not None:
        for line in report.dominance.lines:
            console.print(line, markup=False, highlight=False)
    if report.png:
        console.print(f"figure written to {text(report.png)}", markup=False, highlight=False)


def mark_points(
    fronts: Sequence[Front], gains_files: Sequence[str | Path] = (), paper: bool = False
) -> list[Mark]:
    """The paper's gains of each front's controller (``paper``) and gains files, simulated
    as points in the fronts' objectives on the loops its own controller's front records (its
    line 1: scenarios, aggregate, effort limits, allowed fail rate, Monte Carlo samples), or
    the first front's for a controller without one. A point over the limits says which in
    its label."""
    if not gains_files and not paper:
        return []
    # (label, the controller's name as the fronts and files give it, the controller, gains)
    wanted: list[tuple[str, str, type[Controller], dict[str, Any] | None]] = []
    if paper:  # the paper's gains are a function of the model: filled in below
        for name in dict.fromkeys(f.controller for f in fronts):
            ctrl = get_controller(name)
            which = "paper gains" if ctrl.name in PAPER_CONTROLLERS else "default gains"
            wanted.append((f"{ctrl.name} {which}", name, ctrl, None))
    for path in gains_files:
        gs = read_gains_file(path)
        wanted.append((gs.label, gs.controller, get_controller(gs.controller), gs.gains))
    marks = []
    for label, name, ctrl, gains in wanted:
        ref = next((f for f in fronts if f.controller == name), fronts[0])
        objective = _recorded_objective(ref, ctrl)
        if gains is None:
            gains = ctrl.defaults(objective.scenarios[0].model)
        (ev,) = objective.evaluate([gains])
        if ev.value is None:
            warnings.warn(
                f"{label}: not marked, no point on {ref.label}'s scenarios: {ev.reason}",
                TunebenchWarning,
                stacklevel=2,
            )
            continue
        over = [_LIMIT_NAMES.get(k, k) for k, v in ev.constraints.items() if v > 0]
        if over:
            label += f" (over the limits: {', '.join(over)})"
        marks.append(Mark(label, tuple(ev.values), ref.label, name))
    return marks


# what an Evaluation's constraints say, in a mark's label
_LIMIT_NAMES = {
    "u_demand_over_limit": "|u_demand|",
    "sat_fraction_over_limit": "time at the limit",
    "fail_rate_over_limit": "loops that lose tracking",
}


def _recorded_objective(front: Front, controller: type[Controller]) -> Objective:
    """The objective ``front``'s line 1 records (its scenarios and arguments), for
    ``controller``'s gains."""
    meta = front.meta
    if not isinstance(meta.get("scenarios"), list) or not meta["scenarios"]:
        raise FrontFileError(
            f"{front.path}: line 1 records no scenarios; --paper and --gains simulate on them"
        )
    files = meta.get("scenario_files") or [""] * len(meta["scenarios"])
    scenarios = tuple(
        load_scenario(file if file and Path(file).is_file() else name)
        for name, file in zip(meta["scenarios"], files, strict=True)
    )
    # the objective's arguments (aggregate, limits, Monte Carlo samples); older files: the
    # aggregate and limits of its identity
    args = dict(meta.get("objective_args") or {})
    if not args:
        ident = meta.get("objective_id", {})
        args = {k: ident[k] for k in ("u_limit", "max_sat_fraction") if k in ident}
        args["aggregate"] = meta.get("aggregate", "mean")
    if "u_limit" in args:
        args["u_limit"] = float(args["u_limit"])  # "inf" reads as inf
    try:
        return Objective(controller, scenarios, objectives=front.objectives, **args)
    except TypeError as exc:
        raise FrontFileError(f"{front.path}: line 1: key 'objective_args': {exc}") from None


def front_report(
    paths: Sequence[str | Path],
    gains_files: Sequence[str | Path] = (),
    paper: bool = False,
    png: str | Path | None = None,
    step: Callable[[str], None] = lambda description: None,
) -> FrontReport:
    """``tunebench front``: read the fronts, simulate the marked points, compare, plot;
    ``step(description)`` is told each of those stages (a progress bar)."""
    if png is not None:  # before any simulation
        check_file_writable(png, "--png")
    step("reading the fronts")
    loaded = load_fronts(paths)
    if gains_files or paper:
        step("simulating the marked gains on the fronts' scenarios")
    marks = mark_points(loaded, gains_files, paper)
    step("comparing the fronts" + (" and drawing the figure" if png is not None else ""))
    return compare_fronts(loaded, marks, png)
