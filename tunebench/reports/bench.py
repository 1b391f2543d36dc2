"""The bench: scenarios x controllers x gain sets, one batch, Table 2-style tables and files.

A bench row set is a controller with a gain set: the paper's gains (label ``paper``), a gains
file given with ``--gains`` (label = the file's stem), or a tuned file found in
``results/gains/``. Every row set runs on every scenario, all in one compiled batch.

Outputs, written into a fresh folder that replaces ``--out`` whole at the end (see
:mod:`tunebench.outdir`: after a ``kill -9`` the folder holds one complete run, and figures of
earlier runs are gone; files the bench does not own, like ``simulate``'s, are kept):

- ``table.csv``: long format, one row per scenario x controller x gains, columns
  :data:`ROW_KEYS` (the same keys as ``--format json``; defined in
  :mod:`tunebench.reports.formats`, re-exported here); metrics of a diverged run are ``inf``;
- ``table.md``: one table per scenario in the paper's Table 2 layout, and who wins;
- ``summary.json``: tunebench version, date, integrator, each scenario file's text and SHA-256,
  each gain set with its source and provenance, the resolved gains of every run, the rows;
- figures like the paper's Figs. 3-5 (see :mod:`tunebench.reports.plots`), one file stem per
  scenario (:func:`tunebench.reports.plots.file_stem`).

With ``--html FILE`` (checked writable before simulating) the whole bench is also written as one
self-contained page, once the folder is in place (:mod:`tunebench.reports.html`).

With Monte Carlo samples (``--samples``, a scenario's ``[uncertainty]``) every row set runs on
every sample of every scenario, and a row is one scenario x controller x gains summarised over
its samples (:mod:`tunebench.reports.robust`: for each metric m the median ``m``, ``m_p95``,
``m_worst``, then ``samples``, ``diverged_rate``, ``lost_rate``, ``over_limit_rate``; a row set
that loses tracking or breaks an effort limit on any sample does not win); ``samples.csv``
keeps every sample's metrics, ``box-*.png`` shows the rms distribution per scenario and
``worst-*.png`` the error of each row set's worst sample (re-simulated with its trace).

A finished bench is a :class:`~tunebench.reports.bench_result.Bench` or a
:class:`~tunebench.reports.bench_result.MonteCarloBench` (:mod:`tunebench.reports.bench_result`,
re-exported here); both answer :class:`~tunebench.reports.bench_result.BenchResult`, all that
:func:`write_outputs` and the printers ask of a bench, so neither asks which one it has. The
formats themselves are :mod:`tunebench.reports.formats`'; the checks made before simulating
(trace size, output folder) :mod:`tunebench.reports.preflight`'s.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import functools
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rich.console import Console

from tunebench.controllers import PAPER_CONTROLLERS, get_controller
from tunebench.controllers.gains import GainSet, GainsFileError, read_gains_file
from tunebench.defaults import TUNED_GAINS_DIR
from tunebench.display import output_console, text
from tunebench.model.scenario import PAPER_SCENARIOS, Scenario, load_scenario
from tunebench.outdir import check_file_writable, check_replaceable, owned_by, replaced_folder
from tunebench.reports.bench_result import Bench, BenchResult, Figures, MonteCarloBench
from tunebench.reports.formats import ROW_KEYS, records, table_csv
from tunebench.reports.preflight import (
    DEFAULT_MAX_TRACE_MB,
    DEFAULT_OUT,
    TRACE_EVERY,
    BenchError,
    check_out_dir,
    check_trace_size,
    progress_steps,
    trace_size,
)
from tunebench.reports.robust import DEFAULT_LOST_FRACTION, worst_samples
from tunebench.sim.batch import Member, simulate_batch

__all__ = [
    "FORMATS",
    "ROW_KEYS",
    "TUNED_GAINS_DIR",
    "Bench",
    "BenchError",
    "BenchResult",
    "MonteCarloBench",
    "bench",
    "bench_figures",
    "load_scenarios",
    "markdown_tables",
    "run",
    "run_bench",
    "run_monte_carlo",
    "select_gain_sets",
    "summary",
    "tuned_gains_files",
    "write_outputs",
]

FORMATS = ("table", "csv", "markdown", "json")
# The bench's files in its folder (dropped when a new run replaces it; others are kept).
BENCH_FILES = (
    "table.csv", "table.md", "summary.json", "tracking.png", "error-*.png", "zoom-*.png",
    "samples.csv", "box-*.png", "worst-*.png",
)  # fmt: skip


# --- what to run -------------------------------------------------------------------------


def load_scenarios(specs: Sequence[str | Path] | None) -> list[Scenario]:
    """Scenarios by name or path; the five paper scenarios when none are given."""
    scenarios = [load_scenario(s) for s in (specs or PAPER_SCENARIOS)]
    seen: dict[str, Scenario] = {}
    unique = []
    for sc in scenarios:
        if sc.name in seen:
            first = seen[sc.name]
            if Path(first.source).resolve() == Path(sc.source).resolve():
                continue
            raise BenchError(
                f"two scenarios are named {sc.name!r} ({first.source}, {sc.source}); rename one"
            )
        seen[sc.name] = sc
        unique.append(sc)
    return unique


def tuned_gains_files(folder: Path | None = TUNED_GAINS_DIR) -> list[Path]:
    """The tuned gains files ``tune`` leaves in ``folder`` (none when it does not exist); not
    the ``<stem>.candidate.toml`` it leaves beside one it kept
    (:func:`tunebench.tuning.outputs.candidate_path`): a candidate is no tuned result until
    promoted."""
    if folder is None or not folder.is_dir():
        return []
    return sorted(p for p in folder.glob("*.toml") if not p.name.endswith(".candidate.toml"))


def select_gain_sets(
    controllers: Sequence[str] | None = None,
    gains_files: Sequence[str | Path] = (),
    tuned_dir: Path | None = TUNED_GAINS_DIR,
) -> list[GainSet]:
    """The row sets: each controller at the paper's gains, then the gains files.

    ``controllers``: default the paper's three. A ``gains_files`` entry for a controller not
    asked for is an error; a tuned file in ``tuned_dir`` for one not asked for is skipped.
    """
    names = list(dict.fromkeys(get_controller(c).name for c in (controllers or PAPER_CONTROLLERS)))
    sets = [GainSet(name, {}, "paper") for name in names]
    explicit = []
    for path in gains_files:
        asked = names[0] if controllers and len(names) == 1 else None
        gs = read_gains_file(path, asked)
        if controllers and gs.controller not in names:
            raise GainsFileError(
                f"{path}: key 'controller' is {gs.controller!r}, but only"
                f" {', '.join(names)} were asked for"
            )
        explicit.append(gs)
    tuned = [read_gains_file(p) for p in tuned_gains_files(tuned_dir)]
    tuned = [gs for gs in tuned if gs.controller in names]
    for gs in explicit:  # e.g. an openloop file with the default controllers: rows of its own
        if gs.controller not in names:
            names.append(gs.controller)
    seen_files: set[Path] = set()
    labels = {(gs.controller, gs.label) for gs in sets}
    for gs in [*explicit, *tuned]:
        key = Path(gs.path).resolve()
        if key in seen_files:
            continue
        seen_files.add(key)
        if (gs.controller, gs.label) in labels:  # same stem twice: name it by its path
            gs = dataclasses.replace(gs, label=text(gs.path))
        labels.add((gs.controller, gs.label))
        sets.append(gs)
    # Table order: by controller (in the order asked), the paper's gains first.
    return sorted(sets, key=lambda gs: names.index(gs.controller))


def plan(scenarios: Sequence[Scenario], gain_sets: Sequence[GainSet]) -> list[Member]:
    """One batch member per scenario x gain set, scenario-major."""
    return [
        Member(sc, gs.controller, gs.gains, label=gs.label) for sc in scenarios for gs in gain_sets
    ]


# --- running -----------------------------------------------------------------------------


def run(
    scenarios: Sequence[Scenario],
    gain_sets: Sequence[GainSet],
    *,
    trace: bool = True,
    step: Callable[[str], None] = lambda description: None,
) -> Bench:
    """Simulate every scenario x gain set in one batch."""
    members = plan(scenarios, gain_sets)
    step(f"simulating {len(members)} closed loops")
    result = simulate_batch(members, trace=trace, trace_every=TRACE_EVERY)
    created = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    return Bench(list(scenarios), list(gain_sets), result, created)


def run_monte_carlo(
    scenarios: Sequence[Scenario],
    gain_sets: Sequence[GainSet],
    samples: int | None = None,
    sample_seed: int | None = None,
    *,
    lost_fraction: float = DEFAULT_LOST_FRACTION,
    trace: bool = True,
    step: Callable[[str], None] = lambda description: None,
) -> MonteCarloBench:
    """Every scenario x gain set x Monte Carlo sample in one batch, then (``trace``) the worst
    sample of each scenario x gain set again with its trace, for the figures (a member equals
    its single run bit for bit, so the re-run is that sample)."""
    if not lost_fraction > 0.0:
        raise BenchError(f"--lost-fraction must be > 0, got {lost_fraction!r}")
    drawn = [sc.samples(samples, sample_seed) for sc in scenarios]
    members = [
        Member(sample, gs.controller, gs.gains, label=gs.label)
        for draws in drawn
        for gs in gain_sets
        for sample in draws
    ]
    step(f"simulating {len(members)} closed loops")
    result = simulate_batch(members)
    worst = None
    if trace:
        step("tracing the worst sample of each row set")
        picked = worst_samples(result.metrics).index
        worst = simulate_batch([members[i] for i in picked], trace=True, trace_every=TRACE_EVERY)
    created = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    return MonteCarloBench(
        list(scenarios), list(gain_sets), result, worst, lost_fraction, sample_seed, created
    )


def run_bench(
    scenarios: Sequence[str | Path] | None = None,
    controllers: Sequence[str] | None = None,
    gains_files: Sequence[str | Path] = (),
    *,
    tuned_dir: Path | None = TUNED_GAINS_DIR,
    trace: bool = True,
) -> Bench:
    """The default bench, or the scenarios x row sets asked for (see :func:`select_gain_sets`)."""
    gain_sets = select_gain_sets(controllers, gains_files, tuned_dir)
    return run(load_scenarios(scenarios), gain_sets, trace=trace)


# --- writing -----------------------------------------------------------------------------
# The bench's files go through these module functions (not the methods straight away): they
# are this module's API, and the stages benchmarks/bench_cli.py times by wrapping them.


def markdown_tables(bench: BenchResult) -> str:
    """``table.md``: the Table 2 layout per scenario, in Markdown, with who wins."""
    return bench.markdown()


def summary(bench: BenchResult, files: Sequence[Path] = ()) -> dict[str, Any]:
    """``summary.json``: where every number came from."""
    return bench.summary(files)


def bench_figures(bench: BenchResult) -> Figures:
    """(file name, drawing function) of every bench figure, drawn lazily one by one: a draw
    may redraw the figure the previous draw of its kind returned (one figure per scenario, the
    same panels), so render each figure before drawing the next."""
    return bench.figures()


def _previous_run(out: Path) -> list[str]:
    """The files the bench run now in ``out`` wrote (its summary.json's list), if any."""
    try:
        files = json.loads((out / "summary.json").read_text(encoding="utf-8")).get("files", [])
    except (OSError, ValueError, AttributeError):
        return []
    return [f for f in files if isinstance(f, str)] if isinstance(files, list) else []


def write_outputs(
    bench: BenchResult,
    out: Path,
    plots: bool = True,
    step: Callable[[str], None] = lambda description: None,
) -> list[Path]:
    """Write table.csv (and samples.csv), table.md, summary.json and (``plots``) the figures;
    they replace the previous run in ``out`` in one step
    (:func:`tunebench.outdir.replaced_folder`)."""
    names = []
    owned = owned_by(_previous_run(out), BENCH_FILES)
    with replaced_folder(out, owned) as stage:
        step("writing tables")
        tables = [(name, table_csv(frame)) for name, frame in bench.csv_files()]
        tables.append(("table.md", markdown_tables(bench)))
        for name, body in tables:
            (stage / name).write_bytes(body.encode())
            names.append(name)
        if plots:
            from tunebench.reports.plots import png_bytes  # matplotlib: only when drawing

            for name, draw in bench_figures(bench):
                step(f"plotting {name}")
                (stage / name).write_bytes(png_bytes(draw()))
                names.append(name)
        step("writing summary.json")
        names.append("summary.json")
        doc = json.dumps(summary(bench, [out / n for n in names]), indent=2, allow_nan=False)
        (stage / "summary.json").write_bytes((doc + "\n").encode())
    return [out / name for name in names]


# --- the command -------------------------------------------------------------------------


def bench(
    scenarios: Sequence[str | Path] | None = None,
    controllers: Sequence[str] | None = None,
    gains_files: Sequence[str | Path] = (),
    *,
    out: Path = DEFAULT_OUT,
    fmt: str = "table",
    plots: bool = True,
    tuned_dir: Path | None = TUNED_GAINS_DIR,
    max_trace_mb: float = DEFAULT_MAX_TRACE_MB,
    samples: int | None = None,
    sample_seed: int | None = None,
    lost_fraction: float = DEFAULT_LOST_FRACTION,
    html: Path | None = None,
    console: Console | None = None,
) -> Bench | MonteCarloBench:
    """The ``bench`` command: run, write the files into ``out``, print in ``fmt``.

    ``fmt``: table (rich tables and who wins), csv, markdown or json (a JSON array with keys
    :data:`ROW_KEYS`, nothing else on stdout, no progress bar).
    ``max_trace_mb``: refuse figures whose traces would take more memory (MB) than this.
    ``samples``, ``sample_seed``: Monte Carlo samples of each scenario's ``[uncertainty]``
    (default the file's; 0 = the nominal scenarios, the bench of Table 2); then a row
    summarises the samples (keys :data:`~tunebench.reports.robust.SUMMARY_KEYS`), tracking
    counts as lost above ``lost_fraction`` of the reference amplitude.
    ``html``: also write the whole bench as one self-contained page there
    (:mod:`tunebench.reports.html`; with ``plots``, its figures).
    """
    if fmt not in FORMATS:
        raise BenchError(f"unknown format {fmt!r} (formats: {', '.join(FORMATS)})")
    console = console or output_console()
    # Bad names and files fail here, before anything is simulated or written.
    loaded = load_scenarios(scenarios)
    gain_sets = select_gain_sets(controllers, gains_files, tuned_dir)
    if plots:
        size = trace_size(loaded, len(gain_sets), TRACE_EVERY, csv=False)
        check_trace_size(size, max_trace_mb, "shorten the scenarios or use --no-plots")
    if not lost_fraction > 0.0:
        raise BenchError(f"--lost-fraction must be > 0, got {lost_fraction!r}")
    monte_carlo = any(d.sample >= 0 for sc in loaded for d in sc.samples(samples, sample_seed))
    if html is not None:
        check_file_writable(html, "--html")
    check_replaceable(out)
    check_out_dir(out)  # after every other check: a refused run makes no --out folder
    result: Bench | MonteCarloBench
    if monte_carlo:
        stages = 5 + (2 * len(loaded) if plots else 0)
        running: Callable[..., Bench | MonteCarloBench] = functools.partial(
            run_monte_carlo, loaded, gain_sets, samples, sample_seed, lost_fraction=lost_fraction
        )
    else:
        stages = 3 + ((1 + 2 * len(loaded)) if plots else 0)
        running = functools.partial(run, loaded, gain_sets)
    with progress_steps(fmt != "json", total=stages + (html is not None)) as step:
        result = running(trace=plots, step=step)
        written = write_outputs(result, out, plots=plots, step=step)
        if html is not None:
            from tunebench.reports.html import write_html  # matplotlib: only when drawing

            step(f"writing {text(html)}")
            write_html(result, html, figures=plots)
    _print(result, fmt, console, out, written)
    if html is not None and fmt == "table":
        console.print(f"wrote {text(html)}", markup=False, highlight=False)
    return result


def _print(result: BenchResult, fmt: str, console: Console, out: Path, written: list[Path]) -> None:
    if fmt == "json":
        rows = records(result.table, result.keys)
        console.file.write(json.dumps(rows, indent=2, allow_nan=False) + "\n")
    elif fmt == "csv":
        console.file.write(table_csv(result.table))
    elif fmt == "markdown":
        console.file.write(markdown_tables(result) + "\n")
    else:
        result.print_tables(console)
        console.print(f"wrote {len(written)} files to {text(out)}", markup=False, highlight=False)
