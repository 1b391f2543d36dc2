"""A bench read back from the folder it wrote: what its page needs, from its files alone.

    read_bench(folder) -> SavedBench    summary.json and table.csv (a Monte Carlo bench's
                                        summary rows), and the figures the run wrote

``tunebench report --html`` shows the committed results (``results/bench/``, the nominal
bench of the paper's scenarios; ``results/robustness/``, the Monte Carlo bench of the rig's
held-out draws) without simulating them again: a :class:`SavedBench` answers what
:func:`tunebench.reports.html.bench_sections` asks of a bench — its scenarios, gain sets,
table, layout, failures and winners — with the same functions a live bench uses
(:func:`~tunebench.reports.bench_result.diverged_reasons`,
:func:`~tunebench.reports.bench_result.monte_carlo_failures` and ``..._winners``), and its
figures are the PNG files the run wrote, in the order its ``summary.json`` lists them.
A folder that is not a bench's, or whose files disagree, is a :class:`BenchError` naming the
file and the key.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path
from typing import Any

import pandas as pd

from tunebench.controllers.gains import GainSet
from tunebench.display import text
from tunebench.reports import formats
from tunebench.reports.bench_result import (
    Bench,
    MonteCarloBench,
    diverged_reasons,
    monte_carlo_failures,
    monte_carlo_tests,
    monte_carlo_winners,
)
from tunebench.reports.preflight import BenchError

__all__ = ["SavedBench", "SavedScenario", "read_bench"]

DEFAULTS_SOURCE = "paper (the controller's defaults)"  # formats.provenance's source of defaults


@dataclasses.dataclass(frozen=True)
class SavedScenario:
    """A scenario as ``summary.json`` records it: its name and its description (its file and
    digest are read from summary.json where a page shows them: ``html.scenario_files``)."""

    name: str
    description: str


@dataclasses.dataclass
class SavedBench:
    """A finished bench read back from ``folder`` (see the module docstring)."""

    folder: Path
    doc: dict[str, Any]  # summary.json
    table: pd.DataFrame  # table.csv
    scenarios: list[SavedScenario]
    gain_sets: list[GainSet]
    samples: pd.DataFrame | None = None  # samples.csv (a Monte Carlo bench's)

    @property
    def created(self) -> str:
        return str(self.doc["created"])

    @property
    def monte_carlo(self) -> bool:
        return "monte_carlo" in self.doc

    @property
    def layout(self) -> tuple[tuple[str, str], ...]:
        return MonteCarloBench.layout if self.monte_carlo else Bench.layout

    def nominal(self, scenario: str) -> bool:
        """True when ``scenario`` ran as itself (its ``[uncertainty]`` draws nothing)."""
        return not self.doc["monte_carlo"][scenario]["uncertainty"]["draws"]

    def summary(self) -> dict[str, Any]:
        return self.doc

    def failures(self) -> list[str]:
        if self.monte_carlo:
            return monte_carlo_failures(self.table, self.nominal)
        return diverged_reasons(self.table)

    def winners(self) -> list[str]:
        names = formats.set_names(self.gain_sets)
        if self.monte_carlo:
            return monte_carlo_winners(self.table, self.nominal, names)
        return formats.winners(self.table, names=names)

    def winner_tests(self) -> list[str]:
        """The winners' Wilcoxon p-values (a Monte Carlo bench with its samples.csv)."""
        if not self.monte_carlo or self.samples is None:
            return ["" for _ in self.scenarios]
        names = formats.set_names(self.gain_sets)
        return monte_carlo_tests(self.table, self.samples, self.nominal, names)

    def figure_files(self) -> list[tuple[str, bytes]]:
        """(file name, PNG bytes) of each figure the run wrote and the folder still holds."""
        names = [n for n in self.doc.get("files", []) if str(n).endswith(".png")]
        return [(n, (self.folder / n).read_bytes()) for n in names if (self.folder / n).is_file()]


def _json(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise BenchError(f"{text(path)}: no such file (not a bench's folder?)") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise BenchError(f"{text(path)}: cannot read it as JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise BenchError(f"{text(path)}: not a bench's summary (a JSON object)")
    for key in ("created", "scenarios", "gain_sets"):
        if key not in doc:
            raise BenchError(f"{text(path)}: no '{key}' (not a bench's summary.json)")
    return doc


def _csv(path: Path) -> pd.DataFrame:
    try:
        return pd.read_csv(path)
    except FileNotFoundError:
        raise BenchError(f"{text(path)}: no such file (not a bench's folder?)") from None
    except (OSError, ValueError) as exc:
        raise BenchError(f"{text(path)}: cannot read it as CSV: {exc}") from None


def _description(entry: dict[str, Any], path: Path) -> str:
    try:
        return str(tomllib.loads(entry.get("toml", "")).get("description", ""))
    except tomllib.TOMLDecodeError as exc:
        raise BenchError(f"{text(path)}: scenario '{entry.get('name')}': 'toml': {exc}") from None


def _gain_set(entry: dict[str, Any]) -> GainSet:
    source = str(entry.get("source", ""))
    return GainSet(
        controller=str(entry["controller"]),
        gains=dict(entry.get("gains", {})),
        label=str(entry["label"]),
        provenance=dict(entry.get("provenance", {})),
        path="" if source == DEFAULTS_SOURCE else source,
    )


def read_bench(folder: Path) -> SavedBench:
    """The bench in ``folder`` (its ``summary.json`` and ``table.csv``)."""
    folder = Path(folder)
    summary_file, table_file = folder / "summary.json", folder / "table.csv"
    doc = _json(summary_file)
    table = _csv(table_file)
    scenarios = [
        SavedScenario(str(e["name"]), _description(e, summary_file)) for e in doc["scenarios"]
    ]
    sets = [_gain_set(e) for e in doc["gain_sets"]]
    samples = None
    if "monte_carlo" in doc and (folder / "samples.csv").is_file():
        samples = _csv(folder / "samples.csv")
        samples["gains"] = samples["gains"].astype(str)
    bench = SavedBench(folder, doc, table, scenarios, sets, samples)
    columns = [key for _, key in bench.layout] + ["scenario", "controller", "gains"]
    missing = [key for key in columns if key not in table.columns]
    if missing:
        raise BenchError(f"{text(table_file)}: no column '{missing[0]}' (not this bench's table)")
    table["gains"] = table["gains"].astype(str)  # a label that reads as a number stays text
    known = {sc.name for sc in scenarios}
    strange = sorted(set(table["scenario"]) - known)
    if strange:
        raise BenchError(
            f"{text(table_file)}: scenario '{strange[0]}' is not in {text(summary_file)}"
        )
    return bench
