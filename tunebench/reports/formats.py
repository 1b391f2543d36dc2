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
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from rich import box
from rich.table import Table

from tunebench.controllers.gains import GainSet
from tunebench.display import text
from tunebench.model.scenario import Scenario
from tunebench.outdir import json_ready  # one rule for every JSON file; re-exported here
from tunebench.sim.metrics import METRICS
from tunebench.version import __version__

__all__ = [
    "ROW_KEYS",
    "SAMPLE_ROW_KEYS",
    "TABLE_LAYOUT",
    "UNITS_NOTE",
    "cell",
    "json_ready",
    "markdown_head",
    "markdown_layout",
    "percent",
    "provenance",
    "records",
    "rich_tables",
    "sci",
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
UNITS_NOTE = (
    "Error e = x_p - x_d in m, valve input u in V. Rms is sqrt(mean(e^2)); the paper's Table 2"
    ' column "Rms" holds the standard deviation, so compare it with Std. u demand: what the'
    " controller asked for, before the command limit; Sat: fraction of steps at that limit;"
    " u TV: total variation of the applied input per second (chattering)."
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


# --- who wins ----------------------------------------------------------------------------


def _row_name(row: pd.Series | dict[str, Any]) -> str:
    return f"{row['controller']} ({row['gains']})"


def winners(table: pd.DataFrame, metric: str = "max_abs") -> list[str]:
    """Per scenario, one line: who has the smallest ``metric`` and by what factor.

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
        diverged = [_row_name(r) for _, r in rows[rows["diverged"]].iterrows()]
        tail = f"; diverged: {', '.join(diverged)}" if diverged else ""
        out = [f"{_row_name(r)} out: {why}" for (_, r), why in zip(
            rows.iterrows(), reasons, strict=True) if why and not r["diverged"]]  # fmt: skip
        tail += f"; {'; '.join(out)}" if out else ""
        if ok.empty and out:
            order = [c for c in ("lost_rate", "over_limit_rate") if c in rows] + [metric]
            least = rows.sort_values(order, kind="stable").iloc[0]
            lines.append(
                f"{scenario}: no gain set wins: each loses tracking or breaks a limit on some"
                f" sample; least bad {_row_name(least)} ({least['out']}){tail}"
            )
            continue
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


# --- Table 2's layout: the terminal and Markdown ---------------------------------------------


def rich_tables(scenarios: Sequence[Scenario], table: pd.DataFrame) -> list[Table]:
    """One rich table per scenario, rows = row sets, columns :data:`TABLE_LAYOUT`."""
    tables = []
    for sc in scenarios:
        rows = table[table["scenario"] == sc.name]
        out = Table(
            title=f"{sc.name}: {sc.description}" if sc.description else sc.name,
            box=box.SIMPLE_HEAD,
            padding=(0, 1),
            title_justify="left",
        )
        out.add_column("Controller", no_wrap=True)
        out.add_column("Gains", no_wrap=True)
        for title, _ in TABLE_LAYOUT:
            out.add_column(title, justify="right", no_wrap=True)
        for _, row in rows.iterrows():
            cells = [cell(row[key]) for _, key in TABLE_LAYOUT]
            style = "red" if row["diverged"] else None
            out.add_row(row["controller"], str(row["gains"]), *cells, style=style)
        tables.append(out)
    return tables


def markdown_head(title: str, created: str) -> list[str]:
    """The first lines of ``table.md``: the title, where the numbers come from, their units."""
    return [title, "", f"tunebench {__version__}, {created}, integrator RK4. {UNITS_NOTE}", ""]


def markdown_layout(
    scenarios: Sequence[Scenario], table: pd.DataFrame, wins: dict[str, str]
) -> list[str]:
    """Markdown lines: per scenario a table in :data:`TABLE_LAYOUT`, then ``wins[name]``."""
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
            cells = [row["controller"], str(row["gains"])]
            cells += [cell(row[key]) for _, key in TABLE_LAYOUT]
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
