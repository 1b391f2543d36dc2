"""A finished bench, what ran and what came out, and what its writers ask of it.

:class:`Bench` (the nominal bench: one loop per scenario x gain set, traced for the figures)
and :class:`MonteCarloBench` (every sample of every scenario, summarised per row set) answer
one interface, :class:`BenchResult`: their table and its keys, the CSV files, the Markdown of
``table.md``, the rich tables and winners lines of ``--format table``, the figures and
``summary.json``. The writers and printers of :mod:`tunebench.reports.bench` ask only that,
so neither asks which bench it has. Apart from :mod:`tunebench.reports.bench` (which plans,
runs and writes them) so that each module stays one concept and under 500 lines.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np
import pandas as pd
from rich.console import Console
from rich.table import Table

from tunebench.controllers.gains import GainSet
from tunebench.model.scenario import Scenario
from tunebench.reports import formats
from tunebench.reports.formats import (
    ROW_KEYS,
    SAMPLE_ROW_KEYS,
    TABLE_LAYOUT,
    UNITS_NOTE,
    json_ready,
    markdown_head,
    markdown_layout,
    provenance,
    records,
    set_names,
)
from tunebench.reports.preflight import TRACE_EVERY
from tunebench.reports.robust import (
    RATE_LAYOUT,
    SUMMARY_KEYS,
    disqualified,
    markdown_summary,
    rich_summary_tables,
    summarise,
    summary_note,
)
from tunebench.sim.batch import Result
from tunebench.sim.metrics import wilcoxon_less
from tunebench.version import __version__

__all__ = ["Bench", "BenchResult", "Figures", "MonteCarloBench"]

Figures = list[tuple[str, Callable[[], Any]]]  # (file name, draw the figure)


class BenchResult(Protocol):
    """What the writers and printers ask of a finished bench, nominal or Monte Carlo."""

    scenarios: list[Scenario]
    gain_sets: list[GainSet]
    created: str  # ISO 8601, UTC
    layout: ClassVar[tuple[tuple[str, str], ...]]  # the table's columns a page shows

    @property
    def table(self) -> pd.DataFrame:
        """One row per scenario x gain set: ``table.csv``, ``--format csv``."""

    def failures(self) -> list[str]:
        """Per table row, why its run failed ("" when it did not): what the HTML page marks."""

    @property
    def keys(self) -> tuple[str, ...]:
        """The table's columns, the keys of ``--format json``."""

    def csv_files(self) -> list[tuple[str, pd.DataFrame]]:
        """(file name, table) of every CSV file the bench writes."""

    def winners(self) -> list[str]:
        """Per scenario, one line: who wins (:func:`~tunebench.reports.formats.winners`)."""

    def winner_tests(self) -> list[str]:
        """Per scenario, how sure the win is ("" where no test applies): the page adds it to
        the winners line (:func:`monte_carlo_tests`)."""

    def markdown(self) -> str:
        """``table.md``, ``--format markdown``."""

    def rich_tables(self, console: Console | None = None) -> tuple[list[Table], list[str]]:
        """The tables ``--format table`` prints, one per scenario, narrow where ``console`` is
        (:func:`~tunebench.reports.formats.rich_tables`), and the lines that follow them."""

    def print_tables(self, console: Console) -> None:
        """``--format table``: the rich tables, what their cells mean, who wins."""

    def figures(self) -> Figures:
        """(file name, drawing function) of every figure, drawn lazily one by one."""

    def summary(self, files: Sequence[Path] = ()) -> dict[str, Any]:
        """``summary.json``: where every number came from; ``files``: what the run wrote."""


def _summary(
    bench: BenchResult, setup: dict[str, Any], rows: dict[str, Any], files: Sequence[Path]
) -> dict[str, Any]:
    """``summary.json`` of either bench: version, date, integrator, ``setup``, the scenario
    files and gain sets, who wins, ``rows``, the files written."""
    return json_ready(
        {
            "tunebench_version": __version__,
            "created": bench.created,
            "integrator": "rk4",
            **setup,
            **provenance(bench.scenarios, bench.gain_sets),
            "winners": bench.winners(),
            **rows,
            "files": [p.name for p in files],
        }
    )


def _redraw() -> Callable[[str, Callable[[Any], Any]], Any]:
    """``again(kind, draw)``: ``draw(into)``, ``into`` the figure of that kind drawn last (None
    at first): the figures of one kind (one per scenario, the same panels) are drawn into one
    figure, so each must be rendered before the next is drawn."""
    last: dict[str, Any] = {}  # kind -> the figure drawn last

    def again(kind: str, draw: Callable[[Any], Any]) -> Any:
        last[kind] = draw(last.get(kind))
        return last[kind]

    return again


@dataclasses.dataclass
class Bench:
    """A finished bench: what ran (scenarios x gain sets, scenario-major) and what came out."""

    scenarios: list[Scenario]
    gain_sets: list[GainSet]
    result: Result
    created: str  # ISO 8601, UTC
    keys: ClassVar[tuple[str, ...]] = ROW_KEYS
    layout: ClassVar[tuple[tuple[str, str], ...]] = TABLE_LAYOUT

    @property
    def table(self) -> pd.DataFrame:
        """The long table, columns :data:`~tunebench.reports.formats.ROW_KEYS`, row i = batch
        member i."""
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

    def csv_files(self) -> list[tuple[str, pd.DataFrame]]:
        return [("table.csv", self.table)]

    def failures(self) -> list[str]:
        return diverged_reasons(self.table)

    def winners(self) -> list[str]:
        return formats.winners(self.table, names=set_names(self.gain_sets))

    def winner_tests(self) -> list[str]:
        """No test ("" per scenario): one run a row set, no samples to test a win on."""
        return ["" for _ in self.scenarios]

    def markdown(self) -> str:
        wins = dict(zip([sc.name for sc in self.scenarios], self.winners(), strict=True))
        head = markdown_head("# tunebench bench", self.created)
        names = set_names(self.gain_sets)
        return "\n".join(head + markdown_layout(self.scenarios, self.table, wins, names))

    def rich_tables(self, console: Console | None = None) -> tuple[list[Table], list[str]]:
        return formats.rich_tables(self.scenarios, self.table, set_names(self.gain_sets), console)

    def print_tables(self, console: Console) -> None:
        tables, legend = self.rich_tables(console)
        for table in tables:
            console.print(table)
        for line in legend:
            console.print(line, markup=False, highlight=False)
        console.print(UNITS_NOTE)
        for line in self.winners():
            console.print(line, markup=False, highlight=False)

    def figures(self) -> Figures:
        """``tracking.png``, then per scenario ``error-*.png`` and ``zoom-*.png``."""
        from tunebench.reports import plots  # matplotlib is slow to import; only when needed

        again = _redraw()
        rows = functools.cache(self.rows)  # each trace a DataFrame once, not once per figure
        figures: Figures = [
            (
                "tracking.png",
                lambda: plots.tracking_figure([(s.name, rows(s.name)) for s in self.scenarios]),
            )
        ]
        for sc in self.scenarios:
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

    def summary(self, files: Sequence[Path] = ()) -> dict[str, Any]:
        """The rows as ``runs``, each with the gains it resolved to."""
        runs = []
        for member, row in zip(self.result.members, records(self.table), strict=True):
            ctrl = member.controller
            runs.append(
                {**row, "resolved_gains": ctrl.resolve(member.gains, member.scenario.model)}
            )
        return _summary(self, {"trace_every": TRACE_EVERY}, {"runs": runs}, files)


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
    keys: ClassVar[tuple[str, ...]] = SUMMARY_KEYS
    # Table 2's columns (the medians; a diverged flag has no median) and the rates.
    layout: ClassVar[tuple[tuple[str, str], ...]] = (
        *(column for column in TABLE_LAYOUT if column[1] != "diverged"),
        *RATE_LAYOUT,
    )

    @property
    def samples(self) -> pd.DataFrame:
        """One row per loop: :data:`~tunebench.reports.formats.SAMPLE_ROW_KEYS`."""
        return self.result.metrics[list(SAMPLE_ROW_KEYS)]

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

    def draws(self, sc: Scenario) -> int:
        """How many samples of ``sc`` each row set ran on."""
        return sum(m.scenario.name == sc.name for m in self.result.members) // len(self.gain_sets)

    def csv_files(self) -> list[tuple[str, pd.DataFrame]]:
        return [("table.csv", self.table), ("samples.csv", self.samples)]

    def failures(self) -> list[str]:
        return monte_carlo_failures(self.table, self.nominal)

    def winners(self) -> list[str]:
        return monte_carlo_winners(self.table, self.nominal, set_names(self.gain_sets))

    def winner_tests(self) -> list[str]:
        names = set_names(self.gain_sets)
        return monte_carlo_tests(self.table, self.samples, self.nominal, names)

    def nominal(self, scenario: str) -> bool:
        """True when ``scenario`` ran as itself (no ``[uncertainty]``), not as samples."""
        return all(m.scenario.sample < 0 for m in self.result.members
                   if m.scenario.name == scenario)  # fmt: skip

    def markdown(self) -> str:
        wins = dict(zip([sc.name for sc in self.scenarios], self.winners(), strict=True))
        lines = markdown_head("# tunebench bench (Monte Carlo)", self.created)
        for sc in self.scenarios:
            lines.append(
                f"- {sc.name}: the nominal scenario (no [uncertainty])"
                if self.nominal(sc.name)
                else f"- {sc.name}: {self.draws(sc)} samples of its [uncertainty],"
                f" seed {sc.draw_seed(self.sample_seed)}."
            )
        lines.append("")
        pairs = [(sc.name, sc.description) for sc in self.scenarios]
        names = set_names(self.gain_sets)
        return "\n".join(
            lines + markdown_summary(self.table, pairs, wins, self.lost_fraction, names)
        )

    def rich_tables(self, console: Console | None = None) -> tuple[list[Table], list[str]]:
        pairs = [(sc.name, sc.description) for sc in self.scenarios]
        return rich_summary_tables(self.table, pairs, set_names(self.gain_sets), console)

    def print_tables(self, console: Console) -> None:
        tables, legend = self.rich_tables(console)
        for table in tables:
            console.print(table)
        for line in legend:
            console.print(line, markup=False, highlight=False)
        note = summary_note(self.lost_fraction)
        console.print(UNITS_NOTE, note, markup=False, highlight=False)
        for line in self.winners():
            console.print(line + " (medians)", markup=False, highlight=False)

    def figures(self) -> Figures:
        """Per scenario ``box-*.png`` (rms over the samples) and ``worst-*.png`` (the error of
        each row set's worst sample)."""
        from tunebench.reports import plots  # matplotlib is slow to import; only when needed

        again = _redraw()
        figures: Figures = []
        for sc in self.scenarios:
            stem = plots.file_stem(sc.name)
            figures.append(
                (f"box-{stem}.png",
                 lambda sc=sc: plots.box_figure(sc.name, self.rms_boxes(sc.name), "rms"))
            )  # fmt: skip
            figures.append(
                (f"worst-{stem}.png",
                 lambda sc=sc: again("error", lambda into: plots.error_figure(
                     sc.name, self.worst_rows(sc.name), into)))
            )  # fmt: skip
        return figures

    def summary(self, files: Sequence[Path] = ()) -> dict[str, Any]:
        """The Monte Carlo set-up of each scenario, then the summary rows as ``rows``."""
        monte_carlo = {
            sc.name: {
                "samples": self.draws(sc),
                "sample_seed": sc.draw_seed(self.sample_seed),
                "uncertainty": sc.uncertainty.describe(),
            }
            for sc in self.scenarios
        }
        setup = {"monte_carlo": monte_carlo, "lost_fraction": self.lost_fraction}
        return _summary(self, setup, {"rows": records(self.table, SUMMARY_KEYS)}, files)


# --- why a row may not win, from its table alone (a bench read back from its files too) ----


def diverged_reasons(table: pd.DataFrame) -> list[str]:
    """Per row of a nominal bench's table: when and why it diverged (the bound it crossed),
    or "" for a run that did not."""
    return [
        f"diverged at t = {row['diverged_t']:.6g} s ({row['diverged_reason']})"
        if row["diverged"]
        else ""
        for _, row in table.iterrows()
    ]


def monte_carlo_failures(table: pd.DataFrame, nominal: Callable[[str], bool]) -> list[str]:
    """Per row of a Monte Carlo summary: the median loop diverged, or, on a scenario run as
    samples (``nominal(name)`` False), the row set lost tracking or broke an effort limit on
    some sample: why it may not win (:func:`~tunebench.reports.robust.disqualified`)."""
    reasons = []
    for (_, row), why in zip(table.iterrows(), disqualified(table), strict=True):
        parts = [] if np.isfinite(row["max_abs"]) else ["diverged (the median loop)"]
        parts += [why] if why and not nominal(row["scenario"]) else []
        reasons.append(", ".join(parts))
    return reasons


def monte_carlo_winners(
    table: pd.DataFrame, nominal: Callable[[str], bool], names: formats.Names
) -> list[str]:
    """On the medians, ``diverged`` = the median loop diverged; a row set that loses
    tracking or breaks an effort limit on any sample is out
    (:func:`~tunebench.reports.robust.disqualified`), on a scenario run as samples (a
    nominal one, no ``[uncertainty]``, ranks as the nominal bench does)."""
    return formats.winners(_ranked(table, nominal), names=names)


def _ranked(table: pd.DataFrame, nominal: Callable[[str], bool]) -> pd.DataFrame:
    """A Monte Carlo summary with the columns :func:`~tunebench.reports.formats.winners`
    ranks by: ``diverged`` (the median loop) and ``out`` (why a row set may not win)."""
    drawn = table["scenario"].map(lambda name: not nominal(name))
    out = disqualified(table).where(drawn.to_numpy(), "")  # a nominal scenario: as before
    return table.assign(diverged=~np.isfinite(table["max_abs"].to_numpy(dtype=float)), out=out)


def monte_carlo_tests(
    table: pd.DataFrame,
    samples: pd.DataFrame,
    nominal: Callable[[str], bool],
    names: formats.Names,
    metric: str = "max_abs",
) -> list[str]:
    """Per scenario, how sure the win is: the one-sided paired Wilcoxon p-value that the
    winner's ``metric`` is below the runner-up's over the same samples
    (:func:`~tunebench.sim.metrics.wilcoxon_less`); "" where fewer than two row sets may win
    or the scenario ran as itself."""
    ranked = _ranked(table, nominal)
    lines = []
    for scenario, rows in ranked.groupby("scenario", sort=False):
        ok = rows[~rows["diverged"] & (rows["out"] == "")].sort_values(metric, kind="stable")
        if nominal(scenario) or len(ok) < 2:
            lines.append("")
            continue
        on = samples[samples["scenario"] == scenario]
        pair = []
        for _, row in ok.iloc[:2].iterrows():
            mine = on[(on["controller"] == row["controller"]) & (on["gains"] == row["gains"])]
            pair.append(mine.sort_values("sample")[metric].to_numpy(dtype=float))
        test = wilcoxon_less(*pair)
        runner = formats.gains_name(ok.iloc[1], names)
        lines.append(
            f"one-sided paired Wilcoxon p = {test['p']:.2g} that its {metric} is below the"
            f" runner-up {ok.iloc[1]['controller']} ({runner}) over {int(test['n'])} samples"
        )
    return lines
