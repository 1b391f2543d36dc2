"""``tunebench report --html``: the committed results as one page (issue 27).

The page is read back by ``html.parser`` and its cells compared with what it was made from —
single ``tb.simulate`` runs of the committed gains on the paper's scenarios,
``results/robustness/table.csv`` and ``samples.csv`` (scipy's Wilcoxon test on them), each
``results/margins/*/margins.json`` — read here with the standard library, not with the code
that wrote the page; the committed ``results/index.html`` is held to the same files (a page
left behind by a newer result fails). Headless chromium opens it from ``file://``.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from browser import Page, browse, external
from conftest import invoke, one_error_line
from scipy import stats
from test_bench import write_scenario

import tunebench as tb
from tunebench.controllers.gains import read_gains_file
from tunebench.pages.results import results_page
from tunebench.reports import paper
from tunebench.reports import reproduction as report
from tunebench.reports.preflight import BenchError

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
INDEX = RESULTS / "index.html"


def csv_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def table_rows(parsed: Page, prefix: str) -> list[dict]:
    """Every row of the page's tables whose id starts with ``prefix``, in the page's order."""
    return [row for ident, t in parsed.tables.items() if ident.startswith(prefix)
            for row in t["rows"]]  # fmt: skip


KEYS = {"Max": "max", "Min": "min", "Mean": "mean", "Rms": "rms", "Std": "std",
        "Peak to peak": "peak_to_peak", "rms p95": "rms_p95", "Max abs": "max_abs",
        "max |e| p95": "max_abs_p95", "Lost": "lost_rate"}  # fmt: skip


def _columns(parsed: Page, ident: str) -> dict[int, str]:
    """Column index -> metric, from the table's headings (their titles without the unit)."""
    heads = parsed.tables[ident]["head"][0]["cells"]
    titles = [h["text"].split(" (")[0] for h in heads]
    return {i: KEYS[t] for i, t in enumerate(titles) if t in KEYS}


def _same(shown: str, value: float) -> bool:
    x = float(shown)
    return x == value or (np.isnan(x) and np.isnan(value))


def assert_bench_cells(parsed: Page, prefix: str, table_csv: Path) -> None:
    """The page's tables ``prefix``table-*: a row per row of ``table_csv`` in its order, each
    number cell's ``data-value`` that row's value in the column its heading names."""
    expected = csv_rows(table_csv)
    rows = table_rows(parsed, f"{prefix}table-")
    assert len(rows) == len(expected) > 0
    columns = _columns(parsed, f"{prefix}table-0")
    assert len(columns) >= 5
    for row, want in zip(rows, expected, strict=True):
        assert row["cells"][0]["text"] == want["controller"]
        for i, key in columns.items():
            value = float(want[key]) if want[key] != "" else float("nan")
            assert _same(row["cells"][i]["attrs"]["data-value"], value), (key, want)


@functools.cache
def paper_runs() -> dict[tuple[str, str], pd.DataFrame]:
    """Each controller on the paper's scenarios, one ``tb.simulate`` per gain set: its paper
    gains and the committed tuned ones (``results/gains/C.toml``), by (controller, kind)."""
    runs = {}
    for c in tb.PAPER_CONTROLLERS:
        runs[c, "paper"] = tb.simulate(tb.PAPER_SCENARIOS, c).metrics
        tuned = read_gains_file(RESULTS / "gains" / f"{c}.toml")
        runs[c, "tuned"] = tb.simulate(tb.PAPER_SCENARIOS, c, tuned.gains).metrics
    return runs


def assert_paper_bench(parsed: Page) -> None:
    """The page's bench of the paper's scenarios holds what single runs of the committed gains
    give, bit for bit."""
    runs = paper_runs()
    for index, scenario in enumerate(tb.PAPER_SCENARIOS):
        ident = f"bench-table-{index}"
        rows = parsed.tables[ident]["rows"]
        assert len(rows) == 2 * len(tb.PAPER_CONTROLLERS)
        columns = _columns(parsed, ident)
        assert set(columns.values()) >= {"max", "rms", "std", "max_abs"}
        for row in rows:
            c, gains = row["cells"][0]["text"], row["cells"][1]["text"]
            kind = "paper" if gains == "paper" else "tuned"
            assert kind == "paper" or gains.endswith(f"gains/{c}.toml"), gains
            want = runs[c, kind].set_index("scenario").loc[scenario]
            for i, key in columns.items():
                assert _same(row["cells"][i]["attrs"]["data-value"], float(want[key])), key


def assert_margins_cells(parsed: Page) -> None:
    for path in sorted((RESULTS / "margins").glob("*/margins.json")):
        doc = json.loads(path.read_text(encoding="utf-8"))
        rows = parsed.tables[f"margins-{path.parent.name}-table"]["rows"]
        assert len(rows) == len(doc["rows"]) > 0
        heads = [
            c["text"]
            for c in parsed.tables[f"margins-{path.parent.name}-table"]["head"][0]["cells"]
        ]
        limit = next(i for i, h in enumerate(heads) if h.startswith("Limit"))
        values = sorted(float(r["cells"][limit]["attrs"]["data-value"]) for r in rows)
        assert values == sorted(float(r["limit"]) for r in doc["rows"])


@pytest.fixture(scope="module")
def committed():
    """The page of the committed results, without the reproduction (measured elsewhere)."""
    page = results_page(RESULTS, None, ["tunebench", "report", "--html", "index.html"])
    return page, Page(page)


def test_the_page_is_well_formed_and_refers_to_nothing_outside(committed):
    page, parsed = committed
    assert parsed.errors == [] and external(page, parsed) == []
    assert "<script src" not in page and "<link" not in page


def test_its_tables_hold_the_committed_numbers(committed):
    _, parsed = committed
    assert_paper_bench(parsed)
    assert_bench_cells(parsed, "robustness-", RESULTS / "robustness" / "table.csv")
    assert_margins_cells(parsed)


def test_the_page_names_every_file_it_read_with_its_digest(committed):
    page, _ = committed
    for path in [RESULTS / "gains" / "abca.toml", *sorted(RESULTS.glob("margins/*/margins.json")),
                 *sorted(RESULTS.glob("pareto/*-pareto.csv"))]:  # fmt: skip
        assert hashlib.sha256(path.read_bytes()).hexdigest() in page, path
    assert "the reproduction (not measured)" in page


def test_every_section_says_what_it_shows(committed):
    page, parsed = committed
    tables = [t for t in parsed.tables if t.startswith(("bench-table-", "robustness-table-"))]
    margins = list(RESULTS.glob("margins/*/margins.json"))
    fronts = [d for d in ("pareto", "pareto-robust") if list((RESULTS / d).glob("*-pareto.csv"))]
    assert page.count('<p class="says">What this says: ') == len(tables) + len(margins) + len(
        fronts
    )
    assert re.search(r"paper-table2: abca \(tuned: [^)]*results/gains/abca\.toml\) wins", page)


def test_the_monte_carlo_winner_carries_its_p_value(committed):
    """The held-out winner per scenario (the lowest median max |e| among the row sets that
    lose no sample and stay within the limits on all) and scipy's one-sided paired Wilcoxon
    p-value against the runner-up, from the committed CSV files."""
    page, _ = committed
    table = csv_rows(RESULTS / "robustness" / "table.csv")
    samples = csv_rows(RESULTS / "robustness" / "samples.csv")
    for scenario in dict.fromkeys(r["scenario"] for r in table):
        ok = [
            r
            for r in table
            if r["scenario"] == scenario
            and float(r["lost_rate"]) == 0
            and float(r["over_limit_rate"]) == 0
            and np.isfinite(float(r["max_abs"]))
        ]
        ok.sort(key=lambda r: float(r["max_abs"]))
        per = [
            [float(s["max_abs"]) for s in sorted(samples, key=lambda s: int(s["sample"]))
             if (s["scenario"], s["controller"], s["gains"]) == (scenario, r["controller"],
                                                               r["gains"])]
            for r in ok[:2]
        ]  # fmt: skip
        p = stats.wilcoxon(per[0], per[1], alternative="less").pvalue
        assert f"{scenario}: {ok[0]['controller']} (" in page
        said = f"paired Wilcoxon p = {p:.2g} that its max_abs is below the runner-up"
        assert f"{said} {ok[1]['controller']} (" in page


def test_a_folder_without_results_is_named_and_a_broken_file_is_an_error(tmp_path):
    shutil.copytree(RESULTS / "robustness", tmp_path / "robustness")
    page = results_page(tmp_path)
    assert "Not on this page (no files): " in page
    assert f"{tmp_path / 'margins'} (no */margins.json)" in page
    assert Page(page).errors == []
    assert table_rows(Page(page), "robustness-table-")
    (tmp_path / "robustness" / "summary.json").write_text("{", encoding="utf-8")
    with pytest.raises(BenchError, match=r"robustness/summary\.json: cannot read it as JSON"):
        results_page(tmp_path)


@pytest.fixture(scope="module")
def short_report(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    fig3 = {c.scenario: write_scenario(tmp, c.scenario, c.scenario.split("-")[-1])
            for c in paper.FIG3_CLAIMS}  # fmt: skip
    keys = ("baseline", "window", "no-disturbance", "cross-term", "eta-0", "euler")
    variants = [v for v in report.VARIANTS if v.key in keys]
    return report.build(write_scenario(tmp), fig3_scenarios=fig3, variants=variants)


def test_the_reproduction_section_holds_what_was_measured(tmp_path, short_report):
    page = results_page(tmp_path, short_report)
    parsed = Page(page)
    rows = parsed.tables["reproduction-table"]["rows"]
    assert len(rows) == 3 * len(paper.PAPER_TABLE2["abca"])
    first = rows[0]["cells"]  # PID, Max
    assert first[0]["text"] == "PID"
    assert float(first[2]["attrs"]["data-value"]) == paper.PAPER_TABLE2["pid"]["max"]
    assert float(first[3]["attrs"]["data-value"]) == short_report.ours.loc["pid", "max"]
    claims = parsed.tables["reproduction-claims"]["rows"]
    assert len(claims) == len(report.claims(short_report))
    assert "magnitude cells (Max, Min, Rms, Peak to peak) are within" in page


def test_html_that_cannot_be_written_is_refused_before_measuring(tmp_path):
    (tmp_path / "file").write_text("x")
    result = invoke("report", "--out", tmp_path / "r.md", "--html", tmp_path / "file" / "i.html")
    assert result.exit_code == 2
    assert one_error_line(result.stderr).startswith("error: --html ")
    assert not (tmp_path / "r.md").exists()
    result = invoke("report", "--out", tmp_path / "r.md", "--html", tmp_path / "i.html",
                    "--results", tmp_path / "nowhere")  # fmt: skip
    assert result.exit_code == 2
    assert one_error_line(result.stderr).endswith("nowhere: no such folder")


def test_the_committed_page_holds_the_committed_numbers():
    page = INDEX.read_text(encoding="utf-8")
    parsed = Page(page)
    assert parsed.errors == [] and external(page, parsed) == []
    assert_paper_bench(parsed)
    assert_bench_cells(parsed, "robustness-", RESULTS / "robustness" / "table.csv")
    assert_margins_cells(parsed)
    assert parsed.tables["reproduction-table"]["rows"]
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "(results/index.html)" in readme


@pytest.mark.browser
def test_chromium_shows_the_committed_page_quietly_and_offline(chromium, tmp_path):
    url = f"{INDEX.as_uri()}#sort=bench-table-0:3:desc"
    visit = browse(chromium, url, tmp_path, "--dump-dom")
    assert visit.console == [] and visit.requests == []
    dumped = Page(visit.stdout)
    assert dumped.tables["bench-table-0"]["attrs"].get("data-sorted") == "3:desc"
    values = [float(r["cells"][3]["attrs"]["data-value"])
              for r in dumped.tables["bench-table-0"]["rows"]]  # fmt: skip
    assert values == sorted(values, reverse=True)
    png = tmp_path / "page.png"
    visit = browse(chromium, INDEX.as_uri(), tmp_path, f"--screenshot={png}",
                   "--window-size=1200,2400")  # fmt: skip
    assert visit.console == [] and visit.requests == []
    from matplotlib.image import imread

    pixels = imread(png)[..., :3]
    assert pixels.std() > 0.05 and np.mean(pixels.mean(axis=2) < 0.5) > 0.005


@pytest.mark.slow
def test_report_html_end_to_end(tmp_path):
    result = invoke("report", "--out", tmp_path / "r.md", "--html", tmp_path / "index.html",
                    "--results", RESULTS)  # fmt: skip
    assert result.exit_code == 0, result.stderr
    page = (tmp_path / "index.html").read_text(encoding="utf-8")
    parsed = Page(page)
    assert parsed.errors == [] and external(page, parsed) == []
    assert_paper_bench(parsed)
    assert parsed.tables["reproduction-table"]["rows"]
