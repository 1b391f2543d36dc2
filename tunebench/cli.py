"""The command line: thin Typer commands, each calling one library function.

Every failure is one ``error: ...`` line on stderr and exit code 2, never a traceback
(:class:`OneLineErrors`): bad input (:class:`~tunebench.errors.TunebenchError`, an OSError), a
mistyped command line (a mistyped option, ``--trials abc``, a number out of range), and any
other exception, which is a bug and says so; ``--debug`` or ``TUNEBENCH_DEBUG=1`` adds its
traceback. ``check`` exits 1 only for "gains worse"; an interrupted ``tune`` exits 130.
Warnings are one ``warning: ...`` line each.

Each command imports the library it calls when it runs (the help, a mistyped option and the
one-line errors of the command line itself need no numba, pandas, scipy or optuna: seconds of
imports); the defaults shown in the help come from :mod:`tunebench.defaults`. The common
mistakes, an unknown controller or scenario name and a missing or unparsable scenario or gains
file, are refused before that import, in the library's words (:func:`_precheck`).

The help is written for an 80-column terminal: each option names its placeholder (``metavar``:
FILE, N, SEED, URL ...), ``tune``'s options are grouped in panels, and typer's type column
shows nothing else (:func:`_placeholders_only`).

Longer than 500 lines on purpose: 86 option and argument declarations are the help a user reads
(``tune`` alone is 170 lines, nearly all options), and a command's options stay beside the one
call they feed. What a command does lives in the library: :mod:`tunebench.tuning` and
:mod:`tunebench.reports`.
"""

from __future__ import annotations

import copy
import os
import sys
import traceback
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, get_args

import typer
from typer.core import TyperGroup

from tunebench import phases
from tunebench.defaults import (
    CONTROLLER_NAMES,
    DEFAULT_LEASE,
    DEFAULT_LOST_FRACTION,
    DEFAULT_MAX_MEMBER_STEPS,
    DEFAULT_MAX_SAT_FRACTION,
    DEFAULT_MAX_TRACE_MB,
    DEFAULT_OUT,
    DEFAULT_REPORT,
    DEFAULT_STORAGE,
    DEFAULT_U_LIMIT,
    TRACE_EVERY,
    TUNED_GAINS_DIR,
    WARN_TRACE_MB,
)
from tunebench.display import output_console, text
from tunebench.errors import TunebenchError
from tunebench.version import __version__

try:  # typer >= 0.24 carries its own copy of click
    from typer._click.exceptions import ClickException
except ImportError:  # pragma: no cover - older typer on top of click
    from click.exceptions import ClickException

DEBUG_ENV = "TUNEBENCH_DEBUG"

# Upper bounds of the integer options (click checks them; the library checks the lower ones,
# with its own messages): what the compiled simulator (int64) and the samplers (32-bit seeds)
# take, and far beyond any run that finishes.
EVERY_MAX = 2**62  # steps; any value above a run's steps gives one row
TRIALS_MAX = 10**9
BATCH_MAX = 2**20  # members simulated together; each holds its arrays in memory
SEED_MAX = 2**32 - 1
SAMPLES_MAX = 10**5  # Monte Carlo samples: each is a closed loop per contender and scenario
SAMPLE_SEED_MAX = 2**63 - 1  # an [uncertainty] seed's range
TRACE_MB_MAX = 10**9


def _error(message: str) -> None:
    """One line on stderr: whitespace (a newline inside a message) folded, text printable."""
    typer.echo(f"error: {' '.join(text(message).split())}", err=True)


def _precheck(
    *,
    controllers: Sequence[str] = (),
    scenarios: Sequence[str | Path] = (),
    gains: Sequence[str | Path] = (),
) -> None:
    """The common mistakes, refused before a command imports the library (numba, scipy: seconds)
    and in the library's own words: an unknown controller or scenario name, a missing scenario or
    gains file, a TOML syntax error in one. Everything else the library checks, these again."""
    from tunebench.model.scenario_files import available_scenarios  # (not needed by the help)

    for name in controllers:
        if name.lower() not in CONTROLLER_NAMES:  # tunebench.controllers.get_controller's
            raise TunebenchError(
                f"unknown controller {name!r} (controllers: {', '.join(CONTROLLER_NAMES)})"
            )
    for spec in scenarios:  # tunebench.model.scenario.load_scenario's
        spec = str(spec)
        if spec.endswith(".toml") or "/" in spec:
            _precheck_toml(Path(spec), "scenario")
        elif spec not in (known := available_scenarios()):
            raise TunebenchError(
                f"unknown scenario {spec!r} (scenarios: {', '.join(known) or 'none'})"
            )
    for path in gains:  # tunebench.controllers.gains.read_gains_file's
        _precheck_toml(Path(path), "gains")


def _precheck_toml(path: Path, kind: str) -> None:
    import tomllib  # (not needed by the help)

    try:
        tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise TunebenchError(f"{path}: no such {kind} file") from None
    except tomllib.TOMLDecodeError as exc:
        raise TunebenchError(f"{path}: TOML syntax error: {exc}") from None
    except (OSError, UnicodeDecodeError):
        pass  # unreadable: the library says how


def _show_warning(message: Any, category: Any, filename: str, lineno: int, *_: Any) -> None:
    typer.echo(f"warning: {' '.join(text(str(message)).split())}", err=True)


def _debug_requested() -> bool:
    return os.environ.get(DEBUG_ENV, "").strip().lower() not in ("", "0", "false", "no")


def _placeholders_only(command: Any, ctx: Any) -> None:
    """The help's type column shows an option's placeholder (its ``metavar=``: FILE, N, URL ...)
    and nothing else: not typer's ``<bool>`` beside a flag (``--help`` too), ``<str>`` beside an
    argument (whose name is its placeholder) or ``[0<=x<=9223372036854775807]`` beside a bounded
    number (the bounds are checked all the same). At 80 columns that column's width is the help
    text's. A group's commands too; done once per command, when it is looked up."""
    if getattr(command, "_placeholders_only", False):
        return
    command._placeholders_only = True
    for param in [*command.params, command.get_help_option(ctx)]:
        if param is None:
            continue
        if getattr(param, "is_flag", False) and param.metavar is None:
            param.metavar = ""
        if param.param_type_name == "argument":
            param.display_type_rich = lambda ctx: None
        param._get_number_range_help_str = lambda: None
    for sub in getattr(command, "commands", {}).values():
        _placeholders_only(sub, ctx)


class OneLineErrors(TyperGroup):
    """The app's root command: runs it with ``standalone_mode=False`` so that every failure
    comes back here and leaves as one ``error:`` line (see the module docstring)."""

    debug = False  # set by --debug (the callback runs before any command)

    def main(
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        **extra: Any,
    ) -> Any:
        self.debug = _debug_requested()
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            code = self._run(args, prog_name, complete_var, **extra)
        if standalone_mode:
            sys.exit(code)
        return code

    def _run(self, args: Any, prog_name: Any, complete_var: Any, **extra: Any) -> int:
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except ClickException as exc:  # the command line: a bad option, value or command
            if type(exc).__name__ != "NoArgsIsHelpError":  # (the help is printed already)
                _error(exc.format_message())
            return exc.exit_code
        except typer.Abort:  # end of input at a prompt
            _error("aborted")
            return 1
        except (TunebenchError, OSError) as exc:  # bad input
            _error(str(exc))
            return 2
        except Exception as exc:  # a bug: say so in one line, the traceback only if asked
            if self.debug:
                traceback.print_exc()
            _error(
                f"internal error: {type(exc).__name__}: {exc}"
                f" (rerun with --debug or {DEBUG_ENV}=1 for the traceback)"
            )
            return 2
        return rv if isinstance(rv, int) else 0  # an int: the code of a typer.Exit

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        command = super().get_command(ctx, cmd_name)
        if command is not None:
            _placeholders_only(command, ctx)
        return command

    def format_help(self, ctx: Any, formatter: Any) -> None:
        _placeholders_only(self, ctx)
        super().format_help(ctx, formatter)

    def invoke(self, ctx: Any) -> Any:
        """Ctrl-C, answered between two simulator chunks (simulator.CHUNK_MEMBER_STEPS), is one
        line and exit 130; ``tune`` says what its study keeps itself. Output is written whole
        or not at all (outdir.py, gains.write_atomic), so nothing is left half-written.

        A kernel not compiled yet is compiled apart, in a child process, saying so on stderr
        (:mod:`tunebench.sim.warmup`): Ctrl-C then stops it at once."""
        phases.COMPILE_SHOW[0] = _say
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:
            _error("interrupted (Ctrl-C); no output was changed")
            raise typer.Exit(130) from None
        finally:
            phases.COMPILE_SHOW[0] = None  # the library (a test calling it next) compiles itself


def _say(line: str) -> None:
    """A line on stderr (above a progress bar, which redirects stderr while it runs)."""
    print(line, file=sys.stderr, flush=True)


app = typer.Typer(
    name="tunebench",
    help="Reproduce, tune and benchmark ESSVSC servo controllers (ABCA, BSMCA, PID).",
    cls=OneLineErrors,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"tunebench {__version__}")
        raise typer.Exit()


def _debug(ctx: typer.Context, value: bool) -> None:
    if value:
        root = ctx.find_root().command
        if isinstance(root, OneLineErrors):
            root.debug = True


@app.callback()
def main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Show the version.")
    ] = False,
    debug: Annotated[
        bool,
        typer.Option(
            "--debug",
            callback=_debug,
            is_eager=True,
            help=f"Show the traceback of an unexpected error (or set {DEBUG_ENV}=1).",
        ),
    ] = False,
) -> None:
    """Reproduce, tune and benchmark ESSVSC servo controllers (ABCA, BSMCA, PID)."""


MaxTraceOption = Annotated[
    float,
    typer.Option(
        min=1,
        max=TRACE_MB_MAX,
        metavar="MB",
        help="Refuse a trace that would take more MB (memory, or CSV on disk) than this;"
        f" a warning above {WARN_TRACE_MB:g} MB.",
    ),
]


# --- bench, simulate, scenarios, report (issue 3) ---

ScenarioOption = Annotated[
    list[str] | None,
    typer.Option(
        "--scenario",
        "-s",
        metavar="SCENARIO",
        help="Scenario name (see `tunebench scenarios`) or .toml path; repeat for several."
        " Default: the five paper scenarios.",
    ),
]
# The effort limits, the same for tune (trials over them are infeasible) and check (files over
# them fail); objective.py says why the defaults are what they are.
ULimitOption = Annotated[
    float,
    typer.Option(
        metavar="VOLTS",
        help="Largest valve input (V) the gains may ask for, before the command limit;"
        " 'inf' for none.",
    ),
]
MaxSatOption = Annotated[
    float,
    typer.Option(
        metavar="FRACTION",
        help="Largest fraction of control steps at the command limit; 1 for any.",
    ),
]
OutOption = Annotated[
    Path,
    typer.Option(
        "--out", "-o", metavar="DIR", help="Folder for the output files (created if missing)."
    ),
]
# How much a check or a tune may simulate before it is refused (tunebench.phases.check_work).
MaxMemberStepsOption = Annotated[
    float,
    typer.Option(
        min=1.0,
        metavar="STEPS",
        show_default="1e11",
        help="Refuse a run whose closed loops would simulate more steps than this, summed over"
        " the loops (1e11: about 80 min on 2 cores).",
    ),
]
# Monte Carlo over a scenario's [uncertainty] (the same for simulate, bench, tune and check).
SamplesOption = Annotated[
    int | None,
    typer.Option(
        max=SAMPLES_MAX,
        metavar="N",
        help="Monte Carlo samples of each scenario's \\[uncertainty] (0: nominal only;"
        " default the scenario's).",
    ),
]
SampleSeedOption = Annotated[
    int | None,
    typer.Option(
        min=0,
        max=SAMPLE_SEED_MAX,
        metavar="SEED",
        help="Seed of the Monte Carlo draws (default the scenario's).",
    ),
]
LostOption = Annotated[
    float,
    typer.Option(
        metavar="FRACTION",
        help="Tracking is lost when rms(e) exceeds this fraction of the reference amplitude.",
    ),
]


@app.command()
def scenarios(
    fmt: Annotated[
        str, typer.Option("--format", "-f", metavar="FORMAT", help="table or json.")
    ] = "table",
) -> None:
    """List the scenarios that can be named: shipped ones and ./scenarios/*.toml."""
    from tunebench.reports import listing

    listing.list_scenarios(fmt)


@app.command()
def simulate(
    controller: Annotated[
        str,
        typer.Argument(metavar="CONTROLLER", help="abca, bsmca, pid, pff, adrc (or openloop)."),
    ],
    scenario: Annotated[
        str,
        typer.Option("--scenario", "-s", metavar="SCENARIO", help="Scenario name or .toml path."),
    ] = "paper-table2",
    gains: Annotated[
        Path | None,
        typer.Option("--gains", "-g", metavar="FILE", help="A TOML gains file for CONTROLLER."),
    ] = None,
    out: OutOption = DEFAULT_OUT,
    fmt: Annotated[
        str, typer.Option("--format", "-f", metavar="FORMAT", help="table or json.")
    ] = "table",
    every: Annotated[
        int,
        typer.Option(max=EVERY_MAX, metavar="N", help="Write every that many steps to the trace."),
    ] = TRACE_EVERY,
    max_trace_mb: MaxTraceOption = DEFAULT_MAX_TRACE_MB,
    samples: SamplesOption = None,
    sample_seed: SampleSeedOption = None,
) -> None:
    """One closed loop: print its metrics, write its trace (CSV) and a tracking/error plot.

    With Monte Carlo samples: every sample's metrics (and a CSV of them), the worst's trace."""
    _precheck(controllers=[controller], scenarios=[scenario], gains=[gains] if gains else [])
    from tunebench.reports import simulate as simulating

    simulating.simulate_one(
        controller, scenario, gains, out=out, fmt=fmt, every=every, max_trace_mb=max_trace_mb,
        samples=samples, sample_seed=sample_seed,
    )  # fmt: skip


@app.command("bench")
def bench_command(
    scenario: ScenarioOption = None,
    controller: Annotated[
        list[str] | None,
        typer.Option(
            "--controller",
            "-c",
            metavar="CONTROLLER",
            help="Controller; repeat for several. Default: abca, bsmca, pid.",
        ),
    ] = None,
    gains: Annotated[
        list[Path] | None,
        typer.Option(
            "--gains",
            "-g",
            metavar="FILE",
            help="Add a row set from a TOML gains file; repeatable.",
        ),
    ] = None,
    out: OutOption = DEFAULT_OUT,
    fmt: Annotated[
        str,
        typer.Option(
            "--format", "-f", metavar="FORMAT", help="table, csv, markdown or json (stdout)."
        ),
    ] = "table",
    plots: Annotated[bool, typer.Option(help="Write the PNG figures.")] = True,
    tuned: Annotated[
        bool, typer.Option(help="Add every tuned gains file in results/gains/*.toml.")
    ] = True,
    max_trace_mb: MaxTraceOption = DEFAULT_MAX_TRACE_MB,
    samples: SamplesOption = None,
    sample_seed: SampleSeedOption = None,
    lost_fraction: LostOption = DEFAULT_LOST_FRACTION,
    html: Annotated[
        Path | None,
        typer.Option(metavar="FILE", help="Also write the bench as one self-contained HTML page."),
    ] = None,
) -> None:
    """Scenarios x controllers (paper gains, gains files, tuned files) in Table 2's layout.

    Writes table.csv, table.md, summary.json and PNG figures to --out. With Monte Carlo samples
    a row is median \\[p95] over the samples; samples.csv, box and worst-sample figures too.
    """
    _precheck(controllers=controller or (), scenarios=scenario or (), gains=gains or ())
    from tunebench.reports import bench

    bench.bench(
        scenario,
        controller,
        gains or (),
        out=out,
        fmt=fmt,
        plots=plots,
        tuned_dir=TUNED_GAINS_DIR if tuned else None,
        max_trace_mb=max_trace_mb,
        samples=samples,
        sample_seed=sample_seed,
        lost_fraction=lost_fraction,
        html=html,
    )


@app.command()
def report(
    out: Annotated[
        Path, typer.Option("--out", "-o", metavar="FILE", help="The Markdown file to write.")
    ] = DEFAULT_REPORT,
    html: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE",
            help="Also write the committed results (--results) and this reproduction as one"
            " self-contained HTML page (results/index.html).",
        ),
    ] = None,
    results: Annotated[
        Path, typer.Option(metavar="FOLDER", help="The results the --html page shows.")
    ] = Path("results"),
) -> None:
    """Write the paper reproduction report: Table 2, Fig. 3 and the headline claims vs ours.

    With --html, also one page of the committed results: the reproduction, the benches, the
    held-out Monte Carlo, the Pareto fronts and the margins."""
    if html is not None:
        from tunebench.outdir import check_file_writable

        check_file_writable(html, "--html")
        if not results.is_dir():
            from tunebench.pages.results import ResultsPageError

            raise ResultsPageError(f"--results {text(results)}: no such folder")
    from tunebench.reports import reproduction

    _, rep = reproduction.measure_and_write(out)
    if html is not None:
        from tunebench.pages.results import write_results_page

        write_results_page(html, results, rep)
        typer.echo(f"wrote {text(html)}")


# --- tune, check (issue 4) ---

# tune's help panels, in the order a person decides them.
WHAT = "What to tune"
OBJECTIVE = "Objective and limits"
SEARCH = "Search"
STORAGE = "Storage and workers"
OUTPUT = "Output"


def _in_panel(option: Any, panel: str) -> Any:
    """A shared ``Annotated[type, typer.Option(...)]``, shown in the help panel ``panel``."""
    kind, info = get_args(option)
    info = copy.copy(info)
    info.rich_help_panel = panel
    return Annotated[kind, info]


TuneScenarioOption = _in_panel(ScenarioOption, WHAT)
TuneSamplesOption = _in_panel(SamplesOption, WHAT)
TuneSampleSeedOption = _in_panel(SampleSeedOption, WHAT)
TuneULimitOption = _in_panel(ULimitOption, OBJECTIVE)
TuneMaxSatOption = _in_panel(MaxSatOption, OBJECTIVE)


@app.command()
def tune(
    controller: Annotated[
        str,
        typer.Argument(
            metavar="CONTROLLER", help="Controller to tune: abca, bsmca, pid, pff or adrc."
        ),
    ],
    scenario: TuneScenarioOption = None,
    samples: TuneSamplesOption = None,
    sample_seed: TuneSampleSeedOption = None,
    mode: Annotated[
        str,
        typer.Option(
            metavar="MODE",
            rich_help_panel=WHAT,
            help="Simulator arithmetic: exact (bit for bit the reference kernel) or fast"
            " (within 1e-9, faster on big batches); part of the study's identity.",
        ),
    ] = "exact",
    observer: Annotated[
        bool,
        typer.Option(
            rich_help_panel=WHAT,
            help="Estimate the velocity with the model-based observer (not the scenario's"
            " estimate) and tune its bandwidth with the gains.",
        ),
    ] = False,
    metric: Annotated[
        str,
        typer.Option(
            metavar="METRIC",
            rich_help_panel=OBJECTIVE,
            help="Error metric per scenario: rms, max_abs, iae, std, peak_to_peak.",
        ),
    ] = "rms",
    aggregate: Annotated[
        str,
        typer.Option(
            metavar="STAT",
            rich_help_panel=OBJECTIVE,
            help="Over the closed loops (scenarios x samples): mean, max, p90, p95, cvar90, worst.",
        ),
    ] = "mean",
    objective: Annotated[
        list[str] | None,
        typer.Option(
            metavar="METRIC",
            rich_help_panel=OBJECTIVE,
            help="Objective metric, repeat for 2 or 3 (e.g. rms and u_tv): a Pareto front;"
            " replaces --metric.",
        ),
    ] = None,
    pick: Annotated[
        list[str] | None,
        typer.Option(
            metavar="BOUND",
            rich_help_panel=OBJECTIVE,
            help="With several objectives: the lowest first objective within bounds like"
            " 'u_tv<=2000' (repeatable, or comma-separated); default the front's knee.",
        ),
    ] = None,
    u_limit: TuneULimitOption = DEFAULT_U_LIMIT,
    max_sat_fraction: TuneMaxSatOption = DEFAULT_MAX_SAT_FRACTION,
    max_fail_rate: Annotated[
        float,
        typer.Option(
            metavar="FRACTION",
            rich_help_panel=OBJECTIVE,
            help="Largest fraction of the Monte Carlo loops that may diverge or lose tracking.",
        ),
    ] = 0.0,
    sampler: Annotated[
        str,
        typer.Option(
            metavar="NAME", rich_help_panel=SEARCH, help="tpe, cmaes, gp, random or nsga2."
        ),
    ] = "tpe",
    trials: Annotated[
        int,
        typer.Option(
            max=TRIALS_MAX,
            metavar="N",
            rich_help_panel=SEARCH,
            help="Total trials in the study; a rerun tops up to this.",
        ),
    ] = 200,
    batch: Annotated[
        int,
        typer.Option(
            max=BATCH_MAX,
            metavar="N",
            rich_help_panel=SEARCH,
            help="Trials asked and simulated together.",
        ),
    ] = 64,
    timeout: Annotated[
        float | None,
        typer.Option(
            metavar="SECONDS",
            rich_help_panel=SEARCH,
            help="Start no new batch after this many seconds (one always runs).",
        ),
    ] = None,
    seed: Annotated[
        int | None,
        typer.Option(
            max=SEED_MAX,
            metavar="SEED",
            rich_help_panel=SEARCH,
            help="Sampler seed (drawn and recorded when absent).",
        ),
    ] = None,
    early_abort: Annotated[
        float | None,
        typer.Option(
            metavar="FACTOR",
            rich_help_panel=SEARCH,
            help="Stop a trial once its lower bound exceeds FACTOR (>= 1) x the best value so"
            " far: it can never be the best. Off by default; rms, max_abs, iae, peak_to_peak.",
        ),
    ] = None,
    storage: Annotated[
        str,
        typer.Option(
            metavar="URL",
            rich_help_panel=STORAGE,
            help="Optuna storage URL, or journal:PATH for a journal file.",
        ),
    ] = DEFAULT_STORAGE,
    study: Annotated[
        str | None,
        typer.Option(
            metavar="NAME",
            rich_help_panel=STORAGE,
            help="Study name; default controller-metric-aggregate-scenarios.",
        ),
    ] = None,
    lease: Annotated[
        float,
        typer.Option(
            metavar="SECONDS",
            rich_help_panel=STORAGE,
            help="Seconds other hosts wait for this worker's heartbeat before taking"
            " back its claimed trials.",
        ),
    ] = DEFAULT_LEASE,
    out: Annotated[
        str | None,
        typer.Option(
            metavar="FILE",
            rich_help_panel=OUTPUT,
            help="Gains file to write; default results/gains/CONTROLLER.toml.",
        ),
    ] = None,
    pareto: Annotated[
        str | None,
        typer.Option(
            metavar="FILE",
            rich_help_panel=OUTPUT,
            help="Front file (CSV) to write; default OUT-pareto.csv beside --out.",
        ),
    ] = None,
    force: Annotated[
        bool,
        typer.Option(
            rich_help_panel=OUTPUT,
            help="Overwrite --out even if it records a better or another objective.",
        ),
    ] = False,
    max_member_steps: Annotated[
        float,
        typer.Option(
            min=1.0,
            metavar="STEPS",
            show_default="1e11",
            rich_help_panel=SEARCH,
            help="Refuse a budget whose closed loops would simulate more steps than this,"
            " summed (1e11: about 80 min on 2 cores).",
        ),
    ] = DEFAULT_MAX_MEMBER_STEPS,
) -> None:
    """Tune a controller's gains with a batched Optuna search; write the best to a gains file.

    Any number of processes, on any number of machines, may tune one study at once."""
    _precheck(controllers=[controller], scenarios=scenario or ())
    from tunebench.tuning import loop  # optuna, the simulator: imported when a tune runs

    try:
        spec = loop.TuneSpec.build(
            controller,
            scenarios=scenario or None,
            metric=metric,
            aggregate=aggregate,
            u_limit=u_limit,
            max_sat_fraction=max_sat_fraction,
            samples=samples,
            sample_seed=sample_seed,
            max_fail_rate=max_fail_rate,
            objectives=objective or (),
            pick=pick or (),
            pareto=pareto,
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
            early_abort=early_abort,
            mode=mode,
            observer=observer,
            max_member_steps=max_member_steps,
        )
        loop.run_tuning(spec, output_console())
    except loop.TuneInterrupted as exc:
        typer.echo(f"interrupted: {exc}", err=True)
        raise typer.Exit(130) from None


@app.command()
def check(
    gains_file: Annotated[
        list[str], typer.Argument(metavar="GAINS_FILE...", help="Gains file(s) to check.")
    ],
    scenario: ScenarioOption = None,
    metric: Annotated[
        str,
        typer.Option(metavar="METRIC", help="Error metric: rms, max_abs, iae, std, peak_to_peak."),
    ] = "rms",
    against: Annotated[
        list[str] | None,
        typer.Option(
            metavar="BASELINE",
            help="Baselines (repeatable): 'paper' (every paper controller at the paper's gains)"
            " or a gains file; default paper.",
        ),
    ] = None,
    u_limit: ULimitOption = DEFAULT_U_LIMIT,
    max_sat_fraction: MaxSatOption = DEFAULT_MAX_SAT_FRACTION,
    samples: SamplesOption = None,
    sample_seed: Annotated[
        int | None,
        typer.Option(
            min=0,
            max=SAMPLE_SEED_MAX,
            metavar="SEED",
            help="Seed of the held-out draws (must differ from the tuning seed).",
        ),
    ] = None,
    aggregate: Annotated[
        str,
        typer.Option(metavar="STAT", help="Over the samples: mean, max, p90, p95, cvar90, worst."),
    ] = "mean",
    margin: Annotated[
        list[str] | None,
        typer.Option(
            metavar="AXIS=VALUE",
            help="AXIS=VALUE (repeatable): the gains must also hold out to VALUE on that axis"
            " (see `tunebench margins`), e.g. noise_std=5e-6, delay=2, mass=0.7.",
        ),
    ] = None,
    max_member_steps: MaxMemberStepsOption = DEFAULT_MAX_MEMBER_STEPS,
) -> None:
    """The CI gate: exit 0 only if every gains file beats every baseline on every scenario.

    Within the effort limits; with samples, on held-out draws and significantly (Wilcoxon);
    with --margin, holding out to each demanded margin."""
    baselines = [item for item in against or () if item != "paper"]
    _precheck(scenarios=scenario or (), gains=[*gains_file, *baselines])
    from tunebench.phases import progress_steps
    from tunebench.tuning.check import check_gains, render_check  # scipy.stats: slow to import

    stages = 1 + len(scenario) if margin and scenario else None if margin else 1
    with progress_steps(True, total=stages) as step:  # (margins on the paper's: how many?)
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
            margins=margin or (),
            max_member_steps=max_member_steps,
            step=step,
        )
    render_check(report, output_console())
    if not report.passed:
        raise typer.Exit(1)


# --- margins (issue 24) ---


@app.command("margins")
def margins_command(
    gains: Annotated[
        list[str],
        typer.Argument(
            metavar="GAINS...", help="Gains files (or a controller's name: its default gains)."
        ),
    ],
    scenario: Annotated[
        str,
        typer.Option("--scenario", "-s", metavar="SCENARIO", help="Scenario name or .toml path."),
    ],
    axis: Annotated[
        list[str] | None,
        typer.Option(
            "--axis",
            "-a",
            metavar="AXIS",
            help="NAME or NAME=LO:HI (repeatable): a plant field, bandwidth or u_max (factors"
            " on the nominal), delay (control periods) or noise_std (m). Default: the"
            " scenario's \\[uncertainty.plant] keys, delay, noise_std, u_max, supply_pressure.",
        ),
    ] = None,
    share: Annotated[
        float,
        typer.Option(
            metavar="FRACTION", help="Share of the samples on which the gains must hold, (0, 1]."
        ),
    ] = 1.0,
    samples: SamplesOption = None,
    sample_seed: SampleSeedOption = None,
    levels: Annotated[
        int,
        typer.Option(
            metavar="N", help="Bisections per factor or value side (the delay's are exact)."
        ),
    ] = 6,
    out: OutOption = Path("out/margins"),
    plots: Annotated[bool, typer.Option(help="Write margins.png.")] = True,
    html: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE", help="Also write the margins as one self-contained HTML page."
        ),
    ] = None,
) -> None:
    """How far each axis can move before the gains lose tracking or break the effort limits.

    Bisection per gain set x axis x side, each level one batch over the scenario's Monte Carlo
    samples (the same samples at every level). Writes margins.csv, margins.json, margins.png.
    """
    _precheck(scenarios=[scenario])
    from tunebench.margins.command import margins

    if html is not None:  # before the search
        from tunebench.outdir import check_file_writable

        check_file_writable(html, "--html")
    search = margins(
        gains, scenario, axis or (), share=share, samples=samples, sample_seed=sample_seed,
        levels=levels, out=out, plots=plots,
    )  # fmt: skip
    if html is not None:
        from tunebench.pages.margins import write_margins_html

        write_margins_html(search, out / "margins.json", html, plots)
        typer.echo(f"wrote {text(html)}")


# --- front (issue 9) ---


@app.command()
def front(
    csv: Annotated[
        list[Path],
        typer.Argument(metavar="FRONT_CSV...", help="Front files (tune --pareto), one a front."),
    ],
    gains: Annotated[
        list[Path] | None,
        typer.Option(
            "--gains", "-g", metavar="FILE", help="Mark a gains file's point; repeatable."
        ),
    ] = None,
    png: Annotated[
        Path | None, typer.Option(metavar="FILE", help="Write the figure (log-log PNG) here.")
    ] = None,
    paper: Annotated[
        bool, typer.Option("--paper", help="Mark each front controller's paper gains.")
    ] = False,
    html: Annotated[
        Path | None,
        typer.Option(metavar="FILE", help="Also write the fronts as one self-contained HTML page."),
    ] = None,
) -> None:
    """Compare Pareto fronts (tune --pareto files): knees, dominance, hypervolumes.

    Extremes and knees, which front is lowest at which effort, which are dominated,
    hypervolumes; marked points simulated on the first front's scenarios."""
    from tunebench.outdir import check_file_writable
    from tunebench.phases import progress_steps
    from tunebench.tuning.fronts import front_report, render_fronts

    if html is not None:  # before simulating the marks
        check_file_writable(html, "--html")
    stages = (3 if gains or paper else 2) + (html is not None)
    with progress_steps(True, total=stages) as step:
        report = front_report(csv, gains or (), paper, png, step=step)
        if html is not None:
            from tunebench.pages.fronts import write_front_html  # matplotlib: slow

            step("writing the HTML page")
            write_front_html(report, html, gains_files=gains or ())
    render_fronts(report, output_console())
    if html is not None:
        typer.echo(f"wrote {text(html)}")


# --- identification (issue 23) ---


@app.command("identify")
def identify_command(
    data: Annotated[
        list[Path],
        typer.Argument(
            metavar="RECORD_CSV...",
            help="Record CSV files: time \\[s], u \\[V], x \\[m], optionally p1, p2 \\[Pa].",
        ),
    ],
    scenario: Annotated[
        str,
        typer.Option(
            "--scenario", "-s", metavar="SCENARIO", help="The base scenario (name or .toml file)."
        ),
    ],
    param: Annotated[
        list[str],
        typer.Option(
            "--param",
            "-p",
            metavar="KEY",
            help="A plant key, or the valve's bandwidth or damping, to identify (repeatable).",
        ),
    ],
    out: Annotated[
        Path, typer.Option(metavar="FILE", help="The identified scenario file to write.")
    ] = Path("identified.toml"),
    pressures: Annotated[
        bool, typer.Option(help="Fit the recorded chamber pressures too, where recorded.")
    ] = True,
    bound: Annotated[
        list[str] | None,
        typer.Option(
            metavar="KEY=LOW:HIGH",
            help="KEY=LOW:HIGH, the search range of a --param (default base/10..x10).",
        ),
    ] = None,
    noise: Annotated[
        list[str] | None,
        typer.Option(
            metavar="CHANNEL=LEVEL",
            help="x=LEVEL (m) or p=LEVEL (Pa): a channel's known noise (default: fitted).",
        ),
    ] = None,
    covariance: Annotated[
        str,
        typer.Option(
            metavar="KIND",
            help="white (Gauss-Newton) or coloured (residuals correlated: model error, e.g. a"
            " record of another simulator).",
        ),
    ] = "white",
    report: Annotated[
        Path | None,
        typer.Option(
            metavar="DIR", help="A directory for a Markdown report with figures (report.md, PNGs)."
        ),
    ] = None,
    progress: Annotated[
        bool, typer.Option(help="A line per stage and iteration on stderr (a terminal only).")
    ] = True,
    delay_search: Annotated[
        int | None,
        typer.Option(
            metavar="D",
            help="D: fit at each valve delay 0..D control periods, keep the most likely"
            " (default: the base's delay).",
        ),
    ] = None,
    segment: Annotated[
        float | None,
        typer.Option(
            metavar="S",
            help="S: replay each record in segments of about S s, each from the data, its"
            " initial velocity and pressures estimated (long or closed-loop records, or a"
            " record not starting at rest: S = its duration). Default: whole, from rest.",
        ),
    ] = None,
    bootstrap: Annotated[
        int,
        typer.Option(
            metavar="B",
            help="B: the 95 % intervals from B block-bootstrap refits (>= 20; 200 usual)"
            " instead of the covariance.",
        ),
    ] = 0,
    seed: Annotated[int, typer.Option(metavar="SEED", help="The bootstrap's random seed.")] = 0,
) -> None:
    """Identify plant parameters from records by least squares on replayed trajectories.

    Writes the base scenario with the estimates and their 95 % intervals as
    \\[uncertainty.plant]."""
    _precheck(scenarios=[scenario])
    from tunebench.identification.output import run_identify

    _, table = run_identify(
        data, scenario, param, out, use_pressures=pressures, bounds=bound or (),
        noise=noise or (), covariance=covariance, report=report,
        progress=progress, delay_search=delay_search, segment=segment,
        bootstrap=bootstrap, seed=seed,
    )  # fmt: skip
    typer.echo(table)
    typer.echo(f"wrote {text(out)}")
    if report is not None:
        typer.echo(f"wrote {text(report / 'report.md')}")


@app.command("experiment")
def experiment_command(
    scenario: Annotated[
        str,
        typer.Option(
            "--scenario", "-s", metavar="SCENARIO", help="The scenario (grid, u_max, plant)."
        ),
    ],
    out: Annotated[Path, typer.Option(metavar="FILE", help="The CSV file to write.")],
    kind: Annotated[
        str, typer.Option(metavar="KIND", help="multisine (Schroeder phases), chirp or prbs.")
    ] = "multisine",
    duration: Annotated[float, typer.Option(metavar="SECONDS", help="s")] = 5.0,
    amplitude: Annotated[float, typer.Option(metavar="AMPLITUDE", help="V, max |u|")] = 1.0,
    simulate: Annotated[
        bool, typer.Option(help="Also the scenario's response with its sensor noise.")
    ] = False,
    seed: Annotated[
        int, typer.Option(metavar="SEED", help="The noise's seed (with --simulate).")
    ] = 0,
    closed_loop: Annotated[
        Path | None,
        typer.Option(
            metavar="GAINS_FILE",
            help="GAINS.toml: the experiment in closed loop, the signal (--amplitude in m) on"
            " the position reference about --around, this controller holding the axis;"
            " records its command (implies --simulate).",
        ),
    ] = None,
    around: Annotated[
        float,
        typer.Option(
            metavar="METRES", help="m, the closed-loop operating point (with --closed-loop)."
        ),
    ] = 0.0,
) -> None:
    """Design an identification input and write it as CSV (with --simulate, as a record)."""
    _precheck(scenarios=[scenario], gains=[closed_loop] if closed_loop else [])
    from tunebench.identification.output import run_experiment

    typer.echo(
        run_experiment(
            scenario,
            kind,
            duration,
            amplitude,
            out,
            simulate=simulate,
            seed=seed,
            closed_loop=closed_loop,
            around=around,
        )
    )


# --- studies (issue 10) ---

studies_app = typer.Typer(
    help="List the studies in a storage, or show one (its runs; --csv exports its trials).",
    invoke_without_command=True,
)
app.add_typer(studies_app, name="studies")

StorageOption = Annotated[
    str, typer.Option(metavar="URL", help="Optuna storage URL, or journal:PATH for a journal file.")
]


@studies_app.callback()
def studies(ctx: typer.Context, storage: StorageOption = DEFAULT_STORAGE) -> None:
    """List the studies in a storage: controller, objective, trials, best value, runs."""
    ctx.obj = storage  # `studies --storage URL show NAME` works too
    if ctx.invoked_subcommand is not None:
        return
    from tunebench.tuning.studies import list_studies, render_studies

    render_studies(list_studies(storage), storage, output_console())


@studies_app.command("show")
def studies_show(
    ctx: typer.Context,
    name: Annotated[
        str, typer.Argument(metavar="NAME", help="Study name (see `tunebench studies`).")
    ],
    storage: Annotated[
        str | None,
        typer.Option(
            metavar="URL", help="Optuna storage URL, or journal:PATH; default that of `studies`."
        ),
    ] = None,
    csv: Annotated[
        str | None,
        typer.Option(
            metavar="FILE", help="Also write the study's trials to this CSV file (one row a trial)."
        ),
    ] = None,
) -> None:
    """Show one study: what it optimises, its best trial and who proposed it, its runs."""
    from tunebench.tuning.studies import render_study, show_study

    detail = show_study(storage or ctx.obj or DEFAULT_STORAGE, name, csv=csv)
    render_study(detail, output_console())
