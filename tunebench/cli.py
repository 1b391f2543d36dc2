"""The command line: thin Typer commands, each calling one library function.

Bad input raises :class:`~tunebench.errors.TunebenchError` somewhere below; :func:`_fail`
turns it into one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

import tunebench
from tunebench import bench
from tunebench import report as reproduction
from tunebench.check import check_gains, render_check
from tunebench.errors import TunebenchError
from tunebench.tune import (
    DEFAULT_MAX_SAT_FRACTION,
    DEFAULT_STORAGE,
    DEFAULT_U_LIMIT,
    TuneInterrupted,
    tune_controller,
)
from tunebench.workers import DEFAULT_LEASE

app = typer.Typer(
    name="tunebench",
    help="Reproduce, tune and benchmark ESSVSC servo controllers (ABCA, BSMCA, PID).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


@contextlib.contextmanager
def _fail() -> Iterator[None]:
    """Bad input -> 'error: <one line>' on stderr, exit code 2."""
    try:
        yield
    except (TunebenchError, OSError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None


def _version(value: bool) -> None:
    if value:
        typer.echo(f"tunebench {tunebench.__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Show the version.")
    ] = False,
) -> None:
    """Reproduce, tune and benchmark ESSVSC servo controllers (ABCA, BSMCA, PID)."""


# --- bench, simulate, scenarios, report (issue 3) ---

ScenarioOption = Annotated[
    list[str] | None,
    typer.Option(
        "--scenario",
        "-s",
        help="Scenario name (see `tunebench scenarios`) or .toml path; repeat for several."
        " Default: the five paper scenarios.",
    ),
]
OutOption = Annotated[
    Path, typer.Option("--out", "-o", help="Folder for the output files (created if missing).")
]


@app.command()
def scenarios(
    fmt: Annotated[str, typer.Option("--format", "-f", help="table or json.")] = "table",
) -> None:
    """List the scenarios that can be named: shipped ones and ./scenarios/*.toml."""
    with _fail():
        bench.list_scenarios(fmt)


@app.command()
def simulate(
    controller: Annotated[str, typer.Argument(help="abca, bsmca, pid (or openloop).")],
    scenario: Annotated[
        str, typer.Option("--scenario", "-s", help="Scenario name or .toml path.")
    ] = "paper-table2",
    gains: Annotated[
        Path | None, typer.Option("--gains", "-g", help="A TOML gains file for CONTROLLER.")
    ] = None,
    out: OutOption = bench.DEFAULT_OUT,
    fmt: Annotated[str, typer.Option("--format", "-f", help="table or json.")] = "table",
    every: Annotated[int, typer.Option(help="Write every that many steps to the trace.")] = 10,
) -> None:
    """One closed loop: print its metrics, write its trace (CSV) and a tracking/error plot."""
    with _fail():
        bench.simulate_one(controller, scenario, gains, out=out, fmt=fmt, every=every)


@app.command("bench")
def bench_command(
    scenario: ScenarioOption = None,
    controller: Annotated[
        list[str] | None,
        typer.Option(
            "--controller", "-c", help="Controller; repeat for several. Default: abca, bsmca, pid."
        ),
    ] = None,
    gains: Annotated[
        list[Path] | None,
        typer.Option("--gains", "-g", help="Add a row set from a TOML gains file; repeatable."),
    ] = None,
    out: OutOption = bench.DEFAULT_OUT,
    fmt: Annotated[
        str, typer.Option("--format", "-f", help="table, csv, markdown or json (stdout).")
    ] = "table",
    plots: Annotated[bool, typer.Option(help="Write the PNG figures.")] = True,
    tuned: Annotated[
        bool, typer.Option(help="Add every tuned gains file in results/gains/*.toml.")
    ] = True,
) -> None:
    """Scenarios x controllers (paper gains, gains files, tuned files) in Table 2's layout.

    Writes table.csv, table.md, summary.json and PNG figures to --out.
    """
    with _fail():
        bench.bench(
            scenario,
            controller,
            gains or (),
            out=out,
            fmt=fmt,
            plots=plots,
            tuned_dir=bench.TUNED_GAINS_DIR if tuned else None,
        )


@app.command()
def report(
    out: Annotated[
        Path, typer.Option("--out", "-o", help="The Markdown file to write.")
    ] = reproduction.DEFAULT_REPORT,
) -> None:
    """Write the paper reproduction report: Table 2, Fig. 3 and the headline claims vs ours."""
    with _fail():
        reproduction.write_report(out)


# --- tune, check (issue 4) ---


@app.command()
def tune(
    controller: Annotated[str, typer.Argument(help="Controller to tune: abca, bsmca or pid.")],
    scenario: ScenarioOption = None,
    metric: Annotated[
        str, typer.Option(help="Error metric per scenario: rms, max_abs, iae, std, peak_to_peak.")
    ] = "rms",
    aggregate: Annotated[str, typer.Option(help="Over scenarios: mean or max.")] = "mean",
    u_limit: Annotated[
        float,
        typer.Option(help="Largest valve input (V) the gains may ask for; 'inf' for none."),
    ] = DEFAULT_U_LIMIT,
    max_sat_fraction: Annotated[
        float,
        typer.Option(help="Largest fraction of control steps at the command limit; 1 for any."),
    ] = DEFAULT_MAX_SAT_FRACTION,
    sampler: Annotated[str, typer.Option(help="tpe, cmaes, gp or random.")] = "tpe",
    batch: Annotated[int, typer.Option(help="Trials asked and simulated together.")] = 64,
    trials: Annotated[
        int, typer.Option(help="Total trials in the study; a rerun tops up to this.")
    ] = 200,
    timeout: Annotated[
        float | None,
        typer.Option(help="Start no new batch after this many seconds (one always runs)."),
    ] = None,
    seed: Annotated[
        int | None, typer.Option(help="Sampler seed (drawn and recorded when absent).")
    ] = None,
    storage: Annotated[
        str, typer.Option(help="Optuna storage URL, or journal:PATH for a journal file.")
    ] = DEFAULT_STORAGE,
    study: Annotated[
        str | None,
        typer.Option(help="Study name; default controller-metric-aggregate-scenarios."),
    ] = None,
    out: Annotated[
        str | None, typer.Option(help="Gains file to write; default results/gains/CONTROLLER.toml.")
    ] = None,
    force: Annotated[
        bool,
        typer.Option(help="Overwrite --out even if it records a better or another objective."),
    ] = False,
    lease: Annotated[
        float,
        typer.Option(
            help="Seconds other hosts wait for this worker's heartbeat before taking"
            " back its claimed trials."
        ),
    ] = DEFAULT_LEASE,
) -> None:
    """Tune a controller's gains with a batched Optuna search; write the best to a gains file.

    Any number of processes, on any number of machines, may tune one study at once."""
    try:
        with _fail():
            tune_controller(
                controller,
                scenarios=scenario or None,
                metric=metric,
                aggregate=aggregate,
                u_limit=u_limit,
                max_sat_fraction=max_sat_fraction,
                sampler=sampler,
                batch=batch,
                trials=trials,
                timeout=timeout,
                seed=seed,
                storage=storage,
                study=study,
                out=out,
                force=force,
                lease=lease,
                console=Console(),
            )
    except TuneInterrupted as exc:
        typer.echo(f"interrupted: {exc}", err=True)
        raise typer.Exit(130) from None


@app.command()
def check(
    gains_file: Annotated[list[str], typer.Argument(help="Gains file(s) to check.")],
    scenario: ScenarioOption = None,
    metric: Annotated[
        str, typer.Option(help="Error metric: rms, max_abs, iae, std, peak_to_peak.")
    ] = "rms",
    against: Annotated[
        list[str] | None,
        typer.Option(
            help="Baselines (repeatable): 'paper' (every paper controller at the paper's gains)"
            " or a gains file; default paper."
        ),
    ] = None,
    u_limit: Annotated[
        float,
        typer.Option(help="Largest valve input (V) a gains file may ask for; 'inf' for none."),
    ] = DEFAULT_U_LIMIT,
    max_sat_fraction: Annotated[
        float,
        typer.Option(help="Largest fraction of control steps at the command limit; 1 for any."),
    ] = DEFAULT_MAX_SAT_FRACTION,
    samples: Annotated[
        int | None,
        typer.Option(
            help="Monte Carlo samples of each scenario's [uncertainty] (0: nominal only;"
            " default the scenario's)."
        ),
    ] = None,
    sample_seed: Annotated[
        int | None,
        typer.Option(help="Seed of the held-out draws (must differ from the tuning seed)."),
    ] = None,
    aggregate: Annotated[
        str, typer.Option(help="Over the samples: mean, max, p90, p95, cvar90, worst.")
    ] = "mean",
) -> None:
    """Exit 0 only if every gains file beats every baseline on every scenario (the CI gate)
    within the effort limits; with samples, on held-out draws and significantly (Wilcoxon)."""
    with _fail():
        report = check_gains(
            gains_file,
            scenarios=scenario or None,
            metric=metric,
            against=against,
            u_limit=u_limit,
            max_sat_fraction=max_sat_fraction,
            samples=samples,
            sample_seed=sample_seed,
            aggregate=aggregate,
        )
    render_check(report, Console())
    if not report.passed:
        raise typer.Exit(1)


# --- studies (issue 10) ---

studies_app = typer.Typer(
    help="List the studies in a storage, or show one (its runs; --csv exports its trials).",
    invoke_without_command=True,
)
app.add_typer(studies_app, name="studies")

StorageOption = Annotated[
    str, typer.Option(help="Optuna storage URL, or journal:PATH for a journal file.")
]


@studies_app.callback()
def studies(ctx: typer.Context, storage: StorageOption = DEFAULT_STORAGE) -> None:
    """List the studies in a storage: controller, objective, trials, best value, runs."""
    ctx.obj = storage  # `studies --storage URL show NAME` works too
    if ctx.invoked_subcommand is not None:
        return
    from tunebench.studies import list_studies, render_studies

    with _fail():
        found = list_studies(storage)
    render_studies(found, storage, Console())


@studies_app.command("show")
def studies_show(
    ctx: typer.Context,
    name: Annotated[str, typer.Argument(help="Study name (see `tunebench studies`).")],
    storage: Annotated[
        str | None,
        typer.Option(help="Optuna storage URL, or journal:PATH; default that of `studies`."),
    ] = None,
    csv: Annotated[
        str | None,
        typer.Option(help="Also write the study's trials to this CSV file (one row a trial)."),
    ] = None,
) -> None:
    """Show one study: what it optimises, its best trial and who proposed it, its runs."""
    from tunebench.studies import render_study, show_study

    with _fail():
        detail = show_study(storage or ctx.obj or DEFAULT_STORAGE, name, csv=csv)
    render_study(detail, Console())
