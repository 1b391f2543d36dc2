"""Every failure of a command is one ``error:`` line and exit 2, never a traceback: bad input,
an impossible file, a mistyped command line, an option out of range, and a bug (which says so;
its traceback on request). ``check`` keeps exit 1 for "gains worse", an interrupted ``tune`` 130.
"""

from __future__ import annotations

import pytest
from conftest import invoke, listing, one_error_line, run_module

import tunebench as tb
from tunebench.controllers.gains import write_gains_file
from tunebench.reports import bench
from tunebench.reports import simulate as simulating
from tunebench.tuning import loop
from tunebench.tuning.loop import TuneInterrupted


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

    monkeypatch.setattr(simulating, "simulate_one", broken)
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
    write_gains_file(work / "g.toml", "pid", {"kp": 30.0})  # (a missing one is refused first)
    result = invoke("check", "g.toml")
    assert result.exit_code == 2
    assert "internal error: RuntimeError: kernel failure" in one_error_line(result.stderr)


def test_an_interrupted_tune_still_exits_130(work, monkeypatch):
    def interrupted(*args, **kwargs):
        raise TuneInterrupted("12 trials are stored in journal:j.log")

    monkeypatch.setattr(loop, "run_tuning", interrupted)
    result = invoke("tune", "pid")
    assert result.exit_code == 130
    assert result.stderr.splitlines() == ["interrupted: 12 trials are stored in journal:j.log"]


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

    monkeypatch.setattr(loop, "run_tuning", never)
    monkeypatch.setattr(gate, "check_gains", never)
    monkeypatch.setattr(bench, "simulate_batch", never)
    monkeypatch.setattr(simulating, "simulate_batch", never)
    before = listing(work)
    result = invoke(*args)
    assert result.exit_code == 2, result.output
    assert option in one_error_line(result.stderr)
    assert listing(work) == before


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
