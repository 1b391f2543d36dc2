"""Every main table at an 80-column terminal: no line longer than 80, no cell cut ("…"), the
numbers of the files (table.csv, the check's simulation) in their columns' units, and each row
set named by what it is (issue 25)."""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd
import pytest
from conftest import SPREAD, write_short
from typer.testing import CliRunner

import tunebench as tb
from tunebench.cli import app
from tunebench.controllers.gains import write_gains_file
from tunebench.tuning import fronts as F

runner = CliRunner()
CUT = "…"


def invoke(*args, columns=80):
    return runner.invoke(app, [str(a) for a in args], env={"COLUMNS": str(columns)})


def assert_fits(out: str, columns: int = 80) -> None:
    assert CUT not in out, out
    long = [line for line in out.splitlines() if len(line.rstrip()) > columns]
    assert not long, long


def micro(x: float) -> str:
    """``x`` m in µm, three significant digits: written here, not imported, so that a wrong
    scale or format in the tables fails."""
    v = 1e6 * x
    digits = 2 - int(np.floor(np.log10(abs(v))))
    return f"{v:.{max(digits, 0)}f}" if digits > 0 else f"{round(v, digits):.0f}"


def row_line(out: str, *words: str) -> str:
    """The one line of ``out`` whose first cells are ``words``."""
    pattern = re.compile(r"^\s*" + r"\s+".join(map(re.escape, words)) + r"\s")
    lines = [line for line in out.splitlines() if pattern.match(line)]
    assert len(lines) == 1, (words, out)
    return lines[0]


@pytest.fixture
def work(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_short(tmp_path, "short", kind="sine", start=0.5)
    write_gains_file(tmp_path / "pid30.toml", "pid", {"kp": 30.0})  # a hand-written file
    tuned = tmp_path / "gains" / "abca-tuned-on-a-long-name.toml"
    write_gains_file(tuned, "abca", {"k1": 900.0}, provenance={"study": "s", "trial": 3})
    other = tmp_path / "gains" / "bsmca-tuned-on-a-long-name.toml"
    write_gains_file(other, "bsmca", {"k1": 900.0}, provenance={"study": "t", "trial": 5})
    return tmp_path


def test_the_bench_table_at_80_columns(work):
    tuned = "gains/abca-tuned-on-a-long-name.toml"
    result = invoke("bench", "-s", "short.toml", "-g", "pid30.toml", "-g", tuned, "-o", "out",
                    "--no-plots")  # fmt: skip
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert_fits(out)
    assert "(µm)" in out and "(V)" in out and "(V/s)" in out
    assert "tuned 1: gains/abca-tuned-on-a-long-name.toml" in out.splitlines()
    assert "gains 1: pid30.toml" in out.splitlines()
    table = pd.read_csv(work / "out" / "table.csv")
    names = {"paper": "paper", "pid30": "gains 1", "abca-tuned-on-a-long-name": "tuned 1"}
    assert len(table) == 5
    for _, row in table.iterrows():
        name = names[row["gains"]]
        line = row_line(out, row["controller"], *name.split())
        cells = line.split()[1 + len(name.split()) :]
        assert cells[:3] == [micro(row["max_abs"]), micro(row["rms"]), micro(row["std"])], line
        assert cells[4] == f"{100 * row['sat_fraction']:.2f}" and cells[-1] == "no"
    # the winner line names the row set by what it is, in full
    assert "abca (tuned: gains/abca-tuned-on-a-long-name.toml)" in out or "(paper) wins" in out


def test_a_wide_terminal_gets_the_whole_table_with_its_names(work):
    result = invoke("bench", "-s", "short.toml", "-g", "pid30.toml", "-o", "out", "--no-plots",
                    columns=400)  # fmt: skip
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert_fits(out, 400)
    for title in ("Max (m)", "Peak to peak (m)", "Std (m)", "Sat (%)", "u TV (V/s)"):
        assert title in out
    assert "gains: pid30.toml" in row_line(out, "pid", "gains:")
    table = pd.read_csv(work / "out" / "table.csv")
    pid30 = table[table["gains"] == "pid30"].iloc[0]
    assert f"{pid30['peak_to_peak']:.3e}" in row_line(out, "pid", "gains:")


def test_the_monte_carlo_table_at_80_columns(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "spread.toml").write_text(SPREAD)
    write_gains_file(tmp_path / "pid30.toml", "pid", {"kp": 30.0})
    result = invoke("bench", "-s", "spread.toml", "-c", "pid", "-g", "pid30.toml",
                    "--samples", "4", "-o", "out", "--no-plots")  # fmt: skip
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert_fits(out)
    table = pd.read_csv(tmp_path / "out" / "table.csv")
    for _, row in table.iterrows():
        name = "paper" if row["gains"] == "paper" else "gains 1"
        cells = row_line(out, row["controller"], *name.split()).split()[1 + len(name.split()) :]
        # rms median, p95, max |e| median, p95 (µm); lost, over (%); samples
        assert cells[:4] == [micro(row[k]) for k in ("rms", "rms_p95", "max_abs", "max_abs_p95")]
        assert cells[-1] == str(int(row["samples"])) == "4"


def test_the_check_table_at_80_columns(work):
    files = ["gains/abca-tuned-on-a-long-name.toml", "pid30.toml",
             "gains/bsmca-tuned-on-a-long-name.toml"]  # fmt: skip
    want = [
        tb.simulate("short.toml", "abca", {"k1": 900.0}).metrics.iloc[0]["rms"],
        tb.simulate("short.toml", "pid", {"kp": 30.0}).metrics.iloc[0]["rms"],
        tb.simulate("short.toml", "bsmca", {"k1": 900.0}).metrics.iloc[0]["rms"],
    ]
    # the names fit: each column says what its gains are
    result = invoke("check", files[0], "--against", files[1], "-s", "short.toml")
    assert result.exit_code in (0, 1), result.output
    assert_fits(result.stdout)
    assert f"tuned: {files[0]}" in result.stdout and f"gains: {files[1]}" in result.stdout
    assert row_line(result.stdout, "short").split()[1:] == [micro(v) for v in want[:2]]
    # they do not: short names and a legend with each file whole
    result = invoke("check", files[0], "--against", files[1], "--against", files[2],
                    "-s", "short.toml")  # fmt: skip
    assert result.exit_code in (0, 1), result.output
    out = result.stdout
    assert_fits(out)
    lines = out.splitlines()
    assert f"tuned 1: {files[0]}" in lines and f"tuned 2: {files[2]}" in lines
    assert f"gains 1: {files[1]}" in lines
    assert row_line(out, "short").split()[1:] == [micro(v) for v in want]


def test_the_front_table_at_80_columns(tmp_path):
    efforts = np.logspace(1, 3, 5)
    paths = []
    for controller, level in (("abca", 1e-5), ("pid", 4e-5)):  # rms = level at 10 V/s
        values = np.column_stack([level * (efforts / 10.0) ** -0.5, efforts])
        gains = [{"kp": 1.0}] * len(values)
        table = F.front_table(controller, ("rms", "u_tv"), range(len(values)), values, gains)
        paths.append(tmp_path / f"{controller}-with-a-long-file-name-pareto.csv")
        F.write_front(paths[-1], table)
    result = invoke("front", *paths)
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert_fits(out)
    assert "rms (µm)" in out and "u_tv (V/s)" in out
    for controller, level in (("abca", 1e-5), ("pid", 4e-5)):  # lowest rms: at 1000 V/s
        words = (controller, "(5", "points)", "lowest", "rms")
        cells = row_line(out, *words).split()[len(words) :]
        assert cells == ["4", micro(level * 100**-0.5), "1000"]


def test_the_studies_list_at_80_columns_keeps_each_name_whole(work):
    storage = f"journal:{work / 'j.log'}"
    for name in ("a-study-whose-name-is-longer-than-any-column-of-eighty", "b"):
        tuned = invoke("tune", "pid", "-s", "short.toml", "--trials", "4", "--batch", "4",
                       "--storage", storage, "--study", name, "--out", f"{name}.toml")  # fmt: skip
        assert tuned.exit_code == 0, tuned.output
    result = invoke("studies", "--storage", storage)
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert_fits(out)
    lines = [line.split()[0] for line in out.splitlines() if line and not line.startswith(" ")]
    assert "a-study-whose-name-is-longer-than-any-column-of-eighty" in lines
    assert "4 complete, 0 failed" in out
    shown = invoke("studies", "show", "b", "--storage", storage)
    assert shown.exit_code == 0, shown.output
    assert_fits(shown.stdout)


def test_the_scenarios_list_at_80_columns_keeps_each_name_whole(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = invoke("scenarios")
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert_fits(out)
    names = {line.split()[0] for line in out.splitlines() if line and not line.startswith(" ")}
    for name in ("paper-table2", "paper-fig3-cosine", "hopsan-position-servo", "rig-table2"):
        assert name in names
    listed = invoke("scenarios", "--format", "json")
    for row in json.loads(listed.stdout):
        assert f"{row['duration']:g} s at dt = {row['dt']:g} s" in out
