"""The ``simulate`` command: one closed loop, its metrics, its trace (CSV) and its plot.

:func:`simulate_one` runs a controller at one gain set on one scenario, traced every ``every``
steps, and writes ``simulate-<scenario>-<controller>-<gains>.csv`` and ``.png`` together (both
or neither) into the output folder; with Monte Carlo samples every sample runs in one batch and
the trace is the worst sample's. Its row is a bench row
(:data:`~tunebench.reports.formats.ROW_KEYS`) in the bench's formats, and it makes the bench's
checks before simulating (:mod:`tunebench.reports.preflight`), but it is no bench: one loop, a
trace as dense as asked, its own files beside the bench's. Hence a module of its own.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

from rich import box
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from tunebench.controllers import get_controller
from tunebench.controllers.gains import GainSet, read_gains_file
from tunebench.display import output_console, text
from tunebench.model.scenario import Scenario, load_scenario
from tunebench.outdir import write_together
from tunebench.reports import preflight
from tunebench.reports.formats import (
    ROW_KEYS,
    SAMPLE_ROW_KEYS,
    UNITS_NOTE,
    cell,
    json_ready,
    records,
)
from tunebench.reports.robust import SUMMARY_KEYS, summarise, worst_samples
from tunebench.sim.batch import Member, Result, simulate_batch

__all__ = ["SAMPLE_COLUMNS", "simulate_one"]

# The columns of the per-sample table of ``simulate --samples``.
SAMPLE_COLUMNS = ("rms", "max_abs", "u_demand_max_abs", "sat_fraction", "u_tv", "diverged")


def simulate_one(
    controller: str,
    scenario: str | Path = "paper-table2",
    gains_file: str | Path | None = None,
    *,
    out: Path = preflight.DEFAULT_OUT,
    fmt: str = "table",
    every: int = preflight.TRACE_EVERY,
    max_trace_mb: float = preflight.DEFAULT_MAX_TRACE_MB,
    samples: int | None = None,
    sample_seed: int | None = None,
    console: Console | None = None,
) -> tuple[Result, list[Path]]:
    """The ``simulate`` command: one closed loop; print its metrics, write trace and plot.

    Files in ``out``: ``simulate-<scenario>-<controller>-<gains>.csv`` (the trace every
    ``every`` steps, columns :data:`tunebench.TRACE_COLUMNS`) and the same name ``.png``,
    written together (both or neither). A trace whose CSV or memory would exceed
    ``max_trace_mb`` (MB) is refused before simulating.
    ``fmt``: table, or json (one object with :data:`~tunebench.reports.formats.ROW_KEYS`,
    ``trace_csv`` and ``plot``).

    With Monte Carlo samples (``samples``, ``sample_seed``; default the scenario's): every
    sample runs (one batch); the table has one row per sample, ``...-samples.csv`` holds them,
    and the trace and plot are the worst sample's (largest rms, a diverged one first). The
    returned Result is the batch of samples; json adds ``samples`` (a list of rows).
    """
    from tunebench.reports import plots

    if fmt not in ("table", "json"):
        raise preflight.BenchError(f"unknown format {fmt!r} (formats: table, json)")
    if every < 1:
        raise preflight.BenchError(f"--every must be >= 1 (steps between trace rows), got {every}")
    console = console or output_console()
    name = get_controller(controller).name
    sc = load_scenario(scenario)
    gs = read_gains_file(gains_file, name) if gains_file else GainSet(name, {}, "paper")
    # The array and the DataFrame made of it are held at once.
    size = preflight.trace_size([sc], 1, every, csv=True, copies=2)
    preflight.check_trace_size(size, max_trace_mb, "write fewer rows with a larger --every")
    draws = sc.samples(samples, sample_seed)  # bad --samples: refused before --out is made
    preflight.check_out_dir(out)
    stem = "-".join(plots.file_stem(s) for s in ("simulate", sc.name, name, gs.label))
    paths = _paths(out, stem, sc, draws, sample_seed)
    stages = 4 if draws[0].sample >= 0 else 3  # Monte Carlo: and tracing the worst sample
    with preflight.progress_steps(fmt != "json", total=stages) as step:
        result, batch, title = _run(sc, name, gs, draws, every, step)
        frame = result.trace_frame(0)
        step("plotting")
        png = plots.png_bytes(plots.trace_figure(frame, title))
        step("writing the trace")
        files = [
            (paths[0], lambda fh: frame.to_csv(fh, index=False)),
            (paths[1], lambda fh: fh.write(png)),
        ]
        if batch is not None:
            per_sample = batch.metrics[list(SAMPLE_ROW_KEYS)]
            files.append((paths[2], lambda fh: per_sample.to_csv(fh, index=False)))
        write_together(files)
    if batch is not None:
        return _print_samples(batch, title, fmt, console, paths), paths
    _print_row(result, title, fmt, console, paths)
    return result, paths


def _paths(
    out: Path, stem: str, sc: Scenario, draws: Sequence[Scenario], sample_seed: int | None
) -> list[Path]:
    """The trace's CSV and its plot; with Monte Carlo draws the worst sample's, named after
    the draws and their seed, and the CSV of every sample."""
    if draws[0].sample < 0:
        return [out / f"{stem}.csv", out / f"{stem}.png"]
    stem += f"-mc{len(draws)}-seed{sc.draw_seed(sample_seed)}"
    return [out / f"{stem}-worst.csv", out / f"{stem}-worst.png", out / f"{stem}-samples.csv"]


def _run(
    sc: Scenario,
    name: str,
    gs: GainSet,
    draws: Sequence[Scenario],
    every: int,
    step: Callable[[str], None],
) -> tuple[Result, Result | None, str]:
    """The loop traced every ``every`` steps (with Monte Carlo draws the worst sample's), the
    batch of every sample (None without draws), and the plot's title."""
    title = f"{sc.name}: {name} ({gs.label})"
    step(f"simulating {name} on {sc.name}")
    batch = None
    if draws[0].sample >= 0:
        batch = simulate_batch([Member(d, name, gs.gains, label=gs.label) for d in draws])
        k = int(worst_samples(batch.metrics).index[0])
        title += f": worst of {len(draws)} samples (sample {k})"
        step(f"tracing sample {k}")
        member = batch.members[k]
    else:
        member = Member(sc, name, gs.gains, label=gs.label)
    result = simulate_batch([member], trace=True, trace_every=every)
    row = result.metrics.iloc[0]
    if row["diverged"]:  # the trace ends there; say when and why
        title += f": diverged at t = {row['diverged_t']:.6g} s ({row['diverged_reason']})"
    return result, batch, title


def _print_row(result: Result, title: str, fmt: str, console: Console, paths: list[Path]) -> None:
    """``simulate``: the loop's metrics, as a table or one JSON object."""
    row = records(result.metrics)[0]
    if fmt == "json":
        row |= {"trace_csv": text(paths[0]), "plot": text(paths[1])}
        console.file.write(json.dumps(row, indent=2, allow_nan=False) + "\n")
        return
    table = Table(title=title, box=box.SIMPLE_HEAD)
    table.add_column("metric")
    table.add_column("value", justify="right", no_wrap=True)
    for key in ROW_KEYS[3:]:
        table.add_row(key, cell(result.metrics.loc[0, key]))
    console.print(table)
    console.print(UNITS_NOTE)
    for path in paths:
        console.print(f"wrote {text(path)}", markup=False, highlight=False)


def _print_samples(
    batch: Result, title: str, fmt: str, console: Console, paths: list[Path]
) -> Result:
    """``simulate --samples``: one row per sample, then the summary over them."""
    sc = batch.members[0].scenario
    row = summarise(batch.metrics, {sc.name: sc.reference.amplitude}).iloc[0]
    if fmt == "json":
        doc = {
            "summary": {k: json_ready(row[k]) for k in SUMMARY_KEYS},
            "samples": records(batch.metrics, SAMPLE_ROW_KEYS),
            "trace_csv": text(paths[0]),
            "plot": text(paths[1]),
            "samples_csv": text(paths[2]),
        }
        console.file.write(json.dumps(doc, indent=2, allow_nan=False) + "\n")
        return batch
    first = batch.members[0]
    heading = f"{sc.name}: {first.controller.name} ({first.label}) per sample"
    table = Table(title=escape(heading), box=box.SIMPLE_HEAD)
    table.add_column("sample", justify="right")
    for key in SAMPLE_COLUMNS:
        table.add_column(key, justify="right", no_wrap=True)
    for i, m in enumerate(batch.members):
        cells = [cell(batch.metrics.loc[i, key]) for key in SAMPLE_COLUMNS]
        table.add_row(str(m.scenario.sample), *cells)
    console.print(table)
    console.print(
        f"rms median {row['rms']:.3e} m, p95 {row['rms_p95']:.3e}, worst {row['rms_worst']:.3e};"
        f" lost {row['lost_rate']:.3g}, diverged {row['diverged_rate']:.3g} of"
        f" {int(row['samples'])} samples. {title}.",
        markup=False,
        highlight=False,
    )
    for path in paths:
        console.print(f"wrote {text(path)}", markup=False, highlight=False)
    return batch
