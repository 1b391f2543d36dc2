"""check: the gate passes only when every gains file beats every baseline on every scenario."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

import tunebench as tb
from tunebench.cli import app
from tunebench.controllers.gains import write_gains_file
from tunebench.tuning.check import check_gains

runner = CliRunner()

# Slow ABCA gains: rms ~2e-2 m on the short scenarios, against ~5e-4 at the paper's.
BAD_ABCA = {"k1": 5.0, "k2": 3.0, "k3": 0.5}
# ABCA gains tuned over the paper scenarios (results/gains/abca.toml of the first tuning,
# rounded): rms ~1e-6 m on the short scenarios, |u| <= 8.6 V.
GOOD_ABCA = {
    "k1": 931.29,
    "k2": 28452.9,
    "k3": 1192.39,
    "gamma": [1.6543, 1.1751, 0.038646, 3.7941e-26],
    "theta_min": [79.785, -20.754, -0.37781, 1.4422e-12],
    "theta_max": [99.283, 31.270, 1201.87, 9.0251e-12],
}
# High-gain ABCA gains a search finds without an input limit: rms ~1e-5 m, but |u| ~1600 V.
LOUD_ABCA = {
    "k1": 8298.0,
    "k2": 78.3,
    "k3": 2616.0,
    "gamma": [196.4, 774.5, 0.02554, 4.432e-27],
    "theta_min": [-496.1, -28.78, -412.2, -4.874e-12],
    "theta_max": [641.8, 36.59, 24.51, 4.801e-11],
}
DIVERGING_ABCA = {"k1": 5e4, "k2": 3e4, "k3": 5e3}


def _file(tmp_path: Path, name: str, gains: dict, controller: str = "abca") -> str:
    path = tmp_path / f"{name}.toml"
    write_gains_file(path, controller, gains, {"note": "test"})
    return str(path)


def _check(*args: str):
    return runner.invoke(app, ["check", *args])


def _scenarios(short_files):
    return [a for s in short_files for a in ("-s", s)]


def test_worse_gains_fail_and_the_failing_cells_are_named(short_files, tmp_path):
    result = _check(_file(tmp_path, "bad", BAD_ABCA), *_scenarios(short_files))
    assert result.exit_code == 1
    out = result.stdout
    assert "FAIL bad.toml vs abca paper on short-sine: rms" in out
    assert "FAIL bad.toml vs abca paper on short-step: rms" in out
    assert "FAIL bad.toml vs bsmca paper on short-sine" in out
    assert "check failed" in out


def test_gains_over_the_effort_limits_fail_whatever_their_error(short_files, tmp_path):
    loud = _file(tmp_path, "loud", LOUD_ABCA)
    result = _check(loud, *_scenarios(short_files))
    assert result.exit_code == 1
    assert "FAIL loud.toml on short-sine: asks for |u| up to 1626 V > u_limit 10 V" in result.stdout
    assert "vs abca paper" not in result.stdout  # its error does beat every baseline
    assert _check(loud, *_scenarios(short_files), "--u-limit", "2000").exit_code == 0
    # saturation: a 1 V command limit is hit by the paper gains' demand of ~5 V
    for sc in short_files:
        text = Path(sc).read_text() + "[actuator]\nu_max = 1.0\n"
        Path(sc).with_suffix(".1v.toml").write_text(text.replace('name = "', 'name = "1v-'))
    sat = [a for s in short_files for a in ("-s", str(Path(s).with_suffix(".1v.toml")))]
    result = _check(_file(tmp_path, "good", GOOD_ABCA), *sat, "--u-limit", "inf")
    assert result.exit_code == 1, result.stdout
    assert "FAIL good.toml on 1v-short-sine: at the command limit in" in result.stdout


def test_better_gains_pass(short_files, tmp_path):
    result = _check(_file(tmp_path, "good", GOOD_ABCA), *_scenarios(short_files))
    assert result.exit_code == 0, result.stdout
    assert "check passed: 1 gains file(s) beat 3 baseline(s) on 2 scenario(s)" in result.stdout
    assert "FAIL" not in result.stdout


def test_against_tuned_files_replaces_the_paper_baselines(short_files, tmp_path):
    good, bad = _file(tmp_path, "good", GOOD_ABCA), _file(tmp_path, "bad", BAD_ABCA)
    assert _check(good, "--against", bad, *_scenarios(short_files)).exit_code == 0
    result = _check(bad, "--against", good, *_scenarios(short_files))
    assert result.exit_code == 1
    assert "bad.toml vs good.toml on short-sine" in result.stdout
    assert "paper" not in result.stdout.replace("paper-", "")
    # 'paper' and files together
    both = _check(good, "--against", "paper", "--against", bad, *_scenarios(short_files))
    assert both.exit_code == 0 and "beat 4 baseline(s)" in both.stdout


def test_every_gains_file_must_pass(short_files, tmp_path):
    good, bad = _file(tmp_path, "good", GOOD_ABCA), _file(tmp_path, "bad", BAD_ABCA)
    result = _check(good, bad, *_scenarios(short_files))
    assert result.exit_code == 1
    assert "FAIL bad.toml" in result.stdout and "FAIL good.toml" not in result.stdout


def test_a_diverged_candidate_fails(short_files, tmp_path):
    report = check_gains([_file(tmp_path, "wild", DIVERGING_ABCA)], scenarios=short_files)
    assert report.failures == [
        "wild.toml diverged on short-sine",
        "wild.toml diverged on short-step",
    ]


def test_the_table_holds_the_simulated_metric(short_files, tmp_path):
    path = _file(tmp_path, "good", GOOD_ABCA)
    report = check_gains([path], scenarios=short_files, metric="iae")
    assert list(report.table.columns) == ["good.toml", "abca paper", "bsmca paper", "pid paper"]
    assert list(report.table.index) == ["short-sine", "short-step"]
    direct = tb.simulate(short_files, "abca", GOOD_ABCA).metrics["iae"].to_numpy()
    assert report.table["good.toml"].tolist() == direct.tolist()
    for name in tb.PAPER_CONTROLLERS:
        paper = tb.simulate(short_files, name).metrics["iae"].to_numpy()
        assert report.table[f"{name} paper"].tolist() == paper.tolist()
    assert report.passed


def test_same_file_names_in_two_folders_are_told_apart(short_files, tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    one = _file(tmp_path / "a", "abca", GOOD_ABCA)
    two = _file(tmp_path / "b", "abca", BAD_ABCA)
    report = check_gains([one], scenarios=short_files, against=[two])
    assert list(report.table.columns) == [one, two]
    assert report.passed


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["missing.toml"], "missing.toml: no such gains file"),
        (["{bad_key}"], "unknown gain 'k9' for abca"),
        (["{good}", "--metric", "u_rms"], "unknown metric 'u_rms'"),
        (["{good}", "-s", "no-such-scenario"], "unknown scenario 'no-such-scenario'"),
        (["{good}", "--against", "missing.toml"], "missing.toml: no such gains file"),
    ],
)
def test_bad_input_is_one_line_exit_2(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    files = {
        "{good}": _file(tmp_path, "good", GOOD_ABCA),
        "{bad_key}": str(tmp_path / "badkey.toml"),
    }
    (tmp_path / "badkey.toml").write_text('controller = "abca"\n[gains]\nk9 = 1.0\n')
    result = _check(*[files.get(a, a) for a in args])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]


# --- the effort limits ----------------------------------------------------------------------------


def test_check_fails_gains_over_the_input_limit(tmp_path, short_files):
    wild = tmp_path / "wild.toml"
    wild.write_text('controller = "abca"\n[gains]\nk1 = 5000.0\nk2 = 30000.0\nk3 = 5000.0\n')
    report = tb.check_gains([wild], scenarios=short_files)
    assert not report.passed
    assert any(
        "asks for |u| up to" in line and "> u_limit 10 V" in line for line in report.failures
    )
    # the same gains pass once the limit is lifted: the failure was the limit, not the error
    assert tb.check_gains([wild], scenarios=short_files, u_limit=math.inf).passed
    result = CliRunner().invoke(
        app, ["check", str(wild), *(a for s in short_files for a in ("-s", s))]
    )
    assert result.exit_code == 1 and "FAIL wild.toml on short-sine: asks for |u|" in result.stdout
