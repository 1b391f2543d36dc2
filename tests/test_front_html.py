"""``front --html`` (issue 27): the Pareto front comparison as one self-contained page.

Fronts are written as small front files (straight lines in log-log, one a constant factor
above another) and marked points are made by hand (no simulation), except where the command
is refused before it would simulate. The page is read back with ``html.parser`` (every tag
closes, no URL), its cells compared with the front files, its "what this says" line with
fronts whose order is known; the committed fronts (results/pareto) go through the section
builder; chromium opens the page offline and sorts from the URL's fragment.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from browser import Page, browse, external, run_in
from conftest import invoke, one_error_line

from tunebench.display import fixed3
from tunebench.pages.fronts import front_html, front_section, what_this_says
from tunebench.sim.metrics import METRICS, UNITS
from tunebench.tuning import fronts as F
from tunebench.tuning import pareto as P

COMMITTED = Path(__file__).parents[1] / "results" / "pareto"
EFFORTS = np.logspace(1, 3, 5)  # u_tv, V/s


def line_front(err0: float, slope: float = 1.0, efforts: np.ndarray = EFFORTS) -> np.ndarray:
    """A straight front in log-log: rms = err0 * u_tv^-slope (rows: rms in m, u_tv in V/s)."""
    return np.column_stack([err0 * efforts**-slope, efforts])


def front_file(path: Path, controller: str, values: np.ndarray, meta=None) -> Path:
    gains = [{"kp": 1.0 + i, "ki": 2.0, "kd": 3.0} for i in range(len(values))]
    table = F.front_table(controller, ("rms", "u_tv"), range(10, 10 + len(values)), values, gains)
    F.write_front(path, table, meta)
    return path


def report_of(paths, marks=()) -> F.FrontReport:
    return F.compare_fronts(F.load_fronts(paths), marks)


def says_line(page: str) -> str:
    (line,) = re.findall(r'<p class="says">What this says: (.*?)</p>', page)
    return line.replace("&#x27;", "'")


# two fronts (rms in m, u_tv in V/s) bent at their knees, which cross between them
BENT_A = [[1e-3, 10.0], [1e-4, 20.0], [9e-5, 1000.0]]
BENT_B = [[1e-2, 5.0], [1e-5, 500.0], [9e-6, 5000.0]]

META = {"scenarios": ["short-sine"], "study": "abca-study", "trials": 32,
        "objective_args": {"aggregate": "mean", "u_limit": 10.0}}  # fmt: skip


@pytest.fixture(scope="module")
def two_fronts(tmp_path_factory):
    """``tunebench front abca-pareto.csv pid-pareto.csv --html page.html`` (abca's errors a
    quarter of pid's at the same efforts), run in its folder with the console script's
    ``sys.argv``. Returns (the page's text, the folder)."""
    folder = tmp_path_factory.mktemp("front-html")
    front_file(folder / "abca-pareto.csv", "abca", line_front(1e-3), META)
    front_file(folder / "pid-pareto.csv", "pid", line_front(4e-3), META)
    args = ["front", "abca-pareto.csv", "pid-pareto.csv", "--html", "page.html"]
    run_in(folder, args)
    return (folder / "page.html").read_text(encoding="utf-8"), folder


def test_the_page_is_well_formed_and_refers_to_nothing_outside(two_fronts):
    page, _ = two_fronts
    parsed = Page(page)
    assert parsed.errors == []
    assert external(page, parsed) == []
    assert page.count("<svg") == 1  # the figure --png writes
    assert "<script src" not in page and "<link" not in page
    assert {"fronts-table"} <= set(parsed.tables) and "fronts-marks" not in parsed.tables


def test_the_cells_hold_the_front_files_numbers(two_fronts):
    page, folder = two_fronts
    table = Page(page).tables["fronts-table"]
    heads = [c["text"] for c in table["head"][0]["cells"]]
    assert heads == ["Front", "Point", "Trial", "rms (µm)", "u_tv (V/s)"]
    rows = table["rows"]
    assert [r["cells"][1]["text"] for r in rows] == ["lowest rms", "knee", "lowest u_tv"] * 2
    for name, (lowest, knee_row, cheapest) in (("abca", rows[:3]), ("pid", rows[3:])):
        csv = pd.read_csv(folder / f"{name}-pareto.csv", skiprows=1)  # line 1: the metadata
        k = P.knee(csv[["rms", "u_tv"]].to_numpy())
        which = ((lowest, csv["rms"].idxmin()), (knee_row, k), (cheapest, csv["u_tv"].idxmin()))
        for row, r in which:
            cells = row["cells"]
            assert cells[0]["text"] == name
            assert float(cells[2]["attrs"]["data-value"]) == csv["trial"].iloc[r]
            assert float(cells[3]["attrs"]["data-value"]) == csv["rms"].iloc[r]  # m, exact
            assert float(cells[4]["attrs"]["data-value"]) == csv["u_tv"].iloc[r]
            assert cells[3]["text"] == fixed3(1e6 * csv["rms"].iloc[r])  # µm, three digits
            assert cells[4]["text"] == fixed3(csv["u_tv"].iloc[r])


def test_the_page_records_where_its_numbers_come_from(two_fronts):
    page, folder = two_fronts
    for name in ("abca-pareto.csv", "pid-pareto.csv"):
        assert hashlib.sha256((folder / name).read_bytes()).hexdigest() in page
    command = "tunebench front abca-pareto.csv pid-pareto.csv --html page.html"
    assert f"<dt>command</dt><dd><code>{command}</code></dd>" in page
    assert "<td>short-sine</td>" in page and "abca-study (32 trials)" in page
    assert "rms, u_tv; mean over the scenarios; u_limit 10.0" in page


def test_the_says_line_names_the_dominated_front(two_fronts, tmp_path):
    page, _ = two_fronts
    line = says_line(page)
    assert "pid's front is dominated by abca's" in line
    assert "at the effort of the knees of abca and pid, abca reaches the lowest rms" in line
    # the other way round: pid's errors a quarter of abca's
    a = front_file(tmp_path / "abca-pareto.csv", "abca", line_front(4e-3))
    b = front_file(tmp_path / "pid-pareto.csv", "pid", line_front(1e-3))
    flipped = what_this_says(report_of([a, b]))
    assert "abca's front is dominated by pid's" in flipped and "pid reaches the lowest" in flipped
    # crossing fronts, knees at u_tv 20 and 500 V/s: neither dominated, each lowest at its knee
    bent_a = front_file(tmp_path / "a.csv", "abca", np.array(BENT_A))
    bent_b = front_file(tmp_path / "b.csv", "pid", np.array(BENT_B))
    report = report_of([bent_a, bent_b])
    assert [f.points[k, 1] for f, k in zip(report.fronts, report.knees, strict=True)] == [20, 500]
    crossing = what_this_says(report)
    assert "no front is dominated by the others" in crossing
    assert "abca's knee, abca reaches" in crossing and "pid's knee, pid reaches" in crossing


def test_a_single_front_says_its_knee_against_its_lowest_error(tmp_path):
    a = front_file(tmp_path / "abca-pareto.csv", "abca", np.array(BENT_A))
    report = report_of([a])
    front, k = report.fronts[0], report.knees[0]
    p, trial = front.points, front.table["trial"].iloc[k]
    assert tuple(p[k]) == (1e-4, 20.0)
    line = what_this_says(report)
    assert line.startswith(f"abca's knee (trial {trial}) reaches rms 100 µm at u_tv 20.0 V/s")
    assert f"its lowest, rms {fixed3(1e6 * p[:, 0].min())} µm, needs u_tv" in line
    assert report.dominance is None and "dominated" not in line


def test_marked_gains_are_placed_against_their_front(tmp_path):
    a = front_file(tmp_path / "abca-pareto.csv", "abca", line_front(1e-3))
    b = front_file(tmp_path / "pid-pareto.csv", "pid", line_front(4e-3))
    f = line_front(1e-3)
    behind = F.Mark("abca paper gains", (3 * f[2, 0], f[2, 1]), "abca", "abca")  # 3x the error
    beyond = F.Mark("m", (0.5 * 4e-3 / 30.0, 30.0), "pid", "pid")  # below pid's front
    report = report_of([a, b], [behind, beyond])
    line = what_this_says(report)
    # counted here on the points of the two lines: at least as low in both, not equal
    lower = int(sum((f[:, 0] <= 3 * f[2, 0]) & (f[:, 1] <= f[2, 1])))
    g = line_front(4e-3)
    higher = int(sum((g[:, 0] >= beyond.values[0]) & (g[:, 1] >= beyond.values[1])))
    assert lower == 1 and higher == 1  # abca's 3rd point; pid's 2nd
    assert f"abca paper gains lies behind abca's front ({lower} of its 5 points" in line
    assert f"m lies beyond pid's front (it is lower in every objective than {higher} of" in line
    page = front_html(report, command=["tunebench", "front"])
    marks = Page(page).tables["fronts-marks"]
    heads = [c["text"] for c in marks["head"][0]["cells"]]
    assert heads[3:] == ["rms (µm)", "u_tv (V/s)", "Front points lower in every objective"]
    first, second = marks["rows"]
    assert [c["text"] for c in first["cells"][:3]] == ["abca paper gains", "abca", "abca"]
    assert float(first["cells"][3]["attrs"]["data-value"]) == 3 * f[2, 0]
    assert first["cells"][-1]["text"] == "1" and second["cells"][-1]["text"] == "0"


def test_the_section_of_the_committed_fronts(tmp_path):
    """What the results index calls: the committed fronts, no marks, a prefix and a title."""
    paths = sorted(COMMITTED.glob("*-pareto.csv"))
    assert len(paths) >= 2
    report = report_of(paths)
    lines = front_section(report, "nominal", heading="Nominal fronts")
    html = "\n".join(lines)
    parsed = Page(html)
    assert parsed.errors == [] and external(html, parsed) == []
    assert lines[0] == '<section id="nominal">' and "<h2>Nominal fronts</h2>" in html
    rows = parsed.tables["nominal-table"]["rows"]
    assert "nominal-marks" not in parsed.tables and "<figure>" not in html
    assert len(rows) == 3 * len(paths)
    for front, k, knee_row in zip(report.fronts, report.knees, rows[1::3], strict=True):
        csv = pd.read_csv(front.path, skiprows=1)
        assert knee_row["cells"][1]["text"] == "knee"
        assert float(knee_row["cells"][3]["attrs"]["data-value"]) == csv["rms"].iloc[k]
        assert float(knee_row["cells"][4]["attrs"]["data-value"]) == csv["u_tv"].iloc[k]
    for line in report.dominance.lines:
        assert f"<li>{line}</li>".replace("'", "&#x27;") in html
    default = front_section(report, "x", figure_html="<svg></svg>")
    assert "<h2>Pareto fronts: rms vs u_tv</h2>" in default and "<figure>" in default


@pytest.mark.parametrize("effort", [m for m in METRICS if m != "rms"])
def test_every_figure_axis_names_its_quantity_and_unit(effort):
    fig = F.fronts_figure([[[2e-3, 1.0], [1e-3, 3.0]]], ["pid"], ["rms", effort],
                          [("paper", 2.0, 3e-3)], [0])  # fmt: skip
    (ax,) = fig.axes
    for label, metric in ((ax.get_xlabel(), effort), (ax.get_ylabel(), "rms")):
        quantity, unit = re.fullmatch(r"(.+) \(([^()]+)\)", label).groups()
        assert unit == UNITS[metric], label
        assert quantity != metric and len(quantity.split()) >= 2, label  # words, not the key


def test_html_that_cannot_be_written_is_refused_before_simulating(tmp_path, monkeypatch):
    front_file(tmp_path / "pid-pareto.csv", "pid", line_front(1e-3), META)
    (tmp_path / "afile").write_text("")

    def simulate(*args, **kwargs):
        raise AssertionError("simulated before checking --html")

    monkeypatch.setattr(F, "mark_points", simulate)
    monkeypatch.chdir(tmp_path)
    result = invoke("front", "pid-pareto.csv", "--paper", "--html", "afile/page.html")
    assert result.exit_code == 2
    assert "--html afile/page.html" in one_error_line(result.stderr)
    folder = invoke("front", "pid-pareto.csv", "--paper", "--html", ".")
    assert "--html . is a folder" in one_error_line(folder.stderr)


# --- a real browser -------------------------------------------------------------------------


@pytest.mark.browser
def test_chromium_sorts_the_fronts_from_the_fragment_quietly_and_offline(
    chromium, two_fronts, tmp_path
):
    page, folder = two_fronts
    original = Page(page).tables["fronts-table"]["rows"]
    column = 4  # u_tv
    values = [float(r["cells"][column]["attrs"]["data-value"]) for r in original]
    assert values != sorted(values, reverse=True)  # the sort has something to do
    url = f"{(folder / 'page.html').as_uri()}#sort=fronts-table:{column}:desc"
    visit = browse(chromium, url, tmp_path, "--dump-dom")
    assert visit.console == [] and visit.requests == []
    dumped = Page(visit.stdout).tables["fronts-table"]
    assert dumped["attrs"].get("data-sorted") == f"{column}:desc"
    shown = [(r["cells"][0]["text"], r["cells"][1]["text"]) for r in dumped["rows"]]
    before = [(r["cells"][0]["text"], r["cells"][1]["text"]) for r in original]
    order = sorted(range(len(values)), key=lambda i: -values[i])
    assert shown == [before[i] for i in order]
