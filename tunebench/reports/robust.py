"""Monte Carlo summaries: many samples of one scenario x controller x gains -> one row.

    summarise(metrics, amplitudes) -> DataFrame, one row per (scenario, controller, gains)
    markdown_summary(summary, scenarios), rich_summary_tables(...): median [p95] tables

For every metric m of :data:`tunebench.sim.metrics.METRICS`: ``m`` = the median over the samples,
``m_p95`` (95th percentile) and ``m_worst`` (largest; for ``min``, the most negative error is
not "worse", so every metric is summarised the same way and read with its definition). Then
``samples``, ``diverged_rate`` (fraction of samples whose loop diverged) and ``lost_rate``
(fraction whose rms error exceeds ``lost_fraction`` of the reference amplitude, or diverged:
tracking lost) and ``over_limit_rate`` (fraction whose effort breaks a limit: the valve demand
above :data:`~tunebench.sim.metrics.DEFAULT_U_LIMIT` or the demand at the command limit in more
than :data:`~tunebench.sim.metrics.DEFAULT_MAX_SAT_FRACTION` of the steps; the tuner's and the
gate's limits, :func:`tunebench.sim.metrics.over_limits`). A diverged sample's metrics are
+inf, so they lift p95 and worst but leave the median alone unless half the samples failed.
:func:`disqualified` says which rows may not win, and why.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
from rich.markup import escape

from tunebench.reports.formats import Names, gains_name, metric_cell, row_set_table, wide_or_narrow
from tunebench.sim.metrics import (
    DEFAULT_LOST_FRACTION,
    DEFAULT_MAX_SAT_FRACTION,
    DEFAULT_U_LIMIT,
    METRICS,
    aggregate,
    lost_tracking,
    over_limits,
)

__all__ = [
    "DEFAULT_LOST_FRACTION",
    "NARROW_LAYOUT",
    "SUMMARY_KEYS",
    "SUMMARY_LAYOUT",
    "disqualified",
    "markdown_summary",
    "rich_summary_tables",
    "summarise",
    "summary_note",
    "worst_samples",
]

GROUP = ("scenario", "controller", "gains")
SUMMARY_KEYS: tuple[str, ...] = (
    *GROUP,
    *(f"{m}{suffix}" for m in METRICS for suffix in ("", "_p95", "_worst")),
    "samples",
    "diverged_rate",
    "lost_rate",
    "over_limit_rate",
)


def summarise(
    metrics: pd.DataFrame,
    amplitudes: dict[str, float],
    lost_fraction: float = DEFAULT_LOST_FRACTION,
) -> pd.DataFrame:
    """One row per (scenario, controller, gains) of a Monte Carlo metrics table.

    ``amplitudes``: scenario name -> reference amplitude (m), for the tracking-loss threshold.
    """
    if not lost_fraction > 0.0:
        raise ValueError(f"lost_fraction must be > 0, got {lost_fraction!r}")
    rows = []
    for key, group in metrics.groupby(list(GROUP), sort=False):
        row = dict(zip(GROUP, key, strict=True))
        for m in METRICS:
            v = group[m].to_numpy(dtype=float)
            row[m] = float(np.median(v))
            row[f"{m}_p95"] = aggregate(v, "p95")
            row[f"{m}_worst"] = aggregate(v, "worst")
        diverged = group["diverged"].to_numpy(dtype=bool)
        amplitude = amplitudes[row["scenario"]]
        lost = lost_tracking(diverged, group["rms"].to_numpy(), amplitude, lost_fraction)
        over = over_limits(group["u_demand_max_abs"].to_numpy(), group["sat_fraction"].to_numpy())
        row["samples"] = len(group)
        row["diverged_rate"] = float(diverged.mean())
        row["lost_rate"] = float(lost.mean())
        row["over_limit_rate"] = float(over.mean())
        rows.append(row)
    return pd.DataFrame(rows, columns=list(SUMMARY_KEYS))


# The Monte Carlo table: median [p95] of these, then the rates.
SUMMARY_LAYOUT: tuple[tuple[str, str], ...] = (
    ("Rms (m)", "rms"),
    ("Max abs (m)", "max_abs"),
    ("Std (m)", "std"),
    ("Max abs u demand (V)", "u_demand_max_abs"),
    ("Sat (%)", "sat_fraction"),
    ("u TV (V/s)", "u_tv"),
)
RATE_LAYOUT: tuple[tuple[str, str], ...] = (
    ("Lost (%)", "lost_rate"),
    ("Over (%)", "over_limit_rate"),
    ("Diverged (%)", "diverged_rate"),
    ("Samples", "samples"),
)
# Where the terminal is too narrow (80 columns): the error's median and p95 in µm as columns
# of their own, the valve demand's p95, the rates; the whole table is in table.csv/table.md.
NARROW_LAYOUT: tuple[tuple[str, str], ...] = (
    ("rms e\n(µm)", "rms"),
    ("p95", "rms_p95"),
    ("max |e|\n(µm)", "max_abs"),
    ("p95", "max_abs_p95"),
    ("|u dem.|\np95 (V)", "u_demand_max_abs_p95"),
    ("lost\n(%)", "lost_rate"),
    ("over\n(%)", "over_limit_rate"),
    ("n", "samples"),
)
SUMMARY_NOTE = (
    "Each cell: the median over the Monte Carlo samples [their 95th percentile]. Lost: the"
    " fraction of samples whose rms(e) exceeds {lost:g} % of the reference amplitude, or that"
    " diverged; Over: the fraction over the effort limits (|u demand| above {u_limit:g} V, or"
    " at the command limit in more than {sat:g} % of the steps); Diverged: the fraction that"
    " diverged (their metrics are inf). A row set that loses tracking or goes over the limits"
    " on any sample does not win."
)


def disqualified(summary: pd.DataFrame) -> pd.Series:
    """Per summary row, why it may not win ("" when it may): tracking lost (or diverged) or
    an effort limit broken on any sample, with the counts."""

    def why(row: pd.Series) -> str:
        n = int(row["samples"])
        parts = []
        if lost := round(row["lost_rate"] * n):
            diverged = round(row["diverged_rate"] * n)
            also = f" ({diverged} diverged)" if diverged else ""
            parts.append(f"lost tracking on {lost}/{n} samples{also}")
        if over := round(row["over_limit_rate"] * n):
            parts.append(f"over the limits on {over}/{n} samples")
        return ", ".join(parts)

    return summary.apply(why, axis=1).astype(str) if len(summary) else pd.Series(dtype=str)


def summary_note(lost_fraction: float = DEFAULT_LOST_FRACTION) -> str:
    """What the Monte Carlo table's cells and rates mean, with its limits."""
    return SUMMARY_NOTE.format(
        lost=100 * lost_fraction, u_limit=DEFAULT_U_LIMIT, sat=100 * DEFAULT_MAX_SAT_FRACTION
    )


def worst_samples(metrics: pd.DataFrame, metric: str = "rms") -> pd.DataFrame:
    """The row of the worst sample (largest ``metric``; a diverged one first) of every
    (scenario, controller, gains), in the order they first appear."""
    order = metrics.assign(_bad=~np.isfinite(metrics[metric].to_numpy(dtype=float)))
    order = order.sort_values(["_bad", metric], ascending=False, kind="stable")
    worst = order.groupby(list(GROUP), sort=False).head(1).drop(columns="_bad")
    return worst.loc[sorted(worst.index)]


def _number(key: str, value: float) -> str:
    return "inf" if math.isinf(value) else metric_cell(key, value)


def _rate(value: float) -> str:
    return f"{100.0 * value:.3g}"


def _cells(row: pd.Series | dict[str, Any]) -> list[str]:
    cells = [f"{_number(k, row[k])} [{_number(k, row[f'{k}_p95'])}]" for _, k in SUMMARY_LAYOUT]
    cells += [_rate(row[k]) for k in ("lost_rate", "over_limit_rate", "diverged_rate")]
    cells.append(str(int(row["samples"])))
    return cells


def _narrow_cells(row: pd.Series | dict[str, Any]) -> list[str]:
    cells = []
    for _, key in NARROW_LAYOUT:
        if key == "samples":
            cells.append(str(int(row[key])))
        elif key.endswith("_rate"):
            cells.append(_rate(row[key]))
        else:
            cells.append(metric_cell(key.removesuffix("_p95"), row[key], narrow=True))
    return cells


def markdown_summary(
    summary: pd.DataFrame,
    scenarios: Sequence[tuple[str, str]],
    wins: dict[str, str],
    lost_fraction: float = DEFAULT_LOST_FRACTION,
    names: Names | None = None,
) -> list[str]:
    """Markdown lines: per ``(name, description)`` scenario a table of median [p95] and the
    rates, one row per controller x gains (named by ``names``), and ``wins[name]``."""
    names = names or {}
    header = ["Controller", "Gains", *(t for t, _ in SUMMARY_LAYOUT), *(t for t, _ in RATE_LAYOUT)]
    lines = [summary_note(lost_fraction), ""]
    for name, description in scenarios:
        lines += [f"## {name}", ""] + ([description, ""] if description else [])
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "---|" * 2 + "---:|" * (len(header) - 2))
        for _, row in summary[summary["scenario"] == name].iterrows():
            gains = gains_name(row, names)
            lines.append("| " + " | ".join([row["controller"], gains, *_cells(row)]))
            lines[-1] += " |"
        lines += ["", f"Winner (median max abs error): {wins[name]}", ""]
    return lines


def rich_summary_tables(
    summary: pd.DataFrame,
    scenarios: Sequence[tuple[str, str]],
    names: Names | None = None,
    console: Any = None,
) -> tuple[list[Any], list[str]]:
    """The same tables for the terminal (rich); where one is wider than ``console``, all in
    :data:`NARROW_LAYOUT` with short row-set names. Returns the tables and the lines to print
    after them (:func:`tunebench.reports.formats.rich_tables`)."""
    return wide_or_narrow(
        lambda sc, row_names, narrow: _rich(summary, sc, row_names, narrow),
        scenarios,
        names or {},
        console,
    )


def _rich(summary: pd.DataFrame, scenario: tuple[str, str], names: Names, narrow: bool) -> Any:
    name, description = scenario
    table = row_set_table(
        f"{name}: {description}" if description else name,
        narrow,
        caption="median and 95th percentile over the samples"
        if narrow
        else "median \\[p95] over the samples",
    )
    layout = NARROW_LAYOUT if narrow else (*SUMMARY_LAYOUT, *RATE_LAYOUT)
    for title, _ in layout:
        table.add_column(title, justify="right", no_wrap=True)
    for _, row in summary[summary["scenario"] == name].iterrows():
        style = "red" if row["lost_rate"] > 0 or row["over_limit_rate"] > 0 else None
        gains = escape(gains_name(row, names))
        cells = _narrow_cells(row) if narrow else _cells(row)
        table.add_row(row["controller"], gains, *cells, style=style)
    return table
