"""The CI gate: do the tuned gains beat every baseline on every scenario?

    check_gains(["results/gains/abca.toml"]) -> CheckReport (passed, table, failures)

Each gains file (a *candidate*) and each baseline is simulated on each scenario, all in one
batch; a candidate passes when its metric is strictly below every baseline's on every
scenario, and stays within the effort limits the tuner applies (the valve demand before the
command limit at most ``u_limit`` V, at most ``max_sat_fraction`` of the steps at the command
limit): gains that track by hammering the valve fail whatever their error. Baselines:
``paper`` = every paper controller at the paper's gains (so a tuned file also meets its own
controller's paper gains), or gains files (say, the other controllers' tuned gains, for a fair
comparison); the limits do not apply to baselines. A diverged loop scores +inf: a diverged
candidate fails, a diverged baseline is beaten by any finite score.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from tunebench.controllers import PAPER_CONTROLLERS, get_controller
from tunebench.errors import TunebenchError
from tunebench.gains import read_gains_file
from tunebench.scenario import PAPER_SCENARIOS, Scenario, load_scenario
from tunebench.simulator import Member, simulate_batch
from tunebench.tune import (
    DEFAULT_MAX_SAT_FRACTION,
    DEFAULT_U_LIMIT,
    OBJECTIVE_METRICS,
    effort_violations,
)

__all__ = ["CheckError", "CheckReport", "Contender", "check_gains", "render_check"]

PAPER = "paper"


class CheckError(TunebenchError):
    """Bad check input: an unknown metric, no gains file."""


@dataclasses.dataclass(frozen=True)
class Contender:
    """One column of the comparison: a controller with its gains (empty = the paper's)."""

    label: str
    controller: str
    gains: dict[str, Any]
    path: str = ""  # the gains file, "" for the paper's gains


@dataclasses.dataclass
class CheckReport:
    metric: str
    scenarios: tuple[str, ...]
    candidates: list[Contender]
    baselines: list[Contender]
    table: pd.DataFrame  # index: scenario; columns: contender labels; values: the metric
    failures: list[str]  # one line per failing cell
    effort: pd.DataFrame | None = None  # u_demand_max_abs and sat_fraction per contender, scenario
    u_limit: float = DEFAULT_U_LIMIT
    max_sat_fraction: float = DEFAULT_MAX_SAT_FRACTION

    @property
    def passed(self) -> bool:
        return not self.failures


def _from_file(path: str) -> Contender:
    gs = read_gains_file(path)
    return Contender(label=path, controller=gs.controller, gains=gs.gains, path=gs.path)


def _paper_baselines() -> list[Contender]:
    return [Contender(f"{name} paper", name, {}) for name in PAPER_CONTROLLERS]


def _short_labels(contenders: list[Contender]) -> list[Contender]:
    """A file's name as its label when that is unambiguous, else the path as given."""
    names = [Path(c.path).name if c.path else c.label for c in contenders]
    out = []
    for c, name in zip(contenders, names, strict=True):
        label = name if names.count(name) == 1 else c.label
        out.append(dataclasses.replace(c, label=label))
    labels = [c.label for c in out]
    for i, c in enumerate(out):
        if labels.count(c.label) > 1:  # the same file twice: number the repeats
            out[i] = dataclasses.replace(c, label=f"{c.label} #{labels[: i + 1].count(c.label)}")
    return out


def check_gains(
    gains_files: Sequence[str | Path],
    *,
    scenarios: Sequence[str | Path | Scenario] | None = None,
    metric: str = "rms",
    against: Sequence[str | Path] | None = None,
    u_limit: float = DEFAULT_U_LIMIT,
    max_sat_fraction: float = DEFAULT_MAX_SAT_FRACTION,
) -> CheckReport:
    """Re-simulate every gains file and baseline on every scenario and compare on ``metric``.

    ``against``: ``"paper"`` and/or gains files; default ``["paper"]``. ``u_limit`` (V, inf
    for none) and ``max_sat_fraction`` (1 for any) bound each candidate's effort.
    """
    if metric not in OBJECTIVE_METRICS:
        raise CheckError(f"unknown metric {metric!r} (metrics: {', '.join(OBJECTIVE_METRICS)})")
    if not u_limit > 0.0:
        raise CheckError(f"--u-limit must be > 0 V, got {u_limit!r}")
    if not 0.0 <= max_sat_fraction <= 1.0:
        raise CheckError(f"--max-sat-fraction must be in [0, 1], got {max_sat_fraction!r}")
    if not gains_files:
        raise CheckError("no gains file to check")
    candidates = [_from_file(str(p)) for p in gains_files]
    baselines: list[Contender] = []
    for item in against or [PAPER]:
        baselines += _paper_baselines() if str(item) == PAPER else [_from_file(str(item))]
    labelled = _short_labels(candidates + baselines)
    candidates, baselines = labelled[: len(candidates)], labelled[len(candidates) :]
    loaded = [load_scenario(s) for s in (scenarios or PAPER_SCENARIOS)]
    names = tuple(sc.name for sc in loaded)
    if len(set(names)) != len(names):
        raise CheckError(f"scenario names repeat: {', '.join(names)}")

    everyone = candidates + baselines
    members = [Member(sc, c.controller, c.gains, label=c.label) for c in everyone for sc in loaded]
    metrics = simulate_batch(members).metrics
    values = metrics[metric].to_numpy().reshape(len(everyone), len(loaded))
    table = pd.DataFrame(values.T, index=list(names), columns=[c.label for c in everyone])
    table.index.name = "scenario"
    effort = metrics[["u_demand_max_abs", "sat_fraction"]].copy()
    effort.insert(0, "scenario", [m.scenario.name for m in members])
    effort.insert(0, "contender", [m.label for m in members])

    failures = []
    for k, cand in enumerate(candidates):
        for s, sc in enumerate(names):
            mine = table.at[sc, cand.label]
            if not math.isfinite(mine):
                failures.append(f"{cand.label} diverged on {sc}")
                continue
            row = effort.iloc[k * len(names) + s]
            over = effort_violations(
                row["u_demand_max_abs"], row["sat_fraction"], u_limit, max_sat_fraction
            )
            if over:
                failures.append(f"{cand.label} on {sc}: {over}")
            for base in baselines:
                theirs = table.at[sc, base.label]
                if not mine < theirs:
                    failures.append(
                        f"{cand.label} vs {base.label} on {sc}: {metric} {mine:.4g}"
                        f" is not below {theirs:.4g}"
                    )
    return CheckReport(
        metric, names, candidates, baselines, table, failures, effort, u_limit, max_sat_fraction
    )


def render_check(report: CheckReport, console: Any) -> None:
    """The comparison table (candidates first, a cell red where it loses), then the verdict."""
    from rich.table import Table

    table = Table(title=f"check: {report.metric} per scenario (lower is better)")
    table.add_column("scenario")
    for c in report.candidates:
        table.add_column(f"[bold]{c.label}[/bold]\n{get_controller(c.controller).name}",
                         justify="right")  # fmt: skip
    for c in report.baselines:
        table.add_column(f"{c.label}\nbaseline", justify="right")
    base_labels = [b.label for b in report.baselines]
    for sc in report.scenarios:
        row = report.table.loc[sc]
        best_base = min(row[base_labels]) if base_labels else math.inf
        cells = []
        for c in report.candidates:
            ok = math.isfinite(row[c.label]) and row[c.label] < best_base
            cells.append(f"[{'green' if ok else 'red'}]{row[c.label]:.4g}[/]")
        cells += [f"{row[b]:.4g}" for b in base_labels]
        table.add_row(sc, *cells)
    console.print(table)
    if report.passed:
        console.print(
            f"check passed: {len(report.candidates)} gains file(s) beat"
            f" {len(report.baselines)} baseline(s) on {len(report.scenarios)} scenario(s)"
        )
    else:
        for line in report.failures:
            console.print(f"FAIL {line}", markup=False, highlight=False)
        console.print(f"check failed: {len(report.failures)} failing cell(s)")
