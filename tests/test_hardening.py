"""Issue 11, hardening: every failure one ``error:`` line with exit 2, nothing half-written,
file names that are not UTF-8, output that survives a CI log.

One test (or a few) per item; each fails on the code before the fix.
"""

from __future__ import annotations

import ast
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

import tunebench as tb
from tunebench import cli
from tunebench.controllers.gains import write_gains_file
from tunebench.model.scenario import ScenarioError
from tunebench.reports import bench
from tunebench.tuning.loop import TuneInterrupted

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()

SHORT = """
name = "{name}"
duration = {duration}
[[disturbance]]
kind = "sine"
amplitude = 20.0
frequency = 2.0
"""


def invoke(*args, **kwargs):
    return runner.invoke(cli.app, [str(a) for a in args], **kwargs)


def one_error_line(result_stderr: str) -> str:
    """The single line of stderr, which must start with 'error: '."""
    lines = result_stderr.splitlines()
    assert len(lines) == 1, result_stderr
    assert lines[0].startswith("error: "), result_stderr
    assert "Traceback" not in result_stderr
    return lines[0]


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture
def work(tmp_path, monkeypatch):
    """A clean working directory with a 0.5 s scenario ``short.toml``."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "short.toml").write_text(SHORT.format(name="short", duration=0.5))
    return tmp_path


def run_module(
    *args: str | bytes, cwd: Path, env: dict | None = None
) -> subprocess.CompletedProcess:
    """``python -m tunebench ARGS`` in a subprocess (bytes args: file names that are not UTF-8)."""
    return subprocess.run(
        [sys.executable, "-m", "tunebench", *args],
        cwd=cwd,
        capture_output=True,
        env={**os.environ, **(env or {})},
        check=False,
    )


# --- 1. a piston outside the cylinder; any unexpected exception -----------------------------


@pytest.mark.parametrize(
    ("initial", "key"),
    [
        ("position = 10.0", "initial.position"),  # volume_2 / piston_area = 10 m: chamber 2 empty
        ("position = -10.5", "initial.position"),
        ("pressure_1 = -1.0", "initial.pressure_1"),  # below p_r = 0
        ("pressure_2 = 6.5e6", "initial.pressure_2"),  # above p_s = 6 MPa
    ],
)
def test_an_initial_state_outside_the_cylinder_is_refused_at_load(tmp_path, initial, key):
    path = tmp_path / "i.toml"
    path.write_text(f"[initial]\n{initial}\n")
    with pytest.raises(ScenarioError) as err:
        tb.load_scenario(path)
    assert str(err.value).startswith(f"{path}: key '{key}' must be")
    assert "\n" not in str(err.value)


def test_the_cylinder_is_the_true_plants(tmp_path):
    path = tmp_path / "i.toml"
    path.write_text("[plant]\nvolume_2 = 4.0e-3\n[initial]\nposition = 15.0\n")  # x_hi = 20 m
    assert tb.load_scenario(path).initial[0] == 15.0


@pytest.mark.parametrize(
    "command",
    [
        ("simulate", "pid", "-s", "i.toml", "-o", "out"),
        ("bench", "-s", "i.toml", "-o", "out"),
        ("check", "g.toml", "-s", "i.toml"),
        ("tune", "pid", "-s", "i.toml", "--storage", "journal:j.log", "--out", "g2.toml"),
    ],
    ids=lambda c: c[0],
)
def test_a_piston_outside_the_cylinder_is_one_line_exit_2_in_every_command(work, command):
    (work / "i.toml").write_text("[initial]\nposition = 10.0\n")
    write_gains_file(work / "g.toml", "pid", {"kp": 30.0})
    before = listing(work)
    result = invoke(*command)
    assert result.exit_code == 2, result.output  # check: 2, not 1 ("gains worse")
    line = one_error_line(result.stderr)
    assert "i.toml: key 'initial.position' must be inside the cylinder" in line
    assert listing(work) == before


def test_an_unexpected_exception_is_one_line_exit_2_and_the_traceback_is_opt_in(work, monkeypatch):
    def broken(*args, **kwargs):
        raise ZeroDivisionError("float division by zero")

    monkeypatch.setattr(bench, "simulate_one", broken)
    result = invoke("simulate", "pid")
    assert result.exit_code == 2
    line = one_error_line(result.stderr)
    assert "internal error: ZeroDivisionError: float division by zero" in line
    assert "--debug" in line

    for args, env in (
        (("--debug", "simulate", "pid"), {}),
        (("simulate", "pid"), {"TUNEBENCH_DEBUG": "1"}),
    ):
        result = invoke(*args, env=env)
        assert result.exit_code == 2
        assert "Traceback (most recent call last)" in result.stderr
        assert result.stderr.splitlines()[-1].startswith("error: internal error: ZeroDivisionError")


def test_check_exits_2_not_1_when_it_crashes(work, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("kernel failure")

    from tunebench.tuning import check as gate  # the check command imports it when it runs

    monkeypatch.setattr(gate, "check_gains", broken)
    result = invoke("check", "g.toml")
    assert result.exit_code == 2
    assert "internal error: RuntimeError: kernel failure" in one_error_line(result.stderr)


def test_an_interrupted_tune_still_exits_130(work, monkeypatch):
    def interrupted(*args, **kwargs):
        raise TuneInterrupted("12 trials are stored in journal:j.log")

    monkeypatch.setattr(cli, "run_tuning", interrupted)
    result = invoke("tune", "pid")
    assert result.exit_code == 130
    assert result.stderr.splitlines() == ["interrupted: 12 trials are stored in journal:j.log"]


# --- 2. sizes --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (("simulate", "pid", "--every", "99999999999999999999999"), "'--every'"),
        (("simulate", "pid", "--max-trace-mb", "0"), "'--max-trace-mb'"),
        (("tune", "pid", "--trials", "99999999999999999999999"), "'--trials'"),
        (("tune", "pid", "--batch", "99999999999999999999999"), "'--batch'"),
        (("tune", "pid", "--seed", str(2**32)), "'--seed'"),
        (("bench", "--max-trace-mb", "1e30"), "'--max-trace-mb'"),
        (("check", "g.toml", "--samples", "99999999999999999999999"), "'--samples'"),
        (("check", "g.toml", "--sample-seed", str(2**63)), "'--sample-seed'"),
    ],
    ids=lambda a: " ".join(a) if isinstance(a, tuple) else a,
)
def test_an_integer_option_out_of_range_is_one_line_exit_2(work, args, option, monkeypatch):
    def never(*args, **kwargs):  # the command line is refused before anything runs
        raise AssertionError("ran with an out-of-range option")

    from tunebench.tuning import check as gate

    monkeypatch.setattr(cli, "run_tuning", never)
    monkeypatch.setattr(gate, "check_gains", never)
    monkeypatch.setattr(bench, "simulate_batch", never)
    before = listing(work)
    result = invoke(*args)
    assert result.exit_code == 2, result.output
    assert option in one_error_line(result.stderr)
    assert listing(work) == before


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
    size = bench.trace_size([tb.load_scenario("short.toml")], 1, 1, csv=True, copies=2)
    assert size.rows == 2500
    assert size.csv_mb == pytest.approx(2500 * columns * 20 / 1e6)
    assert size.memory_mb == pytest.approx(2500 * columns * 16 / 1e6)
    (work / "two.toml").write_text(SHORT.format(name="two", duration=2.0))  # > 2 MB of CSV
    result = invoke("simulate", "pid", "-s", "two.toml", "--every", "1", "--max-trace-mb", "1")
    assert result.exit_code == 2
    assert "MB of CSV" in one_error_line(result.stderr)

    monkeypatch.setattr(bench, "WARN_TRACE_MB", 0.1)
    result = invoke("simulate", "pid", "-s", "short.toml", "--every", "1", "-o", "out")
    assert result.exit_code == 0, result.output
    (line,) = result.stderr.splitlines()
    csv, memory = f"{size.csv_mb:.2g}", f"{size.memory_mb:.2g}"
    assert line == (
        f"warning: the trace will take about {csv} MB of CSV and {memory} MB of memory"
        f" (2,500 rows x {columns} values)"
    )
    assert len(listing(work / "out")) == 2


# --- 4. file names that are not UTF-8 --------------------------------------------------------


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
    assert "pid (g-\\xff)" in result.stdout.decode("utf-8")
    out = work / "out"
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["gain_sets"][1]["source"].endswith("/x-\\xff/g-\\xff.toml")
    assert "| pid | g-\\xff |" in (out / "table.md").read_text(encoding="utf-8")
    assert set(summary["files"]) == set(listing(out))


def test_a_non_utf8_path_in_an_error_is_printable(work, latin1):
    folder, _ = latin1
    result = run_module("simulate", "pid", "-s", folder + b"/nope.toml", cwd=work)
    assert result.returncode == 2
    (line,) = result.stderr.decode("utf-8").splitlines()
    assert line == f"error: {work}/x-\\xff/nope.toml: no such scenario file"


# --- 5. half-written output ------------------------------------------------------------------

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
        (work / f"{name}.toml").write_text(SHORT.format(name=name, duration=0.5))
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
    (work / "slash.toml").write_text(SHORT.format(name="a/b", duration=0.5))
    (work / "under.toml").write_text(SHORT.format(name="a_b", duration=0.5))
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


# --- 7. ./scenarios/ of the working directory ------------------------------------------------


def test_a_local_scenario_that_shadows_a_shipped_one_is_announced(work):
    (work / "scenarios").mkdir()
    (work / "scenarios" / "paper-table2.toml").write_text("duration = 0.5\n")
    write_gains_file(work / "g.toml", "pid", {"kp": 30.0})
    result = invoke("check", "g.toml", "-s", "paper-table2")
    assert result.exit_code == 1  # PID at kp = 30 does not beat ABCA: the gate runs
    (line,) = [line for line in result.stderr.splitlines() if line.startswith("warning:")]
    shipped = tb.model.scenario.shipped_scenario_dirs()[0] / "paper-table2.toml"
    assert line == (
        f"warning: scenario 'paper-table2' is read from {work}/scenarios/paper-table2.toml,"
        f" which shadows the shipped {shipped}"
    )
    # the same text as the shipped file hides nothing: no warning
    (work / "scenarios" / "paper-table2.toml").write_bytes(shipped.read_bytes())
    assert not tb.model.scenario.shadowed_scenarios()


# --- 8. output for CI logs -------------------------------------------------------------------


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
    assert winner.endswith(f"below pid ({long}-2)") or winner.endswith(f"below pid ({long})")
    assert len(winner) > 160


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("tune", "pid", "--trials", "abc"), "Invalid value for '--trials'"),
        (("bench", "--nope"), "No such option: --nope"),
        (("nosuch",), "No such command 'nosuch'"),
        (("simulate",), "Missing argument"),
    ],
    ids=lambda a: " ".join(a) if isinstance(a, tuple) else a,
)
def test_a_mistyped_command_line_is_one_line_exit_2(work, args, message):
    result = invoke(*args)
    assert result.exit_code == 2
    assert message in one_error_line(result.stderr)
    assert result.stdout == ""


def test_python_m_tunebench_gives_the_same_one_line_errors(work):
    result = run_module("tune", "pid", "--trials", "abc", cwd=work)
    assert result.returncode == 2
    (line,) = result.stderr.decode().splitlines()
    assert line.startswith("error: Invalid value for '--trials'")
    assert run_module("--version", cwd=work).stdout.decode() == f"tunebench {tb.__version__}\n"


# --- imports flow one way ----------------------------------------------------------------------


def test_plots_does_not_import_bench():
    tree = ast.parse((ROOT / "tunebench" / "reports" / "plots.py").read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            imported.add(node.module or "")
            imported.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            imported.update(a.name for a in node.names)
    assert "tunebench.reports.bench" not in imported


def test_the_swap_without_an_atomic_exchange_gives_the_same_folder(work, monkeypatch):
    from tunebench import outdir

    monkeypatch.setattr(outdir, "_exchange", lambda a, b: False)  # not Linux, or no renameat2
    for name in ("one", "two"):
        (work / f"{name}.toml").write_text(SHORT.format(name=name, duration=0.5))
        assert invoke("bench", "-s", f"{name}.toml", "-c", "pid", "-o", "out").exit_code == 0
    summary = complete_run(work / "out")
    assert [s["name"] for s in summary["scenarios"]] == ["two"]
    assert not [p.name for p in work.iterdir() if p.name.startswith(".out.")]
