"""Before a check or a tune simulates: the estimate of its size (closed loops x steps), a long
one said in a warning line, one above --max-member-steps refused with nothing run or written
(issue 25, "honest progress")."""

from __future__ import annotations

import pytest
from conftest import invoke, one_error_line, write_short

from tunebench import phases
from tunebench.controllers.gains import write_gains_file
from tunebench.model.scenario import load_scenario
from tunebench.sim import batch


@pytest.fixture
def work(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_short(tmp_path, "short", duration=0.5)
    write_gains_file(tmp_path / "pid30.toml", "pid", {"kp": 30.0})
    return tmp_path


def steps(path) -> int:
    return load_scenario(path).n_steps


def no_simulation(monkeypatch):
    from tunebench.tuning import check, objective

    def refuse(*args, **kwargs):
        raise AssertionError("simulated")

    for module in (batch, check, objective):
        monkeypatch.setattr(module, "simulate_batch", refuse)


def test_a_check_above_the_limit_is_refused_before_it_simulates(work, monkeypatch):
    no_simulation(monkeypatch)
    n = steps("short.toml")
    loops = 1 + 3  # the file and the three paper baselines
    result = invoke("check", "pid30.toml", "-s", "short.toml", "--max-member-steps",
                    str(loops * n - 1))  # fmt: skip
    assert result.exit_code == 2, result.output
    line = one_error_line(result.stderr)
    assert f"{loops} closed loops, {loops * n:.3g} member-steps" in line
    assert "above --max-member-steps" in line


def test_a_check_at_the_limit_runs(work):
    n = steps("short.toml")
    result = invoke("check", "pid30.toml", "-s", "short.toml", "--max-member-steps", str(4 * n))
    assert result.exit_code in (0, 1), result.output
    assert "check: rms" in result.stdout


def test_a_tune_above_the_limit_is_refused_before_the_storage_is_touched(work, monkeypatch):
    no_simulation(monkeypatch)
    n = steps("short.toml")
    result = invoke("tune", "pid", "-s", "short.toml", "--trials", "16", "--storage",
                    f"journal:{work / 'j.log'}", "--out", "p.toml", "--max-member-steps",
                    str(16 * n - 1))  # fmt: skip
    assert result.exit_code == 2, result.output
    assert f"16 closed loops, {16 * n:.3g} member-steps" in one_error_line(result.stderr)
    assert not (work / "j.log").exists() and not (work / "p.toml").exists()


def test_a_long_run_is_said_before_it_starts(work, monkeypatch):
    monkeypatch.setattr(phases, "SAY_ABOVE_S", 0.0)
    n = steps("short.toml")
    result = invoke("check", "pid30.toml", "-s", "short.toml")
    assert result.exit_code in (0, 1), result.output
    warning = [line for line in result.stderr.splitlines() if line.startswith("warning: check:")]
    assert warning == [f"warning: check: 4 closed loops, {4 * n:.3g} member-steps: under a second"]
    tuned = invoke("tune", "pid", "-s", "short.toml", "--trials", "8", "--batch", "8",
                   "--storage", f"journal:{work / 'j.log'}", "--out", "p.toml")  # fmt: skip
    assert tuned.exit_code == 0, tuned.output
    assert f"warning: tuning 8 trials: 8 closed loops, {8 * n:.3g} member-steps" in tuned.stderr


@pytest.mark.parametrize(
    ("seconds", "said"),
    [
        (0.2, "under a second"),
        (42.0, "about 42 s"),
        (600.0, "about 10 min"),
        (7200.0, "about 2.0 h"),
        (3 * 86400.0, "about 3 days"),
    ],
)
def test_the_estimate_in_words(seconds, said):
    steps_ = seconds / (phases.NS_PER_MEMBER_STEP["exact"] * 1e-9)
    assert phases.describe_work(3, steps_) == f"3 closed loops, {steps_:.3g} member-steps: {said}"
