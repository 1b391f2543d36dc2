"""Shared fixtures and helpers: the short test scenario, as objects (``short``), as text and
files (:func:`short_toml`, :func:`write_short`, ``short_files``), the Monte Carlo one
(``spread``); running the command line (:func:`invoke`, :func:`run_module`, a clean working
directory ``work``, :func:`one_error_line`)."""

import dataclasses
import fcntl
import os
import subprocess
import sys
from pathlib import Path

import pytest
from browser import chromium  # noqa: F401 (a fixture: the browser tests of every module)
from typer.testing import CliRunner

import tunebench as tb
from tunebench import cli

# --- one compile per session, over both cores ---------------------------------------------------

# The kernels the default run uses, in two sets of about equal compile time (CPU seconds cold,
# docs/architecture.md): the exact lane kernels of the four controllers with their shared
# stages, and the fast ones of the paper's three with the scalar kernel.
KERNEL_SETS = (
    ("--mode", "exact", "abca", "pid", "bsmca", "openloop"),
    ("--mode", "scalar", "--mode", "fast", "abca", "bsmca", "pid"),
)
BROAD_RUN = 100  # tests selected: below this (a file, a test) each compiles what it needs


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels(request, tmp_path_factory):
    """A broad run compiles every kernel first, the sets in parallel processes, into numba's
    cache: tests then load them (about a second each) instead of compiling them one after
    another inside the first test that needs each. Under pytest-xdist the first worker here
    compiles while the others wait (a lock beside the session's temporary folders); a warm
    cache costs the two processes' start-up, a few seconds."""
    if len(request.session.items) < BROAD_RUN:
        return
    root = tmp_path_factory.getbasetemp()
    if hasattr(request.config, "workerinput"):  # an xdist worker: the run's folder, above its own
        root = root.parent
    with open(root / "kernels.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = root / "kernels.done"
        if not done.exists():
            procs = [
                subprocess.Popen([sys.executable, "-m", "tunebench.sim.warmup", *args])
                for args in KERNEL_SETS
            ]
            codes = [proc.wait() for proc in procs]
            assert codes == [0, 0], f"compiling the kernels failed: exit codes {codes}"
            done.touch()


@pytest.fixture(autouse=True)
def no_terminal_width(monkeypatch):
    """No COLUMNS or LINES from the environment (pytest-xdist gives its workers 80 x 24): a
    command's output then has its no-terminal layout, and a test that wants 80 columns says so
    (``env={"COLUMNS": "80"}``)."""
    monkeypatch.delenv("COLUMNS", raising=False)
    monkeypatch.delenv("LINES", raising=False)


@pytest.fixture
def short():
    """A shipped scenario cut to ``duration`` seconds, with any other field replaced."""

    def make(name: str = "paper-table2", duration: float = 1.0, **changes) -> tb.Scenario:
        return dataclasses.replace(tb.load_scenario(name), duration=duration, **changes)

    return make


def short_toml(
    name: str = "short",
    *,
    duration: float = 1.0,
    kind: str = "sine",
    description: str = "",
    ramp: float | None = None,
    **disturbance: float,
) -> str:
    """The short test scenario as a file's text: the paper's plant at dt = 0.2 ms under 20 N of
    ``kind`` (at 2 Hz for a sine), ``duration`` seconds; ``disturbance``: more keys of its
    ``[[disturbance]]`` table (start, width); ``ramp``: the reference's ramp-in instead of the
    paper's 0.01 /s^3 (1 /s^3 moves the reference within a 2 s window)."""
    lines = [f'name = "{name}"']
    if description:
        lines.append(f'description = "{description}"')
    lines += [f"duration = {duration!r}", "dt = 2.0e-4"]
    if ramp is not None:
        lines += ["[reference]", "amplitude = 0.2", "omega = 2.0", f"ramp = {ramp!r}"]
    lines += ["[[disturbance]]", f'kind = "{kind}"', "amplitude = 20.0", "frequency = 2.0"]
    lines += [f"{key} = {value!r}" for key, value in disturbance.items()]
    return "\n".join(lines) + "\n"


def write_short(folder: Path, name: str = "short", **keys) -> Path:
    """:func:`short_toml` written to ``folder/NAME.toml``; its path."""
    path = folder / f"{name}.toml"
    path.write_text(short_toml(name, **keys), encoding="utf-8")
    return path


@pytest.fixture
def short_files(tmp_path: Path) -> list[str]:
    """Two 2 s scenario files (a sine and a step at 1 s); their paths, to pass as --scenario."""
    return [
        str(write_short(tmp_path, "short-sine", duration=2.0, ramp=1.0)),
        str(write_short(tmp_path, "short-step", duration=2.0, ramp=1.0, kind="step", start=1.0)),
    ]


# A 0.5 s rig-like scenario with an [uncertainty] section (Monte Carlo tests).
SPREAD = """
name = "spread"
duration = 0.5
[[disturbance]]
kind = "sine"
amplitude = 20.0
frequency = 2.0
[actuator]
u_max = 10.0
bandwidth = 100.0
delay = 1
[sensor]
noise_std = 2e-6
seed = 3
velocity = "difference"
velocity_cutoff = 100.0
[uncertainty]
samples = 5
seed = 1
[uncertainty.plant]
mass = { uniform = [0.8, 1.2] }
bulk_modulus = { uniform = [0.6, 1.1] }
leakage = { loguniform = [0.5, 2.0] }
[uncertainty.sensor]
noise_std = { uniform = [1e-6, 1e-5] }
[uncertainty.actuator]
bandwidth = { normal = [100.0, 10.0] }
delay = { uniform = [0.0, 2.0] }
"""


@pytest.fixture
def spread(tmp_path):
    """The SPREAD scenario, loaded from a file in tmp_path."""
    path = tmp_path / "spread.toml"
    path.write_text(SPREAD)
    return tb.load_scenario(path)


# --- running the command line ---------------------------------------------------------------

runner = CliRunner()


def invoke(*args, **kwargs):
    return runner.invoke(cli.app, [str(a) for a in args], **kwargs)


def one_error_line(result_stderr: str) -> str:
    """The single line of stderr, which must start with 'error: '."""
    lines = result_stderr.splitlines()
    assert len(lines) == 1, result_stderr
    assert lines[0].startswith("error: "), result_stderr
    assert "Traceback" not in result_stderr
    return lines[0]


def bad_plant_error(folder: Path, plant: dict) -> str:
    """``tunebench simulate pid`` on ``folder/bad.toml``, a 0.5 s scenario whose [plant] is
    ``plant``: it must exit 2; its one error line."""
    lines = ["[plant]"] + [f"{k} = {v!r}" for k, v in plant.items()]
    (folder / "bad.toml").write_text("duration = 0.5\n" + "\n".join(lines) + "\n")
    result = invoke("simulate", "pid", "-s", "bad.toml")
    assert result.exit_code == 2, result.stderr
    return one_error_line(result.stderr)


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture
def work(tmp_path, monkeypatch):
    """A clean working directory with a 0.5 s scenario ``short.toml``."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "short.toml").write_text(short_toml("short", duration=0.5))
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
