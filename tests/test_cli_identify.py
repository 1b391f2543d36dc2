"""``tunebench experiment`` and ``tunebench identify`` on the command line: a simulated record of
a known plant identified into a scenario file that loads; bad input one line, exit 2, nothing
written. The numbers themselves are tested on the library (tests/test_identify.py)."""

from pathlib import Path

import numpy as np
import pytest
from conftest import invoke, listing, one_error_line

import tunebench as tb

TRUE = {"mass": 100.0, "viscous_damping": 120.0, "valve_gain": 4.4e-5}
BASE = 'name = "base"\nduration = 2.0\ndt = 2.0e-4\n[sensor]\nnoise_std = 2e-6\n'
MACHINE = (
    BASE.replace('"base"', '"machine"')
    + "pressure_noise_std = 2e4\n[plant]\n"
    + "".join(f"{k} = {v!r}\n" for k, v in TRUE.items())
)


@pytest.fixture
def files(work):
    (work / "base.toml").write_text(BASE + "[uncertainty]\nseed = 4\n", encoding="utf-8")
    (work / "machine.toml").write_text(MACHINE, encoding="utf-8")
    return work


def test_experiment_then_identify_writes_a_scenario_that_loads(files):
    made = invoke("experiment", "-s", "machine.toml", "--out", "rec.csv", "--simulate",
                  "--duration", "2", "--amplitude", "1", "--seed", "7")  # fmt: skip
    assert made.exit_code == 0, made.stderr
    assert "rec.csv: multisine input and the response of machine" in made.stdout
    rec = tb.read_record("rec.csv")
    assert rec.has_pressures and rec.t.size == 10001
    args = ["identify", "rec.csv", "-s", "base.toml", "--out", "id.toml", "--bound", "mass=50:200"]
    result = invoke(*args, *(a for k in TRUE for a in ("--param", k)))
    assert result.exit_code == 0, result.stderr
    assert "95 % interval" in result.stdout and "wrote id.toml" in result.stdout
    sc = tb.load_scenario("id.toml")
    assert sc.name == "base-identified"
    draws = {d.name: d for d in sc.uncertainty.draws}
    assert set(draws) == set(TRUE) and sc.uncertainty.samples == 32 and sc.uncertainty.seed == 4
    for key, truth in TRUE.items():
        value, d = getattr(sc.plant, key), draws[key]
        assert d.kind == "loguniform" and d.a < 1.0 < d.b
        assert d.a * value < truth < d.b * value, key  # the 95 % interval holds the truth
    assert sc.sensor.noise_std == 2e-6  # the rest of the base scenario is kept
    samples = sc.samples(4)
    assert all(s.plant.mass != sc.plant.mass for s in samples)  # ready for tune --samples


def test_experiment_without_simulate_writes_the_input(files):
    result = invoke("experiment", "-s", "base.toml", "--out", "u.csv", "--kind", "chirp",
                    "--duration", "1", "--amplitude", "2")  # fmt: skip
    assert result.exit_code == 0, result.stderr
    lines = (files / "u.csv").read_text().splitlines()
    assert lines[0] == "time [s],u [V]" and len(lines) == 5002
    u = np.array([float(line.split(",")[1]) for line in lines[1:]])
    assert np.max(np.abs(u)) <= 2.0 and np.max(np.abs(u)) > 1.99


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--param", "masss"], "--param 'masss': unknown plant key"),
        (["--param", "mass", "-s", "nowhere.toml"], "nowhere.toml: no such scenario file"),
        (["--param", "mass", "--bound", "mass=1:x"], "--bound mass: not a number: 'x'"),
        (["--param", "mass", "--bound", "mass"], "--bound 'mass': write KEY=LOW:HIGH"),
        (["--param", "mass", "--bound", "leakage=1:2"], "--bound leakage: not a --param"),
        (["--param", "mass", "--bound", "mass=100:200"], "bounds of 'mass': need 0 < low < base"),
        (["--param", "mass", "--noise", "v=1"], "--noise 'v=1': write x=LEVEL"),
        (["--param", "mass", "--noise", "x=-1"], "--noise x: must be finite and > 0"),
        (["--param", "mass", "--covariance", "pink"], "--covariance: 'pink' is not one of"),
        (["--param", "mass", "--bootstrap", "5"], "--bootstrap 5: 95 % quantiles need at least 20"),
        (["--param", "mass", "--bootstrap", "-1"], "--bootstrap: need a whole number >= 0"),
        (["--param", "mass", "--segment", "0"], "--segment: need a length > 0 s, got 0.0"),
    ],
)
def test_identify_refuses_bad_requests_in_one_line(files, args, message):
    (files / "rec.csv").write_text(
        "time [s],u [V],x [m]\n" + "".join(f"{k * 2e-4!r},0.1,0.0\n" for k in range(30))
    )
    before = listing(files)
    result = invoke("identify", "rec.csv", "-s", "base.toml", "--out", "id.toml", *args)
    assert result.exit_code == 2
    assert message in one_error_line(result.stderr)
    assert listing(files) == before  # nothing written


@pytest.mark.parametrize(
    ("duration", "extra", "message"),
    [
        ("0.5", [], "rec.csv: column 'time': the record lasts 0.5 s, shorter than"),
        ("2", ["--segment", "0.5"], "--segment 0.5: rec.csv's segments would last 0.5 s"),
    ],
)
def test_identify_refuses_pieces_shorter_than_the_resonance_period(files, duration, extra, message):
    made = invoke("experiment", "-s", "machine.toml", "--out", "rec.csv", "--simulate",
                  "--duration", duration, "--amplitude", "1", "--seed", "3")  # fmt: skip
    assert made.exit_code == 0, made.stderr
    before = listing(files)
    result = invoke("identify", "rec.csv", "-s", "base.toml", "--out", "id.toml",
                    "--param", "mass", *extra)  # fmt: skip
    assert result.exit_code == 2
    line = one_error_line(result.stderr)
    assert message in line and "shorter than the hydraulic resonance" in line
    assert listing(files) == before  # nothing written


GAINS = Path(__file__).parent.parent / "results" / "gains" / "pid.toml"


def test_a_closed_loop_experiment_identified_in_segments(files):
    """experiment --closed-loop: the paper's PID holds the machine about 5 cm while a 2 mm
    multisine rides on its reference; the record (its command, the noisy position) replayed
    in 2 s segments finds the machine's values inside their intervals."""
    made = invoke("experiment", "-s", "machine.toml", "--out", "cl.csv", "--closed-loop",
                  str(GAINS), "--around", "0.05", "--amplitude", "0.002", "--duration", "4",
                  "--seed", "2")  # fmt: skip
    assert made.exit_code == 0, made.stderr
    assert "multisine on the reference about 0.05 m (+-0.002 m), pid of" in made.stdout
    rec = tb.read_record("cl.csv")
    assert abs(np.mean(rec.x) - 0.05) < 1e-3 and np.ptp(rec.x) < 0.01
    args = ["identify", "cl.csv", "-s", "base.toml", "--out", "id.toml", "--segment", "2",
            "--no-pressures"]  # fmt: skip
    result = invoke(*args, *(a for k in TRUE for a in ("--param", k)))
    assert result.exit_code == 0, result.stderr
    assert "segments: 2 replayed from the data" in result.stdout
    sc = tb.load_scenario("id.toml")
    assert {d.name for d in sc.uncertainty.draws} == set(TRUE)
    for d in sc.uncertainty.draws:
        value, truth = getattr(sc.plant, d.name), TRUE[d.name]
        assert d.a * value < truth < d.b * value, d.name


def test_a_closed_loop_experiment_off_the_stroke_is_refused(files):
    before = listing(files)
    result = invoke("experiment", "-s", "machine.toml", "--out", "cl.csv", "--closed-loop",
                    str(GAINS), "--around", "12", "--amplitude", "0.002")  # fmt: skip
    assert result.exit_code == 2
    assert "--around 12, --amplitude 0.002: " in one_error_line(result.stderr)
    assert listing(files) == before


def test_identify_delay_search_writes_the_kept_delay(files):
    spool = "[actuator]\nbandwidth = 100.0\n"
    (files / "rig.toml").write_text(BASE + spool, encoding="utf-8")
    (files / "machine.toml").write_text(MACHINE + spool + "delay = 3\n", encoding="utf-8")
    made = invoke("experiment", "-s", "machine.toml", "--out", "rec.csv", "--simulate",
                  "--duration", "2", "--amplitude", "1", "--seed", "5")  # fmt: skip
    assert made.exit_code == 0, made.stderr
    result = invoke("identify", "rec.csv", "-s", "rig.toml", "--out", "id.toml",
                    "-p", "mass", "-p", "viscous_damping", "-p", "valve_gain",
                    "--delay-search", "5", "--no-pressures")  # fmt: skip
    assert result.exit_code == 0, result.stderr
    assert "delay: 3 control periods kept" in result.stdout, result.stdout
    assert tb.load_scenario(files / "id.toml").actuator.delay == 3


def test_identify_refuses_a_bad_record_naming_file_and_column(files):
    rows = "".join(f"{k * 2e-4!r},{'nan' if k == 9 else 0.1},0.0\n" for k in range(30))
    (files / "rec.csv").write_text("time [s],u [V],x [m]\n" + rows)
    result = invoke("identify", "rec.csv", "-s", "base.toml", "--param", "mass")
    assert result.exit_code == 2
    line = one_error_line(result.stderr)
    assert "rec.csv: column 'u [V]', row 11: must be finite" in line
    assert not (files / "identified.toml").exists()


def test_a_record_may_start_with_comment_lines_and_rows_keep_their_numbers(files):
    rows = "".join(f"{k * 2e-4!r},{'nan' if k == 9 else 0.1},0.0\n" for k in range(30))
    (files / "rec.csv").write_text("# source: a rig\n# 2 s\ntime [s],u [V],x [m]\n" + rows)
    result = invoke("identify", "rec.csv", "-s", "base.toml", "--param", "mass")
    assert result.exit_code == 2
    assert "rec.csv: column 'u [V]', row 13: must be finite" in one_error_line(result.stderr)


def test_identify_report_writes_markdown_and_figures(files):
    made = invoke("experiment", "-s", "machine.toml", "--out", "rec.csv", "--simulate",
                  "--duration", "1", "--amplitude", "1", "--seed", "3")  # fmt: skip
    assert made.exit_code == 0, made.stderr
    result = invoke("identify", "rec.csv", "-s", "machine.toml", "--out", "id.toml",
                    "--param", "valve_gain", "--report", "rep")  # fmt: skip
    assert result.exit_code == 0, result.stderr
    assert "wrote rep/report.md" in result.stdout
    assert "identify: fitting" not in result.stderr  # no progress: stderr is not a terminal
    report = (files / "rep" / "report.md").read_text(encoding="utf-8")
    assert "| valve_gain | 4.4e-05 |" in report and "95 % interval" in report
    for png in ("correlation.png", "fit_0.png", "residuals_0.png"):
        assert f"]({png})" in report
        assert (files / "rep" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
    # the machine's own plant: the position residual at the estimate is the sensor's noise
    rms = float(report.split("RMS position residual ")[1].split(" m")[0])
    assert 1.8e-6 < rms < 2.2e-6
    assert not [p for p in (files / "rep").iterdir() if p.name.startswith(".")]  # no temp files


def test_identify_refuses_a_report_path_that_is_a_file_before_fitting(files):
    (files / "rec.csv").write_text(
        "time [s],u [V],x [m]\n" + "".join(f"{k * 2e-4!r},0.1,0.0\n" for k in range(30))
    )
    before = listing(files)
    result = invoke("identify", "rec.csv", "-s", "base.toml", "--param", "mass",
                    "--out", "id.toml", "--report", "rec.csv")  # fmt: skip
    assert result.exit_code == 2
    assert "--report rec.csv: exists and is not a directory" in one_error_line(result.stderr)
    assert listing(files) == before
