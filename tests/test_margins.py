"""Robustness margins (tunebench/margins): the delay margin of a PID on the linearised plant
against its closed form, one threshold on a monotone axis, a nominal failure's margin 0, common
random numbers, the files, the gate's --margin and bad input as one line, exit 2."""

import io
import json
import math

import numpy as np
import pandas as pd
import pytest
from conftest import invoke, one_error_line
from scipy import signal

import tunebench as tb
from tunebench.controllers.gains import GainSet
from tunebench.controllers.pff import linearised_plant
from tunebench.margins import parse_axis, search_margins
from tunebench.margins.axes import MarginError, demanded_axes, scenario_axes
from tunebench.margins.search import FOUND, NOMINAL_FAILS

# The paper's plant without Coulomb friction and with 1/100 of its mass (omega_h ~ 87 rad/s,
# well above the loop's crossover), an instant valve, no noise: the linearised plant holds. A
# 10 mm sine at 0.2 rad/s and a 0.1 mm initial offset, which excites the loop's own mode so
# that beyond the delay margin it grows (e^(sigma t) over 60 s) past the 5 % lost threshold.
# dt = 5 ms: one control period of delay is then omega_c dt = 0.05 rad of phase, a step the
# simulation sees within 60 s; at 0.2 ms it would be 0.002 rad and need minutes.
LINEAR = """
name = "linear"
duration = 60.0
dt = 0.005
[plant]
coulomb_friction = 0.0
mass = 0.8
[reference]
amplitude = 0.01
omega = 0.2
ramp = 1.0
[initial]
position = 1e-4
"""
PID = {"kp": 40.0, "ki": 20.0, "kd": 0.0}


@pytest.fixture
def linear(tmp_path):
    path = tmp_path / "linear.toml"
    path.write_text(LINEAR)
    return tb.load_scenario(path)


def _gains_file(folder, name, gains, controller="pid"):
    lines = [f'controller = "{controller}"', "[gains]"]
    lines += [f"{k} = {v!r}" for k, v in gains.items()]
    path = folder / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def delay_margin_periods(sc: tb.Scenario, kp: float, ki: float, kd: float) -> float:
    """PM / (omega_c dt): the delay margin of the sampled PID loop in control periods.

    The plant is Eq. (1) linearised at rest (controllers/pff.py's matrix, input u through the
    flow gain K_q = g sqrt((p_s - p_r)/2) into both chambers), discretised with a zero-order
    hold at the scenario's dt (the simulator holds u over each period), because at
    omega_c dt = 0.05 rad the hold's half-period lag is half a period of the margin, which a
    continuous analysis would miss. The controller is the simulator's: u_k = kp e_k + ki I_k
    + kd (x_d' - v_k) with I_(k+1) = I_k + dt e_k, so the loop broken at u is
    L(z) = (kp + ki dt / (z - 1)) X(z) + kd V(z) per unit u. Its gain crossover omega_c
    (|L| = 1) and phase margin PM = pi + arg L(e^(j omega_c dt)) give the delay margin
    PM / omega_c s: d whole periods more keep the loop stable while d < PM / (omega_c dt).
    """
    p, dt = sc.plant, sc.dt
    a = linearised_plant(p)
    kq = p.flow_gain * math.sqrt(0.5 * (p.supply_pressure - p.return_pressure))
    b = np.array([[0.0], [0.0], [p.bulk_modulus / p.volume_1 * kq],
                  [-p.bulk_modulus / p.volume_2 * kq]])  # fmt: skip
    c = np.eye(4)[:2]
    ad, bd, cd, _, _ = signal.cont2discrete((a, b, c, np.zeros((2, 1))), dt, method="zoh")
    w = np.logspace(-1, math.log10(0.99 * math.pi / dt), 20000)  # rad/s
    z = np.exp(1j * w * dt)
    # (x, v) per unit u: C (zI - Ad)^-1 Bd at every z (in state space: no badly scaled polynomial)
    resolvent = z[:, None, None] * np.eye(4) - ad
    x, v = (cd @ np.linalg.solve(resolvent, np.broadcast_to(bd, (len(z), 4, 1))))[:, :, 0].T
    loop = (kp + ki * dt / (z - 1.0)) * x + kd * v
    crossings = np.flatnonzero(np.diff(np.sign(np.abs(loop) - 1.0)))
    assert len(crossings) == 1, "one gain crossover"
    i = crossings[0]
    omega_c, phase_margin = w[i], float(np.angle(-loop[i]))
    return phase_margin / (omega_c * dt)


def test_the_delay_margin_of_a_pid_on_the_linearised_plant_is_pm_over_crossover(linear):
    """The bisection's delay limit (the largest whole delay at which the loop keeps tracking)
    agrees with PM / omega_c to within its tolerance, one control period: the closed form
    says 27.4 periods, the search 27 (stable at 27, lost at 28)."""
    closed_form = delay_margin_periods(linear, PID["kp"], PID["ki"], PID["kd"])
    assert 15.0 < closed_form < 40.0  # inside the range searched, and not trivially small
    search = search_margins([GainSet("pid", PID, "linear")], linear, [parse_axis("delay", linear)])
    lim = search.limit(0, "delay", "high")
    assert lim.status == FOUND and lim.bad == lim.limit + 1.0
    assert closed_form - 1.0 <= lim.limit <= closed_form
    # 1 + ceil(log2(64)) batches: the nominal with the range's end, then the bisection
    assert search.batches == 7 and search.loops == 2 + 6


def test_a_monotone_axis_has_one_threshold(linear):
    """Every delay from 0 to 40 in one batch: the loop holds up to the search's limit and
    fails at every delay beyond it (one switch), so the bisection's answer is that switch."""
    axis = parse_axis("delay=0:40", linear)
    search = search_margins([GainSet("pid", PID, "linear")], linear, [axis])
    delays = range(41)
    moved = [axis.apply(linear, d) for d in delays]
    table = tb.simulate_batch([tb.Member(s, "pid", PID) for s in moved]).metrics
    lost = table["diverged"].to_numpy() | (table["rms"].to_numpy() > 0.05 * 0.01)
    switches = np.flatnonzero(np.diff(lost.astype(int)))
    assert len(switches) == 1 and not lost[0] and lost[-1]
    assert search.limit(0, "delay", "high").limit == switches[0]


def test_a_gain_set_that_fails_at_nominal_has_margin_zero(linear, tmp_path, monkeypatch):
    """kp = 400 loses the loop on the nominal plant: margin 0 on every axis, and the table
    says so in words; the files hold it too."""
    monkeypatch.chdir(tmp_path)
    hot = _gains_file(tmp_path, "hot", {"kp": 400.0, "ki": 20.0, "kd": 0.0})
    good = _gains_file(tmp_path, "good", PID)
    out = tmp_path / "m"
    res = invoke("margins", hot, good, "-s", linear.source, "-a", "delay=0:40", "-a",
                 "mass=0.5:2", "-o", out)  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "fails at" in res.output and "nominal" in res.output
    rows = pd.read_csv(out / "margins.csv")
    hot_rows = rows[rows["gains"] == "hot"]
    assert set(hot_rows["status"]) == {NOMINAL_FAILS} and (hot_rows["margin"] == 0).all()
    good_delay = rows[(rows["gains"] == "good") & (rows["axis"] == "delay")].iloc[0]
    assert good_delay["status"] == FOUND and good_delay["margin"] == good_delay["limit"] > 0
    doc = json.loads((out / "margins.json").read_text())
    assert [g["holds_at_nominal"] for g in doc["gain_sets"]] == [False, True]
    assert doc["cost"]["batches"] >= 2 and (out / "margins.png").stat().st_size > 0


def test_the_levels_meet_the_same_samples(spread):
    """Common random numbers: a level moves one thing of each drawn sample and keeps its draw
    (the other drawn parameters, its noise seed); a factor multiplies the drawn value."""
    draws = spread.samples(3, 7)
    mass, delay = parse_axis("mass", spread), parse_axis("delay", spread)
    for s in draws:
        moved = mass.apply(s, 1.5)
        assert moved.plant.mass == s.plant.mass * 1.5
        assert moved.sensor == s.sensor and moved.actuator == s.actuator
        assert moved.plant.bulk_modulus == s.plant.bulk_modulus and moved.sample == s.sample
        later = delay.apply(s, 5)
        assert later.actuator.delay == 5 and later.sensor.seed == s.sensor.seed
    assert [d.name for d in scenario_axes(spread)][:3] == ["mass", "bulk_modulus", "leakage"]


def test_a_share_below_one_lets_some_samples_fail(spread):
    """On 4 samples the command limit at which the paper's PID stops holding differs from
    sample to sample (measured: 0.0122 x on all 4, 0.0119 x on half); with a share of 0.5 the
    low limit reaches further down than with all of them, on the same levels' shares."""
    gs = [GainSet("pid", {}, "paper")]
    axis = [parse_axis("u_max=0.01:1", spread)]
    strict = search_margins(gs, spread, axis, samples=4, sample_seed=2, levels=10)
    loose = search_margins(gs, spread, axis, samples=4, sample_seed=2, levels=10, share=0.5)
    tried = dict(strict.limit(0, "u_max", "low").tried)
    assert any(0.0 < held < 1.0 for held in tried.values())  # the samples disagree somewhere
    low = [s.limit(0, "u_max", "low") for s in (strict, loose)]
    assert low[1].limit < low[0].limit and all(lim.status == FOUND for lim in low)
    for level, held in low[1].tried:  # the same samples: a level tried by both, the same share
        assert tried.get(level, held) == held


def test_check_fails_below_a_demanded_margin_and_says_the_margin(linear, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    good = _gains_file(tmp_path, "good", PID)
    args = ["check", good, "-s", linear.source, "--u-limit", "inf", "--against", good]
    res = invoke(*args, "--margin", "delay=30")
    assert res.exit_code == 1
    assert "margin delay=30 not met: holds to 27 control periods, fails at 28" in res.output


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["-a", "bogus"], "--axis 'bogus': unknown axis"),
        (["-a", "mass=1.5:3"], "--axis mass=1.5:3: the range excludes the nominal 1"),
        (["-a", "mass=2:x"], "the range must be LO:HI"),
        (["-a", "u_max"], "--axis u_max: the scenario 'linear' has no command limit"),
        (["--share", "0"], "--share must be in (0, 1]"),
    ],
)
def test_bad_margins_input_is_one_line_exit_2(linear, tmp_path, monkeypatch, args, says):
    monkeypatch.chdir(tmp_path)
    good = _gains_file(tmp_path, "good", PID)
    res = invoke("margins", good, "-s", linear.source, *args, "-o", tmp_path / "m")
    assert res.exit_code == 2
    assert says in one_error_line(res.stderr)


def test_an_unknown_gains_file_is_one_line_exit_2(linear, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = invoke("margins", "nope.toml", "-s", linear.source)
    assert res.exit_code == 2 and "nope.toml: no such gains file" in one_error_line(res.stderr)


def test_the_gate_refuses_a_margin_on_a_side_the_axis_has_not(linear):
    with pytest.raises(MarginError, match="--margin delay=x: must be AXIS=VALUE"):
        demanded_axes(["delay=x"], linear)
    with pytest.raises(MarginError, match="is the nominal"):
        demanded_axes(["mass=1"], linear)
    axes, demands = demanded_axes(["mass=0.7", "mass=1.3", "delay=3"], linear)
    assert [(a.name, a.low, a.high, a.sides) for a in axes] == [
        ("mass", 0.7, 1.3, ("low", "high")), ("delay", 0.0, 3.0, ("high",)),
    ]  # fmt: skip
    assert [d.side for d in demands] == ["low", "high", "high"]


def test_the_table_fits_80_columns(linear):
    """Long gain-set labels fold; every line of the rendered table is at most 80 wide."""
    from rich.console import Console

    from tunebench.margins.output import rich_table

    label = "results/gains/rig/a-very-long-gains-file-name-indeed.toml"
    sets = [GainSet("pid", PID, label), GainSet("pid", {**PID, "kp": 400.0}, "hot")]
    axes = [parse_axis("delay=0:4", linear), parse_axis("viscous_damping=0.5:2", linear)]
    search = search_margins(sets, linear, axes)
    console = Console(width=80, record=True, file=io.StringIO())
    console.print(rich_table(search))
    lines = console.export_text().splitlines()
    assert max(len(line) for line in lines) <= 80
    assert any("fails at" in line for line in lines)


def test_a_demanded_margin_the_scenario_cannot_move_names_the_option(linear, tmp_path):
    good = _gains_file(tmp_path, "good", PID)
    res = invoke("check", good, "-s", linear.source, "--margin", "u_max=0.5")
    assert res.exit_code == 2
    assert "--margin u_max: the scenario 'linear' has no command limit" in one_error_line(
        res.stderr
    )
