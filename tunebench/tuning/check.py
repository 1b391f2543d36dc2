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

With Monte Carlo samples (``samples``, a scenario's ``[uncertainty]``) the gate runs on
HELD-OUT draws: a ``sample_seed`` equal to the one a gains file was tuned on (its provenance)
is refused. Per scenario each candidate meets each baseline sample by sample (the same plants
and noise: common random numbers) and passes only if its ``aggregate`` of the metric is lower
AND a one-sided Wilcoxon signed-rank test on the paired differences gives p < ``alpha``; the
effect size (the median of the per-sample ratios candidate / baseline) is reported. The effort
limits apply to every sample.

``margins`` (``--margin AXIS=VALUE``, repeatable): per scenario, each candidate's margin on that
axis is searched (:func:`tunebench.margins.search.search_margins`, on the same samples, with the
same effort limits) over the range from the nominal to VALUE; the gate fails when the gains do
not hold out to VALUE, and says where they stop (or that they fail at the nominal).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd
from rich import box
from rich.markup import escape
from rich.table import Table

from tunebench.controllers import PAPER_CONTROLLERS, Controller, get_controller
from tunebench.controllers.gains import GainSet, read_gains_file
from tunebench.defaults import DEFAULT_MAX_MEMBER_STEPS
from tunebench.display import fits, fixed3, gains_kind, short_names
from tunebench.errors import TunebenchError
from tunebench.margins.axes import demanded_axes
from tunebench.margins.search import BEYOND, NOMINAL_FAILS, MarginSearch, search_margins
from tunebench.model.scenario import PAPER_SCENARIOS, Scenario, load_scenario
from tunebench.phases import check_work, say_if_long
from tunebench.sim.batch import Member, simulate_batch
from tunebench.sim.metrics import AGGREGATES, UNITS, wilcoxon_less
from tunebench.sim.metrics import aggregate as combine
from tunebench.tuning.objective import (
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
    """One column of the comparison: a controller (resolved once, here) with its gains (empty
    = the paper's)."""

    label: str
    controller: type[Controller]
    gains: dict[str, Any]
    path: str = ""  # the gains file, "" for the paper's gains
    provenance: dict[str, Any] = dataclasses.field(default_factory=dict)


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
    samples: int = 0  # Monte Carlo samples per scenario (0: the nominal scenarios)
    aggregate: str = ""  # over the samples (Monte Carlo only)
    paired: list[dict[str, Any]] = dataclasses.field(default_factory=list)  # Wilcoxon tests
    margins: list[dict[str, Any]] = dataclasses.field(default_factory=list)  # --margin results

    @property
    def passed(self) -> bool:
        return not self.failures

    @property
    def contenders(self) -> list[Contender]:
        return [*self.candidates, *self.baselines]


def _from_file(path: str) -> Contender:
    gs = read_gains_file(path)
    ctrl = get_controller(gs.controller)
    return Contender(path, ctrl, gs.gains, gs.path, dict(gs.provenance or {}))


def _paper_baselines() -> list[Contender]:
    return [Contender(f"{name} paper", get_controller(name), {}) for name in PAPER_CONTROLLERS]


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
    samples: int | None = None,
    sample_seed: int | None = None,
    aggregate: str = "mean",
    alpha: float = 0.01,
    margins: Sequence[str] = (),
    max_member_steps: float = DEFAULT_MAX_MEMBER_STEPS,
    step: Callable[[str], None] = lambda description: None,
) -> CheckReport:
    """Re-simulate every gains file and baseline on every scenario and compare on ``metric``.

    ``against``: ``"paper"`` and/or gains files; default ``["paper"]``. ``u_limit`` (V, inf
    for none) and ``max_sat_fraction`` (1 for any) bound each candidate's effort. ``samples``
    (default each scenario's ``[uncertainty] samples``; 0 = nominal only), ``sample_seed``,
    ``aggregate`` and ``alpha``: the held-out Monte Carlo gate of the module docstring.
    ``margins``: ``AXIS=VALUE`` demands (the module docstring). A check whose loops would
    simulate more than ``max_member_steps`` steps is refused before any runs
    (:func:`tunebench.phases.check_work`); ``step(description)`` is told each stage (a
    progress bar).
    """
    if metric not in OBJECTIVE_METRICS:
        raise CheckError(f"unknown metric {metric!r} (metrics: {', '.join(OBJECTIVE_METRICS)})")
    if not u_limit > 0.0:
        raise CheckError(f"--u-limit must be > 0 V, got {u_limit!r}")
    if not 0.0 <= max_sat_fraction <= 1.0:
        raise CheckError(f"--max-sat-fraction must be in [0, 1], got {max_sat_fraction!r}")
    if not gains_files:
        raise CheckError("no gains file to check")
    candidates, baselines = _contenders(gains_files, against)
    loaded = [load_scenario(s) for s in (scenarios or PAPER_SCENARIOS)]
    names = tuple(sc.name for sc in loaded)
    if len(set(names)) != len(names):
        raise CheckError(f"scenario names repeat: {', '.join(names)}")

    if aggregate not in AGGREGATES:
        raise CheckError(f"unknown aggregate {aggregate!r} (aggregates: {', '.join(AGGREGATES)})")
    if not 0.0 < alpha < 1.0:
        raise CheckError(f"alpha must be in (0, 1), got {alpha!r}")
    demanded = [demanded_axes(margins, sc) for sc in loaded] if margins else []
    draws = [sc.samples(samples, sample_seed) for sc in loaded]
    n_sets = len(candidates) + len(baselines)
    loops = n_sets * sum(len(ds) for ds in draws)
    member_steps = n_sets * sum(d.n_steps for ds in draws for d in ds)
    said = check_work(loops, member_steps, max_member_steps,
                      remedy="give fewer scenarios, --samples or --against")  # fmt: skip
    say_if_long("check", loops, member_steps)
    step(f"simulating {said}")
    if any(d.sample >= 0 for ds in draws for d in ds):
        _refuse_tuning_draws(candidates, loaded, sample_seed)
        report = _paired_gate(
            candidates, baselines, names, draws, metric, aggregate, alpha, u_limit,
            max_sat_fraction,
        )  # fmt: skip
    else:
        report = _nominal_gate(candidates, baselines, loaded, metric, u_limit, max_sat_fraction)
    for sc, (axes, demands) in zip(loaded, demanded, strict=False):
        step(f"searching the margins {', '.join(d.text for d in demands)} on {sc.name}")
        sets = [GainSet(c.controller.name, c.gains, c.label, c.provenance, c.path)
                for c in candidates]  # fmt: skip
        search = search_margins(
            sets, sc, axes, samples=samples, sample_seed=sample_seed, u_limit=u_limit,
            max_sat_fraction=max_sat_fraction,
        )  # fmt: skip
        _margin_failures(report, search, demands)
    return report


def _margin_failures(report: CheckReport, search: MarginSearch, demands: Sequence[Any]) -> None:
    """Each candidate against each demanded margin on one scenario: a row of
    ``report.margins`` and, where it falls short, a failure naming the margin found."""
    name = search.scenario.name
    for k, cand in enumerate(report.candidates):
        for want in demands:
            lim = search.limit(k, want.axis, want.side)
            unit = lim.axis.unit
            if lim.status == NOMINAL_FAILS:
                found, ok = "fails at nominal (margin 0)", False
            elif lim.status == BEYOND:
                found, ok = f"holds to {want.value:g} {unit}", True
            else:
                found = f"holds to {lim.limit:.4g} {unit}, fails at {lim.bad:.4g}"
                ok = False
            report.margins.append({"candidate": cand.label, "scenario": name, "demand": want.text,
                                   "limit": lim.limit, "status": lim.status, "passed": ok,
                                   "found": found})  # fmt: skip
            if not ok:
                report.failures.append(
                    f"{cand.label} on {name}: margin {want.text} not met: {found}"
                )


def _contenders(
    gains_files: Sequence[str | Path], against: Sequence[str | Path] | None
) -> tuple[list[Contender], list[Contender]]:
    """The candidates (the gains files) and the baselines, labelled apart."""
    candidates = [_from_file(str(p)) for p in gains_files]
    baselines: list[Contender] = []
    for item in against or [PAPER]:
        baselines += _paper_baselines() if str(item) == PAPER else [_from_file(str(item))]
    labelled = _short_labels(candidates + baselines)
    return labelled[: len(candidates)], labelled[len(candidates) :]


def _refuse_tuning_draws(
    candidates: list[Contender], loaded: list[Scenario], sample_seed: int | None
) -> None:
    """The gate needs held-out draws: refuse the sample seed a gains file was tuned on."""
    for cand, sc in ((c, sc) for c in candidates for sc in loaded):
        seed = sc.draw_seed(sample_seed)
        tuned = cand.provenance.get("sample_seed")  # one int, or scenario -> seed
        if (tuned.get(sc.name) if isinstance(tuned, dict) else tuned) == seed:
            raise CheckError(
                f"{cand.path}: tuned on sample seed {seed} (its provenance); the gate needs"
                " held-out draws: give another --sample-seed"
            )


def _nominal_gate(
    candidates: list[Contender],
    baselines: list[Contender],
    loaded: list[Scenario],
    metric: str,
    u_limit: float,
    max_sat_fraction: float,
) -> CheckReport:
    """The nominal gate: every contender on every scenario, one batch."""
    names = tuple(sc.name for sc in loaded)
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


def _paired_gate(
    candidates: list[Contender],
    baselines: list[Contender],
    names: tuple[str, ...],
    draws: list[list[Scenario]],
    metric: str,
    aggregate: str,
    alpha: float,
    u_limit: float,
    max_sat_fraction: float,
) -> CheckReport:
    """The Monte Carlo gate: every contender on every sample of every scenario, one batch."""
    everyone = candidates + baselines
    members = [
        Member(d, c.controller, c.gains, label=c.label)
        for c in everyone
        for ds in draws
        for d in ds
    ]
    metrics = simulate_batch(members).metrics
    per: dict[tuple[str, str], pd.DataFrame] = {}
    start = 0
    for c in everyone:
        for name, ds in zip(names, draws, strict=True):
            per[c.label, name] = metrics.iloc[start : start + len(ds)]
            start += len(ds)
    table = pd.DataFrame(
        [[combine(per[c.label, n][metric].to_numpy(), aggregate) for c in everyone] for n in names],
        index=list(names),
        columns=[c.label for c in everyone],
    )
    table.index.name = "scenario"
    failures, paired = [], []
    for cand in candidates:
        for name in names:
            mine = per[cand.label, name]
            failures += _sample_failures(cand, name, mine, u_limit, max_sat_fraction)
            for base in baselines:
                a = mine[metric].to_numpy(dtype=float)
                b = per[base.label, name][metric].to_numpy(dtype=float)
                test = wilcoxon_less(a, b)
                paired.append({"candidate": cand.label, "baseline": base.label, "scenario": name,
                               **test})  # fmt: skip
                ours, theirs = table.at[name, cand.label], table.at[name, base.label]
                if not ours < theirs:
                    failures.append(
                        f"{cand.label} vs {base.label} on {name}: {aggregate} {metric}"
                        f" {ours:.4g} is not below {theirs:.4g}"
                    )
                elif not test["p"] < alpha:
                    failures.append(
                        f"{cand.label} vs {base.label} on {name}: not significant, Wilcoxon"
                        f" p = {test['p']:.3g} >= {alpha:g} over {len(a)} paired samples"
                        f" (median ratio {test['median_ratio']:.3g})"
                    )
    n = len(draws[0])
    return CheckReport(
        metric, names, candidates, baselines, table, failures, None, u_limit, max_sat_fraction,
        samples=n, aggregate=aggregate, paired=paired,
    )  # fmt: skip


def _sample_failures(
    cand: Contender, name: str, mine: pd.DataFrame, u_limit: float, max_sat_fraction: float
) -> list[str]:
    """A candidate's samples of one scenario that diverged or went over the effort limits."""
    failures = []
    bad = mine[mine.diverged]
    if len(bad):
        failures.append(f"{cand.label} diverged on {len(bad)} of {len(mine)} samples of {name}")
    over = [
        f"sample {s}: " + v
        for s, v in zip(
            mine["sample"],
            (
                effort_violations(d, f, u_limit, max_sat_fraction)
                for d, f in zip(mine.u_demand_max_abs, mine.sat_fraction, strict=True)
            ),
            strict=True,
        )
        if v
    ]
    if over:
        failures.append(
            f"{cand.label} on {name}: over the effort limits in {len(over)} of"
            f" {len(mine)} samples ({over[0]})"
        )
    return failures


def _check_table(report: CheckReport, names: dict[str, str]) -> Table:
    """The comparison: a row per scenario, a column per gain set named by ``names`` (by label);
    the metric in its unit (an error in µm), three significant digits."""
    unit = UNITS.get(report.metric, "")
    micro = unit == "m"
    over = f", {report.aggregate} over {report.samples} samples" if report.samples else ""
    table = Table(
        title=f"check: {report.metric} ({'µm' if micro else unit}{over}), lower is better",
        box=box.SIMPLE_HEAD,
        collapse_padding=True,
        title_justify="left",
    )
    table.add_column("scenario", no_wrap=True)
    for c in report.candidates:
        table.add_column(f"[bold]{c.controller.name}\n{escape(names[c.label])}[/bold]",
                         justify="right", no_wrap=True)  # fmt: skip
    for c in report.baselines:
        table.add_column(f"{c.controller.name}\n{escape(names[c.label])}", justify="right",
                         no_wrap=True)  # fmt: skip
    base_labels = [b.label for b in report.baselines]
    for sc in report.scenarios:
        row = report.table.loc[sc]
        best_base = min(row[base_labels]) if base_labels else math.inf
        cells = []
        for c in report.candidates:
            ok = math.isfinite(row[c.label]) and row[c.label] < best_base
            value = fixed3(1e6 * row[c.label] if micro else row[c.label])
            cells.append(f"[{'green' if ok else 'red'}]{value}[/]")
        cells += [fixed3(1e6 * row[b] if micro else row[b]) for b in base_labels]
        table.add_row(sc, *cells)
    return table


def render_check(report: CheckReport, console: Any) -> None:
    """The comparison table (candidates first, a cell red where it loses; each column a gain
    set named by what it is, :func:`~tunebench.display.gains_kind`, or by a short name and a
    legend where the names do not fit), then the verdict."""
    names = {c.label: gains_kind(c.path, c.provenance) for c in report.contenders}
    table = _check_table(report, names)
    legend: list[str] = []
    if not fits(console, table):
        names, legend = short_names(names)
        table = _check_table(report, names)
    console.print(table)
    for line in legend:
        console.print(line, markup=False, highlight=False)
    for t in report.paired:
        console.print(
            f"{t['candidate']} vs {t['baseline']} on {t['scenario']}: Wilcoxon p = {t['p']:.3g},"
            f" median ratio {t['median_ratio']:.3g} over {int(t['n'])} paired samples",
            markup=False,
            highlight=False,
        )
    for m in report.margins:
        console.print(
            f"margin {m['demand']}: {m['candidate']} on {m['scenario']} {m['found']}",
            markup=False,
            highlight=False,
        )
    if report.passed:
        console.print(
            f"check passed: {len(report.candidates)} gains file(s) beat"
            f" {len(report.baselines)} baseline(s) on {len(report.scenarios)} scenario(s)"
        )
    else:
        for line in report.failures:
            console.print(f"FAIL {line}", markup=False, highlight=False)
        console.print(f"check failed: {len(report.failures)} failing cell(s)")
