"""The margin search as a page (issue 27): ``tunebench margins ... --html FILE``, and the section
a results index builds from a committed ``margins.json``.

    margins_section(doc, prefix, figure_html, heading) -> list[str]
                                      the search's section: its set-up, its table, what the
                                      table says, its figure
    margins_html(doc, figure_html, command) -> str
                                      the whole page: provenance, then the section

Both read nothing but ``doc``, a ``margins.json`` (:func:`tunebench.margins.output.summary`),
so a file committed long ago builds the same section as the run that wrote it. The table has a
row per gain set x axis x side, as ``margins.csv``: each number's cell shows 4 significant
digits and holds the exact value in ``data-value`` (:func:`tunebench.reports.html.number_cell`);
the rows of a gain set that fails at the nominal are marked failed. The "what this says" line
is worked out from the rows: per axis the gain set that holds over the widest range (a ratio
for a factor axis, a difference for a value axis), and the gain sets that fail at nominal.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tunebench.margins.search import MarginSearch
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
    table,
    text_cell,
    write_page,
)

__all__ = ["COLUMNS", "margins_html", "margins_section", "says_line", "table_id"]

# The table's columns (title, numeric); a title's unit is added where every row has one unit.
COLUMNS = (
    ("Controller", False), ("Gains", False), ("Axis", False), ("Side", False), ("Unit", False),
    ("Nominal", True), ("Limit", True), ("Fails at", True), ("Margin", True), ("Status", False),
)  # fmt: skip
NUMBER_KEYS = ("nominal", "limit", "fails_at", "margin")
FACTOR = "factor"  # an axis whose levels multiply the nominal (tunebench.margins.axes.FACTOR)
BEYOND, NOMINAL_FAILS = "holds over the range", "fails at nominal"  # margins.search's statuses
# A status as the table says it (margins.json's words: found, holds over the range, ...).
STATUS_SHOWN = {"found": "limit found", BEYOND: "held to the range's end"}


def table_id(prefix: str) -> str:
    """The id of the margins table of the section ``prefix``."""
    return f"{prefix}-table"


def gain_name(controller: str, label: str) -> str:
    """A gain set as the terminal's table and the figure name it: ``controller (label)``."""
    return f"{controller} ({label})"


def _number(value: Any) -> str:
    """A level as the page shows it: 4 significant digits; "-" for none (null in the JSON)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.4g}"


def _value(value: Any) -> float:
    return math.nan if value is None else float(value)


def _joined(names: Sequence[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"


def _failing(doc: dict[str, Any]) -> set[tuple[str, str]]:
    """(controller, label) of every gain set that fails at the nominal."""
    return {(g["controller"], g["label"]) for g in doc["gain_sets"] if not g["holds_at_nominal"]}


def _setup(doc: dict[str, Any]) -> str:
    """The search's set-up in a sentence: samples, share, what "holds" means, the levels."""
    n = doc["samples"]
    if doc.get("sample_seed") is None:
        drawn = "On the nominal scenario (no samples drawn)"
    else:
        drawn = (
            f"On {n} Monte Carlo sample{'s' * (n != 1)} (sample seed {doc['sample_seed']}),"
            f" the gains holding on {100 * doc['share']:g} % of them"
        )
    u_limit = doc.get("u_limit")
    demand = "no limit on |u demand|" if u_limit is None else f"|u demand| <= {u_limit:g} V"
    return (
        f"{drawn}. A gain set holds at a level where it keeps tracking and stays within the"
        f" effort limits: {demand}, at the command limit in at most"
        f" {100 * doc['max_sat_fraction']:g} % of the steps, rms(e) <="
        f" {100 * doc['lost_fraction']:g} % of the reference's amplitude (above: tracking"
        f" lost). {doc['levels']} bisections per side; Limit: the farthest level at which the"
        " gains hold, Fails at: the nearest level found to fail, Margin: |Limit - Nominal|;"
        " '+': held up to the range's end."
    )


def _rows(doc: dict[str, Any]) -> tuple[list[list[str]], list[str]]:
    """The table's cells, row by row, and why each row is failed ("" where it is not)."""
    failing = _failing(doc)
    rows, failed = [], []
    for row in doc["rows"]:
        fails = (row["controller"], row["gains"]) in failing or row["status"] == NOMINAL_FAILS
        shown = {key: _number(row[key]) for key in NUMBER_KEYS}
        if fails:
            shown["limit"] = shown["fails_at"] = "-"
        elif row["status"] == BEYOND:
            shown["limit"] += "+"
        status = NOMINAL_FAILS if fails else STATUS_SHOWN.get(row["status"], row["status"])
        cells = [text_cell(row[key]) for key in ("controller", "gains", "axis", "side", "unit")]
        cells += [number_cell(shown[key], row[key]) for key in NUMBER_KEYS]
        cells.append(f'<td class="status">{esc(status)}</td>')
        rows.append(cells)
        failed.append(NOMINAL_FAILS if fails else "")
    return rows, failed


def _columns(doc: dict[str, Any]) -> list[tuple[str, bool]]:
    """:data:`COLUMNS`, the numbers' titles with the unit where every row has the same."""
    units = {row["unit"] for row in doc["rows"]}
    if len(units) != 1:
        return list(COLUMNS)
    (unit,) = units
    return [(f"{t} ({unit})" if numeric else t, numeric) for t, numeric in COLUMNS]


def _held(
    doc: dict[str, Any], axis: dict[str, Any], gains: tuple[str, str]
) -> tuple[str, str, float]:
    """The range a gain set holds on an axis: its low and high ends as shown ("+": the
    range's end; the nominal on a side the axis has not) and its width (high / low on a
    factor axis, high - low on a value axis)."""
    ends = {"low": axis["nominal"], "high": axis["nominal"]}
    shown = {side: _number(value) for side, value in ends.items()}
    for row in doc["rows"]:
        if (row["controller"], row["gains"]) == gains and row["axis"] == axis["name"]:
            ends[row["side"]] = row["limit"]
            shown[row["side"]] = _number(row["limit"]) + ("+" if row["status"] == BEYOND else "")
    lo, hi = ends["low"], ends["high"]
    width = hi / lo if axis["kind"] == FACTOR and lo > 0 else hi - lo
    return shown["low"], shown["high"], width


def says_line(doc: dict[str, Any]) -> str:
    """What the table says, from its rows: per axis the gain set(s) holding the widest range
    (grouped by gain set), the axes on which every gain set holds the same, and which gain
    sets fail at nominal."""
    failing = _failing(doc)
    holding = [
        (g["controller"], g["label"]) for g in doc["gain_sets"]
        if (g["controller"], g["label"]) not in failing
    ]  # fmt: skip
    parts = []
    if holding:
        best: dict[str, list[str]] = {}  # winners' names -> the axes they win, with the range
        same = []
        for axis in doc["axes"]:
            held = {gs: _held(doc, axis, gs) for gs in holding}
            widest = max(width for _, _, width in held.values())
            winners = [gs for gs in holding if held[gs][2] == widest]
            lo, hi, _ = held[winners[0]]
            where = f"{axis['name']} ({lo} to {hi} {axis['unit']})"
            if len(holding) > 1 and len(winners) == len(holding):
                same.append(where)
            else:
                names = _joined([gain_name(*gs) for gs in winners])
                best.setdefault(names, []).append(where)
        lead = "range held" if len(holding) == 1 else "widest range held"
        clauses = [f"{names} on {', '.join(axes)}" for names, axes in best.items()]
        if clauses:
            parts.append(f"{lead.capitalize()}: {'; '.join(clauses)}.")
        if same:
            parts.append(
                f"Every gain set that holds at nominal holds the same range on {', '.join(same)}."
            )
    names = [gain_name(g["controller"], g["label"]) for g in doc["gain_sets"]
             if not g["holds_at_nominal"]]  # fmt: skip
    if not holding:
        parts.append(f"No gain set holds at nominal ({_joined(names)}).")
    elif names:
        parts.append(f"Fails at nominal: {_joined(names)}.")
    return " ".join(parts)


def _caption(doc: dict[str, Any]) -> str:
    """The figure's caption: what it shows, each axis' unit."""
    by_unit: dict[str, list[str]] = {}
    for axis in doc["axes"]:
        scale = " (log scale)" if axis["kind"] == FACTOR else ""
        by_unit.setdefault(f"{axis['unit']}{scale}", []).append(axis["name"])
    units = "; ".join(f"{', '.join(names)} in {unit}" for unit, names in by_unit.items())
    return (
        "Where each gain set holds: one panel per axis, a bar from its low to its high limit,"
        f" the dashed line the nominal, a triangle a limit at the range's end; {units}."
    )


def margins_section(
    doc: dict[str, Any],
    prefix: str,
    figure_html: str | None = None,
    heading: str | None = None,
) -> list[str]:
    """The section of a margin search, from its ``margins.json`` ``doc`` alone: ``<section
    id=PREFIX>`` with ``heading`` (default "Margins on SCENARIO"), the set-up, the table (id
    :func:`table_id` ``(prefix)``), the "what this says" line and, given, the figure
    (``figure_html``: an inline ``<svg>`` or a :func:`~tunebench.reports.html.png_image`)."""
    title = heading if heading is not None else f"Margins on {doc['scenario']['name']}"
    lines = [
        f'<section id="{esc(prefix)}">',
        f"<h2>{esc(title)}</h2>",
        f"<p>{esc(_setup(doc))}</p>",
    ]
    if any(axis["kind"] == FACTOR for axis in doc["axes"]):
        lines.append(note("A factor axis is in x nominal: 1 is the scenario's own value."))
    rows, failed = _rows(doc)
    lines += table(table_id(prefix), _columns(doc), rows, failed, kind="margins")
    lines.append(says(says_line(doc)))
    if figure_html is not None:
        lines += figure(figure_html, _caption(doc))
    lines.append("</section>")
    return lines


def _provenance(doc: dict[str, Any], command: Sequence[str] | None) -> list[str]:
    lines = ['<section id="provenance">', "<h2>Where these numbers come from</h2>"]
    sc = doc["scenario"]
    seed = doc.get("sample_seed")
    items = origin(doc["created"], command)
    items += [
        ("scenario", sc["name"]),
        ("scenario file", sc["source"] or "-"),
        ("SHA-256", sc["sha256"]),
        ("samples", str(doc["samples"])),
        ("sample seed", "-" if seed is None else str(seed)),
    ]
    cost = doc.get("cost")
    if cost:
        items.append(
            ("cost", f"{cost['batches']} batches, {cost['loops']} closed loops,"
                     f" {cost['seconds']:.1f} s")
        )  # fmt: skip
    lines += facts(items, (*ORIGIN_CODE, "SHA-256"))
    rows = [
        [g["controller"], g["label"], g["source"] or "-",
         "yes" if g["holds_at_nominal"] else "no (fails at nominal)"]
        for g in doc["gain_sets"]
    ]  # fmt: skip
    lines += plain_table(["Controller", "Gains", "Source", "Holds at nominal"], rows)
    lines.append("</section>")
    return lines


def margins_html(
    doc: dict[str, Any], figure_html: str | None, command: Sequence[str] | None = None
) -> str:
    """The page of a margin search (``doc``: its ``margins.json``): where its numbers come from,
    then :func:`margins_section`. ``command``: the command line to record (default
    ``sys.argv``)."""
    title = f"tunebench margins on {doc['scenario']['name']}"
    lines = [f"<h1>{esc(title)}</h1>", *_provenance(doc, command)]
    lines += margins_section(doc, "margins", figure_html)
    return page(f"{title}, {doc['created']}", lines)


def write_margins_html(search: MarginSearch, summary_file: Path, path: Path, plots: bool) -> None:
    """The page of ``search`` from its ``margins.json`` (``summary_file``), with (``plots``)
    the figure of ``margins.png`` inline."""
    from tunebench.margins.output import figure
    from tunebench.reports.html import svg_figure  # matplotlib: only when drawing

    doc = json.loads(summary_file.read_text(encoding="utf-8"))
    drawn = svg_figure(figure(search), "m-") if plots else None
    write_page(path, margins_html(doc, drawn))
