"""Scenario files: every shipped one loads; every kind of bad file gives one line naming it."""

import math

import pytest
from conftest import invoke

import tunebench as tb
from tunebench.controllers.gains import write_gains_file
from tunebench.model.actuator import Actuator
from tunebench.model.scenario import PAPER_SCENARIOS, ScenarioError, load_scenario


def test_shipped_scenarios_load():
    names = set(tb.available_scenarios())
    assert {*PAPER_SCENARIOS, "table1-as-printed"} <= names
    for name in names:
        sc = load_scenario(name)
        assert sc.name == name
        assert sc.n_steps * sc.dt == pytest.approx(sc.duration)


def test_paper_table2_is_the_papers_setup():
    sc = load_scenario("paper-table2")
    assert (sc.duration, sc.dt) == (25.0, 2e-4)
    assert sc.plant.coulomb_friction == 10.0
    assert [(d.kind, d.amplitude, d.frequency) for d in sc.disturbances] == [("sine", 20.0, 2.0)]
    assert load_scenario("table1-as-printed").plant.valve_gain == 4e-8
    assert load_scenario("table1-as-printed").model.valve_gain == 4e-8  # the model follows


def test_defaults_and_model_overrides(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text("[plant]\nmass = 90.0\n[model]\nleakage = 1e-11\n[actuator]\nu_max = 5\n")
    sc = load_scenario(path)
    assert sc.name == "mine"
    assert sc.plant.mass == 90.0 and sc.model.mass == 90.0  # model starts from the true plant
    assert sc.model.leakage == 1e-11 and sc.plant.leakage == 9e-12
    assert sc.u_max == 5.0 and math.isinf(load_scenario("paper-table2").u_max)
    assert list(sc.initial_state()) == [0.0, 0.0, 3e6, 3e6, 0.0, 0.0, 6e6]  # p_s: the supply


BAD = {
    "unknown key": ("durration = 3.0\n", "unknown key 'durration'"),
    "unknown table key": ("[plant]\nmas = 3.0\n", "unknown key 'plant.mas'"),
    "wrong type": ('duration = "long"\n', "key 'duration' must be a number"),
    "bool is no number": ("dt = true\n", "key 'dt' must be a number"),
    "negative duration": ("duration = -1.0\n", "key 'duration' must be > 0"),
    "negative dt": ("dt = -2e-4\n", "key 'dt' must be > 0"),
    "dt not dividing": ("duration = 1.0\ndt = 3e-4\n", "key 'dt' (0.0003) must divide"),
    "syntax": ("duration = = 1\n", "TOML syntax error"),
    "unknown kind": ('[[disturbance]]\nkind = "square"\n', "key 'disturbance[0].kind'"),
    "bad disturbance key": ("[[disturbance]]\nphase = 1.0\n", "'disturbance[0].phase'"),
    "impossible plant value": ("[plant]\nmass = -80.0\n", "key 'plant.mass'"),
    "impossible model value": ("[model]\npiston_area = 0.0\n", "key 'model.piston_area'"),
    "table expected": ("plant = 3\n", "key 'plant' must be a table"),
    "u_max": ("[actuator]\nu_max = 0\n", "key 'actuator.u_max' must be > 0"),
    "seed type": ("[sensor]\nseed = 1.5\n", "key 'sensor.seed' must be int"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_file_gives_one_line_naming_file_and_key(tmp_path, case):
    text, message = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert str(path) in str(err.value)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ScenarioError, match=r"unknown scenario 'nope'.*paper-table2"):
        load_scenario("nope")


def test_working_directory_scenarios_can_be_named(tmp_path, monkeypatch):
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "scenarios" / "local.toml").write_text("duration = 2.0\n")
    monkeypatch.chdir(tmp_path)
    assert load_scenario("local").duration == 2.0


# --- the cylinder, ./scenarios/ of the working directory ------------------------------------------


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


# --- the shipped rig ------------------------------------------------------------------------------


def test_rig_scenarios_load_with_the_documented_chain():
    for name in ("rig-table2", "rig-step"):
        sc = tb.load_scenario(name)
        assert sc.actuator == Actuator(u_max=10.0, bandwidth=100.0, damping=0.7, delay=1)
        assert sc.sensor.velocity == "difference" and sc.sensor.velocity_cutoff == 100.0
        assert sc.sensor.pressure_noise_std == 5e3 and sc.sensor.noise_std == 2e-6
