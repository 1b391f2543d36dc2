"""What the commands write: traces sized before they are simulated, file names that are not
UTF-8, output folders replaced whole (nothing half-written after a kill), and lines that
survive a CI log."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import invoke, listing, one_error_line, run_module, short_toml

import tunebench as tb
from tunebench.controllers.gains import write_gains_file
from tunebench.reports import bench, preflight
from tunebench.reports import simulate as simulating

# --- trace sizes ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "command",
    [
        ("simulate", "pid", "-s", "huge.toml", "-o", "out"),
        ("bench", "-s", "huge.toml", "-o", "out"),
    ],
    ids=lambda c: c[0],
)
def test_a_huge_trace_is_refused_up_front_with_its_size(work, command, monkeypatch):
    def never(*args, **kwargs):
        raise AssertionError("simulated a trace of 48 GB")

    monkeypatch.setattr(bench, "simulate_batch", never)
    monkeypatch.setattr(simulating, "simulate_batch", never)
    (work / "huge.toml").write_text("duration = 1.0e6\n")  # 5e9 steps, 5e8 trace rows
    before = listing(work)
    result = invoke(*command)
    assert result.exit_code == 2, result.output
    line = one_error_line(result.stderr)
    assert "the trace would take about" in line and "MB of memory" in line
    assert f"500,000,000 rows x {len(tb.TRACE_COLUMNS)} values" in line
    assert "above --max-trace-mb 1000" in line
    assert listing(work) == before


def test_the_trace_limit_is_settable_and_a_big_trace_is_announced(work, monkeypatch):
    # 0.5 s at every step: 2,500 rows of C values, 20 bytes each in the CSV, 2 x 8 in memory.
    columns = len(tb.TRACE_COLUMNS)
    size = preflight.trace_size([tb.load_scenario("short.toml")], 1, 1, csv=True, copies=2)
    assert size.rows == 2500
    assert size.csv_mb == pytest.approx(2500 * columns * 20 / 1e6)
    assert size.memory_mb == pytest.approx(2500 * columns * 16 / 1e6)
    (work / "two.toml").write_text(short_toml("two", duration=2.0))  # > 2 MB of CSV
    result = invoke("simulate", "pid", "-s", "two.toml", "--every", "1", "--max-trace-mb", "1")
    assert result.exit_code == 2
    assert "MB of CSV" in one_error_line(result.stderr)

    monkeypatch.setattr(preflight, "WARN_TRACE_MB", 0.1)
    result = invoke("simulate", "pid", "-s", "short.toml", "--every", "1", "-o", "out")
    assert result.exit_code == 0, result.output
    (line,) = result.stderr.splitlines()
    csv, memory = f"{size.csv_mb:.2g}", f"{size.memory_mb:.2g}"
    assert line == (
        f"warning: the trace will take about {csv} MB of CSV and {memory} MB of memory"
        f" (2,500 rows x {columns} values)"
    )
    assert len(listing(work / "out")) == 2


# --- file names that are not UTF-8 ---------------------------------------------------------


@pytest.fixture
def latin1(work):
    """A folder and a gains file whose names hold the byte 0xff (not UTF-8)."""
    folder = os.fsencode(work) + b"/x-\xff"
    os.mkdir(folder)
    gains = folder + b"/g-\xff.toml"
    write_gains_file(os.fsdecode(gains), "pid", {"kp": 30.0})
    return folder, gains


def test_simulate_with_a_non_utf8_gains_file_writes_the_trace_and_the_plot(work, latin1):
    folder, gains = latin1
    result = run_module(
        "simulate",
        "pid",
        "-s",
        "short.toml",
        "--gains",
        gains,
        "-o",
        folder + b"/out",
        "-f",
        "json",
        cwd=work,
    )
    assert result.returncode == 0, result.stderr.decode(errors="replace")
    row = json.loads(result.stdout.decode("utf-8"))  # strict UTF-8
    assert row["gains"] == "g-\\xff"
    written = os.listdir(folder + b"/out")
    assert sorted(Path(os.fsdecode(n)).suffix for n in written) == [".csv", ".png"]
    png = Path(os.fsdecode(folder)) / "out" / Path(os.fsdecode(written[0])).with_suffix(".png").name
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "\\xff" in row["plot"]


def test_bench_with_a_non_utf8_gains_file_writes_every_file_as_utf8(work, latin1):
    _, gains = latin1
    result = run_module(
        "bench", "-s", "short.toml", "-c", "pid", "--gains", gains, "-o", "out", cwd=work
    )
    assert result.returncode == 0, result.stderr.decode(errors="replace")
    winner = result.stdout.decode("utf-8")
    assert "pid (gains: " in winner and "x-\\xff/g-\\xff.toml)" in winner
    out = work / "out"
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["gain_sets"][1]["source"].endswith("/x-\\xff/g-\\xff.toml")
    table_md = (out / "table.md").read_text(encoding="utf-8")
    assert "| pid | gains: " in table_md and "/x-\\xff/g-\\xff.toml |" in table_md
    assert set(summary["files"]) == set(listing(out))


def test_a_non_utf8_path_in_an_error_is_printable(work, latin1):
    folder, _ = latin1
    result = run_module("simulate", "pid", "-s", folder + b"/nope.toml", cwd=work)
    assert result.returncode == 2
    (line,) = result.stderr.decode("utf-8").splitlines()
    assert line == f"error: {work}/x-\\xff/nope.toml: no such scenario file"


# --- output written whole or not at all -----------------------------------------------------

KILL_AFTER_TWO_FIGURES = """
import os, signal, sys
from tunebench import cli
from tunebench.reports import plots

drawn = 0
real = plots.png_bytes

def png_bytes(fig):
    global drawn
    drawn += 1
    if drawn == 3:  # two figures of the new run are written: die as kill -9 would
        os.kill(os.getpid(), signal.SIGKILL)
    return real(fig)

plots.png_bytes = png_bytes
cli.app(sys.argv[1:], prog_name="tunebench")
"""


def complete_run(out: Path) -> dict:
    """The summary of the one run ``out`` holds; fails unless its files are exactly that run's
    (besides ``extra`` files the bench does not own)."""
    summary = json.loads((out / "summary.json").read_text())
    owned = [n for n in listing(out) if not n.startswith("note")]
    assert sorted(summary["files"]) == owned
    return summary


def test_a_killed_bench_leaves_the_previous_complete_run(work):
    for name in ("one", "two", "three"):
        (work / f"{name}.toml").write_text(short_toml(name, duration=0.5))
    assert (
        invoke("bench", "-s", "one.toml", "-s", "two.toml", "-o", "out", "-f", "json").exit_code
        == 0
    )
    (work / "out" / "note.txt").write_text("mine")
    before = complete_run(work / "out")
    script = work / "killer.py"
    script.write_text(KILL_AFTER_TWO_FIGURES)
    args = ["bench", "-s", "three.toml", "-o", "out", "-f", "json"]
    killed = subprocess.run(
        [sys.executable, str(script), *args], cwd=work, check=False, capture_output=True
    )
    assert killed.returncode == -signal.SIGKILL, killed.stderr.decode()

    assert complete_run(work / "out") == before  # the previous run, whole
    assert (work / "out" / "note.txt").read_text() == "mine"
    assert any(p.name.startswith(".out.tunebench-") for p in work.iterdir())  # the dead run's

    assert invoke("bench", "-s", "three.toml", "-o", "out", "-f", "json").exit_code == 0
    after = complete_run(work / "out")
    assert [s["name"] for s in after["scenarios"]] == ["three"]
    assert "error-one.png" not in listing(work / "out")  # stale figures are gone
    assert (work / "out" / "note.txt").read_text() == "mine"  # what is not the bench's stays
    assert not [p.name for p in work.iterdir() if p.name.startswith(".out.")]  # cleaned up


def test_the_swap_without_an_atomic_exchange_gives_the_same_folder(work, monkeypatch):
    from tunebench import outdir

    monkeypatch.setattr(outdir, "_exchange", lambda a, b: False)  # not Linux, or no renameat2
    for name in ("one", "two"):
        (work / f"{name}.toml").write_text(short_toml(name, duration=0.5))
        assert invoke("bench", "-s", f"{name}.toml", "-c", "pid", "-o", "out").exit_code == 0
    summary = complete_run(work / "out")
    assert [s["name"] for s in summary["scenarios"]] == ["two"]
    assert not [p.name for p in work.iterdir() if p.name.startswith(".out.")]


def test_bench_refuses_a_folder_holding_folders(work):
    (work / "results" / "gains").mkdir(parents=True)
    result = invoke("bench", "-s", "short.toml", "-o", "results")
    assert result.exit_code == 2
    assert "it holds folders (gains)" in one_error_line(result.stderr)
    for out in (".", ".."):
        result = invoke("bench", "-s", "short.toml", "-o", out)
        assert result.exit_code == 2
        assert "it holds the working directory" in one_error_line(result.stderr)


def test_two_scenario_names_with_one_file_stem_write_two_figures(work):
    (work / "slash.toml").write_text(short_toml("a/b", duration=0.5))
    (work / "under.toml").write_text(short_toml("a_b", duration=0.5))
    result = invoke("bench", "-s", "slash.toml", "-s", "under.toml", "-c", "pid", "-o", "out")
    assert result.exit_code == 0, result.output
    summary = complete_run(work / "out")
    errors = [f for f in summary["files"] if f.startswith("error-")]
    assert len(errors) == len(set(errors)) == 2
    assert "error-a_b.png" in errors  # a safe name keeps its stem


def test_simulate_writes_the_trace_and_plot_together_or_not_at_all(work, monkeypatch):
    from tunebench.reports import plots

    def broken(*args, **kwargs):
        raise RuntimeError("cannot draw")

    monkeypatch.setattr(plots, "trace_figure", broken)
    (work / "out").mkdir()
    result = invoke("simulate", "pid", "-s", "short.toml", "-o", "out")
    assert result.exit_code == 2
    assert "cannot draw" in one_error_line(result.stderr)
    assert listing(work / "out") == []  # no CSV without its PNG


# --- output for CI logs ---------------------------------------------------------------------


def test_fail_and_winner_lines_do_not_wrap_when_stdout_is_not_a_terminal(work):
    long = "pid-with-a-long-descriptive-name-so-that-every-line-about-it-is-wider-than-a-terminal"
    write_gains_file(work / f"{long}.toml", "pid", {"kp": 30.0})
    result = invoke("check", f"{long}.toml", "-s", "short.toml")
    assert result.exit_code == 1
    fails = [line for line in result.stdout.splitlines() if line.startswith("FAIL ")]
    assert len(fails) == 3 and all(line.endswith(tuple("0123456789")) for line in fails), fails
    assert all(len(line) > 120 for line in fails)

    write_gains_file(work / f"{long}-2.toml", "pid", {"kp": 40.0})
    result = invoke("bench", "-s", "short.toml", "-g", f"{long}.toml", "-g", f"{long}-2.toml")
    assert result.exit_code == 0
    (winner,) = [line for line in result.stdout.splitlines() if line.startswith("short: ")]
    ends = (f"below pid (gains: {long}-2.toml)", f"below pid (gains: {long}.toml)")
    assert winner.endswith(ends)
    assert len(winner) > 160
