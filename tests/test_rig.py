"""The realistic rig: spool dynamics, delay, sensed velocity and pressures, effort metrics,
model-relative ABCA bounds, and the effort limits of tune and check, against references."""

import cmath
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from test_plant import SCALE, eq1_rhs
from typer.testing import CliRunner

import tunebench as tb
from tunebench.cli import app
from tunebench.controllers import GainError
from tunebench.model.actuator import Actuator, largest_stable_bandwidth
from tunebench.model.integrators import RK4
from tunebench.model.sensors import Sensor, measure
from tunebench.model.signals import gaussian

BEFORE = Path(__file__).parent / "data" / "before_rig.json"


def _valve(short, duration, dt, **actuator):
    """A short scenario with no disturbance and the given actuator."""
    return short(duration=duration, dt=dt, disturbances=(), actuator=Actuator(**actuator))


# --- the paper's world is unchanged ----------------------------------------------------------


def test_paper_scenarios_are_bit_for_bit_what_they_were():
    """Every shipped pre-rig scenario x controller x (paper, then-committed tuned) gains gives
    the metrics main gave before the rig existed (recorded as float.hex in tests/data)."""
    before = json.loads(BEFORE.read_text())
    members = [
        tb.Member(
            tb.load_scenario(r["scenario"]),
            r["controller"],
            {} if r["gains"] == "paper" else before["gains"][r["controller"]],
        )
        for r in before["rows"]
    ]
    res = tb.simulate_batch(members)
    for i, row in enumerate(before["rows"]):
        got = res.metrics.iloc[i]
        for key in tb.METRICS:
            if key in row:
                assert float(got[key]).hex() == row[key], (row["scenario"], row["controller"], key)
        assert [float(v).hex() for v in res.final_state[i][:4]] == row["final_state"]


def test_abca_default_bounds_give_the_papers_numbers_on_the_paper_plant():
    """Only theta_min,2 moved (-20 -> 0, its sign limit); theta_hat_2 never gets there."""
    paper_bounds = {
        "theta_min": [60.0, -20.0, -30.0, 4e-12],
        "theta_max": [100.0, 20.0, 30.0, 1e-11],
    }
    res = tb.simulate(list(tb.PAPER_SCENARIOS), "abca", [{}, paper_bounds])
    m = res.metrics[list(tb.METRICS)].to_numpy()
    n = len(tb.PAPER_SCENARIOS)
    np.testing.assert_array_equal(m[:n], m[n:])


def test_abca_bounds_follow_the_model(short):
    """B = 120 in the model: the default bounds scale with it and ABCA runs (it did not)."""
    model = tb.PlantParams(viscous_damping=120.0, coulomb_friction=25.0, leakage=2e-11)
    d = tb.get_controller("abca").defaults(model)
    assert d["theta0"] == (120.0, 25.0, 0.0, 2e-11)
    assert d["theta_min"] == pytest.approx((90.0, 0.0, -30.0, 2e-11 * 4 / 9), rel=1e-15)
    assert d["theta_max"] == pytest.approx((150.0, 50.0, 30.0, 2e-11 * 10 / 9), rel=1e-15)
    sc = short(duration=0.5, model=model)
    assert not tb.simulate(sc, "abca").metrics.diverged[0]
    with pytest.raises(GainError, match=r"theta0\[1\] = 120 lies outside .*\[model\]"):
        tb.get_controller("abca").resolve({"theta_max": [100.0, 50.0, 30.0, 1e-10]}, model)


# --- actuator chain --------------------------------------------------------------------------


def test_spool_step_matches_the_closed_form(short):
    """x_v(t) = u (1 - e^(-zeta w t) (cos w_d t + zeta / sqrt(1 - zeta^2) sin w_d t)), to
    RK4's accuracy: a few 1e-6 of the step at w dt = 0.13, falling as dt^4."""
    zeta, f = 0.7, 100.0
    w = 2 * math.pi * f
    wd = w * math.sqrt(1 - zeta**2)
    errors = []
    for dt in (2e-4, 1e-4):
        sc = _valve(short, 0.05, dt, bandwidth=f, damping=zeta)
        res = tb.simulate(sc, "openloop", {"offset": 2.0}, trace=True, trace_every=1)
        tr = res.trace_frame(0)
        t = tr.t.to_numpy()
        ring = np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t)
        exact = 2.0 * (1 - np.exp(-zeta * w * t) * ring)
        errors.append(np.abs(tr.x_v.to_numpy() - exact).max() / 2.0)
        assert tr.x_v.max() > 2.0  # zeta < 1 overshoots: the spool state really moved
    assert errors[0] < 5e-6
    assert math.log2(errors[0] / errors[1]) == pytest.approx(4.0, abs=0.3)


@pytest.mark.parametrize("freq", [20.0, 100.0, 300.0])
def test_spool_frequency_response_matches_its_transfer_function(short, freq):
    """Steady-state gain and phase of x_v / u against G(jW) = w^2 / (w^2 - W^2 + 2 j zeta w W).

    The sine is sampled and held: its fundamental is delayed by dt / 2 and scaled by
    sinc(W dt / 2), which is corrected for; the rest of the discrepancy is RK4's."""
    zeta, f, dt = 0.5, 100.0, 2e-5
    sc = _valve(short, 0.2, dt, bandwidth=f, damping=zeta)
    gains = {"amplitude": 0.5, "frequency": freq}
    tr = tb.simulate(sc, "openloop", gains, trace=True, trace_every=1).trace_frame(0)
    late = tr[tr.t >= 0.1]
    t = late.t.to_numpy()
    big_w = 2 * math.pi * freq
    basis = np.column_stack([np.sin(big_w * t), np.cos(big_w * t)])
    (a, b), *_ = np.linalg.lstsq(basis, late.x_v.to_numpy(), rcond=None)
    measured = complex(a, b) / 0.5  # a sin + b cos = Im((a + j b) e^(j W t))
    w = 2 * math.pi * f
    g = w**2 / (w**2 - big_w**2 + 2j * zeta * w * big_w)
    x = big_w * dt / 2
    expected = g * (math.sin(x) / x) * cmath.exp(-1j * x)
    assert abs(measured) == pytest.approx(abs(expected), rel=1e-5)
    assert cmath.phase(measured) == pytest.approx(cmath.phase(expected), abs=1e-5)


def test_rk4_stability_limit_of_the_spool():
    """Critically damped: both eigenvalues -w, RK4's real-axis limit w dt = 2.785293563...;
    nearly undamped: the imaginary-axis limit w dt = 2 sqrt(2)."""
    dt = 2e-4
    real = largest_stable_bandwidth(1.0, dt, RK4.a, RK4.b) * 2 * math.pi * dt
    assert real == pytest.approx(2.785293563405282, rel=1e-9)
    imag = largest_stable_bandwidth(1e-9, dt, RK4.a, RK4.b) * 2 * math.pi * dt
    assert imag == pytest.approx(2 * math.sqrt(2), rel=1e-6)


def test_a_spool_too_fast_for_the_step_is_a_one_line_error(tmp_path):
    path = tmp_path / "fast.toml"
    path.write_text("[actuator]\nbandwidth = 5000.0\ndamping = 0.7\n")
    with pytest.raises(tb.ScenarioError) as err:
        tb.load_scenario(path)
    text = str(err.value)
    assert "\n" not in text and str(path) in text and "key 'actuator.bandwidth'" in text
    limit = largest_stable_bandwidth(0.7, 2e-4, RK4.a, RK4.b)
    assert f"largest stable bandwidth at damping 0.7 is {limit:.6g} Hz" in text
    path.write_text(f"[actuator]\nbandwidth = {0.999 * limit}\n")
    assert tb.load_scenario(path).actuator.bandwidth == 0.999 * limit


@pytest.mark.parametrize("valve", [{}, {"bandwidth": 150.0, "damping": 0.8}])
def test_delay_equals_the_undelayed_plant_driven_by_the_shifted_input(short, valve):
    """Closed loop (PID, saturating) with delay d: its state equals solve_ivp of the plant
    (and spool) driven by the command of d periods earlier, 0 before the first arrives."""
    d, dt, u_max = 3, 2e-4, 0.5
    sc = dataclasses.replace(
        short(duration=0.03, dt=dt, initial=(0.01, 0.0, None, None)),
        actuator=Actuator(u_max=u_max, delay=d, **valve),
    )  # 1 cm off the reference at t = 0: kp e = 4 V, over the limit
    res = tb.simulate(sc, "pid", {"kp": 400.0}, trace=True, trace_every=1)
    tr = res.trace_frame(0)
    u_cmd = tr.u.to_numpy()
    assert np.abs(tr.u_demand).max() > u_max  # the limit was active
    np.testing.assert_array_equal(tr.u_applied.to_numpy()[d:], u_cmd[:-d])
    assert (tr.u_applied.to_numpy()[:d] == 0.0).all()

    p = sc.plant
    w = 2 * math.pi * valve.get("bandwidth", math.inf)
    zeta = valve.get("damping", 0.7)

    def f(t):
        return 20.0 * math.sin(4 * math.pi * t)

    def rhs(t, x, u):
        xv = x[4] if valve else u
        out = eq1_rhs(t, x[:4], xv, p, f)
        if not valve:
            return [*out, 0.0, 0.0]
        return [*out, x[5], w * w * (u - x[4]) - 2 * zeta * w * x[5]]

    x = sc.initial_state()
    for k in range(sc.n_steps):
        u = u_cmd[k - d] if k >= d else 0.0
        sol = solve_ivp(
            rhs, (k * dt, (k + 1) * dt), x, args=(u,), method="DOP853", rtol=1e-12,
            atol=np.r_[SCALE, 1.0, 1e3] * 1e-12,
        )  # fmt: skip
        x = sol.y[:, -1]
    np.testing.assert_allclose(res.final_state[0][:4] / SCALE, x[:4] / SCALE, atol=1e-8)
    if valve:
        np.testing.assert_allclose(res.final_state[0][4], x[4], atol=1e-9)


# --- sensing ---------------------------------------------------------------------------------


@pytest.mark.parametrize("freq", [1.0, 30.0, 100.0, 400.0])
def test_velocity_filter_gain_and_phase(freq):
    """Position sin(W t) in, velocity estimate out: steady state against
    H(z) = (1 - z^-1) / dt * alpha / (1 - (1 - alpha) z^-1) at z = e^(j W dt)."""
    dt, cutoff = 2e-4, 100.0
    sensor = Sensor(velocity="difference", velocity_cutoff=cutoff)
    row, seeds = sensor.as_array(dt), sensor.stream_seeds()
    big_w = 2 * math.pi * freq
    n = np.arange(round(2.0 / dt))
    t = n * dt
    vel = np.zeros(2)
    state = np.array([0.0, 0.0, 3e6, 3e6, 0.0, 0.0])
    y2 = []
    for k, tk in zip(n, t, strict=True):
        state[0] = math.sin(big_w * tk)
        y2.append(measure(k, state, row, seeds, dt, vel)[1])
    y2 = np.array(y2)
    late = t >= 1.0
    basis = np.column_stack([np.sin(big_w * t[late]), np.cos(big_w * t[late])])
    (a, b), *_ = np.linalg.lstsq(basis, y2[late], rcond=None)
    measured = complex(a, b)
    alpha = 1 - math.exp(-2 * math.pi * cutoff * dt)
    z = cmath.exp(1j * big_w * dt)
    expected = (1 - 1 / z) / dt * alpha / (1 - (1 - alpha) / z)
    assert abs(measured) == pytest.approx(abs(expected), rel=1e-6)
    assert cmath.phase(measured) == pytest.approx(cmath.phase(expected), abs=1e-6)
    # and the filter is what it says at low frequency: the derivative, lagging like 1/(1+s/wc)
    if freq == 1.0:
        assert abs(measured) == pytest.approx(big_w, rel=1e-3)


def test_pressure_channels_have_their_own_noise_streams():
    dt = 2e-4
    sensor = Sensor(noise_std=1e-6, seed=5, pressure_noise_std=5e3, pressure_resolution=1e3)
    row, seeds = sensor.as_array(dt), sensor.stream_seeds()
    x = np.array([0.01, 0.0, 3e6, 2e6, 0.0, 0.0])
    ys = np.array([measure(k, x, row, seeds, dt, np.zeros(2)) for k in range(20000)])
    n1, n2 = ys[:, 2] - 3e6, ys[:, 3] - 2e6
    assert np.std(n1) == pytest.approx(5e3, rel=0.03) and np.std(n2) == pytest.approx(5e3, rel=0.03)
    assert abs(np.corrcoef(n1, n2)[0, 1]) < 0.03
    assert np.all(np.mod(ys[:, 2:], 1e3) == 0.0)  # quantised to 1 kPa
    # position noise is the stream of the seed itself, as before pressures were measured
    expected = 0.01 + 1e-6 * np.array([gaussian(5, k) for k in range(20000)])
    np.testing.assert_array_equal(ys[:, 0], expected)
    assert abs(np.corrcoef(ys[:, 0] - 0.01, n1)[0, 1]) < 0.03


def test_every_controller_gets_the_same_measured_velocity(short):
    """With velocity = "difference", PID's derivative term uses the estimate, not x_p'."""
    noisy = Sensor(noise_std=2e-6, seed=1, velocity="difference", velocity_cutoff=100.0)
    sc = short(duration=0.5, sensor=noisy)
    ideal = tb.simulate(short(duration=0.5), "pid", {"kd": 30.0}).metrics.rms[0]
    real = tb.simulate(sc, "pid", {"kd": 30.0}, trace=True, trace_every=1)
    tr = real.trace_frame(0)
    assert real.metrics.rms[0] != ideal
    assert not np.allclose(tr.v_measured, np.gradient(tr.x_p, 2e-4), atol=1e-6)


# --- effort metrics and anti-windup ----------------------------------------------------------


def test_effort_metrics_against_numpy_on_the_trace(short):
    sc = dataclasses.replace(
        short("rig-table2", duration=1.0), actuator=Actuator(u_max=1.0, bandwidth=100.0, delay=2)
    )
    res = tb.simulate(sc, "abca", trace=True, trace_every=1)
    tr, m = res.trace_frame(0), res.metrics.iloc[0]
    demand, applied = tr.u_demand.to_numpy(), tr.u_applied.to_numpy()
    assert m.u_demand_max_abs == np.abs(demand).max() > 1.0
    assert m.u_max_abs == np.abs(tr.u).max() == 1.0  # the clipped command
    assert m.sat_fraction == np.mean(np.abs(demand) >= 1.0) > 0.0
    tv = np.abs(np.diff(applied, prepend=0.0)).sum() / sc.duration
    assert m.u_tv == pytest.approx(tv, rel=1e-12)


def test_pid_anti_windup(short):
    """Without a limit the switch changes nothing; with one, clamping the integral cuts the
    overshoot that windup causes after the valve comes off the limit."""
    free = tb.simulate(short(duration=2.0), "pid", [{}, {"anti_windup": 1.0}]).metrics
    np.testing.assert_array_equal(free.iloc[0][list(tb.METRICS)], free.iloc[1][list(tb.METRICS)])
    # start 5 cm above a reference at 0: the valve sits at the limit on the way down
    sc = short(
        duration=3.0,
        reference=tb.Reference(amplitude=0.0),
        initial=(0.05, 0.0, None, None),
        actuator=Actuator(u_max=0.2),
    )
    gains = {"kp": 20.0, "ki": 50.0}
    res = tb.simulate(sc, "pid", [gains, {**gains, "anti_windup": 1.0}]).metrics
    assert (res.sat_fraction > 0.05).all()
    wound, clamped = -res["min"]  # the overshoot below the reference
    assert wound > 0.0 and clamped < 0.5 * wound


def test_plants_get_the_scenario_file_checks_and_their_own_pressures(short):
    with pytest.raises(tb.ScenarioError, match=r"^plants\[1\]: unknown key 'plant.mas'"):
        tb.simulate(short(), "pid", plants=[{}, {"mas": 90.0}])
    with pytest.raises(tb.ScenarioError, match=r"^plants\[0\]: key 'plant.mass'"):
        tb.simulate(short(), "pid", plants=[{"mass": -1.0}])
    res = tb.simulate(short(), "pid", plants=[{"supply_pressure": 8e6}], trace=True, trace_every=1)
    assert res.trace_frame(0).p1[0] == 4e6 and res.trace_frame(0).p2[0] == 4e6


# --- the shipped rig, and the limits of check -------------------------------------------------


def test_rig_scenarios_load_with_the_documented_chain():
    for name in ("rig-table2", "rig-step"):
        sc = tb.load_scenario(name)
        assert sc.actuator == Actuator(u_max=10.0, bandwidth=100.0, damping=0.7, delay=1)
        assert sc.sensor.velocity == "difference" and sc.sensor.velocity_cutoff == 100.0
        assert sc.sensor.pressure_noise_std == 5e3 and sc.sensor.noise_std == 2e-6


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


def test_a_batch_run_in_chunks_of_steps_is_bit_for_bit_the_whole_run(short, monkeypatch):
    """Chunks (so Ctrl-C is answered between them) carry every state: plant, spool, delay line,
    velocity filter, controller, metrics, trace rows; a member that diverges mid-chunk stops."""
    from tunebench.sim import batch as simulator

    rig = short("rig-table2", duration=0.6)
    members = [
        tb.Member(rig, "abca"),
        tb.Member(rig, "pid", {"kp": 50.0, "anti_windup": 1.0}),
        tb.Member(short(duration=0.4), "bsmca"),
        tb.Member(short(duration=0.5), "abca", {"k3": 1e5}),  # k3 dt = 20: diverges
    ]
    whole = tb.simulate_batch(members, trace=True, trace_every=7)
    monkeypatch.setattr(simulator, "CHUNK_MEMBER_STEPS", 4 * 113)  # 113 steps a chunk
    parts = tb.simulate_batch(members, trace=True, trace_every=7)
    assert whole.metrics.diverged.tolist() == [False, False, False, True]
    assert whole.metrics.equals(parts.metrics)
    np.testing.assert_array_equal(whole.final_state, parts.final_state)
    np.testing.assert_array_equal(whole.trace, parts.trace)
    # when and why: 8 steps in, the chamber pressures left [p_r - dp, p_s + dp]
    assert whole.metrics.diverged_reason[3] == "chamber pressure out of range"
    assert whole.metrics.diverged_t[3] == pytest.approx(0.0016, abs=1e-12)
    assert whole.trace_rows[3] == 2  # rows at steps 0 and 7, then it stopped
