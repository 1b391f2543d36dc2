"""The scenarios, simulate, bench and report commands through typer's CliRunner."""

from __future__ import annotations

import functools
import io
import json

import pandas as pd
import pytest
from conftest import write_short
from typer.testing import CliRunner

import tunebench as tb
from tunebench.cli import app
from tunebench.controllers.gains import write_gains_file
from tunebench.reports import bench, paper
from tunebench.reports import reproduction as report

runner = CliRunner()


def write_scenario(folder, name="short", kind="sine"):
    return write_short(folder, name, kind=kind, start=0.5)


@pytest.fixture
def work(tmp_path, monkeypatch):
    """A clean working directory with a short scenario and a few gains files."""
    monkeypatch.chdir(tmp_path)
    write_scenario(tmp_path)
    write_gains_file(tmp_path / "pid30.toml", "pid", {"kp": 30.0})
    (tmp_path / "malformed.toml").write_text('controller = "pid"\n[gains\n')
    (tmp_path / "badname.toml").write_text('controller = "abca"\n[gains]\nk9 = 1.0\n')
    (tmp_path / "afile").write_text("")
    return tmp_path


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def expected_rows(scenario, gains=None):
    """tb.simulate's rows for the paper controllers (and extra (controller, gains, label))."""
    rows = []
    for c in tb.PAPER_CONTROLLERS:
        rows.append(tb.simulate(scenario, c).metrics.iloc[0])
        for controller, values, label in gains or ():
            if controller == c:
                row = tb.simulate(scenario, c, values).metrics.iloc[0].copy()
                row["gains"] = label
                rows.append(row)
    return rows


def test_bench_json_is_the_only_stdout_and_equals_simulate(work):
    result = invoke("bench", "-s", "short.toml", "-g", "pid30.toml", "-o", "out", "-f", "json")
    assert result.exit_code == 0, result.output
    assert result.stderr == ""  # no progress bar, no notes
    rows = json.loads(result.stdout)
    expected = expected_rows("short.toml", [("pid", {"kp": 30.0}, "pid30")])
    assert len(rows) == len(expected) == 4
    for row, exp in zip(rows, expected, strict=True):
        assert list(row) == list(bench.ROW_KEYS)
        assert (row["scenario"], row["controller"], row["gains"]) == (
            exp["scenario"],
            exp["controller"],
            exp["gains"],
        )
        for key in tb.METRICS:
            assert row[key] == exp[key], key
        assert row["diverged"] is False
    assert (work / "out" / "table.csv").is_file()


def test_bench_table_prints_tables_and_who_wins(work):
    result = invoke("bench", "-s", "short.toml", "-s", "./short.toml", "-o", "out", "--no-plots")
    assert result.exit_code == 0, result.output
    out = result.stdout
    for title in ("Max", "Min", "Mean", "Rms", "Peak to peak", "Std", "Diverged"):
        assert title in out
    winner = [line for line in out.splitlines() if " wins, max_abs = " in line]
    assert len(winner) == 1 and winner[0].startswith("short: abca (paper) wins")
    abca = tb.simulate("short.toml", "abca").metrics.iloc[0]
    assert f"{abca['max']:.3e}" in out
    assert sorted(p.name for p in (work / "out").iterdir()) == [
        "summary.json",
        "table.csv",
        "table.md",
    ]


def test_bench_csv_round_trips_through_pandas(work):
    result = invoke(
        "bench", "-s", "short.toml", "-c", "pid", "-c", "abca", "-o", "out", "-f", "csv"
    )
    assert result.exit_code == 0, result.output
    table = pd.read_csv(io.StringIO(result.stdout))
    assert list(table.columns) == list(bench.ROW_KEYS)
    assert list(table["controller"]) == ["pid", "abca"]
    on_disk = pd.read_csv(work / "out" / "table.csv")
    pd.testing.assert_frame_equal(table, on_disk, check_exact=True)
    for _, row in table.iterrows():
        exp = tb.simulate("short.toml", row["controller"]).metrics.iloc[0]
        for key in tb.METRICS:
            assert row[key] == exp[key], key


def test_bench_markdown(work):
    result = invoke("bench", "-s", "short.toml", "-o", "out", "-f", "markdown", "--no-plots")
    assert result.exit_code == 0, result.output
    assert result.stdout.startswith("# tunebench bench")
    assert "## short" in result.stdout and "| bsmca | paper |" in result.stdout
    assert result.stdout.strip() == (work / "out" / "table.md").read_text().strip()


def test_bench_writes_the_figures(work):
    result = invoke("bench", "-s", "short.toml", "-c", "abca", "-o", "figs")
    assert result.exit_code == 0, result.output
    for name in ("tracking.png", "error-short.png", "zoom-short.png"):
        data = (work / "figs" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000
    assert "wrote 6 files to figs" in result.stdout


def test_bench_picks_up_tuned_gains_unless_told_not_to(work):
    write_gains_file(work / "results/gains/pid-tuned.toml", "pid", {"kd": 4.0})
    args = ("bench", "-s", "short.toml", "-c", "pid", "-o", "out", "-f", "json")
    labels = [row["gains"] for row in json.loads(invoke(*args).stdout)]
    assert labels == ["paper", "pid-tuned"]
    labels = [row["gains"] for row in json.loads(invoke(*args, "--no-tuned").stdout)]
    assert labels == ["paper"]


BAD = [
    (("bench", "-s", "nope"), "unknown scenario 'nope' (scenarios: "),
    (("bench", "-c", "nope"), "unknown controller 'nope' (controllers: abca, bsmca, pid"),
    (("bench", "-g", "missing.toml"), "missing.toml: no such gains file"),
    (("bench", "-g", "malformed.toml"), "malformed.toml: TOML syntax error"),
    (("bench", "-g", "badname.toml"), "unknown gain 'k9' for abca (gains: k1, k2, k3"),
    (("bench", "-c", "abca", "-g", "pid30.toml"), "'pid', but 'abca' was asked for"),
    (("bench", "-o", "afile"), "cannot write to output folder afile: it is a file"),
    (("bench", "-o", "afile/sub"), "cannot write to output folder afile/sub"),
    (("bench", "-f", "xml"), "unknown format 'xml' (formats: table, csv, markdown, json)"),
    (("simulate", "nope"), "unknown controller 'nope'"),
    (("simulate", "abca", "-g", "pid30.toml"), "'pid', but 'abca' was asked for"),
    (("simulate", "pid", "-s", "nope.toml"), "nope.toml: no such scenario file"),
    (("simulate", "pid", "-o", "afile"), "it is a file"),
    (("simulate", "pid", "--every", "0"), "--every must be >= 1"),
    (("scenarios", "-f", "xml"), "unknown format 'xml'"),
    (("report", "-o", "."), "it is a folder"),
    (("report", "-o", "afile/report.md"), "cannot write to output folder afile"),
]


@pytest.mark.parametrize(("args", "message"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_is_one_line_and_exit_2(work, args, message):
    before = sorted(p.name for p in work.rglob("*"))
    result = invoke(*args, *(("-o", "out") if "-o" not in args and args[0] != "scenarios" else ()))
    assert result.exit_code == 2, result.output
    assert result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert message in lines[0]
    assert "Traceback" not in result.output
    assert sorted(p.name for p in work.rglob("*")) == before  # nothing written


def test_simulate_prints_metrics_and_writes_trace_and_plot(work):
    args = ("simulate", "pid", "-s", "short.toml", "-g", "pid30.toml", "-o", "sim", "-f", "json")
    result = invoke(*args, "--every", "5")
    assert result.exit_code == 0, result.output
    row = json.loads(result.stdout)
    exp = tb.simulate("short.toml", "pid", {"kp": 30.0}, trace=True, trace_every=5)
    for key in tb.METRICS:
        assert row[key] == exp.metrics.iloc[0][key], key
    assert row["gains"] == "pid30"
    trace = pd.read_csv(row["trace_csv"])
    assert list(trace.columns) == list(tb.TRACE_COLUMNS)
    assert len(trace) == 1000  # 5000 steps, every 5th
    pd.testing.assert_frame_equal(trace, exp.trace_frame(0), check_exact=True)
    png = (work / row["plot"]).read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 1000


def test_simulate_table(work):
    result = invoke("simulate", "abca", "-s", "short.toml", "-o", "sim")
    assert result.exit_code == 0, result.output
    exp = tb.simulate("short.toml", "abca").metrics.iloc[0]
    assert f"{exp['max_abs']:.3e}" in result.stdout
    assert "wrote sim/simulate-short-abca-paper.csv" in result.stdout


def test_scenarios_lists_shipped_and_local(work):
    (work / "scenarios").mkdir()
    write_scenario(work / "scenarios", "mine", "ramp")
    result = invoke("scenarios")
    assert result.exit_code == 0, result.output
    for name in (*tb.PAPER_SCENARIOS, "table1-as-printed", "mine"):
        assert name in result.stdout
    rows = {r["name"]: r for r in json.loads(invoke("scenarios", "-f", "json").stdout)}
    assert rows["mine"]["source"] == "./scenarios"
    assert rows["mine"]["disturbance"] == "ramp 20 N/s from 0.5 s"
    assert rows["paper-table2"]["duration"] == 25.0


def test_scenarios_lists_the_rest_and_marks_a_malformed_local_file(work):
    (work / "scenarios").mkdir()
    (work / "scenarios" / "broken.toml").write_text("duration = -1.0\n")
    result = invoke("scenarios")
    assert result.exit_code == 0, result.output
    line = next(line for line in result.stdout.splitlines() if "broken" in line)
    assert "BROKEN:" in line and "broken.toml: key 'duration' must be > 0" in line
    assert all(name in result.stdout for name in tb.PAPER_SCENARIOS)
    rows = {r["name"]: r for r in json.loads(invoke("scenarios", "-f", "json").stdout)}
    assert "key 'duration' must be > 0" in rows["broken"]["error"]
    assert rows["broken"]["duration"] is None and rows["paper-table2"]["error"] is None


def test_report_command_writes_the_report(work, monkeypatch):
    # The full report takes a minute of CPU; the command is tested on 1 s scenarios.
    fig3 = {c.scenario: write_scenario(work, c.scenario, c.scenario.split("-")[-1])
            for c in paper.FIG3_CLAIMS}  # fmt: skip
    variants = [v for v in report.VARIANTS if v.key in ("baseline", "window", "no-disturbance")]
    short = functools.partial(
        report.build, work / "short.toml", fig3_scenarios=fig3, variants=variants
    )
    monkeypatch.setattr(report, "build", short)
    result = invoke("report", "-o", "docs/reproduction.md")
    assert result.exit_code == 0, result.output
    text = (work / "docs" / "reproduction.md").read_text()
    assert text.startswith("# Reproduction report")
    abca = tb.simulate("short.toml", "abca").metrics.iloc[0]
    assert f"| ABCA | Max | 1.688e-04 | {abca['max']:.3e} |" in text


def test_help_for_every_command():
    for command in ("scenarios", "simulate", "bench", "report"):
        result = runner.invoke(app, [command, "--help"])
        assert result.exit_code == 0 and "Usage" in result.output


def test_a_diverged_run_is_flagged_null_in_json_and_inf_in_csv(work):
    # Start 0.1 m from the cylinder's end and open the valve wide: the piston leaves.
    (work / "edge.toml").write_text("duration = 0.5\n[initial]\nposition = 9.9\n")
    write_gains_file(work / "wide.toml", "openloop", {"offset": 1000.0})
    args = ("bench", "-s", "edge.toml", "-c", "openloop", "-g", "wide.toml", "-o", "out")
    result = invoke(*args, "-f", "json")
    assert result.exit_code == 0, result.output
    paper_row, wide = json.loads(result.stdout)
    assert paper_row["diverged"] is False and wide["diverged"] is True
    assert all(wide[key] is None for key in tb.METRICS)
    table = pd.read_csv(work / "out" / "table.csv")
    assert table["diverged"].tolist() == [False, True]
    assert table.loc[1, "max_abs"] == float("inf")
    result = invoke(*args)
    assert "edge: openloop (paper) wins" in result.stdout
    assert "diverged: openloop (gains: wide.toml)" in result.stdout
    assert (work / "out" / "error-edge.png").stat().st_size > 0


def test_a_diverged_simulate_says_when_and_why(work):
    """Issue 11 item 9: the table, the JSON and the plot's title name the time and the bound."""
    (work / "edge.toml").write_text("duration = 0.5\n[initial]\nposition = 9.9\n")
    write_gains_file(work / "wide.toml", "openloop", {"offset": 1000.0})
    args = ("simulate", "openloop", "-s", "edge.toml", "-g", "wide.toml", "-o", "out")
    row = json.loads(invoke(*args, "-f", "json").stdout)
    expected = tb.simulate("edge.toml", "openloop", {"offset": 1000.0}).metrics.iloc[0]
    assert row["diverged"] is True and row["diverged_reason"] == expected["diverged_reason"]
    assert row["diverged_reason"] in tb.sim.batch.DIVERGENCE_REASONS[1:]  # a bound, not "-"
    assert row["diverged_t"] == expected["diverged_t"] > 0.0
    trace = pd.read_csv(row["trace_csv"])
    assert trace.t.max() < row["diverged_t"]  # the trace runs up to the divergence
    table = invoke(*args).stdout
    assert row["diverged_reason"] in table and f"{row['diverged_t']:.3e}" in table
