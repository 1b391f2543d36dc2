"""Every figure's axes say what they show and in which unit; the front figure draws a marked
gain set in its controller's front's colour; ``simulate`` plots the valve input u (issue 25)."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest
from conftest import write_short
from matplotlib.colors import to_rgba
from typer.testing import CliRunner

import tunebench as tb
from tunebench.cli import app
from tunebench.controllers.gains import write_gains_file
from tunebench.reports import plots
from tunebench.tuning import fronts as F

runner = CliRunner()
# The units the figures may show: SI units of the metrics and traces, and 1 (a fraction)
UNITS = {"m", "s", "V", "V/s", "m s", "1"}


def unit_of(label: str) -> str | None:
    """The last parenthesised text of ``label`` that is a unit."""
    found = [u for u in re.findall(r"\(([^()]*)\)", label) if u in UNITS]
    return found[-1] if found else None


def number(tick: str) -> bool:
    if tick.startswith("$"):  # mathtext: a power of ten on a log axis
        return True
    try:
        float(tick.replace("\u2212", "-"))
    except ValueError:
        return False
    return True


def categorical(axis) -> bool:
    """An axis whose ticks (as drawn) are names, a box per gain set, not numbers: no unit."""
    ticks = [t.get_text() for t in axis.get_ticklabels() if t.get_visible() and t.get_text()]
    return bool(ticks) and not any(number(t) for t in ticks)


def x_label(ax) -> str:
    """The x label a reader sees for ``ax``: its own, or (x shared, its tick labels hidden)
    that of the panel at the bottom of its shared axes."""
    if ax.get_xlabel():
        return ax.get_xlabel()
    siblings = ax.get_shared_x_axes().get_siblings(ax)
    shown = [s for s in siblings if s is not ax and s.get_xlabel()]
    hidden = not any(t.get_visible() and t.get_text() for t in ax.get_xticklabels())
    return shown[0].get_xlabel() if shown and hidden else ""


def assert_labelled(fig) -> None:
    assert fig.axes
    for ax in fig.axes:
        for axis, label in ((ax.xaxis, x_label(ax)), (ax.yaxis, ax.get_ylabel())):
            assert label.strip(), (ax.get_title(), axis.axis_name)
            if not categorical(axis):
                assert unit_of(label), (ax.get_title(), axis.axis_name, label)


def rows() -> list[plots.Row]:
    t = np.linspace(0.0, 2.0, 401)
    out = []
    for i, label in enumerate(("abca (paper)", "pid (paper)")):
        x_d = 0.2 * np.sin(2 * t)
        e = 1e-4 * (i + 1) * np.sin(40 * t)
        u = 2.0 * np.cos(2 * t) + i
        out.append((label, pd.DataFrame({"t": t, "x_d": x_d, "x_p": x_d + e, "e": e, "u": u})))
    return out


@pytest.mark.parametrize("kind", ["tracking", "error", "zoom", "trace", "box"])
def test_every_axis_of_every_figure_names_its_quantity_and_unit(kind):
    r = rows()
    fig = {
        "tracking": lambda: plots.tracking_figure([("one", r), ("two", r)]),
        "error": lambda: plots.error_figure("one", r),
        "zoom": lambda: plots.zoom_figure("one", 2.0, r),
        "trace": lambda: plots.trace_figure(r[0][1], "one loop"),
        "box": lambda: plots.box_figure("one", [("a", [1e-4, 2e-4]), ("b", [1e-3, 3e-3])], "rms"),
    }[kind]()
    plots.png_bytes(fig)  # drawn: tick labels are what a reader sees
    assert_labelled(fig)
    for ax in fig.axes:
        assert unit_of(x_label(ax)) == ("m" if kind == "box" else "s")  # rms of e; time


def test_a_time_axis_on_every_panel_of_the_tracking_figure():
    # the panels' time axes are not shared (scenarios of other durations): each says its own
    fig = plots.tracking_figure([("one", rows()), ("two", rows()[:1])])
    assert [unit_of(ax.get_xlabel()) for ax in fig.axes] == ["s", "s"]


# --- the front figure --------------------------------------------------------------------------


def front_file(path, controller, values, meta):
    gains = [tb.get_controller(controller).defaults(tb.PlantParams())] * len(values)
    table = F.front_table(controller, ("rms", "u_tv"), range(len(values)), values, gains)
    F.write_front(path, table, meta)
    return path


@pytest.fixture
def drawn(monkeypatch):
    """The figures fronts_figure returns, as plot_fronts draws them."""
    figures = []
    make = F.fronts_figure

    def keep(*args, **kwargs):
        figures.append(make(*args, **kwargs))
        return figures[-1]

    monkeypatch.setattr(F, "fronts_figure", keep)
    return figures


def colours(ax) -> tuple[dict[str, tuple], dict[str, tuple]]:
    """(front label -> its step line's colour, mark label -> its marker's face colour)."""
    lines = {ln.get_label(): ln for ln in ax.get_lines() if not ln.get_label().startswith("_")}
    fronts = {k.split(" (")[0]: to_rgba(ln.get_color()) for k, ln in lines.items()
              if ln.get_drawstyle() == "steps-post"}  # fmt: skip
    marks = {k: to_rgba(ln.get_markerfacecolor()) for k, ln in lines.items()
             if ln.get_marker() == "X"}  # fmt: skip
    return fronts, marks


def test_front_figure_axes_and_marks_in_their_controllers_colours(tmp_path, drawn):
    """``front --paper --gains``: the axes are rms (m) and u TV (V/s), and every marked point
    (the paper's gains of each front's controller, a tuned gains file) has its controller's
    front's colour, whatever the order of fronts and marks."""
    sc = write_short(tmp_path, "tiny", duration=0.1)
    meta = {"scenarios": ["tiny"], "scenario_files": [str(sc)]}
    pid = front_file(tmp_path / "pid-pareto.csv", "pid", [[2e-3, 10.0], [1e-3, 100.0]], meta)
    abca = front_file(tmp_path / "abca-pareto.csv", "abca", [[2e-5, 20.0], [1e-5, 200.0]], meta)
    gains = dict(tb.get_controller("abca").defaults(tb.PlantParams()))
    write_gains_file(tmp_path / "mine.toml", "abca", gains)
    png = tmp_path / "fronts.png"
    args = ["front", str(pid), str(abca), "--paper", "--gains", str(tmp_path / "mine.toml")]
    result = runner.invoke(app, [*args, "--png", str(png)])
    assert result.exit_code == 0, result.output
    assert png.read_bytes()[:4] == b"\x89PNG"
    (fig,) = drawn
    assert_labelled(fig)
    (ax,) = fig.axes
    assert unit_of(ax.get_ylabel()) == "m" and "rms" in ax.get_ylabel()
    assert unit_of(ax.get_xlabel()) == "V/s" and "TV" in ax.get_xlabel()
    fronts, marks = colours(ax)
    assert set(fronts) == {"pid", "abca"} and fronts["pid"] != fronts["abca"]
    owner = {"pid paper gains": "pid", "abca paper gains": "abca", "mine": "abca"}
    assert {k.split(" (")[0] for k in marks} == set(owner)
    for label, colour in marks.items():
        assert colour == fronts[owner[label.split(" (")[0]]], label
    # each knee star too
    stars = [to_rgba(ln.get_color()) for ln in ax.get_lines() if ln.get_marker() == "*"]
    assert sorted(stars) == sorted(fronts.values())


def test_a_mark_without_its_controllers_front_has_a_colour_of_its_own(tmp_path, drawn):
    meta = {"scenarios": ["tiny"]}
    paths = [
        front_file(tmp_path / "pid-pareto.csv", "pid", [[2e-3, 10.0], [1e-3, 100.0]], meta),
        front_file(tmp_path / "abca-pareto.csv", "abca", [[2e-5, 20.0]], meta),
    ]
    loaded = F.load_fronts(paths)
    marks = [
        F.Mark("bsmca x", (1e-4, 50.0), "pid", "bsmca"),
        F.Mark("p", (1e-3, 5.0), "pid", "pid"),
    ]
    F.compare_fronts(loaded, marks, tmp_path / "f.png")
    fronts, got = colours(drawn[0].axes[0])
    assert got["p"] == fronts["pid"]
    assert got["bsmca x"] not in fronts.values()


# --- simulate ----------------------------------------------------------------------------------


def test_simulate_plots_the_valve_input_against_time(tmp_path, monkeypatch):
    made = []
    make = plots.trace_figure
    monkeypatch.setattr(plots, "trace_figure", lambda *a: made.append(make(*a)) or made[-1])
    sc = write_short(tmp_path, "tiny", duration=0.1)
    out = tmp_path / "out"
    result = runner.invoke(
        app, ["simulate", "pid", "-s", str(sc), "--out", str(out), "--every", "1"]
    )
    assert result.exit_code == 0, result.output
    (csv,) = out.glob("simulate-*.csv")
    trace = pd.read_csv(csv)
    assert np.ptp(trace["u"]) > 0  # a u that moves: a line of it is not any flat line
    (fig,) = made
    assert_labelled(fig)
    with_u = [
        ax
        for ax in fig.axes
        for ln in ax.get_lines()
        if np.array_equal(ln.get_xdata(), trace["t"]) and np.array_equal(ln.get_ydata(), trace["u"])
    ]
    assert len(with_u) == 1
    assert unit_of(with_u[0].get_ylabel()) == "V" and "u" in with_u[0].get_ylabel()
    assert unit_of(x_label(with_u[0])) == "s"
