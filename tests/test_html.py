"""``bench --html`` (issue 27): one self-contained page, read back by a parser and a browser.

The page is parsed with the standard library's ``html.parser`` (every tag closes, no URL), its
cells compared with ``table.csv``, and it is opened in Debian's headless ``chromium``: the
sort from the URL's fragment, a screenshot that is not blank, nothing on the console and no
request to the network (chromium's net log). Without chromium the browser tests skip, except
where ``TUNEBENCH_REQUIRE_BROWSER=1`` (``.ci/run`` sets it): there they fail.
"""

from __future__ import annotations

import hashlib
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from browser import Page, browse, external, run_in
from conftest import SPREAD, invoke, write_short

from tunebench.controllers.gains import write_gains_file
from tunebench.reports import bench
from tunebench.reports.bench_result import Bench, MonteCarloBench
from tunebench.reports.html import table_id
from tunebench.sim.metrics import UNITS
from tunebench.version import __version__, source_commit


def rows_of(page: Page, index: int) -> list[dict]:
    return page.tables[table_id(index)]["rows"]


def test_svg_figures_are_light_and_keep_their_ids_to_themselves():
    """Two figures of 125,001-point lines (25 s at 0.2 ms) on one page: each id and reference
    prefixed by its figure, each reference to an id of its own figure, the lines decimated to
    the pixels, no URL."""
    from tunebench.reports import plots

    t = np.linspace(0.0, 25.0, 125_001)
    x_d, e = 0.2 * np.sin(2.0 * t), 1e-4 * np.sin(40.0 * t)
    frame = pd.DataFrame({"t": t, "x_d": x_d, "x_p": x_d + e, "e": e, "u": np.sin(t)})
    figures = [plots.svg_text(plots.trace_figure(frame, "one"), f"f{i}-") for i in range(2)]
    seen: set[str] = set()
    for i, svg in enumerate(figures):
        assert svg.startswith("<svg ") and svg.endswith("</svg>")
        ids = re.findall(r'\bid="([^"]+)"', svg)
        refs = [a or b for a, b in re.findall(r'href="#([^"]+)"|url\(#([^)]+)\)', svg)]
        assert ids and refs and all(x.startswith(f"f{i}-") for x in ids + refs)
        assert set(refs) <= set(ids) and not seen & set(ids)
        seen |= set(ids)
        assert "http" not in svg and "<metadata" not in svg
        assert len(svg) < 300_000  # the four lines whole would be about 9 MB
    assert figures[0] == figures[1].replace('"f1-', '"f0-').replace("#f1-", "#f0-")


def test_the_source_commit_is_the_checkouts_or_nothing(tmp_path):
    assert source_commit(tmp_path) == ""  # not a git checkout
    if shutil.which("git") and (Path(__file__).parents[1] / ".git").exists():
        assert re.fullmatch(r"[0-9a-f]{40}( \(modified\))?", source_commit())


# --- a bench with a diverging row set, run once ---------------------------------------------


@pytest.fixture(scope="module")
def nominal(tmp_path_factory):
    """``tunebench bench --html`` on a 0.5 s sine and on a start 0.1 m from the cylinder's end
    where the open loop with a wide valve offset leaves (diverges); with PID at the paper's
    gains and at kp = 30. Run in its folder, with the ``sys.argv`` the console script would
    see. Returns (the page's text, table.csv, the folder)."""
    folder = tmp_path_factory.mktemp("html")
    write_short(folder, "short", duration=0.5, start=0.5)
    (folder / "edge.toml").write_text("duration = 0.5\n[initial]\nposition = 9.9\n")
    write_gains_file(folder / "pid30.toml", "pid", {"kp": 30.0})
    write_gains_file(folder / "wide.toml", "openloop", {"offset": 1000.0})
    args = ["bench", "-s", "short.toml", "-s", "edge.toml", "-c", "pid", "-c", "openloop"]
    args += ["-g", "pid30.toml", "-g", "wide.toml", "-o", "out", "--html", "page.html"]
    run_in(folder, args)
    table = pd.read_csv(folder / "out" / "table.csv")
    return (folder / "page.html").read_text(encoding="utf-8"), table, folder


def test_the_page_is_well_formed_and_refers_to_nothing_outside(nominal):
    page, _, _ = nominal
    parsed = Page(page)
    assert parsed.errors == []
    assert external(page, parsed) == []
    assert page.count("<svg") == 5  # tracking, and per scenario its error and zoom figures
    assert "<script src" not in page and "<link" not in page


def test_the_checks_of_a_page_can_fail():
    bad = '<div><span></div><img src="https://example.org/a.png"><p style="x: url(a.png)">'
    parsed = Page(bad)
    closed = ["<div> never closed", "<span> never closed", "<p> never closed"]
    assert parsed.errors == ["</div> closes <span>", *closed]
    assert len(external(bad, parsed)) == 3  # the src, the url(), the address


def shown_as(text: str, key: str, value: float) -> bool:
    """A cell's text is ``value`` in its column's unit to three significant digits: an error
    in µm, a share in %, a yes/no flag."""
    if isinstance(value, (bool, np.bool_)):
        return text == ("yes" if value else "no")
    if math.isnan(value):
        return text == "-"
    scale = {"m": 1e6, "1": 100.0}.get(UNITS.get(key, ""), 1.0)
    return float(text) == pytest.approx(scale * value, rel=5e-3, abs=5e-3 if scale == 100 else 0)


def test_the_cells_hold_the_numbers_of_table_csv(nominal):
    page, table, _ = nominal
    parsed = Page(page)
    layout = Bench.layout
    heads = [c["text"] for c in parsed.tables[table_id(0)]["head"][0]["cells"]]
    titles = [t.replace("(m)", "(µm)") if UNITS.get(k) == "m" else t for t, k in layout]
    assert heads == ["Controller", "Gains", *titles, "Status"]
    assert "Max (µm)" in heads and "u TV (V/s)" in heads
    for index, (_, csv_rows) in enumerate(table.groupby("scenario", sort=False)):
        rows = rows_of(parsed, index)
        assert len(rows) == len(csv_rows) == 4
        for row, (_, expected) in zip(rows, csv_rows.iterrows(), strict=True):
            cells = row["cells"]
            assert cells[0]["text"] == expected["controller"]
            for cell, (_, key) in zip(cells[2:-1], layout, strict=True):
                exact, value = float(cell["attrs"]["data-value"]), expected[key]
                assert exact == float(value) or (math.isnan(exact) and math.isnan(value)), key
                assert shown_as(cell["text"], key, value), (key, cell["text"], value)
    names = [r["cells"][1]["text"] for r in rows_of(parsed, 0)]
    assert names == ["paper", "gains: pid30.toml", "paper", "gains: wide.toml"]


def test_the_cell_check_can_fail():
    assert shown_as("1.57", "max_abs", 1.568e-6) and not shown_as("1.57", "max_abs", 1.58e-6)
    assert shown_as("48.3", "sat_fraction", 0.483) and not shown_as("0.483", "sat_fraction", 0.483)


def test_a_diverged_run_is_shown_as_failed(nominal):
    page, table, _ = nominal
    parsed = Page(page)
    failed = []
    for index, (_, csv_rows) in enumerate(table.groupby("scenario", sort=False)):
        for row, diverged in zip(rows_of(parsed, index), csv_rows["diverged"], strict=True):
            status = row["cells"][-1]["text"]
            shown = "failed" in row["attrs"].get("class", "").split()
            assert shown == bool(diverged) == status.startswith("failed: diverged at t = ")
            assert status == "ok" or shown
            failed.append(shown)
    assert any(failed) and not all(failed)
    wide = rows_of(parsed, 1)[3]  # edge.toml, the open loop with the wide offset
    assert "failed" in wide["attrs"]["class"] and wide["cells"][-1]["text"].startswith("failed")
    assert "diverged: openloop (gains: wide.toml)" in page  # the winners line


def test_the_page_records_where_its_numbers_come_from(nominal):
    page, _, folder = nominal
    for name in ("short.toml", "edge.toml"):
        assert hashlib.sha256((folder / name).read_bytes()).hexdigest() in page
    command = "tunebench bench -s short.toml -s edge.toml -c pid -c openloop -g pid30.toml"
    assert f"<code>{command} -g wide.toml -o out --html page.html</code>" in page
    assert re.search(r"<dt>git commit</dt><dd><code>([0-9a-f]{40}|unknown)", page)
    assert f"<dt>tunebench</dt><dd>{__version__}</dd>" in page


def test_html_is_refused_before_simulating_when_it_cannot_be_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_short(tmp_path, "short", duration=0.5)
    (tmp_path / "afile").write_text("")
    result = invoke("bench", "-s", "short.toml", "-o", "out", "--html", "afile/page.html")
    assert result.exit_code == 2
    assert "--html afile/page.html" in result.stderr
    assert not (tmp_path / "out").exists()  # refused before the bench made anything


def test_without_plots_the_page_has_the_tables_and_no_figures(tmp_path):
    short = write_short(tmp_path, "short", duration=0.5)
    page_path = tmp_path / "page.html"
    bench.bench([short], ["pid"], out=tmp_path / "out", fmt="json", plots=False,
                tuned_dir=None, html=page_path)  # fmt: skip
    page = page_path.read_text(encoding="utf-8")
    parsed = Page(page)
    assert parsed.errors == [] and "<svg" not in page
    assert [r["cells"][0]["text"] for r in rows_of(parsed, 0)] == ["pid"]


def test_a_monte_carlo_page_shows_each_row_set_out_and_why(tmp_path):
    """With a lost-tracking threshold no loop meets, every row set is out on every sample."""
    (tmp_path / "spread.toml").write_text(SPREAD)
    page_path = tmp_path / "mc.html"
    result = bench.bench(
        [tmp_path / "spread.toml"],
        ["pid"],
        out=tmp_path / "out",
        fmt="json",
        tuned_dir=None,
        samples=3,
        lost_fraction=1e-9,
        html=page_path,
    )
    assert isinstance(result, MonteCarloBench)
    page = page_path.read_text(encoding="utf-8")
    parsed = Page(page)
    assert parsed.errors == [] and external(page, parsed) == []
    (row,) = rows_of(parsed, 0)
    assert row["attrs"]["class"] == "failed"
    assert row["cells"][-1]["text"].startswith("failed: lost tracking on 3/3 samples")
    heads = [c["text"] for c in parsed.tables[table_id(0)]["head"][0]["cells"]]
    assert heads[-5:] == ["Lost (%)", "Over (%)", "Diverged (%)", "Samples", "Status"]
    assert row["cells"][-2]["text"] == "3"
    assert "(Monte Carlo)" in page and "no gain set wins" in page
    sha = r"[0-9a-f]{64}"
    assert re.search(rf"<tr><td>spread</td><td>[^<]*spread.toml</td><td>{sha}</td><td>3</td>"
                     r"<td>1</td></tr>", page)  # fmt: skip
    assert page.count("<svg") == 2  # the box and the worst sample's error


# --- a real browser -------------------------------------------------------------------------


@pytest.mark.browser
def test_the_browser_checks_see_an_error_and_a_request(chromium, tmp_path):
    """The checks of the page below can fail: a script that throws is seen on the console, an
    image from the network in the requests."""
    bad = tmp_path / "bad.html"
    image = '<img src="https://example.org/a.png">'
    bad.write_text(f"<!DOCTYPE html><title>x</title>{image}<script>noSuchFunction();</script>\n")
    visit = browse(chromium, bad.as_uri(), tmp_path, "--dump-dom")
    assert any("Uncaught ReferenceError: noSuchFunction" in line for line in visit.console)
    assert visit.requests == ["https://example.org/a.png"]


@pytest.mark.browser
def test_chromium_sorts_from_the_fragment_quietly_and_offline(chromium, nominal, tmp_path):
    page, _, folder = nominal
    original = rows_of(Page(page), 0)
    column = 2 + [key for _, key in Bench.layout].index("max_abs")
    values = [float(r["cells"][column]["attrs"]["data-value"]) for r in original]
    direction = "asc" if values == sorted(values, reverse=True) else "desc"  # not as it is
    url = f"{(folder / 'page.html').as_uri()}#sort={table_id(0)}:{column}:{direction}"
    visit = browse(chromium, url, tmp_path, "--dump-dom")
    assert visit.console == [] and visit.requests == []
    dumped = Page(visit.stdout)
    assert dumped.tables[table_id(0)]["attrs"].get("data-sorted") == f"{column}:{direction}"
    shown = [
        (r["cells"][0]["text"], r["cells"][1]["text"], r["cells"][column]["attrs"]["data-value"])
        for r in rows_of(dumped, 0)
    ]
    unsorted = [(r["cells"][0]["text"], r["cells"][1]["text"]) for r in original]
    expected = sorted(zip(unsorted, values, strict=True), key=lambda p: p[1],
                      reverse=direction == "desc")  # fmt: skip
    assert [s[:2] for s in shown] == [names for names, _ in expected]
    assert [s[:2] for s in shown] != unsorted
    assert rows_of(dumped, 1) == rows_of(Page(page), 1)  # the other table as it was


@pytest.mark.browser
def test_chromium_draws_the_page_quietly_and_offline(chromium, nominal, tmp_path):
    _, _, folder = nominal
    png = tmp_path / "page.png"
    url = (folder / "page.html").as_uri()
    visit = browse(chromium, url, tmp_path, f"--screenshot={png}", "--window-size=1200,2000")
    assert visit.console == [] and visit.requests == []
    from matplotlib.image import imread

    pixels = imread(png)[..., :3]
    assert pixels.shape[:2] == (2000, 1200)
    assert pixels.std() > 0.05  # text, tables and figures: not a blank page
    grey = pixels.mean(axis=2)
    assert np.mean(grey < 0.5) > 0.005  # some ink
