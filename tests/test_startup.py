"""Start-up (issue 25): the help, any ``--help`` and the command line's own one-line errors import
none of numba, scipy, pandas, optuna or matplotlib; the library's names still import when used.
The timings themselves are measured in benchmarks/README.md, not asserted here."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

HEAVY = ("numba", "optuna", "pandas", "matplotlib", "scipy")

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


def _heavy_imported(*args: str) -> tuple[str, str]:
    done = subprocess.run(
        [sys.executable, "-c", PROBE.format(heavy=HEAVY), *args],
        capture_output=True,
        text=True,
        env={**os.environ, "COLUMNS": "80"},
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
