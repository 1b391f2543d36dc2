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

import math
import shlex
import sys
from collections.abc import Sequence
from html import escape
from pathlib import Path
from typing import Any

import numpy as np

from tunebench.controllers.gains import write_atomic
from tunebench.display import text
from tunebench.reports.bench_result import BenchResult
from tunebench.reports.formats import UNITS_NOTE, gains_name, metric_cell, set_names
from tunebench.reports.robust import summary_note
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
td.status { font-weight: 600; }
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


def _e(value: Any) -> str:
    return escape(text(value) if isinstance(value, (str, Path)) else str(value))


def _exact(value: Any) -> str:
    """A number as ``data-value``: all its digits (``repr``), and the names JavaScript's
    ``Number`` and Python's ``float`` both read for inf and NaN."""
    if isinstance(value, (bool, np.bool_)):
        return "1" if value else "0"
    x = float(value)
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "Infinity" if x > 0 else "-Infinity"
    return repr(x)


def _cell(key: str, value: Any) -> str:
    """A cell as the terminal's wide table writes it: a metric by
    :func:`~tunebench.reports.formats.metric_cell`; a Monte Carlo rate in % (three digits),
    a sample count whole."""
    if key == "samples":
        return str(int(value))
    if key.endswith("_rate"):
        return f"{100.0 * value:.3g}"
    return metric_cell(key, value)


def _provenance(bench: BenchResult, summary: dict[str, Any], command: Sequence[str]) -> list[str]:
    commit = source_commit() or "unknown (not a git checkout)"
    shown = shlex.join([Path(command[0]).name if command else "tunebench", *command[1:]])
    lines = [
        '<section id="provenance">',
        "<h2>Where these numbers come from</h2>",
        '<dl class="provenance">',
        f"<dt>tunebench</dt><dd>{_e(summary['tunebench_version'])}</dd>",
        f"<dt>git commit</dt><dd><code>{_e(commit)}</code></dd>",
        f"<dt>created</dt><dd>{_e(summary['created'])} (UTC)</dd>",
        f"<dt>integrator</dt><dd>{_e(summary['integrator'].upper())}</dd>",
        f"<dt>command</dt><dd><code>{_e(shown)}</code></dd>",
        "</dl>",
    ]
    monte_carlo = summary.get("monte_carlo")
    head = ["Scenario", "File", "SHA-256"] + (["Samples", "Sample seed"] if monte_carlo else [])
    lines += ["<table>", "<thead><tr>"]
    lines += [f'<th scope="col">{title}</th>' for title in head]
    lines += ["</tr></thead>", "<tbody>"]
    for sc in summary["scenarios"]:
        cells = [_e(sc["name"]), _e(sc["source"] or "-"), f"<code>{_e(sc['sha256'])}</code>"]
        if monte_carlo:
            setup = monte_carlo[sc["name"]]
            drawn = bool(setup["uncertainty"]["draws"])  # else the seed draws nothing
            cells += [_e(setup["samples"]), _e(setup["sample_seed"]) if drawn else "-"]
        lines.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    lines += ["</tbody>", "</table>", "<table>", "<thead><tr>"]
    lines += [f'<th scope="col">{t}</th>' for t in ("Controller", "Gains", "Source")]
    lines += ["</tr></thead>", "<tbody>"]
    names = set_names(bench.gain_sets)
    for gs in summary["gain_sets"]:
        row = {"controller": gs["controller"], "gains": gs["label"]}
        cells = [_e(gs["controller"]), _e(gains_name(row, names)), _e(gs["source"])]
        lines.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    lines += ["</tbody>", "</table>", "</section>"]
    return lines


def _table(bench: BenchResult, index: int, scenario: str, failures: list[str]) -> list[str]:
    """The scenario's rows as a sortable table in ``bench.layout``, then a Status column."""
    table = bench.table
    names = set_names(bench.gain_sets)
    lines = ['<div class="wide">', f'<table id="{table_id(index)}" class="bench sortable">']
    lines.append("<thead><tr>")
    lines += ['<th scope="col">Controller</th>', '<th scope="col">Gains</th>']
    lines += [f'<th scope="col" class="num">{_e(title)}</th>' for title, _ in bench.layout]
    lines += ['<th scope="col">Status</th>', "</tr></thead>", "<tbody>"]
    for i, (_, row) in enumerate(table.iterrows()):
        if row["scenario"] != scenario:
            continue
        why = failures[i]
        cells = [f"<td>{_e(row['controller'])}</td>", f"<td>{_e(gains_name(row, names))}</td>"]
        cells += [
            f'<td class="num" data-value="{_exact(row[key])}">{_e(_cell(key, row[key]))}</td>'
            for _, key in bench.layout
        ]
        cells.append(f'<td class="status">{_e(f"failed: {why}" if why else "ok")}</td>')
        lines.append(('<tr class="failed">' if why else "<tr>") + "".join(cells) + "</tr>")
    lines += ["</tbody>", "</table>", "</div>"]
    return lines


def _figure(name: str, svg: str) -> list[str]:
    kind = name.split("-", 1)[0].removesuffix(".png")
    caption = f"{CAPTIONS[kind]}; " if kind in CAPTIONS else ""
    return ["<figure>", svg, f"<figcaption>{_e(caption)}{_e(name)}</figcaption>", "</figure>"]


def _figures(bench: BenchResult) -> list[tuple[str, str]]:
    """(file name, ``<svg>``) of every bench figure, each rendered before the next is drawn
    (a draw may redraw the figure of its kind drawn last)."""
    from tunebench.reports.plots import svg_text  # matplotlib: only when drawing

    return [(name, svg_text(draw(), f"f{i}-")) for i, (name, draw) in enumerate(bench.figures())]


def bench_html(
    bench: BenchResult, command: Sequence[str] | None = None, figures: bool = True
) -> str:
    """The page of a finished bench, nominal or Monte Carlo (see the module docstring).

    ``command``: the command line to record (default ``sys.argv``); ``figures``: draw them
    (a bench run without traces, ``--no-plots``, has none)."""
    from tunebench.reports.plots import file_stem

    summary = bench.summary()
    monte_carlo = "monte_carlo" in summary
    title = "tunebench bench" + (" (Monte Carlo)" if monte_carlo else "")
    drawn = _figures(bench) if figures else []
    wins = bench.winners()
    failures = bench.failures()
    lines = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_e(title)}, {_e(bench.created)}</title>",
        f"<style>{STYLE}</style>",
        "</head>",
        "<body>",
        f"<h1>{_e(title)}</h1>",
    ]
    lines += _provenance(bench, summary, sys.argv if command is None else command)
    notes = [UNITS_NOTE]
    if monte_carlo:
        notes.append(
            "On this page each metric cell is the median over the samples (table.csv also"
            " holds their 95th percentile and the worst). "
            + summary_note(summary["lost_fraction"]).split(". ", 1)[1]
        )
    lines += [f'<p class="note">{_e(note)}</p>' for note in notes]
    placed: set[str] = set()
    for index, sc in enumerate(bench.scenarios):
        lines += [f'<section id="scenario-{index}">', f"<h2>{_e(sc.name)}</h2>"]
        if sc.description:
            lines.append(f"<p>{_e(sc.description)}</p>")
        lines += _table(bench, index, sc.name, failures)
        says = wins[index] + (" (medians)" if monte_carlo else "")
        lines.append(f'<p class="says">What this says: {_e(says)}</p>')
        stem = file_stem(sc.name)
        for name, svg in drawn:
            if name.removesuffix(".png").split("-", 1)[1:] == [stem]:
                lines += _figure(name, svg)
                placed.add(name)
        lines.append("</section>")
    rest = [(name, svg) for name, svg in drawn if name not in placed]
    if rest:
        lines += ['<section id="every-scenario">', "<h2>Every scenario</h2>"]
        lines += [line for name, svg in rest for line in _figure(name, svg)]
        lines.append("</section>")
    lines += [f"<script>{SCRIPT}</script>", "</body>", "</html>"]
    return "\n".join(lines) + "\n"


def write_html(
    bench: BenchResult, path: Path, command: Sequence[str] | None = None, figures: bool = True
) -> None:
    """:func:`bench_html` written to ``path`` through a temporary file (never half-written)."""
    write_atomic(path, bench_html(bench, command, figures).encode("utf-8"))
