"""The actuator chain between the controller and the valve (tunebench/model/actuator.py): the
command limit, the delay and the spool, against closed forms, the spool's transfer function and
the undelayed plant driven by the shifted input."""

import cmath
import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from test_plant import SCALE, eq1_rhs

import tunebench as tb
from tunebench.model.actuator import Actuator, largest_stable_bandwidth
from tunebench.model.integrators import RK4


def _valve(short, duration, dt, **actuator):
    """A short scenario with no disturbance and the given actuator."""
    return short(duration=duration, dt=dt, disturbances=(), actuator=Actuator(**actuator))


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

    x = sc.initial_state()[:6]  # the plant and the spool (the ideal supply's p_s is constant)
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
