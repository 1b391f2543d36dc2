"""One page to look at: a finished bench as a single, self-contained HTML file (issue 27).

    bench_html(bench) -> str          the page: provenance, per scenario its table, what the
                                      table says and its figures
    write_html(bench, path)           the page, written atomically

The page needs nothing but itself: the style sheet and the sort script are inline, the figures
inline ``<svg>`` elements (:func:`tunebench.reports.plots.svg_text`), and it names no URL, so
a browser opening it makes no request. It shows what ``table.md`` and ``summary.json`` hold,
for a person:

- where the numbers come from: tunebench's version and git commit
  (:func:`tunebench.version.source_commit`), the command line, each scenario file with its
  SHA-256 (and, Monte Carlo, its sample count and seed), each gain set with its source;
- per scenario a table in the bench's layout (``bench.layout``: Table 2's columns with their
  units, for Monte Carlo the medians and the rates), every cell in the terminal's wide
  format (:func:`tunebench.reports.formats.metric_cell`), the exact value in its
  ``data-value`` attribute; a row whose run failed (``bench.failures()``: diverged, or in
  Monte Carlo lost tracking or over the limits) has the class ``failed`` and says why;
- the bench's winners line, then the scenario's figures.

A click on a column's title sorts its table (again: the other way); the URL's fragment
``#sort=TABLE_ID:COLUMN:asc|desc`` (comma-separated for several tables; COLUMN counts from 0)
sorts at load, so a headless browser's dumped DOM shows a sorted table. Tables are
``table-0``, ``table-1``, ... in the scenarios' order; a sorted table carries
``data-sorted="COLUMN:asc|desc"``.
"""

from __future__ import annotations

import base64
import math
import shlex
import sys
from collections.abc import Collection, Sequence
from html import escape
from pathlib import Path
from typing import Any

import numpy as np

from tunebench.controllers.gains import write_atomic
from tunebench.display import fixed3, text
from tunebench.reports.bench_result import BenchResult
from tunebench.reports.formats import UNITS_NOTE, gains_name, metric_cell, set_names
from tunebench.reports.robust import summary_note
from tunebench.reports.saved import SavedBench
from tunebench.sim.metrics import UNITS
from tunebench.version import source_commit

__all__ = ["CAPTIONS", "bench_html", "table_id", "write_html"]

# What each kind of bench figure shows (its file name's first word; bench_result.figures).
CAPTIONS = {
    "tracking": "x_d and every row set's x_p, one panel per scenario (like Figs. 3 and 5a)",
    "error": "e = x_p - x_d per row set, each on its own scale (like Fig. 4)",
    "zoom": "x_d and x_p over a short window (like Fig. 5b)",
    "box": "rms of e per Monte Carlo sample, one box per row set",
    "worst": "e of each row set's worst sample (largest rms)",
}

STYLE = """
body { font: 15px/1.45 system-ui, sans-serif; color: #1b1b1b; background: #fff;
       margin: 1.5em auto; max-width: 1400px; padding: 0 1em; }
h1 { font-size: 1.6em; } h2 { font-size: 1.3em; margin-top: 2em; }
code, .num, td.num { font-family: ui-monospace, monospace; }
table { border-collapse: collapse; margin: 0.6em 0; }
div.wide { overflow-x: auto; }  /* a wide table scrolls, not the page */
th, td { padding: 0.2em 0.6em; border-bottom: 1px solid #ddd; text-align: left;
         vertical-align: top; }
th { background: #f3f3f3; }
td.num, th.num { text-align: right; white-space: nowrap; }
table.sortable th { cursor: pointer; user-select: none; }
table.sortable th:hover { background: #e4e4e4; }
th[aria-sort=ascending]::after { content: " \\25B2"; }
th[aria-sort=descending]::after { content: " \\25BC"; }
tr.failed td { background: #fde8e8; color: #8a1c1c; }
td.status { font-weight: 600; min-width: 18em; }
nav ol { columns: 2; } details summary { cursor: pointer; color: #335; }
p.says { font-weight: 600; background: #eef5ee; padding: 0.4em 0.7em; }
p.note { color: #555; font-size: 0.9em; }
dl.provenance { display: grid; grid-template-columns: max-content 1fr; gap: 0.2em 1em; }
dl.provenance dt { font-weight: 600; } dl.provenance dd { margin: 0; }
figure { margin: 1em 0; } figure svg { max-width: 100%; height: auto; }
figcaption { color: #555; font-size: 0.9em; }
"""

SCRIPT = """
(() => {
  "use strict";
  const value = (row, column) => {
    const cell = row.cells[column];
    const exact = cell.dataset.value;  // numbers: the exact value; "Infinity", "NaN" too
    return exact === undefined ? cell.textContent.trim() : Number(exact);
  };
  const order = (a, b) =>
    typeof a === "number" && typeof b === "number"
      ? (a < b ? -1 : a > b ? 1 : 0)
      : String(a).localeCompare(String(b));
  const sortTable = (table, column, direction) => {
    const body = table.tBodies[0];
    const sign = direction === "desc" ? -1 : 1;
    const rows = Array.from(body.rows);
    rows.sort((r, s) => {
      const a = value(r, column), b = value(s, column);
      const missing = Number.isNaN(a) - Number.isNaN(b);  // no number: last, either way
      return missing || sign * order(a, b);
    });
    for (const row of rows) body.appendChild(row);
    const heads = table.tHead.rows[0].cells;
    for (const th of heads) th.removeAttribute("aria-sort");
    heads[column].setAttribute("aria-sort", sign > 0 ? "ascending" : "descending");
    table.dataset.sorted = column + ":" + direction;
  };
  for (const table of document.querySelectorAll("table.sortable")) {
    Array.from(table.tHead.rows[0].cells).forEach((th, column) => {
      const again = () => sortTable(
        table, column, th.getAttribute("aria-sort") === "ascending" ? "desc" : "asc");
      th.tabIndex = 0;
      th.addEventListener("click", again);
      th.addEventListener("keydown", (event) => {
        if (event.key === "Enter" || event.key === " ") { event.preventDefault(); again(); }
      });
    });
  }
  const fromFragment = () => {
    const match = /^#sort=(.+)$/.exec(decodeURIComponent(window.location.hash));
    if (!match) return;
    for (const spec of match[1].split(",")) {
      const [id, column, direction] = spec.split(":");
      const table = document.getElementById(id);
      const n = Number(column);
      const known = table && table.classList.contains("sortable")
        && Number.isInteger(n) && n >= 0 && n < table.tHead.rows[0].cells.length;
      if (known && (direction === "asc" || direction === "desc")) sortTable(table, n, direction);
    }
  };
  fromFragment();
  window.addEventListener("hashchange", fromFragment);
})();
"""


def table_id(index: int) -> str:
    """The id of the page's table of scenario ``index`` (0 = the first)."""
    return f"table-{index}"


# --- the pieces every page is made of (bench, front, margins, the committed results) -------


def esc(value: Any) -> str:
    """Text for the page: a path as :func:`~tunebench.display.text` writes it, escaped."""
    return escape(text(value) if isinstance(value, (str, Path)) else str(value))


def exact(value: Any) -> str:
    """A number as ``data-value``: all its digits (``repr``), and the names JavaScript's
    ``Number`` and Python's ``float`` both read for inf and NaN."""
    if isinstance(value, (bool, np.bool_)):
        return "1" if value else "0"
    try:
        x = float(value)
    except (TypeError, ValueError):
        return "NaN"
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "Infinity" if x > 0 else "-Infinity"
    return repr(x)


def number_cell(shown: str, value: Any) -> str:
    """A number's cell: ``shown`` as the reader sees it, ``value`` whole for the sort."""
    return f'<td class="num" data-value="{exact(value)}">{esc(shown)}</td>'


def text_cell(shown: Any) -> str:
    return f"<td>{esc(shown)}</td>"


def table(
    table_id: str,
    columns: Sequence[tuple[str, bool]],
    rows: Sequence[Sequence[str]],
    failed: Sequence[str] | None = None,
    kind: str = "",
) -> list[str]:
    """A sortable table: ``columns`` (title, numeric), ``rows`` of cells (:func:`number_cell`,
    :func:`text_cell`); ``failed[i]`` non-empty marks row i failed (class ``failed``)."""
    lines = ['<div class="wide">', f'<table id="{esc(table_id)}" class="{kind} sortable">']
    lines.append("<thead><tr>")
    lines += [
        f'<th scope="col" class="num">{esc(title)}</th>' if numeric else
        f'<th scope="col">{esc(title)}</th>'
        for title, numeric in columns
    ]  # fmt: skip
    lines += ["</tr></thead>", "<tbody>"]
    for i, cells in enumerate(rows):
        bad = bool(failed and failed[i])
        lines.append(('<tr class="failed">' if bad else "<tr>") + "".join(cells) + "</tr>")
    lines += ["</tbody>", "</table>", "</div>"]
    return lines


def plain_table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """A small table that needs no sorting, every cell text (escaped here)."""
    lines = ["<table>", "<thead><tr>"]
    lines += [f'<th scope="col">{esc(title)}</th>' for title in head]
    lines += ["</tr></thead>", "<tbody>"]
    lines += ["<tr>" + "".join(text_cell(c) for c in row) + "</tr>" for row in rows]
    lines += ["</tbody>", "</table>"]
    return lines


def facts(items: Sequence[tuple[str, str]], code: Sequence[str] = ()) -> list[str]:
    """A definition list (provenance); the values of the keys in ``code`` set as code."""
    lines = ['<dl class="provenance">']
    for key, value in items:
        shown = f"<code>{esc(value)}</code>" if key in code else esc(value)
        lines.append(f"<dt>{esc(key)}</dt><dd>{shown}</dd>")
    lines.append("</dl>")
    return lines


def says(line: str) -> str:
    """The section's "what this says" line, generated by the caller from the data."""
    return f'<p class="says">What this says: {esc(line)}</p>'


def note(line: str) -> str:
    return f'<p class="note">{esc(line)}</p>'


def figure(content: str, caption: str) -> list[str]:
    """A figure: ``content`` an ``<svg>`` element (:func:`svg_figure`) or an ``<img>``
    (:func:`png_image`)."""
    return ["<figure>", content, f"<figcaption>{esc(caption)}</figcaption>", "</figure>"]


def png_image(data: bytes, alt: str) -> str:
    """A PNG inside the page (a ``data:`` URI: the page still needs nothing but itself)."""
    encoded = base64.b64encode(data).decode("ascii")
    return f'<img alt="{esc(alt)}" src="data:image/png;base64,{encoded}">'


def svg_figure(fig: Any, prefix: str) -> str:
    """A matplotlib figure as an inline ``<svg>``, its ids prefixed with ``prefix``."""
    from tunebench.reports.plots import svg_text  # matplotlib: only when drawing

    return svg_text(fig, prefix)


def page(title: str, body: Sequence[str]) -> str:
    """The whole page: head (style sheet inline), ``body``, the sort script."""
    lines = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{esc(title)}</title>",
        f"<style>{STYLE}</style>",
        "</head>",
        "<body>",
        *body,
        f"<script>{SCRIPT}</script>",
        "</body>",
        "</html>",
    ]
    return "\n".join(lines) + "\n"


def write_page(path: Path, text_: str) -> None:
    """A page written through a temporary file (never half-written)."""
    write_atomic(path, text_.encode("utf-8"))


def command_text(command: Sequence[str] | None) -> str:
    """The command line as a shell would take it (default ``sys.argv``), the program's name
    without its folder."""
    command = sys.argv if command is None else command
    program = Path(command[0]).name if command else "tunebench"
    return shlex.join(["tunebench" if program == "__main__.py" else program, *command[1:]])


def origin(created: str, command: Sequence[str] | None) -> list[tuple[str, str]]:
    """What every page says first: tunebench's version, the git commit, when, the command."""
    from tunebench.version import __version__

    commit = source_commit() or "unknown (not a git checkout)"
    return [
        ("tunebench", __version__),
        ("git commit", commit),
        ("created", f"{created} (UTC)"),
        ("command", command_text(command)),
    ]


ORIGIN_CODE = ("git commit", "command")


# --- the bench's page --------------------------------------------------------------------


def _base(key: str) -> str:
    """The metric a summary column is of: ``rms_p95`` -> ``rms``."""
    return key.removesuffix("_p95").removesuffix("_worst")


def column_title(title: str, key: str) -> str:
    """A column's title on the page: an error in µm (the terminal's wide table: m)."""
    return title.replace("(m)", "(µm)") if UNITS.get(_base(key)) == "m" else title


def _cell(key: str, value: Any) -> str:
    """A cell as a person reads it: an error in µm, three significant digits
    (:func:`~tunebench.display.fixed3`), a share in %; a Monte Carlo rate in % (three
    digits), a sample count whole. The exact value is the cell's ``data-value``."""
    if key == "samples":
        return str(int(value))
    if key.endswith("_rate"):
        return f"{100.0 * value:.3g}"
    if isinstance(value, (bool, np.bool_, str)) or value is None:
        return metric_cell(key, value)
    if UNITS.get(_base(key)) == "1":
        return metric_cell(_base(key), value)
    return three(1e6 * value if UNITS.get(_base(key)) == "m" else float(value))


def three(x: float) -> str:
    """Three significant digits: without an exponent where
    :func:`~tunebench.display.fixed3` writes one, else ``1.57e+06``."""
    return fixed3(x) if not math.isfinite(x) or x == 0 or 1e-3 <= abs(x) < 1e6 else f"{x:.2e}"


# The Monte Carlo page's columns: the medians and 95th percentiles of the two errors a person
# ranks by, the effort the limits judge (their medians), then the rates. The other medians
# are in table.csv.
MONTE_CARLO_LAYOUT = (
    ("Rms (m)", "rms"), ("rms p95 (m)", "rms_p95"), ("Max abs (m)", "max_abs"),
    ("max |e| p95 (m)", "max_abs_p95"), ("Max abs u demand (V)", "u_demand_max_abs"),
    ("Sat (%)", "sat_fraction"), ("u TV (V/s)", "u_tv"),
)  # fmt: skip


def page_layout(bench: Any) -> tuple[tuple[str, str], ...]:
    """The columns of ``bench``'s tables on the page (titles with units): Table 2's for a
    nominal bench, :data:`MONTE_CARLO_LAYOUT` and the rates for a Monte Carlo one."""
    layout = tuple(bench.layout)
    rates = tuple(column for column in layout if column[1].endswith("_rate") or
                  column[1] == "samples")  # fmt: skip
    if rates:
        layout = MONTE_CARLO_LAYOUT + rates
    return tuple((column_title(title, key), key) for title, key in layout)


def says_on_page(line: str) -> str:
    """A winners line for the page: the row sets that may not win counted, not listed (the
    Status column says why each is out)."""
    parts = line.split("; ")
    kept = [part for part in parts if " out: " not in part]
    out = len(parts) - len(kept)
    if out:
        kept.append(f"{out} row set{'s' if out > 1 else ''} out (the Status column says why)")
    return "; ".join(kept)


def scenario_files(summary: dict[str, Any]) -> list[str]:
    """A bench's scenarios as its ``summary.json`` records them: each file and its SHA-256,
    and (Monte Carlo) its sample count and seed."""
    monte_carlo = summary.get("monte_carlo")
    head = ["Scenario", "File", "SHA-256"] + (["Samples", "Sample seed"] if monte_carlo else [])
    rows = []
    for sc in summary["scenarios"]:
        cells = [sc["name"], sc["source"] or "-", sc["sha256"]]
        if monte_carlo:
            setup = monte_carlo[sc["name"]]
            drawn = bool(setup["uncertainty"]["draws"])  # else the seed draws nothing
            cells += [setup["samples"], setup["sample_seed"] if drawn else "-"]
        rows.append(cells)
    return plain_table(head, rows)


def _provenance(bench: BenchResult, summary: dict[str, Any], command: Sequence[str]) -> list[str]:
    lines = ['<section id="provenance">', "<h2>Where these numbers come from</h2>"]
    items = origin(summary["created"], command)
    items.insert(3, ("integrator", summary["integrator"].upper()))
    lines += facts(items, ORIGIN_CODE)
    lines += scenario_files(summary)
    names = set_names(bench.gain_sets)
    rows = [
        [gs["controller"], gains_name({"controller": gs["controller"], "gains": gs["label"]},
                                      names), gs["source"]]
        for gs in summary["gain_sets"]
    ]  # fmt: skip
    lines += plain_table(["Controller", "Gains", "Source"], rows)
    lines.append("</section>")
    return lines


def _table(bench: Any, ident: str, scenario: str, failures: list[str]) -> list[str]:
    """The scenario's rows as a sortable table in ``bench.layout``, then a Status column."""
    names = set_names(bench.gain_sets)
    columns = [("Controller", False), ("Gains", False)]
    layout = page_layout(bench)
    columns += [(title, True) for title, _ in layout] + [("Status", False)]
    rows, failed = [], []
    for i, (_, row) in enumerate(bench.table.iterrows()):
        if row["scenario"] != scenario:
            continue
        why = failures[i]
        cells = [text_cell(row["controller"]), text_cell(gains_name(row, names))]
        cells += [number_cell(_cell(key, row[key]), row[key]) for _, key in layout]
        cells.append(f'<td class="status">{esc(f"failed: {why}" if why else "ok")}</td>')
        rows.append(cells)
        failed.append(why)
    return table(ident, columns, rows, failed, kind="bench")


def _figure(name: str, content: str) -> list[str]:
    kind = name.split("-", 1)[0].removesuffix(".png")
    caption = f"{CAPTIONS[kind]}; " if kind in CAPTIONS else ""
    return figure(content, f"{caption}{name}")


def _folded(name: str, lines: list[str], fold: Collection[str]) -> list[str]:
    """A figure's lines, in a ``<details>`` when its kind is in ``fold``."""
    kind = name.split("-", 1)[0].removesuffix(".png")
    if kind not in fold:
        return lines
    what = CAPTIONS.get(kind, name).split(" (like")[0]
    summary = f"<summary>Figure {esc(name)}: {esc(what)}</summary>"
    return ["<details>", summary, *lines, "</details>"]


def drawn_figures(bench: BenchResult, prefix: str = "f") -> list[tuple[str, str]]:
    """(file name, ``<svg>``) of every figure of a live bench, each rendered before the next
    is drawn (a draw may redraw the figure of its kind drawn last)."""
    from tunebench.reports.plots import svg_text  # matplotlib: only when drawing

    return [
        (name, svg_text(draw(), f"{prefix}{i}-")) for i, (name, draw) in enumerate(bench.figures())
    ]


def saved_figures(bench: SavedBench) -> list[tuple[str, str]]:
    """(file name, ``<img>``) of every PNG a saved bench's run wrote."""
    return [(name, png_image(data, name)) for name, data in bench.figure_files()]


def bench_notes(summary: dict[str, Any]) -> list[str]:
    """What a bench's cells mean."""
    notes = [UNITS_NOTE + " Errors in µm, three significant digits; every digit in table.csv."]
    if "monte_carlo" in summary:
        notes.append(
            "Each metric cell is the median over the samples, the p95 columns their 95th"
            " percentile (table.csv also holds the worst). "
            + summary_note(summary["lost_fraction"]).split(". ", 1)[1]
        )
    return notes


def bench_sections(
    bench: Any,
    drawn: Sequence[tuple[str, str]],
    level: int = 2,
    prefix: str = "",
    fold: Collection[str] = (),
) -> list[str]:
    """Per scenario a section (heading ``<h{level}>``): its description, its table (id
    ``{prefix}table-{i}``), what the table says (the winner, who may not win) and its figures;
    then the figures of every scenario. ``bench``: a live bench or a
    :class:`~tunebench.reports.saved.SavedBench`; ``drawn``: (file name, figure element);
    ``fold``: the kinds of figure (:data:`CAPTIONS`' keys) each in a ``<details>`` a click
    opens (a long page's)."""
    from tunebench.reports.plots import file_stem

    monte_carlo = "monte_carlo" in bench.summary()
    wins = bench.winners()
    tests = bench.winner_tests()
    failures = bench.failures()
    h = f"h{level}"
    lines: list[str] = []
    placed: set[str] = set()
    for index, sc in enumerate(bench.scenarios):
        lines += [f'<section id="{prefix}scenario-{index}">', f"<{h}>{esc(sc.name)}</{h}>"]
        if sc.description:
            lines.append(f"<p>{esc(sc.description)}</p>")
        lines += _table(bench, f"{prefix}{table_id(index)}", sc.name, failures)
        line = says_on_page(wins[index]) + (" (medians)" if monte_carlo else "")
        line += f"; {tests[index]}" if tests[index] else ""
        lines.append(says(line))
        stem = file_stem(sc.name)
        for name, content in drawn:
            if name.removesuffix(".png").split("-", 1)[1:] == [stem]:
                lines += _folded(name, _figure(name, content), fold)
                placed.add(name)
        lines.append("</section>")
    rest = [(name, content) for name, content in drawn if name not in placed]
    if rest:
        lines += [f'<section id="{prefix}every-scenario">', f"<{h}>Every scenario</{h}>"]
        lines += [line for name, content in rest
                  for line in _folded(name, _figure(name, content), fold)]  # fmt: skip
        lines.append("</section>")
    return lines


def bench_html(
    bench: BenchResult, command: Sequence[str] | None = None, figures: bool = True
) -> str:
    """The page of a finished bench, nominal or Monte Carlo (see the module docstring).

    ``command``: the command line to record (default ``sys.argv``); ``figures``: draw them
    (a bench run without traces, ``--no-plots``, has none)."""
    summary = bench.summary()
    title = "tunebench bench" + (" (Monte Carlo)" if "monte_carlo" in summary else "")
    drawn = drawn_figures(bench) if figures else []
    lines = [f"<h1>{esc(title)}</h1>"]
    lines += _provenance(bench, summary, sys.argv if command is None else command)
    lines += [note(line) for line in bench_notes(summary)]
    lines += bench_sections(bench, drawn)
    return page(f"{title}, {bench.created}", lines)


def write_html(
    bench: BenchResult, path: Path, command: Sequence[str] | None = None, figures: bool = True
) -> None:
    """:func:`bench_html` written to ``path`` through a temporary file (never half-written)."""
    write_page(path, bench_html(bench, command, figures))
