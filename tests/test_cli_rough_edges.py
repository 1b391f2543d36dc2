"""Issue 25's "defects found", each through the command line: one ``error:`` line naming the
option, file or key, exit 2, and nothing written (numbers: the issue's list)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import invoke, listing, one_error_line

from tunebench.tuning import fronts as F


def _front(path: Path, controller: str = "pid") -> Path:
    efforts = np.logspace(1, 3, 5)
    values = np.column_stack([1e-3 / efforts, efforts])
    gains = [{"kp": 1.0, "ki": 2.0, "kd": 3.0}] * len(values)
    F.write_front(path, F.front_table(controller, ("rms", "u_tv"), range(5), values, gains))
    return path


# --- 2: a path under a file names that file, not "[Errno 17] File exists" -----------------------


@pytest.mark.parametrize(
    ("command", "option"),
    [
        (("front", "a.csv", "--png", "afile/f.png"), "--png afile/f.png"),
        (("studies", "--storage", "journal:j.log", "show", "x", "--csv", "afile/x.csv"), "--csv"),
        (
            (
                "tune",
                "pid",
                "-s",
                "short.toml",
                "--storage",
                "journal:j.log",
                "--objective",
                "rms",
                "--objective",
                "u_tv",
                "--pareto",
                "afile/p.csv",
            ),
            "--pareto afile/p.csv",
        ),
        (("tune", "pid", "-s", "short.toml", "--out", "afile/g.toml"), "--out afile/g.toml"),
        (("simulate", "pid", "-s", "short.toml", "-o", "afile/out"), "afile/out"),
        (("bench", "-s", "short.toml", "-o", "afile/out"), "afile/out"),
    ],
    ids=lambda c: c[0] if isinstance(c, tuple) else None,
)
def test_2_a_path_under_a_file_says_the_file_is_not_a_folder(work, command, option):
    _front(work / "a.csv")
    (work / "afile").write_text("a file\n")
    before = listing(work)
    result = invoke(*command)
    assert result.exit_code == 2, result.output
    line = one_error_line(result.stderr)
    assert option in line and "afile is a file, not a folder" in line, line
    assert "Errno" not in line
    assert listing(work) == before  # no journal, no folder, no figure


# --- 1, 3: --pareto and --out are checked before the first trial --------------------------------


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux's")
@pytest.mark.parametrize("option", ["--out", "--pareto"])
def test_1_3_an_unwritable_out_or_pareto_is_refused_before_tuning(work, option):
    args = ["--objective", "rms", "--objective", "u_tv"] if option == "--pareto" else []
    result = invoke(
        "tune", "pid", "-s", "short.toml", "--storage", "journal:j.log", *args,
        option, "/proc/x.toml" if option == "--out" else "/proc/p.csv",
    )  # fmt: skip
    assert result.exit_code == 2, result.output
    line = one_error_line(result.stderr)
    assert f"{option} /proc/" in line and "cannot write in /proc" in line, line
    assert not (work / "j.log").exists()  # no study made, no trial run


# --- 4, 5: front -------------------------------------------------------------------------------


def test_4_the_same_front_file_twice_is_a_user_error(work):
    _front(work / "a.csv")
    result = invoke("front", "a.csv", "a.csv")
    assert result.exit_code == 2
    line = one_error_line(result.stderr)
    assert line == "error: front file a.csv is given twice; one a front"


def test_5_identical_fronts_reach_the_same_error_not_1x_lower(work):
    _front(work / "a-pareto.csv")
    _front(work / "b-pareto.csv")
    result = invoke("front", "a-pareto.csv", "b-pareto.csv")
    assert result.exit_code == 0, result.output
    assert "a-pareto and b-pareto reach the same rms" in result.stdout
    assert "1× lower" not in result.stdout


# --- 10: a refused simulate or bench makes no --out folder --------------------------------------


@pytest.mark.parametrize(
    ("command", "message"),
    [
        (("simulate", "pid", "-s", "short.toml", "--samples", "-1"), "--samples"),
        (("bench", "-s", "short.toml", "--samples", "-1"), "--samples"),
        (("bench", "-s", "short.toml", "--lost-fraction", "-1"), "--lost-fraction"),
    ],
    ids=["simulate-samples", "bench-samples", "bench-lost-fraction"],
)
def test_10_a_refused_run_creates_no_out_folder(work, command, message):
    result = invoke(*command, "-o", "out")
    assert result.exit_code == 2, result.output
    assert message in one_error_line(result.stderr)
    assert not (work / "out").exists()


# --- 11, 16: storage -----------------------------------------------------------------------------


def test_11_a_journal_in_a_missing_folder_is_refused_not_created(work):
    result = invoke("tune", "pid", "-s", "short.toml", "--storage", "journal:nodir/sub/j.log")
    assert result.exit_code == 2
    line = one_error_line(result.stderr)
    assert line == (
        "error: --storage 'journal:nodir/sub/j.log': no folder 'nodir/sub' (create it first)"
    )
    assert not (work / "nodir").exists()


def test_16_a_postgresql_storage_without_its_driver_names_the_extra(work, monkeypatch):
    for module in ("psycopg", "psycopg2"):  # the base install: neither driver
        monkeypatch.setitem(sys.modules, module, None)
    result = invoke("studies", "--storage", "postgresql+psycopg://u@localhost/db")
    assert result.exit_code == 2
    line = one_error_line(result.stderr)
    assert "cannot open storage 'postgresql+psycopg://u@localhost/db'" in line
    assert line.endswith("install the PostgreSQL driver: pip install 'tunebench[postgres]'")


# --- 6: help text ---------------------------------------------------------------------------------


def _help(*command: str) -> str:
    result = invoke(*command, "--help", env={"COLUMNS": "80"})
    assert result.exit_code == 0, result.output
    return " ".join(result.stdout.replace("│", " ").split())  # the words, unwrapped


def test_6_bracketed_words_survive_rich_markup_in_the_help():
    assert "median [p95] over the samples" in _help("bench")
    assert "each scenario's [uncertainty] (0: nominal only;" in _help("simulate")
    assert "time [s], u [V], x [m], optionally p1, p2 [Pa]" in _help("identify")
    assert "[uncertainty.plant]" in _help("identify")
    assert "the scenario's [uncertainty.plant] keys" in _help("margins")


def test_6_objective_help_no_longer_asks_for_a_journal():
    words = _help("tune")
    assert "a Pareto front; replaces --metric." in words
    assert "Needs a journal" not in words


def test_6_every_command_summary_in_the_main_help_is_a_whole_sentence():
    from typer.main import get_command

    from tunebench import cli

    commands = get_command(cli.app).commands
    for name, command in commands.items():
        first = (command.help or "").strip().split("\n\n")[0]
        assert "\n" not in first and first.endswith("."), (name, first)
    words = _help()
    assert "The CI gate: exit 0 only if every gains file beats every baseline on every" in words
    assert "scenario. margins" in words  # check's summary ends before the next command


# --- 8, 14: scenarios that cannot be measured or are physically impossible ------------------------


@pytest.mark.parametrize(
    ("toml", "message"),
    [
        (
            "duration = 1.0\ndt = 1.0\n",
            "bad.toml: key 'duration' = 1.0 s is 1 step(s) of dt = 1.0 s, too short to measure"
            " (at least 10 steps)",
        ),
        (
            "duration = 0.5\n[reference]\namplitude = 1e9\n",
            "bad.toml: key 'reference.amplitude': the reference spans -1e+09 .. 1e+09 m, beyond"
            " the cylinder's stroke -10 .. 10 m (-volume_1/A1 .. volume_2/A2)",
        ),
        ('name = ""\nduration = 0.5\n', "bad.toml: key 'name' must not be empty"),
        (
            "duration = 0.5\n[reference]\nomega = -2.0\n",
            "bad.toml: key 'reference.omega' must be > 0 rad/s, got -2.0",
        ),
        ("duration = 0.5\n[reference]\nomega = 0.0\n", "key 'reference.omega' must be > 0"),
    ],
    ids=["one-step", "amplitude-beyond-stroke", "empty-name", "negative-omega", "zero-omega"],
)
@pytest.mark.parametrize("command", ["simulate", "tune"])
def test_8_14_an_unmeasurable_or_impossible_scenario_is_refused(work, toml, message, command):
    (work / "bad.toml").write_text(toml)
    before = listing(work)
    args = ("simulate", "pid", "-s", "bad.toml", "-o", "out")
    if command == "tune":
        args = ("tune", "pid", "-s", "bad.toml", "--storage", "journal:j.log", "--out", "g.toml")
    result = invoke(*args)
    assert result.exit_code == 2, result.output
    assert message in one_error_line(result.stderr)
    assert listing(work) == before


# --- 12, 13: what a run says while it runs and when it is stopped ---------------------------------


def test_12_a_kernel_not_compiled_yet_compiles_apart_shown_and_booked_apart(work, monkeypatch):
    """The compile phase says what it compiles and for about how long, runs in a child process
    (here it finds the test session's cache: a few seconds), marks what it compiled, and
    tune books it apart from simulation. Fast mode: it waits for its lane kernel (an exact
    batch runs on the scalar kernel meanwhile: tests/test_compile_phase.py)."""
    from tunebench.sim import warmup

    asked: list[list] = []
    real_missing = warmup.missing

    def pretend(kernels):  # the first batch's kernels count as not compiled, once
        kernels = list(kernels)
        asked.append(kernels)
        return kernels if len(asked) == 1 else real_missing(kernels)

    monkeypatch.setattr(warmup, "missing", pretend)
    result = invoke("tune", "pid", "-s", "short.toml", "--trials", "8", "--batch", "8",
                    "--mode", "fast", "--storage", f"journal:{work / 'j.log'}", "--out",
                    "pid.toml")  # fmt: skip
    assert result.exit_code == 0, result.output
    err = result.stderr
    assert "compiling the simulator (first run: pid fast; about 75 s on 2 cores" in err, err
    assert re.search(r"^compiled in \d+ s$", err, re.M), err
    summary = re.search(r"compiling the simulator ([\d.]+) s, simulation ([\d.]+) s", result.stdout)
    assert summary, result.stdout
    assert warmup.Kernel("fast", "pid").marker.is_file()
    assert asked[0] == [warmup.Kernel("fast", "pid")]


def test_12_ctrl_c_while_compiling_answers_within_two_seconds(work, monkeypatch):
    import signal
    import threading
    import time

    from tunebench.sim import warmup

    monkeypatch.setattr(warmup, "missing", lambda kernels: list(kernels))
    child = [sys.executable, "-c", "import time; time.sleep(60)"]  # a compile that never ends
    monkeypatch.setattr(warmup, "_command", lambda kernels: child)
    started: list = []
    real_popen = warmup.subprocess.Popen

    def popen(*args, **kwargs):
        started.append(real_popen(*args, **kwargs))
        threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGINT)).start()
        return started[-1]

    monkeypatch.setattr(warmup.subprocess, "Popen", popen)
    t0 = time.perf_counter()
    result = invoke("bench", "-s", "short.toml", "-c", "pid", "--no-plots", "--no-tuned", "-o",
                    "out")  # fmt: skip
    answered = time.perf_counter() - t0 - 1.0
    assert result.exit_code == 130, result.output
    assert "interrupted (Ctrl-C)" in result.stderr
    assert answered < 2.0, answered
    assert started and started[0].poll() is not None  # the child is gone too


def test_13_a_second_ctrl_c_while_tune_stops_still_says_how_to_resume(work, monkeypatch):
    from tunebench.tuning import loop

    def first(*args):
        raise KeyboardInterrupt  # Ctrl-C during the trials

    def second(*args):
        raise KeyboardInterrupt  # and again while the best so far is written

    monkeypatch.setattr(loop, "_loop", first)
    monkeypatch.setattr(loop, "_result", second)
    result = invoke("tune", "pid", "-s", "short.toml", "--storage", "journal:j.log")
    assert result.exit_code == 130
    said = [line for line in result.stderr.splitlines() if not line.startswith("trials ")]
    assert said == [
        "interrupted: study 'pid-rms-mean-short' keeps its finished trials; run the same command"
        " to resume (a second Ctrl-C: the best so far may not be written)"
    ]


# --- 7: no numba cache binaries in the repository -------------------------------------------------

REPO = Path(__file__).resolve().parents[1]


def _git(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=False)


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_7_no_numba_cache_binary_is_committed_and_the_folder_is_ignored():
    if _git("rev-parse", "--git-dir").returncode != 0:
        pytest.skip("not a git checkout")
    tracked = _git("ls-files").stdout.splitlines()
    assert [p for p in tracked if p.endswith((".nbi", ".nbc")) or ".nbcache" in p] == []
    assert _git("check-ignore", "-q", ".nbcache/kernel.nbi").returncode == 0


# --- 9: a batch that diverges early stops there, whatever its nominal length ----------------------


def test_9_a_diverging_scenario_costs_its_divergence_not_its_length(work, monkeypatch):
    from tunebench.sim import blocks, driver, scalar

    chunks: list[int] = []

    def counting(runners, n_steps, chunk, abort=None):
        for runner in runners:
            advance = runner.advance

            def counted(n0, n1, advance=advance):
                chunks.append(n0)
                advance(n0, n1)

            runner.advance = counted
        driver.drive(runners, n_steps, chunk, abort)

    monkeypatch.setattr(blocks, "drive", counting)
    monkeypatch.setattr(scalar, "drive", counting)
    # dt = 1 s: every loop diverges within seconds; 1e8 steps are 150 chunks of the batch of 3
    (work / "div.toml").write_text('name = "div"\nduration = 1e8\ndt = 1.0\n')
    result = invoke("bench", "-s", "div.toml", "--no-plots", "--no-tuned", "-o", "out")
    assert result.exit_code == 0, result.output
    assert result.stdout.count("yes") >= 3  # the Diverged column of the three controllers
    assert chunks and set(chunks) == {0}  # the first chunk only, for every runner
