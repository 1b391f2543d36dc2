"""The Pareto front comparison as a self-contained HTML page (issue 27), and its section.

    lines = front_section(report, "pareto")            # a <section>, for any page
    page = front_html(report, gains_files=["m.toml"])  # the whole page
    write_front_html(report, "fronts.html")            # tunebench front ... --html FILE

:func:`front_section` shows what :func:`~tunebench.tuning.fronts.render_fronts` prints, for a
person: a sortable table (``PREFIX-table``) of every front's lowest-error point, its knee and
its lowest-effort point, each objective's column titled with its unit, an error in µm with
three significant digits (the front file's value, in SI units, in the cell's ``data-value``);
a sortable table (``PREFIX-marks``) of the marked gain sets, with how many points of the
front whose scenarios they were simulated on are lower in every objective; the dominance
statement; a "what this says" line made from those numbers (:func:`what_this_says`); the
figure (:func:`front_figure_svg`: the figure ``--png`` writes, inline).

:func:`front_html` puts the section on a page with where its numbers come from: tunebench's
version and commit, the command, each front file with its SHA-256 and what its first line
records (study, scenarios, the objective's aggregate and limits), each marked gains file with
its SHA-256. The page names no URL (:mod:`tunebench.reports.html`).
"""

from __future__ import annotations

import datetime as dt
import hashlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tunebench.controllers.gains import read_gains_file
from tunebench.display import fixed3, text
from tunebench.reports.html import (
    ORIGIN_CODE,
    esc,
    facts,
    figure,
    note,
    number_cell,
    origin,
    page,
    plain_table,
    says,
    svg_figure,
    table,
    text_cell,
    write_page,
)
from tunebench.sim.metrics import UNITS
from tunebench.tuning.fronts import Front, FrontReport, Mark, _mark_fronts, fronts_figure
from tunebench.tuning.pareto import attained, extreme

__all__ = [
    "front_figure_svg",
    "front_html",
    "front_points",
    "front_section",
    "points_above",
    "points_below",
    "what_this_says",
    "write_front_html",
]


# --- the numbers of the section ----------------------------------------------------------


def front_points(front: Front, knee: int) -> list[tuple[str, int]]:
    """The rows of a front the tables show, as (what the point is, its row in the front):
    its lowest error (first objective), its knee, its lowest effort (second objective)."""
    p = front.points
    first = ["lowest " + front.objectives[0], int(np.argmin(p[:, 0]))]
    cheapest = extreme(p[:, [1, 0, *range(2, p.shape[1])]], 0)
    return [(first[0], first[1]), ("knee", knee), ("lowest " + front.objectives[1], cheapest)]


def _shown_unit(metric: str) -> str:
    """The unit a table shows a metric in: an error (metres) in µm; "" for a pure number."""
    unit = UNITS.get(metric, "")
    return "µm" if unit == "m" else ("" if unit in ("", "1") else unit)


def _title(metric: str) -> str:
    unit = _shown_unit(metric)
    return f"{metric} ({unit})" if unit else metric


def _value_cell(metric: str, value: float) -> str:
    """A number cell: shown in the table's unit with three digits, the file's value exact."""
    scale = 1e6 if UNITS.get(metric) == "m" else 1.0
    return number_cell(fixed3(scale * value), value)


def _quantity(metric: str, value: float) -> str:
    """``rms 3.41 µm``: a metric's value in a sentence, as the table shows it."""
    unit = _shown_unit(metric)
    scale = 1e6 if UNITS.get(metric) == "m" else 1.0
    return f"{metric} {fixed3(scale * value)}" + (f" {unit}" if unit else "")


def _names(labels: Sequence[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    labels = list(labels)
    return labels[0] if len(labels) == 1 else f"{', '.join(labels[:-1])} and {labels[-1]}"


def _mark_front(report: FrontReport, index: int, mark: Mark) -> Front | None:
    """The front a mark is compared with: the one whose scenarios it was simulated on."""
    by_label = [f for f in report.fronts if f.label == mark.front]
    if by_label:
        return by_label[0]
    j = _mark_fronts(report.fronts, report.marks)[index]
    return None if j is None else report.fronts[j]


def points_below(front: Front, values: Sequence[float]) -> int:
    """How many points of ``front`` dominate ``values`` (lower or equal in every objective,
    lower in one)."""
    p, v = front.points, np.asarray(values, dtype=float)
    return int(((p <= v).all(axis=1) & (p < v).any(axis=1)).sum())


def points_above(front: Front, values: Sequence[float]) -> int:
    """How many points of ``front`` ``values`` dominates."""
    p, v = front.points, np.asarray(values, dtype=float)
    return int(((v <= p).all(axis=1) & (v < p).any(axis=1)).sum())


def _knee_leaders(report: FrontReport) -> str:
    """Which front reaches the lowest error at each front's knee effort, fronts grouped."""
    err = report.fronts[0].objectives[0]
    led: dict[str, list[str]] = {}
    for f, k in zip(report.fronts, report.knees, strict=True):
        at = np.array([f.points[k, 1]])
        lows = [attained(g.points[:, :2], at)[0] for g in report.fronts]
        led.setdefault(report.fronts[int(np.argmin(lows))].label, []).append(f.label)
    parts = []
    for leader, knees_of in led.items():
        whose = f"{_names(knees_of)}'s knee" if len(knees_of) == 1 else (
            f"the knees of {_names(knees_of)}")  # fmt: skip
        parts.append(f"at the effort of {whose}, {leader} reaches the lowest {err}")
    return "; ".join(parts)


def _dominated(report: FrontReport) -> str:
    """Which fronts are dominated, and by which (the dominance statement's finding)."""
    d = report.dominance
    if d is None:
        return ""
    found = []
    for b in d.labels:
        if d.dominated_by[b]:
            found.append(f"{b}'s front is dominated by {_names(d.dominated_by[b])}'s")
        elif b in d.dominated_everywhere:
            found.append(f"{b}'s front is dominated by the others together")
    return "; ".join(found) if found else "no front is dominated by the others"


def _mark_position(report: FrontReport, index: int, mark: Mark) -> str:
    front = _mark_front(report, index, mark)
    if front is None:
        return ""
    below, above = points_below(front, mark.values), points_above(front, mark.values)
    if below:
        return (
            f"{mark.label} lies behind {front.label}'s front ({below} of its"
            f" {len(front.points)} points are lower in every objective)"
        )
    if above:
        return (
            f"{mark.label} lies beyond {front.label}'s front (it is lower in every objective"
            f" than {above} of its {len(front.points)} points)"
        )
    return (
        f"{mark.label} is on a par with {front.label}'s front (no point of it is lower in"
        " every objective)"
    )


def _one_front(front: Front, knee: int) -> str:
    """A single front's knee against its lowest error."""
    err, eff = front.objectives[:2]
    p = front.points
    low = int(np.argmin(p[:, 0]))
    trial = int(front.table["trial"].iloc[knee])
    line = (
        f"{front.label}'s knee (trial {trial}) reaches {_quantity(err, p[knee, 0])} at"
        f" {_quantity(eff, p[knee, 1])}"
    )
    if low != knee:
        line += f"; its lowest, {_quantity(err, p[low, 0])}, needs {_quantity(eff, p[low, 1])}"
    return line


def what_this_says(report: FrontReport) -> str:
    """The section's summary, from the numbers: with several fronts which reaches the lowest
    error at each knee's effort and which are dominated, with one its knee against its lowest
    error; then where each marked gain set lies against its front."""
    if len(report.fronts) >= 2:
        parts = [_knee_leaders(report), _dominated(report)]
    else:
        parts = [_one_front(report.fronts[0], report.knees[0])]
    parts += [_mark_position(report, i, m) for i, m in enumerate(report.marks)]
    return "; ".join(p for p in parts if p)


# --- the section -------------------------------------------------------------------------


def _fronts_table(report: FrontReport, table_id: str) -> list[str]:
    objectives = report.fronts[0].objectives
    columns = [("Front", False), ("Point", False), ("Trial", True)]
    columns += [(_title(m), True) for m in objectives]
    rows = []
    for f, k in zip(report.fronts, report.knees, strict=True):
        for what, r in front_points(f, k):
            trial = int(f.table["trial"].iloc[r])
            cells = [text_cell(f.label), text_cell(what), number_cell(str(trial), trial)]
            cells += [_value_cell(m, v) for m, v in zip(objectives, f.points[r], strict=True)]
            rows.append(cells)
    return table(table_id, columns, rows, kind="fronts")


def _marks_table(report: FrontReport, table_id: str) -> list[str]:
    objectives = report.fronts[0].objectives
    columns = [("Marked gains (simulated)", False), ("Controller", False)]
    columns += [("On the scenarios of", False)] + [(_title(m), True) for m in objectives]
    columns.append(("Front points lower in every objective", True))
    rows = []
    for i, m in enumerate(report.marks):
        front = _mark_front(report, i, m)
        below = points_below(front, m.values) if front is not None else float("nan")
        cells = [text_cell(m.label), text_cell(m.controller or "-"), text_cell(m.front or "-")]
        cells += [_value_cell(o, v) for o, v in zip(objectives, m.values, strict=True)]
        cells.append(number_cell("-" if front is None else str(below), below))
        rows.append(cells)
    return table(table_id, columns, rows, kind="marks")


def _caption(report: FrontReport) -> str:
    err, eff = report.fronts[0].objectives[:2]
    return (
        f"{err} against {eff} (log-log where the values allow): each front as the step"
        " function the dominance statement reads, its points, ★ its knee"
        + (", X the marked gains in their front's colour" if report.marks else "")
    )


def front_section(
    report: FrontReport,
    prefix: str,
    figure_html: str | None = None,
    heading: str | None = None,
) -> list[str]:
    """The fronts of ``report`` as a ``<section id="PREFIX">`` (see the module docstring):
    the tables ``PREFIX-table`` and ``PREFIX-marks`` (marks only), the dominance statement,
    what this says, and ``figure_html`` (an ``<svg>`` or ``<img>``, e.g.
    :func:`front_figure_svg`) when given. ``heading``: the section's title (default
    "Pareto fronts: OBJ0 vs OBJ1")."""
    objectives = report.fronts[0].objectives
    heading = heading or f"Pareto fronts: {objectives[0]} vs {objectives[1]}"
    lines = [f'<section id="{esc(prefix)}">', f"<h2>{esc(heading)}</h2>"]
    units = [m for m in objectives if UNITS.get(m) == "m"]
    lines.append(
        note(
            "Lower is better in every objective. "
            + (f"Errors ({', '.join(units)}) in µm; " if units else "")
            + "each cell's data-value holds the front file's value in SI units."
        )
    )
    lines += _fronts_table(report, f"{prefix}-table")
    if report.marks:
        lines += _marks_table(report, f"{prefix}-marks")
    else:
        lines.append(note("No gain sets marked (tunebench front --paper, --gains FILE)."))
    if report.dominance is not None:
        lines.append('<ul class="dominance">')
        lines += [f"<li>{esc(line)}</li>" for line in report.dominance.lines]
        lines.append("</ul>")
    lines.append(says(what_this_says(report)))
    if figure_html is not None:
        lines += figure(figure_html, _caption(report))
    lines.append("</section>")
    return lines


def front_figure_svg(report: FrontReport, prefix: str) -> str:
    """The figure of ``report`` that ``--png`` writes (:func:`fronts_figure`), as an inline
    ``<svg>`` whose ids start with ``prefix``."""
    fig = fronts_figure(
        [f.points for f in report.fronts],
        [f.label for f in report.fronts],
        report.fronts[0].objectives,
        [(m.label, m.values[1], m.values[0]) for m in report.marks],
        report.knees,
        _mark_fronts(report.fronts, report.marks),
    )
    return svg_figure(fig, prefix)


# --- the page ----------------------------------------------------------------------------


def _sha256(path: str | Path) -> str:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return "-"  # a front built in memory, or a file gone since it was read


def _objective(front: Front) -> str:
    """What a front file's first line records of its objective: aggregate, limits, samples."""
    meta = front.meta
    args = dict(meta.get("objective_args") or {})
    aggregate = args.pop("aggregate", meta.get("aggregate"))
    parts = [", ".join(front.objectives)]
    if aggregate:
        parts.append(f"{aggregate} over the scenarios")
    parts += [f"{key} {value}" for key, value in sorted(args.items()) if value is not None]
    return "; ".join(parts)


def _front_files(report: FrontReport) -> list[str]:
    """Two tables: each front file with its SHA-256; what its first line records."""
    files, records = [], []
    for f in report.fronts:
        meta = f.meta
        scenarios = meta.get("scenario_files") or meta.get("scenarios") or []
        study = meta.get("study", "")
        if study and "trials" in meta:
            study += f" ({meta['trials']} trials)"
        path = text(f.path) if f.path else "-"
        files.append([f.label, path, _sha256(f.path) if f.path else "-", str(len(f.points))])
        records.append(
            [
                f.label,
                ", ".join(map(str, scenarios)) or "not recorded",
                _objective(f) if meta else f"{', '.join(f.objectives)} (no line 1)",
                study or "-",
            ]
        )
    lines = ['<div class="wide">']
    lines += plain_table(["Front", "File", "SHA-256", "Points"], files)
    lines += plain_table(["Front", "Scenarios", "Objective", "Study"], records)
    return [*lines, "</div>"]


def _gains_files(gains_files: Sequence[str | Path]) -> list[str]:
    rows = []
    for path in gains_files:
        gs = read_gains_file(path)
        rows.append([gs.label, gs.controller, text(path), _sha256(path)])
    head = ["Marked gains", "Controller", "File", "SHA-256"]
    return ['<div class="wide">', *plain_table(head, rows), "</div>"]


def front_html(
    report: FrontReport,
    command: Sequence[str] | None = None,
    gains_files: Sequence[str | Path] = (),
    created: str | None = None,
) -> str:
    """The whole page of ``report``: where its numbers come from, then :func:`front_section`
    with the figure. ``command``: the command line to record (default ``sys.argv``);
    ``gains_files``: the marked gains files, listed with their SHA-256; ``created``: ISO 8601
    UTC (default now)."""
    objectives = report.fronts[0].objectives
    created = created or dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    title = f"tunebench front: {objectives[0]} vs {objectives[1]}"
    lines = [f"<h1>{esc(title)}</h1>"]
    lines += ['<section id="provenance">', "<h2>Where these numbers come from</h2>"]
    lines += facts(origin(created, command), ORIGIN_CODE)
    lines += _front_files(report)
    if gains_files:
        lines += _gains_files(gains_files)
    if report.marks:
        lines.append(note("Marked gains are simulated on the scenarios of the front named."))
    lines.append("</section>")
    lines += front_section(report, "fronts", front_figure_svg(report, "fronts-fig-"))
    return page(f"{title}, {created}", lines)


def write_front_html(
    report: FrontReport,
    path: str | Path,
    command: Sequence[str] | None = None,
    gains_files: Sequence[str | Path] = (),
) -> None:
    """:func:`front_html` written to ``path`` through a temporary file (never half-written)."""
    write_page(Path(path), front_html(report, command, gains_files))
