"""``margins --html`` (issue 27): the margin search as one self-contained page, and its section
built from a committed ``margins.json``.

One small search (test_margins.py's linear plant, 60 s at dt = 5 ms; three PIDs, one too hot
to hold at nominal; the delay and the mass) writes the page; it is parsed (every tag closes, no
URL), its cells compared with the ``margins.csv`` of the same run, its "what this says" line
with what the CSV says, and opened in headless chromium (the sort from the fragment, nothing on
the console, no request).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
from pathlib import Path

import pytest
from browser import Page, browse, external, run_in
from conftest import invoke, one_error_line
from test_margins import LINEAR, PID, _gains_file

from tunebench.pages.margins import COLUMNS, margins_html, margins_section, table_id
from tunebench.reports.html import png_image

RESULTS = Path(__file__).parents[1] / "results" / "margins"
COMMITTED = sorted(RESULTS.glob("*/margins.json"))
TABLE = table_id("margins")  # the table of the command's page
NUMBERS = ((5, "nominal"), (6, "limit"), (7, "fails_at"), (8, "margin"))  # (column, CSV key)
NAMES = {"hot": "pid (hot)", "good": "pid (good)", "soft": "pid (soft)"}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """``tunebench margins hot good soft -s linear.toml -a delay=0:40 -a mass=0.5:2 --html``,
    in its folder with the ``sys.argv`` the console script would see. Returns (the page's
    text, the rows of margins.csv as dicts, margins.json, the folder)."""
    folder = tmp_path_factory.mktemp("margins-html")
    (folder / "linear.toml").write_text(LINEAR)
    _gains_file(folder, "hot", {"kp": 400.0, "ki": 20.0, "kd": 0.0})
    _gains_file(folder, "good", PID)
    _gains_file(folder, "soft", {"kp": 20.0, "ki": 10.0, "kd": 0.0})
    args = ["margins", "hot.toml", "good.toml", "soft.toml", "-s", "linear.toml"]
    args += ["-a", "delay=0:40", "-a", "mass=0.5:2", "-o", "out", "--html", "page.html"]
    run_in(folder, args)
    with open(folder / "out" / "margins.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    doc = json.loads((folder / "out" / "margins.json").read_text(encoding="utf-8"))
    return (folder / "page.html").read_text(encoding="utf-8"), rows, doc, folder


def test_the_page_is_well_formed_and_refers_to_nothing_outside(run):
    page, _, _, _ = run
    parsed = Page(page)
    assert parsed.errors == []
    assert external(page, parsed) == []
    assert page.count("<svg") == 1 and "<script src" not in page and "<link" not in page


def test_the_cells_hold_the_numbers_of_margins_csv(run):
    page, rows, _, _ = run
    table = Page(page).tables[TABLE]
    heads = [c["text"] for c in table["head"][0]["cells"]]
    assert heads == [title for title, _ in COLUMNS]  # two units: each row says its own
    assert len(table["rows"]) == len(rows) == 3 * (1 + 2)  # 3 gain sets x (delay + mass' 2)
    for shown, expected in zip(table["rows"], rows, strict=True):
        cells = shown["cells"]
        texts = [c["text"] for c in cells[:5]]
        assert texts == [expected[k] for k in ("controller", "gains", "axis", "side", "unit")]
        for i, key in NUMBERS:
            value = float(expected[key]) if expected[key] else math.nan  # empty: no level
            assert cells[i]["attrs"]["data-value"] == ("NaN" if math.isnan(value) else repr(value))
            if not math.isnan(value) and expected["status"] == "found":
                assert float(cells[i]["text"]) == pytest.approx(value, rel=5e-4), key


def test_a_gain_set_that_fails_at_nominal_is_shown_as_failed(run):
    page, rows, _, _ = run
    table = Page(page).tables[TABLE]
    marked = ["failed" in r["attrs"].get("class", "").split() for r in table["rows"]]
    assert marked == [row["gains"] == "hot" for row in rows] and any(marked)
    for shown, row in zip(table["rows"], rows, strict=True):
        status = shown["cells"][-1]["text"]
        assert (status == "fails at nominal") == (row["status"] == "fails at nominal")
    assert "<td>hot.toml</td><td>no (fails at nominal)</td>" in page  # the provenance


def test_the_says_line_names_the_gain_set_the_data_says(run):
    """The widest delay range among the gain sets that hold at nominal, from the CSV."""
    page, rows, _, _ = run
    delay = {r["gains"]: float(r["limit"]) for r in rows if r["axis"] == "delay"}
    (nominal,) = {float(r["nominal"]) for r in rows if r["axis"] == "delay"}
    held = {name: limit for name, limit in delay.items() if name != "hot"}
    widest = max(held.values())
    assert list(held.values()).count(widest) == 1, held  # the search tells them apart
    winner = NAMES[max(held, key=held.get)]
    line = page.split('<p class="says">What this says: ', 1)[1].split("</p>", 1)[0]
    assert f"{winner} on delay ({nominal:.4g} to {widest:.4g}" in line  # "+": to the end
    assert line.endswith("Fails at nominal: pid (hot).")


def test_the_page_records_where_its_numbers_come_from(run):
    page, _, doc, folder = run
    assert hashlib.sha256((folder / "linear.toml").read_bytes()).hexdigest() in page
    command = "tunebench margins hot.toml good.toml soft.toml -s linear.toml -a delay=0:40"
    assert f"<code>{command} -a mass=0.5:2 -o out --html page.html</code>" in page
    assert f"<dd>{doc['created']} (UTC)</dd>" in page


def test_without_a_figure_the_page_has_its_table_and_no_figure(run):
    _, rows, doc, _ = run
    page = margins_html(doc, None, ["tunebench", "margins"])
    parsed = Page(page)
    assert parsed.errors == [] and "<svg" not in page and "<figure" not in page
    assert len(parsed.tables[TABLE]["rows"]) == len(rows)


@pytest.mark.parametrize("path", COMMITTED, ids=[p.parent.name for p in COMMITTED])
def test_a_committed_margins_json_builds_its_section(path):
    """The section from a committed file alone (its PNG inline, as a results index shows it):
    a row per row of the file, the rows of a gain set failing at nominal marked failed."""
    doc = json.loads(path.read_text(encoding="utf-8"))
    image = png_image((path.parent / "margins.png").read_bytes(), "margins")
    lines = margins_section(doc, path.parent.name, image, heading=path.parent.name)
    section = "\n".join(lines)
    parsed = Page(section)
    assert parsed.errors == [] and external(section, parsed) == []
    table = parsed.tables[table_id(path.parent.name)]
    assert len(table["rows"]) == len(doc["rows"])
    failing = {g["label"] for g in doc["gain_sets"] if not g["holds_at_nominal"]}
    marked = ["failed" in r["attrs"].get("class", "") for r in table["rows"]]
    assert marked == [row["gains"] in failing for row in doc["rows"]]
    assert f"<h2>{path.parent.name}</h2>" in section and "What this says: " in section


def test_html_is_refused_before_simulating_when_it_cannot_be_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "linear.toml").write_text(LINEAR)
    _gains_file(tmp_path, "good", PID)
    (tmp_path / "afile").write_text("")
    args = ["margins", "good.toml", "-s", "linear.toml", "-a", "delay=0:40", "-o", "out"]
    result = invoke(*args, "--html", "afile/page.html")
    assert result.exit_code == 2
    assert "--html afile/page.html" in one_error_line(result.stderr)
    assert not (tmp_path / "out").exists()  # refused before the search made anything


@pytest.mark.browser
def test_chromium_sorts_from_the_fragment_quietly_and_offline(chromium, run, tmp_path):
    page, _, _, folder = run
    original = Page(page).tables[TABLE]["rows"]
    column = 8  # Margin
    values = [float(r["cells"][column]["attrs"]["data-value"]) for r in original]
    direction = "asc" if values == sorted(values, reverse=True) else "desc"  # not as it is
    url = f"{(folder / 'page.html').as_uri()}#sort={TABLE}:{column}:{direction}"
    visit = browse(chromium, url, tmp_path, "--dump-dom")
    assert visit.console == [] and visit.requests == []
    dumped = Page(visit.stdout).tables[TABLE]
    assert dumped["attrs"].get("data-sorted") == f"{column}:{direction}"
    shown = [float(r["cells"][column]["attrs"]["data-value"]) for r in dumped["rows"]]
    assert shown == sorted(values, reverse=direction == "desc") and shown != values
    key = [(r["cells"][1]["text"], r["cells"][2]["text"], r["cells"][3]["text"])
           for r in dumped["rows"]]  # fmt: skip
    assert sorted(key) == sorted(
        (r["cells"][1]["text"], r["cells"][2]["text"], r["cells"][3]["text"]) for r in original
    )  # the same rows, reordered
