"""The committed results as one page: ``tunebench report --html results/index.html`` (issue 27).

    results_page(results, rep, command) -> str     the page
    write_results_page(path, results, rep, command)  the page, written atomically

What it shows, each section from the files ``results/`` holds (nothing simulated again but
the reproduction, which ``tunebench report`` measures, the bench of the paper's scenarios, a
few seconds, and the marked points of the fronts):

=========================  ===================================================================
section                    from
=========================  ===================================================================
the paper's comparison     ``rep`` (:func:`tunebench.reports.reproduction.build`): Table 2 cell
                           by cell, the paper's claims, the summary's findings
the paper's scenarios      ``tunebench bench`` run now with ``results/gains/*.toml`` (its
                           output folder, ``results/bench/``, is a user's and not committed)
held-out plants            ``results/robustness/`` (``scripts/robustness.py``: a Monte Carlo
                           bench's files, box and worst-sample figures)
Pareto fronts              ``results/pareto*/*-pareto.csv``, their marked gains ``*.toml``
                           (:func:`tunebench.tuning.fronts.front_report`)
how far the gains hold     ``results/margins/*/margins.json`` and ``margins.png``
provenance                 every file read, with its SHA-256; tunebench's version, the commit
=========================  ===================================================================

A section whose files are missing is left out and named in the page's list of what it lacks
(a ``results/`` need not hold every study); a file that is there but unreadable is an
error naming it. Each section has its "what this says" line, generated from its data by the
module that shows the data (:mod:`tunebench.reports.html`, :mod:`tunebench.pages.margins`,
:mod:`tunebench.pages.fronts`).
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tunebench.display import text
from tunebench.errors import TunebenchError
from tunebench.reports import html
from tunebench.reports.formats import describe
from tunebench.reports.html import ORIGIN_CODE, esc, facts, note, number_cell, says, text_cell
from tunebench.reports.reproduction import Reproduction, summary_lines, table2_cells
from tunebench.reports.saved import read_bench

__all__ = ["RESULTS", "ResultsPageError", "results_page", "write_results_page"]

RESULTS = Path("results")
ROBUSTNESS, MARGINS = "robustness", "margins"
FRONTS = ("pareto", "pareto-robust")  # each a folder of *-pareto.csv and marked *.toml
FOLDED = ("error", "worst")  # a panel per row set: tall; a click opens them


class ResultsPageError(TunebenchError):
    """A results file that is there but cannot be read for the page."""


class _Read:
    """The files a page read, for its provenance: path and SHA-256."""

    def __init__(self) -> None:
        self.files: list[tuple[str, str]] = []
        self.missing: list[str] = []

    def note(self, path: Path) -> Path:
        self.files.append((text(path), hashlib.sha256(path.read_bytes()).hexdigest()))
        return path


def _reproduction(rep: Reproduction) -> list[str]:
    cells = table2_cells(rep)
    columns = [("Controller", False), ("Table 2 column", False), ("paper (µm)", True),
               ("ours (µm)", True), ("ours / paper", True), ("reproduced", False)]  # fmt: skip
    rows = [
        [text_cell(c.controller), text_cell(c.column),
         number_cell(html.three(1e6 * c.paper), c.paper),
         number_cell(html.three(1e6 * c.ours), c.ours),
         number_cell(html.three(c.ratio), c.ratio), text_cell(c.verdict)]
        for c in cells
    ]  # fmt: skip
    failed = ["not reproduced" if c.verdict == "no" else "" for c in cells]
    from tunebench.reports.comparison import claims

    judged = claims(rep)
    claim_rows = [
        [text_cell(c.text), text_cell("yes" if c.supported else "no"), text_cell(c.numbers)]
        for c in judged
    ]
    sc = rep.scenario
    lines = [
        '<section id="reproduction">',
        "<h2>The paper's comparison, measured again</h2>",
        f"<p>Scenario {esc(sc.name)} ({esc(sc.description)}), the paper's gains, "
        f"{sc.duration:g} s at dt = {sc.dt * 1e3:g} ms, RK4. Table 2's &quot;Rms&quot; column"
        " holds the standard deviation, so it is compared with ours. The whole argument:"
        " results/reproduction.md.</p>",
        says(" ".join(summary_lines(rep))),
        *html.table("reproduction-table", columns, rows, failed, kind="table2"),
        "<h3>The paper's claims</h3>",
        *html.table(
            "reproduction-claims",
            [("Claim", False), ("Supported", False), ("Numbers", False)],
            claim_rows,
            ["not supported" if not c.supported else "" for c in judged],
        ),
        "</section>",
    ]
    return lines


def _paper_bench(results: Path, read: _Read) -> list[str]:
    """The bench of the paper's scenarios, run now: its five scenarios, every controller with
    its paper gains and the gains tuned on them (``results/gains/*.toml``)."""
    from tunebench.reports.bench import run_bench, tuned_gains_files

    gains = results / "gains"
    for path in tuned_gains_files(gains):
        read.note(path)
    bench = run_bench(tuned_dir=gains)
    intro = (
        "tunebench bench (run for this page): the paper's Table 2 and Fig. 3 scenarios, every"
        f" controller with its paper gains and the gains tuned on them ({text(gains)}/*.toml)."
    )
    drawn = html.drawn_figures(bench, "bench-f")
    return _bench(bench, drawn, "bench", "The paper's scenarios: paper and tuned gains", intro)


def _robustness(results: Path, read: _Read) -> list[str]:
    """The held-out Monte Carlo bench ``scripts/robustness.py`` wrote, read back."""
    folder = results / ROBUSTNESS
    if not (folder / "summary.json").is_file():
        read.missing.append(f"{text(folder)} (no summary.json)")
        return []
    bench = read_bench(folder)
    for name in ("summary.json", "table.csv", "samples.csv"):
        if (folder / name).is_file():
            read.note(folder / name)
    intro = (
        f"scripts/robustness.py ({text(folder)}/): the rig scenarios over draws of their"
        " [uncertainty] that no tuning saw, every gain set of every controller;"
        f" {text(results / 'robustness.md')} has the held-out gate."
    )
    drawn = html.saved_figures(bench)
    return _bench(bench, drawn, "robustness", "Held-out plants (Monte Carlo)", intro)


def _bench(
    bench: Any, drawn: list[tuple[str, str]], ident: str, title: str, intro: str
) -> list[str]:
    summary = bench.summary()
    lines = [f'<section id="{ident}">', f"<h2>{esc(title)}</h2>", f"<p>{esc(intro)}</p>"]
    sets = sorted({f"{gs.controller} ({describe(gs)})" for gs in bench.gain_sets})
    lines.append(note(f"Created {bench.created}; gain sets: {', '.join(sets)}."))
    lines += html.scenario_files(summary)
    lines += [note(line) for line in html.bench_notes(summary)]
    lines += html.bench_sections(bench, drawn, level=3, prefix=f"{ident}-", fold=FOLDED)
    lines.append("</section>")
    return lines


def _fronts(results: Path, read: _Read) -> list[str]:
    from tunebench.pages.fronts import front_figure_svg, front_section
    from tunebench.tuning.fronts import front_report

    lines: list[str] = []
    for name in FRONTS:
        folder = results / name
        csvs = sorted(folder.glob("*-pareto.csv"))
        if not csvs:
            read.missing.append(f"{text(folder)} (no *-pareto.csv)")
            continue
        marks = sorted(p for p in folder.glob("*.toml"))
        for path in [*csvs, *marks]:
            read.note(path)
        report = front_report(csvs, marks)
        svg = front_figure_svg(report, f"{name}-")
        heading = f"Pareto fronts: {text(folder)}"
        lines += front_section(report, name, svg, heading)
    return lines


def _margins(results: Path, read: _Read) -> list[str]:
    from tunebench.pages.margins import margins_section

    files = sorted((results / MARGINS).glob("*/margins.json"))
    if not files:
        read.missing.append(f"{text(results / MARGINS)} (no */margins.json)")
        return []
    lines: list[str] = []
    for path in files:
        try:
            doc = json.loads(read.note(path).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise ResultsPageError(f"{text(path)}: cannot read it as JSON: {exc}") from None
        png = path.with_name("margins.png")
        shown = html.png_image(read.note(png).read_bytes(), png.name) if png.is_file() else None
        study = path.parent.name
        scenario = doc["scenario"]["name"]
        heading = f"How far the gains hold: {study}"
        heading += f" (scenario {scenario})" if scenario != study else ""
        lines += margins_section(doc, f"margins-{study}", shown, heading)
    return lines


def _origin(created: str, command: Sequence[str] | None, sections: list[str]) -> list[str]:
    """The page's head: where it comes from, what it holds (links to the sections)."""
    lines = [*facts(html.origin(created, command), ORIGIN_CODE), "<nav>", "<ol>"]
    lines += sections
    lines += ["</ol>", "</nav>"]
    return lines


def _files(read: _Read) -> list[str]:
    lines = ['<section id="files">', "<h2>Every file read, with its SHA-256</h2>"]
    lines += html.plain_table(["File", "SHA-256"], read.files)
    if read.missing:
        lines.append(note("Not on this page (no files): " + "; ".join(read.missing) + "."))
    lines.append("</section>")
    return lines


def _contents(body: list[str]) -> list[str]:
    """A link to each section of ``body`` (its ``<section id>`` and first heading)."""
    links, ident = [], None
    for line in body:
        m = re.match(r'<section id="([^"]+)">', line)
        if m:
            ident = m.group(1)
            continue
        h = re.match(r"<h2>(.*)</h2>$", line)
        if h and ident is not None:
            links.append(f'<li><a href="#{ident}">{h.group(1)}</a></li>')
        ident = None
    return links


def results_page(
    results: Path = RESULTS, rep: Reproduction | None = None,
    command: Sequence[str] | None = None,
) -> str:  # fmt: skip
    """The page of ``results`` (see the module docstring); ``rep``: the reproduction measured
    now (None: the page leaves that section out)."""
    created = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    read = _Read()
    body: list[str] = []
    if rep is not None:
        body += _reproduction(rep)
    else:
        read.missing.append("the reproduction (not measured)")
    body += _paper_bench(results, read)
    body += _robustness(results, read)
    body += _fronts(results, read)
    body += _margins(results, read)
    body += _files(read)
    lines = [
        "<h1>tunebench: the committed results</h1>",
        *_origin(created, command, _contents(body)),
    ]
    return html.page(f"tunebench results, {created}", lines + body)


def write_results_page(
    path: Path, results: Path = RESULTS, rep: Reproduction | None = None,
    command: Sequence[str] | None = None,
) -> Path:  # fmt: skip
    """:func:`results_page` written to ``path`` through a temporary file."""
    html.write_page(path, results_page(results, rep, command))
    return path
