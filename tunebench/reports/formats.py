"""How the reports write what they measured: a bench row, its tables, its files' formats.

- :data:`ROW_KEYS`: one row of the nominal bench (the columns of ``table.csv``, the keys of
  ``--format json``), and ``simulate``'s one row; :data:`SAMPLE_ROW_KEYS` with a Monte Carlo
  sample's index;
- Table 2's layout (:data:`TABLE_LAYOUT`) as rich tables for the terminal
  (:func:`rich_tables`) and as the Markdown of ``table.md`` (:func:`markdown_head`,
  :func:`markdown_layout`), read with :data:`UNITS_NOTE`;
- :func:`winners`: per scenario, who has the smallest max abs error and by what factor, and
  who may not win and why;
- :func:`table_csv` (floats with all their digits), :func:`records` and :func:`json_ready`
  (JSON has no inf: null), :func:`provenance` (``summary.json``'s scenario files and gain sets);
- the number formats of the cells and of the reproduction report: :func:`cell`, :func:`sci`,
  :func:`sig`, :func:`percent`.

Plain functions of a table (a DataFrame) and the scenarios. Which table a nominal or a Monte
Carlo bench passes them is :mod:`tunebench.reports.bench_result`'s business; the Monte Carlo
summary's own tables are :mod:`tunebench.reports.robust`'s. Apart from the bench because
``simulate`` and the reproduction report write in the same formats.
"""

from __future__ import annotations

import hashlib
import io
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from rich import box
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from tunebench.controllers.gains import GainSet
from tunebench.display import fits, fixed3, gains_kind, short_names, text
from tunebench.model.scenario import Scenario
from tunebench.outdir import json_ready  # one rule for every JSON file; re-exported here
from tunebench.sim.metrics import METRICS, UNITS
from tunebench.version import __version__

__all__ = [
    "NARROW_LAYOUT",
    "ROW_KEYS",
    "SAMPLE_ROW_KEYS",
    "TABLE_LAYOUT",
    "UNITS_NOTE",
    "cell",
    "describe",
    "gains_name",
    "json_ready",
    "markdown_head",
    "markdown_layout",
    "metric_cell",
    "percent",
    "provenance",
    "records",
    "rich_tables",
    "sci",
    "set_names",
    "sig",
    "table_csv",
    "winners",
]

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
# One Monte Carlo loop: the sample's index after the identification.
SAMPLE_ROW_KEYS: tuple[str, ...] = (*ROW_KEYS[:3], "sample", *ROW_KEYS[3:])
# Table 2's layout (Max .. Peak to peak), then what the paper leaves out: (column title with
# its unit, metric). Our "Rms" is the root mean square; the paper's "Rms" column holds the
# standard deviation, our "Std". Every number of a column in one format (see _FORMATS).
TABLE_LAYOUT: tuple[tuple[str, str], ...] = (
    ("Max (m)", "max"),
    ("Min (m)", "min"),
    ("Mean (m)", "mean"),
    ("Rms (m)", "rms"),
    ("Peak to peak (m)", "peak_to_peak"),
    ("Std (m)", "std"),
    ("Max abs (m)", "max_abs"),
    ("Max abs u (V)", "u_max_abs"),
    ("Max abs u demand (V)", "u_demand_max_abs"),
    ("Sat (%)", "sat_fraction"),
    ("u TV (V/s)", "u_tv"),
    ("Diverged", "diverged"),
)
# The same table where the terminal is too narrow for it (80 columns): what a person reads
# first, the error in micrometres; the whole table is in table.csv and table.md.
NARROW_LAYOUT: tuple[tuple[str, str], ...] = (
    ("max |e|\n(µm)", "max_abs"),
    ("rms e\n(µm)", "rms"),
    ("std e\n(µm)", "std"),
    ("max |u|\n(V)", "u_max_abs"),
    ("sat\n(%)", "sat_fraction"),
    ("u TV\n(V/s)", "u_tv"),
    ("diverged", "diverged"),
)
UNITS_NOTE = (
    "Error e = x_p - x_d, valve input u. Rms is sqrt(mean(e^2)); the paper's Table 2 column"
    ' "Rms" holds the standard deviation, so compare it with Std. u demand: what the controller'
    " asked for, before the command limit; Sat: the share of steps at that limit; u TV: total"
    " variation of the applied input per second (chattering)."
)


# --- numbers -----------------------------------------------------------------------------


def sci(x: float) -> str:
    """Four significant digits, scientific: ``1.688e-04``."""
    return f"{x:.3e}"


def sig(x: float) -> str:
    """Three significant digits: a ratio, a frequency."""
    return f"{x:.3g}"


def percent(x: float) -> str:
    """A fraction as a percentage with two decimals: ``48.33 %``."""
    return f"{100.0 * x:.2f} %"


def cell(value: Any) -> str:
    """A table cell: yes/no, a text ("-" when empty), "-" for NaN, else :func:`sci`."""
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, str):
        return value or "-"
    if isinstance(value, (float, np.floating)) and math.isnan(value):
        return "-"
    return sci(value)


def metric_cell(key: str, value: Any, narrow: bool = False) -> str:
    """A metric's cell in the unit of its column's title: a share in % (two decimals), else
    :func:`cell` (four digits, in :data:`~tunebench.sim.metrics.UNITS`) or, ``narrow``,
    :func:`fixed3` (an error in µm)."""
    if isinstance(value, (bool, np.bool_, str)) or value is None:
        return cell(value)
    unit = UNITS.get(key, "")
    if unit == "1":
        return "-" if math.isnan(value) else f"{100.0 * value:.2f}"
    if not narrow:
        return cell(value)
    return fixed3(1e6 * value if unit == "m" else value)


# --- who wins ----------------------------------------------------------------------------


def describe(gs: GainSet) -> str:
    """What a row set's gains are (:func:`tunebench.display.gains_kind`) when they come from a
    file; else its label ("paper" for the controller's defaults, or a caller's own name)."""
    return gains_kind(gs.path, gs.provenance) if gs.path else gs.label


Names = dict[tuple[str, str], str]  # (controller, label) -> what its gains are (describe)


def set_names(gain_sets: Sequence[GainSet]) -> Names:
    """Each row set's :func:`describe`, by (controller, label): the key of a table's rows."""
    return {(gs.controller, gs.label): describe(gs) for gs in gain_sets}


def gains_name(row: pd.Series | dict[str, Any], names: Names | None = None) -> str:
    """A table row's gains as ``names`` calls them (:func:`set_names`), else its label."""
    return (names or {}).get((row["controller"], row["gains"]), str(row["gains"]))


def _row_name(row: pd.Series | dict[str, Any], names: Names | None = None) -> str:
    return f"{row['controller']} ({gains_name(row, names)})"


def winners(table: pd.DataFrame, metric: str = "max_abs", names: Names | None = None) -> list[str]:
    """Per scenario, one line: who has the smallest ``metric`` and by what factor; a row set
    is named by its controller and ``names`` (:func:`set_names`), else its label.

    A diverged row does not win. With a column ``out`` (a Monte Carlo summary's: why a row
    set may not win, "" when it may; :func:`tunebench.reports.robust.disqualified`) a row with a
    reason is out of the running too and the line says why; when every row is out, the line
    says so and names the least bad: the fewest samples lost (``lost_rate``), then the fewest
    over the limits (``over_limit_rate``), then the smallest ``metric``.
    """
    lines = []
    for scenario, rows in table.groupby("scenario", sort=False):
        reasons = rows["out"] if "out" in rows else pd.Series("", index=rows.index)
        running = ~rows["diverged"] & (reasons == "")
        ok = rows[running].sort_values(metric, kind="stable")
        diverged = [_row_name(r, names) for _, r in rows[rows["diverged"]].iterrows()]
        tail = f"; diverged: {', '.join(diverged)}" if diverged else ""
        out = [f"{_row_name(r, names)} out: {why}" for (_, r), why in zip(
            rows.iterrows(), reasons, strict=True) if why and not r["diverged"]]  # fmt: skip
        tail += f"; {'; '.join(out)}" if out else ""
        if ok.empty and out:
            order = [c for c in ("lost_rate", "over_limit_rate") if c in rows] + [metric]
            least = rows.sort_values(order, kind="stable").iloc[0]
            lines.append(
                f"{scenario}: no gain set wins: each loses tracking or breaks a limit on some"
                f" sample; least bad {_row_name(least, names)} ({least['out']}){tail}"
            )
            continue
        if ok.empty:
            lines.append(f"{scenario}: every run diverged{tail}")
            continue
        best = ok.iloc[0]
        value = f"{best[metric]:.3e}{_unit(metric)}"
        head = f"{scenario}: {_row_name(best, names)} wins, {metric} = {value}"
        others = [
            f"{_ratio(r[metric], best[metric])} below {_row_name(r, names)}"
            for _, r in ok.iloc[1:].iterrows()
        ]
        lines.append(head + (" - " + ", ".join(others) if others else "") + tail)
    return lines


def _unit(metric: str) -> str:
    unit = UNITS.get(metric, "1")
    return "" if unit == "1" else f" {unit}"


def _ratio(value: float, best: float) -> str:
    return "inf x" if best == 0.0 else f"{value / best:.3g}x"


# --- Table 2's layout: the terminal and Markdown ---------------------------------------------


def rich_tables(
    scenarios: Sequence[Scenario],
    table: pd.DataFrame,
    names: Names | None = None,
    console: Console | None = None,
) -> tuple[list[Table], list[str]]:
    """One rich table per scenario, rows = row sets (named by ``names``, :func:`set_names`),
    columns :data:`TABLE_LAYOUT`; where one is wider than ``console``, every table in
    :data:`NARROW_LAYOUT` with the short names of :func:`short_names`. Returns the tables and
    the lines to print after them (the short names' legend; none for the wide tables)."""
    return wide_or_narrow(
        lambda sc, row_names, narrow: _table(
            sc, table, row_names, NARROW_LAYOUT if narrow else TABLE_LAYOUT, narrow
        ),
        scenarios,
        names or {},
        console,
    )


def wide_or_narrow(
    build: Callable[[Any, Names, bool], Table],
    items: Sequence[Any],
    names: Names,
    console: Console | None,
) -> tuple[list[Table], list[str]]:
    """``build(item, names, narrow=False)`` for every item; where one of those is wider than
    ``console``, every one narrow with the short names of :func:`short_names`. Returns the
    tables and the lines to print after them (the short names' legend; none when wide)."""
    wide = [build(item, names, False) for item in items]
    if console is None or all(fits(console, t) for t in wide):
        return wide, []
    short, legend = short_names(names)
    narrow = [build(item, short, True) for item in items]
    return narrow, [*legend, "The whole table, all digits: table.csv and table.md."]


def row_set_table(title: str, narrow: bool, caption: str | None = None) -> Table:
    """A terminal table of row sets, its Controller and Gains columns added (the caller adds
    the rest): narrow, it drops the padding at its edges and between empty cells."""
    out = Table(
        title=title,
        box=box.SIMPLE_HEAD,
        padding=(0, 1),
        collapse_padding=narrow,
        pad_edge=not narrow,
        title_justify="left",
        caption=caption,
    )
    out.add_column("Controller", no_wrap=True)
    out.add_column("Gains", no_wrap=True)
    return out


def _table(
    sc: Scenario,
    table: pd.DataFrame,
    names: Names,
    layout: Sequence[tuple[str, str]],
    narrow: bool,
) -> Table:
    out = row_set_table(f"{sc.name}: {sc.description}" if sc.description else sc.name, narrow)
    for title, _ in layout:
        out.add_column(title, justify="right", no_wrap=True)
    for _, row in table[table["scenario"] == sc.name].iterrows():
        cells = [metric_cell(key, row[key], narrow) for _, key in layout]
        style = "red" if row["diverged"] else None
        out.add_row(row["controller"], escape(gains_name(row, names)), *cells, style=style)
    return out


def markdown_head(title: str, created: str) -> list[str]:
    """The first lines of ``table.md``: the title, where the numbers come from, their units."""
    return [title, "", f"tunebench {__version__}, {created}, integrator RK4. {UNITS_NOTE}", ""]


def markdown_layout(
    scenarios: Sequence[Scenario],
    table: pd.DataFrame,
    wins: dict[str, str],
    names: Names | None = None,
) -> list[str]:
    """Markdown lines: per scenario a table in :data:`TABLE_LAYOUT` (row sets named by
    ``names``), then ``wins[name]``."""
    names = names or {}
    lines = []
    for sc in scenarios:
        rows = table[table["scenario"] == sc.name]
        lines += [f"## {sc.name}", ""]
        if sc.description:
            lines += [sc.description, ""]
        header = ["Controller", "Gains", *(title for title, _ in TABLE_LAYOUT)]
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "---|" * 2 + "---:|" * len(TABLE_LAYOUT))
        for _, row in rows.iterrows():
            cells = [
                row["controller"],
                names.get((row["controller"], row["gains"]), str(row["gains"])),
            ]
            cells += [metric_cell(key, row[key]) for _, key in TABLE_LAYOUT]
            lines.append("| " + " | ".join(cells) + " |")
        lines += ["", f"Winner (max abs error): {wins[sc.name]}", ""]
    return lines


# --- CSV and JSON ------------------------------------------------------------------------


def table_csv(table: pd.DataFrame) -> str:
    """The long table as CSV; floats keep all their digits (``repr``)."""
    buf = io.StringIO()
    table.to_csv(buf, index=False)
    return buf.getvalue()


def records(table: pd.DataFrame, keys: Sequence[str] = ROW_KEYS) -> list[dict[str, Any]]:
    """The rows as JSON-ready dicts with ``keys`` (default :data:`ROW_KEYS`; inf -> None)."""
    return [{key: json_ready(row[key]) for key in keys} for row in table.to_dict(orient="records")]


def provenance(scenarios: Sequence[Scenario], gain_sets: Sequence[GainSet]) -> dict[str, Any]:
    """``summary.json``'s ``scenarios`` (each file's text and SHA-256) and ``gain_sets`` (each
    with its source and provenance), in that order."""
    files = []
    for sc in scenarios:
        toml = Path(sc.source).read_text(encoding="utf-8") if sc.source else ""
        files.append(
            {
                "name": sc.name,
                "source": text(sc.source),
                "sha256": hashlib.sha256(toml.encode()).hexdigest(),
                "toml": toml,
            }
        )
    sets = [
        {
            "controller": gs.controller,
            "label": gs.label,
            "source": text(gs.path) if gs.path else "paper (the controller's defaults)",
            "gains": gs.gains,
            "provenance": gs.provenance,
        }
        for gs in gain_sets
    ]
    return {"scenarios": files, "gain_sets": sets}
