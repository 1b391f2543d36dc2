"""Start-up (issue 25): the help, any ``--help`` and the command line's own one-line errors import
none of numba, scipy, pandas, optuna or matplotlib; the library's names still import when used.
The timings themselves are measured in benchmarks/README.md, not asserted here."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import tunebench as tb
from tunebench.controllers.gains import read_gains_file
from tunebench.defaults import CONTROLLER_NAMES

HEAVY = ("numba", "optuna", "pandas", "matplotlib", "scipy")
ROOT = Path(__file__).resolve().parents[1]  # this tree's tunebench, from any working directory

# Runs the command line in-process, then prints the heavy modules it imported.
PROBE = """
import sys
from tunebench.cli import app
try:
    app(sys.argv[1:], prog_name="tunebench")
except SystemExit as exit:
    print("exit", exit.code, file=sys.stderr)
print("heavy:", *(m for m in {heavy!r} if m in sys.modules))
"""


def _heavy_imported(*args: str, cwd: Path | None = None) -> tuple[str, str]:
    done = subprocess.run(
        [sys.executable, "-c", PROBE.format(heavy=HEAVY), *args],
        capture_output=True,
        text=True,
        env={**os.environ, "COLUMNS": "80", "PYTHONPATH": str(ROOT)},
        cwd=cwd,
        check=True,
    )
    last = done.stdout.splitlines()[-1]
    assert last.startswith("heavy:"), done.stdout
    return last.removeprefix("heavy:").strip(), done.stderr


def test_importing_the_command_line_imports_no_heavy_library():
    code = f"import sys, tunebench.cli; print([m for m in {HEAVY!r} if m in sys.modules])"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize(
    "args",
    [
        ("--help",),
        ("tune", "--help"),
        ("bench", "--help"),
        ("studies", "show", "--help"),
        ("tune", "pid", "--trails", "3"),  # a mistyped option: one line, exit 2
        ("nosuchcommand",),
    ],
    ids=" ".join,
)
def test_the_help_and_a_command_line_error_import_no_heavy_library(args):
    heavy, stderr = _heavy_imported(*args)
    assert heavy == "", (heavy, stderr)
    if args[-1] != "--help":
        lines = stderr.splitlines()
        assert lines[0].startswith("error: ") and lines[1:] == ["exit 2"], stderr


def test_the_package_names_still_import_when_used():
    code = (
        "import tunebench as tb\n"
        "from tunebench import simulate, load_scenario, PlantParams\n"
        "assert tb.simulate is simulate and callable(tb.simulate_batch)\n"
        "assert tb.Scenario is type(load_scenario('paper-table2'))\n"
        "assert issubclass(tb.ScenarioError, tb.TunebenchError)\n"
        "assert set(tb.__all__) <= set(dir(tb))\n"
        "print('numba' in __import__('sys').modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "True"  # simulate came with its compiled simulator


def test_the_command_lines_controller_names_are_the_registrys():
    assert CONTROLLER_NAMES == tuple(tb.REGISTRY)


GAINS = 'controller = "pid"\n[gains]\nkp = 30.0\n'
BROKEN = "duration = [\n"  # a TOML syntax error


def _library_error(call, *args) -> str:
    with pytest.raises(tb.TunebenchError) as caught:
        call(*args)
    return f"error: {caught.value}"


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (("tune", "foo"), lambda: _library_error(tb.get_controller, "foo")),
        (("simulate", "FOO"), lambda: _library_error(tb.get_controller, "FOO")),
        (("bench", "-c", "pid", "-c", "nope"), lambda: _library_error(tb.get_controller, "nope")),
        (("tune", "pid", "-s", "nosuch"), lambda: _library_error(tb.load_scenario, "nosuch")),
        (("check", "g.toml", "-s", "nosuch"), lambda: _library_error(tb.load_scenario, "nosuch")),
        (("margins", "pid", "-s", "nosuch"), lambda: _library_error(tb.load_scenario, "nosuch")),
        (
            ("tune", "pid", "-s", "missing.toml"),
            lambda: _library_error(tb.load_scenario, "missing.toml"),
        ),
        (
            ("identify", "r.csv", "-s", "sub/missing.toml", "-p", "mass"),
            lambda: _library_error(tb.load_scenario, "sub/missing.toml"),
        ),
        (("tune", "pid", "-s", "bad.toml"), lambda: _library_error(tb.load_scenario, "bad.toml")),
        (
            ("experiment", "-s", "bad.toml", "--out", "e.csv"),
            lambda: _library_error(tb.load_scenario, "bad.toml"),
        ),
        (
            ("simulate", "pid", "-g", "missing.toml"),
            lambda: _library_error(read_gains_file, "missing.toml"),
        ),
        (("check", "bad.toml"), lambda: _library_error(read_gains_file, "bad.toml")),
        (
            ("check", "g.toml", "--against", "paper", "--against", "missing.toml"),
            lambda: _library_error(read_gains_file, "missing.toml"),
        ),
        (
            ("experiment", "-s", "paper-table2", "--out", "e.csv", "--closed-loop", "bad.toml"),
            lambda: _library_error(read_gains_file, "bad.toml"),
        ),
    ],
    ids=lambda a: " ".join(a) if isinstance(a, tuple) else "",
)
def test_a_common_mistake_is_the_librarys_one_line_before_the_library_is_imported(
    tmp_path, monkeypatch, args, expected
):
    (tmp_path / "bad.toml").write_text(BROKEN)
    (tmp_path / "g.toml").write_text(GAINS)
    heavy, stderr = _heavy_imported(*args, cwd=tmp_path)
    monkeypatch.chdir(tmp_path)
    assert stderr.splitlines() == [expected(), "exit 2"]
    assert heavy == "", (heavy, stderr)
